"""Warn once per cause: what a node does with a stream of bad messages (log, go on)."""

from __future__ import annotations

import re
from typing import Any

__all__ = ['WarnOnce']

_NUMBER = re.compile(r'[-+]?(\d+\.?\d*(e[-+]?\d+)?|nan|inf)')


class WarnOnce:
    """``warn(key, text)`` logs ``text`` as a warning of ``node`` the first time ``key``
    is seen, and is silent for that key afterwards (the counts say how often).

    With ``per_cause``, the key is ``key`` and ``text`` with its numbers masked (one
    warning per kind of fault, whatever frame or value it names), and the warning says
    ``(logged once per cause)``.
    """

    def __init__(self, node: Any, *, per_cause: bool = False) -> None:
        self._node = node
        self._per_cause = per_cause
        self._seen: set[str] = set()

    def __call__(self, key: str, text: str) -> None:
        if self._per_cause:
            key = f'{key}:{_NUMBER.sub("#", text)}'
            text += ' (logged once per cause)'
        if key not in self._seen:
            self._seen.add(key)
            self._node.get_logger().warning(text)
