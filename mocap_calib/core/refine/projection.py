"""Projection of the parameter vector: rotations, projected points, the static triangulation."""

from __future__ import annotations

import os

import numpy as np

from mocap_calib.core.geometry.camera import (
    Array,
    plumb_bob,
    plumb_bob_jacobian,
    undistort_normalized,
)
from mocap_calib.core.refine.parameters import (
    _N_CAM,
    LENS,
    ROTATION,
    TRANSLATION,
    BoolArray,
    CostProblem,
    CostTerms,
    IntArray,
    full_camera_params,
)

__all__ = [
    'COMPILED',
    'static_points',
    'axis_angles',
    'project_points',
    'project_wand',
    'frame_geometry_terms',
]

#: :func:`project_wand` by the compiled :func:`.kernels.project_rows`, the static markers'
#: Gauss-Newton by :func:`.static_kernels.static_gn_rows`, unless ``MOCAP_CALIB_NUMBA=0``
#: (then :func:`project_points` and the numpy loop, the references).
COMPILED: bool = os.environ.get('MOCAP_CALIB_NUMBA', '1') != '0'

_STATIC_GN_MAX_ITER = 30
_STATIC_GN_TOL_MM = 1e-11
_FD_X_MM = 1e-3  # central-difference steps of the implicit derivative (see
_FD_REL = 1e-6  # _implicit_derivative): truncation error ~(step / scale)^2 ~ 1e-12


# ---------------------------------------------------------------------------------------
# geometry with derivatives


def _skew(v: Array) -> Array:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            np.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def _rotations(rvecs: Array) -> tuple[Array, Array]:
    """Rodrigues rotations (C, 3, 3) and derivatives ``dR/dr_i`` (C, 3 (i), 3, 3).

    Gallego & Yezzi (2015), eq. 9: ``dR/dr_i = (r_i [r]x + [r x (I - R) e_i]x) R / |r|^2``;
    at ``r = 0`` it is ``[e_i]x``. Vectorised over cameras; compiled
    (:func:`.static_kernels.rotation_rows`: a few cameras' ~20 numpy calls were most of
    its time) unless ``MOCAP_CALIB_NUMBA=0``.
    """
    n = rvecs.shape[0]
    if COMPILED:
        from mocap_calib.core.refine.static_kernels import rotation_rows

        R_c = np.empty((n, 3, 3))
        dR_c = np.empty((n, 3, 3, 3))
        rotation_rows(_f64(rvecs), R_c, dR_c)
        return R_c, dR_c
    theta = np.linalg.norm(rvecs, axis=1)
    small = theta < 1e-10
    safe = np.where(small, 1.0, theta)
    k = rvecs / safe[:, None]
    Kx = _skew(k)
    eye = np.eye(3)
    s = np.sin(theta)[:, None, None]
    c = (1.0 - np.cos(theta))[:, None, None]
    R = eye + s * Kx + c * (Kx @ Kx)
    R[small] = eye + _skew(rvecs[small])
    rx = _skew(rvecs)  # (C, 3, 3)
    cols = np.transpose(eye - R, (0, 2, 1))  # (C, i, 3): (I - R) e_i
    v = np.cross(rvecs[:, None, :], cols)  # (C, i, 3)
    dR = (rvecs[:, :, None, None] * rx[:, None] + _skew(v)) @ R[:, None]
    dR /= (safe**2)[:, None, None, None]
    if np.any(small):
        dR[small] = _skew(eye)[None]
    return R, dR.reshape(n, 3, 3, 3)


