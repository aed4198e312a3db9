"""The matcher's undistortion and assignment compiled (numba): :func:`undistort_rows`
(called through :func:`undistort_points`), :func:`assign_rows`.

The same Newton iteration as :func:`~mocap_calib.core.geometry.camera.undistort_normalized`
with one coefficient row per point, element by element in the same float64 operations
and order, all points stepped together until the largest step of any point is below the
tolerance (as the numpy batch stops): the results are equal to the last bit
(``test/core/test_matching_compiled.py``). A live frame of a distorted rig pays ~60 numpy
operations per Newton step in numpy, a few microseconds compiled. Used by
:meth:`RigGeometry.undistort` unless ``MOCAP_CALIB_NUMBA=0`` (``epipolar.COMPILED``).

:func:`assign_rows` is the Hungarian step of :func:`~mocap_calib.core.geometry.epipolar.
assign_gated` (a calibration solves ~4000 small ones): the shortest augmenting path
algorithm of Jonker & Volgenant as described by Crouse (*On implementing 2D rectangular
assignment algorithms*, IEEE TAES 52(4), 2016), the method of
``scipy.optimize.linear_sum_assignment``, with its order of the columns searched and its
tie-breaking (a column yet unassigned first among equal path costs), so that the same
assignment comes out even where several are optimal (``test/core/test_epipolar.py``
against scipy). Compiled, it spares the command importing ``scipy.optimize`` (~0.2 s of
CPU at start-up); with ``MOCAP_CALIB_NUMBA=0`` scipy's solves instead.
"""

from __future__ import annotations

import math

import numpy as np

from mocap_calib.core import compiled
from mocap_calib.core.geometry.camera import (
    _UNDISTORT_MAX_ITER,
    _UNDISTORT_TOL,
    Array,
    plumb_bob,
    plumb_bob_jacobian,
)

__all__: list[str] = []

#: :func:`~mocap_calib.core.geometry.camera.plumb_bob` and its Jacobian inlined into the
#: kernels: the polynomial the numpy paths evaluate, operation for operation.
distort = compiled.njit(inline='always')(plumb_bob)
distort_jacobian = compiled.njit(inline='always')(plumb_bob_jacobian)


def undistort_points(xy_d: Array, dist: Array) -> Array:
    """:func:`undistort_rows` with the Newton settings of
    :func:`~mocap_calib.core.geometry.camera.undistort_normalized`: (N, 2) distorted
    normalised coordinates and (N, 5) or (5,) coefficients -> (N, 2) ideal ones (the
    inputs as C-contiguous, writable float64: one compiled signature)."""
    xy = np.require(xy_d, dtype=np.float64, requirements=['C', 'W'])
    rows = np.require(
        np.broadcast_to(dist, (xy.shape[0], 5)), dtype=np.float64, requirements=['C', 'W']
    )
    out = np.empty_like(xy)
    undistort_rows(xy, rows, _UNDISTORT_MAX_ITER, _UNDISTORT_TOL, out)
    return out


@compiled.njit(cache=True, nogil=True)
def undistort_rows(xy_d, dist, max_iter, tol, out):
    """Invert the plumb_bob distortion of N points by Newton iteration into ``out``.

    Args:
        xy_d: (N, 2) distorted normalised coordinates.
        dist: (N, 5) ``[k1, k2, p1, p2, k3]`` of each point's camera.
        max_iter: Newton steps at most; ``tol``: stop when every point's
            ``|dx| + |dy|`` is below it.
        out: (N, 2) written: ideal normalised coordinates.
    """
    n = xy_d.shape[0]
    for i in range(n):
        out[i, 0] = xy_d[i, 0]
        out[i, 1] = xy_d[i, 1]
    for _ in range(max_iter):
        largest = 0.0
        nan = False
        for i in range(n):
            x = out[i, 0]
            y = out[i, 1]
            k1, k2, p1, p2, k3 = dist[i, 0], dist[i, 1], dist[i, 2], dist[i, 3], dist[i, 4]
            xd, yd = distort(x, y, k1, k2, p1, p2, k3)
            d00, d01, d11 = distort_jacobian(x, y, k1, k2, p1, p2, k3)
            fx = xd - xy_d[i, 0]
            fy = yd - xy_d[i, 1]
            det = d00 * d11 - d01 * d01
            dx = (d11 * fx - d01 * fy) / det
            dy = (-d01 * fx + d00 * fy) / det
            out[i, 0] = x - dx
            out[i, 1] = y - dy
            step = abs(dx) + abs(dy)
            if step != step:
                nan = True
            elif step > largest:
                largest = step
        if not nan and largest < tol:
            break


