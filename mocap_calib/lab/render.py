"""Synthetic mono8 / mono16 camera frames of retro-reflective markers.

The images stand in for what the detector of paper section 2.2 sees: a dark background
with Gaussian sensor noise and bright, soft-edged discs (the images of the spherical
markers). They serve the detector's tests and benchmark and the simulator's image bags,
so two properties matter more than realism:

* **Known centres.** Disc *i* is radially symmetric about ``uv_px[i]`` in the OpenCV
  pixel convention (the centre of the top-left pixel is ``(0, 0)``, pixel ``(x, y)``
  covers ``[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]``), so an unbiased centroid estimator
  returns ``uv_px[i]`` up to noise.
* **Speed.** The noise background is drawn once per frame through a quantile table; the
  disc profile is evaluated only inside each disc's bounding box. A 1280x1024 frame with
  ten markers takes about 3-4 ms on one core (``bench/bench_detect.py`` prints it).

Disc profile (per unit amplitude), with ``r`` the distance to the centre and ``R`` the
radius: ``p(r) = erfc((r - R) / (sqrt(2) * edge_sigma_px)) / 2``, i.e. a flat disc blurred
at its rim by a Gaussian point-spread function of width ``edge_sigma_px`` (the analytic
edge of a disc convolved with a 1-D Gaussian across the rim), then integrated over each
pixel's area by ``supersample x supersample`` sub-samples. Overlapping discs add.

Sensor noise: every pixel gets ``background + n`` with ``n`` an integer drawn from the
rounded normal distribution of standard deviation ``noise_sigma`` (inverse-CDF sampling
through a 65,536-entry quantile table, so tails are cut at about 4.3 sigma); disc signal
is added on top, rounded and clipped to ``[0, full_scale]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.special import erfc, ndtri

from mocap_calib.core.errors import ConfigError, InputError

__all__ = ['PEAK_DN', 'Reflection', 'render_frame']

#: Default plateau grey level of a rendered marker, DN (background included).
PEAK_DN: Final = 200.0

FloatArray = npt.NDArray[np.float64]
Image = npt.NDArray[np.uint8] | npt.NDArray[np.uint16]

_QUANTILE_BITS: Final = 16
#: Standard-normal quantiles at the mid-points of 2**16 equal-probability bins.
_NORMAL_QUANTILES: Final = ndtri(
    (np.arange(1 << _QUANTILE_BITS, dtype=np.float64) + 0.5) / float(1 << _QUANTILE_BITS)
)
_NORMAL_QUANTILES.setflags(write=False)

#: Bounding-box half-width beyond the rim, in units of ``edge_sigma_px`` (erfc(4/sqrt 2)/2
#: is 3e-5 of the amplitude, below half a grey level for amplitudes up to 16,000).
_EDGE_EXTENT_SIGMAS: Final = 4.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Reflection:
    """A static bright spot that is not a marker (a specular highlight, a lamp, a LED).

    Attributes:
        uv_px: Centre ``(u, v)`` in pixels, OpenCV convention.
        radius_px: Disc radius in pixels (> 0).
        peak: Plateau grey level in DN of the output image (background included).
    """

    uv_px: tuple[float, float]
    radius_px: float
    peak: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.radius_px) and self.radius_px > 0.0):
            raise ConfigError(f'Reflection radius_px must be > 0, got {self.radius_px!r}')
        if not all(math.isfinite(c) for c in self.uv_px) or len(self.uv_px) != 2:
            raise ConfigError(f'Reflection uv_px must be two finite numbers, got {self.uv_px!r}')
        if not math.isfinite(self.peak):
            raise ConfigError(f'Reflection peak must be finite, got {self.peak!r}')


# Long: one rendered image (spots, blur, noise); 32 lines are the docstring; lab code.
def render_frame(
    uv_px: npt.ArrayLike,
    radius_px: npt.ArrayLike,
    *,
    width: int,
    height: int,
    rng: np.random.Generator,
    noise_sigma: float = 3.0,
    background: float = 20.0,
    peak: float | npt.ArrayLike = PEAK_DN,
    saturate: bool = False,
    reflections: Sequence[Reflection] = (),
    edge_sigma_px: float = 0.5,
    supersample: int = 4,
    dtype: type[np.uint8 | np.uint16] = np.uint8,
    full_scale: int | None = None,
) -> Image:
    """Render one camera frame with markers at exactly known centres.

    Args:
        uv_px: ``(N, 2)`` marker centres ``(u, v)`` in pixels, OpenCV convention. Centres
            may lie outside the image (the visible part of the disc is drawn).
        radius_px: ``(N,)`` disc radii in pixels (> 0), or a scalar for all markers.
        width: Image width in pixels (> 0).
        height: Image height in pixels (> 0).
        rng: Source of the sensor noise; the same generator state gives the same image.
        noise_sigma: Standard deviation of the Gaussian sensor noise in DN (>= 0).
        background: Mean background grey level in DN.
        peak: Plateau grey level of the discs in DN (background included): a scalar or an
            ``(N,)`` array, one per marker.
        saturate: Overdrive the markers: their plateau is set to twice the full scale so
            that it clips to a flat saturated plateau, as an over-exposed camera shows.
        reflections: Static spots drawn like markers (for the reflection-mask tests).
        edge_sigma_px: Width of the Gaussian blur of the disc rim in pixels (>= 0). From
            about 0.3 px the sampled disc's intensity centroid is within 5 millipixels of
            its centre; 0 gives a hard disc, anti-aliased by the supersampling only, whose
            sampled centroid aliases by up to about 0.01 px.
        supersample: Sub-samples per pixel and axis for the pixel-area integration (>= 1).
        dtype: ``np.uint8`` (mono8) or ``np.uint16`` (mono16).
        full_scale: Largest grey level (saturation), e.g. 4095 for a 12-bit sensor in a
            mono16 image; defaults to the dtype's maximum.

    Returns:
        ``(height, width)`` image of ``dtype``.

    Raises:
        InputError: ``uv_px``, ``radius_px`` or ``peak`` have the wrong shape or values.
        ConfigError: A scalar argument is out of range.
    """
    centres = np.asarray(uv_px, dtype=np.float64)
    if centres.size == 0:
        centres = centres.reshape(0, 2)
    if centres.ndim != 2 or centres.shape[1] != 2:
        raise InputError(f'render_frame: uv_px must have shape (N, 2), got {centres.shape}')
    n = centres.shape[0]
    radii = _per_marker(radius_px, n, 'radius_px')
    peaks = _per_marker(peak, n, 'peak')
    if not np.all(np.isfinite(centres)):
        raise InputError('render_frame: uv_px contains non-finite values')
    if np.any(~np.isfinite(radii)) or np.any(radii <= 0.0):
        raise InputError(f'render_frame: radius_px must be finite and > 0, got {radii}')
    if not np.all(np.isfinite(peaks)):
        raise InputError('render_frame: peak contains non-finite values')
    if dtype not in (np.uint8, np.uint16):
        raise ConfigError(f'render_frame: dtype must be uint8 or uint16, got {dtype!r}')
    limit = int(np.iinfo(dtype).max)
    fs = limit if full_scale is None else int(full_scale)
    if not 0 < fs <= limit:
        raise ConfigError(f'render_frame: full_scale must be in [1, {limit}], got {full_scale!r}')
    for name, value in (('width', width), ('height', height)):
        if int(value) != value or value <= 0:
            raise ConfigError(f'render_frame: {name} must be a positive integer, got {value!r}')
    if not (math.isfinite(noise_sigma) and noise_sigma >= 0.0):
        raise ConfigError(f'render_frame: noise_sigma must be >= 0, got {noise_sigma!r}')
    if not math.isfinite(background):
        raise ConfigError(f'render_frame: background must be finite, got {background!r}')
    if not (math.isfinite(edge_sigma_px) and edge_sigma_px >= 0.0):
        raise ConfigError(f'render_frame: edge_sigma_px must be >= 0, got {edge_sigma_px!r}')
    if int(supersample) != supersample or supersample < 1:
        raise ConfigError(
            f'render_frame: supersample must be an integer >= 1, got {supersample!r}'
        )

    table = np.clip(np.rint(background + noise_sigma * _NORMAL_QUANTILES), 0, fs).astype(dtype)
    draws = rng.integers(0, 1 << _QUANTILE_BITS, size=(height, width), dtype=np.uint16)
    image: Image = table[draws]

    amplitudes = peaks - background
    if saturate:
        amplitudes = np.full(n, 2.0 * (fs - background))
    spots = [(centres[i, 0], centres[i, 1], radii[i], amplitudes[i]) for i in range(n)]
    spots += [(r.uv_px[0], r.uv_px[1], r.radius_px, r.peak - background) for r in reflections]
    for u, v, radius, amplitude in spots:
        _add_disc(
            image,
            float(u),
            float(v),
            float(radius),
            float(amplitude),
            edge_sigma_px,
            int(supersample),
            fs,
        )
    return image


def _per_marker(value: float | npt.ArrayLike, n: int, name: str) -> FloatArray:
    """Broadcast a scalar or ``(N,)`` argument to ``(N,)`` float64."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f'render_frame: {name} must be a scalar or shape ({n},), got {arr.shape}')
    return arr


