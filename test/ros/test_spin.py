"""ros.spin: a node process stopped by SIGINT / SIGTERM exits cleanly, whenever it comes."""

from __future__ import annotations

from typing import Any

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy._rclpy_pybind11 import RCLError  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from mocap_calib.ros.spin import spin_until_shutdown  # noqa: E402


class _Executor(SingleThreadedExecutor):
    """Spins as rclpy does when the signal handler shuts the context down between two
    waits: the next wait set fails with RCLError (seen under 3 CPU hogs)."""

    def __init__(self, context: Any, *, shut_down: bool) -> None:
        super().__init__(context=context)
        self.shut_down = shut_down

    def spin(self) -> None:
        if self.shut_down:
            self.context.try_shutdown()
        raise RCLError('failed to initialize wait set: the given context is not valid')


def test_a_shutdown_between_two_waits_is_a_stop(ros_context: Any) -> None:
    node = rclpy.create_node('spun', context=ros_context)
    spin_until_shutdown(node, _Executor(ros_context, shut_down=True))  # no error
    assert not ros_context.ok()


def test_an_rcl_error_while_the_context_is_valid_propagates(ros_context: Any) -> None:
    node = rclpy.create_node('spun', context=ros_context)
    with pytest.raises(RCLError, match='failed to initialize wait set'):
        spin_until_shutdown(node, _Executor(ros_context, shut_down=False))


# A node process whose exit hangs: a thread that is no daemon and never ends (what a
# callback stuck in a non-daemon executor worker does to the interpreter's exit).
_HANGS_AT_EXIT = """
import sys, threading
import rclpy.node
from mocap_calib.ros.spin import run_node

def make():
    node = rclpy.node.Node('exit_hangs')
    threading.Thread(target=threading.Event().wait, name='never ends', daemon=False).start()

    def spinning():
        print('spinning', flush=True)
        timer.cancel()

    timer = node.create_timer(0.01, spinning)
    return node

run_node('exit_hangs', make, sys.argv)
"""


def test_a_process_whose_exit_hangs_shows_its_threads_and_ends_on_sigterm(
    tmp_path: Any,
) -> None:
    """After a stop, rclpy's signal handlers are gone (a SIGTERM ends the process instead
    of being one more shutdown request: before, it ran on until SIGKILL) and the stacks of
    every thread are on stderr once the exit has hung EXIT_DUMP_S."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    err_path = tmp_path / 'stderr.txt'
    with err_path.open('w') as err:
        proc = subprocess.Popen([sys.executable, '-c', _HANGS_AT_EXIT], cwd=root, text=True,
                                stdout=subprocess.PIPE, stderr=err)  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline() == 'spinning\n'
        proc.send_signal(signal.SIGINT)  # a stop: the node goes, the exit hangs
        deadline = time.monotonic() + 60.0  # a bound, not an expectation (5 s idle)
        while 'in wait' not in err_path.read_text() and time.monotonic() < deadline:
            assert proc.poll() is None, err_path.read_text()
            time.sleep(0.1)
        dump = err_path.read_text()  # the main thread joining the one that never ends
        assert dump.count('Thread 0x') >= 2 and 'in _shutdown' in dump, dump
        assert proc.poll() is None  # still hanging: the dump did not end it
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == -signal.SIGTERM, err_path.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