@compiled.njit(cache=True, nogil=True)
def assign_rows(cost, col4row):
    """Minimum-cost assignment of every row of ``cost`` to a distinct column.

    Args:
        cost: (R, C) float64 costs, ``R <= C``, finite (the gated costs of
            :func:`~mocap_calib.core.geometry.epipolar.assign_gated`).
        col4row: (R,) int64, written: the column of each row.

    Returns:
        False when no finite assignment exists (a NaN or infinite cost), True otherwise.
    """
    nr, nc = cost.shape
    for r in range(nr):
        for j in range(nc):
            if not math.isfinite(cost[r, j]):
                return False
    u = np.zeros(nr)
    v = np.zeros(nc)
    shortest = np.empty(nc)
    path = np.full(nc, -1, dtype=np.int64)
    row4col = np.full(nc, -1, dtype=np.int64)
    remaining = np.empty(nc, dtype=np.int64)
    in_rows = np.zeros(nr, dtype=np.bool_)
    in_cols = np.zeros(nc, dtype=np.bool_)
    for r in range(nr):
        col4row[r] = -1
    for cur in range(nr):
        # Dijkstra from row `cur` over reduced costs to the nearest free column.
        for j in range(nc):
            remaining[j] = nc - 1 - j
            shortest[j] = np.inf
            in_cols[j] = False
        for r in range(nr):
            in_rows[r] = False
        n_left = nc
        min_val = 0.0
        i = cur
        sink = -1
        while sink == -1:
            in_rows[i] = True
            index = -1
            lowest = np.inf
            for it in range(n_left):
                j = remaining[it]
                reduced = min_val + cost[i, j] - u[i] - v[j]
                if reduced < shortest[j]:
                    path[j] = i
                    shortest[j] = reduced
                if shortest[j] < lowest or (shortest[j] == lowest and row4col[j] == -1):
                    lowest = shortest[j]
                    index = it
            min_val = lowest
            if index == -1:
                return False
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            in_cols[j] = True
            n_left -= 1
            remaining[index] = remaining[n_left]
        # Dual update, then the augmentation along the path.
        u[cur] += min_val
        for r in range(nr):
            if in_rows[r] and r != cur:
                u[r] += min_val - shortest[col4row[r]]
        for j in range(nc):
            if in_cols[j]:
                v[j] -= min_val - shortest[j]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            previous = col4row[i]
            col4row[i] = j
            j = previous
            if i == cur:
                break
    return True


@compiled.njit(cache=True, nogil=True)
def solve3_in(M, g, out, a, b):
    """``out = M^-1 g`` for a (3, 3) ``M`` (LU with partial pivoting; ``M``, ``g`` kept),
    in the caller's work buffers ``a`` (3, 3) and ``b`` (3,) (overwritten): no allocation
    per call in a loop over points."""
    for i in range(3):
        b[i] = g[i]
        for j in range(3):
            a[i, j] = M[i, j]
    for k in range(3):
        p = k
        best = abs(a[k, k])
        for i in range(k + 1, 3):
            v = abs(a[i, k])
            if v > best:
                best = v
                p = i
        if p != k:
            for j in range(3):
                t = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = t
            t = b[k]
            b[k] = b[p]
            b[p] = t
        inv = 1.0 / a[k, k]
        for i in range(k + 1, 3):
            a[i, k] *= inv
            f = a[i, k]
            for j in range(k + 1, 3):
                a[i, j] -= f * a[k, j]
            b[i] -= f * b[k]
    for i in range(2, -1, -1):
        s = b[i]
        for j in range(i + 1, 3):
            s -= a[i, j] * out[j]
        out[i] = s / a[i, i]


@compiled.njit(cache=True, nogil=True)
def solve3(M, g, out):
    """``out = M^-1 g`` for a (3, 3) ``M`` (LU with partial pivoting; ``M``, ``g`` kept)."""
    solve3_in(M, g, out, np.empty((3, 3)), np.empty(3))


