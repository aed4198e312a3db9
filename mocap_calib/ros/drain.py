"""Take the messages already queued on a node's subscriptions in one executor wake-up.

rclpy's executors rebuild their wait set and wrap each callback in a task for every
message they hand over: 0.5-1.5 ms of Python per message on our 2-core machine, more than
the matching itself at 4 cameras x 240 Hz (960 messages/s). A callback that, once given
one message, also takes what waits on its sibling subscriptions (:class:`Drain`) pays
that once per wake-up, however many messages came meanwhile: the busier the node, the
more each wake-up serves, so it keeps up where one message per wake-up fell behind and
the subscription queues overflowed. A subscription whose queue was emptied this way is
still flagged ready in the executor's current wait set; its take then finds nothing and
rclpy skips the callback.

The order stays each subscription's own order (all a node needs of the per-camera
streams); across subscriptions, the messages are taken in turns, one from each.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

__all__ = ['take_one', 'Drain']

#: Messages taken at most per wake-up (then the executor runs its timers and the rest).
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
    """Callbacks that take every message queued on a group of subscriptions.

    ``callback(index)`` gives the subscription callback of member ``index``: it handles
    its message with ``handle(index, msg)``, then takes the members' queued messages in
    turns (at most :data:`MAX_PER_WAKE`) and handles each the same way. Register the
    members with :meth:`add` once they are created.

    Args:
        handle: ``(member index, message)`` -> None; called once per message taken.
    """

    def __init__(self, handle: Callable[[int, Any], None]) -> None:
        self._handle = handle
        self._subs: list[Any] = []
        self._busy = False

    def add(self, subscription: Any) -> None:
        """Member ``len(members)``: a subscription whose callback is ``callback(index)``."""
        self._subs.append(subscription)

    @property
    def members(self) -> Sequence[Any]:
        """The subscriptions, in index order."""
        return tuple(self._subs)

    def callback(self, index: int) -> Callable[[Any], None]:
        """The subscription callback of member ``index``."""

        def on_message(msg: Any) -> None:
            self._handle(index, msg)
            if self._busy:  # a callback re-entered from handle (never from the executor)
                return
            self._busy = True
            try:
                self.take_queued()
            finally:
                self._busy = False

        return on_message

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
