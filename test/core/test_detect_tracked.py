"""The compiled measurement against the numpy one, and the tracked-ROI mode.

The compiled kernel (``detection/kernels.py``) must give what the numpy stage gives (the
numpy stage is the reference); tracked mode must give what a full fast scan gives, frame
after frame, and fall back to a full scan when a blob is lost, appears or jumps.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from mocap_calib.core.detection import measure
from mocap_calib.core.detection.config import DetectorConfig
from mocap_calib.core.detection.detector import detect_markers
from mocap_calib.core.detection.kernels import strided_boxes
from mocap_calib.core.detection.results import Detections
from mocap_calib.core.detection.tracked import SCAN_CAUSES, TrackState, track_markers
from mocap_calib.core.errors import ConfigError
from mocap_calib.lab.render import Reflection, render_frame

W, H = 480, 360


@pytest.fixture
def numpy_measure() -> Iterator[None]:
    """Run the test body with the numpy measurement."""
    measure.COMPILED = False
    try:
        yield
    finally:
        measure.COMPILED = True


def _frame(
    rng: np.random.Generator,
    uv: npt.ArrayLike,
    radius: npt.ArrayLike,
    peak: npt.ArrayLike = 180.0,
    **kwargs: object,
) -> npt.NDArray[np.uint8]:
    return render_frame(
        uv, radius, width=W, height=H, rng=rng, noise_sigma=3.0, peak=peak, **kwargs
    )  # type: ignore[arg-type]


def _both(
    image: npt.NDArray[np.uint8], config: DetectorConfig, mask: npt.NDArray[np.bool_] | None
) -> tuple[Detections, Detections]:
    compiled = detect_markers(image, config, mask=mask)
    measure.COMPILED = False
    try:
        reference = detect_markers(image, config, mask=mask)
    finally:
        measure.COMPILED = True
    return compiled, reference


@pytest.mark.parametrize(
    'config',
    [
        DetectorConfig(),
        DetectorConfig(mode='paper'),
        DetectorConfig(saturation='reject', merged='flag'),
        DetectorConfig(min_circularity=0.95, max_area_px=60.0),
    ],
    ids=['fast', 'paper', 'reject-saturated', 'tight-filters'],
)
def test_compiled_measurement_equals_numpy(config: DetectorConfig) -> None:
    """Close pairs, touching pairs, saturated, border, masked and faint blobs alike."""
    rng = np.random.default_rng(4)
    mask = np.zeros((H, W), dtype=bool)
    mask[100:112, 300:340] = True
    for index in range(12):
        uv = [
            [60.0 + 3.3 * index, 70.0],  # a close but separate pair
            [75.5 + 3.3 * index, 71.0],
            [200.0, 200.0 + 0.7 * index],  # touching pair
            [208.5, 201.0],
            [320.0 + 0.4 * index, 114.0],  # against the mask
            [2.0 + 0.5 * index, 300.0],  # at the border
            [400.0, 60.0 + index],  # faint
            [420.0, 300.0],  # saturated
        ]
        peak = [180.0, 160.0, 170.0, 170.0, 200.0, 190.0, 28.0, 400.0]
        radius = [4.0, 3.5, 5.0, 5.0, 4.0, 5.0, 4.0, 6.0]
        image8 = _frame(rng, uv, radius, peak, saturate=True)
        # mono8 (ring medians counted) and mono16 (selected)
        for image, m in itertools.product((image8, image8.astype(np.uint16) * 257), (None, mask)):
            compiled, reference = _both(image, config, m)
            assert compiled.rejected == reference.rejected
            np.testing.assert_allclose(compiled.uv_px, reference.uv_px, atol=1e-5)
            np.testing.assert_allclose(compiled.size_px, reference.size_px, atol=1e-6)
            np.testing.assert_allclose(compiled.intensity, reference.intensity, atol=1e-4)
            np.testing.assert_array_equal(compiled.saturated, reference.saturated)
            np.testing.assert_array_equal(compiled.merged, reference.merged)
            assert compiled.threshold_dn == reference.threshold_dn


@pytest.mark.parametrize('seed', range(6))
def test_compiled_components_equal_opencvs(seed: int) -> None:
    """kernels.strided_boxes gives cv2's 8-connected components of the strided binary."""
    rng = np.random.default_rng(seed)
    height, width = int(rng.integers(5, 90)), int(rng.integers(5, 90))
    step = int(rng.integers(1, 5))
    image = (rng.random((height, width)) < rng.uniform(0.05, 0.6)).astype(np.uint8) * 200
    image[rng.integers(0, height), :] = 200  # a full row, rings and diagonals by chance
    small = np.ascontiguousarray(image[::step, ::step] > 100).astype(np.uint8)
    _, _, stats, _ = cv2.connectedComponentsWithStats(small, connectivity=8, ltype=cv2.CV_32S)
    expected = {(x, y, x + w - 1, y + h - 1) for x, y, w, h in stats[1:, :4].tolist()}
    n_fg, boxes = strided_boxes(image, step, 100.0, 1e9)
    assert n_fg == int(small.sum())
    assert sorted(map(tuple, boxes.tolist())) == sorted(expected)
    stopped, none = strided_boxes(image, step, 100.0, n_fg - 1)
    assert stopped > n_fg - 1 and none.shape == (0, 4)


