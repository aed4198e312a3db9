"""rosbag2 MCAP bags: streaming reads, Jazzy-layout writes, simulated sessions as bags.

Layout written (what ``ros2 bag record -s mcap`` of ROS 2 Jazzy writes, so that
``ros2 bag info`` / ``ros2 bag play`` of a full Jazzy install accept the bags):

* a bag directory ``<name>/`` with ``metadata.yaml`` (rosbag2 metadata **version 9**:
  QoS policies as strings, durations ``{sec, nsec}`` with Jazzy's infinity
  ``9223372036 s 854775807 ns``, ``type_description_hash`` per topic, ``files``,
  ``custom_data``, ``ros_distro``) and one MCAP file ``<name>_0.mcap``;
* MCAP profile ``ros2``; one schema record per message type holding its full ``ros2msg``
  definition (the type, then every type it uses after ``====`` / ``MSG:`` separators);
  one channel per topic, message encoding ``cdr``, channel metadata
  ``offered_qos_profiles`` (YAML, version 9) and ``topic_type_hash`` (RIHS01);
* chunks compressed with zstd (or lz4, or none), with message indexes, a summary
  section with statistics, and a ``rosbag2`` metadata record holding the serialized
  bag metadata, as rosbag2's MCAP storage plugin writes. Chunk compression is storage-
  level, so ``compression_format`` / ``compression_mode`` in ``metadata.yaml`` are empty
  (as with ``--storage-preset-profile zstd_fast``).

Files are written with the ``mcap`` library rather than ``rosbags.rosbag2.Writer``:
rosbags (0.11) writes no ``topic_type_hash`` channel metadata, has no lz4 and no way to
flush a chunk to disk while recording. Reading goes through ``rosbags.rosbag2.Reader``
(bag directories and bare ``.mcap`` files alike), which streams chunk by chunk: memory
stays bounded by a couple of chunks whatever the bag size. Message types come from
:mod:`mocap_calib.io.typestore` (Jazzy's standard types plus ``msg_defs/``), or from the
definitions embedded in the bag for other types.

Every failure is a :class:`~mocap_calib.core.errors.BagError` naming the file and the
topic(s): a missing or non-MCAP file, a truncated or damaged file, an empty bag, a topic
the bag does not have, a message type nobody defines. A bag is written into a temporary
sibling directory and renamed into place when complete, so a failed write leaves nothing.

Session bags (:func:`write_session_bag`, :func:`read_session_bag`): hardware-synchronised
frames at ``rate_hz`` (one stamp per frame for all cameras; ``frame_index`` continuous
across takes) on ``/mocap/<cam>/markers`` (``mocap_calib_msgs/msg/MarkerObservations``,
``frame_id`` = camera name) and optionally ``/mocap/<cam>/image_raw`` (mono8
``sensor_msgs/msg/Image``); the take boundaries on ``/mocap/session/takes``
(``std_msgs/msg/String``, one YAML record per take, see :class:`TakeRecord`).
"""

from __future__ import annotations

import fnmatch
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import yaml

from mocap_calib import __version__
from mocap_calib.core.errors import BagError, MocapCalibError
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.io.typestore import make_typestore, register_embedded

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

    from mocap_calib.core.simulate import SimSession, SimTake

__all__ = [
    'METADATA_VERSION',
    'MCAP_MAGIC',
    'INFINITE_DURATION',
    'MARKERS_TYPE',
    'IMAGE_TYPE',
    'TAKES_TYPE',
    'TAKES_TOPIC',
    'TAKE_FORMAT',
    'SESSION_START_NS',
    'markers_topic',
    'image_topic',
    'QosSpec',
    'TopicInfo',
    'BagInfo',
    'BagMessage',
    'BagReader',
    'BagWriter',
    'iter_messages',
    'bag_info',
    'recover_bag',
    'TakeRecord',
    'take_records',
    'ImageDetector',
    'write_session_bag',
    'read_session_bag',
]

log = logging.getLogger(__name__)

METADATA_VERSION = 9
"""rosbag2 metadata version written (ROS 2 Jazzy)."""
MCAP_MAGIC = b'\x89MCAP0\r\n'
INFINITE_DURATION = (9223372036, 854775807)
"""RMW_DURATION_INFINITE as rosbag2 records it: (sec, nsec)."""

MARKERS_TYPE = 'mocap_calib_msgs/msg/MarkerObservations'
IMAGE_TYPE = 'sensor_msgs/msg/Image'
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


