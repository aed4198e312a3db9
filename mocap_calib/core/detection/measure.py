"""Blob measurement: candidates from contours, weighted centroids, shape and saturation."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from mocap_calib.core.detection.config import (
    _BORDER_FRACTION,
    _MIN_NOISE_DN,
    _WINDOW_MARGIN_PX,
    BoolArray,
    DetectorConfig,
    FloatArray,
    GrayImage,
    IntArray,
)

__all__ = []

#: The compiled measurement (:mod:`.kernels`) unless ``MOCAP_CALIB_NUMBA=0``; the numpy
#: stage below is the reference it is tested against (and the fallback). Benchmarks
#: switch it to compare the two in one run.
COMPILED: bool = os.environ.get('MOCAP_CALIB_NUMBA', '1') != '0'


# --------------------------------------------------------------------------- candidates


@dataclass(frozen=True, slots=True)
class _Candidates:
    """Coarse blobs: ``centre_px (K, 2)`` full-resolution, ``radius_px (K,)`` upper bound."""

    centre_px: FloatArray
    radius_px: FloatArray


def _candidates_from_contours(
    contours: Iterable[npt.NDArray[np.int32]],
    *,
    step: int,
    use_moments: bool,
    extra_radius_px: float,
) -> _Candidates:
    """Coarse centres and radius bounds of the blobs outlined by ``contours``.

    Args:
        contours: Outer contours in an image sampled every ``step`` pixels (``step=1``:
            full resolution); sample ``(i, j)`` is pixel ``(step * i, step * j)``.
        step: Sampling step.
        use_moments: Centre from the contour's moments ``M10 / M00``, ``M01 / M00`` (the
            paper's ``cX``, ``cY``) instead of the bounding-box centre.
        extra_radius_px: Added to the radius bound (rim below the threshold, blur).
    """
    centres: list[tuple[float, float]] = []
    radii: list[float] = []
    for contour in contours:
        x, y, w, h = cv2.boundingRect(contour)
        cu, cv = x + 0.5 * (w - 1), y + 0.5 * (h - 1)
        if use_moments:
            m = cv2.moments(contour)
            if m['m00'] > 0.0:
                cu, cv = m['m10'] / m['m00'], m['m01'] / m['m00']
        centres.append((cu * step, cv * step))
        # A blob seen on samples x..x+w-1 extends up to step - 1 pixels beyond them.
        radii.append(0.5 * (max(w, h) - 1) * step + step - 1 + extra_radius_px)
    return _Candidates(
        np.array(centres, dtype=np.float64).reshape(-1, 2), np.array(radii, dtype=np.float64)
    )


def _candidates_from_components(binary: npt.NDArray[np.uint8], *, step: int) -> _Candidates:
    """Fast mode's candidates: the 8-connected components of a strided binary image.

    Sample ``(i, j)`` of ``binary`` is pixel ``(step * i, step * j)``. Each component's
    bounding box gives the centre (the box's centre) and the radius bound, as
    :func:`_candidates_from_contours` does for a contour (plus 1 px of rim below the
    threshold); the compiled :func:`.kernels.fast_frame` computes the same.
    """
    _, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8, ltype=cv2.CV_32S)
    box = stats[1:, :4].astype(np.float64)  # (K, 4): x, y, w, h in samples
    x, y, w, h = box[:, 0], box[:, 1], box[:, 2], box[:, 3]
    centre = np.stack([(x + 0.5 * (w - 1)) * step, (y + 0.5 * (h - 1)) * step], axis=1)
    radius = 0.5 * (np.maximum(w, h) - 1) * step + step - 1 + 1.0
    return _Candidates(centre.reshape(-1, 2), radius)


# --------------------------------------------------------------------------- measurement


@dataclass(frozen=True, slots=True)
class _Measured:
    """Per-candidate measurements, all ``(K,)`` except ``weighted_px``/``plateau_px``."""

    weighted_px: FloatArray  # (K, 2)
    plateau_px: FloatArray  # (K, 2), nan where nothing is saturated
    n_saturated: IntArray
    area_px: FloatArray
    aspect: FloatArray
    circularity: FloatArray
    peak_dn: FloatArray
    contrast_dn: FloatArray
    border: BoolArray
    touches_mask: BoolArray
    ok: BoolArray
    #: The compiled kernel's first failed filter (``kernels.REASONS``), ``None`` from numpy.
    reason: IntArray | None = None


def _lower_median(values: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Lower median along the last axis (one partition, no interpolation)."""
    kth = (values.shape[-1] - 1) // 2
    return np.partition(values, kth, axis=-1)[..., kth]


def _moments(
    w: npt.NDArray[np.float32], powers_x: npt.NDArray[np.float32], powers_y: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Zeroth, first and central second moments of ``(..., K, S, S)`` weights.

    With ``powers_x[k, j] = (1, dx_j, dx_j^2)`` ``(K, S, 3)`` and ``powers_y[k] = (1, dy_i,
    dy_i^2)^T`` ``(K, 3, S)`` (offsets from the ROI's reference point, ``w[..., k, i, j]`` at
    ``(dx_j, dy_i)``), ``powers_y @ w @ powers_x`` holds every raw moment ``M_ab`` up to
    second order: two batched matrix products instead of a dozen reductions.

    Returns:
        ``(total, mean_x, mean_y, c_xx, c_yy, c_xy)``, each of shape ``(..., K)``.
    """
    raw = np.matmul(powers_y, np.matmul(w, powers_x).astype(np.float64))  # (..., K, 3, 3)
    total = raw[..., 0, 0]
    inv = 1.0 / np.where(total > 0.0, total, np.inf)
    mx = raw[..., 0, 1] * inv
    my = raw[..., 1, 0] * inv
    return (
        total,
        mx,
        my,
        raw[..., 0, 2] * inv - mx * mx,
        raw[..., 2, 0] * inv - my * my,
        raw[..., 1, 1] * inv - mx * my,
    )


def _patches(
    gray: GrayImage, corner: IntArray, size: int
) -> tuple[npt.NDArray[np.float32], BoolArray | None]:
    """``(K, S, S)`` float32 copies of the squares with top-left ``corner`` ``(K, 2)``.

    Squares reaching beyond the image are filled by edge replication and flagged in the
    returned ``(K, S, S)`` in-image mask (``None`` when every square lies inside).
    """
    height, width = gray.shape
    x0, y0 = corner[:, 0], corner[:, 1]
    low, high = corner.min(axis=0), corner.max(axis=0) + size
    if low.min() >= 0 and high[0] <= width and high[1] <= height:
        shape = (height - size + 1, width - size + 1, size, size)
        if gray.flags.c_contiguous:
            windows = np.ndarray(shape, gray.dtype, gray, 0, gray.strides * 2)
        else:
            windows = np.lib.stride_tricks.as_strided(
                gray, shape, gray.strides * 2, writeable=False
            )
        return windows[y0, x0].astype(np.float32), None
    offsets = np.arange(size)
    xs = x0[:, None] + offsets[None, :]
    ys = y0[:, None] + offsets[None, :]
    flat = (np.clip(ys, 0, height - 1) * width)[:, :, None] + np.clip(xs, 0, width - 1)[:, None, :]
    inside = ((ys >= 0) & (ys < height))[:, :, None] & ((xs >= 0) & (xs < width))[:, None, :]
    return gray.take(flat).astype(np.float32), inside


# Long: the per-blob measurement in one vectorised pass over every candidate (background, window,
# moments, shape); the stacked arrays stay local.
def _measure(
    gray: GrayImage,
    mask: BoolArray | None,
    centre_px: FloatArray,
    radius_px: FloatArray,
    half: int,
    saturation_dn: float,
    config: DetectorConfig,
) -> _Measured:
    """Measure ``K`` candidates in ``(K, 2h+1, 2h+1)`` ROIs, vectorised over candidates.

    Args:
        gray: ``(H, W)`` image.
        mask: ``(H, W)`` pixels to ignore, or ``None``.
        centre_px: ``(K, 2)`` coarse centres.
        radius_px: ``(K,)`` upper bounds of the blob radii.
        half: ROI half-size ``h``.
        saturation_dn: Saturation level.
        config: Detector parameters.

    Returns:
        The measurements (see :class:`_Measured`).
    """
    if COMPILED:
        return _measure_compiled(gray, mask, centre_px, radius_px, half, saturation_dn, config)
    height, width = gray.shape
    k = centre_px.shape[0]
    size = 2 * half + 1
    corner = np.rint(centre_px).astype(np.intp) - half  # (K, 2) ROI's top-left (x, y)
    x0, y0 = corner[:, 0], corner[:, 1]
    patch, valid = _patches(gray, corner, size)
    hidden: BoolArray | None = None  # masked pixels, dilated by one (4-neighbourhood)
    if mask is not None:
        masked, _ = _patches(mask.view(np.uint8), corner, size)
        if masked.any():
            hidden = masked > 0
            valid = ~hidden if valid is None else valid & ~hidden
            grown = hidden.copy()
            grown[:, 1:, :] |= hidden[:, :-1, :]
            grown[:, :-1, :] |= hidden[:, 1:, :]
            grown[:, :, 1:] |= hidden[:, :, :-1]
            grown[:, :, :-1] |= hidden[:, :, 1:]
            hidden = grown

    # Local background and noise: median and MAD of the ROI's border pixels.
    ring = np.concatenate(
        [patch[:, 0, :], patch[:, -1, :], patch[:, 1:-1, 0], patch[:, 1:-1, -1]], axis=1
    )
    background = _lower_median(ring)
    noise = np.maximum(
        np.float32(1.4826) * _lower_median(np.abs(ring - background[:, None])),
        np.float32(_MIN_NOISE_DN),
    )

    # Offsets of the ROI's columns / rows from the coarse centre, and their powers 0..2.
    offsets = (corner - centre_px)[:, :, None] + np.arange(size)  # (K, 2, S)
    powers = np.empty((*offsets.shape, 3), dtype=np.float32)  # (K, 2, S, 3)
    powers[..., 0] = 1.0
    powers[..., 1] = offsets
    np.square(powers[..., 1], out=powers[..., 2])
    powers_x = powers[:, 0]
    powers_y = powers[:, 1].transpose(0, 2, 1).astype(np.float64)
    dx2, dy2 = powers_x[..., 2], powers[:, 1, :, 2]

    # Window: within the blob's radius bound plus a margin; pixels nearer to a close
    # neighbour's rim than to this blob's rim belong to the neighbour.
    d2 = dy2[:, :, None] + dx2[:, None, :]
    reach = radius_px + _WINDOW_MARGIN_PX
    win = d2 <= (reach * reach).astype(np.float32)[:, None, None]
    if valid is not None:
        win &= valid
    if k > 1:
        gaps = np.hypot(
            centre_px[:, None, 0] - centre_px[None, :, 0],
            centre_px[:, None, 1] - centre_px[None, :, 1],
        )
        close = gaps < reach[:, None] + reach[None, :]
        np.fill_diagonal(close, False)
        for i, j in np.argwhere(close):
            ox = (x0[i] + np.arange(size) - centre_px[j, 0]).astype(np.float32)
            oy = (y0[i] + np.arange(size) - centre_px[j, 1]).astype(np.float32)
            rim_j = np.sqrt((oy * oy)[:, None] + (ox * ox)[None, :]) - np.float32(radius_px[j])
            win[i] &= np.sqrt(d2[i]) - np.float32(radius_px[i]) <= rim_j

    # Weights (stack 0) and the half-maximum set (stack 1), measured together.
    patch -= background[:, None, None]
    sig = patch * win  # background-subtracted, windowed
    peak_sig = sig.reshape(k, -1).max(axis=1)
    cut = (np.float32(config.weight_k_sigma) * noise)[:, None, None]
    stack = np.empty((2, *sig.shape), dtype=np.float32)
    np.subtract(sig, cut, out=stack[0])
    np.maximum(stack[0], np.float32(0.0), out=stack[0])
    np.greater(sig, (np.float32(0.5) * peak_sig)[:, None, None], out=stack[1], casting='unsafe')
    total, mx, my, cxx, cyy, cxy = _moments(stack, powers_x, powers_y)
    centre = centre_px + np.stack([mx[0], my[0]], axis=1)
    ok = (total[0] > 0.0) & np.isfinite(mx[0]) & np.isfinite(my[0])
    area = total[1]
    # Aspect from the weighted moments; circularity from the half-maximum set, whose
    # pixels are unit squares (hence + 1/12 on the diagonal).
    tr, det = cxx[0] + cyy[0], cxx[0] * cyy[0] - cxy[0] * cxy[0]
    disc = np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
    aspect = np.sqrt(np.maximum(0.5 * tr + disc, 1e-12) / np.maximum(0.5 * tr - disc, 1e-12))
    det_hm = (cxx[1] + 1.0 / 12.0) * (cyy[1] + 1.0 / 12.0) - cxy[1] * cxy[1]
    circularity = area / (4.0 * np.pi * np.sqrt(np.maximum(det_hm, 1e-12)))

    peak_dn = peak_sig.astype(np.float64) + background
    n_sat = np.zeros(k, dtype=np.intp)
    plateau = np.full((k, 2), np.nan)
    if peak_dn.max() >= saturation_dn:
        level = (np.float32(saturation_dn) - background)[:, None, None]
        saturated = (win & (patch >= level)).astype(np.float32)
        count, px, py, _, _, _ = _moments(saturated, powers_x, powers_y)
        hit = count > 0
        plateau[hit] = centre_px[hit] + np.stack([px, py], axis=1)[hit]
        n_sat = np.rint(count).astype(np.intp)

    # The blob proper (not a noise pixel above the weight cut): for border and mask tests.
    solid = np.maximum(np.float32(_BORDER_FRACTION) * peak_sig, cut[:, 0, 0])[:, None, None]
    touches_mask = np.zeros(k, dtype=bool)
    if hidden is not None:
        touches_mask = ((sig > solid) & hidden).any(axis=(1, 2))
    m = config.border_margin_px
    border = np.zeros(k, dtype=bool)
    near = (corner.min(axis=1) < m) | (x0 + size > width - m) | (y0 + size > height - m)
    if near.any():
        # The blob proper (not a noise pixel above the weight cut) reaches the margin.
        xs = x0[near, None] + np.arange(size)
        ys = y0[near, None] + np.arange(size)
        edge_x = (xs < m) | (xs > width - 1 - m)
        edge_y = (ys < m) | (ys > height - 1 - m)
        edge = edge_y[:, :, None] | edge_x[:, None, :]
        border[near] = ((sig[near] > solid[near]) & edge).any(axis=(1, 2))
    return _Measured(
        weighted_px=centre,
        plateau_px=plateau,
        n_saturated=n_sat,
        area_px=area,
        aspect=aspect,
        circularity=circularity,
        peak_dn=peak_dn,
        contrast_dn=peak_sig.astype(np.float64),
        border=border,
        touches_mask=touches_mask,
        ok=ok,
    )


def _measure_compiled(
    gray: GrayImage,
    mask: BoolArray | None,
    centre_px: FloatArray,
    radius_px: FloatArray,
    half: int,
    saturation_dn: float,
    config: DetectorConfig,
) -> _Measured:
    """:func:`_measure` by the compiled kernel (:func:`.kernels.measure_rois`)."""
    from mocap_calib.core.detection.kernels import N_OUT, measure_rois

    k = centre_px.shape[0]
    out = np.empty((k, N_OUT))
    limits = _limits(config)
    measure_rois(
        np.ascontiguousarray(gray),
        _NO_MASK if mask is None else mask.view(np.uint8),
        mask is not None,
        np.ascontiguousarray(centre_px, dtype=np.float64),
        np.ascontiguousarray(radius_px, dtype=np.float64),
        half,
        float(saturation_dn),
        float(config.weight_k_sigma),
        int(config.border_margin_px),
        limits,
        out,
    )
    weighted = out[:, 1:3]
    return _Measured(
        weighted_px=weighted,
        plateau_px=out[:, 13:15],
        n_saturated=out[:, 12].astype(np.intp),
        area_px=out[:, 6],
        aspect=out[:, 17],
        circularity=out[:, 18],
        peak_dn=out[:, 10] + out[:, 11],
        contrast_dn=out[:, 10],
        border=out[:, 15] > 0.0,
        touches_mask=out[:, 16] > 0.0,
        ok=out[:, 19] != 1.0,
        reason=out[:, 19].astype(np.intp),
    )


def _limits(config: DetectorConfig) -> FloatArray:
    """The filter limits of :func:`.kernels.measure_rois` ``(7,)``."""
    return np.array(
        [
            config.min_contrast_dn,
            config.min_area_px,
            config.max_area_px,
            config.min_circularity,
            config.max_aspect,
            config.saturation == 'reject',
            config.merged == 'reject',
        ],
        dtype=np.float64,
    )


_LAST_LIMITS: tuple[DetectorConfig | None, FloatArray] = (None, np.zeros(0))


def _limits_of(config: DetectorConfig) -> FloatArray:
    """:func:`_limits` of ``config``, kept for the last config seen (one per stream)."""
    global _LAST_LIMITS
    last = _LAST_LIMITS
    if last[0] is config:
        return last[1]
    limits = _limits(config)
    _LAST_LIMITS = (config, limits)
    return limits


_NO_MASK: npt.NDArray[np.uint8] = np.zeros((1, 1), dtype=np.uint8)


def _corner_subpix(image: GrayImage, centre_px: FloatArray, config: DetectorConfig) -> FloatArray:
    """The paper's literal refiner (``cv2.cornerSubPix``) on the given image."""
    src = image if image.dtype == np.uint8 else image.astype(np.float32)
    corners = centre_px.astype(np.float32).reshape(-1, 1, 2)
    criteria = (
        cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER,
        config.subpix_max_iter,
        config.subpix_eps_px,
    )
    win = (config.subpix_win_px, config.subpix_win_px)
    refined = cv2.cornerSubPix(src, corners, win, (-1, -1), criteria)
    return np.asarray(refined, dtype=np.float64).reshape(-1, 2)
