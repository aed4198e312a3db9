"""Normalized DLT resection, decomposition of P, and a linear distortion estimate.

Paper section 2.2, eq. 1-5; Hartley & Zisserman, *Multiple View Geometry* (2nd ed.),
sections 4.4.4 (normalisation), 7.1 (DLT resection) and 6.2.4 (decomposition of P).
"""

from __future__ import annotations

import numpy as np

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.geometry.camera import Array, Camera

__all__ = [
    'hartley_normalization_2d',
    'hartley_normalization_3d',
    'dlt_resection',
    'dlt_residual_px',
    'decompose_projection',
    'rq_decomposition',
    'estimate_distortion',
    'camera_from_projection',
]

_MIN_POINTS = 6


def hartley_normalization_2d(uv: Array) -> Array:
    """Similarity T (3, 3): centroid to the origin, mean distance sqrt(2) (paper eq. 1).

    Args:
        uv: (N, 2) image points.
    """
    c = uv.mean(axis=0)
    d = float(np.mean(np.linalg.norm(uv - c, axis=1)))
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def hartley_normalization_3d(X: Array) -> Array:
    """Similarity T_w (4, 4): centroid to the origin, mean distance sqrt(3) (paper eq. 1).

    Args:
        X: (N, 3) world points.
    """
    c = X.mean(axis=0)
    d = float(np.mean(np.linalg.norm(X - c, axis=1)))
    s = np.sqrt(3.0) / d if d > 0 else 1.0
    T = np.eye(4) * s
    T[3, 3] = 1.0
    T[:3, 3] = -s * c
    return T


def dlt_resection(uv_px: Array, points_w_mm: Array, *, camera: str = '?') -> Array:
    """Normalized DLT: the (3, 4) projection P with ``uv ~ P [X; 1]`` (paper eq. 1-2).

    Builds the 2N x 12 system of eq. 2 from Hartley-normalised points, takes the right
    singular vector of the smallest singular value, and denormalises
    ``P = T^-1 P_n T_w``. The result is scaled so that ``||P[2, :3]|| = 1`` and points
    in front of the camera have positive depth.

    Args:
        uv_px: (N, 2) image points, N >= 6, undistorted or raw pixels.
        points_w_mm: (N, 3) world points, not all coplanar.
        camera: camera name, for error messages.

    Raises:
        CalibrationError: fewer than 6 points, or a degenerate (coplanar) configuration.
    """
    n = uv_px.shape[0]
    if n < _MIN_POINTS or points_w_mm.shape[0] != n:
        raise CalibrationError(
            f'camera {camera!r}: DLT needs >= {_MIN_POINTS} 2D-3D correspondences, got {n}'
        )
    T = hartley_normalization_2d(uv_px)
    Tw = hartley_normalization_3d(points_w_mm)
    uvn = (T @ np.column_stack([uv_px, np.ones(n)]).T).T
    Xn = (Tw @ np.column_stack([points_w_mm, np.ones(n)]).T).T
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = -Xn
    A[0::2, 8:12] = uvn[:, 0:1] * Xn
    A[1::2, 4:8] = -Xn
    A[1::2, 8:12] = uvn[:, 1:2] * Xn
    _, sv, vt = np.linalg.svd(A)
    if sv.size >= 12 and sv[-2] < 1e-9 * sv[0]:
        raise CalibrationError(
            f'camera {camera!r}: DLT is degenerate (the {n} points are coplanar or collinear)'
        )
    Pn = vt[-1].reshape(3, 4)
    P = np.linalg.inv(T) @ Pn @ Tw
    P = P / np.linalg.norm(P[2, :3])
    depth = (np.column_stack([points_w_mm, np.ones(n)]) @ P[2]).mean()
    if depth < 0:
        P = -P
    return np.asarray(P, dtype=np.float64)


def dlt_residual_px(P: Array, uv_px: Array, points_w_mm: Array) -> Array:
    """(N,) reprojection distances, px, of world points through a linear projection P."""
    Xh = np.column_stack([points_w_mm, np.ones(points_w_mm.shape[0])])
    proj = Xh @ P.T
    with np.errstate(divide='ignore', invalid='ignore'):
        uv = proj[:, :2] / proj[:, 2:3]
    return np.asarray(np.linalg.norm(uv - uv_px, axis=1))