class BagReader:
    """Streaming reader of a rosbag2 MCAP bag (directory with ``metadata.yaml`` or file).

    Use as a context manager::

        with BagReader(path, topics=['/mocap/*/markers']) as bag:
            print(bag.info.message_count)
            for msg in bag.messages():
                ...

    Args:
        path: bag directory or ``.mcap`` file.
        topics: default topic filter of :meth:`messages`: names or shell patterns
            (``/mocap/*/markers``); each must match a topic of the bag. None = all.
        msg_dir: directory of the ``mocap_calib_msgs`` ``.msg`` files (default: found).
        allow_empty: accept a bag without messages (otherwise a BagError).

    Raises:
        BagError: (on entering) the path is not a readable MCAP bag, is truncated or
            damaged, holds no messages, or lacks a requested topic. Messages name the file
            and the topic(s).
    """

    def __init__(
        self,
        path: Path | str,
        *,
        topics: Sequence[str] | None = None,
        msg_dir: Path | None = None,
        allow_empty: bool = False,
    ) -> None:
        self.path = Path(path)
        self._topics = tuple(topics) if topics else None
        self._msg_dir = msg_dir
        self._allow_empty = allow_empty
        self._reader: Any = None
        self._store: Typestore | None = None
        self._info: BagInfo | None = None
        self._files: tuple[Path, ...] = ()
        self._custom: dict[str, str] = {}

    # -- opening

    def _resolve(self) -> Path:
        """The path rosbags opens (directory or .mcap file), after checking it."""
        what = _what(self._topics)
        path = self.path
        if not path.exists():
            raise BagError(f'{path}: no such bag (neither a bag directory nor an .mcap file)')
        if path.is_dir():
            if not (path / 'metadata.yaml').is_file():
                mcaps = sorted(path.glob('*.mcap'))
                if len(mcaps) != 1:
                    raise BagError(
                        f'{path}: not a rosbag2 bag directory (no metadata.yaml, '
                        f'{len(mcaps)} .mcap files) ({what})'
                    )
                log.warning('%s: no metadata.yaml, reading %s alone', path, mcaps[0].name)
                _check_mcap_file(mcaps[0], what)
                self._files = (mcaps[0],)
                return mcaps[0]
            meta = _load_metadata(path, what)
            storage = meta.get('storage_identifier')
            if storage != 'mcap':
                raise BagError(
                    f'{path}: storage {storage!r}, mocap_calib reads MCAP bags only '
                    f'(convert with `ros2 bag convert`) ({what})'
                )
            version = meta.get('version')
            if not isinstance(version, int) or version > METADATA_VERSION:
                raise BagError(
                    f'{path / "metadata.yaml"}: rosbag2 metadata version {version!r}, '
                    f'supported up to {METADATA_VERSION} ({what})'
                )
            files = tuple(path / Path(str(f)).name for f in meta.get('relative_file_paths', []))
            if not files:
                raise BagError(f'{path / "metadata.yaml"}: lists no storage files ({what})')
            for f in files:
                _check_mcap_file(f, what)
            custom = meta.get('custom_data') or {}
            if isinstance(custom, dict):
                self._custom = {str(k): str(v) for k, v in custom.items()}
            self._files = files
            return path
        _check_mcap_file(path, what)
        self._files = (path,)
        return path

    def open(self) -> BagReader:
        """Open the bag (what entering the context does)."""
        from rosbags.rosbag2 import Reader

        target = self._resolve()
        what = _what(self._topics)
        try:
            reader = Reader(target)
            reader.open()
        except Exception as err:  # rosbags: ReaderError, KeyError, struct.error, ...
            raise BagError(
                f'{self._files[0] if self._files else target}: cannot read the bag ({what}): '
                f'{err} -- the file is truncated or damaged (a recording cut short can be '
                'salvaged with mocap_calib.io.bags.recover_bag)'
            ) from err
        self._reader = reader
        try:
            try:
                self._info = self._make_info()
            except (ValueError, KeyError, TypeError) as err:  # damaged QoS or metadata
                raise BagError(
                    f'{self.path}: damaged bag metadata ({what}): {err}'
                ) from err
            if self._info.message_count == 0 and not self._allow_empty:
                raise BagError(
                    f'{self.path}: empty bag, no messages ({what}; topics: '
                    f'{[t.name for t in self._info.topics]})'
                )
            if self._topics:
                self._select(self._topics)
        except BaseException:
            self.close()
            raise
        return self

    def _make_info(self) -> BagInfo:
        reader = self._reader
        topics = []
        for conn in reader.connections:
            qos = tuple(QosSpec.from_rosbags(q) for q in conn.ext.offered_qos_profiles)
            topics.append(
                TopicInfo(conn.topic, conn.msgtype, int(conn.msgcount), qos, conn.digest)
            )
        count = int(reader.message_count)
        return BagInfo(
            path=self.path,
            files=self._files,
            message_count=count,
            start_ns=int(reader.start_time) if count else 0,
            end_ns=int(reader.end_time) - 1 if count else 0,
            topics=tuple(topics),
            custom_data=MappingProxyType(dict(self._custom)),
        )

    def close(self) -> None:
        """Close the bag (idempotent)."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()

    def __enter__(self) -> BagReader:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- queries

    @property
    def info(self) -> BagInfo:
        """Topics, counts and times of the open bag."""
        if self._info is None:
            raise BagError(f'{self.path}: bag is not open')
        return self._info

    @property
    def typestore(self) -> Typestore:
        """The type store messages are deserialized with (Jazzy + msg_defs + embedded)."""
        if self._store is None:
            self._store = make_typestore(self._msg_dir)
        return self._store

    def _select(self, topics: Sequence[str] | None) -> list[Connection]:
        conns = list(self._reader.connections)
        if not topics:
            return conns
        chosen: list[Connection] = []
        for pattern in topics:
            hits = [c for c in conns if fnmatch.fnmatchcase(c.topic, pattern)]
            if not hits:
                raise BagError(
                    f'{self.path}: no topic {pattern!r} in the bag (topics: '
                    f'{[c.topic for c in conns]})'
                )
            chosen.extend(c for c in hits if c not in chosen)
        return chosen

    def _ensure_types(self, conns: Iterable[Connection]) -> None:
        store = self.typestore
        for conn in conns:
            source = f'{self.path}: topic {conn.topic!r}'
            if conn.msgtype not in store.types:
                fmt = conn.msgdef.format.name  # MSG, IDL or NONE
                text = conn.msgdef.data
                if fmt == 'NONE' or not text:
                    raise BagError(
                        f'{source}: unknown message type {conn.msgtype!r} (not a ROS 2 Jazzy '
                        'standard type, not in msg_defs, and the bag embeds no definition)'
                    )
                register_embedded(
                    store,
                    {conn.msgtype: ('ros2idl' if fmt == 'IDL' else 'ros2msg', text)},
                    source=source,
                )
            elif conn.digest and conn.digest.startswith('RIHS01_'):
                ours = store.hash_rihs01(conn.msgtype)
                if ours != conn.digest:
                    raise BagError(
                        f'{source}: {conn.msgtype} was recorded with another definition '
                        f'(type hash {conn.digest}, this build has {ours})'
                    )

    def messages(
        self, topics: Sequence[str] | None = None, *, raw: bool = False
    ) -> Iterator[BagMessage]:
        """Stream the messages of the selected topics in log-time order.

        Args:
            topics: names or shell patterns; None = the reader's default filter (all
                topics when it has none).
            raw: yield the CDR bytes instead of deserialized messages (no type needed).

        Yields:
            :class:`BagMessage` tuples.

        Raises:
            BagError: a requested topic is missing, a type is unknown, or the file is
                damaged part-way (checksum, truncated chunk); the message names the file,
                the topic and the log time.
        """
        if self._reader is None:
            raise BagError(f'{self.path}: bag is not open')
        wanted = topics if topics is not None else self._topics
        conns = self._select(wanted)
        if not raw:
            self._ensure_types(conns)
        store = None if raw else self.typestore
        what = _what(wanted)
        stream = self._reader.messages(connections=conns)
        while True:
            try:
                conn, log_time, data = next(stream)
            except StopIteration:
                return
            except Exception as err:  # rosbags ReaderError, decompression errors
                raise BagError(
                    f'{self._files[0] if self._files else self.path}: damaged bag while '
                    f'reading {what}: {err}'
                ) from err
            if store is None:
                yield BagMessage(conn.topic, conn.msgtype, int(log_time), bytes(data))
                continue
            try:
                msg = store.deserialize_cdr(data, conn.msgtype)
            except Exception as err:  # bad CDR: struct.error, IndexError, ValueError
                raise BagError(
                    f'{self.path}: topic {conn.topic!r}: cannot deserialize {conn.msgtype} '
                    f'at log time {log_time} ns: {err}'
                ) from err
            yield BagMessage(conn.topic, conn.msgtype, int(log_time), msg)


def iter_messages(
    path: Path | str,
    topics: Sequence[str] | None = None,
    *,
    raw: bool = False,
    msg_dir: Path | None = None,
) -> Iterator[BagMessage]:
    """Stream ``(topic, msgtype, log_time_ns, message)`` of a bag (see :class:`BagReader`).

    The bag is opened (and every check done) when iteration starts, and closed when it
    ends or the generator is closed.
    """
    with BagReader(path, topics=topics, msg_dir=msg_dir) as bag:
        yield from bag.messages(raw=raw)


def bag_info(path: Path | str, *, allow_empty: bool = True) -> BagInfo:
    """Topics, message counts and times of a bag (see :class:`BagReader`)."""
    with BagReader(path, allow_empty=allow_empty) as bag:
        return bag.info


# --------------------------------------------------------------------------- writing


def _metadata_mapping(
    *,
    file_name: str,
    topics: Sequence[tuple[str, str, tuple[QosSpec, ...], str, int]],
    start_ns: int,
    end_ns: int,
    message_count: int,
    custom_data: Mapping[str, str],
) -> dict[str, Any]:
    duration = max(0, end_ns - start_ns)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start_ns},
        'message_count': message_count,
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': name,
                    'type': msgtype,
                    'serialization_format': 'cdr',
                    'offered_qos_profiles': [q.to_mapping() for q in qos],
                    'type_description_hash': type_hash,
                },
                'message_count': count,
            }
            for name, msgtype, qos, type_hash, count in topics
        ],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [
            {
                'path': file_name,
                'starting_time': {'nanoseconds_since_epoch': start_ns},
                'duration': {'nanoseconds': duration},
                'message_count': message_count,
            }
        ],
        'custom_data': dict(custom_data) or None,
        'ros_distro': 'jazzy',
    }


@dataclass(slots=True)
class _Topic:
    name: str
    msgtype: str
    channel_id: int
    qos: tuple[QosSpec, ...]
    type_hash: str
    count: int = 0


class BagWriter:
    """Write a rosbag2 MCAP bag in the layout Jazzy writes (see the module docstring).

    Use as a context manager (closed on success, removed on an exception when
    ``atomic``)::

        with BagWriter(out) as bag:
            bag.add_topic('/chatter', 'std_msgs/msg/String')
            bag.write_message('/chatter', t_ns, msg)      # a rosbags message object
            bag.write('/chatter', t_ns, cdr_bytes)        # or CDR bytes as they are

    Args:
        path: the bag directory to create; it must not exist.
        compression: chunk compression, ``'zstd'`` (default), ``'lz4'`` or ``'none'``.
        chunk_size: uncompressed bytes per chunk (rosbag2's default 1 MiB; a message
            bigger than that gets a chunk of its own).
        custom_data: string pairs for ``custom_data`` of ``metadata.yaml``.
        atomic: write into a temporary sibling directory renamed to ``path`` on close
            (nothing is left on failure); False writes into ``path`` directly, so that
            :meth:`flush` puts data on disk for a recorder.
        msg_dir: directory of the ``mocap_calib_msgs`` ``.msg`` files (default: found).

    Raises:
        BagError: ``path`` exists, cannot be created, or the compression is unknown.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        compression: str = 'zstd',
        chunk_size: int = 1 << 20,
        custom_data: Mapping[str, str] | None = None,
        atomic: bool = True,
        msg_dir: Path | None = None,
    ) -> None:
        from mcap.writer import CompressionType
        from mcap.writer import Writer as McapWriter

        self.path = Path(path)
        if compression not in _COMPRESSIONS:
            raise BagError(
                f'{self.path}: compression {compression!r}, choose one of {list(_COMPRESSIONS)}'
            )
        if self.path.exists():
            raise BagError(f'{self.path}: exists already, not overwriting')
        self._atomic = atomic
        self._msg_dir = msg_dir
        self._store: Typestore | None = None
        self._custom = {str(k): str(v) for k, v in (custom_data or {}).items()}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if atomic:
                self._dir = Path(
                    tempfile.mkdtemp(
                        prefix=f'.{self.path.name}.', suffix='.partial', dir=self.path.parent
                    )
                )
                os.chmod(self._dir, 0o755)  # mkdtemp makes it private (0700)
            else:
                self.path.mkdir()
                self._dir = self.path
            self.file_name = f'{self.path.name}_0.mcap'
            self._fh = (self._dir / self.file_name).open('xb')
        except OSError as err:
            raise BagError(f'{self.path}: cannot create the bag: {err.strerror or err}') from err
        ctype = {
            'zstd': CompressionType.ZSTD,
            'lz4': CompressionType.LZ4,
            'none': CompressionType.NONE,
        }[compression]
        try:
            self._mcap = McapWriter(self._fh, chunk_size=chunk_size, compression=ctype)
            self._mcap.start(profile='ros2', library=f'mocap_calib {__version__}')
        except Exception as err:  # e.g. mcap's UnsupportedCompressionError
            self._fh.close()
            shutil.rmtree(self._dir, ignore_errors=True)
            raise BagError(f'{self.path}: cannot start the MCAP file: {err}') from err
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._count = 0
        self._closed = False

    @property
    def typestore(self) -> Typestore:
        """Type store used for definitions, hashes and :meth:`write_message`."""
        if self._store is None:
            self._store = make_typestore(self._msg_dir)
        return self._store

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._count

    @property
    def topics(self) -> tuple[str, ...]:
        """Topics added so far, in order."""
        return tuple(self._topics)

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        qos: Sequence[QosSpec] | None = None,
        msgdef: str | None = None,
        type_hash: str | None = None,
    ) -> None:
        """Declare a topic (one message type per topic).

        Args:
            topic: topic name.
            msgtype: full type name, e.g. ``mocap_calib_msgs/msg/MarkerObservations``.
            qos: offered QoS profiles to record (default one reliable, volatile,
                keep-last 10 profile).
            msgdef: ``ros2msg`` definition to embed; default from the type store. An
                empty string embeds none (schema encoding ``''``, as rosbag2 does for a
                type whose definition it cannot find).
            type_hash: RIHS01 hash; default from the type store.

        Raises:
            BagError: the topic exists, or the type is unknown and no definition given.
        """
        self._check_open()
        if topic in self._topics:
            raise BagError(f'{self.path}: topic {topic!r} added twice')
        known = msgtype in self.typestore.types
        if (msgdef is None or type_hash is None) and not known:
            raise BagError(
                f'{self.path}: topic {topic!r}: unknown message type {msgtype!r} (not a ROS 2 '
                'Jazzy standard type nor in msg_defs; pass msgdef and type_hash)'
            )
        if msgdef is None:
            msgdef = self.typestore.generate_msgdef(msgtype, ros_version=2)[0]
        if type_hash is None:
            type_hash = self.typestore.hash_rihs01(msgtype)
        profiles = tuple(qos) if qos is not None else (QosSpec(),)
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._mcap.register_schema(
                name=msgtype,
                encoding='ros2msg' if msgdef else '',
                data=msgdef.encode('utf-8'),
            )
        channel_id = self._mcap.register_channel(
            topic=topic,
            message_encoding='cdr',
            schema_id=self._schemas[msgtype],
            metadata={'offered_qos_profiles': _dump_qos(profiles), 'topic_type_hash': type_hash},
        )
        self._topics[topic] = _Topic(topic, msgtype, channel_id, profiles, type_hash)

    def write(
        self,
        topic: str,
        log_time_ns: int,
        data: bytes | bytearray | memoryview,
        *,
        publish_time_ns: int | None = None,
    ) -> None:
        """Append one CDR-serialized message as it is (no re-serialisation).

        Raises:
            BagError: unknown topic, or a negative time.
        """
        self._check_open()
        t = self._topics.get(topic)
        if t is None:
            raise BagError(f'{self.path}: topic {topic!r} was not added (add_topic first)')
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f'{self.path}: topic {topic!r}: negative log time {log_time_ns}')
        self._mcap.add_message(
            channel_id=t.channel_id,
            log_time=log_time_ns,
            data=bytes(data),
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=t.count,
        )
        t.count += 1
        self._count += 1
        self._start_ns = (
            log_time_ns if self._start_ns is None else min(self._start_ns, log_time_ns)
        )
        self._end_ns = max(self._end_ns, log_time_ns)

    def write_message(self, topic: str, log_time_ns: int, message: Any) -> None:
        """Serialize a rosbags message object of the topic's type and append it."""
        t = self._topics.get(topic)
        if t is None:
            raise BagError(f'{self.path}: topic {topic!r} was not added (add_topic first)')
        try:
            data = self.typestore.serialize_cdr(message, t.msgtype)
        except Exception as err:  # rosbags raises struct/attribute/value errors
            raise BagError(
                f'{self.path}: topic {topic!r}: cannot serialize a {t.msgtype}: {err}'
            ) from err
        self.write(topic, log_time_ns, data)

    def flush(self) -> None:
        """Close the current chunk and push everything written so far to the file.

        A process killed after this keeps every message written before it (the file
        then lacks its summary: :func:`recover_bag` completes it).
        """
        self._check_open()
        self._mcap.flush()
        self._fh.flush()

    def close(self) -> BagInfo:
        """Finish the MCAP file, write ``metadata.yaml`` and (atomic) rename into place."""
        self._check_open()
        start = self._start_ns if self._start_ns is not None else 0
        end = self._end_ns if self._start_ns is not None else 0
        topics = [(t.name, t.msgtype, t.qos, t.type_hash, t.count) for t in self._topics.values()]
        meta = _metadata_mapping(
            file_name=self.file_name,
            topics=topics,
            start_ns=start,
            end_ns=end,
            message_count=self._count,
            custom_data=self._custom,
        )
        try:
            self._mcap.add_metadata(
                'rosbag2', {'serialized_metadata': yaml.safe_dump(meta, sort_keys=False)}
            )
            self._mcap.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            text = yaml.safe_dump({'rosbag2_bagfile_information': meta}, sort_keys=False)
            tmp = self._dir / '.metadata.yaml.tmp'
            tmp.write_text(text, encoding='utf-8')
            os.replace(tmp, self._dir / 'metadata.yaml')
            if self._atomic:
                if self.path.exists():
                    raise BagError(f'{self.path}: appeared while writing, not overwriting')
                os.rename(self._dir, self.path)
        except OSError as err:
            self.abort()
            raise BagError(f'{self.path}: cannot finish the bag: {err.strerror or err}') from err
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return BagInfo(
            path=self.path,
            files=(self.path / self.file_name,),
            message_count=self._count,
            start_ns=start,
            end_ns=end,
            topics=tuple(
                TopicInfo(name, msgtype, count, qos, th)
                for name, msgtype, qos, th, count in topics
            ),
            custom_data=MappingProxyType(dict(self._custom)),
        )

    def abort(self) -> None:
        """Stop writing; an atomic writer removes its temporary directory."""
        if self._closed:
            return
        self._closed = True
        try:
            self._fh.close()
        except OSError:
            pass
        if self._atomic:
            shutil.rmtree(self._dir, ignore_errors=True)

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'{self.path}: bag writer is closed')

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._closed:
            return
        if exc_type is None:
            self.close()
        elif self._atomic:
            self.abort()
        else:
            self.close()  # a recorder keeps what it has


