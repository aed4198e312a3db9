"""The static markers' triangulation compiled (numba): :func:`static_gn_rows`, its derivative.

The iteration of :func:`~mocap_calib.core.refine.projection._static_triangulation` (the
ML triangulation of the static markers in pixels through the full model, paper eq. 4-6):
each step projects every observation, accumulates ``J_X^T J_X`` and ``J_X^T r`` per marker
and solves the 3 x 3 normal equations, until the largest step is below the tolerance.
numpy spends ~30 small passes per step on a few dozen observations (a paper4
refinement's Jacobian calls it ~5 times), here one pass per observation. The converged
markers equal the numpy reference's to rounding (its ``R X`` and ``Jpc R`` are BLAS sums
in another order, its solve LAPACK's): ``test/core/test_refine_kernels.py``. Used unless
``MOCAP_CALIB_NUMBA=0`` (``projection.COMPILED``).

The derivative, :func:`implicit_rows`, is the central-difference implicit derivative
``dX/dtheta`` of :func:`~mocap_calib.core.refine.projection._implicit_derivative`'s numpy
(the same steps, differences and per-marker sums; the 38 perturbed copies of every
observation projected one by one instead of through ~40 numpy passes over 38 S rows):
1.5 -> 0.12 ms per paper4 call, 7.0 -> 0.36 ms room16. Both agree to their rounding,
~1e-10 of a column's largest entry (~1e-6 for k2, k3: steps of 1e-6 on r^4, r^6 terms).

Shapes: ``C`` cameras, ``M`` markers, ``S`` static observations.
"""

from __future__ import annotations

import numpy as np

from mocap_calib.core import compiled
from mocap_calib.core.geometry.kernels import solve3
from mocap_calib.core.refine.kernels import camera_point, pixel_jacobian_pc

__all__: list[str] = []


# One Gauss-Newton step: the projection and its point Jacobian (refine/kernels'
# camera_point and pixel_jacobian_pc, inlined) and the per-marker normal equations.
@compiled.njit(cache=True, nogil=True)
def static_gn_rows(cp, R, cam_idx, pt_idx, uv_obs, used, max_iter, tol_mm, X):
    """Gauss-Newton on the pixel reprojection error of the static markers, in place.

    Args:
        cp: (C, 16) camera parameters (``CAMERA_PARAMS`` order).
        R: (C, 3, 3) rotations.
        cam_idx, pt_idx: (S,) int64 camera and marker of each observation.
        uv_obs: (S, 2) observed pixels.
        used: (M,) bool, markers triangulated (the others stay as they are, NaN).
        max_iter: most steps; tol_mm: stop once the largest step is below it (mm).
        X: (M, 3) mm, the initial solution (the DLT), overwritten by the converged one.
    """
    n = cam_idx.shape[0]
    m = X.shape[0]
    H = np.empty((m, 3, 3))
    g = np.empty((m, 3))
    step = np.empty(3)
    for _ in range(max_iter):
        H[:] = 0.0
        g[:] = 0.0
        for o in range(n):
            c = cam_idx[o]
            p = pt_idx[o]
            if not used[p]:
                continue
            x, y, z, _, _, u_px, v_px = camera_point(cp, R, c, X[p, 0], X[p, 1], X[p, 2])
            r0 = u_px - uv_obs[o, 0]
            r1 = v_px - uv_obs[o, 1]
            j00, j01, j02, j10, j11, j12 = pixel_jacobian_pc(cp, c, x, y, z)
            for k in range(3):  # J_X = Jpc R (2, 3)
                u = j00 * R[c, 0, k] + j01 * R[c, 1, k] + j02 * R[c, 2, k]
                v = j10 * R[c, 0, k] + j11 * R[c, 1, k] + j12 * R[c, 2, k]
                g[p, k] += u * r0 + v * r1
                for q in range(3):
                    uq = j00 * R[c, 0, q] + j01 * R[c, 1, q] + j02 * R[c, 2, q]
                    vq = j10 * R[c, 0, q] + j11 * R[c, 1, q] + j12 * R[c, 2, q]
                    H[p, k, q] += u * uq + v * vq
        largest = 0.0
        for j in range(m):
            if not used[j]:
                continue
            solve3(H[j], g[j], step)
            for k in range(3):
                X[j, k] -= step[k]
                a = abs(step[k])
                if a > largest:  # False for NaN, as numpy's nanmax skips it
                    largest = a
        if largest < tol_mm:
            break


