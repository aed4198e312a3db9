"""Shared pytest fixtures of mocap_calib.

Nothing here sleeps: tests wait for a condition with a timeout (``spin_until``), never
for a fixed time. ROS is imported lazily, so core tests run without rclpy.

Test files are imported in importlib mode (setup.cfg): put shared helpers here as
fixtures rather than importing one test module from another.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from typing import TYPE_CHECKING, NoReturn

import numpy as np
import pytest
from hypothesis import settings

if TYPE_CHECKING:
    from rclpy.context import Context
    from rclpy.executors import Executor

# No per-example deadline: CI machines are slow and noisy. In CI, derandomize so that a
# failure reproduces from the same commit.
settings.register_profile('default', deadline=None, print_blob=True)
settings.register_profile('ci', parent=settings.get_profile('default'), derandomize=True)
settings.load_profile('ci' if os.environ.get('CI') else 'default')


@pytest.fixture
def ros_context() -> Iterator[Context]:
    """A private, initialised ``rclpy.context.Context``; shut down at teardown.

    Create nodes with ``rclpy.create_node(name, context=ros_context)`` and spin them with
    an executor made with ``context=ros_context``. The domain comes from
    ``ROS_DOMAIN_ID`` (``./run test`` picks one per run).
    """
    rclpy = pytest.importorskip('rclpy')
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        context.try_shutdown()


PATIENCE = float(os.environ.get('MOCAP_TEST_PATIENCE', '6'))
"""Factor on every ``spin_until`` deadline (the environment's MOCAP_TEST_PATIENCE)."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """pytest-timeout's bound of a whole test (setup.cfg ``timeout``, 300 s: an idle
    machine's, with room) x ``max(1, PATIENCE / 2)`` (900 s by default) for the tests that
    set none of their own. A hung test still fails, within minutes; a loaded one is not
    cut short: under 3 CPU hogs at load 15, test_crash_resume took 342 s and was stopped
    at 300 s while it waited, within its spin_until deadline, for the published result.
    """
    try:
        base = float(config.getini('timeout') or 0)
    except (ValueError, KeyError):  # pytest-timeout not installed
        return
    if base <= 0:
        return
    scaled = pytest.mark.timeout(base * max(1.0, PATIENCE / 2))
    for item in items:
        if item.get_closest_marker('timeout') is None:
            item.add_marker(scaled)


@pytest.fixture
def spin_until() -> Callable[..., bool]:
    """``spin_until(executor, predicate, timeout_s=5.0) -> bool``.

    Spins ``executor`` (``spin_once`` with a short timeout) until ``predicate()`` is true
    or ``timeout_s`` x :data:`PATIENCE` has passed; returns the last value of
    ``predicate()``. A wait ends as soon as its condition holds, so the factor costs a
    passing test nothing; it is there for a loaded machine (load 15-20 on 2 cores made a
    resumed calibration take 46 s where the test waited 60 s for the whole of it).

    The predicate is read holding the stream-intake lock of every node of ``executor``
    that has one (:class:`mocap_calib.ros.intake.Intake`, its own thread): a condition
    such as "cam3's 20th frame received" then holds only once the handler of that frame
    has finished, not while it is halfway (the camera's clock offset not yet noted).
    """

    def _holds(executor: Executor, predicate: Callable[[], bool]) -> bool:
        with ExitStack() as stack:
            for node in executor.get_nodes():
                intake = getattr(node, '_intake', None)
                if intake is not None:
                    stack.enter_context(intake.lock)
            return predicate()

    def _spin_until(
        executor: Executor, predicate: Callable[[], bool], timeout_s: float = 5.0
    ) -> bool:
        deadline = time.monotonic() + timeout_s * PATIENCE
        while not _holds(executor, predicate):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return _holds(executor, predicate)
            executor.spin_once(timeout_sec=min(0.05, remaining))
        return True

    return _spin_until


@pytest.fixture
def call_service() -> Callable[..., object]:
    """``call_service(node, executor, srv_type, name, request, timeout_s=10.0, *,
    idempotent=False, started=None) -> ServiceAnswer``.

    Calls a service of another process the way the product does
    (:class:`mocap_calib.ros.service_call.ServiceCaller`): waits for it (``timeout_s`` x
    :data:`PATIENCE`) and settles; re-sends an ``idempotent`` request whose answer DDS
    lost; for ``started='full'`` (a ``StartCalibration`` mode) accepts the calibrator's
    status showing the new run as the answer. Fails the test when the service does not
    show up; raises MocapCalibError when neither answer nor proof came.
    """
    pytest.importorskip('mocap_calib_msgs.msg')
    from mocap_calib.ros.service_call import ServiceCaller, started_run
    from mocap_calib.ros.status_cli import STATUS_TOPIC

    def _call(
        node: object,
        executor: object,
        srv_type: object,
        name: str,
        request: object,
        timeout_s: float = 10.0,
        *,
        idempotent: bool = False,
        started: str | None = None,
    ) -> object:
        topic = STATUS_TOPIC if started is not None else None
        caller = ServiceCaller(node, executor, srv_type, name, status_topic=topic)
        if not caller.wait_ready(timeout_s * PATIENCE):
            pytest.fail(f'service {name} not available after {timeout_s * PATIENCE:g} s')
        confirm = started_run(started, STATUS_TOPIC) if started is not None else None
        return caller.call(
            request, timeout_s=timeout_s * PATIENCE, idempotent=idempotent, confirm=confirm
        )

    return _call


@pytest.fixture(scope='session')
def matched_msg():  # type: ignore[no-untyped-def]
    """``matched_msg(frame, uv (2, C, 2), mask (2, C), pts (2, 3)) -> MatchedFrame``."""
    msgs = pytest.importorskip('mocap_calib_msgs.msg')

    def make(frame: int, uv: np.ndarray, mask: np.ndarray, pts: np.ndarray) -> object:
        m = msgs.MatchedFrame()
        m.frame_index = frame
        m.camera_names = [f'cam{i}' for i in range(mask.shape[1])]
        for k in range(2):
            mk = msgs.MatchedMarker()
            mk.track_id = k
            cams = np.flatnonzero(mask[k])
            mk.camera_indices = [int(c) for c in cams]
            mk.u_px = [float(uv[k, c, 0]) for c in cams]
            mk.v_px = [float(uv[k, c, 1]) for c in cams]
            mk.filled = [False] * len(cams)
            mk.position_mm.x, mk.position_mm.y, mk.position_mm.z = (float(x) for x in pts[k])
            mk.position_valid = True
            m.markers.append(mk)
        m.wand_valid = True
        return m

    return make


@pytest.fixture(scope='session')
def small_calibrator():  # type: ignore[no-untyped-def]
    """``small_calibrator(context, out_dir, extra={}) -> CalibratorNode``.

    The calibrator the node tests drive: 10 static frames, 300 wand frames, LM, the
    coverage gate at 0.05; ``extra`` adds or overrides parameters (dotted names).
    """
    pytest.importorskip('mocap_calib_msgs.msg')
    from rclpy.parameter import Parameter

    from mocap_calib.ros.calibrator_node import CalibratorNode

    def make(context: object, out_dir: object, extra: dict[str, object] | None = None) -> object:
        params = {
            'output_dir': str(out_dir),
            'static_frames': 10,
            'wand_frames_target': 300,
            'method': 'lm',
            'gates.min_coverage': 0.05,
            **(extra or {}),
        }
        return CalibratorNode(
            context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
        )

    return make


@pytest.fixture(scope='session')
def static_marker_msgs():  # type: ignore[no-untyped-def]
    """``static_marker_msgs(sim, frames=range(10)) -> [MarkerObservations]``.

    The static take of a simulated session as the cameras publish it: one message per
    frame and camera (rig order), stamped at 120 Hz (frame f at f * 8_333_333 ns).
    """
    pytest.importorskip('mocap_calib_msgs.msg')
    from mocap_calib.io import messages
    from mocap_calib.ros import conversions as conv

    def make(sim: object, frames: range = range(10)) -> list[object]:
        obs = sim.static.observations  # type: ignore[attr-defined]
        out = []
        for f in frames:
            for ci, c in enumerate(obs.camera_names):
                rows = (obs.frame == f) & (obs.cam_idx == ci)
                fo = messages.FrameObservation(
                    c, f, f * 8_333_333, obs.uv_px[rows], np.full(int(rows.sum()), np.nan),
                    1280, 1024,
                )  # fmt: skip
                out.append(conv.markers_msg(fo))
        return out

    return make


@pytest.fixture
def undrawn_reports(monkeypatch: pytest.MonkeyPatch) -> Callable[[], None]:
    """``undrawn_reports()``: from then on, a calibrator node of this process publishes
    without drawing the calibration's report (five matplotlib figures: more CPU than the
    calibration itself). Its drawing raises, so the node takes its own path for a report
    that failed (a warning; the calibration stays published). For tests that read no
    report; the node's report is tested in test_calibrator_node (``drawn_report``).
    """

    def skip() -> None:
        from mocap_calib.io import live_session

        def not_drawn(*args: object, **kwargs: object) -> NoReturn:
            raise RuntimeError('report not drawn in this test (it reads no report)')

        monkeypatch.setattr(live_session, 'write_report', not_drawn)

    return skip


@pytest.fixture
def no_node_reports(undrawn_reports: Callable[[], None]) -> None:
    """``undrawn_reports()`` from the start of the test: a module of node tests that read
    no report says ``pytestmark = pytest.mark.usefixtures('no_node_reports')``."""
    undrawn_reports()
