"""Where a node process is stuck: every thread's Python stack on :data:`STACKS_SIGNAL`.

A node asked to stop (SIGINT, then SIGTERM) that does not exit is stuck somewhere: in a
callback, in the executor's shutdown, in a DDS call. SIGKILL ends it and says nothing.
So every node process (:func:`mocap_calib.ros.spin.run_node`, the replay child of
``mocap-calib live``) registers :func:`dump_stacks_on_signal` when it starts, and the
supervisor of ``mocap-calib live`` sends :data:`STACKS_SIGNAL` to a child still running
after SIGTERM, copies the stacks it writes into the log, and only then kills it. An
operator can do the same by hand: ``kill -USR1 PID`` writes the node's stacks to its
stderr and the node goes on.

The handler is :func:`faulthandler.register`'s: it runs in C, in the signal handler, so
it also answers while a thread holds the GIL inside a C call (it then shows the Python
frame that made the call). No ROS import here: the supervisor uses it too.
"""

from __future__ import annotations

import contextlib
import faulthandler
import signal

__all__ = ['STACKS_HEADER', 'STACKS_SIGNAL', 'dump_stacks_on_signal']

#: The signal that makes a node process write every thread's stack to stderr.
STACKS_SIGNAL = signal.SIGUSR1

#: What each thread's stack in that output starts with (``Thread 0x... (most recent call
#: first):``, ``Current thread 0x...``): how the supervisor knows the stacks came.
STACKS_HEADER = '(most recent call first):'


def dump_stacks_on_signal() -> None:
    """From now on, :data:`STACKS_SIGNAL` writes every thread's Python stack to stderr
    (the process goes on). Without a usable stderr (a daemon's closed descriptor) or on a
    platform without the signal, nothing is registered and the process is as before."""
    with contextlib.suppress(AttributeError, RuntimeError, ValueError, OSError):
        faulthandler.register(STACKS_SIGNAL, all_threads=True)
