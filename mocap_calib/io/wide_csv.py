"""Wide 2D-point CSVs of argus / easyWand / DLTdv, and their pixel conventions.

A wide file has one row per frame and, for every point and camera, an x and a y column:
``pt1_cam1_X, pt1_cam1_Y, pt1_cam2_X, pt1_cam2_Y, ..., pt2_cam1_X, ...`` (point-major,
1-based numbers; argus writes the wand's paired points this way, DLTdv its ``xypts``).
An empty cell or ``NaN`` means "not seen". :func:`read_wide_csv` turns such a file into
the long observation table (``frame,camera,u,v``, ARCHITECTURE.md), in OpenCV pixels.

The tools differ in where pixel (0, 0) is, so the convention is always named
(:data:`PIXEL_ORIGINS`), never guessed:

* ``opencv``: the centre of the top-left pixel is (0, 0), v down (this project's);
* ``dltdv8``: MATLAB image coordinates as DLTdv8 and easyWand 5 use them: the centre
  of the top-left pixel is (1, 1), v down: ``(u + 1, v + 1)``;
* ``argus``: argus and DLTdv5 and older: the centre of the bottom-left pixel is (1, 1),
  v up: ``(u + 1, H - v)`` for an image H pixels high.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.io.atomic import atomic_write_text

__all__ = [
    'PIXEL_ORIGINS',
    'pixel_transform',
    'to_opencv_px',
    'from_opencv_px',
    'read_wide_csv',
    'wide_csv_text',
    'write_wide_csv',
]

PIXEL_ORIGINS = ('opencv', 'dltdv8', 'argus')
_COLUMN = re.compile(r'^pt(\d+)_cam(\d+)_([xy])$', re.IGNORECASE)


def pixel_transform(origin: str, height_px: int | None = None) -> Array:
    """(3, 3) affine map from OpenCV pixels to the pixels of convention ``origin``.

    Raises:
        ConfigError: an unknown origin, or ``argus`` without the image height.
    """
    if origin == 'opencv':
        return np.eye(3)
    if origin == 'dltdv8':
        return np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    if origin == 'argus':
        if height_px is None or height_px <= 0:
            raise ConfigError('the argus pixel convention (v up from the bottom) needs the '
                              f'image height, got {height_px}')  # fmt: skip
        return np.array([[1.0, 0.0, 1.0], [0.0, -1.0, float(height_px)], [0.0, 0.0, 1.0]])
    raise ConfigError(f'pixel origin must be one of {list(PIXEL_ORIGINS)}, got {origin!r}')


def _apply(A: Array, uv: Array) -> Array:
    return np.asarray(uv @ A[:2, :2].T + A[:2, 2])


def to_opencv_px(uv: Array, origin: str, height_px: int | None = None) -> Array:
    """(N, 2) pixels of convention ``origin`` -> (N, 2) OpenCV pixels."""
    return _apply(np.linalg.inv(pixel_transform(origin, height_px)), np.asarray(uv, float))


def from_opencv_px(uv: Array, origin: str, height_px: int | None = None) -> Array:
    """(N, 2) OpenCV pixels -> (N, 2) pixels of convention ``origin``."""
    return _apply(pixel_transform(origin, height_px), np.asarray(uv, float))


def _cell(text: str, where: str) -> float:
    t = text.strip()
    if t == '' or t.lower() == 'nan':
        return math.nan
    try:
        value = float(t)
    except ValueError:
        raise ObservationError(f'{where}: expected a number or an empty cell, got {t!r}') from None
    if not math.isfinite(value):
        raise ObservationError(f'{where}: {t!r} is not a finite coordinate')
    return value


# Long: header and rows parsed in one pass with per-line error messages; 23 lines are the
# docstring.
def read_wide_csv(
    path: Path,
    *,
    camera_names: Sequence[str],
    origin: str,
    image_heights_px: Sequence[int] | None = None,
    points: int | None = None,
    first_frame: int = 0,
    labels: bool = False,
) -> Observations:
    """Read a wide CSV into the long observation table (OpenCV pixels).

    Args:
        path: the file; with a header of ``ptN_camM_X/Y`` columns (any order), or
            without a header (then point-major ``x, y`` per camera, see the module doc).
        camera_names: names of cameras 1..M of the file, in that order.
        origin: the file's pixel convention, one of :data:`PIXEL_ORIGINS`.
        image_heights_px: per camera, the image height (needed for ``argus``).
        points: points per frame, for a file without a header (default: from the
            column count).
        first_frame: frame number of the first data row.
        labels: keep the point number (0-based) as the ``label`` of each blob; by
            default the blobs are unlabelled, as the long form's contract has them.

    Returns:
        One row per seen point per camera and frame.

    Raises:
        ObservationError: naming the file, line and column (a camera number without a
            name, an x without its y, text in a number, a row of the wrong length, no
            points at all).
        ConfigError: an unknown origin, or argus without image heights.
    """
    path = Path(path)
    names = tuple(camera_names)
    if not names or len(set(names)) != len(names):
        raise ConfigError(f'camera names must be unique and non-empty, got {list(names)}')
    if first_frame < 0:
        raise ConfigError(f'first frame must be >= 0, got {first_frame}')
    heights = list(image_heights_px) if image_heights_px is not None else [None] * len(names)
    if len(heights) != len(names):
        raise ConfigError(f'{len(heights)} image heights for {len(names)} cameras')
    transforms = [np.linalg.inv(pixel_transform(origin, h)) for h in heights]
    try:
        text = path.read_text(encoding='utf-8-sig')
    except OSError as err:
        raise ObservationError(f'{path}: cannot read: {err.strerror or err}') from err
    except UnicodeDecodeError as err:
        raise ObservationError(f'{path}: not a UTF-8 text file') from err
    rows = [r for r in csv.reader(io.StringIO(text))]
    lines = [i + 1 for i, r in enumerate(rows) if any(c.strip() for c in r)]
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise ObservationError(f'{path}: empty file')
    header = [c.strip() for c in rows[0]]
    matches = [_COLUMN.match(c) for c in header]
    parsed = [m for m in matches if m is not None]
    columns: list[tuple[int, int, int]] = []  # (point, camera, axis) per column, 0-based
    if len(parsed) == len(header):
        body, body_lines = rows[1:], lines[1:]
        for j, m in enumerate(parsed):
            pt, cam = int(m.group(1)) - 1, int(m.group(2)) - 1
            if pt < 0 or cam < 0:
                raise ObservationError(f'{path}:1: column {header[j]!r}: numbers start at 1')
            if cam >= len(names):
                raise ObservationError(
                    f'{path}:1: column {header[j]!r} is camera {cam + 1}, but only '
                    f'{len(names)} camera names were given {list(names)}'
                )
            columns.append((pt, cam, 0 if m.group(3).lower() == 'x' else 1))
        if len(set(columns)) != len(columns):
            raise ObservationError(f'{path}:1: repeated columns in the header')
    elif parsed:
        bad = [h for h, m in zip(header, matches, strict=True) if not m][:3]
        raise ObservationError(f'{path}:1: header columns {bad} are not ptN_camM_X/Y')
    else:
        body, body_lines = rows, lines
        width = len(rows[0])
        per_point = 2 * len(names)
        n_pts = points if points is not None else width // per_point
        if n_pts <= 0 or n_pts * per_point != width:
            raise ObservationError(
                f'{path}:1: {width} columns without a header; expected 2 x {len(names)} '
                f'cameras x {n_pts if points is not None else "N"} points'
            )
        columns = [(p, c, a) for p in range(n_pts) for c in range(len(names)) for a in (0, 1)]
    n_pts = 1 + max(p for p, _, _ in columns)
    slot = {key: j for j, key in enumerate(columns)}
    frames: list[int] = []
    cams: list[int] = []
    uvs: list[tuple[float, float]] = []
    labs: list[int] = []
    for k, (row, lineno) in enumerate(zip(body, body_lines, strict=True)):
        where = f'{path}:{lineno}'
        if len(row) != len(columns):
            raise ObservationError(f'{where}: {len(row)} fields, expected {len(columns)}')
        for p in range(n_pts):
            for c in range(len(names)):
                jx, jy = slot.get((p, c, 0)), slot.get((p, c, 1))
                if jx is None or jy is None:
                    continue
                x = _cell(row[jx], f'{where}: point {p + 1} camera {c + 1} x')
                y = _cell(row[jy], f'{where}: point {p + 1} camera {c + 1} y')
                if math.isnan(x) != math.isnan(y):
                    raise ObservationError(
                        f'{where}: point {p + 1} camera {c + 1} ({names[c]!r}) has only one '
                        'of x and y'
                    )
                if math.isnan(x):
                    continue
                frames.append(first_frame + k)
                cams.append(c)
                uvs.append((x, y))
                labs.append(p if labels else UNLABELLED)
    if not frames:
        raise ObservationError(f'{path}: no points in any row')
    cam_arr = np.array(cams, dtype=np.int64)
    uv = np.array(uvs, dtype=np.float64)
    for c, A in enumerate(transforms):
        sel = cam_arr == c
        uv[sel] = _apply(A, uv[sel])
    return Observations(names, np.array(frames), cam_arr, uv, np.array(labs, dtype=np.int64))


def wide_csv_text(
    obs: Observations, *, origin: str, image_heights_px: Sequence[int] | None = None
) -> str:
    """Labelled observations as a wide CSV with a ``ptN_camM_X/Y`` header.

    Rows run from the smallest to the largest frame; a point's label (>= 0) is its
    number minus one. Cells of points not seen are empty.

    Raises:
        ObservationError: an unlabelled blob, or two blobs with the same frame, camera
            and label.
    """
    if len(obs) == 0 or np.any(obs.label == UNLABELLED):
        raise ObservationError('a wide CSV needs every blob labelled with its point number')
    n_cams = len(obs.camera_names)
    heights = list(image_heights_px) if image_heights_px is not None else [None] * n_cams
    uv = np.array(obs.uv_px)
    for c in range(n_cams):
        sel = obs.cam_idx == c
        uv[sel] = from_opencv_px(uv[sel], origin, heights[c])
    f0, f1 = int(obs.frame.min()), int(obs.frame.max())
    n_pts = int(obs.label.max()) + 1
    table = np.full((f1 - f0 + 1, n_pts, n_cams, 2), np.nan)
    seen = np.zeros(table.shape[:3], dtype=bool)
    for i in range(len(obs)):
        key = (int(obs.frame[i]) - f0, int(obs.label[i]), int(obs.cam_idx[i]))
        if seen[key]:
            raise ObservationError(
                f'frame {int(obs.frame[i])}, camera {obs.camera_names[key[2]]!r}: two blobs '
                f'labelled {key[1]}'
            )
        seen[key] = True
        table[key] = uv[i]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow([f'pt{p + 1}_cam{c + 1}_{a}' for p in range(n_pts) for c in range(n_cams)
                for a in 'XY'])  # fmt: skip
    for frame in table:
        w.writerow(['' if math.isnan(v) else repr(float(v)) for v in frame.ravel()])
    return buf.getvalue()


def write_wide_csv(
    path: Path,
    obs: Observations,
    *,
    origin: str,
    image_heights_px: Sequence[int] | None = None,
) -> None:
    """Write :func:`wide_csv_text` atomically."""
    text = wide_csv_text(obs, origin=origin, image_heights_px=image_heights_px)
    atomic_write_text(Path(path), text, keep_previous=False)
