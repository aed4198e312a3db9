"""Tracked-ROI detection: each blob measured where the previous frames predict it.

A camera of a motion-capture rig sees the same few markers move a few pixels between
frames. :func:`track_markers` predicts each blob's centre from the last two frames
(constant velocity; a blob first seen stays where it was, in a ROI wider by its
radius), measures it in a ROI around the prediction with the detector's own measurement
and filters (:func:`detector._finish`: the same weighted centroid, area,
circularity, aspect, border, mask and saturation tests), and checks the frame's
``stride`` grid (fast mode's candidate samples) for foreground outside the predicted
ROIs. It falls back to a full fast-mode scan of the frame when

* no frame came before, or the image size, the config or the mask changed;
* a sample of the grid outside the ROIs is above the threshold (a new blob);
* a tracked blob is rejected, split, or found more than ``track_max_shift_px`` from its
  prediction (lost, merged with another, or moving faster than predicted; a blob first
  seen, whose velocity is not known yet, may move up to its half-maximum radius), or two
  are predicted within 2 px of touching (half-maximum discs);
* ``track_rescan_frames`` frames passed since the last full scan (the threshold is the
  last scan's).

Each state says why its frame was a full scan (:attr:`TrackState.scan_cause`, one of
:data:`SCAN_CAUSES`; ``''`` for a tracked frame), so a node or a benchmark can count the
causes. So a frame gives the blobs a full scan gives, with the same centroids, whenever the
tracked blobs stay inside their ROIs; ``bench/bench_detect.py`` measures both on rendered
moving markers. The state is a frozen value: the caller keeps it per camera stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from mocap_calib.core.detection import measure
from mocap_calib.core.detection.config import (
    _WINDOW_MARGIN_PX,
    BoolArray,
    DetectorConfig,
    FloatArray,
    GrayImage,
)
from mocap_calib.core.detection.detector import _finish, detect_markers
from mocap_calib.core.detection.images import to_gray
from mocap_calib.core.detection.measure import _NO_MASK, _Candidates, _limits_of
from mocap_calib.core.detection.results import _NO_REJECTS, Detections
from mocap_calib.core.detection.threshold import _compare_gt, _full_scale
from mocap_calib.core.errors import ConfigError

__all__ = ['SCAN_CAUSES', 'TrackState', 'track_markers']

#: Radius bound of a tracked blob beyond its half-maximum radius (rim below half max), px.
_RIM_PX = 2.0
#: Two tracked blobs whose half-maximum discs come closer than this (px) make a full
#: scan: touching markers are split or rejected as merged there, as in fast mode.
_TOUCH_PX = 2.0
#: Why a frame was a full scan (:attr:`TrackState.scan_cause`): no previous frame; the
#: image size, pixel type, config or mask changed; ``track_rescan_frames`` passed; the
#: last scan kept no threshold (over-exposed); more blobs tracked than ``max_candidates``;
#: foreground on the grid outside the ROIs (a new blob); a tracked blob rejected, split or
#: farther from its prediction than allowed (lost); two blobs about to touch.
SCAN_CAUSES: tuple[str, ...] = (
    'first',
    'changed',
    'rescan',
    'no threshold',
    'too many',
    'new blob',
    'lost',
    'touching',
)
#: The compiled step's statuses (:func:`.kernels.track_frame`) as causes.
_CAUSE_OF_STATUS = {1: 'new blob', 2: 'lost', 3: 'touching'}


@dataclass(frozen=True, slots=True, eq=False)
class TrackState:
    """What :func:`track_markers` carries from one frame of a stream to the next.

    Attributes:
        track: ``(N, 6)`` read-only float64, one row per blob found in the last frame
            (its detections' order): centre ``(u, v)``, displacement per frame ``(du,
            dv)`` (zero for a blob first seen), the radius bound of its next ROI, and
            how far it may be found from its prediction next frame
            (``track_max_shift_px``, or for a blob first seen, whose velocity is not
            known yet, its half-maximum radius if larger), px. One array, so the
            compiled step takes and gives one.
        threshold_dn: The last full scan's threshold.
        shape: ``(H, W)`` of the frames.
        config: The config the state was made with.
        mask: The reflection mask in use (``None`` = none).
        frames_since_scan: Frames since the last full scan (0 = this one was).
        scan_cause: Why the last frame was a full scan (one of :data:`SCAN_CAUSES`), or
            ``''`` when it was tracked.
        dtype: The frames' pixel type (a threshold of mono8 frames means nothing
            on mono16 ones).
    """

    track: FloatArray
    threshold_dn: float
    shape: tuple[int, int]
    config: DetectorConfig
    mask: BoolArray | None
    frames_since_scan: int
    scan_cause: str
    dtype: np.dtype[Any]

    @property
    def scanned(self) -> bool:
        """Whether the last frame was a full scan."""
        return bool(self.scan_cause)

    @property
    def uv_px(self) -> FloatArray:
        """``(N, 2)`` centres found in the last frame."""
        return self.track[:, 0:2]

    @property
    def velocity_px(self) -> FloatArray:
        """``(N, 2)`` displacement per frame (zero for a blob first seen)."""
        return self.track[:, 2:4]

    @property
    def radius_px(self) -> FloatArray:
        """``(N,)`` radius bounds of the next ROIs."""
        return self.track[:, 4]

    @property
    def shift_px(self) -> FloatArray:
        """``(N,)`` how far each blob may be found from its prediction next frame."""
        return self.track[:, 5]

    def after_tracked(
        self,
        track: FloatArray,
        threshold_dn: float,
        config: DetectorConfig,
        mask: BoolArray | None,
    ) -> TrackState:
        """The state after a frame tracked (not scanned) from this one, with its
        ``track`` rows (read-only ``(N, 6)``, as :attr:`track`)."""
        return TrackState(
            track,
            threshold_dn,
            self.shape,
            config,
            mask,
            self.frames_since_scan + 1,
            '',
            self.dtype,
        )


def track_markers(
    image: npt.NDArray[Any],
    config: DetectorConfig,
    previous: TrackState | None = None,
    *,
    encoding: str | None = None,
    mask: BoolArray | None = None,
) -> tuple[Detections, TrackState]:
    """Detect the markers of the next frame of a stream (tracked ROIs, full scan on change).

    Args:
        image: ``(H, W)`` mono8 / mono16, or ``(H, W, 3)`` with ``encoding``.
        config: Detector parameters (any ``mode``: this function tracks).
        previous: The state returned for the previous frame of the same stream, or
            ``None`` for the first.
        encoding: Image encoding; inferred for 2-D arrays.
        mask: ``(H, W)`` bool reflection mask, as for :func:`detect_markers`.

    Returns:
        The detections (as :func:`detect_markers` returns them) and the state for the
        next frame (``scanned`` says whether this frame needed a full scan, ``scan_cause``
        why).

    Raises:
        ObservationError: The image or mask does not have a supported shape / dtype.
        ConfigError: ``config`` is not a :class:`DetectorConfig`.
    """
    if not isinstance(config, DetectorConfig):
        raise ConfigError(f'config must be a DetectorConfig, got {type(config).__name__}')
    gray = to_gray(image, encoding)
    cause = _cause_before(gray, mask, previous, config)
    if not cause:
        assert previous is not None  # (no previous frame is a cause)
        tracked = _tracked_frame(gray, mask, previous, config)
        if not isinstance(tracked, str):
            return tracked
        cause = tracked
    return _full_scan(gray, mask, previous, config, cause)


def _cause_before(
    gray: npt.NDArray[Any],
    mask: BoolArray | None,
    previous: TrackState | None,
    config: DetectorConfig,
) -> str:
    """Why this frame is a full scan before it is looked at (``''``: try tracking it)."""
    if previous is None:
        return 'first'
    if (
        previous.shape != gray.shape
        or previous.config is not config
        or previous.mask is not mask
        or previous.dtype != gray.dtype
    ):
        return 'changed'
    if previous.frames_since_scan + 1 >= config.track_rescan_frames:
        return 'rescan'
    if not math.isfinite(previous.threshold_dn):
        return 'no threshold'
    if previous.track.shape[0] > config.max_candidates:
        return 'too many'
    return ''


def _tracked_frame(
    gray: npt.NDArray[Any], mask: BoolArray | None, previous: TrackState, config: DetectorConfig
) -> tuple[Detections, TrackState] | str:
    """The frame measured at the predicted ROIs, or why it needs a full scan (one of
    :data:`SCAN_CAUSES`)."""
    if measure.COMPILED and previous.track.shape[0]:
        return _tracked_compiled(gray, mask, previous, config)
    predicted = previous.uv_px + previous.velocity_px
    return _tracked_general(gray, mask, predicted, previous, config)


def _tracked_general(
    gray: npt.NDArray[Any],
    mask: BoolArray | None,
    predicted: FloatArray,
    previous: TrackState,
    config: DetectorConfig,
) -> tuple[Detections, TrackState] | str:
    """The tracked frame through the detector's own ``_finish`` (any config, numpy), or
    why it needs a full scan (the compiled step's checks, in its order)."""
    radius = previous.radius_px
    level = previous.threshold_dn
    if predicted.shape[0] > 1:
        gap = np.hypot(
            predicted[:, None, 0] - predicted[None, :, 0],
            predicted[:, None, 1] - predicted[None, :, 1],
        )
        core = radius - (_RIM_PX + previous.shift_px)  # half-maximum radii
        near = gap < core[:, None] + core[None, :] + _TOUCH_PX
        np.fill_diagonal(near, False)
        if near.any():
            return 'touching'
    if _new_foreground(gray, mask, predicted, radius, level, config):
        return 'new blob'
    if predicted.shape[0] == 0:
        det = Detections.empty(threshold_dn=level)
        return det, _state(det, previous.uv_px[:0], previous, config, mask)
    saturation_dn = _full_scale(gray, config)
    det, source = _finish(gray, mask, _Candidates(predicted, radius), level, saturation_dn, config)
    if source is None or source.size != predicted.shape[0] or det.rejected.total:
        return 'lost'
    shift = np.abs(det.uv_px - predicted[source])
    if np.any(shift > previous.shift_px[source, None]):
        return 'lost'
    return det, _state(det, previous.uv_px[source], previous, config, mask)


def _tracked_compiled(
    gray: npt.NDArray[Any],
    mask: BoolArray | None,
    previous: TrackState,
    config: DetectorConfig,
) -> tuple[Detections, TrackState] | str:
    """:func:`_tracked_frame` in one compiled call (:func:`.kernels.track_step`).

    Gives what ``_finish`` gives on the predicted candidates when all of them are kept
    (``test/core/test_detect.py`` checks it); anything else is a full scan. Lean: a
    frame costs one call with six arguments and two arrays back, of which the
    detections and the next state are read-only views.
    """
    params = _step_params(config, gray)
    if params is None:
        return _tracked_general(
            gray, mask, previous.uv_px + previous.velocity_px, previous, config
        )
    status, values, flags = _kernels().track_step(
        gray if gray.flags.c_contiguous else np.ascontiguousarray(gray),
        _NO_MASK if mask is None else mask.view(np.uint8),
        mask is not None,
        previous.track,
        previous.threshold_dn,
        params,
    )
    if status:
        if status == 4:  # a ROI too large for the compiled measurement
            predicted = previous.uv_px + previous.velocity_px
            return _tracked_general(gray, mask, predicted, previous, config)
        return _CAUSE_OF_STATUS[status]
    n = previous.track.shape[0]
    values.setflags(write=False)
    flags.setflags(write=False)
    det = Detections(
        values[: 2 * n].reshape(n, 2),
        values[8 * n : 9 * n],
        values[9 * n :],
        flags[:n],
        flags[n:],
        _NO_REJECTS,
        previous.threshold_dn,
    )
    state = previous.after_tracked(
        values[2 * n : 8 * n].reshape(n, 6), previous.threshold_dn, config, mask
    )
    return det, state


_LAST_PARAMS: tuple[DetectorConfig | None, Any, FloatArray | None] = (None, None, None)


def _step_params(config: DetectorConfig, gray: npt.NDArray[Any]) -> FloatArray | None:
    """:func:`.kernels.step_params` of ``config`` for ``gray``'s pixel type (kept for the
    last pair seen: one config per node), or ``None`` when the compiled step does not
    apply (a refiner other than ``'weighted'``, or ``saturation='plateau'``)."""
    global _LAST_PARAMS
    last_config, last_dtype, params = _LAST_PARAMS
    if last_config is config and last_dtype == gray.dtype:
        return params
    if config.refine != 'weighted' or config.saturation == 'plateau':
        params = None
    else:
        params = _kernels().step_params(
            config.stride,
            config.roi_half_size_px,
            _full_scale(gray, config),
            float(config.weight_k_sigma),
            int(config.border_margin_px),
            _RIM_PX,
            _TOUCH_PX,
            float(config.track_max_shift_px),
            config.roi_half_size_px - _WINDOW_MARGIN_PX - 1.0,
            _limits_of(config),
        )
    _LAST_PARAMS = (config, gray.dtype, params)
    return params


def _kernels() -> ModuleType:
    """The compiled kernels (imported on first use: numba loads only when tracking)."""
    from mocap_calib.core.detection import kernels

    return kernels


def _full_scan(
    gray: npt.NDArray[Any],
    mask: BoolArray | None,
    previous: TrackState | None,
    config: DetectorConfig,
    cause: str,
) -> tuple[Detections, TrackState]:
    """Fast mode over the whole frame; a blob found near a prediction gets its velocity.
    ``cause``: why (one of :data:`SCAN_CAUSES`), kept in the state.

    An over-exposed frame keeps no threshold (NaN), so the next frame is a full scan.
    """
    det = detect_markers(gray, config, mask=mask)
    last = _NO_TRACK if previous is None or previous.shape != gray.shape else previous.track
    if measure.COMPILED:
        track = _kernels().scan_track(
            _read_only(det.uv_px),
            _read_only(det.size_px),
            last,
            _RIM_PX,
            float(config.track_max_shift_px),
        )
    else:
        track = _scan_track(det.uv_px, det.size_px, last, config.track_max_shift_px)
    track.setflags(write=False)
    level = float('nan') if det.rejected.overexposed else det.threshold_dn
    shape = (int(gray.shape[0]), int(gray.shape[1]))
    return det, TrackState(track, float(level), shape, config, mask, 0, cause, gray.dtype)


#: The track of no blobs (read-only, as every state's).
_NO_TRACK: FloatArray = np.zeros((0, 6))
_NO_TRACK.setflags(write=False)


def _read_only(array: FloatArray) -> FloatArray:
    """``array`` as the compiled kernels take a state's arrays: C-contiguous, read-only
    (one compiled version for all; a copy only for arrays not made so)."""
    if array.flags.c_contiguous and not array.flags.writeable:
        return array
    copy = np.ascontiguousarray(array, dtype=np.float64).copy()
    copy.setflags(write=False)
    return copy


def _scan_track(
    uv_px: FloatArray, size_px: FloatArray, last: FloatArray, track_shift_px: float
) -> FloatArray:
    """The ``track (N, 6)`` after a full scan (numpy; :func:`.kernels.scan_track` compiled).

    ``uv_px (N, 2)``, ``size_px (N,)``: the blobs found; ``last (K, 6)``: the previous
    state's track. A blob found within the radius bound of a previous blob's
    prediction, the nearest, that no other blob found is paired with, takes its
    velocity; the others are new (velocity 0, a shift of their half-maximum radius if
    that is larger than ``track_shift_px``).
    """
    n = uv_px.shape[0]
    before = np.full((n, 2), np.nan)
    if n and last.shape[0]:
        predicted = last[:, 0:2] + last[:, 2:4]
        gap = np.hypot(
            uv_px[:, None, 0] - predicted[None, :, 0],
            uv_px[:, None, 1] - predicted[None, :, 1],
        )
        nearest = gap.argmin(axis=1)
        # Within the blob's own radius bound of its prediction: markers are farther
        # apart than that, so the pairing is unambiguous when it is unique.
        near = gap[np.arange(n), nearest] <= last[nearest, 4]
        unique = np.bincount(nearest[near], minlength=predicted.shape[0]) == 1
        near &= unique[nearest]
        before[near] = last[nearest[near], 0:2]
    return _track_of(uv_px, size_px, before, track_shift_px)


def _track_of(
    uv_px: FloatArray, size_px: FloatArray, before_px: FloatArray, track_shift_px: float
) -> FloatArray:
    """``track (N, 6)`` of blobs at ``uv_px (N, 2)`` of half-maximum diameters ``size_px
    (N,)`` that were at ``before_px (N, 2)`` a frame earlier (NaN: new)."""
    velocity = uv_px - before_px
    new = ~np.isfinite(velocity).all(axis=1)
    velocity[new] = 0.0
    half_max_r = 0.5 * size_px
    shift = np.where(new, np.maximum(half_max_r, track_shift_px), track_shift_px)
    track = np.empty((uv_px.shape[0], 6))
    track[:, 0:2] = uv_px
    track[:, 2:4] = velocity
    track[:, 4] = half_max_r + _RIM_PX + shift
    track[:, 5] = shift
    return track


def _state(
    det: Detections,
    before_px: FloatArray,
    previous: TrackState,
    config: DetectorConfig,
    mask: BoolArray | None,
) -> TrackState:
    """The state after a tracked frame's ``det`` (numpy path); ``before_px (N, 2)``: the
    same blobs a frame earlier."""
    track = _track_of(det.uv_px, det.size_px, before_px, config.track_max_shift_px)
    track.setflags(write=False)
    return previous.after_tracked(track, det.threshold_dn, config, mask)


def _new_foreground(
    gray: npt.NDArray[Any],
    mask: BoolArray | None,
    predicted_px: FloatArray,
    radius_px: FloatArray,
    level: float,
    config: DetectorConfig,
) -> bool:
    """Whether a sample of the ``stride`` grid above ``level`` lies outside every window.

    The grid is the one fast mode thresholds, so a blob a full scan would find outside
    the tracked windows (reach: radius bound + the measurement margin) is seen here.
    """
    reach = radius_px + _WINDOW_MARGIN_PX
    step = config.stride
    if measure.COMPILED:
        return bool(
            _kernels().foreground_outside(
                np.ascontiguousarray(gray),
                step,
                float(level),
                predicted_px,
                reach,
                _NO_MASK if mask is None else mask.view(np.uint8),
                mask is not None,
            )
        )
    binary = _compare_gt(cast(GrayImage, np.ascontiguousarray(gray[::step, ::step])), level)
    if mask is not None:
        binary[np.ascontiguousarray(mask[::step, ::step])] = 0
    low = np.floor(predicted_px - reach[:, None]).astype(np.int64)
    high = np.ceil(predicted_px + reach[:, None]).astype(np.int64)
    for (x0, y0), (x1, y1) in zip(low.tolist(), high.tolist(), strict=True):
        binary[
            max(-(-y0 // step), 0) : y1 // step + 1, max(-(-x0 // step), 0) : x1 // step + 1
        ] = 0
    return bool(cv2.countNonZero(binary))
