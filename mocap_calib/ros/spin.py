"""The one way a node process spins and stops (Jazzy: ``rclpy.init`` is no context manager)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException

from mocap_calib.core.errors import MocapCalibError

__all__ = ['run_node', 'spin_until_shutdown']


def run_node(
    name: str,
    make: Callable[[], Any],
    args: list[str] | None = None,
    executor: Callable[[], Executor] | None = None,
) -> None:
    """A node process: init, construct, spin; a bad parameter exits 1 with one line.

    Args:
        name: the executable's name in the message (``calibrator_node``).
        make: builds the node (after ``rclpy.init``).
        args: the command line (None = ``sys.argv``).
        executor: builds the executor (None = ``rclpy.spin``).

    Raises:
        SystemExit: 1 when the node refused its parameters (printed, no traceback).
    """
    rclpy.init(args=args)
    try:
        node = make()
    except (MocapCalibError, ParameterException) as err:
        print(f'{name}: error: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        raise SystemExit(1) from None
    spin_until_shutdown(node, executor() if executor is not None else None)


def spin_until_shutdown(node: Any, executor: Executor | None = None) -> None:
    """Spin ``node`` until Ctrl-C or an external shutdown, then destroy it and shut down.

    Args:
        node: an initialised node (after ``rclpy.init``).
        executor: e.g. a MultiThreadedExecutor for a node with concurrent callback groups;
            None = ``rclpy.spin``.
    """
    try:
        if executor is None:
            rclpy.spin(node)
        else:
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
        node.destroy_node()
        rclpy.try_shutdown()
