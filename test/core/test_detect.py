"""Tests of mocap_calib.core.detection.detector on rendered frames with known marker centres.

Accuracy margins follow bench/bench_detect.py: the weighted centroid reaches 0.01-0.02 px
RMS at noise sigma 2-5 DN, the paper's raw moment centroid about 0.1 px, its literal
cv2.cornerSubPix refinement 0.2 px and loses about a quarter of the markers.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap_calib.core.detection.config import DetectorConfig
from mocap_calib.core.detection.detector import detect_image, detect_markers, learn_reflection_mask
from mocap_calib.core.detection.images import image_from_buffer
from mocap_calib.core.detection.results import Detections, RejectCounts
from mocap_calib.core.errors import ConfigError, InputError, ObservationError
from mocap_calib.lab.render import Reflection, render_frame

MODES = ('paper', 'fast')
W, H = 640, 512


def _scene(
    rng: np.random.Generator,
    n: int,
    width: int = W,
    height: int = H,
    r_range: tuple[float, float] = (3.0, 8.0),
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """``n`` markers, rims at least 6 px apart and 4 px from the border."""
    uv: list[npt.NDArray[np.float64]] = []
    radii: list[float] = []
    while len(uv) < n:
        r = float(rng.uniform(*r_range))
        p = rng.uniform([r + 4.0, r + 4.0], [width - 5.0 - r, height - 5.0 - r])
        if all(np.hypot(*(p - q)) > r + rq + 6.0 for q, rq in zip(uv, radii, strict=True)):
            uv.append(p)
            radii.append(r)
    return np.array(uv), np.array(radii)


def _errors(det: Detections, truth: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Distance from each true centre to its nearest detection, ``(N,)`` px."""
    if len(det) == 0:
        return np.full(len(truth), np.inf)
    d = np.hypot(
        det.uv_px[None, :, 0] - truth[:, None, 0], det.uv_px[None, :, 1] - truth[:, None, 1]
    )
    return d.min(axis=1)


def _accuracy(
    config: DetectorConfig, sigma: float, frames: int, seed: int
) -> tuple[float, float, int]:
    """(RMS error of found markers px, recall, false blobs) over rendered frames."""
    rng = np.random.default_rng(seed)
    found: list[float] = []
    total = false = 0
    for _ in range(frames):
        uv, radius = _scene(rng, int(rng.integers(2, 8)))
        image = render_frame(
            uv,
            radius,
            width=W,
            height=H,
            rng=rng,
            noise_sigma=sigma,
            peak=rng.uniform(120.0, 230.0, len(radius)),
        )
        det = detect_markers(image, config)
        err = _errors(det, uv)
        found += err[err < 1.5].tolist()
        total += len(uv)
        false += max(len(det) - int(np.count_nonzero(err < 1.5)), 0)
    return float(np.sqrt(np.mean(np.square(found)))), len(found) / total, false


# --------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize('mode', MODES)
@pytest.mark.parametrize('sigma', [2.0, 3.0, 5.0])
def test_centroid_accuracy_recall_and_no_false_blobs(mode: str, sigma: float) -> None:
    rms, recall, false = _accuracy(DetectorConfig(mode=mode), sigma, frames=12, seed=int(sigma))
    assert recall == 1.0
    assert false == 0
    assert rms < 0.03


def test_negative_control_raw_moments_and_cornersubpix_are_worse() -> None:
    """The paper's unrefined moment centroid and its literal refiner lose by a margin."""
    weighted, _, _ = _accuracy(DetectorConfig(mode='paper'), 3.0, frames=10, seed=11)
    raw, raw_recall, _ = _accuracy(
        DetectorConfig(mode='paper', refine='none'), 3.0, frames=10, seed=11
    )
    corner, corner_recall, _ = _accuracy(
        DetectorConfig(mode='paper', refine='cornersubpix', paper_threshold_floor=False),
        3.0,
        frames=10,
        seed=11,
    )
    assert weighted < 0.02
    assert raw > 0.05 and raw > 3.0 * weighted and raw_recall == 1.0
    assert corner > 5.0 * weighted and corner_recall < 0.95


