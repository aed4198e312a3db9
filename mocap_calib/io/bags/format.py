"""The rosbag2 MCAP layout: topic names, QoS profiles, metadata and the info records of a bag."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, NamedTuple

import yaml

from mocap_calib.core.errors import BagError

if TYPE_CHECKING:
    pass

__all__ = [
    'METADATA_VERSION',
    'MCAP_MAGIC',
    'INFINITE_DURATION',
    'MARKERS_TYPE',
    'IMAGE_TYPE',
    'CAMERA_INFO_TYPE',
    'TAKES_TYPE',
    'TAKES_TOPIC',
    'TAKE_FORMAT',
    'SESSION_START_NS',
    'markers_topic',
    'image_topic',
    'camera_info_topic',
    'QosSpec',
    'TopicInfo',
    'BagInfo',
    'BagMessage',
]


log = logging.getLogger(__name__)

METADATA_VERSION = 9
"""rosbag2 metadata version written (ROS 2 Jazzy)."""
MCAP_MAGIC = b'\x89MCAP0\r\n'
INFINITE_DURATION = (9223372036, 854775807)
"""RMW_DURATION_INFINITE as rosbag2 records it: (sec, nsec)."""

MARKERS_TYPE = 'mocap_calib_msgs/msg/MarkerObservations'
IMAGE_TYPE = 'sensor_msgs/msg/Image'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
TAKES_TYPE = 'std_msgs/msg/String'
TAKES_TOPIC = '/mocap/session/takes'
TAKE_FORMAT = 'mocap_calib/take/1'
SESSION_START_NS = 1_720_000_000 * 1_000_000_000
"""Stamp of frame 0 of a simulated session (2024-07-03T09:46:40Z): fixed, so bags are
reproducible byte for byte."""

_COMPRESSIONS = ('zstd', 'lz4', 'none')


def markers_topic(camera: str) -> str:
    """``/mocap/<camera>/markers``."""
    return f'/mocap/{camera}/markers'


def image_topic(camera: str) -> str:
    """``/mocap/<camera>/image_raw``."""
    return f'/mocap/{camera}/image_raw'


def camera_info_topic(camera: str) -> str:
    """``/mocap/<camera>/camera_info``: the camera driver's, beside its ``image_raw``."""
    return f'/mocap/{camera}/camera_info'


# --------------------------------------------------------------------------- value types


