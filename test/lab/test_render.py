"""Tests of mocap_calib.lab.render: known centres, noise model, determinism, errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap_calib.core.errors import ConfigError, InputError
from mocap_calib.lab.render import Reflection, render_frame


def _centroid(image: np.ndarray, background: float) -> tuple[float, float]:
    """Centroid of the background-subtracted intensity (noise-free images only)."""
    w = image.astype(np.float64) - background
    ys, xs = np.mgrid[: image.shape[0], : image.shape[1]]
    return float((w * xs).sum() / w.sum()), float((w * ys).sum() / w.sum())


def test_shape_dtype_and_determinism() -> None:
    uv = [[30.2, 40.7], [100.5, 60.1]]
    a = render_frame(uv, [4.0, 6.0], width=160, height=120, rng=np.random.default_rng(7))
    b = render_frame(uv, [4.0, 6.0], width=160, height=120, rng=np.random.default_rng(7))
    c = render_frame(uv, [4.0, 6.0], width=160, height=120, rng=np.random.default_rng(8))
    assert a.shape == (120, 160) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.count_nonzero(a != c) > 1000  # another seed, other noise


@settings(max_examples=40)
@given(
    u=st.floats(12.0, 52.0),
    v=st.floats(12.0, 52.0),
    radius=st.floats(2.0, 8.0),
    edge=st.floats(0.3, 1.0),
)
def test_noise_free_disc_is_centred_on_uv(u: float, v: float, radius: float, edge: float) -> None:
    """The disc is centred on uv_px (OpenCV convention): its intensity centroid lands there.

    Up to grey-level rounding and the sampling of a not quite band-limited profile, which
    a soft rim (edge_sigma_px >= 0.3) keeps below 5 millipixels; a hard rim aliases more.
    """
    image = render_frame(
        [[u, v]],
        [radius],
        width=64,
        height=64,
        rng=np.random.default_rng(0),
        noise_sigma=0.0,
        background=0.0,
        peak=250.0,
        edge_sigma_px=edge,
        supersample=8,
    )
    cu, cv = _centroid(image, 0.0)
    assert abs(cu - u) < 5e-3 and abs(cv - v) < 5e-3


def test_pixel_convention_integer_centre_is_that_pixel() -> None:
    image = render_frame(
        [[10.0, 20.0]],
        [3.0],
        width=40,
        height=40,
        rng=np.random.default_rng(0),
        noise_sigma=0.0,
        background=0.0,
    )
    # Centre of pixel (x=10, y=20) is (10.0, 20.0): the disc is symmetric about it.
    assert image[20, 10] == image.max()
    np.testing.assert_array_equal(image[15:26, 10], image[15:26, 10][::-1])
    np.testing.assert_array_equal(image[20, 5:16], image[20, 5:16][::-1])


def test_noise_statistics_and_flux() -> None:
    rng = np.random.default_rng(3)
    empty = render_frame(
        np.zeros((0, 2)),
        np.zeros(0),
        width=400,
        height=300,
        rng=rng,
        noise_sigma=4.0,
        background=30.0,
    )
    assert abs(empty.mean() - 30.0) < 0.05
    assert abs(empty.std() - 4.0) < 0.08
    # Flux of a disc: amplitude * pi R^2 (the soft edge is symmetric about the rim).
    disc = render_frame(
        [[50.3, 40.6]],
        [6.0],
        width=100,
        height=80,
        rng=rng,
        noise_sigma=0.0,
        background=10.0,
        peak=110.0,
    )
    flux = float((disc.astype(np.float64) - 10.0).sum())
    assert flux == pytest.approx(100.0 * np.pi * 36.0, rel=0.01)


def test_per_marker_peaks_saturation_and_full_scale() -> None:
    rng = np.random.default_rng(4)
    img = render_frame(
        [[20.0, 20.0], [60.0, 20.0]],
        5.0,
        width=80,
        height=40,
        rng=rng,
        noise_sigma=0.0,
        background=20.0,
        peak=[100.0, 200.0],
    )
    assert img[20, 20] == 100 and img[20, 60] == 200
    sat = render_frame([[20.0, 20.0]], [6.0], width=40, height=40, rng=rng, saturate=True)
    assert np.count_nonzero(sat == 255) > 0.8 * np.pi * 36
    twelve = render_frame(
        [[20.0, 20.0]],
        [6.0],
        width=40,
        height=40,
        rng=rng,
        saturate=True,
        dtype=np.uint16,
        full_scale=4095,
        background=200.0,
        noise_sigma=20.0,
    )
    assert twelve.dtype == np.uint16 and twelve.max() == 4095
    mono16 = render_frame(
        [[20.0, 20.0]],
        [6.0],
        width=40,
        height=40,
        rng=rng,
        dtype=np.uint16,
        background=5000.0,
        peak=50000.0,
        noise_sigma=500.0,
    )
    assert 45000 < int(mono16[20, 20]) < 55000


def test_reflections_and_off_image_markers() -> None:
    rng = np.random.default_rng(5)
    refl = Reflection(uv_px=(30.0, 10.0), radius_px=3.0, peak=240.0)
    img = render_frame(
        [[-2.0, 20.0], [500.0, 500.0]],
        [5.0, 5.0],
        width=50,
        height=40,
        rng=rng,
        noise_sigma=0.0,
        reflections=[refl],
    )
    assert img[10, 30] == 240  # the reflection
    assert img[20, 0] > 150  # the visible half of a marker centred off the image
    assert dataclasses.is_dataclass(refl)
    with pytest.raises(dataclasses.FrozenInstanceError):
        refl.peak = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ('kwargs', 'error', 'match'),
    [
        ({'uv_px': [[1.0, 2.0, 3.0]]}, InputError, r'uv_px must have shape \(N, 2\)'),
        ({'radius_px': [1.0, 2.0]}, InputError, r'radius_px must be a scalar or shape \(1,\)'),
        ({'radius_px': [-1.0]}, InputError, 'radius_px must be finite and > 0'),
        ({'uv_px': [[np.nan, 1.0]]}, InputError, 'uv_px contains non-finite'),
        ({'peak': [1.0, 2.0]}, InputError, 'peak must be a scalar'),
        ({'width': 0}, ConfigError, 'width must be a positive integer, got 0'),
        ({'height': 2.5}, ConfigError, 'height must be a positive integer, got 2.5'),
        ({'noise_sigma': -1.0}, ConfigError, 'noise_sigma must be >= 0, got -1.0'),
        ({'dtype': np.float32}, ConfigError, 'dtype must be uint8 or uint16'),
        ({'full_scale': 300}, ConfigError, r'full_scale must be in \[1, 255\], got 300'),
        ({'supersample': 0}, ConfigError, 'supersample must be an integer >= 1, got 0'),
        ({'edge_sigma_px': -0.1}, ConfigError, 'edge_sigma_px must be >= 0'),
    ],
)
def test_render_errors(kwargs: dict[str, object], error: type[Exception], match: str) -> None:
    args: dict[str, object] = {
        'uv_px': [[5.0, 5.0]],
        'radius_px': [2.0],
        'width': 20,
        'height': 20,
        'rng': np.random.default_rng(0),
    }
    args.update(kwargs)
    with pytest.raises(error, match=match):
        render_frame(**args)  # type: ignore[arg-type]


def test_reflection_validation() -> None:
    with pytest.raises(ConfigError, match='Reflection radius_px must be > 0, got 0.0'):
        Reflection(uv_px=(1.0, 2.0), radius_px=0.0, peak=100.0)
    with pytest.raises(ConfigError, match='Reflection uv_px must be two finite numbers'):
        Reflection(uv_px=(1.0, float('inf')), radius_px=1.0, peak=100.0)
