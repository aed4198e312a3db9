"""Pinhole camera with skew and plumb_bob distortion, and the rig (an ordered camera list).

Conventions (ARCHITECTURE.md, "File contracts"):
- world frame = the static three-axis frame, millimetres;
- ``x_cam = R_cw @ X_w + t_cw_mm`` (world -> camera), camera looks along +z;
- normalised coordinates ``x = x_cam / z``; distortion is OpenCV's plumb_bob
  ``[k1, k2, p1, p2, k3]`` applied in normalised coordinates;
- pixels: ``u = fx x_d + s y_d + cx``, ``v = fy y_d + cy``, origin at the centre of the
  top-left pixel (OpenCV convention).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

from mocap_calib.core.errors import ConfigError

__all__ = [
    'Array',
    'Camera',
    'Rig',
    'distort_normalized',
    'plumb_bob',
    'plumb_bob_jacobian',
    'undistort_normalized',
    'rotation_from_rvec',
    'rvec_from_rotation',
]

Array: TypeAlias = npt.NDArray[np.float64]

_UNDISTORT_MAX_ITER = 50
_UNDISTORT_TOL = 1e-15


def _frozen_array(value: npt.ArrayLike, shape: tuple[int, ...], what: str) -> Array:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise ConfigError(f'{what}: expected shape {shape}, got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f'{what}: contains NaN or inf: {arr.ravel().tolist()}')
    arr.setflags(write=False)
    return arr


def plumb_bob(x: Any, y: Any, k1: Any, k2: Any, p1: Any, p2: Any, k3: Any) -> tuple[Any, Any]:
    """The plumb_bob distortion of ideal normalised ``(x, y)`` (OpenCV; paper eq. 4-5).

    The one place the polynomial is written. Element by element, so the arguments are
    floats or arrays that broadcast: the numpy paths pass arrays, and the compiled kernels
    (``geometry/kernels``, ``refine/kernels``) inline this very function
    (``numba.njit(inline='always')``), so compiled and numpy agree to the last bit.
    (numba's cache does not see a change here, only in the kernel's own file: ``./run``
    drops the cached kernels when this file changes.)

    Returns:
        ``(xd, yd)``, distorted normalised coordinates of the shape of ``x``.
    """
    xx = x * x
    yy = y * y
    xy2 = 2.0 * x * y
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * xx)
    yd = y * radial + p1 * (r2 + 2.0 * yy) + p2 * xy2
    return xd, yd


def plumb_bob_jacobian(
    x: Any, y: Any, k1: Any, k2: Any, p1: Any, p2: Any, k3: Any
) -> tuple[Any, Any, Any]:
    """d(xd, yd) / d(x, y) of :func:`plumb_bob` (element by element, as it is).

    Returns:
        ``(d00, d01, d11)``: the symmetric 2 x 2 Jacobian ``[[d00, d01], [d01, d11]]``.
    """
    xx = x * x
    yy = y * y
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    d00 = radial + 2.0 * xx * dr + 2.0 * p1 * y + 6.0 * p2 * x
    d01 = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
    d11 = radial + 2.0 * yy * dr + 6.0 * p1 * y + 2.0 * p2 * x
    return d00, d01, d11


def distort_normalized(xy: Array, dist: Array) -> Array:
    """Apply plumb_bob distortion in normalised coordinates (:func:`plumb_bob`).

    Args:
        xy: (N, 2) ideal normalised coordinates.
        dist: (5,) ``[k1, k2, p1, p2, k3]``, or (N, 5) one row per point.

    Returns:
        (N, 2) distorted normalised coordinates.
    """
    xd, yd = plumb_bob(xy[:, 0], xy[:, 1], *np.asarray(dist).T)
    return np.stack([xd, yd], axis=1)


def undistort_normalized(xy_d: Array, dist: Array) -> Array:
    """Invert :func:`distort_normalized` by Newton iteration to machine precision.

    Args:
        xy_d: (N, 2) distorted normalised coordinates.
        dist: (5,) ``[k1, k2, p1, p2, k3]``, or (N, 5) one row per point (points of
            several cameras inverted in one pass).

    Returns:
        (N, 2) ideal normalised coordinates ``xy`` with ``distort(xy) == xy_d``.
    """
    if not np.any(dist):
        return np.array(xy_d, dtype=np.float64)
    coefficients = np.asarray(dist).T
    xy = np.array(xy_d, dtype=np.float64)
    for _ in range(_UNDISTORT_MAX_ITER):
        x = xy[:, 0]
        y = xy[:, 1]
        xd, yd = plumb_bob(x, y, *coefficients)
        d00, d01, d11 = plumb_bob_jacobian(x, y, *coefficients)
        fx = xd - xy_d[:, 0]
        fy = yd - xy_d[:, 1]
        det = d00 * d11 - d01 * d01
        dx = (d11 * fx - d01 * fy) / det
        dy = (-d01 * fx + d00 * fy) / det
        xy[:, 0] -= dx
        xy[:, 1] -= dy
        if float(np.max(np.abs(dx) + np.abs(dy), initial=0.0)) < _UNDISTORT_TOL:
            break
    return xy


def rotation_from_rvec(rvec: Array) -> Array:
    """Rodrigues' formula: rotation vector (3,) rad -> rotation matrix (3, 3)."""
    theta = float(np.linalg.norm(rvec))
    if theta < 1e-12:
        wx, wy, wz = rvec
        return np.asarray(np.eye(3) + np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]]))
    k = rvec / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * (kx @ kx))