# Long: the projection (eq. 4-5) and its analytic Jacobian computed together, sharing their
# intermediates.
def project_points(
    cam_params: Array,
    cam_idx: IntArray,
    points_w_mm: Array,
    *,
    with_jacobian: bool = True,
    rotations: tuple[Array, Array] | None = None,
) -> tuple[Array, Array, Array]:
    """Project points through the full camera model, with Jacobians.

    ``u = fx x_d + s y_d + cx``, ``v = fy y_d + cy`` with ``(x_d, y_d)`` the plumb_bob
    distortion (paper eq. 4-5, OpenCV convention) of ``(x, y) = (X_c / Z_c, Y_c / Z_c)``,
    ``X_c = R(r) X + t``.

    Args:
        cam_params: (C, 16) camera parameters.
        cam_idx: (N,) camera of each point.
        points_w_mm: (N, 3) world points.
        with_jacobian: also return the Jacobians (else they are empty arrays).
        rotations: ``(R, dR)`` of the cameras if already computed.

    Returns:
        uv_px (N, 2), d uv / d camera params (N, 2, 16), d uv / d X (N, 2, 3).
    """
    R, dR = rotations if rotations is not None else _rotations(cam_params[:, ROTATION])
    X = points_w_mm
    n = X.shape[0]
    c_count = cam_params.shape[0]
    gather = n <= 64 * c_count  # few points per camera: gathers beat a per-camera loop
    sel: list[IntArray] = []
    # pc = R X + t (N, 3) and dRX = d(R X)/dr (N, 3 (i), 3 (row))
    if gather:
        Rn = R[cam_idx]
        pc = np.einsum('nij,nj->ni', Rn, X) + cam_params[cam_idx, TRANSLATION]
        dRX = np.einsum('nkij,nj->nki', dR[cam_idx], X) if with_jacobian else np.empty((0, 3, 3))
    else:
        # Per camera: one GEMM of its points with [R^T | dR_0^T dR_1^T dR_2^T] (3, 12)
        # gives R X and d(R X)/dr together (no (N, 3, 3) gathers).
        sel = [np.flatnonzero(cam_idx == c) for c in range(c_count)]
        k = 12 if with_jacobian else 3
        M = np.concatenate(
            [np.transpose(R, (0, 2, 1)), np.transpose(dR.reshape(c_count, 9, 3), (0, 2, 1))],
            axis=2,
        )
        RX = np.empty((n, k))
        for c in range(c_count):
            rows = sel[c]
            if rows.size:
                RX[rows] = X[rows] @ M[c, :, :k]
        pc = RX[:, :3] + cam_params[cam_idx, TRANSLATION]
        dRX = RX[:, 3:].reshape(n, 3, 3) if with_jacobian else np.empty((0, 3, 3))
    p = cam_params[:, LENS].T[:, cam_idx]  # (10, N): contiguous rows per parameter
    z = pc[:, 2]
    x = pc[:, 0] / z
    y = pc[:, 1] / z
    fx, fy, cx, cy, s, k1, k2, p1, p2, k3 = p
    xd, yd = plumb_bob(x, y, k1, k2, p1, p2, k3)
    uv = np.stack([fx * xd + s * yd + cx, fy * yd + cy], axis=1)
    if not with_jacobian:
        return uv, np.zeros((0, 2, _N_CAM)), np.zeros((0, 2, 3))
    d00, d01, d11 = plumb_bob_jacobian(x, y, k1, k2, p1, p2, k3)  # d(xd, yd) / d(x, y)
    # d(u, v)/d(x, y) = [[fx, s], [0, fy]] @ D
    a00 = fx * d00 + s * d01
    a01 = fx * d01 + s * d11
    a10 = fy * d01
    a11 = fy * d11
    # d(u, v)/d pc through x = X_c / Z_c, y = Y_c / Z_c
    iz = 1.0 / z
    Jpc = np.empty((n, 2, 3))
    Jpc[:, 0, 0] = a00 * iz
    Jpc[:, 0, 1] = a01 * iz
    Jpc[:, 0, 2] = -(a00 * x + a01 * y) * iz
    Jpc[:, 1, 0] = a10 * iz
    Jpc[:, 1, 1] = a11 * iz
    Jpc[:, 1, 2] = -(a10 * x + a11 * y) * iz
    Jc = np.zeros((n, 2, _N_CAM))
    Jc[:, 0, 0] = xd
    Jc[:, 0, 2] = 1.0
    Jc[:, 0, 4] = yd
    Jc[:, 1, 1] = yd
    Jc[:, 1, 3] = 1.0
    # distortion coefficients (k1, k2, p1, p2, k3): d(xd, yd)/dk, then through
    # [[fx, s], [0, fy]]
    xx = x * x
    yy = y * y
    xy2 = 2.0 * x * y
    r2 = xx + yy
    xr2 = x * r2
    yr2 = y * r2
    xr4 = xr2 * r2
    yr4 = yr2 * r2
    gx = (xr2, xr4, xy2, r2 + 2.0 * xx, xr4 * r2)
    gy = (yr2, yr4, r2 + 2.0 * yy, xy2, yr4 * r2)
    for j in range(5):
        Jc[:, 0, 5 + j] = fx * gx[j] + s * gy[j]
        Jc[:, 1, 5 + j] = fy * gy[j]
    # rotation: d uv / d pc (2, 3) times d pc / dr = dRX^T (3, 3), batched
    Jc[:, :, ROTATION] = np.matmul(Jpc, np.transpose(dRX, (0, 2, 1)))
    Jc[:, :, TRANSLATION] = Jpc
    if gather:
        JX = np.einsum('nki,nij->nkj', Jpc, Rn)
    else:
        JX = np.empty((n, 2, 3))
        for c in range(c_count):
            rows = sel[c]
            if rows.size:
                JX[rows] = (Jpc[rows].reshape(-1, 3) @ R[c]).reshape(-1, 2, 3)
    return uv, Jc, JX


