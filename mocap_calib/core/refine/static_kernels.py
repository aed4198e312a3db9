"""The static markers' Gauss-Newton triangulation compiled (numba): :func:`static_gn_rows`.

The iteration of :func:`~mocap_calib.core.refine.projection._static_triangulation` (the
ML triangulation of the static markers in pixels through the full model, paper eq. 4-6):
each step projects every observation, accumulates ``J_X^T J_X`` and ``J_X^T r`` per marker
and solves the 3 x 3 normal equations, until the largest step is below the tolerance.
numpy spends ~30 small passes per step on a few dozen observations (a paper4
refinement's Jacobian calls it ~5 times), here one pass per observation. The converged
markers equal the numpy reference's to rounding (its ``R X`` and ``Jpc R`` are BLAS sums
in another order, its solve LAPACK's): ``test/core/test_refine_kernels.py``. Used unless
``MOCAP_CALIB_NUMBA=0`` (``projection.COMPILED``).

Shapes: ``C`` cameras, ``M`` markers, ``S`` static observations.
"""

from __future__ import annotations

import numba
import numpy as np

from mocap_calib.core.geometry.kernels import solve3
from mocap_calib.core.refine.kernels import camera_point, pixel_jacobian_pc

__all__: list[str] = []


# One Gauss-Newton step: the projection and its point Jacobian (refine/kernels'
# camera_point and pixel_jacobian_pc, inlined) and the per-marker normal equations.
@numba.njit(cache=True, nogil=True)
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


def warm() -> None:
    """Compile (or load from numba's cache) :func:`static_gn_rows` for its one signature."""
    cp = np.zeros((2, 16))
    cp[:, 0:4] = (800.0, 800.0, 640.0, 512.0)
    cp[:, 15] = 1000.0
    cp[1, 13] = -200.0
    R = np.stack([np.eye(3)] * 2)
    cam = np.array([0, 1], dtype=np.int64)
    pt = np.zeros(2, dtype=np.int64)
    uv = np.array([[640.0, 512.0], [480.0, 512.0]])
    static_gn_rows(cp, R, cam, pt, uv, np.ones(1, dtype=np.bool_), 3, 1e-11, np.ones((1, 3)))