def recover_bag(path: Path | str, out: Path | str | None = None) -> BagInfo:
    """Salvage an unfinished MCAP bag (a recording killed hard) into a complete bag.

    Reads the file sequentially and keeps every message of every complete chunk (what
    :meth:`BagWriter.flush` put on disk), with the schemas, channels and QoS recorded.

    Args:
        path: the bag directory or its ``.mcap`` file.
        out: the bag directory to write; default ``<bag>_recovered`` beside it.

    Returns:
        Summary of the recovered bag.

    Raises:
        BagError: no MCAP file, nothing recoverable, or ``out`` exists.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    if path.is_dir():
        mcaps = sorted(path.glob('*.mcap'))
        if len(mcaps) != 1:
            raise BagError(f'{path}: expected one .mcap file to recover, found {len(mcaps)}')
        file = mcaps[0]
        base = path
    else:
        file = path
        base = path.with_suffix('')
    _check_mcap_file(file, 'recovering')
    out = Path(out) if out is not None else base.with_name(base.name + '_recovered')
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    added: set[int] = set()
    n = 0
    with file.open('rb') as fh, BagWriter(out) as writer:
        try:
            for record in StreamReader(fh, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        continue
                    if ch.id not in added:
                        schema = schemas.get(ch.schema_id)
                        qos_text = ch.metadata.get('offered_qos_profiles', '')
                        qos = [QosSpec(**_qos_kwargs(q)) for q in (yaml.safe_load(qos_text) or [])]
                        writer.add_topic(
                            ch.topic,
                            schema.name if schema else '',
                            qos=qos,
                            msgdef=schema.data.decode('utf-8') if schema else '',
                            type_hash=ch.metadata.get('topic_type_hash', ''),
                        )
                        added.add(ch.id)
                    writer.write(
                        ch.topic, record.log_time, record.data, publish_time_ns=record.publish_time
                    )
                    n += 1
        except MocapCalibError:
            raise
        except Exception as err:  # the truncated tail: mcap EndOfFile, struct errors, ...
            log.info('%s: stopped at the damaged tail after %d messages: %s', file, n, err)
        if n == 0:
            raise BagError(f'{file}: nothing to recover (no complete chunk with messages)')
    return bag_info(out)


def _qos_kwargs(q: Mapping[str, Any]) -> dict[str, Any]:
    def dur(d: Any) -> tuple[int, int]:
        return (int(d['sec']), int(d['nsec'])) if isinstance(d, Mapping) else INFINITE_DURATION

    def name(v: Any) -> str:
        return str(v).lower() if not isinstance(v, int) else 'unknown'

    return {
        'reliability': name(q.get('reliability', 'unknown')),
        'durability': name(q.get('durability', 'unknown')),
        'history': name(q.get('history', 'unknown')),
        'depth': int(q.get('depth', 0)),
        'deadline': dur(q.get('deadline')),
        'lifespan': dur(q.get('lifespan')),
        'liveliness': name(q.get('liveliness', 'unknown')),
        'liveliness_lease_duration': dur(q.get('liveliness_lease_duration')),
        'avoid_ros_namespace_conventions': bool(q.get('avoid_ros_namespace_conventions', False)),
    }


# --------------------------------------------------------------------------- sessions


@dataclass(frozen=True, slots=True)
class TakeRecord:
    """Where a take is in a session bag; one per take on ``/mocap/session/takes``.

    Published as ``std_msgs/msg/String`` whose ``data`` is YAML (format
    ``mocap_calib/take/1``), once, at the stamp of the take's first frame::

        format: mocap_calib/take/1
        take: wand
        first_frame: 30          # frame_index of the take's first frame
        frame_count: 1000        # frames first_frame .. first_frame + frame_count - 1
        first_stamp_ns: 1720000000250000000
        rate_hz: 120.0
        camera_names: [cam0, cam1, cam2, cam3]   # rig order
        wand_length_mm: 250.03   # null for the static take

    Attributes:
        name: take name (``static``, ``wand``, ``val390``, ...).
        first_frame: rig ``frame_index`` of its first frame.
        frame_count: number of frames.
        first_stamp_ns: header stamp of its first frame, ns.
        rate_hz: frame rate.
        camera_names: cameras in rig order.
        wand_length_mm: nominal wand length, or None (static frame).
    """

    name: str
    first_frame: int
    frame_count: int
    first_stamp_ns: int
    rate_hz: float
    camera_names: tuple[str, ...]
    wand_length_mm: float | None = None

    def to_yaml(self) -> str:
        """The YAML text published in ``std_msgs/String.data``."""
        return yaml.safe_dump(
            {
                'format': TAKE_FORMAT,
                'take': self.name,
                'first_frame': int(self.first_frame),
                'frame_count': int(self.frame_count),
                'first_stamp_ns': int(self.first_stamp_ns),
                'rate_hz': float(self.rate_hz),
                'camera_names': list(self.camera_names),
                'wand_length_mm': (
                    None if self.wand_length_mm is None else float(self.wand_length_mm)
                ),
            },
            sort_keys=False,
            default_flow_style=None,
        )

    @classmethod
    def from_yaml(cls, text: str, *, source: str) -> TakeRecord:
        """Parse a take record; BagError naming ``source`` when malformed."""
        try:
            d = yaml.safe_load(text)
            if not isinstance(d, dict) or d.get('format') != TAKE_FORMAT:
                raise ValueError(f'expected a mapping with format: {TAKE_FORMAT}')
            wand = d.get('wand_length_mm')
            return cls(
                name=str(d['take']),
                first_frame=int(d['first_frame']),
                frame_count=int(d['frame_count']),
                first_stamp_ns=int(d['first_stamp_ns']),
                rate_hz=float(d['rate_hz']),
                camera_names=tuple(str(c) for c in d['camera_names']),
                wand_length_mm=None if wand is None else float(wand),
            )
        except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
            raise BagError(f'{source}: malformed take record: {err}') from err

    def contains(self, frame_index: int) -> bool:
        """True when ``frame_index`` is one of the take's frames."""
        return self.first_frame <= frame_index < self.first_frame + self.frame_count


