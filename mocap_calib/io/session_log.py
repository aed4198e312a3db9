"""Append-only session file: what the calibrator collected, so a crash loses nothing.

One text line per record, flushed as it is written and fsynced at least every
``fsync_every_s``; floats are written with ``repr`` so a resumed session replays
bit-identical data and gives the same calibration as an uninterrupted one::

    # mocap_calib/session/1 {"mode": "full", "cameras": [...], ...}
    S <cam_idx> <frame_index> <u> <v> <u> <v> ...          static-frame blobs
    W <frame_index>[:<stamp_ns>] <length_mm|nan> <mask bits> <u> <v> ...
                                                            a matched wand frame
    E <UTC time> <text>                                     an event, in words (a stall
                                                            of the wand collection and its
                                                            end, a take ended early and why)

The wand frame's stamp identifies it when the session resumes (a restarted replay sends
the frames again, numbered again by a restarted matcher, with their stamps); files
without it still read.

A torn last line (the process died while writing it) is ignored on reading.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import numpy.typing as npt

from mocap_calib.core.errors import InputError
from mocap_calib.core.geometry.camera import Array

__all__ = ['SessionLog', 'SessionFile', 'SessionRecords', 'read_session_log', 'set_aside']

_MAGIC = '# mocap_calib/session/1 '


@dataclass(frozen=True, slots=True)
class SessionRecords:
    """A session file read back.

    Attributes:
        header: the session's start parameters (mode, cameras, method, ...).
        static: (cam_idx, frame_index, uv_px (N, 2)) per static record, in file order.
        wand: (frame_index, uv_px (2, C, 2), mask (2, C), length_mm | None, stamp_ns |
            None) per wand record.
        torn_lines: lines dropped because they were cut short.
        events: (UTC time ``YYYY-MM-DDTHH:MM:SS.fffZ``, text) per event record.
    """

    header: dict[str, Any]
    static: tuple[tuple[int, int, Array], ...]
    wand: tuple[tuple[int, Array, npt.NDArray[np.bool_], float | None, int | None], ...]
    torn_lines: int
    events: tuple[tuple[str, str], ...] = ()


class SessionLog:
    """Writer of a session file (a new file per calibration start).

    Args:
        path: the file; an existing one is replaced (the previous session is over)
            unless ``header`` is None, which appends to it (a resumed session).
        header: JSON-serialisable start parameters, or None to append.
        fsync_every_s: longest time between fsyncs.
    """

    def __init__(
        self, path: Path, header: dict[str, Any] | None, *, fsync_every_s: float = 0.5
    ) -> None:
        self.path = Path(path)
        self._fsync_every_s = fsync_every_s
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            mode = 'a' if header is None else 'w'
            self._fh: TextIO | None = open(self.path, mode, encoding='utf-8')  # noqa: SIM115
        except OSError as err:
            raise InputError(
                f'{self.path}: cannot write the session file: {err.strerror}'
            ) from err
        self._last_sync = 0.0
        if header is not None:
            self._write(_MAGIC + json.dumps(header, sort_keys=True), sync=True)

    def _write(self, line: str, *, sync: bool = False) -> None:
        if self._fh is None:
            return
        self._fh.write(line + '\n')
        self._fh.flush()
        now = time.monotonic()
        if sync or now - self._last_sync >= self._fsync_every_s:
            os.fsync(self._fh.fileno())
            self._last_sync = now

    def static(self, cam_idx: int, frame_index: int, uv_px: Array) -> None:
        """Record one camera's static-frame blobs of one frame."""
        vals = ' '.join(repr(float(x)) for x in uv_px.reshape(-1))
        self._write(f'S {cam_idx} {frame_index} {vals}'.rstrip())

    def wand(
        self,
        frame_index: int,
        uv_px: Array,
        mask: npt.NDArray[np.bool_],
        length_mm: float | None,
        stamp_ns: int | None = None,
    ) -> None:
        """Record one matched wand frame (with its stamp, which identifies it)."""
        bits = ''.join('1' if b else '0' for b in mask.reshape(-1))
        vals = ' '.join(repr(float(x)) for x in uv_px.reshape(-1))
        length = 'nan' if length_mm is None else repr(float(length_mm))
        frame = f'{frame_index}' if stamp_ns is None else f'{frame_index}:{int(stamp_ns)}'
        self._write(f'W {frame} {length} {bits} {vals}')

    def event(self, text: str, *, wall_s: float | None = None) -> None:
        """Record an event in words (one line: newlines become spaces), stamped with the
        UTC time ``wall_s`` (default now); fsynced at once."""
        wall = time.time() if wall_s is None else wall_s
        stamp = (
            time.strftime('%Y-%m-%dT%H:%M:%S', time.gmtime(wall)) + f'.{int(wall % 1 * 1000):03d}Z'
        )
        self._write(f'E {stamp} ' + ' '.join(text.split()), sync=True)

    def close(self) -> None:
        """fsync and close."""
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None


def set_aside(path: Path, suffix: str) -> Path:
    """Rename ``path`` to ``path + suffix`` (``.1``, ``.2``, ... when taken); the new path."""
    target = path.with_name(path.name + suffix)
    n = 0
    while target.exists():
        n += 1
        target = path.with_name(f'{path.name}{suffix}.{n}')
    path.replace(target)
    return target


