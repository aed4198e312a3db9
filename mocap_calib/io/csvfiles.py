"""CSV observations (ARCHITECTURE.md file contracts): ``frame,camera,u,v`` (+ ``label``,
``size``: the blob diameter in px, read when the header has it, empty = unknown).

One row per blob, header required; ``camera`` is a name or a 0-based integer index;
pixel origin at the centre of the top-left pixel (OpenCV convention). Matched output adds
``marker`` (track id) and ``filled`` columns.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.io.atomic import atomic_write_text
from mocap_calib.io.csv_layout import CsvLayout

__all__ = ['CsvLimits', 'read_observations', 'write_observations', 'format_rows']

_REQUIRED = ('frame', 'camera', 'u', 'v')


@dataclass(frozen=True, slots=True)
class CsvLimits:
    """How much one observations CSV may hold; beyond a limit it is refused while being
    read (nothing more is parsed), with the limit's name in the message.

    The defaults are far above a real take (12 cameras x 4 blobs x 120 Hz x 10 min is
    3.5 M blobs) and keep a read under about 1 GB: the parsed table takes 40 bytes per
    blob, the reading at most twice that.

    Attributes:
        max_blobs: rows of the whole file.
        max_frames: distinct frame indices.
        max_blobs_per_frame: rows of one camera in one frame (a detector that found
            noise gives thousands).
        max_cameras: distinct cameras.
    """

    max_blobs: int = 10_000_000
    max_frames: int = 2_000_000
    max_blobs_per_frame: int = 256
    max_cameras: int = 256

    def __post_init__(self) -> None:
        for name in ('max_blobs', 'max_frames', 'max_blobs_per_frame', 'max_cameras'):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ObservationError(f'CSV limit {name} must be an integer >= 1, got {value!r}')


#: Rows parsed into Python objects before they are packed into arrays.
_CHUNK_ROWS = 65_536
#: Rows between two progress reports (about 2.5 MB of a typical file).
_PROGRESS_ROWS = 65_536


def read_observations(
    path: Path,
    *,
    camera_names: Sequence[str] | None = None,
    image_sizes_px: Sequence[tuple[int, int]] | None = None,
    layout: CsvLayout | None = None,
    limits: CsvLimits | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> Observations:
    """Read the CSV contract (or another tool's long form) into an :class:`Observations` table.

    The file is read streaming: line by line, packed into arrays every 65536 rows, so the
    memory used is about twice the parsed table (40 bytes per blob), whatever its size.

    Args:
        path: the CSV file.
        camera_names: the rig's cameras; names must be among them and integer indices
            refer to them. Without it, cameras are taken in order of first appearance
            (integer indices become ``cam<i>``).
        image_sizes_px: (width, height) per camera of ``camera_names``; pixels outside
            the image are refused.
        layout: another tool's column names, row filters and pixel origin
            (:mod:`mocap_calib.io.csv_layout`); default ours.
        limits: the largest file accepted (default :class:`CsvLimits`).
        progress: ``progress(text, done_bytes, total_bytes)``, the bytes of the file read
            so far of its size: once before the first row (0), every 65536 rows (less
            than the size), and once after the last (``total_bytes``) when the file was
            read and checked whole; ``text`` says
            the blobs read (``<path>: <n> blobs read``). The command shows it
            (:mod:`mocap_calib.cli.progress`).

    Raises:
        ObservationError: naming the file and line (missing column, text in a number,
            NaN/inf, negative frame, unknown camera, out-of-image pixel naming the camera
            and frame, duplicate row, no row kept by the filters, a limit of ``limits``
            passed).
    """
    path = Path(path)
    limits = limits or CsvLimits()
    try:
        # utf-8-sig: a leading BOM (spreadsheets) is dropped
        fh = open(path, encoding='utf-8-sig', newline='')  # noqa: SIM115 (closed below)
    except OSError as err:
        raise ObservationError(f'{path}: cannot read: {err.strerror or err}') from err
    try:
        with fh:
            _refuse_far_too_large(fh, path, limits)
            fast = _read_plain(fh, path, camera_names, image_sizes_px, layout, limits, progress)
            if fast is not None:
                return fast
            fh.seek(0)
            return _read(fh, path, camera_names, image_sizes_px, layout, limits, progress)
    except UnicodeDecodeError as err:
        raise ObservationError(f'{path}: not a UTF-8 text file') from err
    except OSError as err:
        raise ObservationError(f'{path}: cannot read: {err.strerror or err}') from err


#: Bytes sampled at the start of a file to estimate its rows.
_SAMPLE_BYTES = 1 << 20


def _refuse_far_too_large(fh: io.TextIOBase, path: Path, limits: CsvLimits) -> None:
    """Refuse at once a file whose estimated rows (its size over the mean line length of
    its first MB) are more than twice ``max_blobs``: reading it to the limit takes minutes
    (a 1 GB file holds ~37 M rows)."""
    size = os.fstat(fh.fileno()).st_size
    if size <= _SAMPLE_BYTES:
        return
    with open(path, 'rb') as raw:
        lines = raw.read(_SAMPLE_BYTES).count(b'\n')
    rows = size / _SAMPLE_BYTES * max(lines, 1)
    if rows > 2 * limits.max_blobs:
        raise ObservationError(
            f'{path}: about {rows / 1e6:.0f} M rows ({size / 2**20:.0f} MB at '
            f'{_SAMPLE_BYTES / max(lines, 1):.0f} bytes a line), more than twice max_blobs '
            f'({limits.max_blobs}); nothing read. Raise the limit (--max-blobs) to read a '
            'larger take, about 80 bytes of memory per blob'
        )


class _Columns:
    """Parsed rows, packed into arrays chunk by chunk."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, int, int, float, float, int]] = []
        self.chunks: list[np.ndarray] = []  # (n, 4) int64: line, frame, cam, label
        self.uv: list[np.ndarray] = []  # (n, 2) float64
        self.count = 0

    def pack(self) -> tuple[np.ndarray, np.ndarray] | None:
        if not self.rows:
            return None
        ints = np.array([(r[0], r[1], r[2], r[5]) for r in self.rows], dtype=np.int64)
        uv = np.array([(r[3], r[4]) for r in self.rows], dtype=np.float64)
        self.rows = []
        self.chunks.append(ints)
        self.uv.append(uv)
        return ints, uv


#: The largest file :func:`_read_plain` tries (bytes): read whole, below one chunk of rows.
_PLAIN_MAX_BYTES = 4 << 20
_INT = r'[0-9]{1,18}'
_FLOAT = r'[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]{1,3})?'
#: Lines of plain decimals (one pass of the regex engine over a joined column).
_PLAIN_INTS = re.compile(rf'(?:{_INT}\n)*{_INT}', re.ASCII)
_PLAIN_FLOATS = re.compile(rf'(?:{_FLOAT}\n)*{_FLOAT}', re.ASCII)


# Long: the same table as _read from a plain file, every condition that _read could refuse or
# read otherwise sending the file to _read instead.
def _read_plain(
    fh: io.TextIOBase,
    path: Path,
    camera_names: Sequence[str] | None,
    image_sizes_px: Sequence[tuple[int, int]] | None,
    layout: CsvLayout | None,
    limits: CsvLimits,
    progress: Callable[[str, int, int], None] | None,
) -> Observations | None:
    """:func:`_read`'s table, column by column, for a plain file; None: read it by :func:`_read`.

    Plain: at most :data:`_PLAIN_MAX_BYTES` and fewer rows than one chunk, no quote, CR or
    NUL (so a CSV record is a line split at its commas), no blank row, every row with the
    header's fields, no ``--where`` filter or ``size`` column, every frame and label a
    plain decimal (``[0-9]{1,18}``) or an empty label, every pixel a plain finite decimal
    inside the image, every camera a known name (``camera_names``) or a non-numeric one.
    The per-row Python of :func:`_read` (~10 us a row) is then a few vectorised passes;
    anything else, including every file :func:`_read` refuses, goes to :func:`_read`,
    which names the line. The duplicate and per-frame checks are :func:`_read`'s own, on
    the same arrays with the same line numbers.
    """
    total_bytes = os.fstat(fh.fileno()).st_size
    lay = layout or CsvLayout()
    if total_bytes > _PLAIN_MAX_BYTES or lay.where:
        return None
    text = fh.read()
    if '"' in text or '\r' in text or '\x00' in text:
        return None
    lines = text.split('\n')
    if lines and lines[-1] == '':
        lines.pop()
    if len(lines) < 2 or len(lines) - 1 >= min(_CHUNK_ROWS, limits.max_blobs + 1):
        return None
    header = [h.strip() for h in lines[0].split(',')]
    index = {name: header.index(name) for name in header}
    need = [lay.header_name(c) for c in _REQUIRED]
    has_label = 'label' in lay.columns or lay.header_name('label') in index
    if any(c not in index for c in need) or lay.header_name('size') in index:
        return None
    if 'label' in lay.columns and lay.header_name('label') not in index:
        return None
    width = len(header)
    rows = [ln.split(',') for ln in lines[1:]]
    if any(len(r) != width for r in rows):
        return None
    cells = list(zip(*rows, strict=True))

    def column(ours: str) -> tuple[str, ...]:
        return cells[index[lay.header_name(ours)]]

    frames, cams_text, us, vs = (column(c) for c in _REQUIRED)
    if not _PLAIN_INTS.fullmatch('\n'.join(frames)):
        return None
    if not _PLAIN_FLOATS.fullmatch('\n'.join((*us, *vs))):
        return None
    labels = np.full(len(rows), UNLABELLED, dtype=np.int64)
    if has_label:
        lab = [x.strip() for x in column('label')]
        if not _PLAIN_INTS.fullmatch('\n'.join(x for x in lab if x) or '0'):
            return None
        labels = np.array([int(x) if x else UNLABELLED for x in lab], dtype=np.int64)
    cams = [c.strip() for c in cams_text]
    if camera_names is not None:
        names = list(camera_names)
        lookup = {n: i for i, n in reversed(list(enumerate(names)))}
        if any(c not in lookup for c in set(cams)):
            return None
    else:
        names = list(dict.fromkeys(cams))
        if any(not c or c.isdecimal() for c in names):
            return None
        lookup = {n: i for i, n in enumerate(names)}
    if len(names) > limits.max_cameras:
        return None
    offset = lay.offset_px
    uv = np.empty((len(rows), 2), dtype=np.float64)
    uv[:, 0] = [float(x) for x in us]
    uv[:, 1] = [float(x) for x in vs]
    if not np.all(np.isfinite(uv)):
        return None
    uv -= offset
    cam_idx = np.array([lookup[c] for c in cams], dtype=np.int64)
    if np.any(uv < -0.5):
        return None
    if image_sizes_px is not None:
        if len(image_sizes_px) < len(names):
            return None
        wh = np.array([image_sizes_px[i] for i in range(len(names))], dtype=np.float64)
        if np.any(uv > wh[cam_idx] - 0.5):
            return None
    ints = np.empty((len(rows), 4), dtype=np.int64)
    ints[:, 0] = np.arange(2, len(rows) + 2)
    ints[:, 1] = [int(f) for f in frames]
    ints[:, 2] = cam_idx
    ints[:, 3] = labels
    _check_duplicates(path, ints, uv)
    _check_frames(path, ints, names, limits, final=True)
    if progress is not None:
        progress(f'{path}: 0 blobs read', 0, total_bytes)
        progress(f'{path}: {len(ints)} blobs read', total_bytes, total_bytes)
    return Observations(
        tuple(names),
        np.ascontiguousarray(ints[:, 1]),
        np.ascontiguousarray(ints[:, 2]),
        uv,
        np.ascontiguousarray(ints[:, 3]),
        None,
    )


# Long: one streaming pass over the CSV rows with per-line error messages (line numbers); the state
# of the pass stays local.
def _read(
    fh: io.TextIOBase,
    path: Path,
    camera_names: Sequence[str] | None,
    image_sizes_px: Sequence[tuple[int, int]] | None,
    layout: CsvLayout | None,
    limits: CsvLimits,
    progress: Callable[[str, int, int], None] | None,
) -> Observations:
    fd = fh.fileno()
    total_bytes = os.fstat(fd).st_size
    if progress is not None:
        progress(f'{path}: 0 blobs read', 0, total_bytes)
    reader = csv.reader(fh)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ObservationError(
            f'{path}: empty file, expected a header {",".join(_REQUIRED)}'
        ) from None
    except csv.Error as err:
        raise ObservationError(f'{path}:1: {err}') from err
    lay = layout or CsvLayout()
    need = [lay.header_name(c) for c in _REQUIRED]
    if 'label' in lay.columns:
        need.append(lay.header_name('label'))
    missing = [c for c in need if c not in header]
    if missing:
        hint = '' if lay.is_default else ' (mapped by --columns)'
        raise ObservationError(
            f'{path}:1: missing column(s) {missing}; header is {header}, need {need}{hint}'
            + (
                '; map other names with --columns frame=...,camera=...,u=...,v=...'
                if lay.is_default
                else ''
            )
        )
    where_cols = [f.column for f in lay.where]
    absent = [c for c in where_cols if c not in header]
    if absent:
        raise ObservationError(f'{path}:1: --where column(s) {absent} not in the header {header}')
    index = {name: header.index(name) for name in header}
    if 'size' in lay.columns and lay.header_name('size') not in index:
        raise ObservationError(
            f'{path}:1: missing column {lay.header_name("size")!r} (--columns size=...); '
            f'header is {header}'
        )
    col = {
        ours: index[lay.header_name(ours)]
        for ours in (*_REQUIRED, 'label', 'size')
        if lay.header_name(ours) in index
    }
    has_size = 'size' in col
    sizes: list[float] = []
    filters = [(index[f.column], f) for f in lay.where]
    offset = lay.offset_px
    has_label = 'label' in col
    dropped = 0
    names: list[str] = list(camera_names) if camera_names is not None else []
    fixed = camera_names is not None
    out = _Columns()
    try:
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            where = f'{path}:{lineno}'
            if len(row) < len(header):
                raise ObservationError(f'{where}: {len(row)} fields, header has {len(header)}')
            if not all(f.keeps(row[i]) for i, f in filters):
                dropped += 1
                continue
            frame = _int(row[col['frame']], 'frame', where)
            if frame < 0:
                raise ObservationError(f'{where}: frame must be >= 0, got {frame}')
            cam = _camera(row[col['camera']].strip(), names, fixed, where)
            if len(names) > limits.max_cameras:
                raise ObservationError(
                    f'{where}: more than {limits.max_cameras} cameras (max_cameras); raise '
                    'the limit (--max-cameras) if the rig has more'
                )
            u = _float(row[col['u']], 'u', where) - offset
            v = _float(row[col['v']], 'v', where) - offset
            if u < -0.5 or v < -0.5:
                origin = (
                    'the centre of the top-left pixel is (0, 0); --origin matlab reads '
                    '1-based pixels'
                    if offset == 0
                    else f'read with --origin {lay.origin}: the top-left pixel is ({offset:g}, '
                    f'{offset:g})'
                )
                raise ObservationError(
                    f'{where}: pixel ({u + offset:g}, {v + offset:g}) outside any image (camera '
                    f'{names[cam]!r}, frame {frame}; {origin})'
                )
            if image_sizes_px is not None:
                w, h = image_sizes_px[cam]
                if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
                    raise ObservationError(
                        f'{where}: pixel ({u:g}, {v:g}) outside the {w}x{h} image of camera '
                        f'{names[cam]!r} (frame {frame})'
                    )
            label = UNLABELLED
            if has_label and row[col['label']].strip() != '':
                label = _int(row[col['label']], 'label', where)
                if label < 0:
                    raise ObservationError(f'{where}: label must be >= 0, got {label}')
            if has_size:
                cell = row[col['size']].strip()
                size = math.nan if cell in ('', 'nan', 'NaN') else _float(cell, 'size', where)
                if size < 0:
                    raise ObservationError(f'{where}: size must be >= 0 px, got {size:g}')
                sizes.append(size)
            out.count += 1
            if out.count > limits.max_blobs:
                raise ObservationError(
                    f'{where}: more than {limits.max_blobs} blobs (max_blobs); raise the '
                    'limit (--max-blobs) to read a larger take, about 80 bytes of memory '
                    'per blob'
                )
            out.rows.append((lineno, frame, cam, u, v, label))
            if len(out.rows) >= _CHUNK_ROWS:
                ints, uv = out.pack()  # type: ignore[misc]
                # a repeated block or a noisy frame is refused early
                _check_duplicates(path, ints, uv)
                _check_frames(path, ints, names, limits, final=False)
            if progress is not None and out.count % _PROGRESS_ROWS == 0:
                # the file offset: how far the buffered reader has read (within 8 kB);
                # below the size, which only the last report (all read and checked) says
                done = min(os.lseek(fd, 0, os.SEEK_CUR), total_bytes - 1)
                progress(f'{path}: {out.count} blobs read (line {lineno})', done, total_bytes)
    except csv.Error as err:
        raise ObservationError(f'{path}:{reader.line_num}: {err}') from err
    out.pack()
    if not out.chunks:
        if dropped:
            raise ObservationError(
                f'{path}: none of its {dropped} rows is kept by --where '
                + ' '.join(str(f) for f in lay.where)
            )
        raise ObservationError(f'{path}: no observation rows after the header')
    ints = np.concatenate(out.chunks) if len(out.chunks) > 1 else out.chunks[0]
    out.chunks = []
    uv_px = np.concatenate(out.uv) if len(out.uv) > 1 else out.uv[0]
    out.uv = []
    _check_duplicates(path, ints, uv_px)
    _check_frames(path, ints, names, limits, final=True)
    if progress is not None:
        progress(f'{path}: {len(ints)} blobs read', total_bytes, total_bytes)
    return Observations(
        tuple(names),
        np.ascontiguousarray(ints[:, 1]),
        np.ascontiguousarray(ints[:, 2]),
        uv_px,
        np.ascontiguousarray(ints[:, 3]),
        np.array(sizes, dtype=np.float64) if has_size else None,
    )


def _check_frames(
    path: Path, ints: np.ndarray, names: Sequence[str], limits: CsvLimits, *, final: bool
) -> None:
    """Refuse a camera with more than ``max_blobs_per_frame`` rows in one frame and (when
    ``final``, on the whole file) more than ``max_frames`` frames, naming the line of the
    first row beyond the limit.

    Args:
        ints: (N, 4) int64 rows ``line, frame, camera, label``.
    """
    order = np.lexsort((ints[:, 0], ints[:, 2], ints[:, 1]))
    f, c, lines = ints[order, 1], ints[order, 2], ints[order, 0]
    new = np.concatenate([[True], (f[1:] != f[:-1]) | (c[1:] != c[:-1])])
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, len(f)))
    over = np.flatnonzero(counts > limits.max_blobs_per_frame)
    if over.size:
        rows = starts[over] + limits.max_blobs_per_frame  # the first row beyond, per group
        k = rows[np.argmin(lines[rows])]
        raise ObservationError(
            f'{path}:{lines[k]}: camera {names[int(c[k])]!r} has more than '
            f'{limits.max_blobs_per_frame} blobs in frame {int(f[k])} (max_blobs_per_frame): '
            'detector noise? raise the limit (--max-blobs-per-frame) if they are real'
        )
    if final:
        firsts = np.flatnonzero(np.concatenate([[True], f[1:] != f[:-1]]))
        if len(firsts) > limits.max_frames:
            first_line = np.sort(np.minimum.reduceat(lines, firsts))[limits.max_frames]
            raise ObservationError(
                f'{path}:{first_line}: more than {limits.max_frames} frames (max_frames); '
                'raise the limit (--max-frames) to read a longer take'
            )


