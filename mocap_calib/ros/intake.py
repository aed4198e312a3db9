"""A node's high-rate streams taken by a thread of their own, outside the executor.

rclpy's executors rebuild their whole wait set at every wake-up and wrap each callback
in a task: one empty ``spin_once`` of the matcher node (6 subscriptions, 3 timers, 7
parameter services, 20 event handlers) costs 0.36 ms of CPU on our 2-core machine, and a
wake-up comes for every rig frame at 4 cameras x 240 Hz, so the executor cost more than
the matching and the node fell behind. An :class:`Intake` owns the stream subscriptions
(in a callback group the executor never runs: they are not in its wait set), waits on a
wait set of only them, and at each wake-up takes every queued message of them in turns
(:class:`~mocap_calib.ros.drain.Drain`) under the node's lock. The executor keeps the
rest (the rig, services, timers); the node's callbacks that touch what the stream handler
touches hold the same lock (:meth:`Intake.serialised`).

The streams' QoS events (an incompatible publisher, ...; their default warnings) are
waited on by the intake thread too, not the executor: Fast DDS wakes a wait set holding a
subscription's event at every message of that subscription, and with them in its wait
set the matcher's executor woke for each of the 960 messages a second of 4 x 240 Hz (its
wait set rebuilt each time, nothing to run): 0.21-0.22 ms of CPU per message on the
executor's thread, as much as the matching's intake thread used, against 0.013 without
them (the matcher in-process, 2400 rig frames). The intake wakes for each message anyway.

The thread also runs the node's frequent periodic work (:meth:`Intake.every`: the
matcher's timeout poll, the ``/mocap/progress`` tick) between two waits: as executor
timers, their 60 wake-ups a second cost the idle matcher 4.3 % of a core (each one a
rebuilt wait set and a task, under the GIL the streams need); the executor keeps only
what is rare (services, the rig, the 1 Hz status).

A handler that raises is logged (with the message's topic) and the intake goes on: a bad
message must not stop a live node's streams; so does a periodic call that raises.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any, TypeVar

from rclpy.callback_groups import CallbackGroup
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from mocap_calib.ros.drain import Drain

__all__ = ['STREAM_DEPTH', 'Intake']

#: Longest wait between two checks that the context is still up, ns.
WAIT_NS = 100_000_000

#: History depth (keep last) of the high-rate streams a node takes (the camera centroids,
#: the matched frames) and of the matched frames' writer: 1000 messages, 4.2 s at 240 Hz,
#: 8.3 s at 120 Hz. At 100 (0.42 s at 240 Hz) the matcher lost 45-90 % of 4 x 240 Hz of
#: centroids on a loaded 2-core machine although its intake never stalled that long (its
#: slowest messages took 30-120 ms): the messages never reached the intake (a trivial
#: reader of the same streams took all of them; bench/bench_matcher_node.py); at 1000 it
#: took every one. What it costs is memory only while a reader is behind (the history
#: grows with what is queued).
STREAM_DEPTH = 1000

F = TypeVar('F', bound=Callable[..., Any])


class _Outside(CallbackGroup):
    """A callback group the executor never runs (its entities are not in the wait set)."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        return None


def _never(_msg: Any) -> None:  # the executor never calls it (group _Outside)
    raise AssertionError('an intake subscription was run by the executor')


class _Periodic:
    """A call of :meth:`Intake.every`: its period, the function, when it is due next."""

    __slots__ = ('period_s', 'fn', 'due_s')

    def __init__(self, period_s: float, fn: Callable[[], None], due_s: float) -> None:
        self.period_s, self.fn, self.due_s = period_s, fn, due_s


