"""Operator clients of the calibrator: ``mocap-calib status``, ``trigger`` and ``cancel``.

``status`` subscribes ``/mocap/calibration/status`` (``CalibrationStatus``, published at
2 Hz by the calibrator) and shows it as a table: the state, per camera the static-frame
count and the wand samples with a progress bar, the image coverage and whether the
camera has what its gates ask for (``short`` / ``done``), the live wand-length error, and
each camera's image-coverage grid. On a terminal the table is redrawn in place; otherwise
a new table is printed whenever it changes. ``trigger`` and ``cancel`` call
``/calibrator/calibrate`` (``StartCalibration``) and ``/calibrator/cancel`` from a
process of their own.

:func:`render_status` is pure: it formats anything with the ``CalibrationStatus`` field
names (the message itself, or a :class:`~mocap_calib.core.session.StatusSnapshot`).
"""

from __future__ import annotations

import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TextIO

from mocap_calib.core.errors import ConfigError, MocapCalibError
from mocap_calib.core.session import MODES, State

__all__ = [
    'STATUS_TOPIC',
    'CALIBRATE_SERVICE',
    'CANCEL_SERVICE',
    'bar',
    'render_status',
    'GRID_CHARS',
    'coverage_grids',
    'frame_counters',
    'TriggerRequest',
    'call_trigger',
    'call_cancel',
    'watch_status',
]

STATUS_TOPIC = '/mocap/calibration/status'
CALIBRATE_SERVICE = '/calibrator/calibrate'
CANCEL_SERVICE = '/calibrator/cancel'
STATE_NAMES = tuple(s.name.lower() for s in State)
_CLEAR = '\x1b[H\x1b[2J'


def bar(fraction: float, width: int = 20) -> str:
    """``[#######.............]`` for a fraction in [0, 1] (clipped; NaN = empty)."""
    f = 0.0 if not math.isfinite(fraction) else min(1.0, max(0.0, fraction))
    n = int(round(f * width))
    return '[' + '#' * n + '.' * (width - n) + ']'


def _state_name(status: Any) -> str:
    try:
        return State(int(status.state)).name.lower()
    except ValueError:
        return f'state {int(status.state)}'


def render_status(status: Any, *, width: int = 20) -> str:
    """The status table as text (no trailing newline).

    Per-camera bars: while capturing the static frame, frames of the still frame against
    the target (``progress`` is the slowest camera's share of it); while collecting the
    wand, wand samples against two per target frame (both wand markers seen). Coverage is
    the fraction of the image cells the wand has visited (the gate quantity); the
    ``gates`` column turns from ``short`` to ``done`` once the camera has the samples and
    the coverage its quality gates ask for. Below the table, each camera's coverage grid
    (:func:`coverage_grids`).
    """
    state = _state_name(status)
    names = list(status.camera_names)
    static = list(status.static_marker_counts)
    wand = list(status.wand_sample_counts)
    cover = list(status.coverage_fraction)
    target = int(status.wand_frames_target)
    progress = float(status.progress)
    min_samples = int(getattr(status, 'min_samples_per_camera', 0))
    min_cover = float(getattr(status, 'min_coverage', 0.0))
    mode = f' ({status.mode})' if status.mode else ''
    lines = [
        f'calibrator: {state}{mode}   {bar(progress, width)} {100 * progress:5.1f} %',
        f'wand frames: {int(status.wand_frames)} / {target}',
    ]
    static_target = 0.0
    if state == 'capturing_static' and progress > 0 and static:
        static_target = min(static) / progress
    name_w = max([6, *(len(n) for n in names)])
    received = list(getattr(status, 'frames_received', []) or [])
    dropped = list(getattr(status, 'frames_dropped', []) or [])
    late = list(getattr(status, 'frames_late', []) or [])
    counters = len(received) == len(dropped) == len(late) == len(names) and bool(names)
    gates = f'gates (>= {min_samples} samples, >= {100 * min_cover:.0f} %)'
    gate_w = max(len(gates), len('short: samples, coverage')) if counters else 0
    lines.append(f'{"camera":<{name_w}}  static  wand samples{"":{width - 2}}  coverage  '
                 f'{gates:<{gate_w}}'
                 + ('  received dropped late' if counters else ''))  # fmt: skip
    for i, name in enumerate(names):
        s = static[i] if i < len(static) else 0
        w = wand[i] if i < len(wand) else 0
        c = float(cover[i]) if i < len(cover) else 0.0
        if state == 'capturing_static':
            share = s / static_target if static_target > 0 else 0.0
        else:
            share = w / (2 * target) if target else 0.0
        short = [what for what, ok in (('samples', w >= max(1, min_samples)),
                                       ('coverage', c >= min_cover)) if not ok]  # fmt: skip
        gate = 'done' if not short else 'short: ' + ', '.join(short)
        line = (f'{name:<{name_w}}  {s:6d}  {w:6d} {bar(share, width)}  {100 * c:6.1f} %  '
                f'{gate:<{gate_w}}')  # fmt: skip
        if counters:  # the matcher's: frames of this camera received, refused, late
            line += f'  {int(received[i]):8d} {int(dropped[i]):7d} {int(late[i]):4d}'
        lines.append(line)
    err = float(status.live_wand_length_error_mm)
    lines.append('live wand-length error: ' + (f'{err:.3f} mm' if math.isfinite(err) else 'n/a'))
    for e in getattr(status, 'last_errors', []) or []:
        lines.append(
            f'  {e.name}: mean {e.mean:.3f} {e.unit}, sd {e.sd:.3f}, max {e.max:.3f} ({e.count})'
        )
    grids = coverage_grids(status)
    if grids:
        lines.append(grids)
    stall = str(getattr(status, 'stall', '') or '')
    if stall:
        lines.append(f'STALLED: {stall}')
    if status.message:
        lines.append(f'message: {status.message}')
    return '\n'.join(lines)


