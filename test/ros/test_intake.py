"""Intake: a node's streams taken by a thread of their own, outside the executor."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from mocap_calib.ros.intake import Intake  # noqa: E402


def test_streams_are_handled_in_order_off_the_executor_and_a_bad_message_is_logged(
    ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    node = rclpy.create_node('intake_test', context=ros_context)
    peer = rclpy.create_node('intake_peer', context=ros_context)
    got: list[tuple[int, str, str]] = []

    def handle(k: int, msg: Any) -> None:
        if msg.data == 'bad':
            raise ValueError('a bug in the handler')
        got.append((k, msg.data, threading.current_thread().name))

    lock = threading.Lock()
    intake = Intake(node, handle, lock)
    subs = [intake.add(String, f'/intake_test/s{k}', 100) for k in range(2)]
    assert intake.members == tuple(subs)
    assert all(s in node.subscriptions and not s.callback_group.can_execute(s) for s in subs)
    # (so never in the executor's wait set)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer)
    pubs = [peer.create_publisher(String, f'/intake_test/s{k}', 100) for k in range(2)]
    intake.start()
    try:
        assert spin_until(ex, lambda: all(p.get_subscription_count() == 1 for p in pubs), 10.0)
        for text in ('a', 'bad', 'b', 'c'):
            pubs[0].publish(String(data=text))
        pubs[1].publish(String(data='x'))
        assert spin_until(ex, lambda: len(got) == 4, 10.0), got
        assert [m for k, m, _ in got if k == 0] == ['a', 'b', 'c']
        assert [m for k, m, _ in got if k == 1] == ['x']
        assert {t for *_, t in got} == {'intake_test intake'}
        assert intake.errors == 1  # logged, and the messages after it were handled
        with lock:  # what the node's serialised callbacks hold: the intake waits for it
            pubs[1].publish(String(data='y'))
            assert not spin_until(ex, lambda: len(got) == 5, 0.2)
        assert spin_until(ex, lambda: len(got) == 5, 10.0)
        assert intake.serialised(lambda a, b=0: (a, b, lock.locked()))(1, b=2) == (1, 2, True)
    finally:
        intake.stop()
        node.destroy_node()
        peer.destroy_node()
    assert not any(t.name == 'intake_test intake' for t in threading.enumerate())


def test_periodic_calls_run_on_the_intake_thread_and_one_that_raises_is_logged(
    ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    """Intake.every: called again and again from the intake thread while no message comes;
    a call that raises is counted and the calls go on; none may be added once started."""
    node = rclpy.create_node('intake_every', context=ros_context)
    calls: list[str] = []

    def tick() -> None:
        calls.append(threading.current_thread().name)
        if len(calls) == 2:
            raise ValueError('a bug in a periodic call')

    intake = Intake(node, lambda k, m: None, threading.Lock())
    intake.add(String, '/intake_every/s', 10)
    intake.every(0.01, tick)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    intake.start()
    try:
        with pytest.raises(RuntimeError, match='after start'):
            intake.every(0.01, tick)
        assert spin_until(ex, lambda: len(calls) >= 5, 10.0), calls
        assert set(calls) == {'intake_every intake'}
        assert intake.errors == 1
    finally:
        intake.stop()
        node.destroy_node()


def test_a_streams_qos_events_are_handled_by_the_intake_not_the_executor(
    ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    """Fast DDS wakes a wait set holding a subscription's event at each of its messages:
    in the executor's, 0.2 ms of CPU per message for nothing. The events are the intake's:
    never run by the executor, and an incompatible publisher still reaches the handler
    (the default warning), on the intake thread; none may be added once started."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    node = rclpy.create_node('intake_events', context=ros_context)
    peer = rclpy.create_node('intake_events_peer', context=ros_context)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    intake = Intake(node, lambda k, m: None, threading.Lock())
    sub = intake.add(String, '/intake_events/s', reliable)
    handlers = list(sub.event_handlers)
    assert handlers and not any(h.callback_group.can_execute(h) for h in handlers)
    assert not any(node.default_callback_group.has_entity(h) for h in handlers)
    seen: list[str] = []
    for h in handlers:
        default = h.callback

        def recorded(event: Any, default: Any = default) -> None:
            seen.append(threading.current_thread().name)
            default(event)

        h.callback = recorded
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer)
    intake.start()
    try:
        with pytest.raises(RuntimeError, match='after start'):
            intake.add(String, '/intake_events/t', 10)
        best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        peer.create_publisher(String, '/intake_events/s', best_effort)  # incompatible
        assert spin_until(ex, lambda: bool(seen), 10.0)
        assert set(seen) == {'intake_events intake'}
    finally:
        intake.stop()
        node.destroy_node()
        peer.destroy_node()
