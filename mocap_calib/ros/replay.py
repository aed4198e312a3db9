"""Replay a rosbag2 MCAP bag into the live ROS graph (``mocap-calib replay``).

What ``ros2 bag play`` does, for a venv without rosbag2: every message is published as the
CDR bytes stored in the bag (``Publisher.publish(bytes)`` hands them to
``rcl_publish_serialized_message``; nothing is deserialized), at the recorded log-time
spacing divided by ``rate`` (``rate=0``: as fast as possible). Each publisher offers the
QoS recorded in the bag (reliability, durability) with a keep-last depth of at least
``qos_depth``. The bag is streamed chunk by chunk (constant memory); timing is kept
against absolute deadlines, so a slow read of one chunk delays at most the messages
right after it and the schedule catches up.

Paced by acknowledgements (``paced_by``): the replay keeps at most ``window`` messages on
the way to each named node on each topic, counted from what the nodes say they took on
``/mocap/progress`` (:mod:`mocap_calib.ros.progress`), between nodes too (the matcher's
``/mocap/matched`` to the calibrator). A node that falls behind (a loaded machine) makes
the replay wait instead of overflowing its queue: every message arrives, whatever the
load, and the recorded timing is kept whenever the nodes keep up. A node silent for
:data:`STALL_WARN_S` while messages wait is named in a warning (and again every time).
A message truly lost on the way (a host gone, a node that dropped it) would hold the
window for ever: once a node has taken none of its messages for ``paced_timeout_s``, they
are counted lost, named in a warning (node, topic, the oldest one's number and log time)
and in :attr:`ReplayStats.paced_lost`, and the replay goes on.

Header stamps inside the messages are left as recorded (also when looping).
"""

from __future__ import annotations

import importlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from mocap_calib.core.errors import BagError, ConfigError, MocapCalibError
from mocap_calib.io.bags.format import QosSpec
from mocap_calib.io.bags.reader import BagReader
from mocap_calib.ros.progress import AckWindow, progress_from_msg

__all__ = [
    'ReplayConfig',
    'ReplayStats',
    'BagReplayer',
    'message_class',
    'qos_profile',
    'run_replay',
]

log = logging.getLogger(__name__)

#: Longest wait for a slow subscriber's acknowledgements at rate 0, s.
ACK_WAIT_S = 120.0
#: A paced replay that has waited this long for a node warns, naming it, s.
STALL_WARN_S = 10.0


@dataclass(frozen=True, slots=True)
class ReplayConfig:
    """How to replay a bag.

    Attributes:
        rate: time scale: 1 = recorded speed, 2 = twice as fast, 0 = as fast as possible.
        topics: topic names or shell patterns to replay (each must be in the bag); None
            replays every topic.
        loop: start again from the beginning at the end (until stopped).
        wait_for_subscribers: before the first message, wait until every replayed topic
            (or every topic of ``wait_topics``) has at least this many matched
            subscriptions; 0 starts at once.
        wait_topics: topics the wait applies to (names or patterns); None = all replayed.
        wait_timeout_s: give up waiting after this long (an error naming the topics).
        qos_depth: minimum keep-last depth of the publishers (messages).
        paced_by: names of nodes whose ``/mocap/progress`` paces the replay (see the
            module doc); the replay waits (up to ``wait_timeout_s``) for the first progress
            of each before it starts. Empty: not paced.
        window: messages allowed on the way per node and topic when paced (below the
            subscribers' queue depth).
        paced_timeout_s: paced: a node that takes none of the messages waiting for it
            this long, s: they are counted lost (a warning names them) and the replay goes
            on, instead of waiting for ever.
    """

    rate: float = 1.0
    topics: tuple[str, ...] | None = None
    loop: bool = False
    wait_for_subscribers: int = 0
    wait_topics: tuple[str, ...] | None = None
    wait_timeout_s: float = 10.0
    qos_depth: int = 100
    paced_by: tuple[str, ...] = ()
    window: int = 50
    paced_timeout_s: float = 60.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate >= 0.0):
            raise ConfigError(
                f'replay rate must be >= 0 (0 = as fast as possible), got {self.rate}'
            )
        if self.wait_for_subscribers < 0:
            raise ConfigError(
                f'wait_for_subscribers must be >= 0, got {self.wait_for_subscribers}'
            )
        if not (math.isfinite(self.wait_timeout_s) and self.wait_timeout_s > 0.0):
            raise ConfigError(f'wait_timeout_s must be > 0, got {self.wait_timeout_s}')
        if not 1 <= self.qos_depth <= 100_000:
            raise ConfigError(f'qos_depth must be in [1, 100000], got {self.qos_depth}')
        if not (math.isfinite(self.paced_timeout_s) and self.paced_timeout_s > 0.0):
            raise ConfigError(f'paced_timeout_s must be > 0, got {self.paced_timeout_s}')
        if not 1 <= self.window <= 100_000:
            raise ConfigError(f'window must be in [1, 100000], got {self.window}')
        object.__setattr__(self, 'paced_by', tuple(self.paced_by))
        if not all(isinstance(n, str) and n for n in self.paced_by):
            raise ConfigError(f'paced_by: node names must be non-empty, got {self.paced_by}')
        for name in ('topics', 'wait_topics'):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(value))


