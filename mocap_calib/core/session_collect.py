"""What the live session collects, outside its state machine (:mod:`..session`).

- :class:`Rows`: append-only float64 rows in one growing array, the session's compact
  store of static pixels, matched wand frames and raw blobs (amortised O(1) appends; no
  per-message objects).
- :class:`RunningCoverage`: the status's per-camera cell counts, each sample counted once;
- :class:`WandOnlyFrames`: the ``wand-only`` mode's own grouping of the cameras' raw
  blobs into rig frames (there is no rig yet, so no matcher): by stamp, else by frame
  index, keeping a released frame when >= 2 cameras saw exactly two blobs (a frame the
  wand-only start can use), ``stride`` frames apart.
- :func:`optimise_wand_terms`: the refinement of a session without static samples: a rig
  from the wand alone (:func:`~mocap_calib.core.wand.calibrate.calibrate_wand_only`), or
  a rig refined on the wand terms with its world kept by a rigid fit
  (:func:`~mocap_calib.core.wand.calibrate.refine_from_rig`).
- :func:`is_frame_pair`, :func:`wand_off_frame`: a matched "wand" that is two markers of
  the static frame in view, and the wand matched again without the frame's markers (as
  offline: :mod:`~mocap_calib.core.rematch`).
- :func:`raw_wand_observations`: the collected frames' raw blobs as ``Observations``.
- :class:`UnmatchedFrames`: the frames the matcher sent without a wand, with their raw
  blobs (``wand_stage``'s ``unmatched``: frames that ought to hold a wand and hold none
  are outliers, as offline).
- :func:`reported_static_stage`: the static stage a finished live calibration reports.
- :func:`camera_coverage`: per camera the wand samples, the covered share of the image
  cells and the cell counts, for the status.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from mocap_calib.core.gates import GateReport
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.matching.sync import StreamSynchronizer, SyncConfig, SyncGroup
from mocap_calib.core.metrics import coverage_grid, static_errors
from mocap_calib.core.observations import UNLABELLED, IntArray, Observations
from mocap_calib.core.pipeline import FRAME_BLOB_RADIUS_PX, PipelineConfig, take_matcher
from mocap_calib.core.refine.optimize import RefineResult
from mocap_calib.core.rematch import frame_marker_pairs, match_frame_off_frame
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
    'is_frame_pair',
    'raw_wand_observations',
    'wand_off_frame',
    'Rows',
    'UnmatchedFrames',
    'RunningCoverage',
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


class UnmatchedFrames:
    """The frames the matcher sent without a valid wand while the wand is collected, and
    their raw blobs: offline :func:`~mocap_calib.core.pipeline.select_wand_take`'s
    second part, so that :func:`~mocap_calib.core.pipeline.wand_stage` counts the same
    frames that ought to hold a wand and hold none (two cameras' blobs swapped).

    A frame is identified by its key (stamp, else frame index) and counts once; at a
    ``stride`` above 1 one is taken only ``stride`` frame indices after the last one
    taken, as the session takes its wand frames, so the share stays that of the take.
    """

    def __init__(self, stride: int) -> None:
        self._stride = int(stride)
        self._frame: dict[int, int] = {}  # key -> frame index
        self._last: int | None = None
        self._rows = Rows(4)  # frame, cam, u, v

    def add(self, key: int, frame_index: int, held: list[tuple[int, Array]]) -> bool:
        """One unmatched frame with the blobs ``held`` for it so far (camera, (N, 2)
        pixels); False when it was taken already or comes too soon after the last."""
        if key in self._frame:
            return False
        if self._last is not None and 0 <= frame_index - self._last < self._stride:
            return False
        self._frame[key] = frame_index
        self._last = frame_index
        for cam_idx, uv in held:
            self.blobs(key, cam_idx, uv)
        return True

    def blobs(self, key: int, cam_idx: int, uv_px: Array) -> bool:
        """One camera's blobs of a frame; True when the frame is one of these."""
        frame = self._frame.get(key)
        if frame is None:
            return False
        n = uv_px.shape[0]
        self._rows.append(np.column_stack([np.full(n, frame), np.full(n, cam_idx), uv_px]))
        return True

    def __len__(self) -> int:
        return len(self._frame)

    def observations(self, camera_names: tuple[str, ...]) -> Observations:
        """Their blobs, sorted by frame and camera."""
        return raw_wand_observations(camera_names, self._rows.rows, None)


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


class RunningCoverage:
    """:func:`camera_coverage` of samples that only grow, counting each sample once: the
    status a session gives twice a second must not scan every sample collected so far
    (at 4 x 240 Hz of raw blobs, 17 ms a status after 150 s, under the node's lock).

    :meth:`update` adds the samples after the last call's; another source (a new
    collection), other cells or fewer samples than before start the counts again.
    """

    def __init__(self) -> None:
        self._source: object = None
        self._cells: tuple[int, int] = (0, 0)
        self._sizes: tuple[tuple[int, int], ...] = ()
        self._n = 0
        self._counts = np.zeros(0, dtype=np.int64)
        self._grids = np.zeros((0, 0, 0), dtype=np.int64)
        self.samples_counted = 0  # sample rows read so far, over every update

    def update(
        self,
        source: object,
        n_rows: int,
        rows_since: Callable[[int], list[Array]],
        image_sizes_px: tuple[tuple[int, int], ...],
        cells: tuple[int, int],
    ) -> tuple[tuple[int, ...], tuple[float, ...], IntArray]:
        """The coverage of ``source``'s first ``n_rows`` rows, as :func:`camera_coverage`
        gives it for all of them.

        Args:
            source: the growing store (compared by identity).
            n_rows: its rows now.
            rows_since: ``rows_since(k)`` -> per camera the (N_c, 2) px points of its rows
                ``k:n_rows``.
            image_sizes_px: (width, height) per camera.
            cells: (cols, rows) of the grid.
        """
        sizes = tuple(image_sizes_px)
        if (
            source is not self._source
            or cells != self._cells
            or sizes != self._sizes
            or n_rows < self._n
        ):
            self._source, self._cells, self._sizes, self._n = source, cells, sizes, 0
            self._counts = np.zeros(len(sizes), dtype=np.int64)
            self._grids = np.zeros((len(sizes), cells[1], cells[0]), dtype=np.int64)
        if n_rows > self._n:
            counts, _, grids = camera_coverage(rows_since(self._n), sizes, cells)
            self._counts += np.asarray(counts, dtype=np.int64)
            self._grids += grids
            self.samples_counted += n_rows - self._n
            self._n = n_rows
        grids = self._grids.copy()
        coverage = tuple(float(np.mean(g > 0)) for g in grids)
        return tuple(int(n) for n in self._counts), coverage, grids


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


def is_frame_pair(
    rig: Rig, uv_px: Array, mask: Array, obj: StaticObject, radius_mm: float
) -> bool:
    """The matched wand (2, C, 2) px / (2, C) mask is two markers of the static frame
    lying in view (:func:`~mocap_calib.core.rematch.frame_marker_pairs`, as offline)."""
    c = len(rig)
    one = WandSamples(
        rig.names,
        np.zeros(1, dtype=np.int64),
        np.asarray(uv_px, dtype=np.float64).reshape(1, 2, c, 2),
        np.asarray(mask, dtype=bool).reshape(1, 2, c),
    )
    return bool(frame_marker_pairs(rig, one, obj.markers_w_mm, radius_mm=radius_mm)[0])


def wand_off_frame(
    rig: Rig,
    held: list[tuple[int, Array]],
    obj: StaticObject,
    pipeline: PipelineConfig,
    wand_length: float,
) -> tuple[Array, Array] | None:
    """The wand (pixels, mask) of one frame's raw blobs ``held`` as (camera, (N, 2) px)
    without the static frame's markers
    (:func:`~mocap_calib.core.rematch.match_frame_off_frame`), or None."""
    cam = np.concatenate([np.full(len(uv), c, dtype=np.int64) for c, uv in held])
    uv = np.concatenate([np.asarray(uv, dtype=np.float64).reshape(-1, 2) for _, uv in held])
    order = np.argsort(cam, kind='stable')
    obs = Observations(
        rig.names,
        np.zeros(cam.size, dtype=np.int64),
        cam[order],
        uv[order],
        np.full(cam.size, UNLABELLED, dtype=np.int64),
    )
    found = match_frame_off_frame(
        rig,
        obs,
        take_matcher(pipeline, pipeline.matcher, wand_length),
        obj.markers_w_mm,
        radius_px=FRAME_BLOB_RADIUS_PX,
        pair_radius_mm=pipeline.rematch.frame_pair_radius * wand_length,
    )
    return None if found is None else (found[0], found[1].astype(np.float64))


def raw_wand_observations(
    camera_names: tuple[str, ...], raw_rows: Array, matched: WandSamples | None
) -> Observations:
    """``(n, 4)`` rows (frame, camera, u, v) of the raw blobs as ``Observations`` sorted by
    frame and camera; a ``matched`` frame without any raw blob gives its matched pixels."""
    have = set(raw_rows[:, 0].astype(np.int64).tolist())
    parts = [raw_rows]
    if matched is not None:
        for i, f in enumerate(matched.frame.tolist()):
            if f in have:
                continue
            k, c = np.nonzero(matched.mask[i])
            parts.append(np.column_stack([np.full(k.size, f), c, matched.uv_px[i][k, c]]))
    allr = np.concatenate(parts)
    allr = allr[np.lexsort((allr[:, 1], allr[:, 0]))]
    return Observations(
        camera_names,
        allr[:, 0].astype(np.int64),
        allr[:, 1].astype(np.int64),
        allr[:, 2:4],
        np.full(allr.shape[0], UNLABELLED, dtype=np.int64),
    )
