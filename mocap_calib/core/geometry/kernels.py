"""The matcher's undistortion and assignment compiled (numba): :func:`undistort_rows`,
:func:`assign_rows`.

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

import numba
import numpy as np

__all__: list[str] = []


@numba.njit(cache=True, nogil=True)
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
            k1 = dist[i, 0]
            k2 = dist[i, 1]
            p1 = dist[i, 2]
            p2 = dist[i, 3]
            k3 = dist[i, 4]
            x = out[i, 0]
            y = out[i, 1]
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xy_d[i, 0]
            fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - xy_d[i, 1]
            j11 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            j12 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            j21 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            j22 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            det = j11 * j22 - j12 * j21
            dx = (j22 * fx - j12 * fy) / det
            dy = (-j21 * fx + j11 * fy) / det
            out[i, 0] = x - dx
            out[i, 1] = y - dy
            step = abs(dx) + abs(dy)
            if step != step:
                nan = True
            elif step > largest:
                largest = step
        if not nan and largest < tol:
            break


@numba.njit(cache=True, nogil=True)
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


def warm() -> None:
    """Compile (or load from numba's cache) :func:`undistort_rows` and :func:`assign_rows`."""
    xy = np.array([[0.1, -0.2], [0.3, 0.05]])
    dist = np.array([[-0.2, 0.05, 0.001, -0.001, 0.0]] * 2)
    undistort_rows(xy, dist, 50, 1e-15, np.empty((2, 2)))
    assign_rows(np.array([[1.0, 2.0, 0.5], [0.2, 3.0, 1.0]]), np.empty(2, dtype=np.int64))