@dataclass(frozen=True, slots=True)
class ReplayStats:
    """What a replay did.

    Attributes:
        messages: messages published.
        per_topic: messages published per topic.
        loops: passes over the bag completed.
        wall_s: wall time from the first to the last publication, s.
        bag_s: recorded log-time span replayed (summed over loops), s.
        max_lateness_s: largest delay of a publication behind its deadline, s (0 at
            rate 0).
        stopped: the replay was stopped before the end.
        paced_wait_s: time spent waiting for paced nodes to take their messages, s.
        paced_lost: ``'node topic'`` -> messages given up as lost after
            ``paced_timeout_s`` (empty: none).
    """

    messages: int
    per_topic: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    loops: int = 0
    wall_s: float = 0.0
    bag_s: float = 0.0
    max_lateness_s: float = 0.0
    stopped: bool = False
    paced_wait_s: float = 0.0
    paced_lost: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name`` (imported from ``pkg.msg``).

    Raises:
        BagError: the type name is malformed or its package is not installed.
    """
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise BagError(f'message type {msgtype!r}: expected pkg/msg/Name')
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
        return getattr(module, name)
    except (ImportError, AttributeError) as err:
        raise BagError(
            f'message type {msgtype!r} is not installed in this ROS environment ({err}); '
            f'build or source the package {pkg!r}'
        ) from err


def qos_profile(offered: Sequence[QosSpec], *, min_depth: int) -> Any:
    """rclpy QoS to publish a recorded topic with.

    As rosbag2 adapts its offers to the recorded ones: reliable (transient-local) only
    when every recorded publisher offered it; keep-last with the recorded depth, at
    least ``min_depth``.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = bool(offered) and all(q.reliability == 'reliable' for q in offered)
    if not offered:
        reliable = True  # rosbag2's default offer
    latched = bool(offered) and all(q.durability == 'transient_local' for q in offered)
    depth = max([min_depth, *(q.depth for q in offered if q.history == 'keep_last')])
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE),
    )