class Intake:
    """Stream subscriptions of ``node`` served by one thread: ``handle(index, message)``
    for each message of member ``index`` (order of :meth:`add`), under ``lock``.

    Create the members with :meth:`add`, then :meth:`start`; :meth:`stop` (from the
    node's ``destroy_node``) ends the thread.

    Args:
        node: the rclpy node (its logger, context and default callback group).
        handle: ``(member index, message)`` -> None.
        lock: held while messages are handled; the node's other callbacks that share
            state with ``handle`` hold it too (:meth:`serialised`).
    """

    def __init__(self, node: Any, handle: Callable[[int, Any], None], lock: Any) -> None:
        self._node = node
        self._lock = lock
        self._topics: list[str] = []
        self._drain = Drain(self._guarded(handle))
        self._group = _Outside()
        self._guard = GuardCondition(None, self._group, node.context)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._periodic: list[_Periodic] = []
        self._events: list[Any] = []  # the members' QoS event handlers (waited on here)
        self.errors = 0  # messages whose handler (or periodic calls that) raised (logged)

    def add(self, msg_type: Any, topic: str, qos: Any, *, raw: bool = False) -> Any:
        """Subscribe member ``len(members)`` to ``topic`` (``raw``: its messages are handed
        over as their serialized bytes); returns the subscription. Its QoS events (an
        incompatible publisher, ...: the default warnings, as for any subscription) are
        handled by the intake thread, outside the executor (module docstring). Add the
        members before :meth:`start`."""
        if self._thread is not None:
            raise RuntimeError('Intake.add after start')
        sub = self._node.create_subscription(
            msg_type, topic, _never, qos, callback_group=self._group, raw=raw
        )
        self._events.extend(sub.event_handlers)  # in the group the executor never runs
        self._drain.add(sub)
        self._topics.append(topic)
        return sub

    @property
    def lock(self) -> Any:
        """The lock held while messages are handled: hold it to read the state the
        handler writes between two messages, never in the middle of one."""
        return self._lock

    @property
    def members(self) -> tuple[Any, ...]:
        """The subscriptions, in index order."""
        return tuple(self._drain.members)

    def serialised(self, fn: F) -> F:
        """``fn`` holding the intake's lock (a callback of the executor sharing state with
        the handler)."""

        def locked(*args: Any, **kwargs: Any) -> Any:
            with self._lock:
                return fn(*args, **kwargs)

        return locked  # type: ignore[return-value]

    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Call ``fn()`` from the intake thread every ``period_s`` seconds (monotonic
        clock; not faster than the thread wakes, at least every ``period_s``), between
        two waits and without the lock (``fn`` holds it where it shares the handler's
        state: :meth:`serialised`). Register before :meth:`start`."""
        if self._thread is not None:
            raise RuntimeError('Intake.every after start')
        self._periodic.append(_Periodic(float(period_s), fn, 0.0))

    def take_queued(self) -> int:
        """Handle every message queued now on the members (in turns, at most
        :data:`~mocap_calib.ros.drain.MAX_PER_WAKE`); returns how many."""
        with self._lock:
            return self._drain.take_queued()

    def start(self) -> None:
        """Start the thread (once)."""
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._run, name=f'{self._node.get_name()} intake', daemon=True
            )
            self._thread.start()

    def stop(self) -> None:
        """End the thread (returns once it has, or after 5 s)."""
        self._stop.set()
        try:
            self._guard.trigger()
        except Exception:  # noqa: S110 - destroyed with the context: the wait times out
            pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def _guarded(self, handle: Callable[[int, Any], None]) -> Callable[[int, Any], None]:
        def guarded(k: int, msg: Any) -> None:
            try:
                handle(k, msg)
            except Exception as err:  # logged; the next messages are handled
                self.errors += 1
                self._node.get_logger().error(
                    f'{self._topics[k]}: message not handled (internal error): {err!r}\n'
                    + traceback.format_exc()
                )

        return guarded

    def _wait_ns(self, now_s: float) -> int:
        """How long the thread may wait: until the next periodic call is due."""
        due = min((p.due_s for p in self._periodic), default=now_s + WAIT_NS * 1e-9)
        return max(0, min(WAIT_NS, int((due - now_s) * 1e9)))

    def _run_events(self, wait_set: Any) -> None:
        for handler in self._events:
            if not handler.is_ready(wait_set):
                continue
            try:
                data = handler.take_data()
                if data:
                    handler.callback(data)
            except Exception as err:  # logged; the streams go on
                self.errors += 1
                self._node.get_logger().error(
                    f'QoS event of a stream not handled (internal error): {err!r}\n'
                    + traceback.format_exc()
                )

    def _run_due(self, now_s: float) -> None:
        for p in self._periodic:
            if p.due_s > now_s:
                continue
            p.due_s = now_s + p.period_s  # a late call is not made up for
            try:
                p.fn()
            except Exception as err:  # logged; the streams go on
                self.errors += 1
                self._node.get_logger().error(
                    f'periodic call {getattr(p.fn, "__name__", p.fn)!r} failed (internal '
                    f'error): {err!r}\n' + traceback.format_exc()
                )

    def _run(self) -> None:
        context = self._node.context
        subs = self._drain.members
        try:
            with ExitStack() as stack:  # the handles stay valid while the thread waits
                for sub in subs:
                    stack.enter_context(sub.handle)
                for handler in self._events:
                    stack.enter_context(handler)
                stack.enter_context(self._guard.handle)
                stack.enter_context(context.handle)
                n_events = len(self._events)
                wait_set = _rclpy.WaitSet(len(subs), 1, 0, 0, 0, n_events, context.handle)
                start = time.monotonic()
                for p in self._periodic:
                    p.due_s = start + p.period_s
                while not self._stop.is_set() and context.ok():
                    wait_set.clear_entities()
                    for sub in subs:
                        wait_set.add_subscription(sub.handle)
                    wait_set.add_guard_condition(self._guard.handle)
                    for handler in self._events:
                        handler.add_to_wait_set(wait_set)
                    wait_set.wait(self._wait_ns(time.monotonic()))
                    if not self._stop.is_set():
                        self._run_events(wait_set)
                        self.take_queued()
                        self._run_due(time.monotonic())
        except Exception as err:  # the context went down meanwhile: a stop, else a bug
            if context.ok() and not self._stop.is_set():
                self._node.get_logger().error(f'stream intake stopped: {err!r}')
                raise