@dataclass(frozen=True, slots=True)
class QosSpec:
    """One offered QoS profile as rosbag2 records it (independent of rclpy).

    Attributes:
        reliability: ``'reliable'``, ``'best_effort'``, ``'system_default'`` or
            ``'unknown'``.
        durability: ``'volatile'``, ``'transient_local'``, ``'system_default'`` or
            ``'unknown'``.
        history: ``'keep_last'``, ``'keep_all'``, ``'system_default'`` or ``'unknown'``
            (a live graph reports ``'unknown'`` / depth 0 for other nodes' publishers).
        depth: history depth (messages).
        deadline, lifespan, liveliness_lease_duration: ``(sec, nsec)``;
            :data:`INFINITE_DURATION` when unset.
        liveliness: ``'automatic'``, ``'manual_by_topic'``, ``'system_default'`` or
            ``'unknown'``.
        avoid_ros_namespace_conventions: as in rmw.
    """

    reliability: str = 'reliable'
    durability: str = 'volatile'
    history: str = 'keep_last'
    depth: int = 10
    deadline: tuple[int, int] = INFINITE_DURATION
    lifespan: tuple[int, int] = INFINITE_DURATION
    liveliness: str = 'automatic'
    liveliness_lease_duration: tuple[int, int] = INFINITE_DURATION
    avoid_ros_namespace_conventions: bool = False

    def to_mapping(self) -> dict[str, Any]:
        """The version-9 YAML mapping (rosbag2_storage ``Rosbag2QoS`` encoding)."""

        def dur(d: tuple[int, int]) -> dict[str, int]:
            return {'sec': int(d[0]), 'nsec': int(d[1])}

        return {
            'history': self.history,
            'depth': int(self.depth),
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': dur(self.deadline),
            'lifespan': dur(self.lifespan),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': dur(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(self.avoid_ros_namespace_conventions),
        }

    @classmethod
    def from_rosbags(cls, qos: Any) -> QosSpec:
        """From a ``rosbags.interfaces.Qos`` (as parsed from any metadata version)."""

        def dur(t: Any) -> tuple[int, int]:
            return (int(t.sec), int(t.nsec))

        return cls(
            reliability=qos.reliability.name.lower(),
            durability=qos.durability.name.lower(),
            history=qos.history.name.lower(),
            depth=int(qos.depth),
            deadline=dur(qos.deadline),
            lifespan=dur(qos.lifespan),
            liveliness=qos.liveliness.name.lower(),
            liveliness_lease_duration=dur(qos.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
        )


def _dump_qos(profiles: Sequence[QosSpec]) -> str:
    """The ``offered_qos_profiles`` channel metadata string (YAML block sequence)."""
    if not profiles:
        return ''
    return yaml.safe_dump([q.to_mapping() for q in profiles], sort_keys=False).rstrip('\n')


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a bag.

    Attributes:
        name: topic name.
        msgtype: full type name, e.g. ``sensor_msgs/msg/Image``.
        message_count: messages on the topic.
        qos: offered QoS profiles recorded for it (may be empty).
        type_hash: RIHS01 type description hash (``''`` when the bag has none).
    """

    name: str
    msgtype: str
    message_count: int
    qos: tuple[QosSpec, ...]
    type_hash: str


@dataclass(frozen=True, slots=True)
class BagInfo:
    """Summary of a bag.

    Attributes:
        path: the bag (directory or ``.mcap`` file).
        files: its MCAP file(s).
        message_count: messages in the bag.
        start_ns: log time of the first message, ns (0 for an empty bag).
        end_ns: log time of the last message, ns (0 for an empty bag).
        topics: topics in the bag's order.
        custom_data: ``custom_data`` of ``metadata.yaml`` (empty when absent).
    """

    path: Path
    files: tuple[Path, ...]
    message_count: int
    start_ns: int
    end_ns: int
    topics: tuple[TopicInfo, ...]
    custom_data: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``."""
        return self.end_ns - self.start_ns

    def topic(self, name: str) -> TopicInfo:
        """The topic called ``name``; BagError naming the bag when it has none."""
        for t in self.topics:
            if t.name == name:
                return t
        raise BagError(f'{self.path}: no topic {name!r} (topics: {[t.name for t in self.topics]})')


class BagMessage(NamedTuple):
    """One message of a bag: ``(topic, msgtype, log_time_ns, message)``.

    ``message`` is the deserialized message (a rosbags dataclass with the fields of the
    ROS type, arrays as numpy arrays), or the CDR bytes when read with ``raw=True``.
    """

    topic: str
    msgtype: str
    log_time_ns: int
    message: Any


# --------------------------------------------------------------------------- reading


def _read_head(path: Path, n: int = 8) -> bytes:
    try:
        with path.open('rb') as fh:
            return fh.read(n)
    except OSError as err:
        raise BagError(f'{path}: cannot read: {err.strerror or err}') from err


def _check_mcap_file(path: Path, what: str) -> None:
    if not path.is_file():
        raise BagError(f'{path}: no such file ({what})')
    head = _read_head(path)
    if not head:
        raise BagError(f'{path}: empty file (0 bytes), not an MCAP bag ({what})')
    if head != MCAP_MAGIC:
        hint = ''
        if head.startswith(b'SQLite f'):
            hint = ' (a sqlite3 rosbag2 file: convert it with `ros2 bag convert` to MCAP)'
        raise BagError(
            f'{path}: not an MCAP file (starts with {head!r}, expected {MCAP_MAGIC!r}){hint} '
            f'({what})'
        )
    if path.suffix != '.mcap':
        raise BagError(f'{path}: an MCAP bag file must be named *.mcap ({what})')


def _load_metadata(path: Path, what: str) -> dict[str, Any]:
    meta = path / 'metadata.yaml'
    try:
        data = yaml.safe_load(meta.read_text(encoding='utf-8'))
    except OSError as err:
        raise BagError(f'{meta}: cannot read: {err.strerror or err} ({what})') from err
    except UnicodeDecodeError as err:
        raise BagError(f'{meta}: not a UTF-8 text file ({what})') from err
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        where = f':{mark.line + 1}' if mark is not None else ''
        problem = ' '.join(str(getattr(err, 'problem', None) or err).split())
        raise BagError(f'{meta}{where}: not valid YAML: {problem} ({what})') from err
    info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{meta}: no rosbag2_bagfile_information mapping ({what})')
    return info


def _what(topics: Sequence[str] | None) -> str:
    if not topics:
        return 'all topics'
    return ('topic ' if len(topics) == 1 else 'topics ') + ', '.join(repr(t) for t in topics)
