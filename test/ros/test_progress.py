"""Acknowledgements on /mocap/progress, and a replay paced by them (ros.progress)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('mocap_calib_msgs.msg')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from mocap_calib.core.errors import ConfigError, MocapCalibError  # noqa: E402
from mocap_calib.io.bags import BagWriter  # noqa: E402
from mocap_calib.io.typestore import make_typestore  # noqa: E402
from mocap_calib.ros.progress import (  # noqa: E402
    AckWindow,
    CameraCounters,
    NodeProgress,
    ProgressPublisher,
    progress_from_msg,
)
from mocap_calib.ros.replay import BagReplayer, ReplayConfig  # noqa: E402

TOPIC = '/mocap_calib_test/paced'
N = 120


def _bag(path: Path, n: int = N) -> Path:
    store = make_typestore()
    with BagWriter(path) as bag:
        bag.add_topic(TOPIC, 'std_msgs/msg/String')
        for i in range(n):
            bag.write_message(TOPIC, 1_700_000_000_000_000_000 + i * 1_000_000,
                              store.types['std_msgs/msg/String'](data=f'msg {i}'))  # fmt: skip
    return path


def test_ack_window_counts_from_the_first_progress_of_each_node() -> None:
    w = AckWindow(('matcher', 'calibrator'), window=10)
    assert w.missing == ('matcher', 'calibrator')
    # earlier traffic (a previous replay) is the baseline, not a backlog
    w.update(NodeProgress('matcher', received={'/a': 500}, sent={'/m': 400}))
    w.update(NodeProgress('calibrator', received={'/a': 7, '/m': 390}))
    w.update(NodeProgress('someone_else', received={'/a': 0}))  # not paced by: ignored
    assert w.missing == ()
    assert w.backlog({'/a': 0}) == {('matcher', '/a'): 0, ('calibrator', '/a'): 0,
                                    ('calibrator', '/m'): 0}  # fmt: skip
    w.update(NodeProgress('matcher', received={'/a': 505}, sent={'/m': 412}))
    w.update(NodeProgress('calibrator', received={'/a': 17, '/m': 392}))
    # the replay published 15 on /a: matcher took 5, calibrator 10; the matcher sent 12
    # on /m, the calibrator took 2 of them
    assert w.backlog({'/a': 15}) == {('matcher', '/a'): 10, ('calibrator', '/a'): 5,
                                     ('calibrator', '/m'): 10}  # fmt: skip
    assert w.blocked({'/a': 15}) == {('matcher', '/a'): 10, ('calibrator', '/m'): 10}
    assert w.first('matcher') is not None and w.first('matcher').received['/a'] == 500
    with pytest.raises(ValueError, match='window must be >= 1'):
        AckWindow(('x',), window=0)


def test_progress_message_round_trip(ros_context: Any, spin_until: Callable[..., bool]) -> None:
    from mocap_calib_msgs.msg import StreamProgress

    from mocap_calib.ros.progress import PROGRESS_TOPIC, progress_qos

    node = rclpy.create_node('matcher', context=ros_context)
    cams = {'cam0': CameraCounters(5, 1, 2, 3, 99), 'cam1': CameraCounters(4, 0, 0, 1, 98)}
    pub = ProgressPublisher(node, inputs=['/in'], outputs=['/out'], cameras=lambda: cams)
    pub.took('/in', 3)
    pub.sent('/out')
    pub.rig(1234)
    got: list[NodeProgress] = []
    node.create_subscription(
        StreamProgress, PROGRESS_TOPIC, lambda m: got.append(progress_from_msg(m)), progress_qos()
    )
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        assert spin_until(ex, lambda: bool(got) and got[-1].received.get('/in') == 3, 10.0)
        p = got[-1]
        assert (p.node, dict(p.sent), p.rig_stamp_ns) == ('matcher', {'/out': 1}, 1234)
        assert dict(p.cameras) == cams
    finally:
        ex.shutdown()
        node.destroy_node()


class SlowConsumer:
    """A node with a 5-message queue that takes messages only when the test spins it, and
    says what it took on /mocap/progress (as the matcher and the calibrator do)."""

    def __init__(self, context: Any, lose: range = range(0), depth: int = 5) -> None:
        self.node = rclpy.create_node('consumer', context=context)
        self.got: list[str] = []
        self.progress = ProgressPublisher(self.node, inputs=[TOPIC])

        def take(m: Any) -> None:
            if int(m.data.split()[1]) in lose:  # lost on the way: never taken
                return
            self.progress.took(TOPIC)
            self.got.append(m.data)

        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = self.node.create_subscription(String, TOPIC, take, qos)
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)


def _replay_in_thread(replayer: BagReplayer) -> tuple[threading.Thread, dict[str, Any]]:
    result: dict[str, Any] = {}

    def target() -> None:
        try:
            result['stats'] = replayer.run()
        except BaseException as err:  # reported by the test
            result['error'] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, result


@pytest.mark.parametrize('paced', [True, False])
def test_a_paced_replay_loses_nothing_to_a_slow_node(
    ros_context: Any, spin_until: Callable[..., bool], tmp_path: Path, paced: bool
) -> None:
    """The consumer's queue holds 5 messages and it takes none until the replay has
    published what it could: unpaced, the keep-last queue keeps only the newest (the
    loss the issue saw); paced by the consumer's progress (window 3), the replay waits and
    every message arrives, in order. No timing is involved: the consumer is slow by
    construction (not spun), not by scheduling."""
    consumer = SlowConsumer(ros_context)
    node = rclpy.create_node('replay', context=ros_context)
    cfg = ReplayConfig(rate=0.0, wait_for_subscribers=1, wait_timeout_s=10.0,
                       paced_by=('consumer',) if paced else (), window=3)  # fmt: skip
    replayer = BagReplayer(node, _bag(tmp_path / 'b'), cfg)
    try:
        thread, result = _replay_in_thread(replayer)
        if paced:
            # the replay is stuck after a window's worth until the consumer takes them
            assert spin_until(consumer.ex, lambda: len(consumer.got) == N, 60.0), (
                f'got {len(consumer.got)} of {N}'
            )
            # it ends once it heard that the consumer took the last (spun meanwhile)
            assert spin_until(consumer.ex, lambda: not thread.is_alive(), 60.0)
            assert 'error' not in result, result.get('error')
            assert consumer.got == [f'msg {i}' for i in range(N)]
            assert result['stats'].messages == N and result['stats'].paced_wait_s > 0
        else:
            thread.join(60.0)  # the consumer is not spun meanwhile
            assert 'error' not in result, result.get('error')
            spin_until(consumer.ex, lambda: len(consumer.got) >= N, 2.0)
            assert 0 < len(consumer.got) < N  # the queue kept only its newest messages
            assert consumer.got[-1] == f'msg {N - 1}'
    finally:
        replayer.destroy()
        node.destroy_node()
        consumer.ex.shutdown()
        consumer.node.destroy_node()


@pytest.mark.parametrize('lose', [range(10, 13), range(37, 40)], ids=['mid', 'end'])
def test_a_paced_replay_gives_up_on_messages_truly_lost_and_says_which(
    ros_context: Any, spin_until: Callable[..., bool], tmp_path: Path,
    caplog: pytest.LogCaptureFixture, lose: range,
) -> None:  # fmt: skip
    """Three messages never reach the consumer (dropped on the way: it neither takes nor
    counts them). Mid-replay they hold the window of 3 for good, at the end the replay's
    wait for its nodes to take everything; after paced_timeout_s the replay counts them
    lost, names the node, topic and first message, and delivers the rest."""
    consumer = SlowConsumer(ros_context, lose=lose, depth=100)
    node = rclpy.create_node('replay', context=ros_context)
    cfg = ReplayConfig(rate=0.0, wait_for_subscribers=1, wait_timeout_s=10.0,
                       paced_by=('consumer',), window=3, paced_timeout_s=1.0)  # fmt: skip
    replayer = BagReplayer(node, _bag(tmp_path / 'b', 40), cfg)
    try:
        with caplog.at_level('WARNING', logger='mocap_calib.ros.replay'):
            thread, result = _replay_in_thread(replayer)
            assert spin_until(consumer.ex, lambda: not thread.is_alive(), 60.0)
        assert 'error' not in result, result.get('error')
        stats = result['stats']
        assert stats.messages == 40
        # every message that was not lost arrives, in order
        assert spin_until(consumer.ex, lambda: len(consumer.got) >= 37, 10.0), consumer.got
        assert consumer.got == [f'msg {i}' for i in range(40) if i not in lose]
        # the 3 lost, and any in flight when the wait gave up (a loaded machine)
        assert stats.paced_lost[f'consumer {TOPIC}'] >= 3, stats.paced_lost
        text = caplog.text
        assert 'consumer took none of the ' in text and f'waiting for it on {TOPIC}' in text
        assert 'from message ' in text and 'log time 1700000000.0' in text
        assert 'paced_timeout_s 1): counted lost, going on' in text
    finally:
        replayer.destroy()
        node.destroy_node()
        consumer.ex.shutdown()
        consumer.node.destroy_node()


def test_a_paced_replay_names_the_node_it_never_heard_from(
    ros_context: Any, tmp_path: Path
) -> None:
    node = rclpy.create_node('replay', context=ros_context)
    cfg = ReplayConfig(rate=0.0, paced_by=('matcher',), wait_timeout_s=0.3)
    replayer = BagReplayer(node, _bag(tmp_path / 'b', 3), cfg)
    try:
        with pytest.raises(MocapCalibError, match=r"no /mocap/progress from \['matcher'\]"):
            replayer.run()
    finally:
        replayer.destroy()
        node.destroy_node()


def test_a_paced_replay_ends_only_when_its_nodes_took_everything(
    ros_context: Any, tmp_path: Path
) -> None:
    """The image demo at load 17 lost the last images of every camera: the replay ended
    (and its writers with it) while up to a window of messages was still on the way to a
    lagging node. Here the consumer is stopped by construction one message short of the
    end (the test spins it one callback at a time): the replay must still be running,
    and it ends once the last message is taken. Nothing here depends on timing: with the
    drain the replay cannot end before the last message is taken, however long it waits."""
    consumer = SlowConsumer(ros_context)
    node = rclpy.create_node('replay', context=ros_context)
    cfg = ReplayConfig(rate=0.0, wait_for_subscribers=1, wait_timeout_s=10.0,
                       paced_by=('consumer',), window=3)  # fmt: skip
    replayer = BagReplayer(node, _bag(tmp_path / 'b'), cfg)
    try:
        thread, result = _replay_in_thread(replayer)
        while len(consumer.got) < N - 1:  # one callback at a time: stops at N - 1 exactly
            consumer.ex.spin_once(timeout_sec=0.05)
            assert 'error' not in result, result.get('error')
        for _ in range(1200):  # until the replay published all (1 on the way < window)
            if replayer.published == N or not thread.is_alive():
                break
            consumer.progress.publish(*consumer.progress.counts(), 0)  # not spun: no take
            thread.join(0.05)
        assert replayer.published == N, f'published {replayer.published} of {N}'
        thread.join(3.0)
        assert thread.is_alive(), (
            f'the replay ended with {N - len(consumer.got)} message(s) not taken by the node '
            'it is paced by'
        )
        while thread.is_alive():
            consumer.ex.spin_once(timeout_sec=0.05)
        assert 'error' not in result, result.get('error')
        assert consumer.got == [f'msg {i}' for i in range(N)]
        assert result['stats'].messages == N and not result['stats'].stopped
    finally:
        replayer.destroy()
        node.destroy_node()
        consumer.ex.shutdown()
        consumer.node.destroy_node()


@pytest.mark.parametrize('value', [0.0, -1.0, float('nan'), float('inf')])
def test_the_paced_timeout_must_be_a_positive_number(value: float) -> None:
    with pytest.raises(ConfigError, match=f'paced_timeout_s must be > 0, got {value}'):
        ReplayConfig(paced_by=('matcher',), paced_timeout_s=value)
