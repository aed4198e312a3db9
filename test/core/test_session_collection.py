"""How the calibrator session's wand collection ends: at the target, or ended early."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.pipeline import PipelineConfig
from mocap_calib.core.session import CalibrationSession, SessionConfig, State
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, make_rig, simulate_session

UV = np.full((2, 2, 2), 100.0)
SEEN = np.ones((2, 2), dtype=bool)


def _collecting(target: int = 20) -> CalibrationSession:
    gates = GateConfig(min_samples_per_camera=30, min_coverage=0.5)
    session = CalibrationSession(
        ('cam0', 'cam1'), ((1280, 1024),) * 2, THREE_AXIS_FRAME,
        SessionConfig(wand_frames_target=target, pipeline=PipelineConfig(gates=gates)),
    )  # fmt: skip
    session.start('full')
    session.state = State.COLLECTING_WAND  # as after the static stage
    # the paper's first two cameras: the collection triangulates each frame with it
    session.initial_rig = Rig(make_rig('paper4', np.random.default_rng(0)).cameras[:2])
    return session


def test_exactly_the_target_is_kept() -> None:
    """Frames that arrive between the target and the optimisation are not kept: how many
    that is depends on when the node's work timer runs, and the result must not."""
    session = _collecting(20)
    kept = [f for f in range(30) if session.add_wand(f, UV, SEEN, None)]
    assert kept == list(range(20)) and session.wand_ready


def test_an_ended_collection_names_what_was_short() -> None:
    session = _collecting(1000)
    for f in range(15):
        session.add_wand(f, UV, SEEN, None)
    assert not session.wand_ready
    assert session.end_collection('the recorded wand take ended')
    assert not session.end_collection('again')  # once
    assert session.wand_ready and not session.add_wand(99, UV, SEEN, None)
    assert session.message == 'the recorded wand take ended: 15 of 1000 wand frames collected'
    short = session.collection_shortfall()
    assert short[0] == '15 wand frames < 20'
    assert "camera 'cam0': 30 wand samples < 30" not in short  # 2 x 15 samples = 30: enough
    assert not any('coverage' in s for s in short)  # the gates judge it, after optimising
    with pytest.raises(CalibrationError, match=r'ended with 15 of 1000 wand frames, too few to '
                       r'optimise: 15 wand frames < 20$'):  # fmt: skip
        session.optimise()
    assert session.state == State.FAILED


def test_an_ended_collection_optimises_what_it_has() -> None:
    s = simulate_session(SimConfig(wand_frames=200, validation_frames=5, static_frames=10),
                         np.random.default_rng(3))  # fmt: skip
    from mocap_calib.lab.simulate import truth_wand_samples

    names = s.rig.names
    session = CalibrationSession(
        names, tuple((c.width_px, c.height_px) for c in s.rig.cameras), THREE_AXIS_FRAME,
        SessionConfig(wand_frames_target=1000, pipeline=PipelineConfig(
            method='lm', gates=GateConfig(min_coverage=0.05, min_samples_per_camera=50))),
    )  # fmt: skip
    session.start('full')
    obs = s.static.observations
    for f in range(10):
        for c in range(len(names)):
            rows = (obs.frame == f) & (obs.cam_idx == c)
            session.add_static(c, f, obs.uv_px[rows])
    session.finish_static()
    w = truth_wand_samples(s.wand)
    for i in np.flatnonzero(w.valid):
        session.add_wand(int(i), w.uv_px[i], w.mask[i], None)
    assert not session.wand_ready and session.end_collection('collect_timeout_s (60 s) passed')
    assert session.collection_shortfall() == []
    result, gates = session.optimise()
    assert gates.passed and session.state == State.VALIDATED


def test_the_frames_x_axis_lying_in_view_is_not_collected_as_a_wand() -> None:
    """The frame's X axis markers are 250.02 mm apart, the wand's length: a matcher whose
    wand left the view pairs them as a wand that passes every length gate. The session
    does not collect such a frame (both markers at frame markers, where the static frame
    defined the world); a waved wand's frame is collected, a frame whose one end passes
    a frame marker too."""
    s = simulate_session(SimConfig(wand_frames=30, validation_frames=5, static_frames=10),
                         np.random.default_rng(4))  # fmt: skip
    names = s.rig.names
    session = CalibrationSession(
        names, tuple((c.width_px, c.height_px) for c in s.rig.cameras), THREE_AXIS_FRAME,
        SessionConfig(wand_frames_target=100),
    )  # fmt: skip
    session.start('full')
    session.state = State.COLLECTING_WAND
    session.initial_rig = s.rig
    c = len(names)

    def frame_of(points_w_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        uv = np.stack([cam.project(points_w_mm) for cam in s.rig.cameras], axis=1)
        return uv, np.ones((2, c), dtype=bool)

    x_axis = THREE_AXIS_FRAME.markers_w_mm[[0, 1]]
    assert abs(np.linalg.norm(x_axis[1] - x_axis[0]) - 250.03) < 0.1
    assert not session.add_wand(0, *frame_of(x_axis), 250.0)
    assert session.frame_pairs_refused == 1 and not session.wand_samples().frame.size
    wand = s.wand.points_w_mm[3]
    assert session.add_wand(1, *frame_of(wand), 250.0)
    one_end = np.stack([x_axis[0], x_axis[0] + (wand[1] - wand[0])])
    assert session.add_wand(2, *frame_of(one_end), 250.0)
    assert session.frame_pairs_refused == 1 and session.wand_samples().frame.tolist() == [1, 2]
