"""Marker detection: camera image -> sub-pixel blob centroids (paper section 2.2).

Two pipelines find candidate blobs; one measurement and filter stage serves both.

``mode='paper'`` is the paper's pipeline, step by step (section 2.2 and its refs. 26-28):
grayscale, Gaussian blur, Otsu's global threshold, 3x3 morphological closing, Suzuki-Abe
border following (``cv2.findContours``), centroids from the contour's spatial moments
``cX = M10 / M00``, ``cY = M01 / M00``, then a sub-pixel refinement. Two deviations,
both switchable so the literal pipeline stays reproducible:

* Otsu's threshold is floored at ``background + max(threshold_k_sigma * noise,
  min_contrast_dn)`` (``paper_threshold_floor``). With no or few markers the histogram is
  unimodal and Otsu splits the noise: on a blurred empty frame it returns the background
  level and half the frame becomes foreground.
* The refinement defaults to the intensity-weighted centroid below (``refine='weighted'``)
  instead of the paper's "iterative corner refinement ... minimizing the intensity
  variance within a window", i.e. ``cv2.cornerSubPix`` (``refine='cornersubpix'``). A
  marker image is a blob, not a corner: cornerSubPix seeks the point where the image
  gradients are orthogonal to their offsets, which a flat disc satisfies nearly anywhere
  inside, so it drifts and can leave the blob. On rendered 1280x1024 frames
  (``bench/bench_detect.py``, noise sigma 2-5 DN, radius 3-8 px) the literal pipeline
  finds 74-78 % of the markers within 1.5 px at 0.20-0.25 px RMS; the unrefined moment
  centroid (``refine='none'``) finds all at 0.10 px RMS; the weighted centroid finds all at
  0.009-0.022 px RMS.

``mode='fast'`` is for live rates: every ``stride``-th pixel of every ``stride``-th row is
thresholded (fixed ``threshold_dn``, or ``background + max(threshold_k_sigma * noise,
min_contrast_dn)`` from the samples' histogram), the 8-connected components of those
samples are the candidates, and each is measured at full resolution in a small ROI. No
blur, Otsu or morphology over the full frame, and without a mask one compiled call from the
threshold to the sorted detections (:func:`.kernels.fast_frame`: sampled rows read in
place, a row without foreground costs one contiguous max): about 0.1 ms of CPU per
1280x1024 frame with 2-10 markers on one core, with the paper pipeline's centroids
(``bench/bench_detect.py`` prints the ratio). A marker is found
when a sample lands in its bright core, which stride 4 guarantees down to a radius of 3 px.
``mode='tracked'`` follows a stream (:mod:`.tracked`).

Measurement (vectorised over the candidates of a frame): the local background ``b`` and
noise ``s`` are the median and MAD of the ROI's border pixels. Pixels inside the window
(the candidate's radius bound plus 3 px), not masked, and not nearer to a close
neighbour's rim than to this candidate's, get the weight ``w = max(I - b - k s, 0)``
(``k = weight_k_sigma``); the centre is ``sum(w x) / sum(w)``. ``w`` is a symmetric
function of a symmetric blob, so the estimate is unbiased; the cut keeps background noise
out of it. All moments come from two batched matrix products per frame.

Filters use the measured blob, so they mean the same in both modes, and every rejection is
counted under its first failed test (:class:`RejectCounts`):

* ``area`` -- pixels above half the blob's peak contrast, in ``[min_area_px, max_area_px]``
  (``size_px`` is its equivalent diameter ``2 sqrt(area / pi)``);
* merged blobs -- ``aspect = sqrt(l1 / l2)`` of the weighted second central moments is
  1.00-1.06 for rendered discs and 2.2-2.4 for two touching ones. A candidate above
  ``max_aspect`` whose half-maximum set falls apart into several components (markers a
  few pixels apart, joined by the stride or by blur and closing) is split and each part
  measured again; one that stays elongated is rejected or flagged (``merged``);
* ``circularity = area / (4 pi sqrt(det C))``, ``C`` the second central moments of the
  half-maximum set with unit-square pixels: 1 for any filled ellipse (0.95-1.0 for
  rendered discs), 0.44 for a ring of radii 5 and 9 px. The isoperimetric ``4 pi A / P^2``
  is not used: a digitised contour of radius 3-8 px scores 0.88-0.91 depending on its
  sub-pixel position, and fast mode has no full-resolution contour;
* saturation -- a blob reaching ``saturation_level_dn`` is flagged ``saturated``. Its
  centre stays the weighted centroid by default: the clipped profile is still symmetric
  and its rim still carries the sub-pixel information (0.014 px RMS on rendered
  over-exposed markers), whereas the saturated plateau's binary centroid
  (``saturation='plateau'``) is quantised (0.10 px RMS);
* a blob touching the image border margin or a masked pixel is rejected (its centroid
  would be truncated); masked pixels never become foreground (``learn_reflection_mask``);
* frames whose threshold exceeds the saturation level or whose foreground exceeds
  ``max_foreground_fraction`` (an all-white frame, a lamp in view) are refused whole and
  counted as ``overexposed``.

Pixel convention everywhere: OpenCV's, the centre of the top-left pixel is ``(0, 0)``,
``u`` to the right, ``v`` down.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from mocap_calib.core.detection import measure
from mocap_calib.core.detection.config import (
    _WINDOW_MARGIN_PX,
    BoolArray,
    DetectorConfig,
    FloatArray,
    GrayImage,
    IntArray,
    U8Image,
)
from mocap_calib.core.detection.images import _layout, image_from_buffer, to_gray
from mocap_calib.core.detection.measure import (
    _Candidates,
    _candidates_from_components,
    _candidates_from_contours,
    _corner_subpix,
    _limits_of,
    _measure,
    _Measured,
)
from mocap_calib.core.detection.results import _NO_REJECTS, Detections, RejectCounts, _frozen
from mocap_calib.core.detection.threshold import (
    _compare_gt,
    _fast_level,
    _find_contours,
    _full_scale,
    _paper_binary,
    _strided_level,
)
from mocap_calib.core.errors import ConfigError, InputError, ObservationError

__all__ = ['detect_image', 'detect_markers', 'learn_reflection_mask']

_log = logging.getLogger(__name__)


def detect_image(
    data: npt.NDArray[Any] | bytes | bytearray | memoryview,
    encoding: str,
    config: DetectorConfig,
    *,
    width: int | None = None,
    height: int | None = None,
    step: int | None = None,
    is_bigendian: bool = False,
    mask: BoolArray | None = None,
) -> Detections:
    """Detect markers in an image given as an array or a sensor_msgs/Image-style buffer.

    Args:
        data: An array (shape and dtype checked against ``encoding``) or raw bytes (then
            ``width`` and ``height`` are required).
        encoding: One of :data:`ENCODINGS`; anything else is refused.
        config: Detector parameters.
        width: Pixels per row of a raw buffer.
        height: Rows of a raw buffer.
        step: Bytes per row of a raw buffer (default packed).
        is_bigendian: Byte order of a raw mono16 buffer.
        mask: ``(H, W)`` bool reflection mask (``True`` = ignore), see
            :func:`learn_reflection_mask`.

    Returns:
        The detections.

    Raises:
        ObservationError: Unsupported encoding, or data that do not match it.
    """
    _layout(encoding)
    if isinstance(data, np.ndarray) and (width is None and height is None):
        image = data
    else:
        if width is None or height is None:
            raise ObservationError(f'image {encoding!r}: a raw buffer needs width and height')
        image = image_from_buffer(
            data,
            encoding=encoding,
            width=width,
            height=height,
            step=step,
            is_bigendian=is_bigendian,
        )
    return detect_markers(image, config, encoding=encoding, mask=mask)


# --------------------------------------------------------------------------- detection


def detect_markers(
    image: npt.NDArray[Any],
    config: DetectorConfig,
    *,
    encoding: str | None = None,
    mask: BoolArray | None = None,
) -> Detections:
    """Detect marker blobs and their sub-pixel centres (paper section 2.2).

    Args:
        image: ``(H, W)`` uint8 (mono8) or uint16 (mono16), or ``(H, W, 3)`` uint8 with
            ``encoding`` ``'bgr8'`` / ``'rgb8'``.
        config: Detector parameters (``mode`` selects the pipeline).
        encoding: Image encoding; inferred for 2-D arrays.
        mask: ``(H, W)`` bool, ``True`` where detections are suppressed (reflections):
            candidates centred there are rejected and those pixels carry no weight.

    Returns:
        Detections sorted by ``v`` then ``u``; an empty, all-white or over-exposed frame
        gives none (the latter two counted in ``rejected.overexposed``).

    Raises:
        ObservationError: The image or mask does not have a supported shape / dtype.
    """
    if not isinstance(config, DetectorConfig):
        raise ConfigError(f'config must be a DetectorConfig, got {type(config).__name__}')
    gray = to_gray(image, encoding)
    if mask is not None and not (
        isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == gray.shape
    ):
        got = (mask.shape, mask.dtype) if isinstance(mask, np.ndarray) else type(mask)
        raise ObservationError(f'mask must be a bool array of shape {gray.shape}, got {got}')
    saturation_dn = _full_scale(gray, config)

    if config.mode == 'paper':
        step = 1
        binary, level = _paper_binary(gray, config)
    else:
        step = config.stride
        level = _strided_level(gray, config)
    if level >= saturation_dn:
        return Detections.empty(RejectCounts(overexposed=1), level)
    if config.mode != 'paper':
        if mask is None and measure.COMPILED and _compiled_finish(config):
            return _fast_compiled(gray, level, saturation_dn, config)
        binary = _compare_gt(cast(GrayImage, np.ascontiguousarray(gray[::step, ::step])), level)
    n_masked = 0
    if mask is not None:
        binary, n_masked = _drop_masked(binary, mask, step)
    if cv2.countNonZero(binary) > config.max_foreground_fraction * binary.size:
        return Detections.empty(RejectCounts(overexposed=1), level)
    if config.mode == 'paper':
        cands = _candidates_from_contours(
            _find_contours(binary),
            step=1,
            use_moments=True,
            extra_radius_px=1.0 + 2.0 * config.blur_sigma_px,
        )
    else:
        cands = _candidates_from_components(binary, step=step)
    return _finish(gray, mask, cands, level, saturation_dn, config, n_masked=n_masked)[0]


def _compiled_finish(config: DetectorConfig) -> bool:
    """Whether the compiled measurement's results are the detections (weighted centroid)."""
    return config.refine == 'weighted' and config.saturation != 'plateau'


