"""Writing rosbag2 MCAP bags (:class:`BagWriter`) and recovering an interrupted one."""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import TYPE_CHECKING, Any

import yaml

from mocap_calib import __version__
from mocap_calib.core.errors import BagError, MocapCalibError
from mocap_calib.io.typestore import make_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

from mocap_calib.io.bags.format import (
    _COMPRESSIONS,
    INFINITE_DURATION,
    METADATA_VERSION,
    BagInfo,
    QosSpec,
    TopicInfo,
    _check_mcap_file,
    _dump_qos,
)
from mocap_calib.io.bags.reader import bag_info

__all__ = ['BagWriter', 'recover_bag']

log = logging.getLogger(__name__)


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