ImageDetector = Callable[[npt.NDArray[Any], str], npt.ArrayLike]
"""Hook of :func:`read_session_bag` for image-only bags: ``(image, camera) -> uv_px``.

``image`` is ``(H, W)`` uint8 (mono8) or uint16 (mono16); the result is ``(N, 2)``
blob centres, px, OpenCV convention. E.g.
``lambda img, cam: detect_markers(img, config).uv_px`` with
:mod:`mocap_calib.core.detect`.
"""


def _stamp_ns(start_ns: int, frame_index: int, rate_hz: float) -> int:
    return start_ns + int(round(frame_index * 1e9 / rate_hz))


def _split_stamp(ns: int) -> tuple[int, int]:
    return ns // 1_000_000_000, ns % 1_000_000_000


def take_records(bag: BagReader) -> list[tuple[int, TakeRecord]]:
    """(log time ns, record) of every ``/mocap/session/takes`` message, in bag order.

    Empty for a bag without the topic (a plain live recording).

    Raises:
        BagError: a record is not a take record (the message names the bag and topic).
    """
    if TAKES_TOPIC not in {t.name for t in bag.info.topics}:
        return []
    return [
        (m.log_time_ns, TakeRecord.from_yaml(m.message.data, source=f'{bag.path}: {m.topic}'))
        for m in bag.messages([TAKES_TOPIC])
    ]


