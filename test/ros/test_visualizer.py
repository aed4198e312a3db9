"""Visualizer node in-process (its maths: test/core/test_monitoring.py)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('mocap_calib_msgs.msg')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.core.monitoring import OK, WARN, camera_residuals_px  # noqa: E402
from mocap_calib.core.session import State  # noqa: E402
from mocap_calib.io import messages  # noqa: E402
from mocap_calib.lab.simulate import make_rig  # noqa: E402
from mocap_calib.ros import conversions as conv  # noqa: E402
from mocap_calib.ros.visualizer_node import VisualizerNode  # noqa: E402

LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
WAND = np.array([[300.0, 400.0, 500.0], [300.0, 400.0, 750.03]])


@pytest.fixture(scope='module')
def rig() -> Rig:
    return make_rig('paper4', np.random.default_rng(7))


def _matched_msg(rig: Rig, points: np.ndarray, offset_px: dict[int, float]) -> Any:
    m = msgs.MatchedFrame()
    m.camera_names = list(rig.names)
    for k, X in enumerate(points):
        mk = msgs.MatchedMarker()
        mk.track_id = k
        uv = np.array([cam.project(X[None, :])[0] for cam in rig.cameras])
        for c, d in offset_px.items():
            uv[c, 0] += d
        mk.camera_indices = list(range(len(rig)))
        mk.u_px = [float(x) for x in uv[:, 0]]
        mk.v_px = [float(y) for y in uv[:, 1]]
        mk.filled = [False] * len(rig)
        mk.position_mm.x, mk.position_mm.y, mk.position_mm.z = (float(v) for v in X)
        mk.position_valid = True
        m.markers.append(mk)
    m.wand_valid = True
    return m


def test_residuals_are_zero_for_consistent_blobs_and_show_an_offset(rig: Rig) -> None:
    frame = messages.matched_frame_from_msg(_matched_msg(rig, WAND, {2: 3.0}))
    res = camera_residuals_px(rig, frame)
    assert sorted(res) == [0, 1, 2, 3]
    assert max(max(res[c]) for c in (0, 1, 3)) < 1e-9
    np.testing.assert_allclose(res[2], [3.0, 3.0], atol=1e-9)


def test_node_publishes_markers_and_diagnostics(ros_context: Any, spin_until: Any,
                                                rig: Rig) -> None:  # fmt: skip
    node = VisualizerNode(context=ros_context, parameter_overrides=[
        Parameter('marker_rate_hz', value=20.0), Parameter('diagnostics_rate_hz', value=10.0),
        Parameter('max_residual_px', value=1.0)])  # fmt: skip
    peer = rclpy.create_node('viz_peer', context=ros_context)
    got: dict[str, list[Any]] = {'viz': [], 'diag': []}
    peer.create_subscription(MarkerArray, '/mocap/markers_viz', got['viz'].append, 10)
    peer.create_subscription(DiagnosticArray, '/diagnostics', got['diag'].append, 10)
    rig_pub = peer.create_publisher(msgs.RigCalibration, '/mocap/rig', LATCHED)
    status_pub = peer.create_publisher(msgs.CalibrationStatus, '/mocap/calibration/status', 10)
    matched_pub = peer.create_publisher(msgs.MatchedFrame, '/mocap/matched', 100)
    marker_pubs = {c: peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', 100)
                   for c in rig.names[:3]}  # cam3 stays silent  # fmt: skip
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        rig_pub.publish(conv.rig_msg(rig, stamp_ns=1, world_frame='mocap_world',
                                     calibration_id='t', method='airls', gates_passed=True,
                                     message=''))  # fmt: skip
        assert spin_until(executor, lambda: node.rig is not None, 10.0)
        status = msgs.CalibrationStatus()
        status.state = int(State.COLLECTING_WAND)
        matched = _matched_msg(rig, WAND, {1: 2.0})

        next_feed = [0.0]

        def feed() -> bool:
            # a 20 Hz camera rig: publish, then let the executor take everything in
            if time.monotonic() >= next_feed[0]:
                next_feed[0] = time.monotonic() + 0.05
                status_pub.publish(status)
                matched_pub.publish(matched)
                for cam, pub in marker_pubs.items():
                    pub.publish(conv.markers_msg(messages.FrameObservation(
                        cam, 0, 1, np.array([[1.0, 3.0], [2.0, 4.0]]), np.full(2, np.nan),
                        1280, 1024,
                    )))  # fmt: skip
            last = got['diag'][-1] if got['diag'] else None
            levels = {s.hardware_id: s for s in last.status} if last else {}
            return (node.state == State.COLLECTING_WAND and bool(got['viz'])
                    and levels.get('cam1') is not None and levels['cam1'].level == bytes([WARN])
                    and levels['cam0'].level == bytes([OK]))  # fmt: skip

        assert spin_until(executor, feed, 15.0), (
            [(s.hardware_id, s.level, s.message) for s in got['diag'][-1].status]
            if got['diag']
            else 'no diagnostics'
        )
        diag = {s.hardware_id: s for s in got['diag'][-1].status}
        assert sorted(diag) == list(rig.names)
        assert 'high residual: 2.00 px RMS' in diag['cam1'].message
        assert diag['cam3'].level == bytes([WARN])
        assert diag['cam3'].message == 'no observations yet'
        assert diag['cam0'].name == 'mocap_calib: cam0'
        assert spin_until(executor, lambda: any(
            {m.ns for m in a.markers} >= {'frustums', 'camera_names', 'frame', 'wand', 'volume'}
            for a in got['viz']), 5.0)  # fmt: skip
        # (the matched frames come on the intake's thread, the status on the executor's: the
        # first frames may come before the node knows the wand is collected)
        arr = next(a for a in got['viz'] if {m.ns for m in a.markers} >= {'wand', 'volume'})
        frustums = [m for m in arr.markers if m.ns == 'frustums']
        assert len(frustums) == 4 and all(len(m.points) == 16 for m in frustums)
        assert frustums[0].header.frame_id == 'mocap_world'
        # config/mocap_calib.rviz shows exactly this: the topic, every namespace, the frame
        rviz_file = Path(__file__).resolve().parents[2] / 'config' / 'mocap_calib.rviz'
        rviz = yaml.safe_load(rviz_file.read_text())['Visualization Manager']
        shown = next(d for d in rviz['Displays'] if d['Class'].endswith('/MarkerArray'))
        assert shown['Topic']['Value'] == '/mocap/markers_viz'
        assert {m.ns for m in arr.markers} <= {n for n, on in shown['Namespaces'].items() if on}
        assert rviz['Global Options']['Fixed Frame'] == frustums[0].header.frame_id
        c0 = rig.cameras[0].center_w_mm / 1000.0
        p0 = frustums[0].points[0]
        np.testing.assert_allclose([p0.x, p0.y, p0.z], c0, atol=1e-12)  # metres
        wand = next(m for m in arr.markers if m.ns == 'wand' and m.type == m.LINE_LIST)
        assert wand.color.g > 0.5  # 250.03 mm: within the tolerance, green
        # The covered volume: the wand's two cells (100 mm cubes), in metres.
        volume = next(m for m in arr.markers if m.ns == 'volume')
        assert volume.type == volume.CUBE_LIST and volume.scale.x == pytest.approx(0.1)
        centres = sorted((round(q.x, 9), round(q.y, 9), round(q.z, 9)) for q in volume.points)
        assert centres == [(0.35, 0.45, 0.55), (0.35, 0.45, 0.75)]
        assert 0.0 < volume.color.a < 1.0
        # No more matched frames: the wand is no longer drawn, the volume stays.
        got['viz'].clear()
        assert spin_until(executor, lambda: len(got['viz']) >= 2 and not any(
            m.ns == 'wand' for m in got['viz'][-1].markers), 5.0)  # fmt: skip
        assert any(m.ns == 'volume' for m in got['viz'][-1].markers)
        # Published, the volume stays; a new calibration starts: its own covered volume.
        status.state = int(State.PUBLISHED)
        status_pub.publish(status)
        assert spin_until(executor, lambda: node.state == State.PUBLISHED, 5.0)
        assert len(node.volume) == 2
        status.state = int(State.CAPTURING_STATIC)
        status_pub.publish(status)
        assert spin_until(executor, lambda: len(node.volume) == 0, 5.0)
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


@pytest.mark.parametrize(('unit', 'unit_mm'), [('mm', 1.0), ('cm', 10.0), ('m', 1000.0)])
def test_wand_tolerance_is_mm_in_the_rigs_unit(
    ros_context: Any, unit: str, unit_mm: float
) -> None:
    """``wand_length_tol_mm`` is millimetres whatever the rig's unit: in a capture in m, 5
    read as the rig's unit was 5 m, and every wand was drawn green (#15); the markers of
    a rig in m were drawn 1000 times too small."""
    from mocap_calib.core.monitoring import wand_within

    node = VisualizerNode(context=ros_context, parameter_overrides=[
        Parameter('unit', value=unit), Parameter('wand_length_tol_mm', value=5.0)])  # fmt: skip
    try:
        assert node.unit == unit and node.wand_tol == pytest.approx(5.0 / unit_mm)
        assert node.wand_length == pytest.approx(250.03)  # the frame's, its own unit
        length = 250.03 / unit_mm  # a frame defined in the capture's unit
        node.wand_length = length
        wand = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, length]])
        off = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 6.0 / unit_mm]])  # 6 mm long
        assert wand_within(wand + off / 2, node.wand_length, node.wand_tol)  # 3 mm
        assert not wand_within(wand + off, node.wand_length, node.wand_tol)
        # the frustum depth and the volume cell are mm too; RViz gets metres
        assert node.depth == pytest.approx(300.0 / unit_mm)
        assert node.volume.cell_mm == pytest.approx(100.0 / unit_mm)
        m = node._marker(None, 'w', 'wand', 0, 'SPHERE_LIST', (1.0, 1.0, 1.0), scale=0.02,
                         points=wand)  # fmt: skip
        assert m.points[1].z == pytest.approx(0.25003)
    finally:
        node.destroy_node()


def test_an_unknown_unit_is_refused(ros_context: Any) -> None:
    from mocap_calib.core.errors import ConfigError

    with pytest.raises(ConfigError, match="parameter unit: 'furlong' is not one of"):
        VisualizerNode(
            context=ros_context, parameter_overrides=[Parameter('unit', value='furlong')]
        )


def test_streams_are_taken_as_bytes_outside_the_executor(ros_context: Any, spin_until: Any,
                                                         rig: Rig) -> None:  # fmt: skip
    """At 4 cameras x 240 Hz the executor's typed callbacks cost more than the node's share
    of two cores: the markers and matched frames go to the intake thread as bytes
    (ros/intake.py), and a refused observation still shows its camera alive."""
    node = VisualizerNode(context=ros_context)
    peer = rclpy.create_node('viz_peer_bytes', context=ros_context)
    pubs = {c: peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', 10)
            for c in rig.names[:2]}  # fmt: skip
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        streams = [s for s in node.subscriptions if s.topic_name.endswith(('/markers', 'matched'))]
        assert sorted(s.topic_name for s in streams) == sorted(
            [f'/mocap/{c}/markers' for c in node.cameras] + ['/mocap/matched']
        )
        assert all(s.raw and not s.callback_group.can_execute(s) for s in streams)
        good = conv.markers_msg(messages.FrameObservation(
            'cam0', 0, 1, np.array([[1.0, 3.0], [2.0, 4.0]]), np.full(2, np.nan), 1280, 1024,
        ))  # fmt: skip
        bad = msgs.MarkerObservations()  # no camera, no image size: refused
        bad.u_px, bad.v_px = [1.0], [2.0, 3.0]

        def sent() -> bool:
            pubs['cam0'].publish(good)
            pubs['cam1'].publish(bad)
            return node.health['cam0'].frames >= 3 and node.health['cam1'].frames >= 3

        assert spin_until(executor, sent, 10.0)
        assert node.health['cam2'].frames == 0
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()