def _f64(a: Array) -> Array:
    return np.require(a, dtype=np.float64, requirements=['C', 'W'])


def _i64(a: IntArray) -> IntArray:
    return np.require(a, dtype=np.int64, requirements=['C', 'W'])


def _bool(a: BoolArray) -> BoolArray:
    """A writeable C bool array: numba types a read-only array (a frozen problem's
    ``marker_used``) apart, so it compiled the kernels again on a user's first
    calibration (15-20 s) instead of loading what ``./run setup`` had compiled."""
    return np.require(a, dtype=np.bool_, requirements=['C', 'W'])


def project_wand(
    cam_params: Array,
    cam_idx: IntArray,
    pt_idx: IntArray,
    points_w_mm: Array,
    free: IntArray,
    *,
    with_jacobian: bool = True,
    rotations: tuple[Array, Array] | None = None,
) -> tuple[Array, Array, Array]:
    """:func:`project_points` of observations ``(cam_idx[o], points_w_mm[pt_idx[o]])``
    with the Jacobian's free camera columns only (the wand reprojection of the cost).

    Args:
        cam_params: (C, 16) camera parameters.
        cam_idx, pt_idx: (N,) camera and point of each observation.
        points_w_mm: (P, 3) world points, mm.
        free: (nf,) indices of the free camera parameters.
        with_jacobian: also return the Jacobians (else empty arrays).
        rotations: ``_rotations(cam_params[:, ROTATION])`` when the caller has them.

    Returns:
        uv_px (N, 2), d uv / d free camera params (N, 2, nf) C-contiguous, d uv / d X
        (N, 2, 3). Compiled (:data:`COMPILED`): one pass per observation, equal to the
        numpy reference to rounding.
    """
    if not COMPILED:
        uv, Jc, JX = project_points(
            cam_params, cam_idx, points_w_mm[pt_idx], with_jacobian=with_jacobian,
            rotations=rotations,
        )  # fmt: skip
        # np.take keeps the (N, 2, nf) block C-contiguous (a fancy index on the last axis
        # would lay it out parameter-major: every later product strides)
        return uv, (np.take(Jc, free, axis=2) if with_jacobian else Jc[:, :, :0]), JX
    from mocap_calib.core.refine.kernels import project_rows

    R, dR = _rotations(cam_params[:, ROTATION]) if rotations is None else rotations
    n = cam_idx.shape[0]
    nf = int(free.shape[0])
    uv = np.empty((n, 2))
    jc = np.empty((n if with_jacobian else 0, 2, nf))
    jx = np.empty((n if with_jacobian else 0, 2, 3))
    # C-contiguous, writable float64 / int64 inputs: one compiled signature (jc, jx are
    # empty and never written without the Jacobian)
    project_rows(
        _f64(cam_params), _f64(R), _f64(dR), _i64(cam_idx), _i64(pt_idx), _f64(points_w_mm),
        _i64(free), with_jacobian, uv, jc, jx,
    )  # fmt: skip
    return uv, jc, jx


