"""Shared scaffolding of the node benchmarks: spin nodes in threads, publish at a rate."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from rclpy.executors import SingleThreadedExecutor


def run_paced(
    context: Any,
    nodes: Sequence[Any],
    *,
    ready: Callable[[], bool],
    publish: Callable[[int], None],
    n_frames: int,
    rate_hz: float,
    done: Callable[[], bool],
    drain_s: float = 5.0,
    cpu_s: list[float] | None = None,
) -> float:
    """Spin every node in its own thread, wait for ``ready``, call ``publish(i)`` at
    ``rate_hz`` against absolute deadlines, then wait (at most ``drain_s``) for ``done``.

    ``cpu_s``, when given, receives each node's CPU seconds over the publishing and the
    drain (``time.thread_time`` of its spin thread: its callbacks, the executor's own
    work; the machine's other processes do not count), in ``nodes`` order.

    Returns:
        Seconds the publishing took.
    """
    stop = threading.Event()
    executors = []
    for n in nodes:
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(n)
        executors.append(ex)

    started = threading.Event()
    used = [0.0] * len(executors)

    def spin(k: int, ex: SingleThreadedExecutor) -> None:
        while not started.is_set() and not stop.is_set():
            ex.spin_once(timeout_sec=0.01)
        c0 = time.thread_time()
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.01)
        used[k] = time.thread_time() - c0

    threads = [
        threading.Thread(target=spin, args=(k, ex), daemon=True) for k, ex in enumerate(executors)
    ]
    for t in threads:
        t.start()
    try:
        deadline = time.monotonic() + 10.0
        while not ready() and time.monotonic() < deadline:
            time.sleep(0.01)
        period = 1.0 / rate_hz
        started.set()
        t0 = time.monotonic()
        for i in range(n_frames):
            delay = t0 + i * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            publish(i)
        elapsed = time.monotonic() - t0
        deadline = time.monotonic() + drain_s
        while not done() and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        stop.set()
        for t in threads:
            t.join()
    if cpu_s is not None:
        cpu_s[:] = used
    return elapsed
