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
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import TYPE_CHECKING, Any

from mocap_calib.core.errors import BagError
from mocap_calib.io.typestore import make_typestore, register_embedded

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

from mocap_calib.io.bags.format import (
    METADATA_VERSION,
    BagInfo,
    BagMessage,
    QosSpec,
    TopicInfo,
    _check_mcap_file,
    _load_metadata,
    _what,
)

__all__ = ['BagReader', 'iter_messages', 'bag_info']

log = logging.getLogger(__name__)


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
                'salvaged with mocap_calib.io.bags.writer.recover_bag)'
            ) from err
        self._reader = reader
        try:
            try:
                self._info = self._make_info()
            except (ValueError, KeyError, TypeError) as err:  # damaged QoS or metadata
                raise BagError(f'{self.path}: damaged bag metadata ({what}): {err}') from err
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
            try:
                qos = tuple(QosSpec.from_rosbags(q) for q in conn.ext.offered_qos_profiles)
            except (ArithmeticError, AttributeError, TypeError, ValueError) as exc:
                raise BagError(
                    f'{self.path}: topic {conn.topic!r}: its offered QoS profile is damaged '
                    f'({type(exc).__name__}: {exc}); re-record the bag or fix its metadata'
                ) from exc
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
