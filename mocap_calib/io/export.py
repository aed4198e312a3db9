"""Export a calibration: other tools' formats, and the calibration history.

**Formats** (``mocap-calib export``).

All three keep the calibration's world frame (the three-axis frame) and its unit,
**millimetres**: translations are in mm, and so are the 3D points the DLT coefficients
take. Rotations are world -> camera (``x_cam = R X + t``) throughout.

* ``opencv``: an OpenCV FileStorage YAML written by ``cv2.FileStorage`` itself, so
  ``cv2.FileStorage(path, cv2.FILE_STORAGE_READ)`` reads it back. Top level ``format``,
  ``units``, ``camera_count`` and a sequence ``cameras``; each entry has ``name``,
  ``image_width``, ``image_height``, ``camera_matrix`` (3x3), ``distortion_model``,
  ``distortion_coefficients`` (1x5, ``k1 k2 p1 p2 k3``), ``rotation_matrix`` (3x3),
  ``rvec`` (3x1, rad), ``tvec`` (3x1, mm) and ``projection_matrix`` (3x4, ``K [R|t]``,
  linear). ``cv2.projectPoints(X_mm, rvec, tvec, camera_matrix, dist)`` gives the
  calibration's pixels when the skew ``camera_matrix[0, 1]`` is 0 (OpenCV ignores it).
* ``anipose``: the ``calibration.toml`` of anipose / aniposelib, also read by FreeMoCap
  and Pose2Sim: one ``[cam_<i>]`` table per camera with ``name``, ``size`` =
  ``[width, height]``, ``matrix`` (3x3 rows), ``distortions`` (5), ``rotation`` (the
  Rodrigues vector of R, rad) and ``translation`` (t, **mm**: anipose takes the unit of
  the calibration as it comes, so its triangulated points will be in mm too); a
  ``[metadata]`` table says so.
* ``dlt``: the 11 DLT coefficients per camera as easyWand, DLTdv and Argus read them:
  a CSV of 11 rows and one column per camera, in rig order, no header, for
  ``u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)`` and
  ``v = (L5 X + L6 Y + L7 Z + L8) / (...)``. DLT is linear: lens distortion is not in
  it (undistort the 2D points first, or use a format with distortion). The pixel
  convention of the target tool must be named with ``origin`` (see
  :data:`mocap_calib.io.wide_csv.PIXEL_ORIGINS`): these tools do not use OpenCV's
  (DLTdv8 and easyWand 5 count pixels from (1, 1) at the top left, argus and DLTdv5 from
  (1, 1) at the bottom left, v up), and coefficients in the wrong one put every point a
  pixel or a whole image height off, silently.

**History** (``mocap-calib history``). :func:`archive_calibration` keeps a copy of every
published calibration in ``<output_dir>/history/<UTC timestamp>/``: its
``calibration.yaml``, the camera_info files, ``errors.json`` and the figures beside it
(``*.png``, ``*.svg``, ``*.pdf``, ``*.html`` and ``report_data.npz``, as
``mocap-calib report`` writes them) unless they are older than the calibration (an
earlier run's, see :data:`FIGURES_STALE_S`). The copy is made in a temporary folder and
renamed into place, so a listed entry is always complete. :func:`list_history` reads them back;
:func:`mocap_calib.core.history.compare_rigs` says how far cameras moved.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mocap_calib.core.errors import ConfigError, InputError, MocapCalibError
from mocap_calib.core.geometry.camera import Array, Rig, rvec_from_rotation
from mocap_calib.io.atomic import atomic_write_text, new_directory
from mocap_calib.io.store import (
    CURRENT,
    CalibrationStore,
    generation_of,
    is_store,
    open_store,
    store_of,
)
from mocap_calib.io.wide_csv import PIXEL_ORIGINS, pixel_transform
from mocap_calib.io.yamlfiles import load_yaml, rig_from_mapping

__all__ = [
    'FORMATS',
    'OPENCV_FORMAT',
    'opencv_yaml_text',
    'anipose_toml_text',
    'dlt_coefficients',
    'dlt_csv_text',
    'export_rig',
    'HISTORY_DIR',
    'FIGURES_STALE_S',
    'HistoryEntry',
    'archive_calibration',
    'list_history',
    'history_entry',
]

FORMATS = ('opencv', 'anipose', 'dlt')
OPENCV_FORMAT = 'mocap_calib/opencv/1'
ExportFormat = Literal['opencv', 'anipose', 'dlt']


def opencv_yaml_text(rig: Rig, unit: str = 'mm') -> str:
    """The rig as OpenCV FileStorage YAML text (layout in the module docstring); ``unit``:
    the rig's length unit (``units``)."""
    import cv2

    fs = cv2.FileStorage('.yaml', cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write('format', OPENCV_FORMAT)
    fs.write('units', unit)
    fs.write('camera_count', len(rig))
    fs.startWriteStruct('cameras', cv2.FILE_NODE_SEQ)
    for cam in rig.cameras:
        fs.startWriteStruct('', cv2.FILE_NODE_MAP)
        fs.write('name', cam.name)
        fs.write('image_width', int(cam.width_px))
        fs.write('image_height', int(cam.height_px))
        fs.write('camera_matrix', np.array(cam.K))
        fs.write('distortion_model', 'plumb_bob')
        fs.write('distortion_coefficients', np.array(cam.dist).reshape(1, 5))
        fs.write('rotation_matrix', np.array(cam.R_cw))
        fs.write('rvec', rvec_from_rotation(cam.R_cw).reshape(3, 1))
        fs.write('tvec', np.array(cam.t_cw_mm).reshape(3, 1))
        fs.write('projection_matrix', np.array(cam.projection))
        fs.endWriteStruct()
    fs.endWriteStruct()
    return str(fs.releaseAndGetString())


def anipose_toml_text(rig: Rig, unit: str = 'mm') -> str:
    """The rig as an anipose ``calibration.toml`` (layout in the module docstring); ``unit``:
    the rig's length unit (``metadata.units``)."""
    import tomli_w

    doc: dict[str, object] = {}
    for i, cam in enumerate(rig.cameras):
        doc[f'cam_{i}'] = {
            'name': cam.name,
            'size': [int(cam.width_px), int(cam.height_px)],
            'matrix': [[float(v) for v in row] for row in cam.K],
            'distortions': [float(v) for v in cam.dist],
            'rotation': [float(v) for v in rvec_from_rotation(cam.R_cw)],
            'translation': [float(v) for v in cam.t_cw_mm],
        }
    doc['metadata'] = {
        'units': unit,
        'source': 'mocap_calib',
        'convention': 'x_cam = R(rotation) X + translation; world = the three-axis frame',
    }
    return tomli_w.dumps(doc)


def dlt_coefficients(rig: Rig, *, origin: str = 'opencv') -> Array:
    """The 11 DLT coefficients per camera (paper eq. 1; Abdel-Aziz & Karara 1971).

    ``P' = A K [R | t]`` with ``A`` the pixel transform of ``origin``, scaled so that
    ``P'[2, 3] = 1``; the coefficients are the first 11 entries of ``P'`` row by row.

    Args:
        rig: the calibration.
        origin: pixel convention of the target tool (``opencv``, ``dltdv8``, ``argus``).

    Returns:
        (C, 11) coefficients in rig order, for world points in mm.

    Raises:
        ConfigError: an unknown origin, or a camera whose projection has ``P[2, 3] = 0``
            (the world origin in the camera's focal plane: DLT cannot represent it).
    """
    out = np.zeros((len(rig), 11))
    for i, cam in enumerate(rig.cameras):
        P = pixel_transform(origin, cam.height_px) @ cam.projection
        if abs(P[2, 3]) < 1e-12 * np.abs(P).max():
            raise ConfigError(
                f'camera {cam.name!r}: the world origin lies in its focal plane (P[2,3] = 0); '
                'the 11-coefficient DLT form cannot represent it'
            )
        out[i] = (P / P[2, 3]).ravel()[:11]
    return out


def dlt_csv_text(rig: Rig, *, origin: str = 'opencv') -> str:
    """easyWand/DLTdv ``dltCoefs.csv`` text: 11 rows, a column per camera, no header."""
    coefs = dlt_coefficients(rig, origin=origin)
    return ''.join(','.join(repr(float(v)) for v in coefs[:, k]) + '\n' for k in range(11))


def export_rig(
    rig: Rig, fmt: str, out: Path, *, origin: str | None = None, unit: str = 'mm'
) -> Path:
    """Write ``rig`` in format ``fmt`` to ``out`` atomically; returns ``out``.

    Args:
        rig: the calibration.
        fmt: ``opencv``, ``anipose`` or ``dlt``.
        out: the file.
        origin: the pixel convention: required for ``dlt`` (that of the tool reading it),
            ``opencv`` (or None) for the others.
        unit: the rig's length unit (its ``calibration.yaml`` ``units``), said by the
            opencv and anipose files.

    Raises:
        ConfigError: an unknown format, ``dlt`` without an origin, or an origin other than
            opencv for another format.
    """
    if fmt not in FORMATS:
        raise ConfigError(f'export format must be one of {list(FORMATS)}, got {fmt!r}')
    if origin is None:
        if fmt == 'dlt':
            raise ConfigError(
                'dlt: name the pixel convention of the tool that reads the coefficients: '
                'origin dltdv8 (DLTdv8, easyWand 5: top-left pixel (1, 1)), argus (argus, '
                'DLTdv5: bottom-left pixel (1, 1), v up) or opencv'
            )
        origin = 'opencv'
    if origin not in PIXEL_ORIGINS:
        raise ConfigError(f'pixel origin must be one of {list(PIXEL_ORIGINS)}, got {origin!r}')
    if fmt != 'dlt' and origin != 'opencv':
        raise ConfigError(
            f'{fmt}: pixels are in the OpenCV convention by definition; origin {origin!r} '
            'applies to the dlt format only'
        )
    if fmt == 'opencv':
        text = opencv_yaml_text(rig, unit)
    elif fmt == 'anipose':
        text = anipose_toml_text(rig, unit)
    else:
        text = dlt_csv_text(rig, origin=origin)
    atomic_write_text(Path(out), text, keep_previous=False)
    return Path(out)


# -- history -------------------------------------------------------------------------

HISTORY_DIR = 'history'
_FIGURES = ('*.png', '*.svg', '*.pdf', '*.html', 'report_data.npz')
#: errors.json and figures written this long before calibration.yaml still belong to it, s
#: (``mocap-calib calibrate`` writes errors.json just before it, the node after it).
FIGURES_STALE_S = 10.0


@dataclass(frozen=True, slots=True)
class HistoryEntry:
    """One archived calibration.

    Attributes:
        id: the folder name (UTC time of archiving, ``YYYYmmddTHHMMSSZ``, maybe ``-N``).
        path: the folder.
        rig: the calibration.
        method: the method that produced it ('' when not recorded).
        summary: gates summary, or '' when not recorded.
        wand_error_mm: mean wand-length error of the refinement, mm (NaN if unknown).
        files: the archived file names.
        created: when the calibration was made (ISO 8601 UTC), '' when not recorded.
        inputs: what it was made from (``key=value`` of the provenance: bag, CSV files,
            ...), '' when not recorded.
        simulated: a simulator's ground truth (``provenance: {simulated: true}``, the
            ``truth/`` folder of ``mocap-calib simulate``), not a calibration: compared
            with by path, never listed as a history entry.

    The figures come from ``calibration.yaml`` and, where it lacks them, from the
    ``errors.json`` archived beside it.
    """

    id: str
    path: Path
    rig: Rig
    method: str
    summary: str
    wand_error_mm: float
    files: tuple[str, ...]
    created: str = ''
    inputs: str = ''
    simulated: bool = False
    unit: str = 'mm'


def _camera_names(data: Any) -> list[str]:
    cams = data.get('cameras') if isinstance(data, dict) else None
    return [str(c.get('name')) for c in cams or [] if isinstance(c, dict) and c.get('name')]


def archive_calibration(
    out_dir: Path, *, now_s: float | None = None, inputs: tuple[str, ...] = ()
) -> Path:
    """Copy the calibration just written to ``out_dir`` into ``out_dir/history/<stamp>/``.

    Call it after each successful (published) write of ``out_dir/calibration.yaml``.

    Args:
        out_dir: the output directory holding ``calibration.yaml``.
        now_s: the time to name the entry by (default: now), s since the epoch.
        inputs: names of further files in ``out_dir`` this calibration was made from, to
            keep with it (the calibrator node's session file: every observation it used).

    Returns:
        The new history folder.

    Raises:
        InputError: no ``calibration.yaml`` in ``out_dir``, or the copy failed (nothing
            half-written is left in ``history/``).
    """
    out_dir = Path(out_dir)
    src = out_dir / 'calibration.yaml'
    owner = store_of(out_dir)
    if owner is not None and owner[1] is not None and not inputs:
        return owner[1]  # a generation of a store is its history entry
    if is_store(out_dir):
        return _archive_into_store(out_dir, inputs)
    if not src.is_file():
        raise InputError(f'{src}: no calibration to archive')
    names = ['calibration.yaml']
    for cam in _camera_names(load_yaml(src)):
        if (out_dir / f'{cam}.yaml').is_file():
            names.append(f'{cam}.yaml')
    # The figures of this calibration only: one older than calibration.yaml by more than
    # FIGURES_STALE_S is an earlier run's (a static-only run writes no report, a failed
    # report leaves the last one), and is left out.
    written_s = src.stat().st_mtime
    figures = [out_dir / 'errors.json'] + sorted(
        p for pattern in _FIGURES for p in out_dir.glob(pattern)
    )
    names.extend(
        p.name for p in figures if p.is_file() and p.stat().st_mtime >= written_s - FIGURES_STALE_S
    )
    for name in inputs:
        if Path(name).name != name or not (out_dir / name).is_file():
            raise InputError(f'{out_dir / name}: no input file to archive')
        names.append(name)
    history = out_dir / HISTORY_DIR
    stamp = time.strftime('%Y%m%dT%H%M%SZ', time.gmtime(time.time() if now_s is None else now_s))
    try:
        history.mkdir(parents=True, exist_ok=True)
        tmp = new_directory(history, f'.{stamp}.', '.tmp')
        try:
            for name in names:
                shutil.copy2(out_dir / name, tmp / name)
            target = history / stamp
            n = 1
            while True:
                try:
                    os.rename(tmp, target)  # fails if target exists (non-empty dir)
                    break
                except OSError:
                    if not target.exists():
                        raise
                    n += 1
                    target = history / f'{stamp}-{n}'
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    except OSError as err:
        raise InputError(f'{history}: cannot archive {src}: {err.strerror or err}') from err
    return target


def _archive_into_store(out_dir: Path, inputs: tuple[str, ...]) -> Path:
    """A store's published calibration is its history entry already: ``inputs`` are
    added to it; returns its folder."""
    with CalibrationStore(out_dir).amend_current() as folder:
        if folder is None:
            raise InputError(f'{out_dir}: no published calibration to archive')
        for name in inputs:
            if Path(name).name != name or not (out_dir / name).is_file():
                raise InputError(f'{out_dir / name}: no input file to archive')
            try:
                shutil.copy2(out_dir / name, folder / name)
            except OSError as err:
                why = err.strerror or err
                raise InputError(f'{folder}: cannot archive {name}: {why}') from err
    return folder


def history_entry(path: Path) -> HistoryEntry:
    """Read one history folder (or a folder / file holding a ``calibration.yaml``).

    Raises:
        InputError, ConfigError: no readable calibration there, or an ``errors.json``
            beside it that is not JSON.
    """
    path = Path(path)
    if is_store(path):  # its published calibration: the history entry 'current' names
        path = (path / CURRENT).resolve()
    file = path if path.is_file() else path / 'calibration.yaml'
    data = load_yaml(file)
    rig = rig_from_mapping(data, source=str(file))
    folder = file.parent
    figures = _errors_json(folder / 'errors.json')
    errors = data.get('errors') if isinstance(data.get('errors'), dict) else {}
    wand = _mean(errors.get('wand_length_mm'))
    if not math.isfinite(wand) and isinstance(figures.get('after'), dict):
        wand = _mean(figures['after'].get('wand_length_mm'))
    gates = data.get('gates', '')
    summary = str(gates if isinstance(gates, str) else gates.get('summary', ''))
    if not summary and isinstance(figures.get('gates'), dict):
        summary = str(figures['gates'].get('summary', ''))
    provenance = data.get('provenance') if isinstance(data.get('provenance'), dict) else {}
    inputs = ' '.join(f'{k}={v}' for k, v in provenance.items() if k not in ('version', 'frame'))
    return HistoryEntry(
        id=folder.name,
        path=folder,
        rig=rig,
        method=str(data.get('method', '')),
        summary=summary,
        wand_error_mm=wand,
        files=tuple(
            sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith('.'))
        ),
        created=str(data.get('created', '')),
        inputs=inputs,
        simulated=provenance.get('simulated') is True,
        unit=str(data.get('units', 'mm')),
    )