class BagReplayer:
    """Publishers for the topics of a bag, and the replay loop.

    Creating it opens the bag once (topics, types, QoS) and creates one publisher per
    replayed topic on ``node``; :meth:`run` streams the bag.

    Args:
        node: the rclpy node that owns the publishers.
        bag: bag directory or ``.mcap`` file.
        config: replay options.

    Raises:
        BagError: the bag cannot be read, lacks a requested topic, or a type is not
            installed (see :func:`message_class`).
    """

    def __init__(self, node: Any, bag: Path | str, config: ReplayConfig | None = None) -> None:
        self.node = node
        self.bag = Path(bag)
        self.config = config or ReplayConfig()
        with BagReader(self.bag, topics=self.config.topics) as reader:
            info = reader.info
        selected = self._matching(info, self.config.topics)
        self._topics = {t.name: t for t in info.topics if t.name in selected}
        self.publishers: dict[str, Any] = {}
        try:
            for name, topic in self._topics.items():
                cls = message_class(topic.msgtype)
                qos = qos_profile(topic.qos, min_depth=self.config.qos_depth)
                self.publishers[name] = node.create_publisher(cls, name, qos)
        except BaseException:
            self.destroy()
            raise
        self.published = 0
        """Messages published so far (readable from another thread)."""
        self.window: AckWindow | None = None
        """The acknowledgement bookkeeping of a paced replay (None when not paced)."""
        self._executor: Any = None
        self._end_pub: Any = None
        self._log_times: dict[str, dict[int, int]] = {}
        """Paced: per topic, message number (1-based) -> log time, ns, of the latest
        ``window + qos_depth`` published (to name a message given up as lost)."""
        if self.config.paced_by:
            from rclpy.executors import SingleThreadedExecutor

            from mocap_calib.ros.progress import PROGRESS_TOPIC, progress_qos

            self.window = AckWindow(self.config.paced_by, window=self.config.window)
            window = self.window
            from std_msgs.msg import String

            from mocap_calib.ros.progress import REPLAY_END_TOPIC

            self._end_pub = node.create_publisher(String, REPLAY_END_TOPIC, 10)
            node.create_subscription(
                _progress_msg(), PROGRESS_TOPIC,
                lambda m: window.update(progress_from_msg(m)), progress_qos(),
            )  # fmt: skip
            self._executor = SingleThreadedExecutor(context=node.context)
            self._executor.add_node(node)

    @staticmethod
    def _matching(info: Any, patterns: Sequence[str] | None) -> list[str]:
        import fnmatch

        names = [t.name for t in info.topics]
        if not patterns:
            return names
        return [n for n in names if any(fnmatch.fnmatchcase(n, p) for p in patterns)]

    def destroy(self) -> None:
        """Destroy the publishers."""
        for pub in self.publishers.values():
            self.node.destroy_publisher(pub)
        self.publishers.clear()
        if self._end_pub is not None:
            self.node.destroy_publisher(self._end_pub)
            self._end_pub = None
        if self._executor is not None:
            self._executor.remove_node(self.node)
            self._executor.shutdown()
            self._executor = None

    def spin_once(self, timeout_s: float) -> None:
        """Handle the node's callbacks for up to ``timeout_s`` (a paced replay's own
        executor; else the global one, as ``rclpy.spin_once``)."""
        if self._executor is not None:
            self._executor.spin_once(timeout_sec=timeout_s)
        else:
            import rclpy

            rclpy.spin_once(self.node, timeout_sec=timeout_s)

    def _wait_for_progress(self, stop: threading.Event) -> bool:
        """Until every paced node has said what it took (False: stopped).

        Raises:
            MocapCalibError: ``wait_timeout_s`` passed; names the silent nodes.
        """
        window = self.window
        if window is None:
            return True
        deadline = time.monotonic() + self.config.wait_timeout_s
        while window.missing:
            if stop.is_set():
                return False
            if time.monotonic() >= deadline:
                from mocap_calib.ros.progress import PROGRESS_TOPIC

                raise MocapCalibError(
                    f'{self.bag}: no {PROGRESS_TOPIC} from {list(window.missing)} within '
                    f'{self.config.wait_timeout_s:g} s: the replay is paced by these nodes '
                    '(are they running, on the same ROS_DOMAIN_ID?)'
                )
            self.spin_once(0.05)
        return True

    def _wait_paced(self, counts: Mapping[str, int], stop: threading.Event) -> float:
        """Until no paced node has ``window`` messages on the way (see the module doc).

        Returns:
            Seconds waited; -1 when ``stop`` was set while waiting.
        """
        window = self.window
        if window is None:
            return 0.0
        blocked = window.blocked(counts)  # on the latest progress heard (spun only here)
        if not blocked:
            return 0.0
        t0 = time.monotonic()
        warning = ('%s: waiting %.0f s for %s to take their messages (the replay is paced by '
                   'them; a node that stopped or hangs holds it)')  # fmt: skip
        if not self._wait_taken(lambda: window.blocked(counts), counts, stop, t0, warning):
            return -1.0
        return time.monotonic() - t0

    def _drain(
        self, counts: Mapping[str, int], stop: threading.Event, *, extra: Any = None
    ) -> float:
        """At the end: until the subscribers acknowledged every message and every paced
        node took all that is on the way to it (:meth:`AckWindow.drained`).

        Returning earlier lost the tail of a replay whose nodes lagged (the process ends
        and its writers with it): the last up to ``window`` messages per topic never
        reached a lagging node, and a take the recording says ended never ended.

        Returns:
            Seconds waited; -1 when ``stop`` was set while waiting.
        """
        t0 = time.monotonic()
        from rclpy.duration import Duration

        step = Duration(seconds=0.2)
        pubs = [(t, p) for t, p in self.publishers.items() if counts.get(t)]
        if extra is not None:
            pubs.append((extra.topic_name, extra))
        for topic, pub in pubs:
            if not self._wait_acked(pub, topic, step, stop):
                return -1.0
        window = self.window
        if window is None:
            return time.monotonic() - t0
        warning = ('%s: replayed; waiting %.0f s for %s to take their last messages (a node '
                   'that stopped or hangs holds it)')  # fmt: skip
        if not self._wait_taken(lambda: window.undrained(counts), counts, stop, t0, warning):
            return -1.0
        return time.monotonic() - t0

    def _wait_taken(
        self,
        waiting: Callable[[], Mapping[tuple[str, str], int]],
        counts: Mapping[str, int],
        stop: threading.Event,
        t0: float,
        warning: str,
    ) -> bool:
        """Spin until ``waiting()`` (the (node, topic) backlogs still to be taken, on the
        latest progress heard) is empty: a backlog that does not fall for
        ``paced_timeout_s`` is given up (:meth:`_give_up_stuck`), and every
        :data:`STALL_WARN_S` ``warning`` (``bag``, seconds since ``t0``, the backlogs) is
        logged. False when ``stop`` was set while waiting."""
        warn_at = t0 + STALL_WARN_S
        since: dict[tuple[str, str], tuple[int, float]] = {}  # backlog, when it last fell
        while left := waiting():
            if stop.is_set():
                return False
            now = time.monotonic()
            self._give_up_stuck(left, since, counts, now)
            if now >= warn_at:
                backlogs = ', '.join(
                    f'{node} ({n} on {topic})' for (node, topic), n in left.items()
                )
                log.warning(warning, self.bag, now - t0, backlogs)
                warn_at = now + STALL_WARN_S
            self.spin_once(0.02)
        return True

    def _announce_end(self, counts: Mapping[str, int], stop: threading.Event) -> float:
        """Say on :data:`~mocap_calib.ros.progress.REPLAY_END_TOPIC` that the replay
        ended (once every paced node took all of it), and wait until they took that too.

        Returns:
            Seconds waited; -1 when ``stop`` was set while waiting.
        """
        from std_msgs.msg import String

        from mocap_calib.ros.progress import REPLAY_END_TOPIC

        self._end_pub.publish(String(data=f'{self.bag}: replayed {sum(counts.values())} '
                                          'messages'))  # fmt: skip
        return self._drain({**counts, REPLAY_END_TOPIC: 1}, stop, extra=self._end_pub)

    def _give_up_stuck(
        self,
        waiting: Mapping[tuple[str, str], int],
        since: dict[tuple[str, str], tuple[int, float]],
        counts: Mapping[str, int],
        now: float,
    ) -> None:
        """Give up (:meth:`_give_up`) the messages waiting for a (node, topic) whose
        backlog has not fallen for ``paced_timeout_s``; ``since`` keeps, per key, the
        backlog and when it last fell (updated here)."""
        for key, n in waiting.items():
            if key not in since or n < since[key][0]:
                since[key] = (n, now)
            elif now - since[key][1] >= self.config.paced_timeout_s:
                self._give_up(key, n, counts, now - since[key][1])
                since.pop(key)

    def _give_up(
        self, key: tuple[str, str], n: int, counts: Mapping[str, int], waited_s: float
    ) -> None:
        """Count the ``n`` messages on the way to ``key`` = (node, topic) lost, say which."""
        if self.window is None:  # (only a paced replay waits)
            return
        node, topic = key
        self.window.give_up(node, topic, n)
        what = f'{n} message(s) waiting for it on {topic}'
        if topic in counts:  # one of ours: the oldest is the first not taken
            first = counts[topic] - n + 1
            stamp = self._log_times.get(topic, {}).get(first)
            at = f', log time {stamp * 1e-9:.3f} s' if stamp is not None else ''
            what += f' (from message {first} of {topic} in this replay{at})'
        log.warning('%s: %s took none of the %s for %.0f s (paced_timeout_s %g): counted '
                    'lost, going on', self.bag, node, what, waited_s,
                    self.config.paced_timeout_s)  # fmt: skip

    def wait_for_subscribers(
        self,
        count: int,
        *,
        topics: Sequence[str] | None = None,
        timeout_s: float = 10.0,
        stop: threading.Event | None = None,
    ) -> bool:
        """Block until each topic has ``count`` matched subscriptions.

        Polls the publishers' matched-subscription counts (no fixed sleep: returns as
        soon as they match, or raises at the timeout).

        Returns:
            False when ``stop`` was set while waiting, else True.

        Raises:
            MocapCalibError: ``timeout_s`` passed; the message names the topics short of
                subscribers and how many each has.
        """
        names = self._matching_names(topics)
        stop = stop or threading.Event()
        deadline = time.monotonic() + timeout_s
        while True:
            short = {
                n: c for n in names if (c := self.publishers[n].get_subscription_count()) < count
            }
            if not short:
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise MocapCalibError(
                    f'{self.bag}: waited {timeout_s:g} s for {count} subscriber(s); still short: '
                    + ', '.join(f'{n!r} has {c}' for n, c in short.items())
                    + ' (same ROS_DOMAIN_ID and discovery range as the subscribers?)'
                )
            if stop.wait(min(0.01, remaining)):
                return False

    def _matching_names(self, topics: Sequence[str] | None) -> list[str]:
        import fnmatch

        if not topics:
            return list(self.publishers)
        names = [n for n in self.publishers if any(fnmatch.fnmatchcase(n, p) for p in topics)]
        missing = [
            p for p in topics if not any(fnmatch.fnmatchcase(n, p) for n in self.publishers)
        ]
        if missing:
            raise ConfigError(
                f'{self.bag}: wait topics {missing} are not replayed (replayed: '
                f'{list(self.publishers)})'
            )
        return names

    def _wait_acked(self, pub: Any, topic: str, step: Any, stop: threading.Event) -> bool:
        """Block until every subscriber acknowledged ``pub``'s messages (rate 0).

        A busy subscriber (a detector with a queue of images) may hold its
        acknowledgements for seconds; going on would let the keep-last history overwrite
        what it has not received, so the wait goes on, in ``step`` slices, for up to
        :data:`ACK_WAIT_S` (then a warning, and the replay continues).

        Returns:
            False when ``stop`` was set while waiting.
        """
        t0 = time.monotonic()
        warned = False
        while not pub.wait_for_all_acked(step):
            if stop.is_set():
                return False
            waited = time.monotonic() - t0
            if waited >= ACK_WAIT_S:
                log.warning('%s: %s: no acknowledgement for %g s; going on (messages may be '
                            'lost)', self.bag, topic, ACK_WAIT_S)  # fmt: skip
                return True
            if not warned and waited >= STALL_WARN_S:  # a busy node's seconds are no news
                log.warning('%s: %s: subscribers slow to acknowledge for %.0f s; waiting',
                            self.bag, topic, waited)  # fmt: skip
                warned = True
        return True

    # Long: the replay's pacing loop (publish, wait for the acknowledgements, stop); its clocks and
    # counters stay local.
    def run(
        self,
        stop: threading.Event | None = None,
        *,
        hold_at_ns: Sequence[int] = (),
        hold: Callable[[int], bool] | None = None,
    ) -> ReplayStats:
        """Replay the bag (waiting for subscribers first when configured).

        Args:
            stop: set it (from another thread or a signal handler) to stop early.
            hold_at_ns: log times (ns) to pause at: before the first message at or after
                each, ``hold(t_ns)`` is called (the operator-paced replay of a session:
                the wand take waits until the calibrator asks for the wand).
            hold: blocks until the replay may go on; returns False to stop it. The
                schedule restarts from the held message (no rush to catch up).

        Returns:
            What was published.

        Raises:
            BagError: the bag is damaged part-way.
            MocapCalibError: the wait for subscribers timed out.
        """
        cfg = self.config
        stop = stop or threading.Event()
        if cfg.wait_for_subscribers > 0:
            if not self.wait_for_subscribers(
                cfg.wait_for_subscribers,
                topics=cfg.wait_topics,
                timeout_s=cfg.wait_timeout_s,
                stop=stop,
            ):
                return ReplayStats(messages=0, stopped=True)
        if not self._wait_for_progress(stop):
            return ReplayStats(messages=0, stopped=True)
        paced_wait = 0.0
        counts = dict.fromkeys(self.publishers, 0)
        since_ack = dict.fromkeys(self.publishers, 0)
        ack_every = max(1, cfg.qos_depth // 2)
        from rclpy.duration import Duration

        ack_timeout = Duration(seconds=1.0)
        loops = 0
        lateness = 0.0
        bag_s = 0.0
        first_wall: float | None = None
        last_wall = 0.0
        stopped = False
        topics = list(self.publishers)
        while not stopped:
            t_bag0: int | None = None  # first log time of this pass (for bag_s)
            anchor: tuple[int, float] | None = None  # (log time, wall time) of the schedule
            last_t = 0
            holds = sorted(hold_at_ns) if hold is not None else []
            with BagReader(self.bag, topics=topics) as reader:
                for msg in reader.messages(raw=True):
                    if stop.is_set():
                        stopped = True
                        break
                    if hold is not None and holds and msg.log_time_ns >= holds[0]:
                        while holds and msg.log_time_ns >= holds[0]:
                            if not hold(holds.pop(0)) or stop.is_set():
                                stopped = True
                                break
                        if stopped:
                            break
                        anchor = None  # the schedule restarts at the held message
                    if t_bag0 is None:
                        t_bag0 = msg.log_time_ns
                    if anchor is None:
                        anchor = (msg.log_time_ns, time.perf_counter())
                    last_t = msg.log_time_ns
                    if cfg.rate > 0:
                        target = anchor[1] + (msg.log_time_ns - anchor[0]) * 1e-9 / cfg.rate
                        remaining = target - time.perf_counter()
                        if remaining > 0 and stop.wait(remaining):
                            stopped = True
                            break
                    waited = self._wait_paced(counts, stop)
                    if waited < 0:
                        stopped = True
                        break
                    paced_wait += waited
                    pub = self.publishers[msg.topic]
                    pub.publish(msg.message)
                    now = time.perf_counter()
                    if cfg.rate > 0:
                        lateness = max(lateness, now - target)
                    else:
                        since_ack[msg.topic] += 1
                        if since_ack[msg.topic] >= ack_every:
                            # As fast as possible, but never faster than reliable
                            # subscribers acknowledge: a keep-last history would
                            # otherwise overwrite messages they have not received.
                            if not self._wait_acked(pub, msg.topic, ack_timeout, stop):
                                stopped = True
                                break
                            since_ack[msg.topic] = 0
                    if first_wall is None:
                        first_wall = now
                    last_wall = now
                    counts[msg.topic] += 1
                    self.published += 1
                    if self.window is not None:
                        recent = self._log_times.setdefault(msg.topic, {})
                        recent[counts[msg.topic]] = msg.log_time_ns
                        recent.pop(counts[msg.topic] - cfg.window - cfg.qos_depth, None)
            if t_bag0 is not None:
                bag_s += (last_t - t_bag0) * 1e-9
            if not stopped:
                loops += 1
            if not cfg.loop or t_bag0 is None:
                break
        if not stopped:
            drained = self._drain(counts, stop)
            stopped = drained < 0
            paced_wait += max(drained, 0.0)
        if not stopped and self._end_pub is not None:
            drained = self._announce_end(counts, stop)
            stopped = drained < 0
            paced_wait += max(drained, 0.0)
        return ReplayStats(
            messages=sum(counts.values()),
            per_topic=MappingProxyType(counts),
            loops=loops,
            wall_s=(last_wall - first_wall) if first_wall is not None else 0.0,
            bag_s=bag_s,
            max_lateness_s=lateness,
            stopped=stopped,
            paced_wait_s=paced_wait,
            paced_lost=MappingProxyType(
                {f'{n} {t}': c for (n, t), c in (self.window.lost if self.window else {}).items()}
            ),
        )


def _progress_msg() -> Any:
    from mocap_calib_msgs.msg import StreamProgress

    return StreamProgress


def run_replay(
    bag: Path | str,
    config: ReplayConfig | None = None,
    *,
    node_name: str = 'mocap_calib_replay',
    args: Sequence[str] | None = None,
) -> ReplayStats:
    """Replay a bag from a process of its own (the ``mocap-calib replay`` command).

    Initialises rclpy (SIGINT / SIGTERM stop the replay cleanly), creates a node,
    replays, and shuts down.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import get_default_context

    rclpy.init(args=list(args) if args is not None else None)
    stop = threading.Event()
    get_default_context().on_shutdown(stop.set)
    node = rclpy.create_node(node_name)
    replayer = None
    try:
        replayer = BagReplayer(node, bag, config)
        return replayer.run(stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        return ReplayStats(messages=replayer.published if replayer else 0, stopped=True)
    finally:
        if replayer is not None:
            replayer.destroy()
        node.destroy_node()
        rclpy.try_shutdown()
