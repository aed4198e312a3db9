"""Matcher node in-process: a simulated wand take in, matched frames out."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('mocap_calib_msgs.msg')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402

from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.core.matching.config import MatcherConfig  # noqa: E402
from mocap_calib.core.matching.sync import SyncCounters  # noqa: E402
from mocap_calib.io import messages  # noqa: E402
from mocap_calib.io.live_matching import LIVE_COUNTS  # noqa: E402
from mocap_calib.lab.simulate import SimConfig, SimSession, simulate_session  # noqa: E402
from mocap_calib.ros import conversions as conv  # noqa: E402
from mocap_calib.ros.matcher_node import RIG_QOS, MatcherNode  # noqa: E402

CAMS = ['cam0', 'cam1', 'cam2', 'cam3']
PERIOD_NS = 8_333_333  # 120 Hz
T0_NS = 1_700_000_000 * 10**9


@dataclass
class Harness:
    node: MatcherNode
    peer: Any
    ex: Any
    rig_pub: Any
    pubs: dict[str, Any]
    matched: list[Any]
    clock_pub: Any = None  # /clock, made by _set_clock

    def publish_frame(self, take: Any, f: int, stamp_ns: int, cams: list[str] = CAMS) -> None:
        """Every camera's blobs of simulated frame ``f`` (an empty message where none)."""
        obs = take.observations
        for cam in cams:
            c = obs.camera_names.index(cam)
            sel = (obs.frame == f) & (obs.cam_idx == c)
            fo = messages.FrameObservation(
                cam, f, stamp_ns, obs.uv_px[sel], np.full(int(sel.sum()), np.nan), 1280, 1024
            )
            self.pubs[cam].publish(conv.markers_msg(fo))

    def publish_rig(self, rig: Rig, calibration_id: str) -> None:
        self.rig_pub.publish(
            conv.rig_msg(
                rig,
                stamp_ns=T0_NS,
                world_frame='frame',
                calibration_id=calibration_id,
                method='dlt',
                gates_passed=True,
                message='',
            )
        )


@pytest.fixture(scope='module')
def session() -> SimSession:
    return simulate_session(
        SimConfig(wand_frames=60, validation_frames=5), np.random.default_rng(7)
    )


def _harness(
    ros_context: Any, spin_until: Callable[..., bool], *overrides: Parameter
) -> Iterator[Harness]:
    node = MatcherNode(
        context=ros_context,
        parameter_overrides=[Parameter('cameras', value=CAMS), *overrides],
    )
    peer = rclpy.create_node('peer', context=ros_context)
    matched: list[Any] = []
    peer.create_subscription(msgs.MatchedFrame, '/mocap/matched', matched.append, 1000)
    h = Harness(
        node,
        peer,
        SingleThreadedExecutor(context=ros_context),
        peer.create_publisher(msgs.RigCalibration, '/mocap/rig', RIG_QOS),
        {
            c: peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', 100)
            for c in CAMS
        },
        matched,
    )
    h.ex.add_node(node)
    h.ex.add_node(peer)
    assert spin_until(
        h.ex,
        lambda: (
            all(p.get_subscription_count() > 0 for p in h.pubs.values())
            and h.rig_pub.get_subscription_count() > 0
            and peer.count_publishers('/mocap/matched') > 0
        ),
        10.0,
    )
    yield h
    h.ex.shutdown()
    node.destroy_node()
    peer.destroy_node()


@pytest.fixture
def harness(ros_context: Any, spin_until: Callable[..., bool]) -> Iterator[Harness]:
    """The matcher on the wall clock. Its groups are released complete, never by the
    timeout (10 s, the longest allowed): with a short one, a loaded machine that delays a
    camera's message of a frame past it releases the frame incomplete."""
    yield from _harness(ros_context, spin_until, Parameter('sync.timeout_ns', value=10**10))


@pytest.fixture
def sim_harness(ros_context: Any, spin_until: Callable[..., bool]) -> Iterator[Harness]:
    """The matcher on a simulated clock (``use_sim_time``, /clock published by the test),
    with a 100 ms timeout: a group times out when the test moves the clock, never because
    the machine was slow."""
    yield from _harness(ros_context, spin_until, Parameter('sync.timeout_ns', value=100_000_000),
                        Parameter('use_sim_time', value=True))  # fmt: skip


