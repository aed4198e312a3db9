"""The main job over real DDS: the nodes as processes, a bag replayed, a service call.

:func:`run_live_demo` starts ``mocap-calib live`` (calibrator, matcher, visualizer and,
for image bags, the detector, each its own process) with a bag replayed into it, on a
DDS domain of its own restricted to this machine; it triggers the calibration through
``/calibrator/calibrate`` from this process, waits for ``/mocap/calibration/status`` to
say ``published`` and stops every process it started, also on Ctrl-C or failure.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml

from mocap_calib.core.errors import CalibrationError, MocapCalibError
from mocap_calib.io.atomic import atomic_write_text

__all__ = ['run_live_demo', 'demo_parameters']

_STOP_TIMEOUT_S = 20.0


def _isolate_dds(config_dir: Path) -> int:
    """Localhost discovery, a domain of our own, the quick-discovery Fast DDS profile."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
    profile = config_dir / 'fastdds.xml'
    if profile.exists():
        os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(profile))
        os.environ.setdefault('FASTDDS_DEFAULT_PROFILES_FILE', str(profile))
    return int(os.environ['ROS_DOMAIN_ID'])


def _trigger_when_ready(
    proc: subprocess.Popen[bytes], log_path: Path, method: str, *, wait_s: float = 120.0
) -> Any:
    """Once the calibrator's service exists, start a full calibration through it; fail at
    once if ``live`` exits meanwhile. One node for both: a second process-local node
    would have to discover the calibrator again (more than 30 s once under 3 CPU hogs).
    A response DDS loses (the server answered before it matched our response reader) is
    made good by the status topic showing the run started
    (:class:`~mocap_calib.ros.service_call.ServiceCaller`).

    Returns:
        A :class:`~mocap_calib.ros.service_call.ServiceAnswer`.
    """
    import rclpy
    from mocap_calib_msgs.srv import StartCalibration
    from rclpy.executors import SingleThreadedExecutor

    from mocap_calib.ros.service_call import ServiceCaller, started_run
    from mocap_calib.ros.status_cli import CALIBRATE_SERVICE, STATUS_TOPIC

    def alive() -> None:
        if proc.poll() is not None:
            tail = log_path.read_text(encoding='utf-8', errors='replace')[-600:].strip()
            raise CalibrationError(f'mocap-calib live exited ({proc.returncode}): {tail}')

    rclpy.init()
    node = rclpy.create_node('mocap_calib_demo_trigger')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        caller = ServiceCaller(node, executor, StartCalibration, CALIBRATE_SERVICE,
                               status_topic=STATUS_TOPIC)  # fmt: skip
        deadline = time.monotonic() + wait_s
        if not caller.wait_ready(wait_s, check=alive):
            raise CalibrationError(
                f'the calibrator did not come up within {wait_s:g} s; see {log_path}'
            )
        try:
            return caller.call(
                StartCalibration.Request(mode='full', method=method),
                timeout_s=max(10.0, deadline - time.monotonic()),
                confirm=started_run('full', STATUS_TOPIC),
                check=alive,
            )
        except CalibrationError:
            raise
        except MocapCalibError as err:
            raise CalibrationError(f'{err}; see {log_path}') from err
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


_INTERRUPTED: list[int] = []


