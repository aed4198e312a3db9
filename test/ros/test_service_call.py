"""ServiceCaller: a response DDS loses does not fail a call that took effect.

No DDS here: a client whose responses are lost (or delayed) on purpose and a status
stream played in by the executor, so every path is taken deterministically.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import pytest

pytest.importorskip('mocap_calib_msgs.msg')

from mocap_calib.core.errors import MocapCalibError  # noqa: E402
from mocap_calib.core.session import State  # noqa: E402
from mocap_calib.ros.service_call import (  # noqa: E402
    ServiceCaller,
    cancelled_run,
    started_run,
)

TOPIC = '/mocap/calibration/status'


def _status(state: State, mode: str = '') -> Any:
    return SimpleNamespace(state=int(state), state_name=state.name.lower(), mode=mode)


class _Future:
    def __init__(self) -> None:
        self.response: Any = None

    def done(self) -> bool:
        return self.response is not None

    def result(self) -> Any:
        return self.response


class _Client:
    """Answers request n (1-based) when ``answer(n)`` gives a response, else loses it."""

    def __init__(self, answer: Callable[[int], Any]) -> None:
        self.answer, self.sent, self.removed = answer, 0, 0
        self.pending: list[_Future] = []

    def service_is_ready(self) -> bool:
        return True

    def call_async(self, request: Any) -> _Future:
        self.sent += 1
        future = _Future()
        future.response = self.answer(self.sent)
        return future

    def remove_pending_request(self, future: _Future) -> None:
        self.removed += 1


class _Graph:
    """The node and executor: statuses ``before`` the call (delivered by the first spins),
    ``after`` it (delivered once a request was sent)."""

    def __init__(self, client: _Client, before: list[Any], after: list[Any]) -> None:
        self.client, self.before, self.after = client, list(before), list(after)
        self.deliver: Callable[[Any], None] = lambda msg: None

    def create_client(self, srv_type: Any, name: str) -> _Client:
        return self.client

    def create_subscription(self, msg_type: Any, topic: str, cb: Any, depth: int) -> None:
        assert topic == TOPIC
        self.deliver = cb

    def spin_once(self, timeout_sec: float) -> None:
        time.sleep(min(timeout_sec, 0.005))  # as a real spin would wait (no busy loop)
        queue = self.after if self.client.sent else self.before
        if queue:
            self.deliver(queue.pop(0))


def _caller(graph: _Graph, topic: str | None = TOPIC) -> ServiceCaller:
    caller = ServiceCaller(graph, graph, object, '/calibrator/calibrate', status_topic=topic)
    assert caller.wait_ready(5.0)
    return caller


def test_an_answer_is_returned_as_it_came() -> None:
    response = SimpleNamespace(success=True, message='started full')
    graph = _Graph(_Client(lambda n: response), [_status(State.IDLE)], [])
    answer = _caller(graph).call(object(), timeout_s=30.0, confirm=started_run('full', TOPIC))
    assert answer.answered and answer.response is response and answer.note == ''
    assert answer.sent == 1


def test_a_lost_response_is_made_good_by_the_status_showing_the_new_run() -> None:
    graph = _Graph(_Client(lambda n: None), [_status(State.IDLE)],
                   [_status(State.IDLE), _status(State.CAPTURING_STATIC, 'full')])  # fmt: skip
    client = graph.client
    answer = _caller(graph).call(
        object(), timeout_s=30.0, confirm=started_run('full', TOPIC), answer_s=0.05
    )
    assert not answer.answered and client.sent == 1 and client.removed == 1
    assert 'no answer from /calibrator/calibrate within' in answer.note
    assert f'{TOPIC} shows a full run (capturing_static) that was not under way' in answer.note


@pytest.mark.parametrize(
    ('before', 'after', 'mode'),
    [  # a run under way before the call: the start was refused as busy, proves nothing
        ([_status(State.COLLECTING_WAND, 'full')], [_status(State.COLLECTING_WAND, 'full')],
         'full'),
        # another mode's run is not the one asked for
        ([_status(State.PUBLISHED, 'full')], [_status(State.COLLECTING_WAND, 'refine')], 'full'),
        # no status before the call: nothing to compare with
        ([], [_status(State.CAPTURING_STATIC, 'full')], 'full'),
    ],
)  # fmt: skip
def test_no_answer_and_no_proof_fails_naming_the_service_and_the_status(
    before: list[Any], after: list[Any], mode: str
) -> None:
    graph = _Graph(_Client(lambda n: None), before, after)
    with pytest.raises(MocapCalibError, match=(
            r'service /calibrator/calibrate: no answer within 0.2 s, and '
            rf'{TOPIC} shows no effect of the call \(last: (collecting_wand|capturing_static) '
            r'\((full|refine)\)\)')):  # fmt: skip
        _caller(graph).call(
            object(), timeout_s=0.2, confirm=started_run(mode, TOPIC), answer_s=0.05
        )


def test_nothing_on_the_status_topic_is_said() -> None:
    graph = _Graph(_Client(lambda n: None), [], [])
    with pytest.raises(MocapCalibError, match=f'and nothing arrived on {TOPIC}'):
        _caller(graph).call(object(), timeout_s=0.2, confirm=cancelled_run(TOPIC), answer_s=0.05)


def test_an_idempotent_request_is_sent_again_until_answered() -> None:
    response = SimpleNamespace(values=[1])
    graph = _Graph(_Client(lambda n: response if n == 3 else None), [], [])
    answer = _caller(graph, None).call(object(), timeout_s=30.0, idempotent=True, answer_s=0.01)
    assert answer.response is response and answer.sent == 3 and graph.client.removed == 2


def test_a_request_that_is_not_idempotent_is_sent_once() -> None:
    graph = _Graph(_Client(lambda n: None), [], [])
    with pytest.raises(MocapCalibError, match=r'no answer within 0.2 s$'):
        _caller(graph, None).call(object(), timeout_s=0.2, answer_s=0.01)
    assert graph.client.sent == 1


def test_the_proofs() -> None:
    idle, wand = _status(State.IDLE), _status(State.COLLECTING_WAND, 'wand-only')
    assert 'wand-only run (collecting_wand)' in started_run('', TOPIC)([idle, wand])
    assert 'it was idle' in started_run('wand-only', TOPIC)([idle, wand])
    assert started_run('full', TOPIC)([idle, wand]) == ''
    assert started_run('wand-only', TOPIC)([wand, wand]) == ''
    assert started_run('wand-only', TOPIC)([wand]) == ''
    failed = _status(State.FAILED, 'full')
    assert 'full run (capturing_static)' in started_run('full', TOPIC)(
        [failed, _status(State.CAPTURING_STATIC, 'full')]
    )
    cancel = cancelled_run(TOPIC)
    assert 'wand-only run cancelled (collecting_wand -> idle)' in cancel([wand, idle])
    assert cancel([idle, idle]) == '' and cancel([_status(State.PUBLISHED, 'full'), idle]) == ''


def test_a_confirmation_needs_the_status_topic() -> None:
    graph = _Graph(_Client(lambda n: None), [], [])
    with pytest.raises(MocapCalibError, match='a confirmation needs a status topic'):
        _caller(graph, None).call(object(), timeout_s=1.0, confirm=cancelled_run(TOPIC))