def _check_positions(session: SimSession, matched: list[Any], base_ns: int) -> int:
    """Assert the triangulated wand positions; return the number of wand-valid frames."""
    valid = 0
    for msg in matched:
        m = messages.matched_frame_from_msg(msg)
        f = round((m.stamp_ns - base_ns) / PERIOD_NS)
        truth = session.wand.points_w_mm[f]  # (2, 3)
        pts = [mk.position_w_mm for mk in m.markers if mk.position_valid]
        for p in pts:
            err = np.linalg.norm(truth - p, axis=1).min()
            assert err < 5.0, f'frame {f}: position {p} is {err:.1f} mm from the truth'
        if m.stats.wand_valid:
            valid += 1
            assert len(pts) == 2
            assert abs(np.linalg.norm(pts[0] - pts[1]) - 250.03) < 5.0
        s = m.stats
        assert s.blobs_total == (
            s.blobs_used
            + s.blobs_dropped_ghost
            + s.blobs_dropped_merged
            + s.blobs_dropped_unmatched
        )
    return valid


def test_waits_for_rig_then_matches_the_take(
    harness: Harness, session: SimSession, spin_until: Callable[..., bool]
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    h = harness
    take = session.wand
    diag: list[Any] = []
    h.peer.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 10)
    warnings: list[str] = []

    class Logger:  # the node's logger, recording warnings
        def __init__(self, real: Any) -> None:
            self.real = real

        def warning(self, text: str) -> None:
            warnings.append(text)

        def __getattr__(self, name: str) -> Any:
            return getattr(self.real, name)

    logger = Logger(h.node.get_logger())
    h.node.get_logger = lambda: logger  # type: ignore[method-assign]
    # Before any rig: counted, dropped, nothing published; said once, and in the status.
    for f in range(3):
        h.publish_frame(take, f, T0_NS + f * PERIOD_NS)
    assert spin_until(h.ex, lambda: h.node.counts.get('before_rig', 0) == 12, 5.0)
    assert h.node.waiting_for_rig and h.matched == []
    assert [w for w in warnings if 'no rig yet' in w] == [warnings[0]]
    assert spin_until(
        h.ex,
        lambda: bool(diag) and diag[-1].status[0].message.endswith('(12 observations dropped)'),
        5.0,
    )
    st = diag[-1].status[0]
    assert (st.name, st.hardware_id, st.level) == ('mocap_calib: matcher', 'matcher', b'\x01')
    assert st.message.startswith('waiting for a rig on /mocap/rig')
    values = {kv.key: kv.value for kv in st.values}
    assert values['before_rig'] == '12'
    # every counter from the start, 0 until it counts: a dashboard sees fixed keys
    sync_keys = {f'sync_{k}' for k in SyncCounters().as_dict()}
    assert set(values) == set(LIVE_COUNTS) | sync_keys
    assert all(values[k] == '0' for k in sync_keys | {'published', 'malformed', 'lost'})

    h.publish_rig(session.rig, 'static')
    assert spin_until(h.ex, lambda: not h.node.waiting_for_rig, 5.0)
    assert spin_until(h.ex, lambda: diag[-1].status[0].level == b'\x00', 5.0)
    assert diag[-1].status[0].message == "matching with rig 'static' (dlt, 4 cameras)"
    base = T0_NS + 10**9
    n = int(take.points_w_mm.shape[0])
    for f in range(n):
        h.publish_frame(take, f, base + f * PERIOD_NS)
        assert spin_until(h.ex, lambda k=f + 1: len(h.matched) == k, 5.0), f'frame {f}'
    msg = h.matched[0]
    assert list(msg.camera_names) == list(session.rig.names)
    assert msg.header.frame_id == 'frame'
    assert [m.frame_index for m in h.matched] == list(range(n))
    assert all(
        all(len(mk.filled) == len(mk.camera_indices) for mk in m.markers) for m in h.matched
    )
    valid = _check_positions(session, h.matched, base)
    print(f'\nwand_valid in {valid}/{n} frames')
    assert valid >= 0.95 * n
    counts = h.node.counts
    assert counts['sync_complete'] == n and counts['sync_incomplete'] == 0
    assert counts['published'] == n and counts['before_rig'] == 12


def _set_clock(h: Harness, spin_until: Callable[..., bool], t_ns: int) -> None:
    """Move the matcher's simulated clock to ``t_ns`` (re-sent until the node has it: its
    clock subscription is best effort)."""
    from rosgraph_msgs.msg import Clock

    if h.clock_pub is None:
        h.clock_pub = h.peer.create_publisher(Clock, '/clock', 10)
    pub = h.clock_pub
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 10**9)

    def arrived() -> bool:
        pub.publish(msg)
        return bool(h.node.get_clock().now().nanoseconds == t_ns)

    assert spin_until(h.ex, arrived, 10.0), f'the matcher clock is not at {t_ns} ns'


