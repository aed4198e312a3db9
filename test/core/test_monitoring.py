"""Monitoring maths of the visualizer: frustums, object axes, residuals, volume, health."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.monitoring import (
    ERROR,
    OK,
    WARN,
    CameraHealth,
    HealthConfig,
    VolumeCoverage,
    camera_residuals_px,
    expected_markers,
    frustum_segments_w_mm,
    object_segments_w_mm,
    starts_new_run,
    wand_within,
)
from mocap_calib.core.states import State
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import make_rig

WAND = np.array([[300.0, 400.0, 500.0], [300.0, 400.0, 750.03]])


@pytest.fixture(scope='module')
def rig() -> Rig:
    return make_rig('paper4', np.random.default_rng(7))


@dataclass(frozen=True)
class _Marker:
    position_valid: bool
    position_w_mm: np.ndarray
    camera_indices: tuple[int, ...]
    uv_px: np.ndarray
    filled: tuple[bool, ...]


@dataclass(frozen=True)
class _Frame:
    camera_names: tuple[str, ...]
    markers: tuple[_Marker, ...]


def test_frustum_far_corners_project_to_the_image_corners(rig: Rig) -> None:
    for cam in rig.cameras:
        segs = frustum_segments_w_mm(cam, 400.0)
        assert segs.shape == (8, 2, 3)
        np.testing.assert_allclose(segs[:4, 0], np.tile(cam.center_w_mm, (4, 1)))
        far = segs[:4, 1]
        np.testing.assert_allclose(cam.depth_mm(far), 400.0)
        w, h = cam.width_px, cam.height_px
        np.testing.assert_allclose(cam.project(far), [[-0.5, -0.5], [w - 0.5, -0.5],
                                                      [w - 0.5, h - 0.5], [-0.5, h - 0.5]],
                                   atol=1e-6)  # fmt: skip


def test_object_segments_follow_the_axes() -> None:
    segs = object_segments_w_mm(THREE_AXIS_FRAME)
    assert segs.shape == (7, 2, 3)  # x: 2 markers, y: 3, z: 2, each from the origin out
    np.testing.assert_array_equal(segs[0, 0], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(segs[1, 1], THREE_AXIS_FRAME.markers_w_mm[1])


def test_residuals_per_camera_skip_filled_invalid_and_unknown(rig: Rig) -> None:
    cams = tuple(range(len(rig)))
    uv = np.array([cam.project(WAND[:1])[0] for cam in rig.cameras])
    uv[1, 1] += 2.0
    good = _Marker(True, WAND[0], cams, uv, (False, False, True, False))
    invalid = _Marker(False, WAND[1], cams, uv, (False,) * len(rig))
    res = camera_residuals_px(rig, _Frame(rig.names, (good, invalid)))
    assert sorted(res) == [0, 1, 3]  # camera 2's sample is gap-filled
    np.testing.assert_allclose(res[1], [2.0], atol=1e-9)
    renamed = _Frame(('x', *rig.names[1:]), (good,))  # a camera the rig lacks is ignored
    assert sorted(camera_residuals_px(rig, renamed)) == [1, 3]


def test_residuals_equal_each_blob_projected_alone(rig: Rig) -> None:
    """One projection per camera gives each blob's distance as projecting it alone does
    (marker order kept), a point behind a camera skipped."""
    rng = np.random.default_rng(5)
    cams = tuple(range(len(rig)))
    behind = rig.cameras[2].center_w_mm - 500.0 * rig.cameras[2].R_cw[2]  # behind camera 2
    markers = []
    for X in [*rng.uniform([-500, -500, 0], [500, 500, 800], (5, 3)), behind]:
        uv = np.array([cam.project(X[None, :])[0] for cam in rig.cameras])
        uv += rng.normal(0.0, 1.5, uv.shape)
        filled = tuple(bool(f) for f in rng.random(len(rig)) < 0.2)
        markers.append(_Marker(True, X, cams, uv, filled))
    res = camera_residuals_px(rig, _Frame(rig.names, tuple(markers)))
    want: dict[int, list[float]] = {}
    for m in markers:
        for j, c in enumerate(m.camera_indices):
            cam = rig.cameras[c]
            if m.filled[j] or cam.depth_mm(m.position_w_mm[None, :])[0] <= 0:
                continue
            err = float(np.linalg.norm(cam.project(m.position_w_mm[None, :])[0] - m.uv_px[j]))
            want.setdefault(c, []).append(err)
    assert sorted(res) == sorted(want)
    for c, errs in want.items():
        np.testing.assert_allclose(res[c], errs, rtol=1e-12, atol=1e-9)
    assert len(res.get(2, [])) == sum(1 for m in markers[:-1] if not m.filled[2])


def test_health_levels() -> None:
    cfg = HealthConfig(stale_after_s=2.0, max_residual_px=1.0, window_frames=10)
    h = CameraHealth(cfg)
    assert h.status(0.0, 0)[:2] == (WARN, 'no observations yet')
    for i in range(10):
        h.observe(float(i) * 0.01, 2)
    assert h.status(0.2, 2)[0] == OK
    level, text, values = h.status(0.2, 7)
    assert level == WARN and 'too few markers: 2 per frame, expected 7' in text
    assert h.status(5.0, 0)[:2] == (ERROR, 'no observations for 4.9 s')
    h.add_residuals([1.5, 1.5])
    level, text, values = h.status(0.2, 2)
    assert level == WARN and 'high residual: 1.50 px RMS' in text
    assert values['residual_rms_px'] == '1.500'
    h.add_residuals([5.0, 5.0])
    assert h.status(0.2, 2)[0] == ERROR
    h.reset_residuals()
    assert h.status(0.2, 2)[0] == OK
    with pytest.raises(ConfigError, match='window_frames must be in'):
        HealthConfig(window_frames=0)


def test_volume_coverage_counts_visited_cells() -> None:
    vol = VolumeCoverage(100.0)
    assert len(vol) == 0 and vol.centers_w_mm().shape == (0, 3)
    vol.add(np.array([[10.0, 20.0, 30.0], [90.0, 99.0, 1.0], [-1.0, 0.0, 0.0],
                      [np.nan, 0.0, 0.0]]))  # fmt: skip
    assert len(vol) == 2  # the first two share a cell; NaN is ignored
    np.testing.assert_array_equal(vol.centers_w_mm(), [[-50.0, 50.0, 50.0], [50.0, 50.0, 50.0]])
    assert vol.volume_m3 == pytest.approx(2e-3)
    vol.clear()
    assert len(vol) == 0
    capped = VolumeCoverage(1.0, max_cells=3)
    capped.add(np.arange(30.0).reshape(10, 3))
    assert len(capped) == 3
    with pytest.raises(ConfigError, match='volume cell must be > 0 mm'):
        VolumeCoverage(0.0)


def test_new_runs_expected_markers_and_wand_tolerance() -> None:
    assert starts_new_run(State.IDLE, State.CAPTURING_STATIC)
    assert starts_new_run(State.PUBLISHED, State.COLLECTING_WAND)  # a refine run
    assert starts_new_run(State.COLLECTING_WAND, State.CAPTURING_STATIC)  # a new trigger
    assert not starts_new_run(State.CAPTURING_STATIC, State.COLLECTING_WAND)
    assert not starts_new_run(State.OPTIMISING, State.PUBLISHED)
    assert expected_markers(State.CAPTURING_STATIC, THREE_AXIS_FRAME) == 7
    assert expected_markers(State.COLLECTING_WAND, THREE_AXIS_FRAME) == 2
    assert expected_markers(State.IDLE, THREE_AXIS_FRAME) == 0
    assert wand_within(WAND, 250.03, 0.01) and not wand_within(WAND, 250.0, 0.01)
    assert not wand_within(WAND[:1], 250.03, 1.0) and not wand_within(WAND, 0.0, 1e9)
