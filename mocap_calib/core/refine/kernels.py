"""The wand reprojection of the refinement compiled (numba): :func:`project_rows`.

The same projection through the full camera model (eq. 4-5 and the pose) and the same
analytic Jacobian as :func:`~mocap_calib.core.refine.projection.project_points`, point by
point in one pass, writing only the free camera columns: numpy's version makes ~80
passes over the (W, 2, 16) arrays per linearisation (a paper4 refinement's 7,800 wand
observations took 10 ms of its 16 ms Jacobian, room16's 31,000 36 ms of 50 ms). Equal to
the numpy reference to rounding (its products ``R X`` and ``Jpc R`` are BLAS sums in
another order): ``test/core/test_refine_kernels.py``. Used by
:func:`~mocap_calib.core.refine.projection.project_wand` unless ``MOCAP_CALIB_NUMBA=0``.

Shapes: ``C`` cameras, ``P`` points, ``N`` observations, ``nf`` free camera parameters.
"""

from __future__ import annotations

import numpy as np

from mocap_calib.core import compiled
from mocap_calib.core.geometry.kernels import distort, distort_jacobian

__all__: list[str] = []


@compiled.njit(inline='always')
def camera_point(cp, R, c, X0, X1, X2):
    """Camera ``c``'s view of the world point ``(X0, X1, X2)`` mm (eq. 1, 4-5).

    Args:
        cp: (C, 16) camera parameters (``CAMERA_PARAMS`` order); R: (C, 3, 3) rotations.

    Returns:
        ``(x, y, z, xd, yd, u, v)``: normalised, depth (mm), distorted, pixels.
    """
    pcx = R[c, 0, 0] * X0 + R[c, 0, 1] * X1 + R[c, 0, 2] * X2 + cp[c, 13]
    pcy = R[c, 1, 0] * X0 + R[c, 1, 1] * X1 + R[c, 1, 2] * X2 + cp[c, 14]
    z = R[c, 2, 0] * X0 + R[c, 2, 1] * X1 + R[c, 2, 2] * X2 + cp[c, 15]
    x = pcx / z
    y = pcy / z
    xd, yd = distort(x, y, cp[c, 5], cp[c, 6], cp[c, 7], cp[c, 8], cp[c, 9])
    u = cp[c, 0] * xd + cp[c, 4] * yd + cp[c, 2]
    v = cp[c, 1] * yd + cp[c, 3]
    return x, y, z, xd, yd, u, v


@compiled.njit(inline='always')
def pixel_jacobian_pc(cp, c, x, y, z):
    """d(u, v) / d(camera-frame point) of :func:`camera_point` at its ``(x, y, z)``.

    Returns:
        ``(j00, j01, j02, j10, j11, j12)``: the (2, 3) Jacobian row by row.
    """
    fx = cp[c, 0]
    fy = cp[c, 1]
    s = cp[c, 4]
    d00, d01, d11 = distort_jacobian(x, y, cp[c, 5], cp[c, 6], cp[c, 7], cp[c, 8], cp[c, 9])
    a00 = fx * d00 + s * d01
    a01 = fx * d01 + s * d11
    a10 = fy * d01
    a11 = fy * d11
    iz = 1.0 / z
    return (
        a00 * iz,
        a01 * iz,
        -(a00 * x + a01 * y) * iz,
        a10 * iz,
        a11 * iz,
        -(a10 * x + a11 * y) * iz,
    )


@compiled.njit(inline='always')
def _camera_rows(jc, o, v):
    """Observation ``o``'s two camera rows times its camera's part of a vector:
    ``(jc[o, 0] . v, jc[o, 1] . v)``, summed in parameter order.

    Args:
        jc: (N, 2, nf) camera blocks; v: (nf,) the camera's part.
    """
    a0 = 0.0
    a1 = 0.0
    for j in range(jc.shape[2]):
        a0 += jc[o, 0, j] * v[j]
        a1 += jc[o, 1, j] * v[j]
    return a0, a1