def rvec_from_rotation(R: Array) -> Array:
    """Inverse of :func:`rotation_from_rvec` for a proper rotation (3, 3) -> (3,) rad."""
    cos_t = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-8:
        return np.asarray(0.5 * w)
    if np.pi - theta < 1e-6:
        # Near pi: axis from the symmetric part.
        B = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        i = int(np.argmax(axis))
        axis = B[:, i] / np.sqrt(B[i, i])
        if np.dot(axis, w) < 0:
            axis = -axis
        return np.asarray(axis * theta)
    return np.asarray(w * (theta / (2.0 * np.sin(theta))))


@dataclass(frozen=True, slots=True)
class Camera:
    """One calibrated camera. Arrays are read-only; use :meth:`replace` for a changed copy.

    Attributes:
        name: unique camera name (e.g. ``cam0``).
        width_px, height_px: image size.
        K: (3, 3) intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, px.
        dist: (5,) plumb_bob ``[k1, k2, p1, p2, k3]`` in normalised coordinates.
        R_cw: (3, 3) rotation world -> camera, det +1.
        t_cw_mm: (3,) translation world -> camera, mm.
    """

    name: str
    width_px: int
    height_px: int
    K: Array
    dist: Array
    R_cw: Array
    t_cw_mm: Array

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError('camera name must not be empty')
        if self.width_px <= 0 or self.height_px <= 0:
            raise ConfigError(
                f'camera {self.name!r}: image size must be positive, got '
                f'{self.width_px}x{self.height_px}'
            )
        object.__setattr__(self, 'K', _frozen_array(self.K, (3, 3), f'camera {self.name!r} K'))
        object.__setattr__(
            self, 'dist', _frozen_array(self.dist, (5,), f'camera {self.name!r} distortion')
        )
        object.__setattr__(
            self, 'R_cw', _frozen_array(self.R_cw, (3, 3), f'camera {self.name!r} rotation')
        )
        object.__setattr__(
            self, 't_cw_mm', _frozen_array(self.t_cw_mm, (3,), f'camera {self.name!r} translation')
        )
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ConfigError(
                f'camera {self.name!r}: focal lengths must be positive, got '
                f'fx={self.K[0, 0]:g}, fy={self.K[1, 1]:g}'
            )
        if abs(np.linalg.det(self.R_cw) - 1.0) > 1e-6:
            raise ConfigError(
                f'camera {self.name!r}: rotation is not proper (det={np.linalg.det(self.R_cw):g})'
            )

    def replace(self, **changes: object) -> Camera:
        """A copy with the given fields changed (validated again)."""
        fields = {
            'name': self.name,
            'width_px': self.width_px,
            'height_px': self.height_px,
            'K': self.K,
            'dist': self.dist,
            'R_cw': self.R_cw,
            't_cw_mm': self.t_cw_mm,
        }
        fields.update(changes)
        return Camera(**fields)  # type: ignore[arg-type]

    @property
    def center_w_mm(self) -> Array:
        """(3,) camera centre in world coordinates, mm: ``-R^T t``."""
        return np.asarray(-self.R_cw.T @ self.t_cw_mm, dtype=np.float64)

    @property
    def projection(self) -> Array:
        """(3, 4) linear projection ``K [R | t]`` (ignores distortion; paper eq. 3)."""
        return np.asarray(self.K @ np.hstack([self.R_cw, self.t_cw_mm[:, None]]))

    def to_camera_frame(self, points_w_mm: Array) -> Array:
        """(N, 3) world points -> (N, 3) camera-frame points, mm."""
        return np.asarray(points_w_mm @ self.R_cw.T + self.t_cw_mm)

    def project(self, points_w_mm: Array) -> Array:
        """Project world points to distorted pixels (matches ``cv2.projectPoints``).

        Args:
            points_w_mm: (N, 3) world points, mm. Points must be in front (z > 0).

        Returns:
            (N, 2) pixel coordinates ``(u, v)``.
        """
        pc = self.to_camera_frame(np.asarray(points_w_mm, dtype=np.float64).reshape(-1, 3))
        xy = pc[:, :2] / pc[:, 2:3]
        return self.normalized_to_pixels(distort_normalized(xy, self.dist))

    def depth_mm(self, points_w_mm: Array) -> Array:
        """(N,) depth along the optical axis of world points, mm (negative = behind)."""
        return np.asarray(self.to_camera_frame(points_w_mm)[:, 2])

    def normalized_to_pixels(self, xy_d: Array) -> Array:
        """(N, 2) distorted normalised coordinates -> (N, 2) pixels through K."""
        K = self.K
        u = K[0, 0] * xy_d[:, 0] + K[0, 1] * xy_d[:, 1] + K[0, 2]
        v = K[1, 1] * xy_d[:, 1] + K[1, 2]
        return np.stack([u, v], axis=1)

    def pixels_to_distorted_normalized(self, uv_px: Array) -> Array:
        """(N, 2) pixels -> (N, 2) distorted normalised coordinates through K^-1."""
        K = self.K
        y = (uv_px[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv_px[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=1)

    def undistort_to_normalized(self, uv_px: Array) -> Array:
        """Observed pixels -> ideal normalised coordinates (matches ``cv2.undistortPoints``).

        Args:
            uv_px: (N, 2) observed (distorted) pixel coordinates.

        Returns:
            (N, 2) ideal normalised coordinates ``x_cam / z``.
        """
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        return undistort_normalized(self.pixels_to_distorted_normalized(uv), self.dist)

    def undistort_pixels(self, uv_px: Array) -> Array:
        """Observed pixels -> the pixels an ideal (distortion-free) camera K would see."""
        return self.normalized_to_pixels(self.undistort_to_normalized(uv_px))


@dataclass(frozen=True, slots=True)
class Rig:
    """An ordered list of cameras with unique names (order is the user's, never sorted)."""

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, 'cameras', tuple(self.cameras))
        if not self.cameras:
            raise ConfigError('a rig needs at least one camera')
        names = [c.name for c in self.cameras]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ConfigError(f'camera names must be unique, repeated: {dupes}')

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in rig order."""
        return tuple(c.name for c in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def index(self, name: str) -> int:
        """Index of the camera called ``name``; ConfigError naming it when absent."""
        for i, cam in enumerate(self.cameras):
            if cam.name == name:
                return i
        raise ConfigError(f'camera {name!r} is not in the rig {list(self.names)}')

    def projections(self) -> Array:
        """(C, 3, 4) linear projection matrices in rig order."""
        return np.stack([c.projection for c in self.cameras])

    def replace_camera(self, camera: Camera) -> Rig:
        """A rig with the camera of the same name replaced."""
        i = self.index(camera.name)
        cams = list(self.cameras)
        cams[i] = camera
        return Rig(tuple(cams))