def frame_counters(shown: str, cameras: int) -> dict[str, tuple[int, int, int]]:
    """Per camera the matcher's frames received, dropped and late, read back from the
    last table of :func:`render_status` in ``shown`` (what ``mocap-calib status``
    printed; for scripts and benchmarks).

    Args:
        shown: the status output, one or more tables.
        cameras: how many camera rows follow the table's header.

    Raises:
        MocapCalibError: no table with the counter columns in ``shown``.
    """
    headers = list(re.finditer(r'^camera +static.* received dropped late$', shown, re.M))
    if not headers:
        raise MocapCalibError('no status table with frame counters in the output')
    rows = shown[headers[-1].start() :].splitlines()[1 : cameras + 1]
    counters = {}
    for row in rows:
        name, *_, received, dropped, late = row.split()
        counters[name] = (int(received), int(dropped), int(late))
    return counters


#: Characters of a coverage-grid cell by wand observations: none, 1-9, 10 or more.
GRID_CHARS = ('.', '+', '#')


def coverage_grids(status: Any, *, line_width: int = 80) -> str:
    """Each camera's image-coverage grid as text, side by side ('' without grids).

    One character per image cell, as the camera sees the image (top row first): ``.`` no
    wand observation, ``+`` 1-9, ``#`` 10 or more; the share of visited cells is the
    coverage of the table. Cameras wrap onto further blocks beyond ``line_width``.
    """
    cols = int(getattr(status, 'coverage_cols', 0))
    rows = int(getattr(status, 'coverage_rows', 0))
    cells = list(getattr(status, 'coverage_cells', []))
    names = list(status.camera_names)
    if not (cols and rows and names) or len(cells) != cols * rows * len(names):
        return ''
    cell_w = max([cols, *(len(n) for n in names)]) + 2
    per_block = max(1, line_width // cell_w)
    lines = [f'coverage ({cols} x {rows} image cells; wand observations: '
             f'{GRID_CHARS[0]} none, {GRID_CHARS[1]} 1-9, {GRID_CHARS[2]} 10+)']  # fmt: skip
    for first in range(0, len(names), per_block):
        block = range(first, min(first + per_block, len(names)))
        lines.append(''.join(f'{names[i]:<{cell_w}}' for i in block).rstrip())
        for r in range(rows):
            row = []
            for i in block:
                counts = cells[(i * rows + r) * cols : (i * rows + r + 1) * cols]
                row.append(''.join(GRID_CHARS[0 if n == 0 else 1 if n < 10 else 2]
                                   for n in counts).ljust(cell_w))  # fmt: skip
            lines.append(''.join(row).rstrip())
    return '\n'.join(lines)


@dataclass(frozen=True, slots=True)
class TriggerRequest:
    """A ``StartCalibration`` request (0 / '' = the calibrator's configured value).

    Attributes:
        mode: ``full``, ``refine``, ``static-only`` or ``wand-only``.
        wand_length_mm: nominal wand length, mm.
        target_wand_frames: good wand frames to collect.
        method: refinement method name.
    """

    mode: str = 'full'
    wand_length_mm: float = 0.0
    target_wand_frames: int = 0
    method: str = ''

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f'mode: unknown {self.mode!r}; choose one of {list(MODES)}')
        if not (math.isfinite(self.wand_length_mm) and 0.0 <= self.wand_length_mm <= 10_000):
            raise ConfigError(
                f'wand length must be in (0, 10000] mm or 0, got {self.wand_length_mm}'
            )
        if self.target_wand_frames and not 20 <= self.target_wand_frames <= 1_000_000:
            raise ConfigError(
                f'target wand frames must be in [20, 1000000] or 0, got {self.target_wand_frames}'
            )


