"""Static stage end to end on simulated captures; static object validation."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import CalibrationError, ConfigError, LabelingError, ObservationError
from mocap_calib.core.observations import Observations
from mocap_calib.core.static.calibrate import calibrate_static
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.lab.simulate import GHOST, SimConfig, simulate_session


def _session(**kw: object):  # type: ignore[no-untyped-def]
    cfg = SimConfig(wand_frames=5, validation_frames=5, **kw)  # type: ignore[arg-type]
    return simulate_session(cfg, np.random.default_rng(11))


def _sizes(session) -> list[tuple[int, int]]:  # type: ignore[no-untyped-def]
    return [(c.width_px, c.height_px) for c in session.rig.cameras]


@pytest.mark.parametrize('preset', ['paper4', 'ring8'])
def test_static_calibration_accuracy(preset: str) -> None:
    s = _session(preset=preset, noise_px=0.15, ghost_rate=0.3, reflections=2)
    res = calibrate_static(s.static.observations, THREE_AXIS_FRAME, _sizes(s))
    assert res.rig.names == s.rig.names
    assert res.errors['static_3d'].mean < 0.3
    assert res.errors['static_reprojection'].mean < 0.3
    for est, true in zip(res.rig.cameras, s.rig.cameras, strict=True):
        # 7 markers of a 0.6 m frame seen from 2.5-4 m: the DLT pose is coarse (that is
        # what the wand stage is for) but it must be in the right place.
        assert np.linalg.norm(est.center_w_mm - true.center_w_mm) < 0.15 * np.linalg.norm(
            true.center_w_mm
        )


def test_given_labels_are_used() -> None:
    s = _session(ghost_rate=0.0)
    obs = s.static.observations
    labelled = obs.with_labels(s.static.truth_marker)
    res = calibrate_static(labelled, THREE_AXIS_FRAME, _sizes(s))
    assert all(lab is None for lab in res.labelings)
    auto = calibrate_static(obs, THREE_AXIS_FRAME, _sizes(s))
    assert np.allclose(res.samples.uv_px, auto.samples.uv_px, atol=1e-9)


def test_moving_frame_is_detected() -> None:
    s = _session(ghost_rate=0.0)
    obs = s.static.observations
    uv = obs.uv_px.copy()
    late = obs.frame >= 15
    uv[late & (obs.cam_idx == 1)] += np.array([2.5, 0.0])
    moved = Observations(obs.camera_names, obs.frame, obs.cam_idx, uv, obs.label)
    with pytest.raises(ObservationError, match=r"camera 'cam1': static-frame marker \d moved"):
        calibrate_static(moved, THREE_AXIS_FRAME, _sizes(s))


def test_camera_that_never_sees_the_frame() -> None:
    s = _session(ghost_rate=0.0)
    obs = s.static.observations
    blind = obs.take(obs.cam_idx != 2)
    with pytest.raises(ObservationError, match="camera 'cam2': no blobs"):
        calibrate_static(blind, THREE_AXIS_FRAME, _sizes(s))
    missing = obs.take(~((obs.cam_idx == 3) & (s.static.truth_marker == 4)))
    with pytest.raises(LabelingError, match="camera 'cam3': saw 6 blobs"):
        calibrate_static(missing, THREE_AXIS_FRAME, _sizes(s))


def test_too_few_labelled_markers() -> None:
    s = _session(ghost_rate=0.0)
    obs = s.static.observations.with_labels(s.static.truth_marker)
    few = obs.take(~((obs.cam_idx == 0) & (obs.label >= 5)))
    with pytest.raises(
        CalibrationError, match="camera 'cam0': saw 5 labelled frame markers, need 6"
    ):
        calibrate_static(few, THREE_AXIS_FRAME, _sizes(s))
    assert GHOST < 0


def test_static_object_validation() -> None:
    pts = THREE_AXIS_FRAME.markers_w_mm
    with pytest.raises(ConfigError, match='needs >= 6 markers'):
        StaticObject('o', pts[:5])
    flat = pts.copy()
    flat[:, 2] = 0
    with pytest.raises(ConfigError, match='coplanar'):
        StaticObject('o', flat)
    with pytest.raises(ConfigError, match='every marker index'):
        StaticObject('o', pts, axes=((0, 1), (2, 3)), axis_names=('x', 'y'))
    with pytest.raises(ConfigError, match='unknown keys'):
        StaticObject.from_mapping({'markers_mm': pts.tolist(), 'colour': 'red'})
