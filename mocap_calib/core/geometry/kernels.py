"""The matcher's undistortion compiled (numba): :func:`undistort_rows`.

The same Newton iteration as :func:`~mocap_calib.core.geometry.camera.undistort_normalized`
with one coefficient row per point, element by element in the same float64 operations
and order, all points stepped together until the largest step of any point is below the
tolerance (as the numpy batch stops): the results are equal to the last bit
(``test/core/test_matching_compiled.py``). A live frame of a distorted rig pays ~60 numpy
operations per Newton step in numpy, a few microseconds compiled. Used by
:meth:`RigGeometry.undistort` unless ``MOCAP_CALIB_NUMBA=0`` (``epipolar.COMPILED``).
"""

from __future__ import annotations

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


def warm() -> None:
    """Compile (or load from numba's cache) :func:`undistort_rows`."""
    xy = np.array([[0.1, -0.2], [0.3, 0.05]])
    dist = np.array([[-0.2, 0.05, 0.001, -0.001, 0.0]] * 2)
    undistort_rows(xy, dist, 50, 1e-15, np.empty((2, 2)))