def _mean(stat: Any) -> float:
    """The ``mean`` of an error statistic mapping, NaN when there is none."""
    if isinstance(stat, dict) and isinstance(stat.get('mean'), (int, float)):
        return float(stat['mean'])
    return float('nan')


def _errors_json(path: Path) -> dict[str, Any]:
    """The figures of ``errors.json`` ({} without the file)."""
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise InputError(f'{path}: not a readable errors.json: {err}') from err
    return data if isinstance(data, dict) else {}


def list_history(directory: Path) -> list[HistoryEntry]:
    """The archived calibrations, oldest first (a simulator's truth folder is not one).

    Args:
        directory: an output directory (its ``history/`` is listed) or a history
            directory itself.

    Raises:
        InputError: the directory does not exist, or an entry cannot be read (named).
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f'{directory}: no such directory')
    root = directory if (directory / HISTORY_DIR).is_dir() else directory.parent
    history = directory / HISTORY_DIR if (directory / HISTORY_DIR).is_dir() else directory
    # A store is repaired first when nobody writes to it; a generation committed but not
    # yet current (its writer is switching, or died) is not listed.
    store = open_store(root) if is_store(root) else None
    current = store.current() if store is not None else None
    out = []
    for folder in sorted(p for p in history.iterdir() if p.is_dir()):
        if folder.name.startswith('.') or not (folder / 'calibration.yaml').is_file():
            continue
        gen = generation_of(folder)
        if current is not None and gen is not None and gen.seq > current.seq:
            continue
        try:
            entry = history_entry(folder)
        except MocapCalibError as err:
            raise InputError(f'{folder}: not a readable history entry: {err}') from err
        if not entry.simulated:
            out.append(entry)
    return out
