"""Service calls to another process that hold when DDS loses the response.

With Fast DDS (rmw_fastrtps, the Jazzy default) a client's ``service_is_ready()`` turns
true once its request writer has matched the server's request reader; the server's
response writer may not have matched the client's response reader yet. The server waits
about 100 ms for that match and then drops the response (ros2/rmw_fastrtps#467; the
redesign that would hold requests until both sides match, #418, was never merged). On a
busy machine discovery takes longer than that: the request is served, the call takes
effect, and no answer ever comes. Our CI lost a ``/calibrator/calibrate`` answer that way.

:class:`ServiceCaller` therefore

* waits for the service and then spins :data:`SETTLE_S` more (the response reader's
  match usually completes meanwhile; cheap, not a guarantee);
* re-sends an *idempotent* request (``GetParameters``, a query) when no answer came
  within :data:`ANSWER_S`;
* for a request that is not idempotent (start or cancel a calibration: sending it twice
  is refused as busy), watches the calibrator's status topic and, when no answer came
  within :data:`ANSWER_S`, accepts what the status shows as the proof that the call took
  effect (:func:`started_run`: a run of the requested mode under way that was not before
  the call; :func:`cancelled_run`), and says so in :attr:`ServiceAnswer.note`.

Otherwise it fails after the caller's timeout naming the service and what the status
showed. Used by ``./run calibrate`` (:mod:`mocap_calib.ros.demo`), ``mocap-calib
trigger`` / ``cancel`` (:mod:`mocap_calib.ros.status_cli`) and the multi-process tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mocap_calib.core.errors import MocapCalibError
from mocap_calib.core.monitoring import RUN_STATES, starts_new_run
from mocap_calib.core.session import State

__all__ = [
    'SETTLE_S',
    'ANSWER_S',
    'Confirm',
    'ServiceAnswer',
    'ServiceCaller',
    'started_run',
    'cancelled_run',
]

SETTLE_S = 0.5
"""Spin this long after the service shows up before the first request, s."""

ANSWER_S = 3.0
"""No answer this long after a request: re-send it (idempotent) or ask the status, s."""

_SPIN_S = 0.05

Confirm = Callable[[Sequence[Any]], str]
"""``confirm(statuses) -> str``: the ``CalibrationStatus`` messages, the last one received
before the call first (when there was one), then every one received since; returns the
words saying how they prove the call took effect, or '' when they do not (yet)."""


def _state(status: Any) -> State | None:
    try:
        return State(int(status.state))
    except ValueError:
        return None


def started_run(mode: str, topic: str) -> Confirm:
    """Proof that a ``StartCalibration`` of ``mode`` ('' = any) took effect: two successive
    statuses where the calibrator enters a run (:func:`~mocap_calib.core.monitoring.
    starts_new_run`) in that mode. A run already under way before the call proves
    nothing (a second start is refused as busy), nor does a first status seen only after
    the call."""

    def confirm(statuses: Sequence[Any]) -> str:
        for prev, cur in zip(statuses, statuses[1:], strict=False):
            a, b = _state(prev), _state(cur)
            if a is None or b is None or (mode and cur.mode != mode):
                continue
            if starts_new_run(a, b):
                return (f'{topic} shows a {cur.mode} run ({b.name.lower()}) that was not under '
                        f'way before the call (it was {a.name.lower()})')  # fmt: skip
        return ''

    return confirm


def cancelled_run(topic: str) -> Confirm:
    """Proof that a ``CancelCalibration`` took effect: the calibrator went from a run
    state to idle after the call."""

    def confirm(statuses: Sequence[Any]) -> str:
        for prev, cur in zip(statuses, statuses[1:], strict=False):
            a, b = _state(prev), _state(cur)
            if a in RUN_STATES and b == State.IDLE:
                return f'{topic} shows the {prev.mode} run cancelled ({a.name.lower()} -> idle)'
        return ''

    return confirm


@dataclass(frozen=True, slots=True)
class ServiceAnswer:
    """What came of a call.

    Attributes:
        response: the service's response; None when none came and the status topic
            proved the call took effect instead.
        note: '' for an answer; otherwise how the effect was confirmed (for the user).
        waited_s: from the first request to the answer or the confirmation, s.
        sent: requests sent (more than 1: an idempotent request re-sent).
    """

    response: Any | None
    note: str
    waited_s: float
    sent: int

    @property
    def answered(self) -> bool:
        """True when the service's response arrived."""
        return self.response is not None