def rq_decomposition(M: Array) -> tuple[Array, Array]:
    """RQ decomposition ``M = R Q`` of a square matrix by numpy's QR (Householder, LAPACK).

    With ``J`` the exchange matrix (ones on the anti-diagonal), ``(J M J)^T = Q' R'`` is a
    QR, and ``M = (J R'^T J)(J Q'^T J)``: ``J R'^T J`` upper triangular, ``J Q'^T J``
    orthogonal. The flipped QR's first Householder reflector pivots on ``M[-1, -1]``,
    as LAPACK's ``gerqf`` (``scipy.linalg.rq``) does, so the two agree to rounding,
    signs included; numpy's QR spares the command importing ``scipy.linalg`` (~0.2 s).

    Args:
        M: (n, n) matrix.

    Returns:
        R (n, n) upper triangular, Q (n, n) orthogonal, ``R @ Q == M`` to rounding.
    """
    Mf = np.asarray(M, dtype=np.float64)[::-1, ::-1]
    Qf, Rf = np.linalg.qr(Mf.T)
    return np.ascontiguousarray(Rf.T[::-1, ::-1]), np.ascontiguousarray(Qf.T[::-1, ::-1])


def decompose_projection(P: Array) -> tuple[Array, Array, Array]:
    """Split P into K, R, t by RQ decomposition (paper eq. 3; H&Z 6.2.4).

    Signs are fixed so that fx, fy > 0, K[2, 2] = 1 and det R = +1.

    Args:
        P: (3, 4) projection matrix (any scale, either sign).

    Returns:
        K (3, 3) upper triangular, R_cw (3, 3), t_cw (3,) with ``P ~ K [R | t]``.
    """
    M = P[:, :3]
    Pm = P
    if np.linalg.det(M) < 0:
        Pm = -P
        M = Pm[:, :3]
    K, R = rq_decomposition(M)
    D = np.diag(np.sign(np.diag(K)))
    K = K @ D
    R = D @ R
    scale = K[2, 2]
    K = K / scale
    t = np.linalg.solve(K, Pm[:, 3] / scale)
    if np.linalg.det(R) < 0:  # cannot happen after the det(M) fix, but stay safe
        R = -R
        t = -t
    return np.asarray(K), np.asarray(R), np.asarray(t)


def estimate_distortion(
    uv_px: Array, points_w_mm: Array, K: Array, R_cw: Array, t_cw_mm: Array, *, ridge: float = 0.0
) -> Array:
    """Linear least-squares plumb_bob coefficients given K, R, t (paper eq. 4-5).

    With ``x`` the ideal normalised projection and ``x_d = K^-1 uv`` the observed one,
    ``x_d - x`` is linear in ``[k1, k2, p1, p2, k3]`` (OpenCV's tangential convention).

    Args:
        uv_px: (N, 2) observed pixels.
        points_w_mm: (N, 3) world points.
        K, R_cw, t_cw_mm: linear camera.
        ridge: Tikhonov weight on the coefficients (0 = plain least squares).

    Returns:
        (5,) ``[k1, k2, p1, p2, k3]``.
    """
    pc = points_w_mm @ R_cw.T + t_cw_mm
    xy = pc[:, :2] / pc[:, 2:3]
    y_n = (uv_px[:, 1] - K[1, 2]) / K[1, 1]
    x_n = (uv_px[:, 0] - K[0, 2] - K[0, 1] * y_n) / K[0, 0]
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    n = x.size
    A = np.zeros((2 * n, 5))
    A[0::2] = np.column_stack([x * r2, x * r2**2, 2 * x * y, r2 + 2 * x * x, x * r2**3])
    A[1::2] = np.column_stack([y * r2, y * r2**2, r2 + 2 * y * y, 2 * x * y, y * r2**3])
    b = np.empty(2 * n)
    b[0::2] = x_n - x
    b[1::2] = y_n - y
    if ridge > 0:
        A = np.vstack([A, np.sqrt(ridge) * np.eye(5)])
        b = np.concatenate([b, np.zeros(5)])
    coef, *_ = np.linalg.lstsq(A, b, rcond=None)
    return np.asarray(coef)


def camera_from_projection(
    P: Array, *, name: str, width_px: int, height_px: int, dist: Array | None = None
) -> Camera:
    """Camera from a (3, 4) projection by :func:`decompose_projection`."""
    K, R, t = decompose_projection(P)
    return Camera(
        name=name,
        width_px=width_px,
        height_px=height_px,
        K=K,
        dist=np.zeros(5) if dist is None else dist,
        R_cw=R,
        t_cw_mm=t,
    )
