"""Medians, percentiles and sorted sets equal to numpy's, without numpy.ma.

``np.median``, ``np.percentile``, ``np.unique`` (without ``return_*``) and
``np.setdiff1d`` ask ``np.ma`` whether their input is masked, which imports numpy.ma
(numpy.ma.core, numpy.ma.extras) the first time: 12-18 ms of a cold ``calibrate``
process, inside the calibration it prints, for a question whose answer is always no
here. These give numpy's results to the bit on plain float64 / integer arrays (the same
order statistics; the even median is ``np.mean`` of the two middle values, ``(a + b) / 2``;
the percentile numpy's ``linear`` interpolation, ``_lerp``), so the calibration path
calls them instead (``test/core/test_order_stats.py`` compares them with numpy's and checks
that a calibration in a fresh process leaves numpy.ma unimported).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

__all__ = ['median', 'percentile', 'unique', 'setdiff']


def _floats(values: npt.ArrayLike) -> Array:
    return np.asarray(values, dtype=np.float64).reshape(-1)


def median(values: npt.ArrayLike) -> float:
    """``float(np.median(values))`` of N values (any shape, read as float64): the middle
    order statistic, or the mean of the two middle ones; NaN when one is NaN or N = 0
    (numpy warns there)."""
    a = _floats(values)
    n = a.size
    if n == 0 or np.isnan(a).any():
        return float('nan')
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    p = np.partition(a, (h - 1, h))
    return float((p[h - 1] + p[h]) / 2)


def percentile(values: npt.ArrayLike, q: float) -> float:
    """``float(np.percentile(values, q))`` (method ``linear``) of N >= 1 values read as
    float64, ``q`` in [0, 100]; NaN when one is NaN.

    Raises:
        ValueError: no values, or ``q`` outside [0, 100] (numpy raises too).
    """
    a = _floats(values)
    n = a.size
    if n == 0 or not 0.0 <= q <= 100.0:
        raise ValueError(f'percentile: {n} values, q {q!r} (need >= 1 value, q in [0, 100])')
    if np.isnan(a).any():
        return float('nan')
    virtual = (n - 1) * (float(q) / 100)
    if virtual >= n - 1:  # numpy: both neighbours the largest (index -1), t from -1
        below = above = np.max(a)
        t = virtual + 1
    else:
        lo = int(virtual)  # floor: virtual >= 0
        t = virtual - lo
        p = np.partition(a, (lo, lo + 1))
        below, above = p[lo], p[lo + 1]
    diff = above - below
    # numpy's _lerp: from the nearer neighbour
    return float(above - diff * (1 - t) if t >= 0.5 else below + diff * t)


def unique(values: IntArray) -> IntArray:
    """``np.unique(values)`` of integers: the distinct values, sorted (same dtype)."""
    s = np.sort(np.asarray(values).reshape(-1))
    new = np.ones(s.size, dtype=bool)
    new[1:] = s[1:] != s[:-1]
    return s[new]


def setdiff(n: int, remove: IntArray) -> IntArray:
    """``np.setdiff1d(np.arange(n), remove)``: the indices 0..n-1 not in ``remove``
    (integers, any order, those outside [0, n) ignored), increasing, int64."""
    keep = np.ones(n, dtype=bool)
    r = np.asarray(remove, dtype=np.int64).reshape(-1)
    keep[r[(r >= 0) & (r < n)]] = False
    return np.flatnonzero(keep).astype(np.int64, copy=False)
