"""Thresholding: background statistics, the paper's binarisation, the fast mode's level."""

from __future__ import annotations

from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from mocap_calib.core.detection.config import (
    _MIN_NOISE_DN,
    _STATS_QUANTILES,
    _STATS_ROW_STEP,
    _STATS_SMALL_ROW_STEP,
    Contours,
    DetectorConfig,
    GrayImage,
    U8Image,
)

__all__ = []


def _strided_level(gray: GrayImage, config: DetectorConfig) -> float:
    """Fast mode's threshold from the ``stride`` grid of ``gray`` (:func:`_fast_level`)."""
    from mocap_calib.core.detection import measure

    if not measure.COMPILED or config.threshold_mode == 'fixed':
        step = config.stride
        return _fast_level(cast(GrayImage, np.ascontiguousarray(gray[::step, ::step])), config)
    from mocap_calib.core.detection.kernels import background_stats

    step = config.stride
    median, low = background_stats(
        np.ascontiguousarray(gray),
        step * _STATS_SMALL_ROW_STEP,
        step,
        256 if gray.dtype == np.uint8 else 65536,
    )
    return _floor_threshold(median, max(median - low, _MIN_NOISE_DN), config)


# --------------------------------------------------------------------------- thresholds


def _compare_gt(image: GrayImage, level: float) -> npt.NDArray[np.uint8]:
    """``255`` where ``image > level``, else ``0`` (uint8, any input depth)."""
    return cast(U8Image, cv2.compare(cast(Any, image), cast(Any, level), cv2.CMP_GT))


def _find_contours(binary: U8Image) -> Contours:
    """Outer borders by Suzuki-Abe border following (paper ref. 28)."""
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return cast(Contours, list(contours))


def _full_scale(gray: GrayImage, config: DetectorConfig) -> float:
    if config.saturation_level_dn is not None:
        return float(config.saturation_level_dn)
    return 255.0 if gray.dtype == np.uint8 else 65535.0


def _background_stats(sample: GrayImage) -> tuple[float, float]:
    """Background level and noise sigma (DN) from a histogram of mostly-background pixels.

    The background is the median; the noise is the distance from the median down to the
    15.87th percentile (one sigma of a normal distribution), which bright blobs covering
    less than a third of the pixels do not affect.
    """
    bins = 256 if sample.dtype == np.uint8 else 65536
    hist = cv2.calcHist([sample], [0], None, [bins], [0, bins])
    cdf = np.cumsum(hist.ravel())
    low, median = np.searchsorted(cdf, cdf[-1] * _STATS_QUANTILES)
    return float(median), max(float(median - low), _MIN_NOISE_DN)


def _floor_threshold(background: float, noise: float, config: DetectorConfig) -> float:
    return background + max(config.threshold_k_sigma * noise, config.min_contrast_dn)


def _blur(gray: GrayImage, config: DetectorConfig) -> GrayImage:
    k = config.blur_kernel_px
    return cast(
        GrayImage,
        cv2.GaussianBlur(gray, (k, k), config.blur_sigma_px, borderType=cv2.BORDER_REPLICATE),
    )


def _otsu_level(image: GrayImage) -> float:
    """Otsu's threshold (paper ref. 27): pixels above it are foreground.

    8-bit images use OpenCV's; for 16-bit images (which OpenCV before 4.9 refuses) the
    same maximisation of the between-class variance runs over the 65,536-bin histogram.
    """
    if image.dtype == np.uint8:
        level, _ = cv2.threshold(image, 0.0, 255.0, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        return float(level)
    hist = cv2.calcHist([image], [0], None, [65536], [0, 65536]).ravel().astype(np.float64)
    p = hist / hist.sum()
    omega = np.cumsum(p)  # weight of the class at or below each level
    mu = np.cumsum(p * np.arange(p.size))
    with np.errstate(divide='ignore', invalid='ignore'):
        between = (mu[-1] * omega - mu) ** 2 / (omega * (1.0 - omega))
    between[~np.isfinite(between)] = -1.0
    return float(np.argmax(between))


def _paper_binary(gray: GrayImage, config: DetectorConfig) -> tuple[npt.NDArray[np.uint8], float]:
    """Blur, Otsu (floored), closing: the paper's binary image and its threshold."""
    blurred = _blur(gray, config)
    level = _otsu_level(blurred)
    if config.paper_threshold_floor:
        background, noise = _background_stats(blurred[::_STATS_ROW_STEP])
        level = max(level, _floor_threshold(background, noise, config))
    binary = _compare_gt(blurred, level)
    if config.close_kernel_px > 1:
        kernel = np.ones((config.close_kernel_px, config.close_kernel_px), np.uint8)
        binary = cast(U8Image, cv2.morphologyEx(binary, cv2.MORPH_CLOSE, kernel))
    return binary, level


def _fast_level(small: GrayImage, config: DetectorConfig) -> float:
    """Fast mode's threshold from the strided image (fixed, or background + k sigma)."""
    if config.threshold_mode == 'fixed':
        return config.threshold_dn
    background, noise = _background_stats(small[::_STATS_SMALL_ROW_STEP])
    return _floor_threshold(background, noise, config)