def _static_triangulation(
    cp: Array,
    problem: CostProblem,
    *,
    with_jacobian: bool,
    rotations: tuple[Array, Array] | None = None,
) -> tuple[Array, Array, Array, Array, Array]:
    """ML triangulation of the static markers and its implicit derivative.

    Linear DLT on undistorted normalised coordinates (eq. 6), then Gauss-Newton on the
    pixel reprojection error through the full model until the step is < 1e-11 mm.

    ``rotations``: ``_rotations(cp[:, ROTATION])`` when the caller has them.

    Returns:
        X (M, 3) (NaN for unused markers); dX/dtheta (M, 3, C, 16) (zeros if not asked);
        the reprojection residuals (S, 2), and their Jacobians wrt the camera of the
        observation (S, 2, 16) and wrt X (S, 2, 3) at the converged X.
    """
    m = problem.markers_true_w_mm.shape[0]
    c_count = problem.n_cameras
    cam, pt, uv_obs = problem.s_cam_idx, problem.s_pt_idx, problem.s_uv_px
    # --- linear initial solution in normalised coordinates (every camera's observations
    # undistorted in one pass, each by its camera's coefficients)
    rot = _rotations(cp[:, ROTATION]) if rotations is None else rotations
    R = rot[0]
    p = cp[cam]  # (S, 16)
    yn = (uv_obs[:, 1] - p[:, 3]) / p[:, 1]
    xn = (uv_obs[:, 0] - p[:, 2] - p[:, 4] * yn) / p[:, 0]
    xy = undistort_normalized(np.stack([xn, yn], axis=1), p[:, 5:10])
    Rt = np.concatenate([R, cp[:, TRANSLATION, None]], axis=2)[cam]  # (S, 3, 4)
    rows_u = xy[:, 0:1] * Rt[:, 2] - Rt[:, 0]
    rows_v = xy[:, 1:2] * Rt[:, 2] - Rt[:, 1]
    A = np.zeros((m, 4, 4))
    for rows in (rows_u, rows_v):
        np.add.at(A, pt, np.einsum('ni,nj->nij', rows, rows))
    X = np.full((m, 3), np.nan)
    used = problem.marker_used
    if np.any(used):
        # Scale the homogeneous coordinate like triangulate.py (mm ~ 1e3).
        Sc = np.diag([1.0, 1.0, 1.0, 1e-3])
        _, vecs = np.linalg.eigh(Sc @ A[used] @ Sc)
        Xh = vecs[:, :, 0] @ Sc
        X[used] = Xh[:, :3] / Xh[:, 3:4]
    # --- Gauss-Newton in pixels (quadratic convergence from the DLT solution)
    if COMPILED:
        from mocap_calib.core.refine.static_kernels import static_gn_rows

        X = _f64(X)
        static_gn_rows(
            _f64(cp), _f64(R), _i64(cam), _i64(pt), _f64(uv_obs), _bool(used),
            _STATIC_GN_MAX_ITER, _STATIC_GN_TOL_MM, X,
        )  # fmt: skip
    for _ in range(0 if COMPILED else _STATIC_GN_MAX_ITER):
        uv, Jc, JX = project_points(cp, cam, X[pt], rotations=rot)
        r = uv - uv_obs
        H = np.zeros((m, 3, 3))
        g = np.zeros((m, 3))
        np.add.at(H, pt, np.einsum('nki,nkj->nij', JX, JX))
        np.add.at(g, pt, np.einsum('nki,nk->ni', JX, r))
        H[~used] = np.eye(3)
        step = np.linalg.solve(H, g[:, :, None])[:, :, 0]
        X = X - step
        if float(np.nanmax(np.abs(step), initial=0.0)) < _STATIC_GN_TOL_MM:
            break
    uv, Jc, JX = project_points(cp, cam, X[pt], rotations=rot)
    r = uv - uv_obs
    dX = np.zeros((m, 3, c_count, _N_CAM))
    if with_jacobian:
        dX[pt, :, cam, :] = _implicit_derivative(cp, problem, X, rot)
    return X, dX, r, Jc, JX