@settings(max_examples=25)
@given(
    u=st.floats(20.0, 140.0),
    v=st.floats(20.0, 100.0),
    radius=st.floats(3.0, 8.0),
    seed=st.integers(0, 2**32 - 1),
    mode=st.sampled_from(MODES),
)
def test_single_marker_anywhere_subpixel(
    u: float, v: float, radius: float, seed: int, mode: str
) -> None:
    image = render_frame(
        [[u, v]], [radius], width=160, height=120, rng=np.random.default_rng(seed), noise_sigma=3.0
    )
    det = detect_markers(image, DetectorConfig(mode=mode))
    assert len(det) == 1
    assert np.hypot(det.uv_px[0, 0] - u, det.uv_px[0, 1] - v) < 0.06
    assert det.size_px[0] == pytest.approx(2.0 * radius, abs=1.0)
    assert not det.saturated[0] and not det.merged[0]


def test_pixel_convention_and_determinism() -> None:
    image = render_frame(
        [[100.0, 50.0]],
        [4.0],
        width=200,
        height=100,
        rng=np.random.default_rng(1),
        noise_sigma=2.0,
    )
    for mode in MODES:
        a = detect_markers(image, DetectorConfig(mode=mode))
        b = detect_markers(image, DetectorConfig(mode=mode))
        np.testing.assert_allclose(a.uv_px, [[100.0, 50.0]], atol=0.03)
        np.testing.assert_array_equal(a.uv_px, b.uv_px)