def _fast_compiled(
    gray: GrayImage, level: float, saturation_dn: float, config: DetectorConfig
) -> Detections:
    """Fast mode without a mask in one compiled call (:func:`.kernels.fast_frame`).

    Candidates, cap, measurement and filters as the general stage (``_finish``) does
    them; a frame with too many or too large candidates or an elongated one (to be split
    or flagged) goes through ``_finish`` with the same candidates.
    """
    from mocap_calib.core.detection.kernels import fast_frame

    step = config.stride
    samples = (-(-gray.shape[0] // step)) * (-(-gray.shape[1] // step))
    status, centre, radius, out = fast_frame(
        np.ascontiguousarray(gray),
        step,
        float(level),
        config.max_foreground_fraction * samples,
        1.0,
        config.max_candidates,
        config.roi_half_size_px - _WINDOW_MARGIN_PX - 1.0,
        config.roi_half_size_px,
        float(saturation_dn),
        float(config.weight_k_sigma),
        int(config.border_margin_px),
        _limits_of(config),
    )
    if status == 1:
        return Detections.empty(RejectCounts(overexposed=1), level)
    if status != 0:
        return _finish(gray, None, _Candidates(centre, radius), level, saturation_dn, config)[0]
    return _packed(out, level)


def _packed(out: FloatArray, level: float) -> Detections:
    """The detections of the compiled measurement ``out (K, N_OUT)``, none elongated."""
    from mocap_calib.core.detection.kernels import REASONS, pack

    uv, size, intensity, saturated, counts = pack(out)
    rejected = _NO_REJECTS
    if counts[0] != out.shape[0]:
        rejected = RejectCounts(
            **{REASONS[c]: n for c, n in enumerate(counts.tolist()) if c and n}
        )
    return Detections(
        uv_px=_frozen(uv),
        size_px=_frozen(size),
        intensity=_frozen(intensity),
        saturated=_frozen(saturated),
        merged=_frozen(np.zeros(saturated.shape[0], dtype=bool)),
        rejected=rejected,
        threshold_dn=float(level),
    )


def _drop_masked(binary: U8Image, mask: BoolArray, step: int) -> tuple[U8Image, int]:
    """Clear the masked pixels of a (strided) binary image; count the blobs cleared.

    Masked pixels never become foreground (as in commercial systems' camera masks), so a
    marker next to a masked reflection is still its own blob.
    """
    sampled = mask if step == 1 else mask[::step, ::step]
    inside = binary * np.ascontiguousarray(sampled).view(np.uint8)
    if cv2.countNonZero(inside) == 0:
        return binary, 0
    return cast(U8Image, cv2.subtract(binary, inside)), len(_find_contours(inside))


def _split_merged(
    gray: GrayImage,
    m: _Measured,
    centre_px: FloatArray,
    radius_px: FloatArray,
    which: BoolArray,
) -> tuple[list[tuple[float, float]], list[float], BoolArray]:
    """Split candidates whose half-maximum set falls apart into several blobs.

    Coarse candidates can hold two markers that are close but separate: fast mode's
    strided samples join blobs a few pixels apart, the paper's blur and closing join
    blobs one or two pixels apart. Thresholded at half their peak contrast, such
    candidates show two (or more) connected components; truly touching markers stay one.

    Returns:
        Centres and radius bounds of the parts, and ``(K,)`` which candidates were split.
    """
    height, width = gray.shape
    centres: list[tuple[float, float]] = []
    radii: list[float] = []
    split = np.zeros(which.shape, dtype=bool)
    for i in np.flatnonzero(which):
        reach = radius_px[i] + _WINDOW_MARGIN_PX
        x0 = max(math.floor(centre_px[i, 0] - reach), 0)
        y0 = max(math.floor(centre_px[i, 1] - reach), 0)
        x1 = min(math.ceil(centre_px[i, 0] + reach), width - 1)
        y1 = min(math.ceil(centre_px[i, 1] + reach), height - 1)
        level = m.peak_dn[i] - 0.5 * m.contrast_dn[i]
        binary = _compare_gt(gray[y0 : y1 + 1, x0 : x1 + 1], level)
        n, _, stats, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
        parts = [c for c in range(1, n) if stats[c, cv2.CC_STAT_AREA] >= 2]
        if len(parts) < 2:
            continue
        split[i] = True
        for c in parts:
            centres.append((x0 + float(centroids[c, 0]), y0 + float(centroids[c, 1])))
            extent = max(stats[c, cv2.CC_STAT_WIDTH], stats[c, cv2.CC_STAT_HEIGHT])
            radii.append(0.5 * float(extent) + 1.0)
    return centres, radii, split


def _finish(
    gray: GrayImage,
    mask: BoolArray | None,
    cands: _Candidates,
    level: float,
    saturation_dn: float,
    config: DetectorConfig,
    *,
    n_masked: int = 0,
) -> tuple[Detections, IntArray | None]:
    """Pre-filter candidates, measure, split merged ones, refine, filter and pack.

    Returns:
        The detections and, per detection, the index of the candidate it was measured
        from (``None`` when candidates were capped, dropped before measuring or split).
    """
    counts: dict[str, int] = {'masked': n_masked} if n_masked else {}
    centre, radius = cands.centre_px, cands.radius_px
    n = centre.shape[0]
    same_candidates = True
    if n > config.max_candidates:
        # the largest, ties by position: the same whatever order the candidates came in
        keep = np.sort(np.lexsort((centre[:, 0], centre[:, 1], -radius))[: config.max_candidates])
        counts['too_many'] = n - config.max_candidates
        centre, radius = centre[keep], radius[keep]
        same_candidates = False
    fits = radius <= config.roi_half_size_px - _WINDOW_MARGIN_PX - 1.0
    if not fits.all():
        counts['too_large'] = int(np.count_nonzero(~fits))
        centre, radius = centre[fits], radius[fits]
        same_candidates = False
    if mask is not None and centre.shape[0]:
        height, width = gray.shape
        ix = np.clip(np.rint(centre[:, 0]).astype(np.intp), 0, width - 1)
        iy = np.clip(np.rint(centre[:, 1]).astype(np.intp), 0, height - 1)
        masked = mask[iy, ix]
        if masked.any():
            counts['masked'] = counts.get('masked', 0) + int(np.count_nonzero(masked))
            centre, radius = centre[~masked], radius[~masked]
            same_candidates = False
    if centre.shape[0] == 0:
        return Detections.empty(RejectCounts(**counts), level), None

    m = _measure(gray, mask, centre, radius, _half_size(radius, config), saturation_dn, config)
    elongated = m.aspect > config.max_aspect
    if elongated.any():
        parts, part_radii, split = _split_merged(gray, m, centre, radius, elongated)
        if parts:
            same_candidates = False
            centre = np.concatenate([centre[~split], np.array(parts)])
            radius = np.concatenate([radius[~split], np.array(part_radii)])
            m = _measure(
                gray, mask, centre, radius, _half_size(radius, config), saturation_dn, config
            )
            elongated = m.aspect > config.max_aspect

    uv = m.weighted_px
    sane = m.ok
    if config.refine == 'none':
        uv = centre
    elif config.refine == 'cornersubpix':
        uv = _corner_subpix(gray, centre, config)
    saturated = m.n_saturated > 0
    if config.saturation == 'plateau' and saturated.any():
        use_plateau = m.n_saturated >= config.min_plateau_px
        uv = np.where(use_plateau[:, None], m.plateau_px, uv)
    if uv is not m.weighted_px:
        # Another estimator than the weighted centroid must stay on the blob.
        moved = np.hypot(uv[:, 0] - m.weighted_px[:, 0], uv[:, 1] - m.weighted_px[:, 1])
        sane = sane & (moved <= radius + 1.0)  # NaN compares False

    if m.reason is not None and uv is m.weighted_px:
        # The compiled measurement gave each candidate's first failed filter already.
        idx = _count_reasons(m.reason, counts)
    else:
        idx = _first_failures(m, sane, elongated, saturated, config, counts)
    order = idx[np.lexsort((uv[idx, 0], uv[idx, 1]))]
    if _log.isEnabledFor(logging.DEBUG):
        _log.debug('%d blobs, rejected %s, threshold %.1f DN', order.size, counts, level)
    det = Detections(
        uv_px=_frozen(uv[order]),
        size_px=_frozen(np.sqrt(m.area_px[order] * (4.0 / np.pi))),
        intensity=_frozen(m.peak_dn[order]),
        saturated=_frozen(saturated[order]),
        merged=_frozen(elongated[order]),
        rejected=RejectCounts(**counts) if counts else _NO_REJECTS,
        threshold_dn=float(level),
    )
    return det, (order if same_candidates else None)


def _count_reasons(reason: IntArray, counts: dict[str, int]) -> IntArray:
    """Add the compiled kernel's reject codes to ``counts``; the kept candidates."""
    from mocap_calib.core.detection.kernels import REASONS

    if not reason.any():
        return np.arange(reason.size)
    for code, count in enumerate(np.bincount(reason, minlength=len(REASONS)).tolist()):
        if code and count:
            counts[REASONS[code]] = counts.get(REASONS[code], 0) + count
    return np.flatnonzero(reason == 0)


def _first_failures(
    m: _Measured,
    sane: BoolArray,
    elongated: BoolArray,
    saturated: BoolArray,
    config: DetectorConfig,
    counts: dict[str, int],
) -> IntArray:
    """Count each rejected candidate once, under the first test it fails; the kept ones."""
    tests: list[tuple[str, BoolArray]] = [
        ('refine_failed', ~sane),
        ('border', m.border),
        ('masked', m.touches_mask),
        ('faint', m.contrast_dn < config.min_contrast_dn),
        ('too_small', m.area_px < config.min_area_px),
        ('too_large', m.area_px > config.max_area_px),
        ('not_circular', m.circularity < config.min_circularity),
    ]
    if config.saturation == 'reject':
        tests.insert(6, ('saturated', saturated))
    if config.merged == 'reject':
        tests.insert(-1, ('merged', elongated))
    failed = np.stack([bad for _, bad in tests])  # (tests, K)
    bad_any = failed.any(axis=0)
    if not bad_any.any():
        return np.arange(bad_any.size)
    first = np.bincount(failed.argmax(axis=0)[bad_any], minlength=len(tests))
    for (reason, _), count in zip(tests, first.tolist(), strict=True):
        if count:
            counts[reason] = counts.get(reason, 0) + count
    return np.flatnonzero(~bad_any)


def _half_size(radius_px: FloatArray, config: DetectorConfig) -> int:
    """ROI half-size for radius bounds ``(K,)``: window plus a 2 px background ring."""
    return int(
        min(config.roi_half_size_px, math.ceil(float(radius_px.max()) + _WINDOW_MARGIN_PX) + 2)
    )


# --------------------------------------------------------------------------- mask


def learn_reflection_mask(
    images: Iterable[npt.NDArray[Any]],
    config: DetectorConfig,
    *,
    encoding: str | None = None,
) -> BoolArray:
    """Learn a reflection mask from a few frames without the wand.

    A pixel is masked when it is foreground (above the detector's threshold for the
    configured mode, at full resolution) in at least ``config.mask_min_fraction`` of the
    frames; the mask is then dilated by ``config.mask_dilation_px`` (elliptic element)
    so that a reflection's flickering rim is covered too.

    Args:
        images: Frames of the empty volume, all of one shape and encoding.
        config: Detector parameters (threshold and mask settings).
        encoding: Encoding of the frames (inferred for 2-D arrays).

    Returns:
        ``(H, W)`` bool, ``True`` = suppressed.

    Raises:
        InputError: No images.
        ObservationError: An image is not a supported image, or shapes differ.
    """
    count: npt.NDArray[np.uint16] | None = None
    n = 0
    for index, image in enumerate(images):
        gray = to_gray(image, encoding)
        if count is None:
            count = np.zeros(gray.shape, dtype=np.uint16)
        elif gray.shape != count.shape:
            raise ObservationError(
                f'learn_reflection_mask: frame {index} has shape '
                f'{gray.shape}, frame 0 has {count.shape}'
            )
        if config.mode == 'paper':
            binary, _ = _paper_binary(gray, config)
        else:
            small = np.ascontiguousarray(gray[:: config.stride, :: config.stride])
            level = _fast_level(cast(GrayImage, small), config)
            binary = _compare_gt(gray, level)
        count += binary > 0
        n += 1
        if n == np.iinfo(np.uint16).max:
            raise InputError('learn_reflection_mask: too many frames (max 65534)')
    if count is None:
        raise InputError('learn_reflection_mask: no images given')
    needed = max(1, math.ceil(config.mask_min_fraction * n - 1e-9))
    mask = (count >= needed).astype(np.uint8)
    r = config.mask_dilation_px
    if r > 0 and mask.any():
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        mask = cast(U8Image, cv2.dilate(mask, kernel))
    return mask.astype(bool)