# Long: one point's projection and its 2 x 16 + 2 x 3 Jacobian, written out term by term
# as project_points computes them (the distortion polynomial is camera.plumb_bob inlined).
@compiled.njit(cache=True, nogil=True)
def project_rows(cp, R, dR, cam_idx, pt_idx, points, free, jacobian, uv, jc, jx):
    """Project observation ``o`` of point ``pt_idx[o]`` into camera ``cam_idx[o]``.

    Args:
        cp: (C, 16) camera parameters (``CAMERA_PARAMS`` order).
        R: (C, 3, 3) rotations; dR: (C, 3, 3, 3) ``dR/dr_i`` (i first).
        cam_idx, pt_idx: (N,) int64 camera and point of each observation.
        points: (P, 3) world points, mm.
        free: (nf,) int64 indices of the free camera parameters.
        jacobian: also write ``jc`` and ``jx``.
        uv: (N, 2) written: pixels.
        jc: (N, 2, nf) written: d uv / d (free camera parameters).
        jx: (N, 2, 3) written: d uv / d X.
    """
    n = cam_idx.shape[0]
    nf = free.shape[0]
    full = np.empty((2, 16))
    for o in range(n):
        c = cam_idx[o]
        p = pt_idx[o]
        X0 = points[p, 0]
        X1 = points[p, 1]
        X2 = points[p, 2]
        x, y, z, xd, yd, u, v = camera_point(cp, R, c, X0, X1, X2)
        uv[o, 0] = u
        uv[o, 1] = v
        if not jacobian:
            continue
        fx = cp[c, 0]
        fy = cp[c, 1]
        s = cp[c, 4]
        j00, j01, j02, j10, j11, j12 = pixel_jacobian_pc(cp, c, x, y, z)
        full[0, 0] = xd
        full[0, 1] = 0.0
        full[0, 2] = 1.0
        full[0, 3] = 0.0
        full[0, 4] = yd
        full[1, 0] = 0.0
        full[1, 1] = yd
        full[1, 2] = 0.0
        full[1, 3] = 1.0
        full[1, 4] = 0.0
        xx = x * x
        yy = y * y
        xy2 = 2.0 * x * y
        r2 = xx + yy
        xr2 = x * r2
        yr2 = y * r2
        xr4 = xr2 * r2
        yr4 = yr2 * r2
        gx0, gx1, gx2, gx3, gx4 = xr2, xr4, xy2, r2 + 2.0 * xx, xr4 * r2
        gy0, gy1, gy2, gy3, gy4 = yr2, yr4, r2 + 2.0 * yy, xy2, yr4 * r2
        full[0, 5] = fx * gx0 + s * gy0
        full[0, 6] = fx * gx1 + s * gy1
        full[0, 7] = fx * gx2 + s * gy2
        full[0, 8] = fx * gx3 + s * gy3
        full[0, 9] = fx * gx4 + s * gy4
        full[1, 5] = fy * gy0
        full[1, 6] = fy * gy1
        full[1, 7] = fy * gy2
        full[1, 8] = fy * gy3
        full[1, 9] = fy * gy4
        for i in range(3):
            # d pc / d r_i = dR_i X
            e0 = dR[c, i, 0, 0] * X0 + dR[c, i, 0, 1] * X1 + dR[c, i, 0, 2] * X2
            e1 = dR[c, i, 1, 0] * X0 + dR[c, i, 1, 1] * X1 + dR[c, i, 1, 2] * X2
            e2 = dR[c, i, 2, 0] * X0 + dR[c, i, 2, 1] * X1 + dR[c, i, 2, 2] * X2
            full[0, 10 + i] = j00 * e0 + j01 * e1 + j02 * e2
            full[1, 10 + i] = j10 * e0 + j11 * e1 + j12 * e2
        full[0, 13] = j00
        full[0, 14] = j01
        full[0, 15] = j02
        full[1, 13] = j10
        full[1, 14] = j11
        full[1, 15] = j12
        for k in range(nf):
            jc[o, 0, k] = full[0, free[k]]
            jc[o, 1, k] = full[1, free[k]]
        for j in range(3):
            jx[o, 0, j] = j00 * R[c, 0, j] + j01 * R[c, 1, j] + j02 * R[c, 2, j]
            jx[o, 1, j] = j10 * R[c, 0, j] + j11 * R[c, 1, j] + j12 * R[c, 2, j]


