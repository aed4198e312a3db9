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
