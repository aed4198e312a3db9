"""The blob measurement compiled (numba): one pass over each ROI instead of ~60 numpy ops.

:func:`measure_rois` computes, per candidate, exactly what the numpy stage of
:mod:`mocap_calib.core.detection.measure` computes (the same ROI, ring statistics,
window, neighbour rims, weights ``max(I - b - k s, 0)``, half-maximum set, saturated
plateau, border and mask tests, in the same float32 / float64 precisions): centres agree
to 1e-6 px (``test/core/test_detect.py``). It is 5-8x faster per frame
(``bench/bench_detect.py`` prints both). Compiled once per machine into numba's cache
(``./run setup`` warms it: the first compilation takes 5-15 s).

Fast mode's whole frame without a mask is one call too (:func:`fast_frame`: the strided
components of :func:`strided_boxes`, their measurement and :func:`pack`); the numpy
stage makes the same components with ``cv2.connectedComponentsWithStats``.

Outputs, ``out (K, 17)`` float64, per candidate: ``0`` total weight, ``1-2`` weighted
centre ``(u, v)``, ``3-5`` weighted central moments ``c_xx, c_yy, c_xy``, ``6`` area of the
half-maximum set (px), ``7-9`` its central moments, ``10`` peak contrast (DN above the
local background), ``11`` local background (DN), ``12`` saturated pixels, ``13-14`` their
centre, ``15`` touches the border margin, ``16`` touches a masked pixel (1 or 0), ``17``
aspect, ``18`` circularity, ``19`` the first filter failed (:data:`REASONS`).
"""

from __future__ import annotations

import itertools
import math
from typing import Final

import numpy as np

from mocap_calib.core import compiled
from mocap_calib.core.detection.config import _BORDER_FRACTION, _MIN_NOISE_DN, _WINDOW_MARGIN_PX

__all__: list[str] = []

#: Columns of ``out``.
N_OUT: Final = 20
#: Filter names by the code in ``out[:, 19]`` (0 = kept).
REASONS: Final = (
    '',
    'refine_failed',
    'border',
    'masked',
    'faint',
    'too_small',
    'too_large',
    'saturated',
    'merged',
    'not_circular',
)