@compiled.njit(cache=True, nogil=True)
def wand_normal_blocks(jc, jp, sw, r, pt, cam, Jc, Jp, U, gc, V3, g3):
    """The wand observations' share of the normal equations in one pass: each block
    weighted (``Jc = sw * jc``, ``Jp = sw * jp`` row by row, as numpy's broadcast
    product), the cameras' ``U[c] += Jc^T Jc``, ``gc[c] += Jc^T r`` and the points'
    ``V3[p] += Jp^T Jp``, ``g3[p] += Jp^T r``, summed in observation order.

    Args:
        jc: (N, 2, nf), jp: (N, 2, 3) unweighted d uv / d camera, d uv / d X.
        sw: (N, 2) square-root row weights; r: (N, 2) weighted residuals.
        pt, cam: (N,) int64 point and camera of each observation.
        Jc: (N, 2, nf), Jp: (N, 2, 3) written (the weighted blocks).
        U: (C, nf, nf), gc: (C, nf), V3: (P, 3, 3), g3: (P, 3) accumulated into (zeroed
            by the caller).
    """
    nf = jc.shape[2]
    for o in range(jc.shape[0]):
        c = cam[o]
        p = pt[o]
        s0 = sw[o, 0]
        s1 = sw[o, 1]
        r0 = r[o, 0]
        r1 = r[o, 1]
        for j in range(nf):
            Jc[o, 0, j] = jc[o, 0, j] * s0
            Jc[o, 1, j] = jc[o, 1, j] * s1
        for i in range(nf):
            a = Jc[o, 0, i]
            b = Jc[o, 1, i]
            gc[c, i] += a * r0 + b * r1
            for j in range(nf):
                U[c, i, j] += a * Jc[o, 0, j] + b * Jc[o, 1, j]
        for j in range(3):
            Jp[o, 0, j] = jp[o, 0, j] * s0
            Jp[o, 1, j] = jp[o, 1, j] * s1
        for i in range(3):
            a = Jp[o, 0, i]
            b = Jp[o, 1, i]
            g3[p, i] += a * r0 + b * r1
            for j in range(3):
                V3[p, i, j] += a * Jp[o, 0, j] + b * Jp[o, 1, j]


@compiled.njit(cache=True, nogil=True)
def wand_jv(jc, jp, sw, cam, pt, vc, vp, out):
    """The wand reprojection rows of the weighted ``J v``: ``out[o] = sw[o] * (jc[o]
    vc[cam[o]] + jp[o] vp[pt[o]])``.

    Args:
        jc: (N, 2, nf), jp: (N, 2, 3) unweighted blocks; sw: (N, 2) square-root weights.
        cam, pt: (N,) int64; vc: (C, nf) the cameras' and vp: (P, 3) the points' part of v.
        out: (N, 2) written.
    """
    for o in range(jc.shape[0]):
        p = pt[o]
        a0, a1 = _camera_rows(jc, o, vc[cam[o]])
        for j in range(3):
            a0 += jp[o, 0, j] * vp[p, j]
            a1 += jp[o, 1, j] * vp[p, j]
        out[o, 0] = sw[o, 0] * a0
        out[o, 1] = sw[o, 1] * a1


@compiled.njit(cache=True, nogil=True)
def point_cholesky(V, DV, mu, gp, L, z):
    """The damped point blocks' Cholesky factors: ``L[f] L[f]^T = V[f] + mu diag(DV[f])``
    (L lower triangular) and ``z[f] = L[f]^-1 gp[f]``.

    Args:
        V: (F, 6, 6) point blocks; DV: (F, 6) Marquardt's diagonal; mu: the damping;
            gp: (F, 6) the points' gradient.
        L: (F, 6, 6), z: (F, 6) written (L's upper triangle is not).

    Returns:
        False when a damped block is not positive definite (or not finite).
    """
    for f in range(V.shape[0]):
        for i in range(6):
            for j in range(i + 1):
                s = V[f, i, j]
                if i == j:
                    s += mu * DV[f, i]
                for k in range(j):
                    s -= L[f, i, k] * L[f, j, k]
                if i == j:
                    if not s > 0.0:
                        return False
                    L[f, i, i] = np.sqrt(s)
                else:
                    L[f, i, j] = s / L[f, j, j]
        for i in range(6):
            s = gp[f, i]
            for k in range(i):
                s -= L[f, i, k] * z[f, k]
            z[f, i] = s / L[f, i, i]
    return True