def test_new_rig_replaces_the_old_and_timeout_releases(
    sim_harness: Harness, session: SimSession, spin_until: Callable[..., bool]
) -> None:
    h = sim_harness
    take = session.wand
    _set_clock(h, spin_until, T0_NS)  # stands still until the timeout is tested
    h.publish_rig(session.rig, 'static')
    assert spin_until(h.ex, lambda: not h.node.waiting_for_rig, 5.0)
    for f in range(10):
        h.publish_frame(take, f, T0_NS + f * PERIOD_NS)
    assert spin_until(h.ex, lambda: len(h.matched) == 10, 5.0)

    # The refined rig (here: the same cameras in another order) replaces the first one.
    reordered = Rig(tuple(reversed(session.rig.cameras)))
    h.publish_rig(reordered, 'refined')
    assert spin_until(
        h.ex, lambda: h.node.rig is not None and h.node.rig.names == reordered.names, 5.0
    )
    for f in range(10, 30):
        h.publish_frame(take, f, T0_NS + f * PERIOD_NS)
    assert spin_until(h.ex, lambda: len(h.matched) == 30, 5.0)
    later = h.matched[10:]
    assert all(list(m.camera_names) == list(reordered.names) for m in later)
    assert _check_positions(session, later, T0_NS) >= 0.9 * len(later)

    # A frame one camera never delivers is released by the timer after sync.timeout_ns.
    h.publish_frame(take, 30, T0_NS + 30 * PERIOD_NS, cams=['cam0', 'cam1', 'cam2'])
    assert spin_until(h.ex, lambda: h.node.camera_counters()['cam2'].received == 31, 10.0)
    assert len(h.matched) == 30  # the clock stands still: it waits for cam3
    _set_clock(h, spin_until, T0_NS + 100_000_000)
    assert spin_until(h.ex, lambda: len(h.matched) == 31, 5.0)
    last = h.matched[-1]
    seen = {
        int(c)
        for mk in last.markers
        for c, f in zip(mk.camera_indices, mk.filled, strict=True)
        if not f
    }
    assert list(last.camera_names).index('cam3') not in seen
    assert h.node.counts['sync_incomplete'] == 1


def test_parameters_are_validated(harness: Harness) -> None:
    node = harness.node
    (res,) = node.set_parameters([Parameter('epipolar_gate_px', value=-1.0)])
    assert not res.successful and 'out of range' in res.reason
    (res,) = node.set_parameters([Parameter('expected_markers', value=3)])
    assert res.successful  # no wand length gate by default
    (res,) = node.set_parameters([Parameter('wand_length_mm', value=250.03)])
    assert not res.successful and 'expected_markers' in res.reason
    (res,) = node.set_parameters([Parameter('sync.tolerance_ns', value=1)])
    assert not res.successful and 'read-only' in res.reason
    (res,) = node.set_parameters([Parameter('expected_markers', value=2)])
    assert res.successful
    assert node.describe_parameter('image_term').additional_constraints.startswith('one of:')


def test_params_file_is_the_default_config(ros_context: Any) -> None:
    from dataclasses import fields
    from pathlib import Path

    from mocap_calib.core.matching.config import MatcherConfig
    from mocap_calib.core.matching.relative import RelativeGates
    from mocap_calib.core.matching.sync import SyncConfig

    path = Path(__file__).resolve().parents[2] / 'config' / 'matcher.yaml'
    node = MatcherNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(path)])
    try:
        declared = set(node.list_parameters([], 0).names)
        in_file = set(rclpy.parameter.parameter_dict_from_yaml_file(str(path), True))
        assert in_file <= declared  # a typo would be ignored silently by rclpy
        expected = (
            {f.name for f in fields(MatcherConfig)}
            | {f'sync.{f.name}' for f in fields(SyncConfig) if f.name != 'camera_names'}
            | {f'gates.{f.name}' for f in fields(RelativeGates)}
        )
        assert (
            expected | {'cameras', 'rate_hz', 'length_gate'} <= in_file
        )  # every parameter documented
        assert node.config == MatcherConfig()
        defaults = rclpy.parameter.parameter_dict_from_yaml_file(str(path), True)
        for f in fields(RelativeGates):  # the file's gates are the defaults, exactly
            assert defaults[f'gates.{f.name}'].value.double_value == getattr(
                RelativeGates(), f.name
            )
        assert (
            node.get_parameter('sync.timeout_ns').value
            == SyncConfig(camera_names=('x',)).timeout_ns
        )
    finally:
        node.destroy_node()