@compiled.njit(inline='always')
def rodrigues(r0, r1, r2, out):
    """``out`` (3, 3) = the rotation of the vector ``r`` as ``projection._rotations``'s."""
    theta = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    if theta < 1e-10:  # I + [r]x
        out[0, 0] = 1.0
        out[0, 1] = -r2
        out[0, 2] = r1
        out[1, 0] = r2
        out[1, 1] = 1.0
        out[1, 2] = -r0
        out[2, 0] = -r1
        out[2, 1] = r0
        out[2, 2] = 1.0
        return
    k0 = r0 / theta
    k1 = r1 / theta
    k2 = r2 / theta
    s = np.sin(theta)
    c = 1.0 - np.cos(theta)
    # I + s [k]x + c [k]x^2, [k]x^2 = k k^T - |k|^2 I written out as the matrix product
    kk = ((0.0, -k2, k1), (k2, 0.0, -k0), (-k1, k0, 0.0))
    for i in range(3):
        for j in range(3):
            sq = kk[i][0] * kk[0][j] + kk[i][1] * kk[1][j] + kk[i][2] * kk[2][j]
            out[i, j] = (1.0 if i == j else 0.0) + s * kk[i][j] + c * sq


@compiled.njit(cache=True, nogil=True)
def rotation_rows(rvecs, R, dR):
    """Every camera's rotation and its derivative, as ``projection._rotations`` computes
    them with numpy: ``R[c]`` by :func:`rodrigues`, ``dR[c, i] = dR / dr_i = (r_i [r]x +
    [r x (I - R) e_i]x) R / |r|^2`` (Gallego & Yezzi 2015, eq. 9), ``[e_i]x`` at ``r = 0``.

    Args:
        rvecs: (C, 3) rotation vectors (rad).
        R: (C, 3, 3), dR: (C, 3, 3, 3) written.
    """
    M = np.empty((3, 3))
    for c in range(rvecs.shape[0]):
        r0 = rvecs[c, 0]
        r1 = rvecs[c, 1]
        r2 = rvecs[c, 2]
        rodrigues(r0, r1, r2, R[c])
        t2 = r0 * r0 + r1 * r1 + r2 * r2
        small = np.sqrt(t2) < 1e-10
        t2 = 1.0 if small else t2
        r = (r0, r1, r2)
        for i in range(3):
            if small:  # [e_i]x
                for a in range(3):
                    for b in range(3):
                        dR[c, i, a, b] = 0.0
                j, k = (i + 1) % 3, (i + 2) % 3
                dR[c, i, k, j] = 1.0
                dR[c, i, j, k] = -1.0
                continue
            # v = r x ((I - R) e_i), the column i of I - R
            w0 = (1.0 if i == 0 else 0.0) - R[c, 0, i]
            w1 = (1.0 if i == 1 else 0.0) - R[c, 1, i]
            w2 = (1.0 if i == 2 else 0.0) - R[c, 2, i]
            v0 = r1 * w2 - r2 * w1
            v1 = r2 * w0 - r0 * w2
            v2 = r0 * w1 - r1 * w0
            ri = r[i]
            # M = r_i [r]x + [v]x
            M[0, 0] = 0.0
            M[0, 1] = ri * -r2 + -v2
            M[0, 2] = ri * r1 + v1
            M[1, 0] = ri * r2 + v2
            M[1, 1] = 0.0
            M[1, 2] = ri * -r0 + -v0
            M[2, 0] = ri * -r1 + -v1
            M[2, 1] = ri * r0 + v0
            M[2, 2] = 0.0
            for a in range(3):
                for b in range(3):
                    dR[c, i, a, b] = (
                        M[a, 0] * R[c, 0, b] + M[a, 1] * R[c, 1, b] + M[a, 2] * R[c, 2, b]
                    ) / t2