def _check_duplicates(path: Path, ints: np.ndarray, uv: np.ndarray) -> None:
    """Refuse two rows of the same (frame, camera, u, v), naming the first line at which
    a row repeats an earlier one and that earlier line (as a reader in file order would).

    Args:
        ints: (N, 4) int64 rows ``line, frame, camera, label``.
        uv: (N, 2) float64 pixels.
    """
    if len(ints) < 2:
        return
    order = np.lexsort((ints[:, 0], uv[:, 1], uv[:, 0], ints[:, 2], ints[:, 1]))
    f, c, u, v = ints[order, 1], ints[order, 2], uv[order, 0], uv[order, 1]
    same = (f[1:] == f[:-1]) & (c[1:] == c[:-1]) & (u[1:] == u[:-1]) & (v[1:] == v[:-1])
    if not same.any():
        return
    lines = ints[order, 0]
    # the second row of each group of equal rows (sorted by line within the group)
    second = np.flatnonzero(same & np.concatenate([[True], ~same[:-1]]))
    k = second[np.argmin(lines[second + 1])]
    raise ObservationError(f'{path}:{lines[k + 1]}: duplicate of line {lines[k]}')


def _int(text: str, what: str, where: str) -> int:
    try:
        value = int(text.strip())
    except ValueError:
        raise ObservationError(f'{where}: {what} must be an integer, got {text!r}') from None
    if abs(value) >= 2**62:
        raise ObservationError(f'{where}: {what} {text.strip()!r} is out of range')
    return value