def test_detections_sorted_frozen_and_read_only() -> None:
    uv = np.array([[300.0, 210.0], [100.0, 200.0], [200.0, 50.0]])
    image = render_frame(uv, 5.0, width=400, height=300, rng=np.random.default_rng(2))
    det = detect_markers(image, DetectorConfig())
    np.testing.assert_allclose(det.uv_px, uv[[2, 1, 0]], atol=0.05)  # by v, then u
    assert det.uv_px.dtype == np.float64 and det.size_px.shape == (3,)
    assert det.saturated.dtype == np.bool_ and det.intensity.shape == (3,)
    with pytest.raises(ValueError, match='read-only'):
        det.uv_px[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        det.threshold_dn = 1.0  # type: ignore[misc]
    assert det.rejected.total == 0 and det.threshold_dn > 20.0


# --------------------------------------------------------------------------- filters


@pytest.mark.parametrize('mode', MODES)
def test_touching_discs_are_rejected_as_merged_or_flagged(mode: str) -> None:
    rng = np.random.default_rng(3)
    uv = np.array([[200.0, 150.0], [210.0, 150.0], [400.0, 300.0]])  # first two touch
    image = render_frame(uv, [5.0, 5.0, 5.0], width=W, height=H, rng=rng, noise_sigma=3.0)
    det = detect_markers(image, DetectorConfig(mode=mode))
    assert len(det) == 1 and det.rejected.merged == 1
    np.testing.assert_allclose(det.uv_px, uv[2:], atol=0.05)
    flagged = detect_markers(image, DetectorConfig(mode=mode, merged='flag'))
    assert len(flagged) == 2 and flagged.rejected.merged == 0
    assert flagged.merged.tolist() == [True, False]
    np.testing.assert_allclose(flagged.uv_px[0], [205.0, 150.0], atol=0.1)


@pytest.mark.parametrize('mode', MODES)
def test_close_but_separate_discs_are_split_and_accurate(mode: str) -> None:
    """Fast mode's strided samples join them; the half-maximum split separates them."""
    uv = np.array([[200.0, 150.0], [213.0, 151.5], [300.0, 300.0], [306.0, 310.5]])
    radius = np.array([5.0, 5.0, 4.0, 4.0])
    image = render_frame(
        uv, radius, width=W, height=H, rng=np.random.default_rng(4), noise_sigma=3.0
    )
    det = detect_markers(image, DetectorConfig(mode=mode))
    assert len(det) == 4 and det.rejected.total == 0
    assert np.all(_errors(det, uv) < 0.05)


@pytest.mark.parametrize('mode', MODES)
def test_saturated_blobs_are_flagged_and_centred(mode: str) -> None:
    rng = np.random.default_rng(5)
    errors: dict[str, list[float]] = {'weighted': [], 'plateau': []}
    for _ in range(6):
        uv, radius = _scene(rng, 4)
        image = render_frame(
            uv, radius, width=W, height=H, rng=rng, noise_sigma=3.0, saturate=True
        )
        for policy, errs in errors.items():
            det = detect_markers(image, DetectorConfig(mode=mode, saturation=policy))
            assert len(det) == 4 and det.saturated.all()
            assert np.all(det.intensity == 255.0)
            errs += _errors(det, uv).tolist()
        rejected = detect_markers(image, DetectorConfig(mode=mode, saturation='reject'))
        assert len(rejected) == 0 and rejected.rejected.saturated == 4
    weighted = float(np.sqrt(np.mean(np.square(errors['weighted']))))
    plateau = float(np.sqrt(np.mean(np.square(errors['plateau']))))
    # The clipped profile stays symmetric: the weighted centroid keeps its accuracy; the
    # plateau's binary centroid is quantised (that is why 'weighted' is the default).
    assert weighted < 0.03
    assert 0.03 < plateau < 0.2


def test_saturation_level_of_a_12_bit_camera_in_mono16() -> None:
    uv = np.array([[100.3, 80.6], [200.7, 150.2]])
    image = render_frame(
        uv,
        5.0,
        width=320,
        height=240,
        rng=np.random.default_rng(6),
        dtype=np.uint16,
        full_scale=4095,
        background=320.0,
        noise_sigma=48.0,
        saturate=True,
    )
    plain = detect_markers(image, DetectorConfig())
    assert len(plain) == 2 and not plain.saturated.any()  # 65535 is never reached
    twelve = detect_markers(image, DetectorConfig(saturation_level_dn=4095.0))
    assert twelve.saturated.all()
    assert np.all(_errors(twelve, uv) < 0.05)


@pytest.mark.parametrize('mode', MODES)
def test_size_shape_contrast_and_border_filters(mode: str) -> None:
    rng = np.random.default_rng(7)
    uv = np.array([[100.0, 100.0], [300.0, 100.0], [500.0, 300.0], [2.0, 250.0]])
    radius = np.array([1.2, 5.0, 12.0, 6.0])  # too small, good, too large, cut by border
    image = render_frame(uv, radius, width=W, height=H, rng=rng, noise_sigma=2.0)
    det = detect_markers(image, DetectorConfig(mode=mode, max_area_px=300.0))
    np.testing.assert_allclose(det.uv_px, uv[1:2], atol=0.05)
    assert det.rejected.too_small == 1
    assert det.rejected.too_large == 1
    assert det.rejected.border == 1
    # A ring (an annulus, like a reflection off a lens rim) is not circular.
    ring = render_frame(
        np.zeros((0, 2)), np.zeros(0), width=200, height=200, rng=rng, noise_sigma=2.0
    )
    ys, xs = np.mgrid[:200, :200]
    rr = np.hypot(xs - 100.2, ys - 99.7)
    ring[(rr > 5.0) & (rr < 9.0)] = 200
    det = detect_markers(ring, DetectorConfig(mode=mode))
    assert len(det) == 0 and det.rejected.not_circular == 1
    # A blob above a fixed threshold but with little contrast over its surroundings.
    faint = render_frame(
        [[100.0, 100.0]], [5.0], width=200, height=200, rng=rng, noise_sigma=1.0, peak=40.0
    )
    config = DetectorConfig(
        mode=mode, threshold_mode='fixed', threshold_dn=30.0, paper_threshold_floor=False
    )
    det = detect_markers(faint, config)
    assert len(det) == 0 and det.rejected.faint == 1


def test_too_many_candidates_are_capped_and_counted() -> None:
    rng = np.random.default_rng(8)
    gx, gy = np.meshgrid(np.arange(20.0, 620.0, 30.0), np.arange(20.0, 500.0, 30.0))
    uv = np.stack([gx.ravel(), gy.ravel()], axis=1)  # 320 markers
    image = render_frame(uv, 4.0, width=W, height=H, rng=rng, noise_sigma=2.0)
    det = detect_markers(image, DetectorConfig(max_candidates=100, max_foreground_fraction=0.5))
    assert len(det) == 100 and det.rejected.too_many == len(uv) - 100


# --------------------------------------------------------------------------- frames


@pytest.mark.parametrize('mode', MODES)
@pytest.mark.parametrize('sigma', [2.0, 5.0])
def test_empty_frames_give_no_detections(mode: str, sigma: float) -> None:
    rng = np.random.default_rng(9)
    for _ in range(3):
        image = render_frame(
            np.zeros((0, 2)), np.zeros(0), width=W, height=H, rng=rng, noise_sigma=sigma
        )
        det = detect_markers(image, DetectorConfig(mode=mode))
        assert len(det) == 0 and det.rejected.total == 0
    black = np.zeros((H, W), dtype=np.uint8)
    assert len(detect_markers(black, DetectorConfig(mode=mode))) == 0


def test_literal_otsu_on_an_empty_frame_splits_the_noise_without_crashing() -> None:
    """Why the paper mode floors Otsu's threshold: literally, noise becomes foreground."""
    image = render_frame(
        np.zeros((0, 2)),
        np.zeros(0),
        width=W,
        height=H,
        rng=np.random.default_rng(10),
        noise_sigma=3.0,
    )
    literal = detect_markers(image, DetectorConfig(mode='paper', paper_threshold_floor=False))
    assert len(literal) == 0
    assert literal.rejected.overexposed == 1 and literal.threshold_dn < 25.0


@pytest.mark.parametrize('mode', MODES)
@pytest.mark.parametrize('threshold_mode', ['adaptive', 'fixed'])
def test_all_white_frame_is_refused_as_overexposed(mode: str, threshold_mode: str) -> None:
    white = np.full((H, W), 255, dtype=np.uint8)
    det = detect_markers(white, DetectorConfig(mode=mode, threshold_mode=threshold_mode))
    assert len(det) == 0
    assert det.rejected == RejectCounts(overexposed=1)
    white16 = np.full((64, 64), 65535, dtype=np.uint16)
    assert detect_markers(white16, DetectorConfig(mode=mode)).rejected.overexposed == 1


# --------------------------------------------------------------------------- encodings


@pytest.mark.parametrize('mode', MODES)
def test_mono16_input(mode: str) -> None:
    rng = np.random.default_rng(12)
    uv, radius = _scene(rng, 5)
    image = render_frame(
        uv,
        radius,
        width=W,
        height=H,
        rng=rng,
        dtype=np.uint16,
        background=20.0 * 257,
        peak=200.0 * 257,
        noise_sigma=3.0 * 257,
    )
    det = detect_image(image, 'mono16', DetectorConfig(mode=mode))
    assert len(det) == 5
    assert np.sqrt(np.mean(np.square(_errors(det, uv)))) < 0.03
    assert np.all(det.intensity > 40000)


@pytest.mark.parametrize('mode', MODES)
def test_bgr8_and_rgb8_inputs(mode: str) -> None:
    rng = np.random.default_rng(13)
    uv, radius = _scene(rng, 4)
    gray = render_frame(uv, radius, width=W, height=H, rng=rng, noise_sigma=3.0)
    config = DetectorConfig(mode=mode)
    mono = detect_image(gray, 'mono8', config)
    for encoding in ('bgr8', 'rgb8'):
        colour = np.ascontiguousarray(np.dstack([gray, gray, gray]))
        det = detect_image(colour, encoding, config)
        np.testing.assert_allclose(det.uv_px, mono.uv_px, atol=1e-9)
    # The channel order matters: markers drawn in channel 0 only are 0.299 as bright as
    # grey under rgb8 (red) and 0.114 as bright under bgr8 (blue: 23 DN, below 25 DN).
    red = np.zeros((H, W, 3), dtype=np.uint8)
    red[..., 0] = render_frame(
        uv, radius, width=W, height=H, rng=rng, noise_sigma=0.0, background=0.0, peak=200.0
    )
    assert len(detect_image(red, 'rgb8', config)) == 4
    assert len(detect_image(red, 'bgr8', config)) == 0


@pytest.mark.parametrize('encoding', ['yuv422', 'mono12', 'bgra8', '8UC1', ''])
def test_unsupported_encodings_are_refused(encoding: str) -> None:
    image = np.zeros((10, 10), dtype=np.uint8)
    with pytest.raises(ObservationError, match=f'unsupported image encoding {encoding!r}'):
        detect_image(image, encoding, DetectorConfig())


def test_arrays_that_do_not_match_their_encoding_are_refused() -> None:
    config = DetectorConfig()
    with pytest.raises(ObservationError, match="image 'mono8': expected uint8 with 1 channel"):
        detect_image(np.zeros((10, 10), dtype=np.uint16), 'mono8', config)
    with pytest.raises(ObservationError, match="image 'bgr8': expected uint8 with 3 channel"):
        detect_image(np.zeros((10, 10), dtype=np.uint8), 'bgr8', config)
    with pytest.raises(ObservationError, match='pass its encoding'):
        detect_markers(np.zeros((10, 10, 3), dtype=np.uint8), config)
    with pytest.raises(ObservationError, match='unsupported image: shape'):
        detect_markers(np.zeros((10, 10), dtype=np.float32), config)
    with pytest.raises(ObservationError, match='image must be a numpy array'):
        detect_markers([[0, 1], [2, 3]], config)  # type: ignore[arg-type]
    with pytest.raises(ObservationError, match=r'mask must be a bool array of shape \(10, 10\)'):
        detect_markers(
            np.zeros((10, 10), dtype=np.uint8), config, mask=np.zeros((10, 11), dtype=bool)
        )
    with pytest.raises(ConfigError, match='config must be a DetectorConfig'):
        detect_markers(np.zeros((10, 10), dtype=np.uint8), {'mode': 'fast'})  # type: ignore[arg-type]


def test_raw_buffers_with_row_padding_and_byte_order() -> None:
    rng = np.random.default_rng(14)
    image = render_frame(
        [[40.3, 30.8]],
        [4.0],
        width=80,
        height=60,
        rng=rng,
        dtype=np.uint16,
        background=2000.0,
        peak=40000.0,
        noise_sigma=300.0,
    )
    padded = np.zeros((60, 80 * 2 + 6), dtype=np.uint8)
    padded[:, :160] = image.astype('>u2').view(np.uint8).reshape(60, 160)
    view = image_from_buffer(
        padded.tobytes(), encoding='mono16', width=80, height=60, step=166, is_bigendian=True
    )
    np.testing.assert_array_equal(view, image)
    det = detect_image(
        padded.tobytes(),
        'mono16',
        DetectorConfig(),
        width=80,
        height=60,
        step=166,
        is_bigendian=True,
    )
    np.testing.assert_allclose(det.uv_px, [[40.3, 30.8]], atol=0.05)
    with pytest.raises(ObservationError, match='9599 bytes, need 9600'):
        image_from_buffer(b'\0' * 9599, encoding='mono16', width=80, height=60)
    with pytest.raises(ObservationError, match='a raw buffer needs width and height'):
        detect_image(b'\0' * 100, 'mono8', DetectorConfig())
    with pytest.raises(ObservationError, match='bad geometry'):
        image_from_buffer(b'\0' * 100, encoding='mono8', width=10, height=10, step=5)


# --------------------------------------------------------------------------- mask


@pytest.mark.parametrize('mode', MODES)
def test_reflection_mask_suppresses_static_reflection_not_moving_marker(mode: str) -> None:
    rng = np.random.default_rng(15)
    config = DetectorConfig(mode=mode)
    reflections = [
        Reflection(uv_px=(320.0, 256.0), radius_px=4.0, peak=230.0),
        Reflection(uv_px=(500.0, 100.0), radius_px=9.0, peak=255.0),
    ]
    empty = [
        render_frame(
            np.zeros((0, 2)),
            np.zeros(0),
            width=W,
            height=H,
            rng=rng,
            noise_sigma=3.0,
            reflections=reflections,
        )
        for _ in range(4)
    ]
    mask = learn_reflection_mask(empty, config)
    assert mask.shape == (H, W) and mask.dtype == np.bool_
    assert mask[256, 320] and mask[100, 500] and not mask[400, 100]
    assert mask.sum() < 1000
    for step in range(8):
        marker = np.array([[60.0 + 70.3 * step, 250.0 + 3.1 * step]])  # crosses the frame
        image = render_frame(
            marker, [4.0], width=W, height=H, rng=rng, noise_sigma=3.0, reflections=reflections
        )
        near_reflection = abs(marker[0, 0] - 320.0) < 15.0
        det = detect_markers(image, config, mask=mask)
        if near_reflection:
            assert len(det) == 0 and det.rejected.masked >= 2  # overlapping: dropped
        else:
            np.testing.assert_allclose(det.uv_px, marker, atol=0.05)
            assert det.rejected.masked == 2
        assert len(detect_markers(image, config)) == (2 if near_reflection else 3)


def test_learn_reflection_mask_errors_and_dilation() -> None:
    config = DetectorConfig(mask_dilation_px=0)
    with pytest.raises(InputError, match='no images given'):
        learn_reflection_mask([], config)
    frames = [np.zeros((20, 20), dtype=np.uint8), np.zeros((20, 21), dtype=np.uint8)]
    with pytest.raises(ObservationError, match=r'frame 1 has shape \(20, 21\)'):
        learn_reflection_mask(frames, config)
    spot = np.full((20, 20), 10, dtype=np.uint8)
    spot[10, 10] = 250
    flicker = spot.copy()
    flicker[5, 5] = 250
    plain = learn_reflection_mask([spot, spot, flicker], config)
    assert plain.sum() == 1 and plain[10, 10]  # 5, 5 lit in 1 of 3 frames only
    grown = learn_reflection_mask([spot] * 3, DetectorConfig(mask_dilation_px=2))
    assert grown.sum() == 17 and grown[8, 10] and not grown[8, 8]  # 5x5 elliptic element


# --------------------------------------------------------------------------- config


def test_config_defaults_and_from_mapping() -> None:
    default = DetectorConfig()
    assert default.mode == 'fast' and default.refine == 'weighted'
    config = DetectorConfig.from_mapping(
        {'mode': 'paper', 'threshold_dn': 50, 'stride': 2, 'saturation_level_dn': -1}
    )
    assert config.mode == 'paper' and config.threshold_dn == 50.0
    assert isinstance(config.threshold_dn, float) and config.saturation_level_dn is None
    assert DetectorConfig.from_mapping({}) == default
    with pytest.raises(ConfigError, match="unknown detector parameter 'treshold_dn'"):
        DetectorConfig.from_mapping({'treshold_dn': 50.0})
    with pytest.raises(TypeError):
        DetectorConfig('paper')  # type: ignore[misc]  # keyword-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        default.stride = 2  # type: ignore[misc]


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'mode': 'slow'}, r"'mode': expected one of \('paper', 'fast', 'tracked'\), got 'slow'"),
        ({'refine': 'subpix'}, r"'refine': expected one of .*, got 'subpix'"),
        ({'merged': 'keep'}, r"'merged': expected one of .*, got 'keep'"),
        ({'threshold_mode': 'otsu'}, r"'threshold_mode': expected one of .*, got 'otsu'"),
        ({'saturation': True}, r"'saturation': expected one of .*, got True"),
        ({'min_area_px': -1.0}, r"'min_area_px': must be >= 0.0, got -1.0"),
        ({'max_area_px': 0.0}, r"'max_area_px': must be > 0.0, got 0.0"),
        ({'min_area_px': 50.0, 'max_area_px': 10.0}, r"'max_area_px': 10.0 is below"),
        ({'min_circularity': 1.5}, r"'min_circularity': must be <= 1.0, got 1.5"),
        ({'max_aspect': 0.9}, r"'max_aspect': must be >= 1.0, got 0.9"),
        ({'stride': 0}, r"'stride': must be >= 1, got 0"),
        ({'stride': 2.0}, r"'stride': expected an integer, got 2.0"),
        ({'stride': True}, r"'stride': expected an integer, got True"),
        ({'blur_kernel_px': 4}, r"'blur_kernel_px': must be odd or 0, got 4"),
        ({'close_kernel_px': 2}, r"'close_kernel_px': must be odd, got 2"),
        ({'blur_sigma_px': 0.0}, r"'blur_sigma_px': must be > 0.0, got 0.0"),
        ({'threshold_dn': float('nan')}, r"'threshold_dn': expected a finite number, got nan"),
        ({'threshold_dn': '60'}, r"'threshold_dn': expected a finite number, got '60'"),
        ({'roi_half_size_px': 3}, r"'roi_half_size_px': must be >= 4, got 3"),
        ({'saturation_level_dn': 0.0}, r"'saturation_level_dn': must be > 0.0, got 0.0"),
        ({'max_foreground_fraction': 1.5}, r"'max_foreground_fraction': must be <= 1.0"),
        ({'mask_min_fraction': 0.0}, r"'mask_min_fraction': must be > 0.0, got 0.0"),
        ({'paper_threshold_floor': 1}, r"'paper_threshold_floor': expected a bool, got 1"),
    ],
)
def test_config_validation_names_parameter_and_value(
    kwargs: dict[str, object], match: str
) -> None:
    with pytest.raises(ConfigError, match=match):
        DetectorConfig(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=match):
        DetectorConfig.from_mapping(kwargs)


def test_reject_counts_add_and_total() -> None:
    a = RejectCounts(too_small=1, merged=2)
    b = RejectCounts(merged=1, overexposed=1)
    assert a + b == RejectCounts(too_small=1, merged=3, overexposed=1)
    assert (a + b).total == 5
    assert (a + b).as_dict()['merged'] == 3