def _moving(
    frames: int, seed: int, *, hide: tuple[int, int] | None = None, enter: int | None = None
) -> Iterator[tuple[npt.NDArray[np.uint8], npt.NDArray[np.float64]]]:
    """Frames of 4 markers moving 0.5-2.5 px / frame (marker 0 hidden in ``hide``;
    marker 4 shown from frame ``enter``); yields (image, true centres shown)."""
    rng = np.random.default_rng(seed)
    start = np.array([[80.0, 80.0], [300.0, 90.0], [120.0, 260.0], [350.0, 250.0], [240, 180]])
    velocity = np.array([[2.0, 0.5], [-1.0, 1.5], [1.5, -1.0], [-0.5, -2.0], [0.0, 1.0]])
    radius = np.array([4.0, 5.0, 6.0, 3.5, 4.5])
    for f in range(frames):
        shown = np.ones(5, dtype=bool)
        shown[4] = enter is not None and f >= enter
        if hide is not None and hide[0] <= f < hide[1]:
            shown[0] = False
        uv = start + f * velocity + 0.02 * f * f * velocity[::-1]
        yield _frame(rng, uv[shown], radius[shown]), uv[shown]


@pytest.mark.parametrize('compiled', [True, False], ids=['compiled', 'numpy'])
def test_tracked_equals_a_full_scan_and_scans_on_loss_and_appearance(
    compiled: bool, numpy_measure: None
) -> None:
    measure.COMPILED = compiled
    config = DetectorConfig(mode='tracked')
    state: TrackState | None = None
    scanned = []
    causes = []
    for f, (image, truth) in enumerate(_moving(40, 1, hide=(12, 15), enter=25)):
        det, state = track_markers(image, config, state)
        scanned.append(state.scanned)
        causes.append(state.scan_cause)
        full = detect_markers(image, DetectorConfig())
        assert len(det) == len(full) == len(truth), f
        np.testing.assert_allclose(det.uv_px, full.uv_px, atol=0.03)
        err = np.hypot(*(det.uv_px[:, None, :] - truth[None, :, :]).transpose(2, 0, 1))
        assert err.min(axis=0).max() < 0.08, f
    # the first frame, marker 0 lost (12) and back (15), a new marker (25): full scans;
    # every other frame tracked (a blob first seen is looked for within its radius)
    assert [f for f, s in enumerate(scanned) if s] == [0, 12, 15, 25]
    # and why, the compiled step and the numpy path alike
    assert [causes[f] for f in (0, 12, 15, 25)] == ['first', 'lost', 'new blob', 'new blob']
    assert set(causes) <= {'', *SCAN_CAUSES}


def test_tracked_scans_on_a_jump_a_new_config_mask_or_size_and_periodically() -> None:
    config = DetectorConfig(mode='tracked', track_rescan_frames=5)
    frames = list(_moving(12, 2))
    state = None
    causes = []
    for image, _ in frames:
        _, state = track_markers(image, config, state)
        causes.append(state.scan_cause)
    assert [f for f, s in enumerate(causes) if s] == [0, 5, 10]  # every 5th frame
    assert [causes[f] for f in (0, 5, 10)] == ['first', 'rescan', 'rescan']
    assert state is not None
    # a blob far from its prediction (the frames out of order) is a full scan: it shows
    # on the grid outside the ROIs before its ROI is measured
    det, jumped = track_markers(frames[3][0], config, state)
    assert jumped.scan_cause == 'new blob' and len(det) == 4
    # another config, a mask, another image size: full scans
    state = None
    for image, _ in frames[:3]:
        _, state = track_markers(image, config, state)
    assert state is not None and not state.scanned
    nxt = frames[3][0]
    assert not track_markers(nxt, config, state)[1].scanned
    assert track_markers(nxt, DetectorConfig(mode='tracked'), state)[1].scan_cause == 'changed'
    masked = track_markers(nxt, config, state, mask=np.zeros((H, W), dtype=bool))[1]
    assert masked.scan_cause == 'changed'
    cut = np.ascontiguousarray(nxt[:300, :400])
    assert track_markers(cut, config, state)[1].scan_cause == 'changed'


