"""Our own stream messages read from and written to their serialized (CDR) bytes.

At 4 cameras x 240 Hz the matcher and calibrator spend more on rosidl's Python message
objects than on the data: turning one ``MarkerObservations`` into a Python object and
that into a :class:`~mocap_calib.io.messages.FrameObservation` costs ~80 us of CPU, one
``MatchedFrame`` built field by field and converted for publishing more. The nodes take
their camera streams as bytes (``raw=True`` subscriptions) and publish matched frames as
bytes; this module reads and writes those bytes for the two fixed layouts of
``msg_defs/`` directly:

* :func:`observation_from_cdr`: ``MarkerObservations`` -> ``FrameObservation``, with the
  checks of :func:`~mocap_calib.io.messages.observation_from_msg` (the typed path: both
  give the same observation, ``test/io/test_cdr.py``);
* :func:`matched_frame_cdr`: a matcher result -> ``MatchedFrame`` bytes, the fields of
  :func:`mocap_calib.ros.conversions.matched_frame_msg` (which stays the typed writer);
* :func:`matched_frame_from_cdr`: ``MatchedFrame`` bytes -> a :class:`MatchedFrameView`,
  read by the readers of :mod:`mocap_calib.io.messages` as they read the typed message
  (the calibrator's ``/mocap/matched``: rclpy's message objects cost 0.4 ms a frame).

The encoding is the one ROS 2 Jazzy's middleware uses: a 4-byte encapsulation header
(``00 01``: plain CDR, little endian) then each field aligned to its own size (8 at most)
counted from the end of that header; a sequence is its uint32 length then its elements
(aligned only when there is one). Bytes of another encapsulation are refused, naming the
topic. No rclpy here: the layout is ROS-free data.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.matching.results import MatchedFrameResult

__all__ = [
    'CDR_LE',
    'read_observation',
    'topic_camera',
    'observation_from_cdr',
    'matched_frame_cdr',
    'MatchedFrameView',
    'MatchedMarkerView',
    'matched_frame_from_cdr',
    'read_matched_frame',
]

#: Encapsulation header of plain little-endian CDR.
CDR_LE = b'\x00\x01\x00\x00'

_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_U64 = struct.Struct('<Q')
_SIZE = struct.Struct('<II')


class _Reader:
    """Reads fields of a CDR body; any overrun is an ObservationError naming ``where``."""

    __slots__ = ('data', 'pos', 'where')

    def __init__(self, data: bytes, where: str) -> None:
        if data[:2] != CDR_LE[:2]:
            raise ObservationError(
                f'{where}: serialized message with encapsulation {data[:2].hex() or "none"}, '
                f'not little-endian CDR ({CDR_LE[:2].hex()})'
            )
        self.data, self.pos, self.where = data, 4, where

    def _align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def _need(self, n: int) -> int:
        start = self.pos
        if start + n > len(self.data):
            raise ObservationError(
                f'{self.where}: serialized message truncated ({len(self.data)} bytes, a field '
                f'needs {start + n})'
            )
        self.pos = start + n
        return start

    def u32(self) -> int:
        self._align(4)
        return int(_U32.unpack_from(self.data, self._need(4))[0])

    def u64(self) -> int:
        self._align(8)
        return int(_U64.unpack_from(self.data, self._need(8))[0])

    def stamp_ns(self) -> int:
        self._align(4)
        sec, nsec = _STAMP.unpack_from(self.data, self._need(8))
        return int(sec) * 1_000_000_000 + int(nsec)

    def string(self) -> str:
        n = self.u32()
        start = self._need(n)
        return self.data[start : start + max(n - 1, 0)].decode('utf-8', errors='replace')

    def array(self, dtype: str, itemsize: int) -> np.ndarray[Any, Any]:
        n = self.u32()
        if n == 0:
            return np.zeros(0, dtype=dtype)
        self._align(itemsize)
        start = self._need(n * itemsize)
        return np.frombuffer(self.data, dtype=dtype, count=n, offset=start)


def topic_camera(topic: str) -> str:
    """The camera of a stream topic ``/mocap/<cam>/markers`` ('' for another shape)."""
    return topic.split('/')[2] if topic.count('/') >= 3 else ''


def read_observation(msg: Any, *, topic: str = '') -> Any:
    """A ``MarkerObservations`` as a :class:`~mocap_calib.io.messages.FrameObservation`,
    whether it came as its serialized bytes (a node's raw subscription) or as a message
    object (a typed subscription, a bag, a test): the one reader of the live nodes.

    Raises:
        ObservationError: what :func:`observation_from_cdr` or
            :func:`~mocap_calib.io.messages.observation_from_msg` refuses, naming
            ``topic`` (the typed message's camera topic when none is given).
    """
    if isinstance(msg, bytes | bytearray | memoryview):
        return observation_from_cdr(msg, topic=topic)
    from mocap_calib.io.messages import observation_from_msg

    name = getattr(msg, 'camera_name', '')
    return observation_from_msg(msg, topic=topic or (f'/mocap/{name}/markers' if name else ''))


def observation_from_cdr(data: bytes, *, topic: str = '') -> Any:
    """Serialized ``MarkerObservations`` -> :class:`~mocap_calib.io.messages.FrameObservation`.

    The fixed layout read in one pass of offsets (a live node reads ~1000 of these a
    second: every Python call counts), then checked by
    :func:`~mocap_calib.io.messages.frame_observation`.

    Raises:
        ObservationError: not little-endian CDR, truncated, or what
            :func:`~mocap_calib.io.messages.observation_from_msg` refuses (naming the
            topic, camera and frame).
    """
    from mocap_calib.io.messages import frame_observation

    data = bytes(data)
    where = topic or 'markers'
    if data[:2] != CDR_LE[:2]:
        _Reader(data, where)  # raises, naming the encapsulation
    try:
        sec, nsec = _STAMP.unpack_from(data, 4)
        n = _U32.unpack_from(data, 12)[0]  # header.frame_id, skipped
        pos = 16 + n
        pos += -pos % 4  # offsets count from byte 4: 4-alignment is the same
        n = _U32.unpack_from(data, pos)[0]
        name = data[pos + 4 : pos + 3 + n].decode('utf-8', errors='replace') if n else ''
        pos += 4 + n
        pos += -(pos - 4) % 8
        frame_index = _U64.unpack_from(data, pos)[0]
        pos += 8
        arrays = []
        for dtype, size in _OBS_ARRAYS:
            pos += -pos % 4
            n = _U32.unpack_from(data, pos)[0]
            pos += 4
            if n:
                pos += -(pos - 4) % size
                arrays.append(np.frombuffer(data, dtype=dtype, count=n, offset=pos))
                pos += n * size
            else:
                arrays.append(_EMPTY[dtype])
        pos += -pos % 4
        w, h = _SIZE.unpack_from(data, pos)
    except (struct.error, ValueError):  # an offset beyond the end
        _observation_slow(data, where)  # raises, naming the field that overran
        raise ObservationError(f'{where}: serialized message truncated') from None
    u, v, size = arrays[0], arrays[1], arrays[2]
    return frame_observation(
        name, int(frame_index), sec * 1_000_000_000 + nsec, u, v, size, w, h, topic=topic
    )


#: The four sequences of ``MarkerObservations`` after ``frame_index``: u, v, size,
#: intensity (dtype, item size).
_OBS_ARRAYS = (('<f8', 8), ('<f8', 8), ('<f4', 4), ('<f4', 4))
_EMPTY = {dtype: np.zeros(0, dtype=dtype) for dtype, _ in _OBS_ARRAYS}


def _observation_slow(data: bytes, where: str) -> None:
    """Read ``data`` field by field to raise the ObservationError naming what overran."""
    r = _Reader(data, where)
    r.stamp_ns()
    r.string()
    r.string()
    r.u64()
    for dtype, size in _OBS_ARRAYS:
        r.array(dtype, size)
    r._align(4)
    r._need(8)


def _pad(out: bytearray, n: int) -> None:
    out += bytes(-(len(out) - 4) % n)


def _string(out: bytearray, text: str) -> None:
    raw = text.encode()
    _pad(out, 4)
    out += _U32.pack(len(raw) + 1)
    out += raw
    out += b'\x00'


def _sequence(out: bytearray, values: np.ndarray[Any, Any], itemsize: int) -> None:
    _pad(out, 4)
    out += _U32.pack(values.size)
    if values.size:
        _pad(out, itemsize)
        out += values.tobytes()


_F64 = struct.Struct('<d')
_COUNTS = struct.Struct('<IIIII')


def matched_frame_cdr(result: MatchedFrameResult, *, stamp_ns: int, world_frame: str) -> bytes:
    """Matcher result of one frame -> serialized ``mocap_calib_msgs/MatchedFrame`` (the
    fields :func:`mocap_calib.ros.conversions.matched_frame_msg` writes: one marker per
    live slot, ``position_mm`` and ``reprojection_rms_px`` only where triangulated this
    frame, 0 otherwise)."""
    out = bytearray(CDR_LE)
    out += _STAMP.pack(int(stamp_ns // 1_000_000_000), int(stamp_ns % 1_000_000_000))
    _string(out, world_frame)
    _pad(out, 8)
    out += _U64.pack(int(result.frame))
    _pad(out, 4)
    out += _U32.pack(len(result.camera_names))
    for name in result.camera_names:
        _string(out, name)
    _pad(out, 4)
    live = np.flatnonzero(result.track_id >= 0).tolist()
    out += _U32.pack(len(live))
    for k in live:  # as MatchedFrameResult.markers, without its copies
        cams = np.flatnonzero(result.measured[k] | result.filled[k])
        _pad(out, 4)
        out += _U32.pack(int(result.track_id[k]))
        _sequence(out, cams.astype('<u2'), 2)
        uv = result.uv_px[k, cams].astype('<f8')
        _sequence(out, np.ascontiguousarray(uv[:, 0]), 8)
        _sequence(out, np.ascontiguousarray(uv[:, 1]), 8)
        _sequence(out, result.filled[k, cams].astype(np.uint8), 1)
        _pad(out, 8)
        valid = bool(result.point_measured[k])
        if valid:
            out += result.points_w_mm[k].astype('<f8').tobytes()
        else:
            out += bytes(24)
        out.append(1 if valid else 0)
        _pad(out, 8)
        out += _F64.pack(float(result.reprojection_rms_px[k]) if valid else 0.0)
    st = result.stats
    _pad(out, 4)
    out += _COUNTS.pack(
        int(st.blobs_total),
        int(st.blobs_used),
        int(st.blobs_dropped_ghost),
        int(st.blobs_dropped_merged),
        int(st.blobs_dropped_unmatched),
    )
    out.append(1 if st.wand_valid else 0)
    return bytes(out)


@dataclass(frozen=True, slots=True)
class _Stamp:
    sec: int
    nanosec: int


@dataclass(frozen=True, slots=True)
class _Header:
    stamp: _Stamp
    frame_id: str


@dataclass(frozen=True, slots=True)
class _Point:
    x: float
    y: float
    z: float


@dataclass(frozen=True, slots=True)
class MatchedMarkerView:
    """One ``MatchedMarker`` read from its bytes: the message's field names and values
    (sequences as lists), so the readers of :mod:`mocap_calib.io.messages` take it as
    the typed message."""

    track_id: int
    camera_indices: list[int]
    u_px: list[float]
    v_px: list[float]
    filled: list[bool]
    position_mm: _Point
    position_valid: bool
    reprojection_rms_px: float


@dataclass(frozen=True, slots=True)
class MatchedFrameView:
    """One ``MatchedFrame`` read from its bytes (:func:`matched_frame_from_cdr`): the
    message's fields by their names (``header.stamp.sec``, ``markers[k].u_px``, ...)."""

    header: _Header
    frame_index: int
    camera_names: tuple[str, ...]
    markers: tuple[MatchedMarkerView, ...]
    blobs_total: int
    blobs_used: int
    blobs_dropped_ghost: int
    blobs_dropped_merged: int
    blobs_dropped_unmatched: int
    wand_valid: bool


_POINT_RMS = struct.Struct('<dddBxxxxxxxd')  # position_mm, position_valid, (pad), rms


def matched_frame_from_cdr(data: bytes, *, topic: str = '') -> MatchedFrameView:
    """Serialized ``mocap_calib_msgs/MatchedFrame`` -> :class:`MatchedFrameView`.

    One pass of offsets, as :func:`observation_from_cdr` (the calibrator reads 240 of
    these a second); bytes after the message (rclpy's serialization may leave some) are
    not read.

    Raises:
        ObservationError: not little-endian CDR, or truncated (naming ``topic``).
    """
    data = bytes(data)
    where = topic or 'matched'
    if data[:2] != CDR_LE[:2]:
        _Reader(data, where)  # raises, naming the encapsulation
    u32, f64 = _U32.unpack_from, '<f8'
    try:
        sec, nsec = _STAMP.unpack_from(data, 4)
        n = u32(data, 12)[0]
        frame_id = data[16 : 15 + n].decode('utf-8', errors='replace') if n else ''
        pos = 16 + n
        pos += -(pos - 4) % 8
        frame_index = _U64.unpack_from(data, pos)[0]
        pos += 8
        names = []
        count, pos = u32(data, pos)[0], pos + 4
        for _ in range(count):
            pos += -pos % 4  # offsets count from byte 4: 4-alignment is the same
            n = u32(data, pos)[0]
            names.append(data[pos + 4 : pos + 3 + n].decode('utf-8', errors='replace'))
            pos += 4 + n
        pos += -pos % 4
        markers = []
        count, pos = u32(data, pos)[0], pos + 4
        for _ in range(count):
            pos += -pos % 4
            track_id, n = _SIZE.unpack_from(data, pos)  # track_id, len(camera_indices)
            pos += 8
            cams = np.frombuffer(data, '<u2', n, pos).tolist() if n else []
            pos += 2 * n
            seqs = []
            for _seq in range(2):  # u_px, v_px
                pos += -pos % 4
                n = u32(data, pos)[0]
                pos += 4
                if n:
                    pos += -(pos - 4) % 8
                    seqs.append(np.frombuffer(data, f64, n, pos).tolist())
                    pos += 8 * n
                else:
                    seqs.append([])
            pos += -pos % 4
            n = u32(data, pos)[0]
            filled = [b != 0 for b in data[pos + 4 : pos + 4 + n]]
            pos += 4 + n
            pos += -(pos - 4) % 8
            x, y, z, valid, rms = _POINT_RMS.unpack_from(data, pos)
            pos += _POINT_RMS.size
            markers.append(MatchedMarkerView(
                track_id, cams, seqs[0], seqs[1], filled, _Point(x, y, z), valid != 0, rms
            ))  # fmt: skip
        pos += -pos % 4
        counts = _COUNTS.unpack_from(data, pos)
        wand_valid = data[pos + _COUNTS.size] != 0
    except (struct.error, ValueError, IndexError):  # an offset beyond the end
        raise ObservationError(f'{where}: serialized message truncated') from None
    header = _Header(_Stamp(sec, nsec), frame_id)
    return MatchedFrameView(header, frame_index, tuple(names), tuple(markers), *counts, wand_valid)


def read_matched_frame(msg: Any, *, topic: str = '') -> Any:
    """A ``MatchedFrame`` as the readers of :mod:`mocap_calib.io.messages` read it: its
    serialized bytes as a :class:`MatchedFrameView`, a message object as it is.

    Raises:
        ObservationError: bytes :func:`matched_frame_from_cdr` refuses.
    """
    if isinstance(msg, bytes | bytearray | memoryview):
        return matched_frame_from_cdr(msg, topic=topic)
    return msg
