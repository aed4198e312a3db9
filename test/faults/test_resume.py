"""Resume mid-take: a calibrator restarted with ``resume:=true`` gives the graph what it
needs to go on (the static rig on ``/mocap/rig``), in a fresh output directory too.

The full kill -9 of a real process over DDS is ``test/ros/test_crash_resume.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mocap_calib.lab.simulate import SimSession, truth_wand_samples


@pytest.fixture
def ros(ros_context: Any) -> Any:
    pytest.importorskip('mocap_calib_msgs.msg')
    return ros_context


@pytest.mark.usefixtures('no_node_reports')  # reads no report (conftest)
def test_resume_during_wanding_republishes_the_static_rig_and_finishes(
    ros: Any,
    sim: SimSession,
    tmp_path: Path,
    spin_until: Any,
    matched_msg: Any,
    small_calibrator: Any,
) -> None:
    import rclpy
    from mocap_calib_msgs.msg import RigCalibration
    from mocap_calib_msgs.srv import StartCalibration
    from rclpy.executors import SingleThreadedExecutor

    from mocap_calib.io import messages
    from mocap_calib.ros import conversions as conv
    from mocap_calib.ros.calibrator_node import LATCHED

    first = small_calibrator(ros, tmp_path)  # a fresh directory: no previous calibration
    assert first._on_calibrate(StartCalibration.Request(mode='full'), StartCalibration.Response())
    obs = sim.static.observations
    for f in range(10):
        for ci, c in enumerate(sim.rig.names):
            rows = (obs.frame == f) & (obs.cam_idx == ci)
            uv = obs.uv_px[rows]
            first._on_markers(conv.markers_msg(messages.FrameObservation(
                c, f, f, uv, np.full(len(uv), np.nan), 1280, 1024)))  # fmt: skip
    first._on_work()
    static_rig = first.session.static_result.rig
    w = truth_wand_samples(sim.wand)
    frames = np.flatnonzero(w.valid)[:320]
    for i in frames[:120]:
        first._on_matched(matched_msg(int(i), w.uv_px[i], w.mask[i], sim.wand.points_w_mm[i]))
    assert first.session.state.name == 'COLLECTING_WAND'
    first.destroy_node()  # as killed: the session file is all that is left

    node = small_calibrator(ros, tmp_path, {'resume': True})
    peer = rclpy.create_node('peer', context=ros)
    ex = SingleThreadedExecutor(context=ros)
    ex.add_node(node)
    ex.add_node(peer)
    rigs: list[Any] = []
    peer.create_subscription(RigCalibration, '/mocap/rig', rigs.append, LATCHED)
    try:
        assert node.session.state.name == 'COLLECTING_WAND'
        assert node.session.snapshot().wand_frames == 120
        assert spin_until(ex, lambda: bool(rigs), 10.0), 'no rig on /mocap/rig after resume'
        assert not rigs[-1].gates_passed and rigs[-1].message.endswith('resumed')
        got = messages.rig_from_msg(rigs[-1])
        for a, b in zip(got.cameras, static_rig.cameras, strict=True):
            np.testing.assert_allclose(a.K, b.K)
            np.testing.assert_allclose(a.t_cw_mm, b.t_cw_mm)
        for i in frames[120:]:
            node._on_matched(matched_msg(int(i), w.uv_px[i], w.mask[i], sim.wand.points_w_mm[i]))
        node._on_work()
        assert node.session.state.name == 'PUBLISHED', node.session.message
        assert (tmp_path / 'calibration.yaml').is_file()
        assert (tmp_path / 'current' / 'session.log').is_file()  # kept with the calibration
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.destroy_node()
