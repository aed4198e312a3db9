"""CSV observations (ARCHITECTURE.md file contracts): ``frame,camera,u,v`` (+ ``label``).

One row per blob, header required; ``camera`` is a name or a 0-based integer index;
pixel origin at the centre of the top-left pixel (OpenCV convention). Matched output adds
``marker`` (track id) and ``filled`` columns.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.io.atomic import atomic_write_text
from mocap_calib.io.csv_layout import CsvLayout

__all__ = ['read_observations', 'write_observations', 'format_rows']

_REQUIRED = ('frame', 'camera', 'u', 'v')


def read_observations(
    path: Path,
    *,
    camera_names: Sequence[str] | None = None,
    image_sizes_px: Sequence[tuple[int, int]] | None = None,
    layout: CsvLayout | None = None,
) -> Observations:
    """Read the CSV contract (or another tool's long form) into an :class:`Observations` table.

    Args:
        path: the CSV file.
        camera_names: the rig's cameras; names must be among them and integer indices
            refer to them. Without it, cameras are taken in order of first appearance
            (integer indices become ``cam<i>``).
        image_sizes_px: (width, height) per camera of ``camera_names``; pixels outside
            the image are refused.
        layout: another tool's column names, row filters and pixel origin
            (:mod:`mocap_calib.io.csv_layout`); default ours.

    Raises:
        ObservationError: naming the file and line (missing column, text in a number,
            NaN/inf, negative frame, unknown camera, out-of-image pixel naming the camera
            and frame, duplicate row, no row kept by the filters).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8-sig')  # a leading BOM (spreadsheets) is dropped
    except OSError as err:
        raise ObservationError(f'{path}: cannot read: {err.strerror or err}') from err
    except UnicodeDecodeError as err:
        raise ObservationError(f'{path}: not a UTF-8 text file') from err
    reader = csv.reader(io.StringIO(text))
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
    col = {
        ours: index[lay.header_name(ours)]
        for ours in (*_REQUIRED, 'label')
        if lay.header_name(ours) in index
    }
    filters = [(index[f.column], f) for f in lay.where]
    offset = lay.offset_px
    has_label = 'label' in col
    dropped = 0
    names: list[str] = list(camera_names) if camera_names is not None else []
    fixed = camera_names is not None
    frames: list[int] = []
    cams: list[int] = []
    us: list[float] = []
    vs: list[float] = []
    labels: list[int] = []
    seen: dict[tuple[int, int, float, float], int] = {}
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
            key = (frame, cam, u, v)
            if key in seen:
                raise ObservationError(f'{where}: duplicate of line {seen[key]}')
            seen[key] = lineno
            label = UNLABELLED
            if has_label and row[col['label']].strip() != '':
                label = _int(row[col['label']], 'label', where)
                if label < 0:
                    raise ObservationError(f'{where}: label must be >= 0, got {label}')
            frames.append(frame)
            cams.append(cam)
            us.append(u)
            vs.append(v)
            labels.append(label)
    except csv.Error as err:
        raise ObservationError(f'{path}:{reader.line_num}: {err}') from err
    if not frames:
        if dropped:
            raise ObservationError(
                f'{path}: none of its {dropped} rows is kept by --where '
                + ' '.join(str(f) for f in lay.where)
            )
        raise ObservationError(f'{path}: no observation rows after the header')
    return Observations(
        tuple(names),
        np.array(frames, dtype=np.int64),
        np.array(cams, dtype=np.int64),
        np.column_stack([us, vs]),
        np.array(labels, dtype=np.int64),
    )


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
    """CSV text of a table (labels written as ``label_name`` when any row has one)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    with_label = bool(np.any(obs.label != UNLABELLED))
    extra = extra or {}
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