# Long: per observation 38 perturbed projections, their normal-equation gradients and the
# central differences, written out as _implicit_derivative's numpy computes them.
@compiled.njit(cache=True, nogil=True)
def implicit_rows(cp, R, cam_idx, pt_idx, X, uv_obs, h, fd_x_mm, used, out):
    """Central-difference implicit derivative ``dX_j / dtheta_c`` (eq. 6 at its optimum).

    ``g = J_X^T r`` of each observation, differenced in its marker's coordinates (steps
    ``+-fd_x_mm``) and its camera's 16 parameters (``+-h``), the first summed per marker
    into ``dg/dX``; then ``dX/dtheta = -(dg/dX)^-1 dg/dtheta`` observation by observation.

    Args:
        cp: (C, 16) camera parameters; R: (C, 3, 3) their rotations.
        cam_idx, pt_idx: (S,) int64 camera and marker of each observation.
        X: (M, 3) mm, the converged markers; uv_obs: (S, 2) px.
        h: (C, 16) the parameter steps; fd_x_mm: the coordinate step (mm).
        used: (M,) bool, markers triangulated (``dg/dX`` of the others is the identity).
        out: (S, 3, 16) written: ``dX/dtheta`` of each observation's marker and camera.
    """
    n = cam_idx.shape[0]
    m = used.shape[0]
    c_count = cp.shape[0]
    n_var = 6 + 32
    # the perturbed cameras, row w C + c: w < 6 camera c itself, w = 6 + 2 k (7 + 2 k)
    # its parameter k plus (minus) h[c, k]
    cps = np.empty((n_var * c_count, 16))
    Rs = np.empty((n_var * c_count, 3, 3))
    for w in range(n_var):
        for c in range(c_count):
            vc = w * c_count + c
            cps[vc] = cp[c]
            Rs[vc] = R[c]
            if w >= 6:
                k = (w - 6) // 2
                if w % 2 == 0:
                    cps[vc, k] += h[c, k]
                else:
                    cps[vc, k] -= h[c, k]
                if 10 <= k <= 12:
                    rodrigues(cps[vc, 10], cps[vc, 11], cps[vc, 12], Rs[vc])
    g = np.empty((n_var, 3))
    H = np.zeros((m, 3, 3))
    col = np.empty(3)
    sol = np.empty(3)
    for o in range(n):
        c = cam_idx[o]
        p = pt_idx[o]
        for w in range(n_var):
            X0 = X[p, 0]
            X1 = X[p, 1]
            X2 = X[p, 2]
            if w < 6:
                d = fd_x_mm if w % 2 == 0 else -fd_x_mm
                if w < 2:
                    X0 = X0 + d
                elif w < 4:
                    X1 = X1 + d
                else:
                    X2 = X2 + d
            vc = w * c_count + c
            x, y, z, _, _, u_px, v_px = camera_point(cps, Rs, vc, X0, X1, X2)
            r0 = u_px - uv_obs[o, 0]
            r1 = v_px - uv_obs[o, 1]
            j00, j01, j02, j10, j11, j12 = pixel_jacobian_pc(cps, vc, x, y, z)
            for k in range(3):  # g = J_X^T r, J_X = Jpc R
                ju = j00 * Rs[vc, 0, k] + j01 * Rs[vc, 1, k] + j02 * Rs[vc, 2, k]
                jv = j10 * Rs[vc, 0, k] + j11 * Rs[vc, 1, k] + j12 * Rs[vc, 2, k]
                g[w, k] = ju * r0 + jv * r1
        for i in range(3):
            for a in range(3):
                H[p, i, a] += (g[2 * a, i] - g[2 * a + 1, i]) / (2.0 * fd_x_mm)
            for k in range(16):
                out[o, i, k] = (g[6 + 2 * k, i] - g[7 + 2 * k, i]) / (2.0 * h[c, k])
    for j in range(m):
        if not used[j]:
            for i in range(3):
                for a in range(3):
                    H[j, i, a] = 1.0 if i == a else 0.0
    for o in range(n):
        p = pt_idx[o]
        for k in range(16):
            for i in range(3):
                col[i] = out[o, i, k]
            solve3(H[p], col, sol)
            for i in range(3):
                out[o, i, k] = -sol[i]


def warm() -> None:
    """Compile (or load from numba's cache) :func:`static_gn_rows`, :func:`rotation_rows` and
    :func:`implicit_rows`."""
    cp = np.zeros((2, 16))
    cp[:, 0:4] = (800.0, 800.0, 640.0, 512.0)
    cp[:, 15] = 1000.0
    cp[1, 13] = -200.0
    R = np.stack([np.eye(3)] * 2)
    cam = np.array([0, 1], dtype=np.int64)
    pt = np.zeros(2, dtype=np.int64)
    uv = np.array([[640.0, 512.0], [480.0, 512.0]])
    static_gn_rows(cp, R, cam, pt, uv, np.ones(1, dtype=np.bool_), 3, 1e-11, np.ones((1, 3)))
    rotation_rows(np.zeros((1, 3)), np.empty((1, 3, 3)), np.empty((1, 3, 3, 3)))
    implicit_rows(
        cp, R, cam, pt, np.ones((1, 3)), uv, np.full((2, 16), 1e-6), 1e-3,
        np.ones(1, dtype=np.bool_), np.empty((2, 3, 16)),
    )  # fmt: skip