def _call(
    srv_type: Any,
    name: str,
    fill: Callable[[Any], None],
    timeout_s: float,
    confirm: Callable[[str], Any],
) -> Any:
    """Call a service of the calibrator from a node of its own (``mocap-calib trigger`` /
    ``cancel``); a response DDS lost is made good by the status topic's proof that the
    call took effect (:class:`~mocap_calib.ros.service_call.ServiceCaller`).

    Returns:
        A :class:`~mocap_calib.ros.service_call.ServiceAnswer`.

    Raises:
        MocapCalibError: the service is not there, or neither an answer nor a proof came.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mocap_calib.ros.service_call import ServiceCaller

    rclpy.init()
    node = rclpy.create_node('mocap_calib_client')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        t0 = time.monotonic()
        caller = ServiceCaller(node, executor, srv_type, name, status_topic=STATUS_TOPIC)
        if not caller.wait_ready(timeout_s):
            raise MocapCalibError(
                f'service {name} not available after {timeout_s:g} s (is the calibrator '
                'running, with the same ROS_DOMAIN_ID and discovery range?)'
            )
        request = srv_type.Request()
        fill(request)
        left = max(1.0, timeout_s - (time.monotonic() - t0))
        return caller.call(request, timeout_s=left, confirm=confirm(STATUS_TOPIC))
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def call_trigger(request: TriggerRequest, *, timeout_s: float = 10.0) -> Any:
    """Call ``/calibrator/calibrate``; returns a
    :class:`~mocap_calib.ros.service_call.ServiceAnswer` (its ``response``: ``success``,
    ``message``, calibration id; None with a ``note`` when the response was lost and the
    status showed the run started)."""
    from mocap_calib_msgs.srv import StartCalibration

    from mocap_calib.ros.service_call import started_run

    def fill(r: Any) -> None:
        r.mode = request.mode
        r.wand_length_mm = float(request.wand_length_mm)
        r.target_wand_frames = int(request.target_wand_frames)
        r.method = request.method

    return _call(StartCalibration, CALIBRATE_SERVICE, fill, timeout_s,
                 lambda topic: started_run(request.mode, topic))  # fmt: skip


def call_cancel(*, timeout_s: float = 10.0) -> Any:
    """Call ``/calibrator/cancel``; returns a
    :class:`~mocap_calib.ros.service_call.ServiceAnswer` (its ``response``: ``success``,
    ``message``; None with a ``note`` when the status showed the run cancelled)."""
    from mocap_calib_msgs.srv import CancelCalibration

    from mocap_calib.ros.service_call import cancelled_run

    return _call(CancelCalibration, CANCEL_SERVICE, lambda r: None, timeout_s, cancelled_run)


#: How long ``status`` waits to discover a publisher of the status topic before it says
#: there is no calibrator, s (DDS discovery on a busy machine takes a second or two).
NO_CALIBRATOR_S = 5.0


def _no_calibrator() -> str:
    import os

    domain = os.environ.get('ROS_DOMAIN_ID', '0 (default)')
    scope = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET (default)')
    return (
        f'no calibrator on the graph: nothing publishes {STATUS_TOPIC} after '
        f'{NO_CALIBRATOR_S:g} s (ROS_DOMAIN_ID={domain}, discovery {scope}); start one with '
        '`mocap-calib live` or `ros2 launch mocap_calib calibration.launch.py`'
    )


def watch_status(
    *,
    once: bool = False,
    until: Sequence[str] = (),
    timeout_s: float | None = None,
    out: TextIO | None = None,
    live: bool | None = None,
    on_status: Callable[[Any], None] | None = None,
    raise_interrupt: bool = False,
) -> int:
    """Show the calibrator's status (the ``mocap-calib status`` command).

    Args:
        once: print the first status received and return; when nothing publishes the
            status topic :data:`NO_CALIBRATOR_S` after start, say so and return 1.
        until: return once the state is one of these names (e.g. ``published``); a
            ``failed`` state not in the list returns 1.
        timeout_s: give up after this long (1 is returned); None waits forever.
        out: output stream (default stdout).
        live: redraw in place (default: when ``out`` is a terminal).
        on_status: called with every status message received (e.g. to show progress).
        raise_interrupt: let a Ctrl-C (KeyboardInterrupt) through to the caller, which
            must not take it for a state reached (the demo); by default it ends the watch.

    Returns:
        0 when done (``once``, a state of ``until`` reached, or Ctrl-C), 1 on timeout, an
        unexpected ``failed`` state, or no calibrator on the graph (``once``).

    Raises:
        ConfigError: an unknown state name in ``until``.
    """
    bad = [s for s in until if s not in STATE_NAMES]
    if bad:
        raise ConfigError(f'unknown state(s) {bad}; states are {list(STATE_NAMES)}')
    out = out or sys.stdout
    live = out.isatty() if live is None else live

    import rclpy
    from mocap_calib_msgs.msg import CalibrationStatus
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = rclpy.create_node('mocap_calib_status')
    latest: list[Any] = []
    node.create_subscription(CalibrationStatus, STATUS_TOPIC, latest.append, 10)
    t0 = time.monotonic()
    deadline = None if timeout_s is None else t0 + timeout_s
    shown = ''
    try:
        while True:
            if once and not latest and time.monotonic() - t0 >= NO_CALIBRATOR_S:
                if node.count_publishers(STATUS_TOPIC) == 0:
                    print(_no_calibrator(), file=sys.stderr)
                    return 1
            if deadline is not None and time.monotonic() > deadline:
                what = f'state {"/".join(until)}' if until else 'a status'
                print(f'no {what} on {STATUS_TOPIC} within {timeout_s:g} s'
                      + (f' (last: {_state_name(latest[-1])})' if latest else ''),
                      file=sys.stderr)  # fmt: skip
                return 1
            rclpy.spin_once(node, timeout_sec=0.1)
            if not latest:
                continue
            msg = latest[-1]
            del latest[:-1]
            if on_status is not None:
                on_status(msg)
            text = render_status(msg)
            if text != shown:
                print((_CLEAR if live else '') + text + ('' if live else '\n'), file=out,
                      flush=True)  # fmt: skip
                shown = text
            state = _state_name(msg)
            if once or state in until:
                return 0
            if until and state == 'failed':
                print(f'calibration failed: {msg.message}', file=sys.stderr)
                return 1
    except (KeyboardInterrupt, ExternalShutdownException) as exc:
        if raise_interrupt:
            raise KeyboardInterrupt(f'interrupted while waiting on {STATUS_TOPIC}') from exc
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