def test_a_camera_on_another_clock_is_named(
    sim_harness: Harness, session: SimSession, spin_until: Callable[..., bool]
) -> None:
    """cam3 stamps its frames 50 ms ahead (its computer's clock): they never pair by
    stamp, and the matcher's status names the camera and the offset. Each frame's four
    messages are taken at one simulated time, 1 ms after the others' stamp: the arrival
    delays (what the offset is judged from) are the test's, not the machine's (on the wall
    clock a loaded node took a burst of frames at once and saw no offset)."""
    from diagnostic_msgs.msg import DiagnosticArray

    h = sim_harness
    diag: list[Any] = []
    h.peer.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 10)
    _set_clock(h, spin_until, T0_NS)
    h.publish_rig(session.rig, 'static')
    assert spin_until(h.ex, lambda: not h.node.waiting_for_rig, 5.0)
    for f in range(20):
        stamp = T0_NS + f * PERIOD_NS
        _set_clock(h, spin_until, stamp + 1_000_000)
        h.publish_frame(session.wand, f, stamp, cams=['cam0', 'cam1', 'cam2'])
        h.publish_frame(session.wand, f, stamp + 50_000_000, cams=['cam3'])
        assert spin_until(
            h.ex, lambda f=f: all(c.received == f + 1 for c in h.node.camera_counters().values()),
            10.0,
        )  # fmt: skip
    assert 'cam3' in h.node._offsets.warnings()
    from rosgraph_msgs.msg import Clock

    tick = [T0_NS + 10**9]

    def named() -> bool:
        if any(
            "camera 'cam3': its stamps are +" in st.message and st.level == b'\x01'
            for a in diag
            for st in a.status
        ):
            return True
        tick[0] += 100_000_000  # the clock goes on: the status timer (1 s) fires
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(tick[0], 10**9)
        h.clock_pub.publish(msg)
        return False

    assert spin_until(h.ex, named, 5.0)


def test_frames_that_never_came_are_counted_dropped(
    harness: Harness, session: SimSession, spin_until: Callable[..., bool]
) -> None:
    """cam2's frames 5..9 never reach the matcher (a queue that overflowed, a network
    that lost them): the gap in its frame_index counts them dropped, as the status shows."""
    h = harness
    h.publish_rig(session.rig, 'static')
    assert spin_until(h.ex, lambda: not h.node.waiting_for_rig, 5.0)
    for f in range(20):
        cams = [c for c in CAMS if not (c == 'cam2' and 5 <= f < 10)]
        h.publish_frame(session.wand, f, T0_NS + f * PERIOD_NS, cams=cams)
    assert spin_until(h.ex, lambda: h.node.camera_counters()['cam2'].received == 15, 10.0)
    counters = h.node.camera_counters()
    assert counters['cam2'].dropped == 5 and counters['cam0'].dropped == 0
    assert h.node.counts['lost'] == 5


def _live_matches(
    ros_context: Any, session: SimSession, scale: float
) -> tuple[list[tuple[Any, ...]], np.ndarray]:
    """Every matched frame the node publishes for the take in a unit ``scale`` mm: the
    rig's translations and the wand length scaled, the pixels as they are. The node's
    callbacks are called directly (no DDS, no timers: nothing depends on timing)."""
    node = MatcherNode(
        context=ros_context,
        parameter_overrides=[
            Parameter('cameras', value=CAMS),
            Parameter('wand_length_mm', value=250.03 * scale),
        ],
    )
    published: list[Any] = []

    class Pub:
        def publish(self, msg: Any) -> None:  # the node publishes serialized frames
            published.append(deserialize_message(msg, msgs.MatchedFrame))

    node._pub = Pub()  # type: ignore[assignment]
    rig = Rig(tuple(c.replace(t_cw_mm=c.t_cw_mm * scale) for c in session.rig.cameras))
    try:
        node._on_rig(
            conv.rig_msg(
                rig, stamp_ns=T0_NS, world_frame='frame', calibration_id='s', method='dlt',
                gates_passed=True, message='',
            )
        )  # fmt: skip
        assert node.matcher_config(rig).track_gate_mm == pytest.approx(100.0 * scale)
        obs = session.wand.observations
        for f in np.unique(obs.frame).tolist():
            for cam in CAMS:
                c = obs.camera_names.index(cam)
                sel = (obs.frame == f) & (obs.cam_idx == c)
                fo = messages.FrameObservation(
                    cam, f, T0_NS + f * PERIOD_NS, obs.uv_px[sel],
                    np.full(int(sel.sum()), np.nan), 1280, 1024,
                )  # fmt: skip
                node._on_markers(conv.markers_msg(fo), f'/mocap/{cam}/markers')
        node._flush()
    finally:
        node.destroy_node()
    keys, positions = [], []
    for msg in published:
        m = messages.matched_frame_from_msg(msg)
        keys.append((
            m.stamp_ns, m.stats.wand_valid, m.stats.blobs_used, m.stats.blobs_dropped_ghost,
            tuple(
                (mk.track_id, tuple(mk.camera_indices), tuple(np.round(mk.uv_px, 6).ravel()),
                 tuple(mk.filled), mk.position_valid)
                for mk in m.markers
            ),
        ))  # fmt: skip
        positions.extend(mk.position_w_mm / scale for mk in m.markers)
    return keys, np.array(positions)


