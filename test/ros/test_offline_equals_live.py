"""The live graph (matcher node -> calibrator node) and the offline pipeline agree exactly."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('mocap_calib_msgs.msg')

from mocap_calib_msgs.srv import StartCalibration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from mocap_calib.core.gates import GateConfig  # noqa: E402
from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline, match_wand  # noqa: E402
from mocap_calib.core.static_object import THREE_AXIS_FRAME  # noqa: E402
from mocap_calib.io import messages  # noqa: E402
from mocap_calib.io.bags.session import read_session_bag  # noqa: E402
from mocap_calib.io.yamlfiles import read_calibration  # noqa: E402
from mocap_calib.ros import conversions as conv  # noqa: E402
from mocap_calib.ros.calibrator_node import CalibratorNode  # noqa: E402
from mocap_calib.ros.matcher_node import MatcherNode  # noqa: E402

BAG = Path(__file__).resolve().parents[2] / 'bags' / 'paper4_session'
WAND_FRAMES = 400
PERIOD_NS = 8_333_333


def _frames(obs: Any, names: tuple[str, ...], first_index: int) -> list[list[Any]]:
    out = []
    for f in np.unique(obs.frame):
        msgs_f = []
        for ci, name in enumerate(names):
            rows = (obs.frame == f) & (obs.cam_idx == ci)
            idx = first_index + int(f)
            fo = messages.FrameObservation(
                name,
                idx,
                idx * PERIOD_NS,
                obs.uv_px[rows],
                np.full(int(rows.sum()), np.nan),
                1280,
                1024,
            )
            msgs_f.append(conv.markers_msg(fo))
        out.append(msgs_f)
    return out


def test_offline_equals_live(ros_context: Any, tmp_path: Path, spin_until: Any) -> None:
    takes = read_session_bag(BAG)
    static = takes['static']
    wand = takes['wand'].take(takes['wand'].frame < WAND_FRAMES)
    names = static.camera_names
    sizes = [(1280, 1024)] * len(names)
    config = PipelineConfig(method='lm', gates=GateConfig(max_wand_max_mm=50.0))
    offline = calibrate_offline(static, wand, THREE_AXIS_FRAME, sizes, config)
    assert offline.published
    assert offline.wand is not None
    # the frames the first matching finds valid: what the matcher node delivers and the
    # calibrator collects (both then match, refine and re-match their blobs)
    first = match_wand(offline.static.rig, wand, config.matcher, take='wand')
    n_valid = int(first.valid.sum())

    calib = CalibratorNode(
        context=ros_context,
        parameter_overrides=[
            Parameter('output_dir', value=str(tmp_path)),
            Parameter('cameras', value=list(names)),
            Parameter('static_frames', value=int(np.unique(static.frame).size)),
            Parameter('wand_frames_target', value=n_valid),
            Parameter('method', value='lm'),
            Parameter('gates.max_wand_max_mm', value=50.0),
        ],
    )
    # Groups are released complete, never by the timeout: on a loaded machine a camera's
    # message may arrive later than the live default of 50 ms.
    matcher = MatcherNode(
        context=ros_context,
        parameter_overrides=[
            Parameter('cameras', value=list(names)),
            Parameter('sync.timeout_ns', value=10_000_000_000),
            # the gates of the offline first matching: scaled to the wand, no length gate
            Parameter('wand_length_mm', value=THREE_AXIS_FRAME.wand_length_mm),
            Parameter('length_gate', value=False),
        ],
    )
    peer = rclpy.create_node('peer', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (calib, matcher, peer):
        ex.add_node(n)
    try:
        pubs = [
            peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', 100)
            for c in names
        ]
        matched: list[Any] = []
        peer.create_subscription(msgs.MatchedFrame, '/mocap/matched', matched.append, 1000)
        assert spin_until(ex, lambda: all(p.get_subscription_count() >= 2 for p in pubs), 10.0)
        assert calib._on_calibrate(
            StartCalibration.Request(mode='full'), StartCalibration.Response()
        ).success
        for frame in _frames(static, names, 0):
            for pub, m in zip(pubs, frame, strict=True):
                pub.publish(m)
        assert spin_until(ex, lambda: calib.session.state.name == 'COLLECTING_WAND', 20.0), (
            calib.session.message
        )
        assert spin_until(ex, lambda: not matcher.waiting_for_rig, 10.0)
        base = 10_000
        for k, frame in enumerate(_frames(wand, names, base)):
            for pub, m in zip(pubs, frame, strict=True):
                pub.publish(m)
            assert spin_until(ex, lambda k=k: len(matched) >= k + 1, 10.0)  # lock-step
        assert spin_until(ex, lambda: calib.session.state.name in ('PUBLISHED', 'FAILED'), 60.0)
        assert calib.session.state.name == 'PUBLISHED', calib.session.message
    finally:
        ex.shutdown()
        for n in (calib, matcher, peer):
            n.destroy_node()
    live = read_calibration(tmp_path / 'calibration.yaml')
    for a, b in zip(offline.rig.cameras, live.cameras, strict=True):
        assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist)
        assert np.array_equal(a.R_cw, b.R_cw) and np.array_equal(a.t_cw_mm, b.t_cw_mm)