def _implicit_derivative(
    cp: Array, problem: CostProblem, X: Array, rot: tuple[Array, Array]
) -> Array:
    """Exact ``dX_j / dtheta_c`` (S, 3, 16) of the converged triangulation, per observation.

    At the optimum ``g_j(X_j, theta) = sum_o J_X,o^T r_o = 0``, so ``dX_j/dtheta =
    -(dg_j/dX_j)^-1 dg_j/dtheta`` (implicit-function theorem). ``g`` is analytic; its
    derivatives -- ``J_X^T J_X`` plus the residual-weighted second-order terms that
    Gauss-Newton drops -- are central differences of ``g``. Each observation's term depends
    only on its own camera and marker, so all 2 x (3 + 16) perturbed copies (every
    marker's coordinate a, every camera's parameter k) go through one batched projection
    over "virtual" cameras (compiled: :func:`.static_kernels.implicit_rows`, the same
    differences observation by observation, unless ``MOCAP_CALIB_NUMBA=0``).
    """
    cam, pt = problem.s_cam_idx, problem.s_pt_idx
    m = X.shape[0]
    c_count = cp.shape[0]
    s_count = cam.size
    scale = np.ones((c_count, _N_CAM))
    scale[:, 0:5] = np.abs(cp[:, 0:1])
    scale[:, TRANSLATION] = np.linalg.norm(cp[:, TRANSLATION], axis=1, keepdims=True)
    h = _FD_REL * scale  # (C, 16)
    if COMPILED:
        from mocap_calib.core.refine.static_kernels import implicit_rows

        out = np.empty((s_count, 3, _N_CAM))
        implicit_rows(
            _f64(cp), _f64(rot[0]), _i64(cam), _i64(pt), _f64(X), _f64(problem.s_uv_px), h,
            _FD_X_MM, _bool(problem.marker_used), out,
        )  # fmt: skip
        return out
    n_var = 2 * (3 + _N_CAM)
    # virtual camera blocks: 6 for +-X_a (unperturbed cameras), then 32 for +-theta_k
    cps = np.repeat(cp[None], n_var, axis=0)  # (V, C, 16)
    for k in range(_N_CAM):
        v = 6 + 2 * k
        cps[v, :, k] += h[:, k]
        cps[v + 1, :, k] -= h[:, k]
    Xs = np.repeat(X[pt][None], n_var, axis=0)  # (V, S, 3)
    for a in range(3):
        Xs[2 * a, :, a] += _FD_X_MM
        Xs[2 * a + 1, :, a] -= _FD_X_MM
    cam_v = (np.arange(n_var)[:, None] * c_count + cam[None, :]).reshape(-1)
    uv, _, JX = project_points(cps.reshape(-1, _N_CAM), cam_v, Xs.reshape(-1, 3))
    r = uv - np.tile(problem.s_uv_px, (n_var, 1))
    g = (JX[:, 0] * r[:, 0:1] + JX[:, 1] * r[:, 1:2]).reshape(n_var, s_count, 3)
    Hx = np.stack([(g[2 * a] - g[2 * a + 1]) / (2 * _FD_X_MM) for a in range(3)], axis=2)
    B = np.stack(
        [(g[6 + 2 * k] - g[7 + 2 * k]) / (2 * h[cam, k])[:, None] for k in range(_N_CAM)], axis=2
    )  # (S, 3, 16)
    H9 = np.zeros((m, 9))
    flat = Hx.reshape(s_count, 9)
    for k in range(9):
        H9[:, k] = np.bincount(pt, flat[:, k], m)
    H = H9.reshape(m, 3, 3)
    H[~problem.marker_used] = np.eye(3)
    return np.asarray(-np.linalg.solve(H[pt], B))