def test_the_same_live_capture_in_any_unit_gives_identical_matches(
    ros_context: Any, session: SimSession
) -> None:
    """Issue 14: the node's 3D gates follow the wand length (gates.*, rate_hz) as the
    offline matcher's do; the take in units of 0.01, 1 and 100 mm matches alike."""
    ref, ref_mm = _live_matches(ros_context, session, 1.0)
    assert sum(1 for r in ref if r[1]) >= 0.9 * len(ref)  # the take matches at all
    for scale in (0.01, 100.0):
        keys, positions = _live_matches(ros_context, session, scale)
        assert keys == ref, f'scale {scale}'
        np.testing.assert_allclose(positions, ref_mm, rtol=0, atol=1e-6)
    # negative control: the millimetre gates as they are (the former node) lose the take
    # in units of 100 mm (a 100 mm track gate is 1e4 mm there)
    from mocap_calib.core.matching.relative import matcher_for_rig
    from mocap_calib.core.matching.streaming import match_take

    scaled = Rig(tuple(c.replace(t_cw_mm=c.t_cw_mm * 0.01) for c in session.rig.cameras))
    obs = session.wand.observations
    base = MatcherConfig(wand_length_mm=2.5003)
    fixed = match_take(scaled, obs, base).stats.wand_valid
    relative = match_take(scaled, obs, matcher_for_rig(scaled, base)).stats.wand_valid
    assert int(fixed.sum()) < int(relative.sum()) - 10


def test_a_burst_deeper_than_100_messages_is_all_taken(
    harness: Harness, session: SimSession, spin_until: Callable[..., bool]
) -> None:
    """300 messages per camera reach the matcher while its intake is held (a machine that
    did not run it for 1.25 s of 240 Hz): all of them wait in its subscriptions' history
    (depth :data:`~mocap_calib.ros.intake.STREAM_DEPTH`) and are taken once it runs; at
    the former depth 100 only the last 100 of each camera were left. Nothing is timed:
    the writers wait until the matcher's readers acknowledged every message."""
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from mocap_calib.ros.intake import STREAM_DEPTH

    h, n = harness, 300
    assert STREAM_DEPTH >= n
    deep = QoSProfile(depth=STREAM_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {c: h.peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', deep)
            for c in CAMS}  # fmt: skip
    assert spin_until(h.ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
    obs = session.wand.observations
    with h.node._intake.lock:  # the intake takes nothing meanwhile
        for f in range(n):
            for cam in CAMS:
                sel = (obs.frame == f % 60) & (obs.cam_idx == obs.camera_names.index(cam))
                fo = messages.FrameObservation(
                    cam, f, T0_NS + f * PERIOD_NS, obs.uv_px[sel],
                    np.full(int(sel.sum()), np.nan), 1280, 1024,
                )  # fmt: skip
                pubs[cam].publish(conv.markers_msg(fo))
        for cam, p in pubs.items():
            assert p.wait_for_all_acked(Duration(seconds=60)), f'{cam}: not acknowledged'
    total = len(CAMS) * n
    # .get: the count is absent until the intake has taken the first message
    assert spin_until(h.ex, lambda: h.node.counts.get('before_rig', 0) == total, 30.0), (
        f'{h.node.counts.get("before_rig", 0)} of {total} taken'
    )
    assert all(c.received == n for c in h.node.camera_counters().values())
