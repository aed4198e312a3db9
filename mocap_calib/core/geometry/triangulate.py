"""Multi-view triangulation: linear DLT on undistorted points (paper eq. 6) + Gauss-Newton.

Vectorised over points: every point has one observation slot per camera and a boolean
visibility mask, so N points in C cameras start from one batched 3 x 3 solve (the
inhomogeneous DLT of eq. 6's system, :func:`triangulate_normalized`).
Compiled (:func:`~mocap_calib.core.geometry.kernels.triangulate_rows`, point by point, the
same operations) unless ``MOCAP_CALIB_NUMBA=0`` (:data:`COMPILED`): a calibration
triangulates ~85,000 points in ~50 calls (gates, frame checks, re-matches), ~8 us a point
in numpy.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from mocap_calib.core.geometry.camera import Array, Camera

__all__ = ['undistort_views', 'triangulate', 'triangulate_normalized', 'reprojection_px']

BoolArray = npt.NDArray[np.bool_]

_WORLD_SCALE_MM = 1000.0

#: :func:`triangulate_normalized` by the compiled kernel unless ``MOCAP_CALIB_NUMBA=0``;
#: the numpy batch is the reference (the same points to ~1e-12 mm).
COMPILED: bool = os.environ.get('MOCAP_CALIB_NUMBA', '1') != '0'


def undistort_views(cameras: Sequence[Camera], uv_px: Array, mask: BoolArray) -> Array:
    """Ideal normalised coordinates of every visible observation.

    Args:
        cameras: C cameras.
        uv_px: (N, C, 2) observed pixels (any value where ``mask`` is False).
        mask: (N, C) visibility.

    Returns:
        (N, C, 2) undistorted normalised coordinates (0 where not visible).
    """
    xy = np.zeros_like(uv_px, dtype=np.float64)
    for c, cam in enumerate(cameras):
        rows = mask[:, c]
        if not np.any(rows):
            continue
        if COMPILED and np.any(cam.dist):
            # Camera.undistort_to_normalized's Newton iteration compiled, one call per
            # camera (each stops on its own points, as the numpy batch): equal to the bit
            from mocap_calib.core.geometry.kernels import undistort_points

            uv = np.asarray(uv_px[rows, c], dtype=np.float64)
            xy[rows, c] = undistort_points(cam.pixels_to_distorted_normalized(uv), cam.dist)
        else:
            xy[rows, c] = cam.undistort_to_normalized(uv_px[rows, c])
    return xy


def triangulate_normalized(
    cameras: Sequence[Camera],
    xy_n: Array,
    mask: BoolArray,
    *,
    refine_iterations: int = 3,
) -> tuple[Array, BoolArray]:
    """Triangulate from ideal normalised coordinates (see :func:`triangulate`)."""
    if COMPILED:
        return _triangulate_compiled(cameras, xy_n, mask, refine_iterations)
    n, c_count = mask.shape
    Rt = np.stack([np.hstack([c.R_cw, c.t_cw_mm[:, None]]) for c in cameras])  # (C, 3, 4)
    Rt = Rt.copy()
    Rt[:, :, :3] *= _WORLD_SCALE_MM
    A = np.zeros((n, 2 * c_count, 4))
    A[:, 0::2] = xy_n[:, :, 0:1] * Rt[None, :, 2] - Rt[None, :, 0]
    A[:, 1::2] = xy_n[:, :, 1:2] * Rt[None, :, 2] - Rt[None, :, 1]
    A[:, 0::2] *= mask[:, :, None]
    A[:, 1::2] *= mask[:, :, None]
    valid = mask.sum(axis=1) >= 2
    points = np.full((n, 3), np.nan)
    if not np.any(valid):
        return points, valid
    # the inhomogeneous DLT (eq. 6's A with the last homogeneous coordinate 1): the
    # minimiser of |A [X; 1]|^2, X = -M[:3, :3]^-1 M[:3, 3] from M = A^T A (4 x 4, A scaled:
    # _WORLD_SCALE_MM), by Cramer's rule batched (a singular M[:3, :3] gives a non-finite X:
    # not valid); the Gauss-Newton steps below polish it to the same point as from eq. 6's
    # null vector (kernels.triangulate_rows says why it is the start)
    Av = A[valid]
    M = np.matmul(np.transpose(Av, (0, 2, 1)), Av)
    X = _solve3_cramer(M[:, :3, :3], -M[:, :3, 3]) * _WORLD_SCALE_MM
    good = np.all(np.isfinite(X), axis=1)
    idx = np.flatnonzero(valid)
    valid[idx[~good]] = False
    points[idx[good]] = X[good]
    if refine_iterations > 0:
        points[valid] = _gauss_newton(
            cameras, xy_n[valid], mask[valid], points[valid], refine_iterations
        )
    return points, valid


def _solve3_cramer(M: Array, b: Array) -> Array:
    """(N, 3) ``M^-1 b`` for (N, 3, 3) ``M`` and (N, 3) ``b`` by Cramer's rule (never
    raises: a singular ``M`` gives inf / NaN rows)."""
    c0 = np.cross(M[:, :, 1], M[:, :, 2])  # the adjugate's rows
    c1 = np.cross(M[:, :, 2], M[:, :, 0])
    c2 = np.cross(M[:, :, 0], M[:, :, 1])
    det = np.einsum('ni,ni->n', M[:, :, 0], c0)
    adj_b = np.stack([np.einsum('ni,ni->n', c, b) for c in (c0, c1, c2)], axis=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        X: Array = adj_b / det[:, None]
    return X


def _triangulate_compiled(
    cameras: Sequence[Camera], xy_n: Array, mask: BoolArray, iterations: int
) -> tuple[Array, BoolArray]:
    """:func:`triangulate_normalized` by :func:`.kernels.triangulate_rows`."""
    from mocap_calib.core.geometry.kernels import triangulate_rows

    n = mask.shape[0]
    points = np.empty((n, 3))
    valid = np.empty(n, dtype=np.bool_)
    triangulate_rows(
        np.ascontiguousarray(np.stack([c.R_cw for c in cameras]), dtype=np.float64),
        np.ascontiguousarray(np.stack([c.t_cw_mm for c in cameras]), dtype=np.float64),
        np.array([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in cameras], dtype=np.float64),
        # writable C arrays: a read-only one (a frozen sample's) is another signature,
        # compiled again at run time
        np.require(xy_n, dtype=np.float64, requirements=['C', 'W']),
        np.require(mask, dtype=np.bool_, requirements=['C', 'W']),
        int(iterations),
        _WORLD_SCALE_MM,
        points,
        valid,
    )
    return points, valid


def _gauss_newton(
    cameras: Sequence[Camera], xy_n: Array, mask: BoolArray, X: Array, iterations: int
) -> Array:
    """Refine points on focal-length-weighted normalised reprojection error (~px).

    Per iteration one GEMM projects every point into every camera (``X @ [R_0^T ...
    R_C-1^T]``), the (N, 2C, 3) Jacobian is written in place, and the normal equations
    ``J^T J``, ``J^T r`` are two batched ``matmul`` (not ``einsum``: 1.4x faster per
    iteration on 2000 points in 4 cameras, equal to 1e-12 mm).
    """
    c_count = len(cameras)
    n = X.shape[0]
    R = np.stack([c.R_cw for c in cameras])  # (C, 3, 3)
    t = np.stack([c.t_cw_mm for c in cameras])  # (C, 3)
    f = np.array([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in cameras])  # (C,)
    w = mask * f[None, :]
    R_all = R.reshape(3 * c_count, 3).T  # (3, 3C): X @ R_all = every camera's R X
    J = np.empty((n, 2, c_count, 3))  # rows (x | y, camera), weighted
    r = np.empty((n, 2, c_count))
    eye = np.eye(3)
    for _ in range(iterations):
        pc = (X @ R_all).reshape(n, c_count, 3) + t[None]  # (N, C, 3)
        z = pc[:, :, 2]
        z = np.where(np.abs(z) < 1e-9, 1e-9, z)
        x = pc[:, :, 0] / z
        y = pc[:, :, 1] / z
        r[:, 0] = (x - xy_n[:, :, 0]) * w
        r[:, 1] = (y - xy_n[:, :, 1]) * w
        # d(x, y)/d pc, then times R, weighted
        wz = (w / z)[:, :, None]
        np.multiply(R[None, :, 0, :] - x[:, :, None] * R[None, :, 2, :], wz, out=J[:, 0])
        np.multiply(R[None, :, 1, :] - y[:, :, None] * R[None, :, 2, :], wz, out=J[:, 1])
        Jf = J.reshape(n, 2 * c_count, 3)
        Jt = np.transpose(Jf, (0, 2, 1))
        H = np.matmul(Jt, Jf)
        g = np.matmul(Jt, r.reshape(n, 2 * c_count, 1))
        H += eye[None] * 1e-12 * np.trace(H, axis1=1, axis2=2)[:, None, None]
        step = np.linalg.solve(H, g)[:, :, 0]
        X = X - step
    return X


def triangulate(
    cameras: Sequence[Camera],
    uv_px: Array,
    mask: BoolArray,
    *,
    refine_iterations: int = 3,
) -> tuple[Array, BoolArray]:
    """Triangulate N points each seen by a subset of C cameras (paper eq. 6).

    Observations are undistorted first (ARCHITECTURE.md, "Conventions"), the homogeneous
    DLT system of eq. 6 is solved per point in normalised camera coordinates, and
    ``refine_iterations`` Gauss-Newton steps then minimise the focal-weighted reprojection
    error.

    Args:
        cameras: the C cameras, in the order of the second axis of ``uv_px``.
        uv_px: (N, C, 2) observed pixels.
        mask: (N, C) bool, True where the camera observed the point.
        refine_iterations: Gauss-Newton iterations after the linear solution (0 = none).

    Returns:
        points_w_mm (N, 3) (NaN where not valid) and valid (N,) = seen by >= 2 cameras.
    """
    xy_n = undistort_views(cameras, uv_px, mask)
    return triangulate_normalized(cameras, xy_n, mask, refine_iterations=refine_iterations)


def reprojection_px(
    cameras: Sequence[Camera], points_w_mm: Array, uv_px: Array, mask: BoolArray
) -> Array:
    """(N, C) reprojection distance, px, of each visible observation (NaN elsewhere)."""
    n, c_count = mask.shape
    err = np.full((n, c_count), np.nan)
    finite = np.all(np.isfinite(points_w_mm), axis=1)
    for c, cam in enumerate(cameras):
        rows = mask[:, c] & finite
        if np.any(rows):
            err[rows, c] = np.linalg.norm(cam.project(points_w_mm[rows]) - uv_px[rows, c], axis=1)
    return err