def write_session_bag(
    path: Path | str,
    session: SimSession,
    *,
    images: bool = False,
    markers: bool = True,
    rate_hz: float = 120.0,
    start_ns: int = SESSION_START_NS,
    image_noise_sigma: float = 0.0,
    image_saturated_fraction: float = 0.0,
    rng: np.random.Generator | None = None,
    compression: str = 'zstd',
    chunk_size: int = 256 * 1024,
    custom_data: Mapping[str, str] | None = None,
    msg_dir: Path | None = None,
) -> BagInfo:
    """Write a simulated session as one bag: static, wand, then each validation take.

    Frames are stamped at ``rate_hz`` from ``start_ns``, hardware-synchronised (all
    cameras of a frame share its stamp, log time = stamp); ``frame_index`` runs on across
    takes (static ``0..S-1``, wand ``S..``, ...). Every camera publishes every frame, with
    no blobs when it saw none. Per frame the bag holds, in this order: the take record
    (first frame of a take only), the markers of each camera, the image of each camera.

    Args:
        path: bag directory to create (must not exist).
        session: from :func:`mocap_calib.core.simulate.simulate_session`.
        images: also write ``/mocap/<cam>/image_raw`` (mono8, rendered with
            :func:`mocap_calib.core.render.render_frame`: a disc of radius
            ``size_px / 2`` per blob, ghosts and merged blobs included).
        markers: write ``/mocap/<cam>/markers`` (MarkerObservations: u, v, size).
        rate_hz: frame rate (stamps).
        start_ns: stamp of frame 0, ns.
        image_noise_sigma: sensor noise of the rendered images, DN (0 keeps bags small:
            noisy 1280x1024 frames compress to ~0.5 MB each).
        image_saturated_fraction: share of the rendered blobs, drawn at random, that are
            over-exposed (plateau driven past 255 and clipped, as a marker near the
            camera or a bright reflection shows); the others peak at 200 DN.
        rng: random source of the image noise and of the saturated blobs (default
            seeded 0: reproducible).
        compression: chunk compression (see :class:`BagWriter`).
        chunk_size: uncompressed bytes per chunk. Smaller than rosbag2's 1 MiB because a
            reader parses a chunk in one go (~3 us per message): 256 KiB of marker
            messages (~1500) cost ~5 ms, which a 120 Hz replay absorbs.
        custom_data: extra ``custom_data`` entries (provenance).
        msg_dir: ``mocap_calib_msgs`` ``.msg`` directory (default: found).

    Returns:
        Summary of the written bag.

    Raises:
        BagError: ``path`` exists or cannot be written; nothing is left on failure.
    """
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise BagError(f'{path}: rate_hz must be > 0, got {rate_hz}')
    if not 0.0 <= image_saturated_fraction <= 1.0:
        raise BagError(
            f'{path}: image_saturated_fraction must be in [0, 1], got {image_saturated_fraction}'
        )
    if not (images or markers):
        raise BagError(f'{path}: nothing to write (images=False and markers=False)')
    rng = np.random.default_rng(0) if rng is None else rng
    cams = session.rig.cameras
    names = tuple(c.name for c in cams)
    takes: list[SimTake] = [session.static, session.wand, *session.validation]
    custom = {
        'mocap_calib/writer': f'mocap_calib {__version__} write_session_bag',
        'mocap_calib/takes': ', '.join(t.name for t in takes),
        **dict(custom_data or {}),
    }
    marker_qos = (QosSpec(depth=100),)
    image_qos = (QosSpec(depth=10),)
    take_qos = (QosSpec(durability='transient_local', depth=10),)
    render: Callable[..., npt.NDArray[Any]] | None = None
    if images:
        from mocap_calib.core.render import PEAK_DN, render_frame

        render = render_frame

    with BagWriter(
        path, compression=compression, chunk_size=chunk_size, custom_data=custom, msg_dir=msg_dir
    ) as bag:
        store = bag.typestore
        Header = store.types['std_msgs/msg/Header']
        Time = store.types['builtin_interfaces/msg/Time']
        String = store.types[TAKES_TYPE]
        Markers = store.types[MARKERS_TYPE]
        Image = store.types[IMAGE_TYPE]
        bag.add_topic(TAKES_TOPIC, TAKES_TYPE, qos=take_qos)
        if markers:
            for name in names:
                bag.add_topic(markers_topic(name), MARKERS_TYPE, qos=marker_qos)
        if images:
            for name in names:
                bag.add_topic(image_topic(name), IMAGE_TYPE, qos=image_qos)
        first = 0
        n_cams = len(cams)
        for take in takes:
            obs = take.observations
            if obs.camera_names != names:
                raise BagError(
                    f'{path}: take {take.name!r} has cameras {list(obs.camera_names)}, '
                    f'the rig {list(names)}'
                )
            n_frames = int(take.points_w_mm.shape[0])
            if len(obs) and (obs.frame.min() < 0 or obs.frame.max() >= n_frames):
                raise BagError(
                    f'{path}: take {take.name!r}: frame numbers outside 0..{n_frames - 1}'
                )
            key = obs.frame * n_cams + obs.cam_idx
            order = np.argsort(key, kind='stable')
            bounds = np.concatenate(
                [[0], np.cumsum(np.bincount(key, minlength=n_frames * n_cams))]
            )
            uv = obs.uv_px[order]
            size = np.asarray(take.size_px, dtype=np.float64)[order]
            record = TakeRecord(
                name=take.name,
                first_frame=first,
                frame_count=n_frames,
                first_stamp_ns=_stamp_ns(start_ns, first, rate_hz),
                rate_hz=float(rate_hz),
                camera_names=names,
                wand_length_mm=take.wand_length_mm,
            )
            for f in range(n_frames):
                frame_index = first + f
                stamp = _stamp_ns(start_ns, frame_index, rate_hz)
                sec, nsec = _split_stamp(stamp)
                if f == 0:
                    bag.write_message(TAKES_TOPIC, stamp, String(data=record.to_yaml()))
                rows = [
                    slice(int(bounds[f * n_cams + c]), int(bounds[f * n_cams + c + 1]))
                    for c in range(n_cams)
                ]
                if markers:
                    for c, cam in enumerate(cams):
                        r = rows[c]
                        msg = Markers(
                            header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=cam.name),
                            camera_name=cam.name,
                            frame_index=frame_index,
                            u_px=np.ascontiguousarray(uv[r, 0]),
                            v_px=np.ascontiguousarray(uv[r, 1]),
                            size_px=size[r].astype(np.float32),
                            intensity=np.zeros(0, dtype=np.float32),
                            image_width=int(cam.width_px),
                            image_height=int(cam.height_px),
                        )
                        bag.write_message(markers_topic(cam.name), stamp, msg)
                if render is not None:
                    for c, cam in enumerate(cams):
                        r = rows[c]
                        peak: float | npt.NDArray[np.float64] = PEAK_DN
                        if image_saturated_fraction > 0.0:
                            over = rng.random(r.stop - r.start) < image_saturated_fraction
                            peak = np.where(over, 2.0 * 255.0, PEAK_DN)
                        img = render(
                            uv[r],
                            np.maximum(size[r] / 2.0, 0.5),
                            width=int(cam.width_px),
                            height=int(cam.height_px),
                            rng=rng,
                            noise_sigma=image_noise_sigma,
                            peak=peak,
                        )
                        msg = Image(
                            header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=cam.name),
                            height=int(cam.height_px),
                            width=int(cam.width_px),
                            encoding='mono8',
                            is_bigendian=0,
                            step=int(cam.width_px),
                            data=np.ascontiguousarray(img, dtype=np.uint8).reshape(-1),
                        )
                        bag.write_message(image_topic(cam.name), stamp, msg)
            first += n_frames
        info = bag.close()
    log.info('%s: %d messages, %d takes', path, info.message_count, len(takes))
    return info


