"""Take every message already queued on a group of subscriptions, in turns.

rclpy's executors rebuild their wait set and wrap each callback in a task for every
message they hand over: 0.5-1.5 ms of Python per message on our 2-core machine, more than
the matching itself at 4 cameras x 240 Hz (960 messages/s). The intake thread of a node
(:class:`~mocap_calib.ros.intake.Intake`) instead wakes once for whatever came, and a
:class:`Drain` takes all of it: the busier the node, the more each wake-up serves, so it
keeps up where one message per wake-up fell behind and the subscription queues
overflowed.

The order stays each subscription's own order (all a node needs of the per-camera
streams); across subscriptions, the messages are taken in turns, one from each.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

__all__ = ['take_one', 'Drain']

#: Messages taken at most per wake-up (then the thread checks the context and waits again).
MAX_PER_WAKE = 256


def take_one(subscription: Any) -> Any | None:
    """The next message queued on ``subscription``, or None (nothing queued, or the
    subscription was destroyed)."""
    try:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    except Exception:  # InvalidHandle: destroyed while the node stops
        return None
    return None if taken is None else taken[0]


class Drain:
    """Takes every message queued on a group of subscriptions (its members).

    :meth:`take_queued` takes the members' queued messages in turns (at most
    :data:`MAX_PER_WAKE`) and handles each with ``handle(index, msg)``. Register the
    members with :meth:`add` once they are created.

    Args:
        handle: ``(member index, message)`` -> None; called once per message taken.
    """

    def __init__(self, handle: Callable[[int, Any], None]) -> None:
        self._handle = handle
        self._subs: list[Any] = []

    def add(self, subscription: Any) -> None:
        """Member ``len(members)``: a subscription whose messages :meth:`take_queued` takes."""
        self._subs.append(subscription)

    @property
    def members(self) -> Sequence[Any]:
        """The subscriptions, in index order."""
        return tuple(self._subs)

    def take_queued(self) -> int:
        """Handle what the members queued, in turns (at most :data:`MAX_PER_WAKE`);
        returns how many messages."""
        taken = 0
        while taken < MAX_PER_WAKE:
            more = 0
            for k, sub in enumerate(self._subs):
                msg = take_one(sub)
                if msg is not None:
                    self._handle(k, msg)
                    more += 1
            if not more:
                break
            taken += more
        return taken