def _add_disc(
    image: Image,
    u: float,
    v: float,
    radius: float,
    amplitude: float,
    edge_sigma_px: float,
    supersample: int,
    full_scale: int,
) -> None:
    """Add one pixel-integrated soft disc to ``image`` in place (bounding box only)."""
    height, width = image.shape
    reach = radius + _EDGE_EXTENT_SIGMAS * edge_sigma_px + 1.0
    x0, x1 = max(math.floor(u - reach), 0), min(math.ceil(u + reach), width - 1)
    y0, y1 = max(math.floor(v - reach), 0), min(math.ceil(v + reach), height - 1)
    if x0 > x1 or y0 > y1:
        return
    offsets = (np.arange(supersample, dtype=np.float64) + 0.5) / supersample - 0.5
    dx = (np.arange(x0, x1 + 1, dtype=np.float64)[:, None] + offsets[None, :] - u).ravel()
    dy = (np.arange(y0, y1 + 1, dtype=np.float64)[:, None] + offsets[None, :] - v).ravel()
    r = np.sqrt(dy[:, None] ** 2 + dx[None, :] ** 2)
    if edge_sigma_px > 1e-6:
        profile = 0.5 * erfc((r - radius) / (math.sqrt(2.0) * edge_sigma_px))
    else:
        profile = (r <= radius).astype(np.float64)
    ny, nx = y1 - y0 + 1, x1 - x0 + 1
    pixel = profile.reshape(ny, supersample, nx, supersample).mean(axis=(1, 3))
    box = image[y0 : y1 + 1, x0 : x1 + 1]
    box[...] = np.clip(np.rint(box + amplitude * pixel), 0, full_scale)