def test_tracked_mask_empty_frames_and_bad_config() -> None:
    rng = np.random.default_rng(3)
    config = DetectorConfig(mode='tracked')
    reflections = [Reflection(uv_px=(200.0, 150.0), radius_px=5.0, peak=230.0)]
    mask = np.zeros((H, W), dtype=bool)
    mask[140:161, 190:211] = True
    state = None
    for f in range(6):
        image = _frame(rng, [[60.0 + 2.0 * f, 60.0]], [4.0], reflections=reflections)
        det, state = track_markers(image, config, state, mask=mask)
        assert len(det) == 1  # the masked reflection never triggers a scan
        assert state.scanned == (f == 0)
    empty = _frame(rng, np.zeros((0, 2)), np.zeros(0))
    det, state = track_markers(empty, config, state)
    assert len(det) == 0 and state.scanned
    det, state = track_markers(empty, config, state)
    assert len(det) == 0 and not state.scanned  # nothing tracked, nothing new
    with pytest.raises(ConfigError, match='DetectorConfig'):
        track_markers(empty, {'mode': 'tracked'}, None)  # type: ignore[arg-type]


def test_compiled_scan_pairing_equals_numpy() -> None:
    """The state after a full scan: the compiled pairing gives the numpy one, bit for bit,
    with blobs new, paired, out of reach and two found near one prediction."""
    from mocap_calib.core.detection.kernels import scan_track
    from mocap_calib.core.detection.tracked import _read_only, _scan_track

    rng = np.random.default_rng(7)
    for trial in range(50):
        k = int(rng.integers(0, 8))
        last = np.empty((k, 6))
        last[:, 0:2] = rng.uniform(0.0, 60.0, (k, 2))
        last[:, 2:4] = rng.normal(0.0, 2.0, (k, 2)) * (trial % 2)
        last[:, 5] = rng.choice([1.5, 3.0], k)
        last[:, 4] = rng.uniform(2.0, 8.0, k) + 2.0 + last[:, 5]
        n = int(rng.integers(0, 9))
        near = last[rng.integers(0, k, n), 0:2] + rng.normal(0.0, 3.0, (n, 2)) if k else None
        uv = near if near is not None else rng.uniform(0.0, 60.0, (n, 2))
        size = rng.uniform(2.0, 14.0, n)
        last.setflags(write=False)
        compiled = scan_track(_read_only(uv), _read_only(size), last, 2.0, 1.5)
        reference = _scan_track(uv, size, last, 1.5)
        np.testing.assert_array_equal(compiled, reference)
        paired = compiled[:, 2:4].any(axis=1)
        assert np.all(compiled[~paired, 5] >= 1.5)


@pytest.mark.parametrize('compiled', [True, False], ids=['compiled', 'numpy'])
def test_tracked_scans_when_two_blobs_are_about_to_touch(
    compiled: bool, numpy_measure: None
) -> None:
    """Two markers closing 3 px a frame: tracked until their predicted half-maximum discs
    come within 2 px, then a full scan whose cause says so."""
    measure.COMPILED = compiled
    rng = np.random.default_rng(5)
    config = DetectorConfig(mode='tracked')
    state: TrackState | None = None
    causes = []
    for f in range(12):
        uv = [[100.0 + 1.5 * f, 100.0], [140.0 - 1.5 * f, 101.0]]
        det, state = track_markers(_frame(rng, uv, [4.0, 4.0]), config, state)
        causes.append(state.scan_cause)
        assert len(det) == (2 if f < 11 else 0), f  # touching at 11: rejected as merged
    assert causes == ['first', *[''] * 10, 'touching']