@compiled.njit(cache=True, nogil=True)
def _lower_median(values, n):
    """The ((n - 1) // 2)-th smallest of ``values[:n]`` (quickselect; reorders them)."""
    kth = (n - 1) // 2
    lo = 0
    hi = n - 1
    while lo < hi:
        pivot = values[(lo + hi) // 2]
        i = lo
        j = hi
        while i <= j:
            while values[i] < pivot:
                i += 1
            while values[j] > pivot:
                j -= 1
            if i <= j:
                t = values[i]
                values[i] = values[j]
                values[j] = t
                i += 1
                j -= 1
        if kth <= j:
            hi = j
        elif kth >= i:
            lo = i
        else:
            break
    return values[kth]


@compiled.njit(cache=True, nogil=True)
def _lower_median_counted(values, n, counts):
    """:func:`_lower_median` of float32 ``values[:n]`` that are integers 0-255 (mono8 grey
    levels and their distances), by counting: the same value, a few times faster on a
    ROI's ring. ``counts (256,)`` int32 is zero before and after."""
    for j in range(n):
        counts[int(values[j])] += 1
    kth = (n - 1) // 2
    total = 0
    level = 0
    while True:
        total += counts[level]
        if total > kth:
            break
        level += 1
    for j in range(n):
        counts[int(values[j])] = 0
    return np.float32(level)


@compiled.njit(cache=True, nogil=True)
def _hidden(mask, y, x, height, width):
    return mask[min(max(y, 0), height - 1), min(max(x, 0), width - 1)] != 0


@compiled.njit(cache=True, nogil=True)
def _disc_run(first_x, n, cx, dy, reach2):
    """``(lo, hi)``: the run of ``x = first_x + lo .. first_x + hi`` (of ``n``) inside the
    window, ``dy * dy + dx * dx <= reach2`` in float32 with ``dx = float32(x - cx)``
    (empty: ``lo > hi``). The same test as the per-pixel loop, so the same pixels."""
    rest = float(reach2) - float(dy) * float(dy)
    half = math.sqrt(rest) if rest > 0.0 else 0.0
    lo = min(max(int(math.ceil(cx - half)) - first_x, 0), n - 1)
    hi = min(max(int(math.floor(cx + half)) - first_x, 0), n - 1)
    while lo > 0 and _in_disc(first_x + lo - 1, cx, dy, reach2):
        lo -= 1
    while lo < n and not _in_disc(first_x + lo, cx, dy, reach2):
        lo += 1
    if lo >= n:
        return n, n - 1
    hi = max(hi, lo)
    while hi < n - 1 and _in_disc(first_x + hi + 1, cx, dy, reach2):
        hi += 1
    while hi > lo and not _in_disc(first_x + hi, cx, dy, reach2):
        hi -= 1
    return lo, hi


@compiled.njit(cache=True, nogil=True)
def _in_disc(x, cx, dy, reach2):
    dx = np.float32(x - cx)
    return dy * dy + dx * dx <= reach2


# Long: one numba-compiled pass over every ROI, kept whole like the numpy stage it
# mirrors (core/detection/measure.py, the reference).
@compiled.njit(cache=True, nogil=True)
def measure_rois(
    gray, mask, has_mask, centre, radius, half, saturation_dn, weight_k, border_m, limits, out
):
    """Measure ``K`` candidates in ``(2 half + 1)``-square ROIs into ``out (K, N_OUT)``.

    Args:
        gray: ``(H, W)`` uint8 or uint16 image.
        mask: ``(H, W)`` uint8, non-zero = ignored (any ``(1, 1)`` array when not
            ``has_mask``).
        has_mask: Whether ``mask`` applies.
        centre: ``(K, 2)`` float64 coarse centres ``(u, v)``.
        radius: ``(K,)`` float64 radius bounds; the window reaches 3 px beyond.
        half: ROI half-size (the ring of its border gives the local background).
        saturation_dn: Saturation level, DN.
        weight_k: ``weight_k_sigma``.
        border_m: ``border_margin_px``.
        limits: ``(7,)`` float64: ``min_contrast_dn, min_area_px, max_area_px,
            min_circularity, max_aspect``, saturated rejected (1/0), merged rejected (1/0).
        out: Written, see the module docstring.
    """
    height, width = gray.shape
    k = centre.shape[0]
    size = 2 * half + 1
    sbuf = np.empty((size, size), np.float32)
    ring = np.empty(4 * size, np.float32)
    small = gray.itemsize == 1  # mono8: the ring's medians by counting
    counts = np.zeros(256, np.int32)
    close = np.empty(k, np.intp)
    reach = radius + _WINDOW_MARGIN_PX
    for i in range(k):
        cx = centre[i, 0]
        cy = centre[i, 1]
        x0 = int(np.rint(cx)) - half
        y0 = int(np.rint(cy)) - half
        # local background and noise: median and MAD of the ROI's border pixels
        n = 0
        for c in range(size):
            xc = min(max(x0 + c, 0), width - 1)
            ring[n] = gray[min(max(y0, 0), height - 1), xc]
            ring[n + 1] = gray[min(max(y0 + size - 1, 0), height - 1), xc]
            n += 2
        for r in range(1, size - 1):
            yc = min(max(y0 + r, 0), height - 1)
            ring[n] = gray[yc, min(max(x0, 0), width - 1)]
            ring[n + 1] = gray[yc, min(max(x0 + size - 1, 0), width - 1)]
            n += 2
        if small:  # grey levels and their distances to bg: integers 0-255
            bg = _lower_median_counted(ring, n, counts)
            for j in range(n):
                ring[j] = abs(ring[j] - bg)
            spread = _lower_median_counted(ring, n, counts)
        else:
            bg = _lower_median(ring, n)
            for j in range(n):
                ring[j] = abs(ring[j] - bg)
            spread = _lower_median(ring, n)
        noise = max(np.float32(1.4826) * spread, np.float32(_MIN_NOISE_DN))
        nclose = 0
        for j in range(k):
            if j != i:
                gx = cx - centre[j, 0]
                gy = cy - centre[j, 1]
                if math.sqrt(gx * gx + gy * gy) < reach[i] + reach[j]:
                    close[nclose] = j
                    nclose += 1
        # the window's box inside the ROI
        ri = radius[i]
        reach2 = np.float32(reach[i] * reach[i])
        # (pixels outside the image are never in the window)
        r0 = max(0, int(math.floor(cy - reach[i])) - y0, -y0)
        r1 = min(size - 1, int(math.ceil(cy + reach[i])) - y0, height - 1 - y0)
        c0 = max(0, int(math.floor(cx - reach[i])) - x0, -x0)
        c1 = min(size - 1, int(math.ceil(cx + reach[i])) - x0, width - 1 - x0)
        peak = np.float32(0.0)
        cut = np.float32(weight_k) * noise
        # the box of the pixels above the weight cut (the only ones counted below when
        # the half maximum and the saturation level are above the cut too)
        br0 = size
        br1 = -1
        bc0 = size
        bc1 = -1
        # (rows as slices indexed from 0: no check for negative indices per pixel)
        for r in range(r0, r1 + 1):
            y = y0 + r
            dy = np.float32(y - cy)
            g_row = gray[y, x0 + c0 : x0 + c1 + 1]
            s_row = sbuf[r, c0 : c1 + 1]
            width_r = c1 - c0 + 1
            if nclose == 0 and not has_mask and width_r > 0:
                # The window's pixels of this row are one run: d2 grows with |x - cx|
                # (rounding is monotonic), so find its ends and read only them between.
                lo, hi = _disc_run(x0 + c0, width_r, cx, dy, reach2)
                s_row[:lo] = -np.inf
                s_row[hi + 1 :] = -np.inf
                for cc in range(lo, hi + 1):
                    s = np.float32(g_row[cc]) - bg
                    s_row[cc] = s
                    if s > peak:
                        peak = s
                    if s > cut:
                        c = c0 + cc
                        br0 = min(br0, r)
                        br1 = max(br1, r)
                        bc0 = min(bc0, c)
                        bc1 = max(bc1, c)
                continue
            for cc in range(width_r):
                x = x0 + c0 + cc
                dx = np.float32(x - cx)
                d2 = dy * dy + dx * dx
                inside = bool(d2 <= reach2)
                if inside and has_mask:
                    inside = mask[y, x] == 0
                if inside and nclose:
                    own = math.sqrt(d2) - ri
                    for q in range(nclose):
                        j = close[q]
                        ox = np.float32(x - centre[j, 0])
                        oy = np.float32(y - centre[j, 1])
                        if own > math.sqrt(oy * oy + ox * ox) - radius[j]:
                            inside = False
                            break
                if inside:
                    s = np.float32(g_row[cc]) - bg
                    s_row[cc] = s
                    if s > peak:
                        peak = s
                    if s > cut:
                        c = c0 + cc
                        br0 = min(br0, r)
                        br1 = max(br1, r)
                        bc0 = min(bc0, c)
                        bc1 = max(bc1, c)
                else:  # outside the window: passes none of the tests below
                    s_row[cc] = -np.inf
        half_max = np.float32(0.5) * peak
        solid = max(np.float32(_BORDER_FRACTION) * peak, cut)
        sat_level = np.float32(saturation_dn) - bg
        if half_max >= cut and sat_level > cut:
            r0, r1, c0, c1 = br0, br1, bc0, bc1
        w0 = wx = wy = wxx = wyy = wxy = 0.0
        h0 = hx = hy = hxx = hyy = hxy = 0.0
        s0 = sx = sy = 0.0
        border = False
        touches = False
        # A pixel can be saturated only when the peak is; it can touch the border
        # margin or the mask only when the box reaches them (else those tests are skipped).
        any_sat = peak >= sat_level
        check_solid = (
            has_mask
            or y0 + r0 < border_m
            or y0 + r1 > height - 1 - border_m
            or x0 + c0 < border_m
            or x0 + c1 > width - 1 - border_m
        )
        for r in range(r0, r1 + 1):
            y = y0 + r
            dy = float(y) - cy
            edge_y = y < border_m or y > height - 1 - border_m
            s_row = sbuf[r, c0 : c1 + 1]
            # The row's sums over x first, then its dy once: 3 products a pixel for each
            # set of moments instead of 6 (the same sums, up to rounding).
            rw0 = rwx = rwxx = 0.0
            rh0 = rhx = rhxx = 0.0
            rs0 = rsx = 0.0
            for cc in range(c1 - c0 + 1):
                c = c0 + cc
                s = s_row[cc]
                dx = float(x0 + c) - cx
                w = s - cut
                if w > 0.0:
                    wf = float(w)
                    wdx = wf * dx
                    rw0 += wf
                    rwx += wdx
                    rwxx += wdx * dx
                if s > half_max:
                    rh0 += 1.0
                    rhx += dx
                    rhxx += dx * dx
                if any_sat and s >= sat_level:
                    rs0 += 1.0
                    rsx += dx
                if check_solid and s > solid:
                    x = x0 + c
                    if edge_y or x < border_m or x > width - 1 - border_m:
                        border = True
                    if has_mask and not touches:
                        touches = (
                            (r > 0 and _hidden(mask, y - 1, x, height, width))
                            or (r < size - 1 and _hidden(mask, y + 1, x, height, width))
                            or (c > 0 and _hidden(mask, y, x - 1, height, width))
                            or (c < size - 1 and _hidden(mask, y, x + 1, height, width))
                        )
            w0 += rw0
            wx += rwx
            wy += rw0 * dy
            wxx += rwxx
            wyy += rw0 * dy * dy
            wxy += rwx * dy
            h0 += rh0
            hx += rhx
            hy += rh0 * dy
            hxx += rhxx
            hyy += rh0 * dy * dy
            hxy += rhx * dy
            s0 += rs0
            sx += rsx
            sy += rs0 * dy
        out[i, 0] = w0
        if w0 > 0.0:
            mx = wx / w0
            my = wy / w0
            out[i, 1] = cx + mx
            out[i, 2] = cy + my
            out[i, 3] = wxx / w0 - mx * mx
            out[i, 4] = wyy / w0 - my * my
            out[i, 5] = wxy / w0 - mx * my
        else:
            out[i, 1:6] = np.nan
        out[i, 6] = h0
        if h0 > 0.0:
            mx = hx / h0
            my = hy / h0
            out[i, 7] = hxx / h0 - mx * mx
            out[i, 8] = hyy / h0 - my * my
            out[i, 9] = hxy / h0 - mx * my
        else:
            out[i, 7:10] = np.nan
        out[i, 10] = peak
        out[i, 11] = bg
        out[i, 12] = s0
        if s0 > 0.0:
            out[i, 13] = cx + sx / s0
            out[i, 14] = cy + sy / s0
        else:
            out[i, 13:15] = np.nan
        out[i, 15] = 1.0 if border else 0.0
        out[i, 16] = 1.0 if touches else 0.0
        # aspect of the weighted moments, circularity of the half-maximum set
        aspect = np.nan
        circularity = np.nan
        if w0 > 0.0:
            tr = out[i, 3] + out[i, 4]
            det = out[i, 3] * out[i, 4] - out[i, 5] * out[i, 5]
            disc = math.sqrt(max(0.25 * tr * tr - det, 0.0))
            aspect = math.sqrt(max(0.5 * tr + disc, 1e-12) / max(0.5 * tr - disc, 1e-12))
        if h0 > 0.0:
            det_hm = (out[i, 7] + 1.0 / 12.0) * (out[i, 8] + 1.0 / 12.0) - out[i, 9] * out[i, 9]
            circularity = h0 / (4.0 * math.pi * math.sqrt(max(det_hm, 1e-12)))
        out[i, 17] = aspect
        out[i, 18] = circularity
        # the first failed filter (0 = kept), in the order of detector._finish's tests
        code = 0
        if not (w0 > 0.0 and np.isfinite(out[i, 1]) and np.isfinite(out[i, 2])):
            code = 1
        elif border:
            code = 2
        elif touches:
            code = 3
        elif peak < limits[0]:
            code = 4
        elif h0 < limits[1]:
            code = 5
        elif h0 > limits[2]:
            code = 6
        elif limits[5] > 0.0 and s0 > 0.0:
            code = 7
        elif limits[6] > 0.0 and aspect > limits[4]:
            code = 8
        elif circularity < limits[3]:
            code = 9
        out[i, 19] = code


@compiled.njit(cache=True, nogil=True)
def background_stats(gray, row_step, col_step, bins):
    """Median and one-sigma-below quantile of ``gray[::row_step, ::col_step]`` (DN).

    The same quantiles as ``threshold._background_stats`` (the first level whose
    cumulative count reaches 15.87 % and 50 % of the samples).
    """
    # Four histograms summed at the end: a background frame hits the same few bins, and
    # one histogram would make each increment wait for the previous one's store.
    # (mono16: one, the histogram itself is larger than the samples)
    split = bins <= 4096
    parts = np.zeros((4 if split else 1, bins), np.int32)
    height, width = gray.shape
    n = 0
    for y in range(0, height, row_step):
        row = gray[y]
        x = 0
        while split and x + 3 * col_step < width:
            parts[0, row[x]] += 1
            parts[1, row[x + col_step]] += 1
            parts[2, row[x + 2 * col_step]] += 1
            parts[3, row[x + 3 * col_step]] += 1
            x += 4 * col_step
        while x < width:
            parts[0, row[x]] += 1
            x += col_step
        n += (width + col_step - 1) // col_step
    hist = parts[0].copy()
    for p in range(1, parts.shape[0]):
        hist += parts[p]
    low_target = n * 0.1587
    mid_target = n * 0.5
    low = -1
    total = 0
    for level in range(bins):
        total += hist[level]
        if low < 0 and total >= low_target:
            low = level
        if total >= mid_target:
            return float(level), float(low)
    return float(bins - 1), float(max(low, 0))


@compiled.njit(cache=True, nogil=True)
def _row_max(row, start, stop):
    """Largest of ``row[start:stop]`` (``stop > start``).

    A select over a slice indexed from 1, which the compiler vectorises: indexing ``row``
    itself by ``start + i`` would be checked for negative indices element by element
    (10-15x slower).
    """
    segment = row[start:stop]
    top = segment[0]
    for x in range(1, segment.size):
        v = segment[x]
        top = v if v > top else top
    return top


@compiled.njit(cache=True, nogil=True)
def _root(parent, a):
    """Root of ``a`` in the union-find forest ``parent`` (path halving)."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@compiled.njit(cache=True, nogil=True)
def _grown(values, size):
    bigger = np.empty(size, values.dtype)
    bigger[: values.size] = values
    return bigger


@compiled.njit(cache=True, nogil=True)
def strided_boxes(gray, step, level, max_foreground):
    """8-connected components of the samples ``gray[::step, ::step] > level``.

    What ``cv2.connectedComponentsWithStats(connectivity=8)`` gives on that strided binary
    image, without making it: each sampled row is read as runs of foreground samples
    (a row whose pixels are all at or below ``level``, nearly every row, costs one
    contiguous max), runs touching a run of the row above (8-neighbourhood) are joined in
    a union-find forest whose roots are the first run of each component.

    Args:
        gray: ``(H, W)`` uint8 or uint16 image.
        step: Sampling step (fast mode's ``stride``).
        level: Threshold, DN (a sample is foreground when above it).
        max_foreground: Stop when more samples than this are foreground.

    Returns:
        ``(n_foreground, boxes)``: the foreground samples counted (above
        ``max_foreground``: stopped, no boxes) and ``boxes (K, 4)`` int64 ``(j0, i0, j1,
        i1)``, first and last sample column and row of each component, in the raster
        order of the components' first samples.
    """
    height, width = gray.shape
    above = int(math.floor(level))  # grey levels are integers: x > level is x > floor(level)
    cap = 64
    run_j0 = np.empty(cap, np.int64)
    run_j1 = np.empty(cap, np.int64)
    run_i = np.empty(cap, np.int64)
    parent = np.empty(cap, np.int64)
    n_runs = 0
    prev0 = 0  # the runs of the previous sampled row: [prev0, prev1)
    prev1 = 0
    n_fg = 0
    cols = (width + step - 1) // step
    starts = np.empty(cols // 2 + 1, np.int64)
    ends = np.empty(cols // 2 + 1, np.int64)
    i = 0
    for y in range(0, height, step):
        row = gray[y]
        first = n_runs
        if int(_row_max(row, 0, width)) > above:
            # this row's runs of foreground samples, then their links to the row above
            m = 0
            inside = False
            for j in range(cols):
                fg = row[j * step] > above
                if fg and not inside:
                    starts[m] = j
                    inside = True
                elif inside and not fg:
                    ends[m] = j - 1
                    m += 1
                    inside = False
            if inside:
                ends[m] = cols - 1
                m += 1
            p = prev0
            for r in range(m):
                start = starts[r]
                end = ends[r]
                n_fg += end - start + 1
                if n_fg > max_foreground:
                    return n_fg, np.empty((0, 4), np.int64)
                if n_runs == cap:
                    cap *= 2
                    run_j0 = _grown(run_j0, cap)
                    run_j1 = _grown(run_j1, cap)
                    run_i = _grown(run_i, cap)
                    parent = _grown(parent, cap)
                run_j0[n_runs] = start
                run_j1[n_runs] = end
                run_i[n_runs] = i
                parent[n_runs] = n_runs
                # runs of the row above ending left of this one's neighbourhood are done
                while p < prev1 and run_j1[p] < start - 1:
                    p += 1
                q = p
                while q < prev1 and run_j0[q] <= end + 1:
                    a = _root(parent, q)
                    b = _root(parent, n_runs)
                    if a < b:
                        parent[b] = a
                    elif b < a:
                        parent[a] = b
                    q += 1
                n_runs += 1
        prev0 = first
        prev1 = n_runs
        i += 1
    component = np.empty(n_runs, np.int64)
    boxes = np.empty((n_runs, 4), np.int64)
    n = 0
    for r in range(n_runs):
        root = _root(parent, r)
        if root == r:  # the first run of its component (roots are the smallest index)
            component[r] = n
            boxes[n, 0] = run_j0[r]
            boxes[n, 1] = run_i[r]
            boxes[n, 2] = run_j1[r]
            boxes[n, 3] = run_i[r]
            n += 1
        else:
            c = component[root]
            component[r] = c
            boxes[c, 0] = min(boxes[c, 0], run_j0[r])
            boxes[c, 2] = max(boxes[c, 2], run_j1[r])
            boxes[c, 3] = max(boxes[c, 3], run_i[r])
    return n_fg, boxes[:n]


@compiled.njit(cache=True, nogil=True)
def fast_frame(
    gray,
    step,
    level,
    max_foreground,
    extra_radius,
    max_candidates,
    max_radius,
    roi_half,
    saturation_dn,
    weight_k,
    border_m,
    limits,
):
    """Fast mode's candidates and their measurement in one call (no reflection mask).

    The candidates are the components of :func:`strided_boxes`: centre the box's centre
    and radius bound ``0.5 (max(w, h) - 1) step + step - 1 + extra_radius`` (full
    resolution), as ``measure._candidates_from_components`` computes them. They are
    measured (:func:`measure_rois`, the ROI half-size of ``detector._half_size``) when
    there are at most ``max_candidates`` and every radius bound is at most
    ``max_radius``.

    Returns:
        ``(status, centre (K, 2), radius (K,), out (K, N_OUT))``: status 0 measured,
        1 too much foreground (``out`` empty), 2 not measured (too many or too large
        candidates: the caller's general stage caps and filters them), 3 measured with
        an elongated candidate (``aspect > limits[4]``: to be split or flagged).
    """
    n_fg, boxes = strided_boxes(gray, step, level, max_foreground)
    k = boxes.shape[0]
    centre = np.empty((k, 2))
    radius = np.empty(k)
    if n_fg > max_foreground:
        return 1, centre, radius, np.empty((0, N_OUT))
    largest = 0.0
    for c in range(k):
        w = boxes[c, 2] - boxes[c, 0] + 1
        h = boxes[c, 3] - boxes[c, 1] + 1
        centre[c, 0] = (boxes[c, 0] + 0.5 * (w - 1)) * step
        centre[c, 1] = (boxes[c, 1] + 0.5 * (h - 1)) * step
        radius[c] = 0.5 * (max(w, h) - 1) * step + step - 1 + extra_radius
        largest = max(largest, radius[c])
    if k > max_candidates or largest > max_radius:
        return 2, centre, radius, np.empty((0, N_OUT))
    out = np.empty((k, N_OUT))
    if k:
        half = min(roi_half, int(math.ceil(largest + _WINDOW_MARGIN_PX)) + 2)
        no_mask = np.zeros((1, 1), np.uint8)
        measure_rois(
            gray,
            no_mask,
            False,
            centre,
            radius,
            half,
            saturation_dn,
            weight_k,
            border_m,
            limits,
            out,
        )
    for c in range(k):
        if out[c, 17] > limits[4]:
            return 3, centre, radius, out
    return 0, centre, radius, out


@compiled.njit(cache=True, nogil=True)
def _packed_rows(out):
    """:func:`pack`, and ``order (N,)``: the row of ``out`` of each detection."""
    k = out.shape[0]
    counts = np.zeros(len(REASONS), np.int64)
    for c in range(k):
        counts[int(out[c, 19])] += 1
    kept = np.empty(counts[0], np.intp)
    n = 0
    for c in range(k):
        if out[c, 19] == 0.0:
            kept[n] = c
            n += 1
    by_u = kept[np.argsort(out[kept, 1], kind='mergesort')]
    order = by_u[np.argsort(out[by_u, 2], kind='mergesort')]  # lexsort((u, v))
    uv = np.empty((n, 2))
    size = np.empty(n)
    intensity = np.empty(n)
    saturated = np.empty(n, np.bool_)
    for r in range(n):
        c = order[r]
        uv[r, 0] = out[c, 1]
        uv[r, 1] = out[c, 2]
        size[r] = math.sqrt(out[c, 6] * (4.0 / math.pi))
        intensity[r] = out[c, 10] + out[c, 11]
        saturated[r] = out[c, 12] > 0.0
    return uv, size, intensity, saturated, order, counts


@compiled.njit(cache=True, nogil=True)
def pack(out):
    """The kept candidates of ``out (K, N_OUT)`` as detections, sorted by ``v`` then ``u``.

    Returns:
        ``(uv (N, 2), size (N,), intensity (N,), saturated (N,), counts)``: the centres,
        equivalent diameters ``2 sqrt(area / pi)`` of the half-maximum sets, peak grey
        levels, saturation flags, and ``counts (len(REASONS),)`` of the rejected
        candidates by reason (``counts[0]`` = kept).
    """
    uv, size, intensity, saturated, _, counts = _packed_rows(out)
    return uv, size, intensity, saturated, counts


@compiled.njit(cache=True, nogil=True)
def foreground_outside(gray, step, level, centre, reach, mask, has_mask):
    """Whether a sample of the ``step`` grid above ``level`` lies outside every window.

    Args:
        gray: ``(H, W)`` image.
        step: Grid step (fast mode's ``stride``).
        level: Threshold, DN.
        centre: ``(K, 2)`` window centres ``(u, v)``.
        reach: ``(K,)`` window radii: a sample within the square of half-side ``reach``
            around a centre is covered.
        mask: ``(H, W)`` uint8, non-zero samples ignored when ``has_mask``.
        has_mask: Whether ``mask`` applies.
    """
    k = centre.shape[0]
    boxes = np.empty((k, 4), np.int64)
    for q in range(k):
        boxes[q, 0] = int(math.floor(centre[q, 0] - reach[q]))
        boxes[q, 1] = int(math.floor(centre[q, 1] - reach[q]))
        boxes[q, 2] = int(math.ceil(centre[q, 0] + reach[q]))
        boxes[q, 3] = int(math.ceil(centre[q, 1] + reach[q]))
    order = np.argsort(boxes[:, 0], kind='mergesort')
    cover = np.empty(k, np.int64)
    height, width = gray.shape
    # Grey levels are integers: x > level is x > floor(level). Each sampled row is read
    # as the segments between the boxes covering it; a segment none of whose pixels is
    # above the level (nearly all) costs one contiguous (vectorised) max.
    above = int(math.floor(level))
    for y in range(0, height, step):
        row = gray[y]
        n = 0
        for q in order:
            if boxes[q, 1] <= y <= boxes[q, 3]:
                cover[n] = q
                n += 1
        start = 0
        for e in range(n + 1):
            stop = width if e == n else min(max(boxes[cover[e], 0], 0), width)
            if stop > start and int(_row_max(row, start, stop)) > above:
                for x in range(start + (-start) % step, stop, step):
                    if row[x] > above and not (has_mask and mask[y, x] != 0):
                        return True
            if e < n:
                start = max(start, boxes[cover[e], 2] + 1)
    return False


@compiled.njit(cache=True, nogil=True)
def track_frame(
    gray,
    mask,
    has_mask,
    predicted,
    radius,
    level,
    step,
    half,
    saturation_dn,
    weight_k,
    border_m,
    limits,
    max_shift,
    rim,
    touch,
    out,
):
    """One tracked frame: 0 when every predicted blob is found and nothing else is.

    ``max_shift (K,)``: how far each blob may be from its prediction; its half-maximum
    radius is ``radius - rim - max_shift``. Returns 3 (before anything else) when two
    half-maximum discs are predicted closer than ``touch`` px (blobs about to touch: a
    full scan decides whether they split or merge).

    Checks the ``step`` grid for foreground outside the predicted windows
    (:func:`foreground_outside`; returns 1), measures the blobs (:func:`measure_rois`
    into ``out``) and returns 2 when one is rejected, elongated (``aspect > limits[4]``)
    or more than ``max_shift`` px from its prediction. Arguments as there.
    """
    k = predicted.shape[0]
    for i in range(k):
        for j in range(i + 1, k):
            gx = predicted[i, 0] - predicted[j, 0]
            gy = predicted[i, 1] - predicted[j, 1]
            core = radius[i] - rim - max_shift[i] + radius[j] - rim - max_shift[j]
            if math.sqrt(gx * gx + gy * gy) < core + touch:
                return 3
    reach = radius + _WINDOW_MARGIN_PX
    if foreground_outside(gray, step, level, predicted, reach, mask, has_mask):
        return 1
    measure_rois(
        gray,
        mask,
        has_mask,
        predicted,
        radius,
        half,
        saturation_dn,
        weight_k,
        border_m,
        limits,
        out,
    )
    for i in range(predicted.shape[0]):
        if out[i, 19] != 0.0 or not out[i, 17] <= limits[4]:
            return 2
        if (
            abs(out[i, 1] - predicted[i, 0]) > max_shift[i]
            or abs(out[i, 2] - predicted[i, 1]) > max_shift[i]
        ):
            return 2
    return 0


#: Entries of the ``params`` array of :func:`track_step` (:func:`step_params`).
P_STRIDE, P_ROI_HALF, P_SATURATION, P_WEIGHT_K, P_BORDER, P_RIM, P_TOUCH, P_SHIFT, P_MAX_R = range(
    9
)
#: ``params[P_LIMITS:]`` are the filter limits of :func:`measure_rois`.
P_LIMITS: Final = 9
#: Columns of a tracked state's ``track (K, T_COLS)``: centre ``(u, v)``, velocity
#: ``(du, dv)`` per frame, radius bound, allowed shift (px).
T_COLS: Final = 6


def step_params(
    stride: int,
    roi_half: int,
    saturation_dn: float,
    weight_k: float,
    border_m: int,
    rim: float,
    touch: float,
    track_shift: float,
    max_radius: float,
    limits: np.ndarray,
) -> np.ndarray:
    """The constants of :func:`track_step` as one read-only ``(P_LIMITS + 7,)`` float64
    array (one argument to hand over per frame instead of sixteen)."""
    head = [stride, roi_half, saturation_dn, weight_k, border_m, rim, touch, track_shift]
    params = np.array([*head, max_radius, *limits], dtype=np.float64)
    params.setflags(write=False)
    return params


@compiled.njit(cache=True, nogil=True)
def track_step(gray, mask, has_mask, track, level, params):
    """One tracked frame from the last state to the next (:func:`track_frame`, packed).

    The blobs of ``track (K, T_COLS)`` are predicted at ``centre + velocity``, measured
    by :func:`track_frame` (ROI half-size of ``detector._half_size``) and, when it
    returns 0, packed as :func:`pack` packs them, with the next frame's velocities,
    radius bounds (half-maximum radius ``+ rim + track_shift``) and allowed shifts
    (``track_shift``). ``params``: :func:`step_params`.

    Returns:
        ``(status, values, flags)``: the status of :func:`track_frame`, or 4 (nothing
        measured) when a radius bound exceeds ``params[P_MAX_R]`` (the ROI cannot hold
        it: the caller's general path decides). Unless the status is 0 both arrays are
        empty; else, for the ``N = K`` blobs sorted by ``v`` then ``u``: ``values
        (10 N,)`` float64 = centres ``(N, 2)``, the next ``track (N, T_COLS)``,
        sizes ``(N,)``, intensities ``(N,)``; ``flags (2 N,)`` bool = saturated
        ``(N,)``, merged ``(N,)`` (all false: a merged blob is a full scan).
    """
    k = track.shape[0]
    largest = 0.0
    for i in range(k):
        largest = max(largest, track[i, 4])
    if largest > params[P_MAX_R]:
        return 4, np.empty(0), np.empty(0, np.bool_)
    predicted = np.empty((k, 2))
    for i in range(k):
        predicted[i, 0] = track[i, 0] + track[i, 2]
        predicted[i, 1] = track[i, 1] + track[i, 3]
    radius = np.ascontiguousarray(track[:, 4])
    max_shift = np.ascontiguousarray(track[:, 5])
    half = min(int(params[P_ROI_HALF]), int(math.ceil(largest + _WINDOW_MARGIN_PX)) + 2)
    out = np.empty((k, N_OUT))
    status = track_frame(
        gray,
        mask,
        has_mask,
        predicted,
        radius,
        level,
        int(params[P_STRIDE]),
        half,
        params[P_SATURATION],
        params[P_WEIGHT_K],
        int(params[P_BORDER]),
        params[P_LIMITS:],
        max_shift,
        params[P_RIM],
        params[P_TOUCH],
        out,
    )
    if status:
        return status, np.empty(0), np.empty(0, np.bool_)
    uv, size, intensity, saturated, order, _ = _packed_rows(out)
    n = uv.shape[0]
    values = np.empty(10 * n)
    flags = np.zeros(2 * n, np.bool_)
    t0 = 2 * n  # the next track, (n, T_COLS) row-major
    bound = params[P_RIM] + params[P_SHIFT]
    for r in range(n):
        c = order[r]
        values[2 * r] = uv[r, 0]
        values[2 * r + 1] = uv[r, 1]
        row = t0 + T_COLS * r
        values[row] = uv[r, 0]
        values[row + 1] = uv[r, 1]
        values[row + 2] = uv[r, 0] - track[c, 0]
        values[row + 3] = uv[r, 1] - track[c, 1]
        values[row + 4] = 0.5 * size[r] + bound
        values[row + 5] = params[P_SHIFT]
        values[8 * n + r] = size[r]
        values[9 * n + r] = intensity[r]
        flags[r] = saturated[r]
    return 0, values, flags


@compiled.njit(cache=True, nogil=True)
def scan_track(uv, size, previous, rim, track_shift):
    """The ``track (N, T_COLS)`` after a full scan (``tracked._scan_track``, the reference).

    Each of the ``N`` blobs found (``uv (N, 2)``, ``size (N,)`` half-maximum diameters)
    takes the velocity from the blob of ``previous (K, T_COLS)`` whose prediction
    (centre + velocity) is nearest, when that is within the previous blob's radius
    bound and no other blob found takes the same one; the others are new (velocity 0,
    shift ``max(half-maximum radius, track_shift)``). Radius bound: half-maximum radius
    ``+ rim + shift``.
    """
    n = uv.shape[0]
    k = previous.shape[0]
    nearest = np.full(n, -1, np.int64)
    takers = np.zeros(k, np.int64)
    for i in range(n):
        best = np.inf
        for j in range(k):
            gx = uv[i, 0] - (previous[j, 0] + previous[j, 2])
            gy = uv[i, 1] - (previous[j, 1] + previous[j, 3])
            gap = math.hypot(gx, gy)
            if gap < best:  # the first of equal gaps, as argmin
                best = gap
                nearest[i] = j
        if k and best <= previous[nearest[i], 4]:
            takers[nearest[i]] += 1
        else:
            nearest[i] = -1
    track = np.empty((n, T_COLS))
    for i in range(n):
        j = nearest[i]
        half_max_r = 0.5 * size[i]
        track[i, 0] = uv[i, 0]
        track[i, 1] = uv[i, 1]
        if j >= 0 and takers[j] == 1:
            track[i, 2] = uv[i, 0] - previous[j, 0]
            track[i, 3] = uv[i, 1] - previous[j, 1]
            shift = track_shift
        else:
            track[i, 2] = 0.0
            track[i, 3] = 0.0
            shift = max(half_max_r, track_shift)
        track[i, 4] = half_max_r + rim + shift
        track[i, 5] = shift
    return track


def warm() -> None:
    """Compile (or load from numba's cache) every kernel for mono8 and mono16 images.

    ``./run setup`` calls it, so no test or node compiles on its first frame; the
    detector node calls it before it subscribes.
    """
    for dtype, frozen in itertools.product((np.uint8, np.uint16), (False, True)):
        gray = np.full((32, 32), 20, dtype=dtype)
        gray[12:18, 12:18] = 200
        gray.setflags(write=not frozen)  # an image decoded from a message or a bag
        mask = np.zeros((32, 32), dtype=np.uint8)
        centre = np.array([[14.5, 14.5]])
        radius = np.array([5.0])
        limits = np.array([25.0, 7.0, 800.0, 0.8, 1.4, 0.0, 1.0])
        out = np.empty((1, N_OUT))
        background_stats(gray, 16, 4, 256 if dtype == np.uint8 else 65536)
        measure_rois(gray, mask, False, centre, radius, 10, 255.0, 3.0, 1, limits, out)
        status, _, _, found = fast_frame(
            gray, 4, 45.0, 1e9, 1.0, 500, 20.0, 24, 255.0, 3.0, 1, limits
        )
        pack(found if status == 0 else out)
        params = step_params(4, 24, 255.0, 3.0, 1, 2.0, 2.0, 1.5, 20.0, limits)
        track = np.array([[14.5, 14.5, 0.0, 0.0, 5.0, 1.5]])
        track.setflags(write=False)  # a state's arrays are read-only
        track_step(gray, mask, True, track, 45.0, params)
        foreground_outside(gray, 4, 45.0, centre, radius, mask, False)  # tracked.py's check
        found = np.array([[14.0, 15.0]])
        found.setflags(write=False)  # as a Detections' arrays
        scan_track(found, found[0], track, 2.0, 1.5)
