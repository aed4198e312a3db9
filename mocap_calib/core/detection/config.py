"""Detector configuration (:class:`DetectorConfig`), validated once, and its array aliases."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Final, Literal, cast, get_args

import numpy as np
import numpy.typing as npt

from mocap_calib.core.checks import ParameterChecks, check_field_types
from mocap_calib.core.checks import is_int as _is_int
from mocap_calib.core.checks import is_real as _is_real
from mocap_calib.core.errors import ConfigError

__all__ = ['ENCODINGS', 'DetectorConfig']


_log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]
U8Image = npt.NDArray[np.uint8]
Contours = list[npt.NDArray[np.int32]]
GrayImage = npt.NDArray[np.uint8] | npt.NDArray[np.uint16]

Mode = Literal['paper', 'fast', 'tracked']
Refiner = Literal['weighted', 'cornersubpix', 'none']
ThresholdMode = Literal['fixed', 'adaptive']
SaturationPolicy = Literal['plateau', 'weighted', 'reject']
MergedPolicy = Literal['reject', 'flag']

#: Image encodings accepted (sensor_msgs/Image names).
ENCODINGS: Final = ('mono8', 'mono16', 'bgr8', 'rgb8')
_ENCODING_LAYOUT: Final[dict[str, tuple[type[np.generic], int]]] = {
    'mono8': (np.uint8, 1),
    'mono16': (np.uint16, 1),
    'bgr8': (np.uint8, 3),
    'rgb8': (np.uint8, 3),
}

#: Measurement window margin beyond the candidate's radius bound (px).
_WINDOW_MARGIN_PX: Final = 3.0
#: A blob touches the border when a pixel there exceeds this fraction of its peak contrast.
_BORDER_FRACTION: Final = 0.25
#: Lower bound for the local noise estimate (DN): quantisation noise of an integer image.
_MIN_NOISE_DN: Final = 0.5
#: Row step of the sample for the background statistics (adaptive threshold, floor).
_STATS_ROW_STEP: Final = 32
_STATS_SMALL_ROW_STEP: Final = 4
_STATS_QUANTILES: Final = np.array([0.1587, 0.5])


_CHECKS = ParameterChecks('detector parameter')
_check_real = _CHECKS.real
_check_int = _CHECKS.int


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectorConfig:
    """Parameters of the marker detector (validated on construction).

    Attributes:
        mode: ``'fast'`` (strided candidates, ROI measurement; the default, for live
            rates), ``'paper'`` (the paper's full-frame pipeline; see the module
            docstring) or ``'tracked'`` (a stream of frames: each blob measured in the ROI
            predicted from the previous frames, a full fast scan when a blob is lost or
            a new one appears; :mod:`mocap_calib.core.detection.tracked`; a single frame
            is detected as in ``'fast'``). All give the same centroids.
        refine: Centre estimator: ``'weighted'`` (background-subtracted intensity-weighted
            centroid), ``'cornersubpix'`` (the paper's literal ``cv2.cornerSubPix``) or
            ``'none'`` (raw contour-moment centroid in paper mode, strided bounding-box
            centre in fast mode).
        min_area_px: Smallest blob area at half maximum, px^2.
        max_area_px: Largest blob area at half maximum, px^2.
        min_circularity: Smallest ``area / (4 pi sqrt(det C))`` of the half-maximum set, in
            ``[0, 1]``.
        max_aspect: Largest ``sqrt(l1 / l2)`` of the weighted second moments (>= 1).
        merged: What to do with a blob whose aspect exceeds ``max_aspect`` and that does
            not split at half maximum: ``'reject'`` or ``'flag'`` (kept, with
            ``Detections.merged`` set).
        border_margin_px: Blobs with a pixel closer than this to the image edge are
            rejected (>= 0).
        blur_sigma_px: Gaussian blur sigma of the paper pipeline, px (> 0).
        blur_kernel_px: Gaussian kernel size, odd, or 0 to derive it from the sigma.
        close_kernel_px: Size of the square structuring element of the closing (paper: 3;
            odd >= 1, 1 disables the closing).
        paper_threshold_floor: Floor Otsu's threshold at ``background + max(k * noise,
            min_contrast_dn)`` (see module docstring); ``False`` is the literal paper.
        stride: Fast mode samples every ``stride``-th pixel of every ``stride``-th row
            (>= 1); markers of radius below about ``0.75 * stride`` can be missed.
        threshold_mode: Fast mode: ``'fixed'`` (``threshold_dn``) or ``'adaptive'``
            (``background + max(threshold_k_sigma * noise, min_contrast_dn)``).
        threshold_dn: Fixed threshold in DN of the input image (> 0).
        threshold_k_sigma: Noise multiple of the adaptive threshold and paper floor (> 0).
        min_contrast_dn: Smallest peak contrast above the local background for a blob
            (DN, > 0); also the adaptive threshold's minimum above background.
        roi_half_size_px: Largest ROI half-size for the measurement; a blob that does not
            fit is rejected as too large (>= 4).
        weight_k_sigma: Centroid weights start at this many local noise sigmas above the
            local background (>= 0).
        subpix_win_px: Half-size of ``cv2.cornerSubPix``'s search window (>= 1).
        subpix_max_iter: Iteration limit of ``cv2.cornerSubPix`` (>= 1).
        subpix_eps_px: Convergence threshold of ``cv2.cornerSubPix`` (> 0).
        saturation_level_dn: Grey level at which a pixel counts as saturated; ``None`` is
            the dtype's maximum (255 or 65535). Set 4095 for a 12-bit camera in mono16.
        saturation: Centre of saturated blobs: ``'weighted'`` (the ordinary weighted
            centroid; default, 0.014 px RMS on rendered over-exposed markers),
            ``'plateau'`` (binary centroid of the saturated pixels; 0.10 px RMS there) or
            ``'reject'`` (counted as ``saturated``).
        min_plateau_px: ``'plateau'`` is used only when at least this many pixels are
            saturated; fewer, and the weighted centroid is kept (flag still set).
        max_foreground_fraction: A frame with more foreground than this fraction of its
            pixels (over-exposed, lamp in view) yields no detections and counts as
            ``overexposed`` (in ``(0, 1]``).
        max_candidates: Candidates measured per frame; the rest (smallest first) count as
            ``too_many`` (>= 1).
        mask_min_fraction: :func:`learn_reflection_mask`: a pixel is masked when it is
            foreground in at least this fraction of the frames (in ``(0, 1]``).
        mask_dilation_px: :func:`learn_reflection_mask`: dilation radius of the mask
            (>= 0).
        track_max_shift_px: Tracked mode: a blob found farther than this from its
            predicted centre makes the frame a full scan (> 0).
        track_rescan_frames: Tracked mode: a full scan at least every this many frames
            (refreshes the threshold; >= 1).
    """

    mode: Mode = 'fast'
    refine: Refiner = 'weighted'
    min_area_px: float = 7.0
    max_area_px: float = 800.0
    min_circularity: float = 0.8
    max_aspect: float = 1.4
    merged: MergedPolicy = 'reject'
    border_margin_px: int = 1
    blur_sigma_px: float = 1.0
    blur_kernel_px: int = 5
    close_kernel_px: int = 3
    paper_threshold_floor: bool = True
    stride: int = 4
    threshold_mode: ThresholdMode = 'adaptive'
    threshold_dn: float = 60.0
    threshold_k_sigma: float = 8.0
    min_contrast_dn: float = 25.0
    roi_half_size_px: int = 24
    weight_k_sigma: float = 3.0
    subpix_win_px: int = 5
    subpix_max_iter: int = 30
    subpix_eps_px: float = 0.01
    saturation_level_dn: float | None = None
    saturation: SaturationPolicy = 'weighted'
    min_plateau_px: int = 3
    max_foreground_fraction: float = 0.05
    max_candidates: int = 500
    mask_min_fraction: float = 0.8
    mask_dilation_px: int = 3
    track_max_shift_px: float = 1.5
    track_rescan_frames: int = 240

    def __post_init__(self) -> None:
        check_field_types(self, 'detector parameter')
        choices: dict[str, tuple[str, ...]] = {
            'mode': get_args(Mode),
            'refine': get_args(Refiner),
            'merged': get_args(MergedPolicy),
            'threshold_mode': get_args(ThresholdMode),
            'saturation': get_args(SaturationPolicy),
        }
        for name, allowed in choices.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ConfigError(
                    f'detector parameter {name!r}: expected one of {allowed}, got {value!r}'
                )
        if not isinstance(self.paper_threshold_floor, bool):
            raise ConfigError(
                "detector parameter 'paper_threshold_floor': expected a bool, "
                f'got {self.paper_threshold_floor!r}'
            )
        _check_real('min_area_px', self.min_area_px, low=0.0)
        _check_real('max_area_px', self.max_area_px, low=0.0, low_open=True)
        if self.max_area_px < self.min_area_px:
            raise ConfigError(
                f"detector parameter 'max_area_px': {self.max_area_px!r} is "
                f'below min_area_px {self.min_area_px!r}'
            )
        _check_real('min_circularity', self.min_circularity, low=0.0, high=1.0)
        _check_real('max_aspect', self.max_aspect, low=1.0)
        _check_int('border_margin_px', self.border_margin_px, low=0)
        _check_real('blur_sigma_px', self.blur_sigma_px, low=0.0, low_open=True)
        _check_int('blur_kernel_px', self.blur_kernel_px, low=0)
        if self.blur_kernel_px != 0 and self.blur_kernel_px % 2 == 0:
            raise ConfigError(
                "detector parameter 'blur_kernel_px': must be odd or 0, "
                f'got {self.blur_kernel_px!r}'
            )
        _check_int('close_kernel_px', self.close_kernel_px, low=1)
        if self.close_kernel_px % 2 == 0:
            raise ConfigError(
                f"detector parameter 'close_kernel_px': must be odd, got {self.close_kernel_px!r}"
            )
        _check_int('stride', self.stride, low=1)
        _check_real('threshold_dn', self.threshold_dn, low=0.0, low_open=True)
        _check_real('threshold_k_sigma', self.threshold_k_sigma, low=0.0, low_open=True)
        _check_real('min_contrast_dn', self.min_contrast_dn, low=0.0, low_open=True)
        _check_int('roi_half_size_px', self.roi_half_size_px, low=4)
        _check_real('weight_k_sigma', self.weight_k_sigma, low=0.0)
        _check_int('subpix_win_px', self.subpix_win_px, low=1)
        _check_int('subpix_max_iter', self.subpix_max_iter, low=1)
        _check_real('subpix_eps_px', self.subpix_eps_px, low=0.0, low_open=True)
        if self.saturation_level_dn is not None:
            _check_real('saturation_level_dn', self.saturation_level_dn, low=0.0, low_open=True)
        _check_int('min_plateau_px', self.min_plateau_px, low=1)
        _check_real(
            'max_foreground_fraction',
            self.max_foreground_fraction,
            low=0.0,
            high=1.0,
            low_open=True,
        )
        _check_int('max_candidates', self.max_candidates, low=1)
        _check_real('mask_min_fraction', self.mask_min_fraction, low=0.0, high=1.0, low_open=True)
        _check_int('mask_dilation_px', self.mask_dilation_px, low=0)
        _check_real('track_max_shift_px', self.track_max_shift_px, low=0.0, low_open=True)
        _check_int('track_rescan_frames', self.track_rescan_frames, low=1)

    @classmethod
    def from_mapping(cls, params: Mapping[str, Any]) -> DetectorConfig:
        """Build a config from a mapping, e.g. a node's ``ros__parameters`` section.

        Args:
            params: Parameter names to values; missing names take their defaults. ROS
                parameter files cannot hold ``None``: a negative ``saturation_level_dn``
                means "the dtype's maximum".

        Returns:
            The validated config.

        Raises:
            ConfigError: A key is not a detector parameter, or a value is invalid.
        """
        defaults = {f.name: f.default for f in fields(cls)}
        known = set(defaults)
        for key in params:
            if key not in known:
                raise ConfigError(
                    f'unknown detector parameter {key!r} (known: {", ".join(sorted(known))})'
                )
        values = dict(params)
        level = values.get('saturation_level_dn')
        if _is_real(level) and cast(float, level) < 0:
            values['saturation_level_dn'] = None
        for key, value in values.items():
            # ROS / YAML give ints where floats are meant (e.g. threshold_dn: 60).
            if _is_int(value) and isinstance(defaults[key], float):
                values[key] = float(value)
        return cls(**values)