class SessionFile:
    """The calibrator's session file over its calibrations: one :class:`SessionLog` at
    a time at ``path``; a finished one is renamed (``.done``, ``.cancelled``), one that
    is in the way of a new start or cannot be resumed is set aside, never deleted.

    Args:
        path: the file (``<output_dir>/session.log`` by default).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._log: SessionLog | None = None

    @property
    def open(self) -> bool:
        """A calibration is being recorded."""
        return self._log is not None

    def begin(self, header: dict[str, Any], *, earlier: str) -> Path | None:
        """Start a new file for a calibration started with ``header``; a file still at
        ``path`` (a failed session, or an earlier process's not resumed) is set aside
        with the suffix ``earlier`` first. Returns where it went (None: no file was there).

        Raises:
            InputError: the new file cannot be written (nothing is recorded).
        """
        self.end(None)
        kept = set_aside(self.path, earlier) if self.path.exists() else None
        self._log = SessionLog(self.path, header)
        return kept

    def read(self, n_cameras: int) -> SessionRecords:
        """Read the file back (:func:`read_session_log`), to resume its session."""
        return read_session_log(self.path, n_cameras)

    def reopen(self) -> None:
        """Append to the file from now on (its session resumed).

        Raises:
            InputError: it cannot be appended to.
        """
        self._log = SessionLog(self.path, None)

    def set_aside(self, suffix: str) -> Path:
        """Rename the file out of the way (:func:`set_aside`); where it went."""
        self.end(None)
        return set_aside(self.path, suffix)

    def end(self, suffix: str | None) -> None:
        """Close the file of the calibration under way and rename it to ``path +
        suffix`` (None: leave it at ``path``). Nothing without one."""
        if self._log is None:
            return
        self._log.close()
        self._log = None
        if suffix is not None:
            self.path.replace(self.path.with_suffix(suffix))

    def static(self, cam_idx: int, frame_index: int, uv_px: Array) -> None:
        """:meth:`SessionLog.static`, while recording."""
        if self._log is not None:
            self._log.static(cam_idx, frame_index, uv_px)

    def event(self, text: str) -> None:
        """:meth:`SessionLog.event`, while recording."""
        if self._log is not None:
            self._log.event(text)

    def wand(
        self,
        frame_index: int,
        uv_px: Array,
        mask: npt.NDArray[np.bool_],
        length_mm: float | None,
        stamp_ns: int | None = None,
    ) -> None:
        """:meth:`SessionLog.wand`, while recording."""
        if self._log is not None:
            self._log.wand(frame_index, uv_px, mask, length_mm, stamp_ns)


def read_session_log(path: Path, n_cameras: int) -> SessionRecords:
    """Read a session file; a torn last line is dropped and counted.

    Raises:
        InputError: no file, not a session file, or a corrupt line before the last one;
            the message names the file and line.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding='utf-8').split('\n')
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f'{path}: cannot read the session file: {err}') from err
    if not lines or not lines[0].startswith(_MAGIC):
        raise InputError(f'{path}:1: not a mocap_calib session file')
    try:
        header = json.loads(lines[0][len(_MAGIC) :])
    except (json.JSONDecodeError, RecursionError) as err:
        raise InputError(f'{path}:1: corrupt session header: {err}') from err
    if not isinstance(header, dict):
        raise InputError(f'{path}:1: corrupt session header: not a JSON object')
    complete = lines[1:-1]  # every complete record ends with a newline
    torn = 1 if lines[-1] != '' else 0
    static: list[tuple[int, int, Array]] = []
    wand: list[tuple[int, Array, npt.NDArray[np.bool_], float | None, int | None]] = []
    events: list[tuple[str, str]] = []
    for lineno, line in enumerate(complete, start=2):
        parts = line.split(' ')
        try:
            if parts[0] == 'S':
                uv = np.array([float(x) for x in parts[3:]], dtype=np.float64).reshape(-1, 2)
                static.append((int(parts[1]), _frame(parts[2]), uv))
            elif parts[0] == 'W':
                bits = parts[3]
                if len(bits) != 2 * n_cameras:
                    raise ValueError(f'{len(bits)} mask bits for {n_cameras} cameras')
                mask = np.array([b == '1' for b in bits]).reshape(2, n_cameras)
                uv = np.array([float(x) for x in parts[4:]], dtype=np.float64).reshape(
                    2, n_cameras, 2
                )
                length = float(parts[2])
                frame, _, stamp = parts[1].partition(':')
                wand.append((
                    _frame(frame), uv, mask, None if np.isnan(length) else length,
                    _frame(stamp) if stamp else None,
                ))  # fmt: skip
            elif parts[0] == 'E':
                if len(parts) < 3:
                    raise ValueError('event without time and text')
                events.append((parts[1], ' '.join(parts[2:])))
            else:
                raise ValueError(f'unknown record {parts[0]!r}')
        except (ValueError, IndexError) as err:
            raise InputError(f'{path}:{lineno}: corrupt session record: {err}') from err
    return SessionRecords(header, tuple(static), tuple(wand), torn, tuple(events))


def _frame(text: str) -> int:
    value = int(text)
    if not 0 <= value < 2**63:
        raise ValueError(f'frame index {value} out of range')
    return value
