"""Drain: one wake-up takes what its subscriptions queued, in turns (fake subscriptions)."""

from __future__ import annotations

from collections import deque
from typing import Any

from mocap_calib.ros import drain
from mocap_calib.ros.drain import Drain, take_one


class _Handle:
    def __init__(self, queue: deque[Any], *, destroyed: bool = False) -> None:
        self.queue, self.destroyed = queue, destroyed

    def __enter__(self) -> _Handle:
        if self.destroyed:
            raise RuntimeError('InvalidHandle')
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def take_message(self, msg_type: Any, raw: bool) -> tuple[Any, dict[str, int]] | None:
        return (self.queue.popleft(), {}) if self.queue else None


class _Sub:
    """What :func:`take_one` uses of an rclpy Subscription: handle, msg_type, raw."""

    def __init__(self, *msgs: Any, destroyed: bool = False) -> None:
        self.queue: deque[Any] = deque(msgs)
        self.handle = _Handle(self.queue, destroyed=destroyed)
        self.msg_type, self.raw = object, False


def test_one_wake_up_takes_every_queue_in_turns_each_in_its_order() -> None:
    got: list[tuple[int, str]] = []
    d = Drain(lambda k, m: got.append((k, m)))
    subs = [_Sub('a1', 'a2', 'a3'), _Sub('b1'), _Sub('c1', 'c2')]
    for s in subs:
        d.add(s)
    assert d.take_queued() == 6
    assert got == [(0, 'a1'), (1, 'b1'), (2, 'c1'), (0, 'a2'), (2, 'c2'), (0, 'a3')]
    assert all(not s.queue for s in subs)
    assert d.members == tuple(subs)


def test_a_wake_up_takes_at_most_max_per_wake(monkeypatch: Any) -> None:
    monkeypatch.setattr(drain, 'MAX_PER_WAKE', 4)
    got: list[str] = []
    d = Drain(lambda k, m: got.append(m))
    sub = _Sub(*(f'm{i}' for i in range(10)))
    d.add(sub)
    assert d.take_queued() == 4
    assert got == ['m0', 'm1', 'm2', 'm3']
    assert len(sub.queue) == 6  # left for the next wake-up


def test_a_handler_that_raises_leaves_the_rest_queued_and_the_drain_usable() -> None:
    got: list[str] = []

    def handle(k: int, m: str) -> None:
        if m == 'bad':
            raise ValueError(m)
        got.append(m)

    d = Drain(handle)
    sub = _Sub('ok', 'bad', 'x')
    d.add(sub)
    try:
        d.take_queued()
    except ValueError:
        pass
    assert got == ['ok'] and list(sub.queue) == ['x']
    sub.queue.append('again')
    assert d.take_queued() == 2
    assert got == ['ok', 'x', 'again']


def test_a_destroyed_subscription_takes_nothing() -> None:
    assert take_one(_Sub('m', destroyed=True)) is None
    assert take_one(_Sub()) is None
    assert take_one(_Sub('m')) == 'm'