def read_session_bag(
    path: Path | str,
    *,
    source: Literal['auto', 'markers', 'images'] = 'auto',
    detector: ImageDetector | None = None,
    msg_dir: Path | None = None,
) -> dict[str, Observations]:
    """Read a session bag back into one :class:`Observations` table per take.

    Takes come from the ``/mocap/session/takes`` records (see :class:`TakeRecord`); a
    bag without them (a plain live recording) is one take called ``recording``. Frame
    numbers are take-local (``frame_index - first_frame``, so ``0..F-1`` as in the
    simulator); rows are ordered by (frame, camera) with each camera's blob order kept;
    labels are ``UNLABELLED``. Cameras are in the take records' rig order, else in the
    order the bag's marker topics were declared.

    Args:
        path: bag directory or ``.mcap`` file.
        source: ``'markers'`` reads ``/mocap/<cam>/markers``; ``'images'`` runs
            ``detector`` on ``/mocap/<cam>/image_raw`` (frames matched by stamp: the
            take record's first stamp and rate, else one frame per distinct stamp);
            ``'auto'`` takes markers when the bag has them, else images.
        detector: the image hook (see :data:`ImageDetector`), required for images.
        msg_dir: ``mocap_calib_msgs`` ``.msg`` directory (default: found).

    Returns:
        ``{take name: Observations}`` in take order.

    Raises:
        BagError: unreadable bag (see :class:`BagReader`), no marker or image topics, an
            image bag without ``detector``, a camera or frame outside the take records.
    """
    path = Path(path)
    with BagReader(path, msg_dir=msg_dir) as bag:
        names = [t.name for t in bag.info.topics]
        marker_topics = [n for n in names if fnmatch.fnmatchcase(n, markers_topic('*'))]
        image_topics = [n for n in names if fnmatch.fnmatchcase(n, image_topic('*'))]
        if source == 'auto':
            source = 'markers' if marker_topics else 'images'
        wanted = marker_topics if source == 'markers' else image_topics
        if not wanted:
            kind = markers_topic('<cam>') if source == 'markers' else image_topic('<cam>')
            raise BagError(f'{path}: no {kind} topics in the bag (topics: {names})')
        detect = detector if detector is not None else _no_detector
        if source == 'images' and detector is None:
            raise BagError(
                f'{path}: the bag has images only ({len(image_topics)} image topics); pass '
                'detector=... (an ImageDetector, e.g. from mocap_calib.core.detect) to read it'
            )
        records = [r for _, r in take_records(bag)]
        if records:
            camera_names = list(records[0].camera_names)
            for r in records[1:]:
                if list(r.camera_names) != camera_names:
                    raise BagError(
                        f'{path}: {TAKES_TOPIC}: take {r.name!r} lists cameras '
                        f'{list(r.camera_names)}, the first take {camera_names}'
                    )
        else:
            suffix = '/markers' if source == 'markers' else '/image_raw'
            camera_names = [t[len('/mocap/') : -len(suffix)] for t in wanted]
        cam_index = {c: i for i, c in enumerate(camera_names)}
        n_takes = max(len(records), 1)
        frames: list[list[int]] = [[] for _ in range(n_takes)]
        cams: list[list[int]] = [[] for _ in range(n_takes)]
        uvs: list[list[npt.NDArray[np.float64]]] = [[] for _ in range(n_takes)]
        stamp_frames: dict[int, int] = {}

        def take_of(frame_index: int, where: str) -> tuple[int, int]:
            if not records:
                return 0, frame_index
            for k, r in enumerate(records):
                if r.contains(frame_index):
                    return k, frame_index - r.first_frame
            raise BagError(f'{where}: frame_index {frame_index} is in no take of {TAKES_TOPIC}')

        # The one conversion module (CONVENTIONS 3): it reads rosbags objects by attribute.
        from mocap_calib.core.errors import ObservationError
        from mocap_calib.ros.conversions import image_from_msg, observation_from_msg

        for m in bag.messages(wanted):
            where = f'{path}: topic {m.topic!r}'
            msg = m.message
            try:
                if source == 'markers':
                    fo = observation_from_msg(msg, topic=m.topic)
                    cam, frame_index, uv = fo.camera_name, fo.frame_index, fo.uv_px
                else:
                    cam = m.topic[len('/mocap/') : -len('/image_raw')]
                    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(
                        msg.header.stamp.nanosec
                    )
                    frame_index = _frame_from_stamp(stamp, records, stamp_frames, where)
                    image = image_from_msg(msg)
                    try:
                        uv = np.asarray(detect(image, cam), dtype=np.float64).reshape(-1, 2)
                    except MocapCalibError:
                        raise
                    except Exception as err:  # the hook is user code
                        raise BagError(
                            f'{where}: detector failed on frame {frame_index}: {err}'
                        ) from err
            except ObservationError as err:
                raise BagError(f'{path}: {err}') from err
            if cam not in cam_index:
                raise BagError(f'{where}: camera {cam!r} is not one of {camera_names}')
            k, local = take_of(frame_index, where)
            frames[k].append(local)
            cams[k].append(cam_index[cam])
            uvs[k].append(uv)

    out: dict[str, Observations] = {}
    take_names = [r.name for r in records] if records else ['recording']
    for k, name in enumerate(take_names):
        counts = np.array([u.shape[0] for u in uvs[k]], dtype=np.int64)
        if counts.sum() == 0:
            out[name] = Observations.empty(camera_names)
            continue
        frame = np.repeat(np.array(frames[k], dtype=np.int64), counts)
        cam_col = np.repeat(np.array(cams[k], dtype=np.int64), counts)
        uv_all = np.concatenate(uvs[k])
        order = np.lexsort((cam_col, frame))  # stable: each camera's blob order is kept
        obs = Observations(
            tuple(camera_names),
            frame[order],
            cam_col[order],
            uv_all[order],
            np.full(frame.size, UNLABELLED, dtype=np.int64),
        )
        out[name] = obs
    return out


def _no_detector(image: npt.NDArray[Any], camera: str) -> npt.ArrayLike:
    raise BagError(f'camera {camera!r}: no image detector given')


def _frame_from_stamp(
    stamp: int, records: Sequence[TakeRecord], seen: dict[int, int], where: str
) -> int:
    """Rig frame index of an image stamp (take records' rate, else distinct stamps)."""
    for r in records:
        offset = (stamp - r.first_stamp_ns) * r.rate_hz / 1e9
        local = int(round(offset))
        if 0 <= local < r.frame_count and abs(offset - local) < 0.25:
            return r.first_frame + local
    if records:
        raise BagError(f'{where}: image stamp {stamp} ns falls in no take of {TAKES_TOPIC}')
    if stamp not in seen:
        seen[stamp] = len(seen)
    return seen[stamp]
