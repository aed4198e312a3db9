"""Record live topics into a rosbag2 MCAP bag (``mocap-calib record``).

What ``ros2 bag record -s mcap`` does, for a venv without rosbag2: each topic is
subscribed with ``raw=True`` and the CDR bytes the middleware delivers are written into
the MCAP file as they are (no deserialisation, no re-serialisation), with the receive
time as log time. Topics are discovered by polling the graph, so publishers that appear
later are recorded too; the subscription QoS adapts to the publishers' offers as
rosbag2's does (reliable / transient-local only when every publisher offers it), and
the offers are recorded in the bag.

The bag is written in place (not atomically) and flushed every ``flush_interval_s``: a
recording stopped by SIGINT / SIGTERM closes the bag properly; one killed hard keeps
every flushed chunk (:func:`mocap_calib.io.bags.writer.recover_bag` completes the file).
"""

from __future__ import annotations

import fnmatch
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from mocap_calib.core.errors import BagError, ConfigError
from mocap_calib.io.bags.format import BagInfo, QosSpec
from mocap_calib.io.bags.writer import BagWriter
from mocap_calib.io.messages import ns_to_stamp_fields
from mocap_calib.io.typestore import register_installed
from mocap_calib.ros.replay import message_class

__all__ = ['RecordConfig', 'BagRecorder', 'qos_spec', 'type_hash_string', 'run_record']

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class RecordConfig:
    """What to record.

    Attributes:
        topics: topic names or shell patterns (``/mocap/*/markers``); None records every
            topic (except ``exclude``).
        exclude: topic names or patterns never recorded.
        duration_s: stop after this long (None: until interrupted).
        flush_interval_s: put the data on disk at least this often, s.
        discovery_interval_s: poll the graph for new topics this often, s.
        compression: chunk compression, ``zstd``, ``lz4`` or ``none``.
        qos_depth: keep-last depth of the subscriptions (messages).
    """

    topics: tuple[str, ...] | None = None
    exclude: tuple[str, ...] = ('/rosout', '/parameter_events')
    duration_s: float | None = None
    flush_interval_s: float = 1.0
    discovery_interval_s: float = 0.1
    compression: str = 'zstd'
    qos_depth: int = 100

    def __post_init__(self) -> None:
        if self.topics is not None:
            object.__setattr__(self, 'topics', tuple(self.topics))
            if not self.topics:
                raise ConfigError('record: topics is empty (None records every topic)')
        object.__setattr__(self, 'exclude', tuple(self.exclude))
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s > 0
        ):
            raise ConfigError(f'record: duration_s must be > 0, got {self.duration_s}')
        for name in ('flush_interval_s', 'discovery_interval_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f'record: {name} must be > 0, got {value}')
        if self.compression not in ('zstd', 'lz4', 'none'):
            raise ConfigError(
                f'record: compression {self.compression!r}, choose zstd, lz4 or none'
            )
        if not 1 <= self.qos_depth <= 100_000:
            raise ConfigError(f'record: qos_depth must be in [1, 100000], got {self.qos_depth}')


def _duration_pair(duration: Any) -> tuple[int, int]:
    return ns_to_stamp_fields(int(duration.nanoseconds))


def qos_spec(profile: Any) -> QosSpec:
    """An rclpy ``QoSProfile`` (e.g. a publisher's offer from the graph) as a QosSpec."""
    return QosSpec(
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        history=profile.history.name.lower(),
        depth=int(profile.depth),
        deadline=_duration_pair(profile.deadline),
        lifespan=_duration_pair(profile.lifespan),
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration=_duration_pair(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def type_hash_string(type_hash: Any) -> str | None:
    """``RIHS01_<hex>`` of an rclpy ``TypeHash``; None when unset."""
    version = int(getattr(type_hash, 'version', -1))
    value = bytes(getattr(type_hash, 'value', b''))
    if version <= 0 or not any(value):
        return None
    return f'RIHS{version:02d}_{value.hex()}'


class BagRecorder:
    """Subscriptions (raw CDR) that write into a bag, discovering topics as they appear.

    Args:
        node: the rclpy node that owns the subscriptions and timers.
        out: bag directory to create (must not exist).
        config: what to record.
        msg_dir: ``mocap_calib_msgs`` ``.msg`` directory (default: found).

    Raises:
        BagError: ``out`` exists or cannot be created.
    """

    def __init__(
        self,
        node: Any,
        out: Path | str,
        config: RecordConfig | None = None,
        *,
        msg_dir: Path | None = None,
    ) -> None:
        self.node = node
        self.config = config or RecordConfig()
        self.out = Path(out)
        self._writer = BagWriter(
            self.out,
            compression=self.config.compression,
            atomic=False,
            msg_dir=msg_dir,
            custom_data={'mocap_calib/writer': 'mocap_calib record'},
        )
        self._subs: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._clock = node.get_clock()
        self._timers = [
            node.create_timer(self.config.discovery_interval_s, self.discover),
            node.create_timer(self.config.flush_interval_s, self.flush),
        ]
        self.discover()

    @property
    def message_count(self) -> int:
        """Messages recorded so far."""
        return self._writer.message_count

    @property
    def topics(self) -> tuple[str, ...]:
        """Topics subscribed so far."""
        return tuple(self._subs)

    def _wanted(self, name: str) -> bool:
        if any(fnmatch.fnmatchcase(name, p) for p in self.config.exclude):
            return False
        if self.config.topics is None:
            return True
        return any(fnmatch.fnmatchcase(name, p) for p in self.config.topics)

    def discover(self) -> None:
        """Subscribe to wanted topics that have publishers and are not recorded yet."""
        for name, types in self.node.get_topic_names_and_types():
            if name in self._subs or name in self._skipped or not self._wanted(name):
                continue
            if len(types) != 1:
                log.warning('%s: %d types %s on one topic, not recorded', name, len(types), types)
                self._skipped.add(name)
                continue
            offers = self.node.get_publishers_info_by_topic(name)
            if not offers:
                continue  # only subscribers so far
            msgtype = types[0]
            try:
                cls = message_class(msgtype)
            except BagError as err:
                log.warning('%s: not recorded: %s', name, err)
                self._skipped.add(name)
                continue
            qos = [qos_spec(o.qos_profile) for o in offers]
            graph_hash = type_hash_string(offers[0].topic_type_hash)
            store = self._writer.typestore
            if register_installed(store, msgtype):
                ours = store.hash_rihs01(msgtype)
                if graph_hash is not None and graph_hash != ours:
                    log.warning(
                        '%s: the publishers use another definition of %s (hash %s, ours %s)',
                        name,
                        msgtype,
                        graph_hash,
                        ours,
                    )
                self._writer.add_topic(name, msgtype, qos=qos, type_hash=graph_hash)
            else:
                log.warning('%s: no definition of %s found: recorded without one', name, msgtype)
                self._writer.add_topic(
                    name, msgtype, qos=qos, msgdef='', type_hash=graph_hash or ''
                )
            self._subs[name] = self.node.create_subscription(
                cls, name, partial(self._on_message, name), self._request(qos), raw=True
            )
            log.info('recording %s (%s)', name, msgtype)

    def _request(self, offers: Sequence[QosSpec]) -> Any:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        reliable = all(q.reliability == 'reliable' for q in offers)
        latched = all(q.durability == 'transient_local' for q in offers)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.config.qos_depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(
                DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
            ),
        )

    def _on_message(self, topic: str, data: bytes) -> None:
        self._writer.write(topic, self._clock.now().nanoseconds, data)

    def flush(self) -> None:
        """Write the pending chunk to disk."""
        self._writer.flush()

    def close(self) -> BagInfo:
        """Stop recording and finish the bag (summary, ``metadata.yaml``)."""
        for timer in self._timers:
            self.node.destroy_timer(timer)
        self._timers.clear()
        for sub in self._subs.values():
            self.node.destroy_subscription(sub)
        return self._writer.close()


def run_record(
    out: Path | str,
    config: RecordConfig | None = None,
    *,
    node_name: str = 'mocap_calib_record',
    args: Sequence[str] | None = None,
) -> BagInfo:
    """Record from a process of its own (the ``mocap-calib record`` command).

    Spins until ``duration_s`` passed or SIGINT / SIGTERM (rclpy's handlers shut the
    context down), then closes the bag, which is complete and readable either way.
    """
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    cfg = config or RecordConfig()
    rclpy.init(args=list(args) if args is not None else None)
    node = rclpy.create_node(node_name)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    recorder = None
    try:
        recorder = BagRecorder(node, out, cfg)
        end = None if cfg.duration_s is None else time.monotonic() + cfg.duration_s
        while rclpy.ok():
            if end is not None:
                remaining = end - time.monotonic()
                if remaining <= 0:
                    break
                executor.spin_once(timeout_sec=min(0.1, remaining))
            else:
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # SIGINT/SIGTERM shut the context down between rclpy.ok() and spin_once: a stop,
        # not a failure (any other rcl error while the context is valid propagates).
        if rclpy.ok():
            raise
    finally:
        info = recorder.close() if recorder is not None else None
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    if info is None:  # pragma: no cover - BagRecorder raised, and that propagates
        raise BagError(f'{out}: nothing recorded')
    return info
