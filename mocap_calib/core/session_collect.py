"""What the live session collects, outside its state machine (:mod:`..session`).

- :class:`Rows`: append-only float64 rows in one growing array, the session's compact
  store of static pixels, matched wand frames and raw blobs (amortised O(1) appends; no
  per-message objects).
- :class:`WandOnlyFrames`: the ``wand-only`` mode's own grouping of the cameras' raw
  blobs into rig frames (there is no rig yet, so no matcher): by stamp, else by frame
  index, keeping a released frame when >= 2 cameras saw exactly two blobs (a frame the
  wand-only start can use), ``stride`` frames apart.
- :func:`optimise_wand_terms`: the refinement of a session without static samples: a rig
  from the wand alone (:func:`~mocap_calib.core.wand.calibrate.calibrate_wand_only`), or
  a rig refined on the wand terms with its world kept by a rigid fit
  (:func:`~mocap_calib.core.wand.calibrate.refine_from_rig`).
- :func:`reported_static_stage`: the static stage a finished live calibration reports.
- :func:`camera_coverage`: per camera the wand samples, the covered share of the image
  cells and the cell counts, for the status.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from mocap_calib.core.gates import GateReport
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.matching.sync import StreamSynchronizer, SyncConfig, SyncGroup
from mocap_calib.core.metrics import coverage_grid, static_errors
from mocap_calib.core.observations import IntArray, Observations
from mocap_calib.core.pipeline import PipelineConfig
from mocap_calib.core.refine.optimize import RefineResult
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static.calibrate import StaticCalibration
from mocap_calib.core.static_object import StaticObject
from mocap_calib.core.wand.calibrate import (
    WandOnlyConfig,
    calibrate_wand_only,
    empty_static_samples,
    refine_from_rig,
)

__all__ = [
    'Rows',
    'WandOnlyFrames',
    'WandTermsResult',
    'camera_coverage',
    'optimise_wand_terms',
    'reported_static_stage',
]


class Rows:
    """Append-only float64 rows ``(n, width)`` in one growing array."""

    def __init__(self, width: int) -> None:
        self._data = np.zeros((256, width))
        self._n = 0

    def append(self, rows: Array) -> None:
        need = self._n + rows.shape[0]
        if need > self._data.shape[0]:
            grown = np.zeros((max(need, 2 * self._data.shape[0]), self._data.shape[1]))
            grown[: self._n] = self._data[: self._n]
            self._data = grown
        self._data[self._n : need] = rows
        self._n = need

    @property
    def rows(self) -> Array:
        return self._data[: self._n]

    def __len__(self) -> int:
        return self._n


def camera_coverage(
    uv_by_camera: list[Array],
    image_sizes_px: tuple[tuple[int, int], ...],
    cells: tuple[int, int],
) -> tuple[tuple[int, ...], tuple[float, ...], IntArray]:
    """Per camera: samples, share of the ``cells`` (cols, rows) grid covered, and the
    (C, rows, cols) cell counts of the (N_c, 2) px points ``uv_by_camera[c]``."""
    cols, rows = cells
    grids = np.zeros((len(image_sizes_px), rows, cols), dtype=np.int64)
    for i, ((w, h), uv) in enumerate(zip(image_sizes_px, uv_by_camera, strict=True)):
        grids[i] = coverage_grid(uv, w, h, cells)
    counts = tuple(int(uv.shape[0]) for uv in uv_by_camera)
    return counts, tuple(float(np.mean(g > 0)) for g in grids), grids


class WandOnlyFrames:
    """Raw blobs grouped into rig frames for the wand-only start.

    Args:
        camera_names: rig order.
        stride: keep frames at least this many released frames apart.
    """

    def __init__(self, camera_names: tuple[str, ...], stride: int) -> None:
        self.camera_names = camera_names
        self.stride = stride
        self.kept = 0  # frames kept for the wand-only start
        self._sync: StreamSynchronizer[Array] | None = None
        self._released = 0  # rig frames the synchroniser released
        self._last_kept = -1  # release index of the last frame kept

    def push(
        self, cam_idx: int, frame_index: int, uv_px: Array, stamp_ns: int | None, *, full: bool
    ) -> Iterator[tuple[int, int, Array]]:
        """One camera's blobs (N, 2) px; yields ``(camera, kept frame, blobs)`` of the frames
        this push released and kept (none once ``full``: the target is reached)."""
        if self._sync is None:
            self._sync = StreamSynchronizer(
                SyncConfig(
                    camera_names=self.camera_names,
                    key='stamp' if stamp_ns is not None else 'frame_index',
                )
            )
        stamp = int(stamp_ns) if stamp_ns is not None else int(frame_index)
        groups = self._sync.push(
            self.camera_names[cam_idx], stamp, int(frame_index),
            np.array(uv_px, dtype=np.float64), 0,
        )  # fmt: skip
        for g in groups:
            yield from self._keep(g, full)

    def flush(self, *, full: bool) -> Iterator[tuple[int, int, Array]]:
        """The frames still waiting for a camera, as :meth:`push` yields them."""
        if self._sync is not None:
            for g in self._sync.flush():
                yield from self._keep(g, full)

    def _keep(self, group: SyncGroup[Array], full: bool) -> Iterator[tuple[int, int, Array]]:
        index = self._released
        self._released += 1
        if full:
            return
        blobs = list(group.messages)
        if sum(1 for m in blobs if m is not None and m.shape[0] == 2) < 2:
            return
        if self._last_kept >= 0 and index - self._last_kept < self.stride:
            return
        self._last_kept = index
        frame = self.kept
        self.kept += 1
        for c, uv in enumerate(blobs):
            if uv is not None and uv.shape[0]:
                yield c, frame, uv


@dataclass(frozen=True)
class WandTermsResult:
    """What :func:`optimise_wand_terms` found (``refined.rig`` in the world frame)."""

    initial_rig: Rig
    refined: RefineResult
    gates: GateReport
    wand: WandSamples
    world_frame: dict[str, str]


def optimise_wand_terms(
    wand_only: bool,
    obs: Observations,
    image_sizes_px: tuple[tuple[int, int], ...],
    wand_length: float,
    pipeline: PipelineConfig,
    initial_rig: Rig | None,
) -> WandTermsResult:
    """``wand-only`` (a rig from the wand alone, world = the first camera's optical frame),
    or ``refine`` of ``initial_rig`` without static samples (the wand terms, world kept).

    Raises:
        CalibrationError: the start or the refinement failed.
    """
    if wand_only:
        cfg = WandOnlyConfig(refine=pipeline.refine, gates=pipeline.gates)
        res = calibrate_wand_only(
            obs, list(image_sizes_px), wand_length, np.random.default_rng(0), config=cfg
        )
        assert res.init is not None  # started from nothing
        return WandTermsResult(
            res.init.rig, replace(res.refined, rig=res.rig), res.gates, res.wand, res.world_frame
        )
    assert initial_rig is not None  # refine mode
    out = refine_from_rig(
        initial_rig, obs, wand_length, config=pipeline.refine, gates=pipeline.gates
    )
    world = {
        'kind': 'initial_rig',
        'description': "the previous calibration's world frame (the refined "
        'camera poses fitted rigidly onto its)',
    }
    # the refinement's rig in the calibration's world frame (the statistics are the same
    # in any frame)
    return WandTermsResult(
        initial_rig, replace(out.refined, rig=out.rig), out.gates, out.wand, world
    )


def reported_static_stage(
    static_result: StaticCalibration | None,
    initial_rig: Rig | None,
    current: tuple[Rig, StaticSamples | None] | None,
    wand_only: bool,
    obj: StaticObject,
) -> StaticCalibration | None:
    """The static stage of a finished live calibration: its own static capture's; with no
    static object (``wand-only``, or a refined wand-only rig) an empty one around the
    start's rig; in ``refine`` mode the current calibration on its stored samples. None
    when there is none to report yet."""
    if static_result is not None:
        return static_result
    if initial_rig is None:
        return None
    names = initial_rig.names
    if wand_only or (current is not None and current[1] is None):
        samples, errors = empty_static_samples(names), {}
    elif current is not None and current[1] is not None:
        samples = current[1]
        errors = static_errors(initial_rig, samples, obj)
    else:
        return None
    return StaticCalibration(
        rig=initial_rig, samples=samples, labelings=(None,) * len(names), errors=errors
    )