@compiled.njit(cache=True, nogil=True)
def triangulate_rows(R, t, f, xy, mask, iterations, world_scale, out, valid):
    """Triangulate N points from ideal normalised views, point by point (paper eq. 6).

    What :func:`~mocap_calib.core.geometry.triangulate.triangulate_normalized` computes
    batched in numpy. The start is the inhomogeneous DLT: eq. 6's (2 C, 4) system ``A``
    with the point's last homogeneous coordinate fixed to 1, i.e. the minimiser of
    ``|A [X; 1]|^2``, ``X = -M[:3, :3]^-1 M[:3, 3]`` from ``M = A^T A`` (world coordinates
    scaled by ``world_scale``; one 3 x 3 LU, :func:`solve3_in`). It is not eq. 6's null
    vector (the smallest eigenvector of ``M``, 4 x 4 Jacobi: 1.1 of 1.5 us a point), but
    both minimise an algebraic error near the reprojection error's minimum, and the
    ``iterations`` Gauss-Newton steps on the focal-weighted normalised
    reprojection error (``H + 1e-12 tr(H) I``) then reach the same point to rounding
    (README, issue 18). A singular ``M[:3, :3]`` (a NaN view, rays parallel to rounding)
    gives a non-finite start and is not valid, as the null vector's ``Xh[3] = 0`` did;
    nearly parallel rays give a far, finite start, as before.

    Args:
        R: (C, 3, 3) world-to-camera rotations; t: (C, 3) translations, mm; f: (C,) mean
            focal lengths, px (the weights).
        xy: (N, C, 2) ideal normalised coordinates; mask: (N, C) which are seen.
        iterations: Gauss-Newton steps.
        world_scale: the linear system's length unit, mm.
        out: (N, 3) written: points, mm (NaN where not valid).
        valid: (N,) written: seen by >= 2 cameras with a finite linear solution.
    """
    n = xy.shape[0]
    c_count = R.shape[0]
    M = np.empty((4, 4))
    a = np.empty(4)
    lu = np.empty((3, 3))
    lu_b = np.empty(3)
    rhs = np.empty(3)
    X = np.empty(3)
    H = np.empty((3, 3))
    g = np.empty(3)
    jx = np.empty(3)
    jy = np.empty(3)
    step = np.empty(3)
    for i in range(n):
        seen = 0
        for c in range(c_count):
            if mask[i, c]:
                seen += 1
        valid[i] = False
        out[i, 0] = np.nan
        out[i, 1] = np.nan
        out[i, 2] = np.nan
        if seen < 2:
            continue
        for p in range(4):
            for q in range(4):
                M[p, q] = 0.0
        for c in range(c_count):
            if not mask[i, c]:
                continue
            for axis in range(2):
                u = xy[i, c, axis]
                for k in range(3):
                    a[k] = (u * R[c, 2, k] - R[c, axis, k]) * world_scale
                a[3] = u * t[c, 2] - t[c, axis]
                for p in range(4):
                    for q in range(4):
                        M[p, q] += a[p] * a[q]
        for k in range(3):
            rhs[k] = -M[k, 3]
        solve3_in(M, rhs, X, lu, lu_b)  # M[:3, :3] of the 4 x 4 M
        finite = True
        for k in range(3):
            X[k] *= world_scale
            if not math.isfinite(X[k]):
                finite = False
        if not finite:
            continue
        for _ in range(iterations):
            for p in range(3):
                g[p] = 0.0
                for q in range(3):
                    H[p, q] = 0.0
            for c in range(c_count):
                if not mask[i, c]:
                    continue
                px = R[c, 0, 0] * X[0] + R[c, 0, 1] * X[1] + R[c, 0, 2] * X[2] + t[c, 0]
                py = R[c, 1, 0] * X[0] + R[c, 1, 1] * X[1] + R[c, 1, 2] * X[2] + t[c, 1]
                z = R[c, 2, 0] * X[0] + R[c, 2, 1] * X[1] + R[c, 2, 2] * X[2] + t[c, 2]
                if abs(z) < 1e-9:
                    z = 1e-9
                x = px / z
                y = py / z
                w = f[c]
                rx = (x - xy[i, c, 0]) * w
                ry = (y - xy[i, c, 1]) * w
                wz = w / z
                for k in range(3):
                    jx[k] = (R[c, 0, k] - x * R[c, 2, k]) * wz
                    jy[k] = (R[c, 1, k] - y * R[c, 2, k]) * wz
                for p in range(3):
                    g[p] += jx[p] * rx + jy[p] * ry
                    for q in range(3):
                        H[p, q] += jx[p] * jx[q] + jy[p] * jy[q]
            damp = 1e-12 * (H[0, 0] + H[1, 1] + H[2, 2])
            for p in range(3):
                H[p, p] += damp
            solve3_in(H, g, step, lu, lu_b)
            for k in range(3):
                X[k] -= step[k]
        valid[i] = True
        for k in range(3):
            out[i, k] = X[k]


def warm() -> None:
    """Compile (or load from numba's cache) :func:`undistort_rows` and :func:`assign_rows`."""
    xy = np.array([[0.1, -0.2], [0.3, 0.05]])
    dist = np.array([[-0.2, 0.05, 0.001, -0.001, 0.0]] * 2)
    undistort_rows(xy, dist, 50, 1e-15, np.empty((2, 2)))
    assign_rows(np.array([[1.0, 2.0, 0.5], [0.2, 3.0, 1.0]]), np.empty(2, dtype=np.int64))
    R = np.stack([np.eye(3)] * 2)
    t = np.array([[0.0, 0.0, 1000.0], [-200.0, 0.0, 1000.0]])
    xy3 = np.array([[[0.01, 0.02], [-0.19, 0.02]]])
    triangulate_rows(
        R, t, np.array([800.0, 800.0]), xy3, np.ones((1, 2), dtype=np.bool_), 3, 1000.0,
        np.empty((1, 3)), np.empty(1, dtype=np.bool_),
    )  # fmt: skip