@compiled.njit(cache=True, nogil=True)
def reduced_blocks(L, jp, jc, pt, cam, f0, Y):
    """``Y[f - f0] = L[f]^-1 W_f^T``: the point-camera blocks of frame f whitened by its
    damped point block (``W_f V_f^-1 W_f^T = Y_f^T Y_f``, the Schur complement's update).

    Args:
        L: (F, 6, 6) :func:`point_cholesky` factors (lower triangles).
        jp: (N, 2, 3) weighted d uv / d X; jc: (N, 2, nf) weighted d uv / d camera.
        pt, cam: (N,) int64 point (``2 f + k``) and camera of each observation.
        f0: the first frame of ``Y``.
        Y: (n, 6, C, nf) written whole: rows (marker, xyz), columns (camera, param).
    """
    Y[:] = 0.0
    nf = jc.shape[2]
    h = np.empty((6, 2))
    for o in range(jp.shape[0]):
        p = pt[o]
        f = p // 2
        k = p % 2
        c = cam[o]
        b0 = 3 * k
        # h = L^-1 G, G (6, 2) = J_p^T in rows 3k..3k+2 (forward substitution; the rows
        # above 3k are zero)
        for i in range(b0, 6):
            for r in range(2):
                s = jp[o, r, i - b0] if i < b0 + 3 else 0.0
                for m in range(b0, i):
                    s -= L[f, i, m] * h[m, r]
                h[i, r] = s / L[f, i, i]
        fy = f - f0
        for i in range(b0, 6):
            h0 = h[i, 0]
            h1 = h[i, 1]
            for j in range(nf):
                Y[fy, i, c, j] += h0 * jc[o, 0, j] + h1 * jc[o, 1, j]


@compiled.njit(cache=True, nogil=True)
def point_steps(L, gp, jp, jc, pt, cam, dc, dp):
    """The points' back-substitution ``dp_f = -V_f^-1 (gp_f + W_f^T dc)``.

    Args:
        L: (F, 6, 6) :func:`point_cholesky` factors; gp: (F, 6) the points' gradient.
        jp: (N, 2, 3), jc: (N, 2, nf) weighted blocks; pt, cam: (N,) int64.
        dc: (C, nf) the cameras' step.
        dp: (F, 6) written.
    """
    F = gp.shape[0]
    t = np.zeros((F, 6))
    for o in range(jp.shape[0]):
        p = pt[o]
        a0, a1 = _camera_rows(jc, o, dc[cam[o]])
        b0 = 3 * (p % 2)
        f = p // 2
        for i in range(3):
            t[f, b0 + i] += jp[o, 0, i] * a0 + jp[o, 1, i] * a1
    y = np.empty(6)
    for f in range(F):
        for i in range(6):
            s = gp[f, i] + t[f, i]
            for k in range(i):
                s -= L[f, i, k] * y[k]
            y[i] = s / L[f, i, i]
        for i in range(5, -1, -1):
            s = y[i]
            for k in range(i + 1, 6):
                s -= L[f, k, i] * dp[f, k]
            dp[f, i] = s / L[f, i, i]
        for i in range(6):
            dp[f, i] = -dp[f, i]


def warm() -> None:
    """Compile (or load from numba's cache) the kernels for their one signature each."""
    cp = np.zeros((1, 16))
    cp[0, 0:4] = (800.0, 800.0, 640.0, 512.0)
    cp[0, 15] = 1000.0
    R = np.eye(3).reshape(1, 3, 3).copy()
    dR = np.zeros((1, 3, 3, 3))
    one = np.zeros(1, dtype=np.int64)
    free = np.arange(16, dtype=np.int64)
    project_rows(
        cp, R, dR, one, one, np.zeros((1, 3)), free, True,
        np.empty((1, 2)), np.empty((1, 2, 16)), np.empty((1, 2, 3)),
    )  # fmt: skip
    jp = np.ones((1, 2, 3))
    jc = np.ones((1, 2, 16))
    w = np.ones((1, 2))
    wand_normal_blocks(
        jc, jp, w, w, one, one, np.empty((1, 2, 16)), np.empty((1, 2, 3)),
        np.zeros((1, 16, 16)), np.zeros((1, 16)), np.zeros((2, 3, 3)), np.zeros((2, 3)),
    )  # fmt: skip
    wand_jv(jc, jp, w, one, one, np.ones((1, 16)), np.ones((1, 3)), np.empty((1, 2)))
    V = np.eye(6).reshape(1, 6, 6).copy()
    L = np.zeros((1, 6, 6))
    z = np.empty((1, 6))
    point_cholesky(V, np.ones((1, 6)), 1e-3, np.ones((1, 6)), L, z)
    reduced_blocks(L, jp, jc, one, one, 0, np.empty((1, 6, 1, 16)))
    point_steps(L, np.ones((1, 6)), jp, jc, one, one, np.ones((1, 16)), np.empty((1, 6)))
