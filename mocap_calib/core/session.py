"""The live calibration session: a pure state machine the calibrator node drives.

idle -> capturing static frame -> static calibrated (the initial rig is published so the
matcher can work) -> collecting wand frames (target count plus per-camera image
coverage) -> optimising -> validated (gates passed) -> published; ``failed`` keeps the
reason. ``refine`` starts from the current calibration and its stored static samples
(world frame kept, no static capture), or, for a calibration without them (a wand-only
rig), from the rig alone on the wand terms with the world kept by a rigid fit onto it
(:func:`~mocap_calib.core.wand.calibrate.refine_from_rig`); ``static-only`` stops after
the DLT stage; ``wand-only`` needs no static frame and no previous calibration: it
collects the cameras' raw blobs itself (no rig yet, so no matcher), grouped into rig
frames by stamp, and calibrates from the wand alone
(:func:`~mocap_calib.core.wand.calibrate.calibrate_wand_only`; world = the first
camera's optical frame, :attr:`CalibrationSession.world_frame`).

Observations are held in compact growing arrays, not per-message objects. The
optimisation calls the same stages as the offline pipeline: it matches the raw blobs of
the wand frames it collected again with the initial rig, refines, and re-matches them
with each refined rig (:func:`~mocap_calib.core.pipeline.wand_stage`). The raw blobs come
from the cameras' marker topics while the wand is collected (:meth:`add_wand_blobs`); a
frame whose raw blobs never arrived (a session resumed from its file, which logs only the
matched frames) is re-matched from the matched pixels it was collected with.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import cast

import numpy as np

from mocap_calib.core.errors import (
    CalibrationError,
    CancelledError,
    ConfigError,
    MocapCalibError,
    ObservationError,
)
from mocap_calib.core.gates import GateReport
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.core.pipeline import (
    PipelineResult,
    wand_stage,
)
from mocap_calib.core.refine.optimize import Method, RefineResult
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.session_collect import (
    Rows,
    RunningCoverage,
    UnmatchedFrames,
    WandOnlyFrames,
    is_frame_pair,
    optimise_wand_terms,
    raw_wand_observations,
    reported_static_stage,
    wand_off_frame,
)
from mocap_calib.core.session_types import (
    MODES,
    MarkersTaken,
    SessionConfig,
    StatusSnapshot,
    StepKind,
    StepOutcome,
)
from mocap_calib.core.states import State
from mocap_calib.core.static.calibrate import StaticCalibration, calibrate_static
from mocap_calib.core.static_object import StaticObject

__all__ = [
    'State',
    'MODES',
    'SessionConfig',
    'StatusSnapshot',
    'StepOutcome',
    'MarkersTaken',
    'CalibrationSession',
]


class CalibrationSession:
    """One calibration at a time over a fixed, ordered camera list.

    Args:
        camera_names: rig order.
        image_sizes_px: (width, height) per camera.
        obj: the static object.
        config: session settings.
        current: the published calibration and its static samples (for ``refine``; None
            samples: a calibration without a static object, refined on the wand alone).
    """

    def __init__(
        self,
        camera_names: tuple[str, ...],
        image_sizes_px: tuple[tuple[int, int], ...],
        obj: StaticObject,
        config: SessionConfig,
        *,
        current: tuple[Rig, StaticSamples | None] | None = None,
    ) -> None:
        if len(camera_names) != len(image_sizes_px):
            raise ConfigError(f'{len(image_sizes_px)} image sizes for {len(camera_names)} cameras')
        self.camera_names = tuple(camera_names)
        self.image_sizes_px = tuple(image_sizes_px)
        self.obj = obj
        self.config = config
        self.current = current
        self.state = State.IDLE
        self.mode = ''
        self.message = 'idle'
        self._pipeline = config.pipeline
        self._target = config.wand_frames_target
        self._next_config: SessionConfig | None = None
        self._reset()

    def _reset(self) -> None:
        self._static = Rows(4)  # frame, cam, u, v
        self._static_frames: list[set[int]] = [set() for _ in self.camera_names]
        self._wand_uv = Rows(2 * len(self.camera_names) * 2)
        self._wand_mask = Rows(2 * len(self.camera_names))
        self._wand_frame: list[int] = []
        self._wand_kept: dict[int, int] = {}  # blob key (stamp or frame) -> frame kept
        self._wand_stamps: set[int] = set()  # stamps of the wand frames kept
        self.repeated_wand_frames = 0  # frames dropped as taken already (by stamp)
        self._raw = Rows(4)  # frame, cam, u, v of the kept frames
        self._coverage = RunningCoverage()  # the status's cell counts of them
        self._raw_seen: set[tuple[int, int]] = set()
        self._raw_pending: dict[int, list[tuple[int, Array]]] = {}
        self._unmatched = UnmatchedFrames(self.config.wand_frame_stride)
        self._live_err: list[float] = []
        self.frame_pairs_refused = 0  # matched wands that were two markers of the frame
        self._ended = ''  # why the wand collection ended before its target ('' = it did not)
        self.final_wand: WandSamples | None = None
        self.matching: tuple[str, ...] = ()
        self.static_result: StaticCalibration | None = None
        self.initial_rig: Rig | None = None
        self.refined: RefineResult | None = None
        self.gates: GateReport | None = None
        self.world_frame: dict[str, str] | None = None  # None: the static object's
        self._wand_only = WandOnlyFrames(self.camera_names, self.config.wand_frame_stride)

    # -- control -------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        """True while a calibration is under way (a new start is refused)."""
        return self.state in (
            State.CAPTURING_STATIC,
            State.STATIC_CALIBRATED,
            State.COLLECTING_WAND,
            State.OPTIMISING,
        )

    @property
    def collecting(self) -> bool:
        """True while wand frames are collected."""
        return self.state == State.COLLECTING_WAND

    def reconfigure(self, config: SessionConfig) -> bool:
        """New settings (changed parameters): they apply from the next :meth:`start`.

        Returns:
            True when they apply now (idle, failed or published), False when a calibration
            under way keeps its settings and the new ones wait for the next start.
        """
        self._next_config = config
        if self.busy:
            return False
        self._apply_config()
        return True

    def _apply_config(self) -> None:
        if self._next_config is not None:
            self.config, self._next_config = self._next_config, None
            self._pipeline = self.config.pipeline
            self._target = self.config.wand_frames_target

    def start(
        self,
        mode: str,
        *,
        wand_length_mm: float = 0.0,
        target_wand_frames: int = 0,
        method: str = '',
    ) -> None:
        """Begin a calibration (service request fields; 0 / '' = configured value).

        Raises:
            CalibrationError: busy, or ``refine`` without a current calibration.
            ConfigError: unknown mode or method, absurd wand length or frame target.
        """
        if self.busy:
            raise CalibrationError(f'busy: a calibration is {self.state.name.lower()}')
        if mode not in MODES:
            raise ConfigError(f'mode: unknown {mode!r}; choose one of {list(MODES)}')
        if wand_length_mm < 0 or wand_length_mm > 10_000 or not np.isfinite(wand_length_mm):
            raise ConfigError(
                f'wand_length_mm must be in (0, 10000] mm or 0, got {wand_length_mm}'
            )
        if target_wand_frames and not 20 <= target_wand_frames <= 1_000_000:
            raise ConfigError(
                f'target_wand_frames must be in [20, 1000000], got {target_wand_frames}'
            )
        if mode == 'refine' and self.current is None:
            raise CalibrationError('refine needs a current calibration; run a full one first')
        self._apply_config()
        base = self.config.pipeline
        # every other setting as configured (the matcher's gates in wand lengths and the
        # frame rate included: the same matching as offline)
        self._pipeline = replace(
            base,
            method=cast(Method, method or base.method),  # checked by PipelineConfig
            wand_length_mm=wand_length_mm or base.wand_length_mm,
        )
        self._pipeline.resolved_wand_length(self.obj)
        self._target = target_wand_frames or self.config.wand_frames_target
        self._reset()
        self.mode = mode
        if mode == 'refine' and self.current is not None:
            self.initial_rig = self.current[0]
            self.state = State.COLLECTING_WAND
            self.message = 'refine: wave the wand'
        elif mode == 'wand-only':
            self.state = State.COLLECTING_WAND
            self.message = (
                'wand-only: wave the wand through every camera (no static frame; the world '
                "will be the first camera's optical frame)"
            )
        else:
            self.state = State.CAPTURING_STATIC
            self.message = 'capturing the static frame: keep it still'

    def cancel(self) -> None:
        """Stop the current calibration; collected data are dropped."""
        if not self.busy:
            raise CalibrationError(f'nothing to cancel: state {self.state.name.lower()}')
        self.state = State.IDLE
        self.message = 'cancelled'
        self._reset()

    # -- data ----------------------------------------------------------------------

    def add_static(self, cam_idx: int, frame_index: int, uv_px: Array) -> bool:
        """One camera's blobs of one frame while capturing the static frame.

        Returns:
            True when the blobs were taken (False outside the static capture, once the
            camera has ``static_frames`` frames, or for a frame this camera has delivered
            already: a repeated message would weigh twice in the average).

        Raises:
            ObservationError: pixels not (N, 2), not finite or outside the camera's image.
        """
        if self.state != State.CAPTURING_STATIC:
            return False
        if int(frame_index) in self._static_frames[cam_idx]:
            return False
        if len(self._static_frames[cam_idx]) >= self.config.static_frames:
            return False  # this camera has its frames; the wand may already be moving
        self._check_pixels(cam_idx, uv_px, f'static frame {int(frame_index)}')
        rows = np.column_stack(
            [np.full(uv_px.shape[0], frame_index), np.full(uv_px.shape[0], cam_idx), uv_px]
        )
        self._static.append(rows)
        self._static_frames[cam_idx].add(int(frame_index))
        return True

    def _check_pixels(self, cam_idx: int, uv_px: Array, where: str) -> None:
        name = self.camera_names[cam_idx]
        if uv_px.ndim != 2 or uv_px.shape[1] != 2:
            raise ObservationError(f'camera {name!r} {where}: pixels of shape {uv_px.shape}')
        w, h = self.image_sizes_px[cam_idx]
        inside = (uv_px >= -0.5) & (uv_px <= np.array([w - 0.5, h - 0.5]))
        if inside.all():  # the usual case in one pass (a NaN fails both comparisons)
            return
        if not np.all(np.isfinite(uv_px)):
            raise ObservationError(f'camera {name!r} {where}: non-finite centroid')
        if not np.all(inside):
            bad = uv_px[~np.all(inside, axis=1)][0]
            raise ObservationError(
                f'camera {name!r} {where}: centroid ({bad[0]:g}, {bad[1]:g}) outside its '
                f'{w}x{h} image'
            )

    def add_markers(
        self, cam_idx: int, frame_index: int, uv_px: Array, *, stamp_ns: int | None = None
    ) -> MarkersTaken:
        """One camera's blobs of one frame, in any state: into the static capture
        (:meth:`add_static`) or, while the wand is collected, kept for re-matching (or, for
        ``wand-only``, for the start) (:meth:`add_wand_blobs`).

        Raises:
            ObservationError: pixels not (N, 2), not finite or outside the camera's image.
        """
        if self.state == State.COLLECTING_WAND:
            kept = self.add_wand_blobs(cam_idx, frame_index, uv_px, stamp_ns=stamp_ns)
            return 'wand' if kept else ''
        if self.state != State.CAPTURING_STATIC:
            return ''
        if self.add_static(cam_idx, frame_index, uv_px):
            return 'static'
        # a camera with all its frames skips the rest silently
        owes = self.static_frame_count(cam_idx) < self.config.static_frames
        return 'repeat' if owes else ''

    def static_frame_count(self, cam_idx: int) -> int:
        """Frames of the still frame taken so far from camera ``cam_idx``."""
        return len(self._static_frames[cam_idx])

    @property
    def static_ready(self) -> bool:
        """Every camera has ``static_frames`` frames of the still frame."""
        return all(len(f) >= self.config.static_frames for f in self._static_frames)

    def finish_static(self) -> Rig:
        """Label and resect every camera (paper section 2.2); returns the initial rig.

        Raises:
            MocapCalibError: from the static stage (naming the camera); the session fails.
        """
        rows = self._static.rows
        obs = Observations(
            self.camera_names,
            rows[:, 0].astype(np.int64),
            rows[:, 1].astype(np.int64),
            rows[:, 2:4],
            np.full(rows.shape[0], UNLABELLED, dtype=np.int64),
        )
        try:
            self.static_result = calibrate_static(
                obs, self.obj, self.image_sizes_px, config=self._pipeline.static
            )
        except Exception as err:
            self._fail(str(err))
            raise
        self.initial_rig = self.static_result.rig
        if self.mode == 'static-only':
            self.state = State.VALIDATED
            self.message = 'static calibration done'
        else:
            self.state = State.COLLECTING_WAND
            self.message = 'static frame calibrated: detach the Z axis and wave the wand'
        return self.initial_rig

    def add_wand(
        self,
        frame_index: int,
        uv_px: Array,
        mask: Array,
        length_mm: float | None,
        *,
        stamp_ns: int | None = None,
    ) -> bool:
        """One matched wand frame: (2, C, 2) pixels and (2, C) measured mask.

        A frame is identified by ``stamp_ns`` when given: one whose stamp was taken
        already is dropped (counted in :attr:`repeated_wand_frames`), so a restarted
        replay or matcher, whose frame indices start again, counts no frame twice. A
        restarted camera gives new stamps: its frames count.

        Returns:
            True when the frame was taken (collecting, both markers in >= 2 cameras, not
            taken before, and ``wand_frame_stride`` frames after the last one taken).

        Raises:
            ObservationError: shapes do not fit the rig, or a measured pixel is not finite
                or outside its camera's image.
        """
        if self.state != State.COLLECTING_WAND or self.wand_ready:
            return False  # exactly the target: what arrives before optimising is not kept
        c_count = len(self.camera_names)
        if uv_px.shape != (2, c_count, 2) or mask.shape != (2, c_count):
            raise ObservationError(
                f'wand frame {int(frame_index)}: pixels {uv_px.shape} and mask {mask.shape}, '
                f'expected (2, {c_count}, 2) and (2, {c_count})'
            )
        for c in range(c_count):
            self._check_pixels(
                c, uv_px[:, c][mask[:, c].astype(bool)], f'wand frame {int(frame_index)}'
            )
        if not np.all(mask.sum(axis=1) >= 2):
            return False
        if stamp_ns is not None and int(stamp_ns) in self._wand_stamps:
            self.repeated_wand_frames += 1
            return False
        key = int(stamp_ns) if stamp_ns is not None else int(frame_index)
        if self._frame_pair(uv_px, mask):
            # two markers of the frame lying in view: the wand of this frame's blobs
            # without them, if there is one (as offline: select_wand_frames)
            again = self._off_frame(key)
            if again is None:
                self.frame_pairs_refused += 1
                # no wand but the frame's markers: unmatched, as offline (select_wand_take)
                self._unmatched.add(key, int(frame_index), self._raw_pending.pop(key, []))
                return False
            uv_px, mask = again
        last = self._wand_frame[-1] if self._wand_frame else None
        if last is not None and 0 <= int(frame_index) - last < self.config.wand_frame_stride:
            return False  # too soon after the last frame kept (a restarted count is kept)
        self._wand_uv.append(uv_px.reshape(1, -1))
        self._wand_mask.append(mask.reshape(1, -1).astype(np.float64))
        self._wand_frame.append(int(frame_index))
        self._wand_kept[key] = int(frame_index)
        if stamp_ns is not None:
            self._wand_stamps.add(int(stamp_ns))
        for cam_idx, uv in self._raw_pending.pop(key, []):
            self._store_raw(cam_idx, int(frame_index), uv)
        if length_mm is not None and np.isfinite(length_mm):
            self._live_err.append(abs(length_mm - self._pipeline.resolved_wand_length(self.obj)))
            del self._live_err[:-120]
        return True

    def _frame_pair(self, uv_px: Array, mask: Array) -> bool:
        if self.initial_rig is None:
            return False
        radius = self._pipeline.rematch.frame_pair_radius * self.wand_length_mm
        return is_frame_pair(self.initial_rig, uv_px, mask, self.obj, radius)

    def _off_frame(self, key: int) -> tuple[Array, Array] | None:
        held = self._raw_pending.get(key, [])
        if not held or self.initial_rig is None:
            return None
        return wand_off_frame(
            self.initial_rig, held, self.obj, self._pipeline, self.wand_length_mm
        )

    def add_unmatched(self, frame_index: int, *, stamp_ns: int | None = None) -> bool:
        """A frame the matcher sent without a valid wand while the wand is collected: its
        raw blobs are kept, and :meth:`optimise` counts it as an outlier when it ought to
        hold a wand and holds none with the refined rig either (as offline, see
        :func:`~mocap_calib.core.pipeline.wand_stage`'s ``unmatched``).

        Returns:
            True when the frame was taken (collecting, not taken before, not a kept wand
            frame, ``wand_frame_stride`` after the last unmatched one).
        """
        if self.state != State.COLLECTING_WAND or self.wand_ready or self.mode == 'wand-only':
            return False
        key = int(stamp_ns) if stamp_ns is not None else int(frame_index)
        if key in self._wand_kept:
            return False
        return self._unmatched.add(key, int(frame_index), self._raw_pending.pop(key, []))

    _PENDING_FRAMES = 512

    def add_wand_blobs(
        self, cam_idx: int, frame_index: int, uv_px: Array, *, stamp_ns: int | None = None
    ) -> bool:
        """One camera's raw blobs of one frame while the wand is collected.

        Kept for the frames :meth:`add_wand` keeps (the rest are held for the last
        ``_PENDING_FRAMES`` frames, as a matched frame comes after its blobs): the
        optimisation matches them again with each refined rig. Blobs and matched frames
        are paired by ``stamp_ns`` when both give it (the matcher numbers the frames it
        releases itself), else by ``frame_index``.

        Returns:
            True when the blobs were kept or held (False outside the wand collection,
            or a camera-frame delivered already).

        Raises:
            ObservationError: pixels not (N, 2), not finite or outside the camera's image.
        """
        if self.state != State.COLLECTING_WAND:
            return False
        f = int(stamp_ns) if stamp_ns is not None else int(frame_index)
        if (cam_idx, f) in self._raw_seen:
            return False
        self._check_pixels(cam_idx, uv_px, f'wand frame {int(frame_index)}')
        if self.mode == 'wand-only':
            if self.wand_ready:
                return False
            self._raw_seen.add((cam_idx, f))
            for c, frame, uv in self._wand_only.push(
                cam_idx, frame_index, uv_px, stamp_ns, full=self.wand_ready
            ):
                self._store_raw(c, frame, uv)
            return True
        self._raw_seen.add((cam_idx, f))
        if f in self._wand_kept:
            self._store_raw(cam_idx, self._wand_kept[f], uv_px)
            return True
        if self._unmatched.blobs(f, cam_idx, np.array(uv_px, dtype=np.float64)):
            return True
        self._raw_pending.setdefault(f, []).append((cam_idx, np.array(uv_px, dtype=np.float64)))
        if len(self._raw_pending) > self._PENDING_FRAMES:
            for old in sorted(self._raw_pending)[: len(self._raw_pending) - self._PENDING_FRAMES]:
                for c, _ in self._raw_pending.pop(old):
                    self._raw_seen.discard((c, old))
        return True

    def _store_raw(self, cam_idx: int, frame_index: int, uv_px: Array) -> None:
        rows = np.empty((uv_px.shape[0], 4))
        rows[:, 0] = frame_index
        rows[:, 1] = cam_idx
        rows[:, 2:] = uv_px
        self._raw.append(rows)

    def wand_observations(self) -> Observations:
        """The raw blobs of the collected wand frames (rig camera order), frame by frame:
        those the cameras sent, or for a frame without any, its matched pixels."""
        matched = None if self.mode == 'wand-only' else self.wand_samples()
        return raw_wand_observations(self.camera_names, self._raw.rows, matched)

    def start_parameters(self) -> dict[str, object]:
        """What :meth:`start` was given, for the session file (JSON-serialisable)."""
        return {
            'mode': self.mode,
            'cameras': list(self.camera_names),
            'method': self._pipeline.method,
            'wand_length_mm': self._pipeline.wand_length_mm or 0.0,
            'target_wand_frames': self._target,
        }

    def resume(
        self,
        parameters: dict[str, object],
        static: Sequence[tuple[int, int, Array]],
        wand: Sequence[tuple[int, Array, Array, float | None, int | None]],
    ) -> None:
        """Rebuild an interrupted session from its session file (see ``io.session_log``).

        The records are replayed in their original order, so the result equals that of
        the uninterrupted session. Wand records carry their frame's stamp (None in files
        written before stamps were recorded, or for a frame without one): a frame that
        arrives again after the restart is dropped (:meth:`add_wand`), and the raw blobs
        sent again for it are paired with it by that stamp.

        Raises:
            ConfigError: the file belongs to a different camera list, or its start
                parameters are malformed.
            ObservationError: a record does not fit the rig (camera index, pixels).
        """
        cameras = parameters.get('cameras')
        if not isinstance(cameras, list) or cameras != list(self.camera_names):
            raise ConfigError(
                f'session file cameras {cameras!r} differ from {list(self.camera_names)}'
            )
        try:
            mode = parameters['mode']
            wand_length_mm = float(parameters.get('wand_length_mm') or 0.0)  # type: ignore[arg-type]
            target = int(parameters.get('target_wand_frames') or 0)  # type: ignore[call-overload]
            method = parameters.get('method') or ''
            if not isinstance(mode, str) or not isinstance(method, str):
                raise TypeError('mode and method must be strings')
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            raise ConfigError(
                f'session file: malformed start parameters {parameters}: {err}'
            ) from err
        self.start(mode, wand_length_mm=wand_length_mm, target_wand_frames=target, method=method)
        for cam_idx, frame_index, uv in static:
            if not 0 <= cam_idx < len(self.camera_names):
                raise ObservationError(
                    f'session file: static record of camera index {cam_idx}, the rig has '
                    f'{len(self.camera_names)} cameras'
                )
            self.add_static(cam_idx, frame_index, uv)
        if self.state == State.CAPTURING_STATIC and self.static_ready and wand:
            self.finish_static()
        for frame_index, uv, mask, length, stamp_ns in wand:
            self.add_wand(frame_index, uv, mask, length, stamp_ns=stamp_ns)
        self.message = f'resumed: {self.message}'

    @property
    def wand_ready(self) -> bool:
        """The target count of valid wand frames is in, or the collection was ended."""
        return self._collected >= self._target or bool(self._ended)

    @property
    def _collected(self) -> int:
        """Wand frames collected: matched frames, or raw frames for ``wand-only``."""
        return self._wand_only.kept if self.mode == 'wand-only' else len(self._wand_frame)

    def end_collection(self, reason: str) -> bool:
        """End the wand collection before its target (the recorded take ended, or the
        collection timed out): :meth:`optimise` then works on what was collected, if the
        gates on the collected samples allow it.

        Args:
            reason: why, for the messages (e.g. ``'the wand take ended at frame 1029'``).

        Returns:
            True when it ended the collection (False outside it, or when already ended).
        """
        if self.state != State.COLLECTING_WAND or self.wand_ready:
            return False
        self._ended = reason
        self.message = f'{reason}: {self._collected} of {self._target} wand frames collected'
        return True

    def collection_shortfall(self) -> list[str]:
        """What the collected wand samples lack against the gate on samples (per camera)
        and the 20 frames any optimisation needs; empty when nothing is short. Coverage is
        left to the gates after optimising: ``min_coverage`` judges the image region the
        collected volume reaches, which needs the refined rig (the image coverage of the
        status is a warning; compared with ``min_coverage`` it refused a take that ended
        early with 348 good frames whose 600 would have passed)."""
        snap = self.snapshot()
        short = []
        if snap.wand_frames < 20:
            short.append(f'{snap.wand_frames} wand frames < 20')
        for name, n in zip(self.camera_names, snap.wand_sample_counts, strict=True):
            if n < snap.min_samples_per_camera:
                short.append(f'camera {name!r}: {n} wand samples < {snap.min_samples_per_camera}')
        return short

    def wand_samples(self) -> WandSamples:
        """The collected wand frames."""
        c = len(self.camera_names)
        f = len(self._wand_frame)
        return WandSamples(
            self.camera_names,
            np.array(self._wand_frame, dtype=np.int64),
            self._wand_uv.rows.reshape(f, 2, c, 2),
            self._wand_mask.rows.reshape(f, 2, c) > 0.5,
        )

    def step(self) -> StepOutcome:
        """Run the stage that is due, if any: the static calibration once every camera
        has its frames, the optimisation once the wand collection is complete (or ended).

        Never raises: an error fails the session and is the outcome (``failed``; a bug,
        not a :class:`~mocap_calib.core.errors.MocapCalibError`, with ``internal``).
        """
        try:
            if self.state == State.CAPTURING_STATIC and self.static_ready:
                rig = self.finish_static()
                if self.mode == 'static-only':  # validated: the static rig is the result
                    return StepOutcome('done', self.message, rig, self.result())
                return StepOutcome('initial', self.message, rig)
            if self.state == State.COLLECTING_WAND and self.wand_ready:
                refined, gates = self.optimise()
                kind: StepKind = 'done' if gates.passed else 'candidate'
                message = f'{refined.method}: {gates.summary()}'
                return StepOutcome(kind, message, refined.rig, self.result())
        except MocapCalibError as err:
            if self.state != State.FAILED:
                self._fail(str(err))
            return StepOutcome('failed', f'calibration failed: {err}')
        except Exception as err:  # a bug fails this calibration, not the caller
            if self.state != State.FAILED:
                self._fail(f'internal error: {type(err).__name__}: {err}')
            text = f'calibration failed (internal error): {err!r}'
            return StepOutcome('failed', text, internal=True)
        return StepOutcome('none')

    def optimise(self) -> tuple[RefineResult, GateReport]:
        """Match, refine and re-match the collected frames, evaluate the gates (the same
        stage as offline: :func:`~mocap_calib.core.pipeline.wand_stage`).

        Raises:
            CalibrationError: wrong state or the refinement failed (the session fails).
        """
        wand_only = self.mode == 'wand-only'
        if self.state != State.COLLECTING_WAND or (self.initial_rig is None and not wand_only):
            raise CalibrationError(f'cannot optimise in state {self.state.name.lower()}')
        if wand_only:  # the frames still waiting for a camera
            for c, frame, uv in self._wand_only.flush(full=self.wand_ready):
                self._store_raw(c, frame, uv)
        if self._ended and (short := self.collection_shortfall()):
            self._fail(
                f'{self._ended} with {self._collected} of {self._target} wand frames, '
                'too few to optimise: ' + '; '.join(short)
            )
            raise CalibrationError(self.message)
        static_samples = self.static_samples()
        self.state = State.OPTIMISING
        self.message = f'optimising ({self._pipeline.method}) on {self._collected} wand frames'
        if wand_only or static_samples is None or self.initial_rig is None:
            return self._optimise_wand_terms()
        try:
            stage = wand_stage(
                self.initial_rig,
                static_samples,
                self.wand_observations(),
                self.obj,
                self._pipeline.resolved_wand_length(self.obj),
                self._pipeline,
                static_this_run=self.static_result is not None,
                unmatched=self._unmatched.observations(self.camera_names),
            )
        except CancelledError:
            raise
        except Exception as err:
            self._fail(str(err))
            raise
        result, gates = stage.refined, stage.gates
        self.final_wand = stage.wand
        self.matching = stage.rematch.history
        self.refined, self.gates = result, gates
        if gates.passed:
            self.state = State.VALIDATED
            self.message = gates.summary()
        else:
            self._fail(gates.summary())
        return result, gates

    def _optimise_wand_terms(self) -> tuple[RefineResult, GateReport]:
        """``wand-only``, or ``refine`` of a calibration without static samples
        (:func:`~mocap_calib.core.session_collect.optimise_wand_terms`)."""
        try:
            out = optimise_wand_terms(
                self.mode == 'wand-only',
                self.wand_observations(),
                self.image_sizes_px,
                self._pipeline.resolved_wand_length(self.obj),
                self._pipeline,
                self.initial_rig,
            )
        except CancelledError:
            raise
        except Exception as err:
            self._fail(str(err))
            raise
        self.initial_rig, self.world_frame = out.initial_rig, out.world_frame
        self.refined, self.final_wand, self.gates = out.refined, out.wand, out.gates
        self.matching = ()
        if out.gates.passed:
            self.state = State.VALIDATED
            self.message = out.gates.summary()
        else:
            self._fail(out.gates.summary())
        return out.refined, out.gates

    @property
    def wand_length_mm(self) -> float:
        """The calibration wand's length of this calibration (request, config or frame), mm."""
        return self._pipeline.resolved_wand_length(self.obj)

    def result(self) -> PipelineResult:
        """The finished calibration, packaged as the offline pipeline returns it.

        What ``errors.json`` and the report are written from: the refinement, its gates
        and the collected wand samples, or the static stage alone (``static-only``). In
        ``refine`` mode the static stage is the current calibration on its stored samples.
        No validation takes (the live graph has none).

        Raises:
            CalibrationError: nothing is finished yet.
        """
        static = reported_static_stage(
            self.static_result, self.initial_rig, self.current, self.mode == 'wand-only', self.obj
        )
        if static is None:
            raise CalibrationError(f'no calibration to report in state {self.state.name.lower()}')
        if self.refined is not None:
            return PipelineResult(
                rig=self.refined.rig,
                method=self.refined.method,
                static=static,
                wand=self.final_wand if self.final_wand is not None else self.wand_samples(),
                refined=self.refined,
                gates=self.gates,
                validation=(),
                timings_s={'refinement': self.refined.time_s},
                matching=self.matching,
                unit=self._pipeline.gates.unit,
            )
        if self.mode != 'static-only' or self.static_result is None:
            raise CalibrationError(f'no calibration to report in state {self.state.name.lower()}')
        return PipelineResult(
            rig=static.rig,
            method='dlt',
            static=static,
            wand=None,
            refined=None,
            gates=None,
            validation=(),
            timings_s={},
            unit=self._pipeline.gates.unit,
        )

    def static_samples(self) -> StaticSamples | None:
        """The static samples of this calibration: its static capture's, or in ``refine``
        mode those stored with the current calibration; None without a static object
        (``wand-only``, or a refined wand-only rig)."""
        if self.static_result is not None:
            return self.static_result.samples
        if self.current is not None and self.mode != 'wand-only':
            return self.current[1]
        return None

    def mark_published(self, rig: Rig) -> None:
        """``rig`` (the result) has been written and published: it becomes the current
        calibration (what ``refine`` starts from, with this calibration's static samples)."""
        self.current = (rig, self.static_samples())
        self.state = State.PUBLISHED
        self.message = 'published: ' + self.message

    def _fail(self, reason: str) -> None:
        self.state = State.FAILED
        self.message = reason

    # -- status --------------------------------------------------------------------

    def _raw_since(self, k: int) -> list[Array]:
        """Per camera, the (N_c, 2) px of the raw blob rows ``k:`` kept so far."""
        raw = self._raw.rows[k:]
        return [raw[raw[:, 1] == i, 2:4] for i in range(len(self.camera_names))]

    def _wand_since(self, k: int) -> list[Array]:
        """Per camera, the (N_c, 2) px measured in the wand frames ``k:`` kept so far."""
        c = len(self.camera_names)
        uv = self._wand_uv.rows[k:].reshape(-1, 2, c, 2)
        mask = self._wand_mask.rows[k:].reshape(-1, 2, c) > 0.5
        return [uv[:, :, i][mask[:, :, i]] for i in range(c)]

    def snapshot(self) -> StatusSnapshot:
        """Per-camera counts, coverage and progress for the status topic."""
        c = len(self.camera_names)
        static_counts = tuple(len(f) for f in self._static_frames)
        f = self._collected
        gates = self._pipeline.gates
        cols, rows = gates.coverage_cells
        # the samples added since the last status only (RunningCoverage)
        if f and self.mode == 'wand-only':  # the raw blobs of the kept frames
            source, n_rows, since = self._raw, len(self._raw), self._raw_since
        elif f:
            source, n_rows, since = self._wand_uv, len(self._wand_uv), self._wand_since
        else:
            source, n_rows, since = None, 0, self._raw_since
        counts, coverage, grids = self._coverage.update(
            source, n_rows, since, self.image_sizes_px, (cols, rows)
        )
        if self.state == State.CAPTURING_STATIC:
            progress = min(1.0, min(static_counts) / self.config.static_frames) if c else 0.0
        elif self.state == State.COLLECTING_WAND:
            progress = min(1.0, f / self._target)
        elif self.state in (State.VALIDATED, State.PUBLISHED):
            progress = 1.0
        else:
            progress = 0.0
        live = float(np.mean(self._live_err)) if self._live_err else float('nan')
        if self.state in (State.VALIDATED, State.PUBLISHED) and self.refined is not None:
            # the collected frames under the refined rig, not the rig they were matched with
            live = float(self.refined.after.wand_length_mm.mean)
        return StatusSnapshot(
            state=self.state,
            mode=self.mode,
            camera_names=self.camera_names,
            static_marker_counts=static_counts,
            wand_sample_counts=counts,
            coverage_fraction=coverage,
            wand_frames=f,
            wand_frames_target=self._target,
            progress=progress,
            live_wand_length_error_mm=live,
            message=self.message,
            coverage_cols=cols,
            coverage_rows=rows,
            coverage_cells=tuple(int(n) for n in grids.ravel()),
            min_samples_per_camera=int(gates.min_samples_per_camera),
            min_coverage=float(gates.min_coverage),
        )