def _raise_interrupt(signum: int, frame: object) -> None:
    """SIGTERM -> KeyboardInterrupt, so that ``finally`` stops the processes we started."""
    _INTERRUPTED.append(signum)
    raise KeyboardInterrupt(f'signal {signum}')


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)  # the supervisor stops its children in order
    try:
        proc.wait(timeout=_STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def demo_parameters(out_dir: Path, wand_frames_target: int) -> dict[str, Any]:
    """The calibrator's ``ros__parameters`` of a demo run: where it writes, how many wand
    frames it collects. (What a replayed recording needs besides, ``mocap-calib live``
    adds itself: :data:`mocap_calib.ros.live.RECORDING_PARAMS`.)"""
    return {
        'calibrator': {
            'ros__parameters': {
                'output_dir': str(out_dir),
                'wand_frames_target': int(wand_frames_target),
            }
        },
    }


def run_live_demo(
    bag: Path,
    out_dir: Path,
    *,
    params: Sequence[Path],
    wand_frames_target: int,
    method: str = '',
    replay_rate: float | None = None,
    timeout_s: float = 300.0,
    say: object = print,
    on_status: Callable[[Any], None] | None = None,
) -> Path:
    """Calibrate ``bag`` through the live graph; returns the published calibration.yaml.

    Args:
        bag: a session bag (static frame first, then the wand).
        out_dir: the calibrator's output directory (also gets ``live.log``).
        params: ``ros__parameters`` files of the rig (e.g. ``config/paper4.yaml``), later
            ones overriding earlier ones.
        wand_frames_target: good wand frames the calibrator collects before optimising.
        method: refinement method ('' = the parameters file's).
        replay_rate: replay speed (1 = recorded timing, 0 = as fast as acknowledged);
            None = ``mocap-calib live``'s default (0 for a bag of images, else 1).
        timeout_s: longest wait for the published result.
        say: prints a line.
        on_status: called with every ``CalibrationStatus`` received while waiting (the
            command shows the state and the wand frames in from it).

    Raises:
        CalibrationError: the service refused, the calibration failed or timed out; the
            message points at ``live.log``.
    """
    from mocap_calib.ros.status_cli import watch_status

    out_dir = Path(out_dir).resolve()
    domain = _isolate_dds(Path(params[0]).resolve().parent)
    override = out_dir / 'live_override.yaml'
    atomic_write_text(
        override,
        yaml.safe_dump(demo_parameters(out_dir, wand_frames_target)),
        keep_previous=False,
    )
    log_path = out_dir / 'live.log'
    cmd = [sys.executable, '-m', 'mocap_calib.cli', 'live']
    for path in (*params, override):
        cmd += ['--params', str(path)]
    cmd += ['--replay', str(bag)]
    if replay_rate is not None:
        cmd += ['--replay-rate', repr(float(replay_rate))]
    emit = say if callable(say) else print
    emit(
        f'live: detector/matcher/calibrator processes on ROS_DOMAIN_ID={domain} (localhost), '
        f'replaying {bag}; log in {log_path}'
    )
    with open(log_path, 'wb') as log:
        from mocap_calib.ros.live import _set_pdeathsig

        # Its own session (a terminal's Ctrl-C reaches us, and we stop it in order); the
        # kernel sends it SIGTERM should this process die without stopping it.
        proc = subprocess.Popen(
            cmd,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_set_pdeathsig if sys.platform.startswith('linux') else None,
        )
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            answer = _trigger_when_ready(proc, log_path, method)
            if answer.response is None:  # lost by DDS; the status showed the run started
                emit(f'live: /calibrator/calibrate -> started ({answer.note})')
            else:
                response = answer.response
                emit(f'live: /calibrator/calibrate -> success={response.success}: '
                     f'{response.message}')  # fmt: skip
                if not response.success:
                    raise CalibrationError(f'the calibrator refused to start: {response.message}')
            with open(os.devnull, 'w') as quiet:
                rc = watch_status(
                    until=('published',),
                    timeout_s=timeout_s,
                    out=quiet,
                    live=False,
                    on_status=on_status,
                    raise_interrupt=True,  # Ctrl-C: 'interrupted', not 'no calibration'
                )
            if _INTERRUPTED:
                raise KeyboardInterrupt('interrupted before a calibration was published')
            if rc != 0 or not (out_dir / 'calibration.yaml').exists():
                raise CalibrationError(
                    f'no published calibration within {timeout_s:g} s (or it failed a gate); '
                    f'see {log_path}'
                )
        finally:
            _stop(proc)
            signal.signal(signal.SIGTERM, previous)
    emit(f'live: published; every process stopped (exit {proc.returncode})')
    return out_dir / 'calibration.yaml'