class ServiceCaller:
    """A client of one service on ``node`` (spun by ``executor``), and, with
    ``status_topic``, a subscription to the calibrator's status that confirms a call
    whose response DDS lost.

    Create it early (the status subscription then matches while the service is awaited).

    Args:
        node: the calling node.
        executor: an executor ``node`` is added to; spun by the waits here.
        srv_type: the service type, e.g. ``StartCalibration``.
        name: the service, e.g. ``/calibrator/calibrate``.
        status_topic: the ``CalibrationStatus`` topic of the calibrator serving it; None
            when no confirmation is needed (idempotent calls only).
    """

    def __init__(
        self, node: Any, executor: Any, srv_type: Any, name: str, *, status_topic: str | None
    ) -> None:
        self.node, self.executor, self.srv_type, self.name = node, executor, srv_type, name
        self.client = node.create_client(srv_type, name)
        self.status_topic = status_topic
        self.statuses: list[Any] = []
        if status_topic is not None:
            from mocap_calib_msgs.msg import CalibrationStatus

            node.create_subscription(CalibrationStatus, status_topic, self.statuses.append, 50)

    def _spin_for(self, seconds: float, check: Callable[[], None] | None) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            if check is not None:
                check()
            self.executor.spin_once(timeout_sec=min(_SPIN_S, left))

    def wait_ready(self, timeout_s: float, *, check: Callable[[], None] | None = None) -> bool:
        """Spin until the service shows up (False after ``timeout_s``), then
        :data:`SETTLE_S` more. ``check()`` runs between spins (raise to give up)."""
        deadline = time.monotonic() + timeout_s
        while not self.client.service_is_ready():
            if check is not None:
                check()
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(_SPIN_S, left))
        self._spin_for(SETTLE_S, check)
        return True

    def call(
        self,
        request: Any,
        *,
        timeout_s: float,
        idempotent: bool = False,
        confirm: Confirm | None = None,
        answer_s: float = ANSWER_S,
        check: Callable[[], None] | None = None,
    ) -> ServiceAnswer:
        """Send ``request`` and wait for its answer, or for the proof it took effect.

        Args:
            request: the request message.
            timeout_s: give up after this long, s.
            idempotent: re-send the request every ``answer_s`` without an answer.
            confirm: how the status proves the call took effect (:func:`started_run`,
                :func:`cancelled_run`); asked once ``answer_s`` passed without an answer.
                Needs ``status_topic``.
            answer_s: see ``idempotent`` and ``confirm``, s.
            check: runs between spins (e.g. raises when the server's process exited).

        Raises:
            MocapCalibError: no answer (nor proof) within ``timeout_s``, naming the service
                and the last status seen.
        """
        if confirm is not None and self.status_topic is None:
            raise MocapCalibError(f'service {self.name}: a confirmation needs a status topic')
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        if confirm is not None and not self.statuses:  # a "before" to compare with
            end = min(deadline, t0 + answer_s)
            while not self.statuses and time.monotonic() < end:
                self._spin_for(_SPIN_S, check)
        before = self.statuses[-1:]
        mark = len(self.statuses)
        sent_at = time.monotonic()
        future = self.client.call_async(request)
        sent = 1
        while not future.done():
            now = time.monotonic()
            if now >= deadline:
                self.client.remove_pending_request(future)
                raise MocapCalibError(self._no_answer(timeout_s, sent, confirm is not None))
            if now - sent_at >= answer_s:
                if confirm is not None:
                    note = confirm([*before, *self.statuses[mark:]])
                    if note:
                        self.client.remove_pending_request(future)
                        why = f'no answer from {self.name} within {now - t0:.1f} s, but '
                        return ServiceAnswer(None, why + note, now - t0, sent)
                if idempotent:
                    self.client.remove_pending_request(future)
                    future = self.client.call_async(request)
                    sent, sent_at = sent + 1, now
            if check is not None:
                check()
            self.executor.spin_once(timeout_sec=min(_SPIN_S, max(0.0, deadline - now)))
        return ServiceAnswer(future.result(), '', time.monotonic() - t0, sent)

    def _no_answer(self, timeout_s: float, sent: int, confirming: bool) -> str:
        text = f'service {self.name}: no answer within {timeout_s:g} s'
        if sent > 1:
            text += f' ({sent} requests sent)'
        if confirming:
            if self.statuses:
                last = self.statuses[-1]
                mode = f' ({last.mode})' if last.mode else ''
                text += (f', and {self.status_topic} shows no effect of the call (last: '
                         f'{last.state_name}{mode})')  # fmt: skip
            else:
                text += f', and nothing arrived on {self.status_topic}'
        return text