def _float(text: str, what: str, where: str) -> float:
    try:
        value = float(text.strip())
    except ValueError:
        raise ObservationError(f'{where}: {what} must be a number, got {text!r}') from None
    if not math.isfinite(value):
        raise ObservationError(f'{where}: {what} must be finite, got {text.strip()!r}')
    return value


def _camera(text: str, names: list[str], fixed: bool, where: str) -> int:
    if text in names:
        return names.index(text)
    if text.isdecimal():
        idx = int(text)
        if fixed:
            if idx < len(names):
                return idx
            raise ObservationError(
                f'{where}: camera index {idx} outside the {len(names)} cameras {names}'
            )
        name = f'cam{idx}'
        if name not in names:
            names.append(name)
        return names.index(name)
    if fixed:
        raise ObservationError(f'{where}: unknown camera {text!r}; the rig has {names}')
    if not text:
        raise ObservationError(f'{where}: empty camera field')
    names.append(text)
    return len(names) - 1


def format_rows(
    obs: Observations,
    *,
    extra: dict[str, Sequence[object]] | None = None,
    label_name: str = 'label',
) -> str:
    """CSV text of a table (labels written as ``label_name`` when any row has one, blob
    sizes as ``size`` when the table has them)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    with_label = bool(np.any(obs.label != UNLABELLED))
    size = obs.size_px
    extra = dict(extra or {})
    if size is not None and 'size' not in extra:
        extra['size'] = ['' if np.isnan(x) else repr(float(x)) for x in size]
    w.writerow(['frame', 'camera', 'u', 'v', *([label_name] if with_label else []), *extra])
    for i in range(len(obs)):
        row: list[object] = [
            int(obs.frame[i]),
            obs.camera_names[int(obs.cam_idx[i])],
            repr(float(obs.uv_px[i, 0])),
            repr(float(obs.uv_px[i, 1])),
        ]
        if with_label:
            row.append(int(obs.label[i]) if obs.label[i] != UNLABELLED else '')
        row.extend(col[i] for col in extra.values())
        w.writerow(row)
    return buf.getvalue()


def write_observations(
    path: Path,
    obs: Observations,
    *,
    extra: dict[str, Sequence[object]] | None = None,
    label_name: str = 'label',
) -> None:
    """Write a table to CSV atomically (see :func:`format_rows`)."""
    text = format_rows(obs, extra=extra, label_name=label_name)
    atomic_write_text(Path(path), text, keep_previous=False)
