"""The one way a node process spins and stops (Jazzy: ``rclpy.init`` is no context manager)."""

from __future__ import annotations

import contextlib
import faulthandler
import sys
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import uninstall_signal_handlers

from mocap_calib.core import compiled
from mocap_calib.core.errors import MocapCalibError
from mocap_calib.ros.stacks import dump_stacks_on_signal

__all__ = ['EXIT_DUMP_S', 'STOP_WAIT_S', 'run_node', 'spin_until_shutdown']

#: How long a stop waits for the executor's running callbacks (a calibration under way
#: is not cut short: the process exits when it is over), s.
STOP_WAIT_S = 5.0

#: Once the node is destroyed and rclpy shut down, only the interpreter's exit is left
#: (joining the threads); a process still alive this long after writes every thread's
#: stack to stderr (the node's log), so that a stop that hangs says where, s.
EXIT_DUMP_S = 5.0


def run_node(
    name: str,
    make: Callable[[], Any],
    args: list[str] | None = None,
    executor: Callable[[], Executor] | None = None,
) -> None:
    """A node process: init, construct, spin; a bad parameter exits 1 with one line; a
    stop (Ctrl-C, SIGTERM) is :func:`spin_until_shutdown`'s, then rclpy's signal handlers
    are removed and, should the exit hang, every thread's stack is written to stderr
    after :data:`EXIT_DUMP_S`; a stop that hangs before that (in the spin's shutdown)
    writes them on :data:`~mocap_calib.ros.stacks.STACKS_SIGNAL` (the supervisor of
    ``mocap-calib live`` sends it before SIGKILL).

    Args:
        name: the executable's name in the message (``calibrator_node``).
        make: builds the node (after ``rclpy.init``).
        args: the command line (None = ``sys.argv``).
        executor: builds the executor (None = a single-threaded one).

    Raises:
        SystemExit: 1 when the node refused its parameters (printed, no traceback).
    """
    dump_stacks_on_signal()
    compiled.prefer_jit(f"{name}: a node, where the JIT's kernels release the GIL")
    rclpy.init(args=args)
    try:
        node = make()
    except (MocapCalibError, ParameterException) as err:
        print(f'{name}: error: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        raise SystemExit(1) from None
    spin_until_shutdown(node, executor() if executor is not None else None)
    # Only the interpreter's exit is left (joining the threads). rclpy's handlers would
    # take a SIGTERM for one more shutdown request and leave a hung exit to SIGKILL: the
    # defaults again; and should the exit hang, every thread's stack goes to stderr.
    uninstall_signal_handlers()
    with contextlib.suppress(RuntimeError, ValueError, AttributeError, OSError):  # no stderr
        faulthandler.dump_traceback_later(EXIT_DUMP_S, exit=False)


def spin_until_shutdown(node: Any, executor: Executor | None = None) -> None:
    """Spin ``node`` until Ctrl-C or an external shutdown, then stop in order: the
    executor (its running callbacks get :data:`STOP_WAIT_S`), the node, rclpy.

    Args:
        node: an initialised node (after ``rclpy.init``).
        executor: e.g. a MultiThreadedExecutor for a node with concurrent callback groups;
            None = a SingleThreadedExecutor (not rclpy's global one: it is shut down here).
    """
    executor = SingleThreadedExecutor(context=node.context) if executor is None else executor
    try:
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # SIGINT / SIGTERM shut the context down while the executor was between two waits:
        # rclpy then fails to make its next wait set ('the given context is not valid')
        # instead of raising ExternalShutdownException. A stop, not a failure (it made the
        # calibrator exit 1 after a published calibration under 3 CPU hogs); an rcl error
        # while the context is valid propagates.
        if node.context.ok():
            raise
    finally:
        # The executor's worker threads are not daemons and rclpy never shuts a
        # MultiThreadedExecutor down: done here, with its signal guard condition, rather
        # than by the interpreter's exit and the garbage collector.
        executor.shutdown(timeout_sec=STOP_WAIT_S)
        node.destroy_node()
        rclpy.try_shutdown()
