"""Monitoring a rig while it works: frustums, residuals, covered volume, camera health.

The pure part of the visualizer node (:mod:`mocap_calib.ros.visualizer_node`): the
geometry it draws (camera frustums with distortion, the static object's axes), the
per-camera reprojection residuals of matched frames (a camera bumped since its
calibration shows here first), the cells of the volume the wand has visited, and the
per-camera health that becomes ``/diagnostics``. Levels are those of
``diagnostic_msgs/DiagnosticStatus``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mocap_calib.core.checks import check_field_types
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array, Camera, Rig
from mocap_calib.core.states import State
from mocap_calib.core.static_object import StaticObject

__all__ = [
    'OK',
    'WARN',
    'ERROR',
    'MatchedMarkerLike',
    'MatchedFrameLike',
    'HealthConfig',
    'CameraHealth',
    'frustum_segments_w_mm',
    'object_segments_w_mm',
    'camera_residuals_px',
    'VolumeCoverage',
    'RUN_STATES',
    'starts_new_run',
    'expected_markers',
    'wand_within',
]

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


class MatchedMarkerLike(Protocol):
    """One marker of a matched frame (e.g. an ``io.messages`` MatchedFrameObservation's)."""

    @property
    def position_valid(self) -> bool: ...
    @property
    def position_w_mm(self) -> Array: ...
    @property
    def camera_indices(self) -> Sequence[int] | Array: ...
    @property
    def uv_px(self) -> Array: ...
    @property
    def filled(self) -> Sequence[bool] | Array: ...


class MatchedFrameLike(Protocol):
    """A matched frame: camera names and markers (what ``camera_residuals_px`` reads)."""

    @property
    def camera_names(self) -> Sequence[str]: ...
    @property
    def markers(self) -> Sequence[MatchedMarkerLike]: ...


def frustum_segments_w_mm(cam: Camera, depth_mm: float) -> Array:
    """(8, 2, 3) line segments of the camera's viewing frustum, world mm.

    The four image corners (pixel edges, OpenCV convention) are undistorted and
    back-projected to ``depth_mm`` along the optical axis: four edges from the centre,
    four around the far rectangle.
    """
    w, h = cam.width_px, cam.height_px
    corners_px = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    xy = cam.undistort_to_normalized(corners_px)
    p_cam = np.column_stack([xy * depth_mm, np.full(4, depth_mm)])
    p_w = (p_cam - cam.t_cw_mm) @ cam.R_cw  # R^T (p - t), row-wise
    c = cam.center_w_mm
    segs = [(c, p_w[i]) for i in range(4)] + [(p_w[i], p_w[(i + 1) % 4]) for i in range(4)]
    return np.array(segs, dtype=np.float64)


def object_segments_w_mm(obj: StaticObject) -> Array:
    """(S, 2, 3) segments along each axis of the static object, from the origin out."""
    segs = []
    for axis in obj.axes:
        prev = np.zeros(3)
        for i in axis:
            segs.append((prev, obj.markers_w_mm[i]))
            prev = obj.markers_w_mm[i]
    return np.array(segs, dtype=np.float64).reshape(-1, 2, 3)


def camera_residuals_px(rig: Rig, frame: MatchedFrameLike) -> dict[int, list[float]]:
    """Reprojection distance of every measured blob of a matched frame, px, per rig camera.

    Only markers with a triangulated position count; gap-filled samples and points
    behind the camera are skipped; cameras are mapped by name (a camera the rig lacks is
    ignored). Each camera projects its markers in one call (eq. 1 with distortion, as
    :meth:`~mocap_calib.core.geometry.camera.Camera.project`): the visualizer does this
    for every matched frame, 240 a second.

    Returns:
        rig camera index -> the distances of its blobs, in marker order.
    """
    index = {name: i for i, name in enumerate(rig.names)}
    points: list[Array] = []  # (3,) world mm of the valid markers
    seen: dict[int, tuple[list[int], list[Array]]] = {}  # camera -> (marker, (2,) blob px)
    for m in frame.markers:
        if not m.position_valid:
            continue
        k = len(points)
        points.append(np.asarray(m.position_w_mm, dtype=np.float64))
        for j, ci in enumerate(m.camera_indices):
            if m.filled[j]:
                continue
            c = index.get(frame.camera_names[int(ci)])
            if c is not None:
                ks, uvs = seen.setdefault(c, ([], []))
                ks.append(k)
                uvs.append(m.uv_px[j])
    out: dict[int, list[float]] = {}
    if not seen:
        return out
    all_w_mm = np.stack(points)  # (M, 3)
    for c, (ks, uvs) in seen.items():
        cam = rig.cameras[c]
        X = all_w_mm[ks]  # (n, 3), one row per blob
        front = cam.depth_mm(X) > 0
        if front.any():
            d = cam.project(X[front]) - np.asarray(uvs, dtype=np.float64).reshape(-1, 2)[front]
            out[c] = [float(e) for e in np.hypot(d[:, 0], d[:, 1])]
    return out


class VolumeCoverage:
    """The cells of a cubic grid (world mm) that wand markers have visited.

    Args:
        cell_mm: edge of a cell, mm.
        max_cells: cells kept at most (points in new cells beyond it are not counted).
    """

    def __init__(self, cell_mm: float, max_cells: int = 100_000) -> None:
        if not (math.isfinite(cell_mm) and cell_mm > 0):
            raise ConfigError(f'volume cell must be > 0 mm, got {cell_mm}')
        self.cell_mm = float(cell_mm)
        self.max_cells = int(max_cells)
        self._cells: set[tuple[int, int, int]] = set()

    def add(self, points_w_mm: Array) -> None:
        """Count the cells of (N, 3) points, mm (non-finite points are ignored)."""
        pts = np.asarray(points_w_mm, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        for ijk in np.floor(pts / self.cell_mm).astype(np.int64):
            if len(self._cells) >= self.max_cells:
                return
            self._cells.add((int(ijk[0]), int(ijk[1]), int(ijk[2])))

    def clear(self) -> None:
        """Forget every cell (a new calibration starts)."""
        self._cells.clear()

    def __len__(self) -> int:
        return len(self._cells)

    @property
    def volume_m3(self) -> float:
        """The covered volume, m^3."""
        return len(self._cells) * (self.cell_mm / 1000.0) ** 3

    def centers_w_mm(self) -> Array:
        """(N, 3) centres of the visited cells, mm, in a fixed (sorted) order."""
        if not self._cells:
            return np.zeros((0, 3))
        return (np.array(sorted(self._cells), dtype=np.float64) + 0.5) * self.cell_mm


@dataclass(frozen=True, slots=True)
class HealthConfig:
    """Thresholds of the per-camera diagnostics.

    Attributes:
        stale_after_s: no observations for this long is an ERROR, s.
        max_residual_px: RMS reprojection residual above this is a WARN (x3: ERROR), px.
        window_frames: frames over which blob counts and residuals are taken.
    """

    stale_after_s: float = 2.0
    max_residual_px: float = 2.0
    window_frames: int = 120

    def __post_init__(self) -> None:
        check_field_types(self, 'health parameter')
        if not self.stale_after_s > 0:
            raise ConfigError(f'stale_after_s must be > 0, got {self.stale_after_s}')
        if not self.max_residual_px > 0:
            raise ConfigError(f'max_residual_px must be > 0, got {self.max_residual_px}')
        if not 1 <= self.window_frames <= 100_000:
            raise ConfigError(f'window_frames must be in [1, 100000], got {self.window_frames}')


class CameraHealth:
    """What one camera has delivered recently, and the diagnostic it earns."""

    def __init__(self, config: HealthConfig) -> None:
        self.config = config
        self.last_obs_s: float | None = None
        self.frames = 0
        self.blobs: deque[int] = deque(maxlen=config.window_frames)
        self.residuals: deque[list[float]] = deque(maxlen=config.window_frames)

    def observe(self, now_s: float, n_blobs: int) -> None:
        """One MarkerObservations message with ``n_blobs`` blobs arrived at ``now_s``."""
        self.last_obs_s = now_s
        self.frames += 1
        self.blobs.append(int(n_blobs))

    def add_residuals(self, errors_px: Sequence[float]) -> None:
        """Reprojection distances of this camera's blobs in one matched frame, px."""
        self.residuals.append(list(errors_px))

    def reset_residuals(self) -> None:
        """Forget residuals (a new rig makes the old ones meaningless)."""
        self.residuals.clear()

    @property
    def residual_rms_px(self) -> float:
        """RMS of the residuals in the window, px (NaN without any)."""
        errs = [e for frame in self.residuals for e in frame]
        return float(np.sqrt(np.mean(np.square(errs)))) if errs else math.nan

    def status(self, now_s: float, expected_markers: int) -> tuple[int, str, dict[str, str]]:
        """(level, message, key values) for the diagnostics.

        Args:
            now_s: the current time, s (same clock as :meth:`observe`).
            expected_markers: markers every frame should show now (0: not checked).
        """
        cfg = self.config
        values = {'frames': str(self.frames)}
        problems: list[tuple[int, str]] = []
        if self.last_obs_s is None:
            problems.append((WARN, 'no observations yet'))
        else:
            age = now_s - self.last_obs_s
            values['last_observation_age_s'] = f'{age:.2f}'
            if age > cfg.stale_after_s:
                problems.append((ERROR, f'no observations for {age:.1f} s'))
        if self.blobs:
            median = float(np.median(self.blobs))
            values['markers_per_frame_median'] = f'{median:g}'
            if expected_markers and median < expected_markers:
                problems.append((WARN, f'too few markers: {median:g} per frame, expected '
                                       f'{expected_markers}'))  # fmt: skip
        rms = self.residual_rms_px
        values['residual_rms_px'] = 'n/a' if math.isnan(rms) else f'{rms:.3f}'
        if rms > cfg.max_residual_px:
            level = ERROR if rms > 3 * cfg.max_residual_px else WARN
            problems.append((level, f'high residual: {rms:.2f} px RMS (max '
                                    f'{cfg.max_residual_px:g})'))  # fmt: skip
        if not problems:
            return OK, 'ok', values
        return max(p[0] for p in problems), '; '.join(p[1] for p in problems), values


RUN_STATES: tuple[State, ...] = (
    State.CAPTURING_STATIC,
    State.STATIC_CALIBRATED,
    State.COLLECTING_WAND,
    State.OPTIMISING,
)
"""The calibrator's states of a run under way, in the order a run goes through them."""


def starts_new_run(previous: State, state: State) -> bool:
    """True when the calibrator moving from ``previous`` to ``state`` starts a new run.

    A move into :data:`RUN_STATES` from another state, or back to an earlier run state
    (a new trigger while one ran), is a new run; its covered volume starts empty.
    """
    if state not in RUN_STATES:
        return False
    return previous not in RUN_STATES or RUN_STATES.index(state) < RUN_STATES.index(previous)


def expected_markers(state: State, obj: StaticObject) -> int:
    """Markers every camera frame should show in ``state`` (0: not checked).

    The static object's markers while the static frame is captured, the wand's two while
    the wand is collected.
    """
    if state == State.CAPTURING_STATIC:
        return int(obj.markers_w_mm.shape[0])
    if state == State.COLLECTING_WAND:
        return 2
    return 0


def wand_within(points_w_mm: Array, nominal_mm: float, tol_mm: float) -> bool:
    """True when the first two of (N, 3) wand points are ``nominal_mm`` +- ``tol_mm`` apart.

    False with fewer than two points or no nominal length (0).
    """
    pts = np.asarray(points_w_mm, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 2 or not nominal_mm:
        return False
    return abs(float(np.linalg.norm(pts[0] - pts[1])) - nominal_mm) <= tol_mm