def static_points(x: Array, problem: CostProblem) -> Array:
    """(M, 3) static markers reconstructed through the cameras of ``x`` (NaN if unused)."""
    X, _, _, _, _ = _static_triangulation(
        full_camera_params(x, problem), problem, with_jacobian=False
    )
    return X


def axis_angles(X: Array, idx: IntArray) -> tuple[Array, Array, Array]:
    """Angles between axis vectors (eq. 13) and their gradients wrt the two vectors.

    Args:
        X: (M, 3) marker positions.
        idx: (A, 4) ``(a0, a1, b0, b1)``: vectors ``X_a1 - X_a0`` and ``X_b1 - X_b0``.

    Returns:
        theta (A,) rad (via atan2, stable near 0 and pi), d theta / dA (A, 3),
        d theta / dB (A, 3).
    """
    A = X[idx[:, 1]] - X[idx[:, 0]]
    B = X[idx[:, 3]] - X[idx[:, 2]]
    na = np.linalg.norm(A, axis=1)
    nb = np.linalg.norm(B, axis=1)
    cross = np.linalg.norm(np.cross(A, B), axis=1)
    dot = np.einsum('ni,ni->n', A, B)
    theta = np.arctan2(cross, dot)
    ah = A / na[:, None]
    bh = B / nb[:, None]
    cos_t = np.cos(theta)[:, None]
    sin_t = np.maximum(np.sin(theta), 1e-12)[:, None]
    dA = -(bh - cos_t * ah) / (na[:, None] * sin_t)
    dB = -(ah - cos_t * bh) / (nb[:, None] * sin_t)
    return theta, dA, dB


def frame_geometry_terms(
    X: Array,
    dXf: Array,
    used: BoolArray,
    problem: CostProblem,
    parts: list[Array],
    rows: list[Array],
    with_jacobian: bool,
) -> None:
    """Append the static frame's geometric residuals of ``problem.terms`` to ``parts``.

    The 3D errors of the used markers (eq. 10), the pair distance errors (eq. 11) and the
    axis angle errors in degrees (eq. 12-13) of the re-triangulated markers ``X`` (M, 3),
    in that order; with ``with_jacobian`` their Jacobian rows, by the chain rule through
    ``dXf`` (M, 3, n) = dX/dparameters, go to ``rows``. The comprehensive cost and the
    flattened-projection variant share them.
    """
    terms = problem.terms
    if terms & CostTerms.THREE_D:
        parts.append((X[used] - problem.markers_true_w_mm[used]).reshape(-1))
        if with_jacobian:
            rows.append(dXf[used].reshape(-1, dXf.shape[2]))
    if terms & CostTerms.DISTANCE:
        i, j = problem.pair_idx[:, 0], problem.pair_idx[:, 1]
        d = X[i] - X[j]
        nd = np.linalg.norm(d, axis=1)
        parts.append(nd - problem.pair_true_mm)
        if with_jacobian:
            rows.append(np.einsum('pi,pik->pk', d / nd[:, None], dXf[i] - dXf[j]))
    if terms & CostTerms.ANGLE:
        theta, gA, gB = axis_angles(X, problem.angle_idx)
        parts.append(np.rad2deg(theta - problem.angle_true_rad))
        if with_jacobian:
            q = problem.angle_idx
            J = np.einsum('pi,pik->pk', gA, dXf[q[:, 1]] - dXf[q[:, 0]])
            J += np.einsum('pi,pik->pk', gB, dXf[q[:, 3]] - dXf[q[:, 2]])
            rows.append(np.rad2deg(J))
