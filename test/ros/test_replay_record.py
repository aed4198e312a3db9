"""Bag replay and recording over real DDS: timing, waiting for subscribers, read-back.

In-process tests use a private ``rclpy.context.Context`` (the ``ros_context`` fixture);
one test runs ``mocap-calib record`` as a process of its own and stops it with SIGTERM.
Nothing sleeps a fixed time: every wait is a condition with a timeout (``spin_until``).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('mocap_calib_msgs.msg', reason='mocap_calib_msgs not built (./run setup)')

from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from mocap_calib.core.errors import MocapCalibError  # noqa: E402
from mocap_calib.io import bags  # noqa: E402
from mocap_calib.io.bags.writer import BagWriter  # noqa: E402
from mocap_calib.io.typestore import make_typestore  # noqa: E402
from mocap_calib.ros.record import BagRecorder, RecordConfig  # noqa: E402
from mocap_calib.ros.replay import BagReplayer, ReplayConfig, message_class  # noqa: E402

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
T0 = 1_700_000_000_000_000_000
N = 50
PERIOD_NS = 10_000_000  # 100 Hz


def string_bag(path: Path, topic: str, n: int = N, period_ns: int = PERIOD_NS) -> Path:
    store = make_typestore()
    with BagWriter(path) as bag:
        bag.add_topic(topic, 'std_msgs/msg/String')
        for i in range(n):
            bag.write_message(topic, T0 + i * period_ns, store.types['std_msgs/msg/String'](
                data=f'msg {i}'))  # fmt: skip
    return path


class Listener:
    """A node of its own that stamps every message it receives (perf_counter)."""

    def __init__(self, context: Any, topic: str) -> None:
        self.node = rclpy.create_node('listener', context=context)
        self.got: list[tuple[float, str]] = []
        self.sub = self.node.create_subscription(
            String, topic, lambda m: self.got.append((time.perf_counter(), m.data)), RELIABLE
        )


def flat_out_replayer(context: Any, bag: Path) -> BagReplayer:
    """A replayer at rate 0 that waits for one subscriber per topic (10 s at most)."""
    node = rclpy.create_node('replay', context=context)
    return BagReplayer(node, bag, ReplayConfig(rate=0.0, wait_for_subscribers=1,
                                                  wait_timeout_s=10.0))  # fmt: skip


def run_in_thread(replayer: BagReplayer) -> tuple[threading.Thread, dict[str, Any]]:
    result: dict[str, Any] = {}

    def target() -> None:
        try:
            result['stats'] = replayer.run()
        except BaseException as err:  # reported by the test
            result['error'] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, result


# Rate 2 replays a bag recorded at 50 Hz: both come out at 100 Hz, so the check is about
# the scaling, not about how fine a schedule this (shared, loaded) machine can keep.
@pytest.mark.parametrize(('rate', 'period_ns'), [(1.0, PERIOD_NS), (2.0, 2 * PERIOD_NS)])
def test_replay_keeps_the_recorded_timing(
    ros_context: Any, spin_until: Callable[..., bool], tmp_path: Path, rate: float, period_ns: int
) -> None:
    topic = '/mocap_calib_test/replay_timing'
    bag = string_bag(tmp_path / 'b', topic, period_ns=period_ns)
    node = rclpy.create_node('replay', context=ros_context)
    replayer = BagReplayer(node, bag, ReplayConfig(rate=rate))
    listener = Listener(ros_context, topic)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(listener.node)
    assert spin_until(
        ex,
        lambda: (
            replayer.publishers[topic].get_subscription_count() >= 1
            and listener.sub.get_publisher_count() >= 1
        ),
        10.0,
    ), 'replay publisher and listener did not match'
    thread, result = run_in_thread(replayer)
    assert spin_until(ex, lambda: len(listener.got) == N, 10.0), f'got {len(listener.got)}/{N}'
    thread.join(5.0)
    assert 'error' not in result, result.get('error')
    assert [d for _, d in listener.got] == [f'msg {i}' for i in range(N)]
    expected = period_ns * 1e-9 / rate
    t = np.array([s for s, _ in listener.got])
    gaps = np.diff(t)
    span_error = (t[-1] - t[0]) / ((N - 1) * expected) - 1.0
    median_error = np.median(gaps) / expected - 1.0
    p5, p95 = np.percentile(gaps, [5, 95]) * 1e3
    print(f'rate {rate}: span error {span_error:+.2%}, median gap error {median_error:+.2%}, '
          f'gaps p5..p95 {p5:.2f}..{p95:.2f} ms (expected {expected * 1e3:.2f})')  # fmt: skip
    stats = result['stats']
    assert stats.messages == N and stats.per_topic[topic] == N and not stats.stopped
    # Never ahead of the recorded (scaled) schedule: each message waits for its deadline.
    # How closely it keeps the schedule depends on the machine's load (printed above; on
    # an idle machine within 5 %, under a load average of 15 the median gap was 13 % off),
    # so it is not asserted: no test depends on scheduling.
    # (wall_s runs from the first publication, which may itself be late by up to
    # max_lateness_s; the last one waited for its deadline)
    assert stats.wall_s + stats.max_lateness_s >= 0.999 * (N - 1) * expected
    assert stats.bag_s == pytest.approx((N - 1) * period_ns * 1e-9)
    ex.shutdown()


def test_replay_waits_for_subscribers_then_delivers_everything(
    ros_context: Any, spin_until: Callable[..., bool], tmp_path: Path
) -> None:
    topic = '/mocap_calib_test/replay_wait'
    bag = string_bag(tmp_path / 'b', topic)
    replayer = flat_out_replayer(ros_context, bag)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(replayer.node)
    thread, result = run_in_thread(replayer)
    # Nobody listens: the replay must hold back (a bounded check, not a sleep).
    assert not spin_until(ex, lambda: replayer.published > 0, 0.3)
    listener = Listener(ros_context, topic)
    ex.add_node(listener.node)
    assert spin_until(ex, lambda: len(listener.got) == N, 10.0), f'got {len(listener.got)}/{N}'
    thread.join(5.0)
    assert result['stats'].messages == N
    assert [d for _, d in listener.got] == [f'msg {i}' for i in range(N)]
    ex.shutdown()


def test_replay_wait_times_out_naming_the_topic(ros_context: Any, tmp_path: Path) -> None:
    topic = '/mocap_calib_test/replay_nobody'
    bag = string_bag(tmp_path / 'b', topic, n=3)
    node = rclpy.create_node('replay', context=ros_context)
    replayer = BagReplayer(node, bag, ReplayConfig(wait_for_subscribers=1, wait_timeout_s=0.3))
    with pytest.raises(MocapCalibError, match=r"waited 0\.3 s for 1 subscriber\(s\); still short: "
                       f"'{topic}' has 0"):  # fmt: skip
        replayer.run()
    assert replayer.published == 0


@pytest.mark.parametrize('go_on', [True, False], ids=['resumed', 'stopped'])
def test_replay_holds_at_a_log_time_until_told(
    ros_context: Any, spin_until: Callable[..., bool], tmp_path: Path, go_on: bool
) -> None:
    """The operator-paced replay: messages before the hold go out, then it waits."""
    topic = '/mocap_calib_test/replay_hold'
    bag = string_bag(tmp_path / 'b', topic)
    replayer = flat_out_replayer(ros_context, bag)
    listener = Listener(ros_context, topic)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(listener.node)
    release = threading.Event()
    held: list[tuple[int, int]] = []

    def hold(t_ns: int) -> bool:
        held.append((t_ns, replayer.published))
        release.wait(10.0)
        return go_on

    at = T0 + 20 * PERIOD_NS - 1  # the hold is before message 20
    result: dict[str, Any] = {}
    thread = threading.Thread(
        target=lambda: result.update(stats=replayer.run(hold_at_ns=[at], hold=hold)), daemon=True
    )
    thread.start()
    assert spin_until(ex, lambda: len(listener.got) == 20 and bool(held), 10.0), listener.got
    assert held == [(at, 20)]
    assert not spin_until(ex, lambda: len(listener.got) > 20, 0.3)  # held: nothing more
    release.set()
    thread.join(10.0)
    stats = result['stats']
    if go_on:
        assert spin_until(ex, lambda: len(listener.got) == N, 10.0), len(listener.got)
        assert stats.messages == N and not stats.stopped
    else:
        assert stats.messages == 20 and stats.stopped
    ex.shutdown()


# --------------------------------------------------------------------------- record

_NUMPY = {
    'bool': np.bool_, 'uint8': np.uint8, 'uint16': np.uint16, 'uint32': np.uint32,
    'uint64': np.uint64, 'int32': np.int32, 'float32': np.float32, 'float64': np.float64,
}  # fmt: skip


def make_msg(store: Any, msgtype: str, k: int = 1) -> Any:
    """Every field non-default (a compact twin of the helper in test/io/test_bags.py)."""
    values: dict[str, Any] = {}
    for i, (name, (node, detail)) in enumerate(store.fielddefs[msgtype][1]):
        j = k + i
        if node == 1:
            kind = detail[0]
            values[name] = (f's{j}' if kind == 'string' else True if kind == 'bool'
                            else 0.25 + j if kind.startswith('float') else 3 + j)  # fmt: skip
        elif node == 2:
            values[name] = make_msg(store, detail, j)
        else:
            (sub_node, sub), n = detail
            n = n if node == 3 else 3
            if sub_node == 2:
                values[name] = [make_msg(store, sub, j + m) for m in range(n)]
            elif sub[0] == 'string':
                values[name] = [f'x{j + m}' for m in range(n)]
            else:
                values[name] = np.arange(j, j + n).astype(_NUMPY[sub[0]])
    return store.types[msgtype](**values)


def plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray | list | tuple):
        return [plain(x) for x in obj]
    return obj.item() if isinstance(obj, np.generic) else obj


def test_record_writes_what_was_published(
    ros_context: Any, spin_until: Callable[..., bool], tmp_path: Path
) -> None:
    store = make_typestore()
    types = [
        'mocap_calib_msgs/msg/MarkerObservations',
        'mocap_calib_msgs/msg/MatchedFrame',
        'mocap_calib_msgs/msg/CalibrationStatus',
        'sensor_msgs/msg/Image',
        'std_msgs/msg/String',
    ]
    topics = {f'/mocap_calib_test/rec/t{i}': t for i, t in enumerate(types)}
    peer = rclpy.create_node('peer', context=ros_context)
    pubs = {n: peer.create_publisher(message_class(t), n, RELIABLE) for n, t in topics.items()}
    # A raw listener sees the bytes the middleware delivers (padding included).
    delivered: dict[str, list[bytes]] = {n: [] for n in topics}
    listeners = [
        peer.create_subscription(message_class(t), n, delivered[n].append, RELIABLE, raw=True)
        for n, t in topics.items()
    ]
    rec_node = rclpy.create_node('recorder', context=ros_context)
    out = tmp_path / 'rec'
    recorder = BagRecorder(
        rec_node, out, RecordConfig(topics=('/mocap_calib_test/rec/*',), flush_interval_s=0.2)
    )
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(peer)
    ex.add_node(rec_node)
    assert spin_until(
        ex,
        lambda: (
            len(recorder.topics) == len(topics)
            and all(p.get_subscription_count() >= 2 for p in pubs.values())
            and all(s.get_publisher_count() >= 1 for s in listeners)
        ),
        10.0,
    ), f'recorder subscribed to {recorder.topics}'
    sent: dict[str, list[Any]] = {}
    for name, msgtype in topics.items():
        for k in range(3):
            original = make_msg(store, msgtype, k)
            # rosbags CDR -> rclpy message -> published by rclpy (its own serialisation)
            ros_msg = deserialize_message(bytes(store.serialize_cdr(original, msgtype)),
                                          message_class(msgtype))  # fmt: skip
            pubs[name].publish(ros_msg)
            sent.setdefault(name, []).append(original)
    total = 3 * len(topics)
    assert spin_until(
        ex,
        lambda: recorder.message_count == total and sum(map(len, delivered.values())) == total,
        10.0,
    ), recorder.message_count
    info = recorder.close()
    ex.shutdown()
    assert info.message_count == total
    for name, msgtype in topics.items():
        t = info.topic(name)
        assert t.msgtype == msgtype and t.message_count == 3
        assert t.type_hash == store.hash_rihs01(msgtype)  # the graph's hash == rosbags'
        assert t.qos and t.qos[0].reliability == 'reliable'
    got: dict[str, list[Any]] = {}
    for m in bags.iter_messages(out):
        got.setdefault(m.topic, []).append(m.message)
    for name in topics:
        assert [plain(m) for m in got[name]] == [plain(m) for m in sent[name]], name
    raw = {}
    for m in bags.iter_messages(out, raw=True):
        raw.setdefault(m.topic, []).append(m.message)
    assert raw == delivered  # stored as the middleware delivered them, not re-serialised


def test_record_process_keeps_its_bag_on_sigterm(
    ros_context: Any, spin_until: Callable[..., bool], tmp_path: Path
) -> None:
    topic = '/mocap_calib_test/sigterm'
    out = tmp_path / 'sig'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'mocap_calib.cli', 'record', str(out), '--topics', topic,
         '--flush-interval', '0.2'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ),
    )  # fmt: skip
    try:
        peer = rclpy.create_node('sig_peer', context=ros_context)
        pub = peer.create_publisher(String, topic, RELIABLE)
        ex = SingleThreadedExecutor(context=ros_context)
        ex.add_node(peer)
        assert spin_until(ex, lambda: pub.get_subscription_count() >= 1, 20.0), (
            'recorder process never subscribed'
        )
        for i in range(20):
            pub.publish(String(data=f'm{i}'))
        # every message acknowledged by the recorder (bounded by PATIENCE, not 5 s: a
        # loaded machine may keep the recorder process off the CPU for longer)
        assert spin_until(ex, lambda: pub.wait_for_all_acked(Duration(seconds=0.05)), 10.0)
        mcap = out / 'sig_0.mcap'
        # Wait until a flush put the messages on disk, then stop the recorder.
        assert spin_until(ex, lambda: mcap.is_file() and mcap.stat().st_size > 300, 10.0)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120.0)  # a bound, not an expectation
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert 'recorded 20 messages on 1 topics' in stdout
    assert [m.message.data for m in bags.iter_messages(out)] == [f'm{i}' for i in range(20)]
