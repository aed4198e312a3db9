"""The blob measurement compiled (numba): one pass over each ROI instead of ~60 numpy ops.

:func:`measure_rois` computes, per candidate, exactly what the numpy stage of
:mod:`mocap_calib.core.detection.measure` computes (the same ROI, ring statistics,
window, neighbour rims, weights ``max(I - b - k s, 0)``, half-maximum set, saturated
plateau, border and mask tests, in the same float32 / float64 precisions): centres agree
to 1e-6 px (``test/core/test_detect.py``). It is 5-8x faster per frame
(``bench/bench_detect.py`` prints both). Compiled once per machine into numba's cache
(``./run setup`` warms it: the first compilation takes 5-15 s).

Outputs, ``out (K, 17)`` float64, per candidate: ``0`` total weight, ``1-2`` weighted
centre ``(u, v)``, ``3-5`` weighted central moments ``c_xx, c_yy, c_xy``, ``6`` area of the
half-maximum set (px), ``7-9`` its central moments, ``10`` peak contrast (DN above the
local background), ``11`` local background (DN), ``12`` saturated pixels, ``13-14`` their
centre, ``15`` touches the border margin, ``16`` touches a masked pixel (1 or 0), ``17``
aspect, ``18`` circularity, ``19`` the first filter failed (:data:`REASONS`).
"""

from __future__ import annotations

import math
from typing import Final

import numba
import numpy as np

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


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
def _hidden(mask, y, x, height, width):
    return mask[min(max(y, 0), height - 1), min(max(x, 0), width - 1)] != 0


# Long: one numba-compiled pass over every ROI, kept whole like the numpy stage it
# mirrors (core/detection/measure.py, the reference).
@numba.njit(cache=True, nogil=True)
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
    win = np.empty((size, size), np.bool_)
    ring = np.empty(4 * size, np.float32)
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
        bg = _lower_median(ring, n)
        for j in range(n):
            ring[j] = abs(ring[j] - bg)
        noise = max(np.float32(1.4826) * _lower_median(ring, n), np.float32(_MIN_NOISE_DN))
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
        for r in range(r0, r1 + 1):
            y = y0 + r
            dy = np.float32(y - cy)
            for c in range(c0, c1 + 1):
                x = x0 + c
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
                win[r, c] = inside
                if inside:
                    s = np.float32(gray[y, x]) - bg
                    sbuf[r, c] = s
                    if s > peak:
                        peak = s
        cut = np.float32(weight_k) * noise
        half_max = np.float32(0.5) * peak
        solid = max(np.float32(_BORDER_FRACTION) * peak, cut)
        sat_level = np.float32(saturation_dn) - bg
        w0 = wx = wy = wxx = wyy = wxy = 0.0
        h0 = hx = hy = hxx = hyy = hxy = 0.0
        s0 = sx = sy = 0.0
        border = False
        touches = False
        for r in range(r0, r1 + 1):
            y = y0 + r
            dy = float(y) - cy
            edge_y = y < border_m or y > height - 1 - border_m
            for c in range(c0, c1 + 1):
                if not win[r, c]:
                    continue
                s = sbuf[r, c]
                dx = float(x0 + c) - cx
                w = s - cut
                if w > 0.0:
                    wf = float(w)
                    w0 += wf
                    wx += wf * dx
                    wy += wf * dy
                    wxx += wf * dx * dx
                    wyy += wf * dy * dy
                    wxy += wf * dx * dy
                if s > half_max:
                    h0 += 1.0
                    hx += dx
                    hy += dy
                    hxx += dx * dx
                    hyy += dy * dy
                    hxy += dx * dy
                if s >= sat_level:
                    s0 += 1.0
                    sx += dx
                    sy += dy
                if s > solid:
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


@numba.njit(cache=True, nogil=True)
def background_stats(gray, row_step, col_step, bins):
    """Median and one-sigma-below quantile of ``gray[::row_step, ::col_step]`` (DN).

    The same quantiles as ``threshold._background_stats`` (the first level whose
    cumulative count reaches 15.87 % and 50 % of the samples).
    """
    hist = np.zeros(bins, np.int64)
    height, width = gray.shape
    n = 0
    for y in range(0, height, row_step):
        for x in range(0, width, col_step):
            hist[gray[y, x]] += 1
            n += 1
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


@numba.njit(cache=True, nogil=True)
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
    height, width = gray.shape
    k = boxes.shape[0]
    # Grey levels are integers: x > level is x > floor(level). A row none of whose
    # pixels is above it (nearly all) costs one contiguous (vectorised) max.
    above = int(math.floor(level))
    for y in range(0, height, step):
        row = gray[y]
        top = row[0]
        for x in range(1, width):
            top = max(top, row[x])
        if int(top) <= above:
            continue
        for x in range(0, width, step):
            if row[x] > above:
                if has_mask and mask[y, x] != 0:
                    continue
                covered = False
                for q in range(k):
                    if boxes[q, 0] <= x <= boxes[q, 2] and boxes[q, 1] <= y <= boxes[q, 3]:
                        covered = True
                        break
                if not covered:
                    return True
    return False


@numba.njit(cache=True, nogil=True)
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


def warm() -> None:
    """Compile (or load from numba's cache) every kernel for mono8 and mono16 images.

    ``./run setup`` calls it, so no test or node compiles on its first frame; the
    detector node calls it before it subscribes.
    """
    for dtype in (np.uint8, np.uint16):
        gray = np.full((32, 32), 20, dtype=dtype)
        gray[12:18, 12:18] = 200
        mask = np.zeros((32, 32), dtype=np.uint8)
        centre = np.array([[14.5, 14.5]])
        radius = np.array([5.0])
        limits = np.array([25.0, 7.0, 800.0, 0.8, 1.4, 0.0, 1.0])
        out = np.empty((1, N_OUT))
        background_stats(gray, 16, 4, 256 if dtype == np.uint8 else 65536)
        measure_rois(gray, mask, False, centre, radius, 10, 255.0, 3.0, 1, limits, out)
        track_frame(
            gray,
            mask,
            True,
            centre,
            radius,
            45.0,
            4,
            10,
            255.0,
            3.0,
            1,
            limits,
            radius,
            2.0,
            2.0,
            out,
        )
