"""YAML files: the calibration contract, camera_info files, and the static object.

``calibration.yaml`` (ARCHITECTURE.md, "File contracts") holds the rig in millimetres in the
static frame's world; one ``<camera>.yaml`` per camera is written beside it in the format
camera_calibration_parsers reads (``sensor_msgs/CameraInfo`` fields).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mocap_calib.core.errors import ConfigError, InputError, MocapCalibError
from mocap_calib.core.gates import LENGTH_UNITS_MM
from mocap_calib.core.geometry.camera import Camera, Rig
from mocap_calib.core.refine.optimize import RefineConfig
from mocap_calib.core.samples import StaticSamples
from mocap_calib.core.static_object import StaticObject
from mocap_calib.io.atomic import atomic_write_text

__all__ = [
    'RIG_FORMAT',
    'load_yaml',
    'rig_to_mapping',
    'rig_from_mapping',
    'write_calibration',
    'read_calibration',
    'read_static_samples',
    'sync_camera_files',
    'camera_info_mapping',
    'camera_from_camera_info',
    'load_static_object',
    'load_refine_config',
]

RIG_FORMAT = 'mocap_calib/rig/1'


#: libyaml's parser when PyYAML was built with it (the same safe constructor: the same
#: values as ``yaml.safe_load``, ~10x less CPU on a calibration.yaml); PyYAML's otherwise.
_LOADER: Any = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def _safe_load(text: str) -> Any:
    """What ``yaml.safe_load(text)`` does, by :data:`_LOADER`."""
    loader = _LOADER(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def load_yaml(path: Path) -> Any:
    """``yaml.safe_load`` of a file (by :data:`_LOADER`); InputError naming the file (and
    line) on failure."""
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as err:
        raise InputError(f'{path}: cannot read: {err.strerror or err}') from err
    except UnicodeDecodeError as err:
        raise InputError(f'{path}: not a UTF-8 text file (byte {err.start})') from err
    try:
        return _safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        where = f':{mark.line + 1}' if mark is not None else ''
        raise InputError(f'{path}{where}: not valid YAML: {getattr(err, "problem", err)}') from err
    except RecursionError as err:
        raise InputError(f'{path}: not valid YAML: nested too deeply') from err


def load_refine_config(path: Path) -> RefineConfig:
    """The refinement settings of a YAML file (the keys of
    :meth:`mocap_calib.core.refine.optimize.RefineConfig.from_mapping`, e.g. ``polish: false``,
    ``airls: {tol: 1.0e-6}``, ``camera_model: {fixed: [skew, k3]}``).

    Raises:
        InputError: the file cannot be read or is not YAML.
        ConfigError: not a mapping, or a key or value the config refuses; names the file.
    """
    data = load_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping of refinement settings, got {data!r}')
    try:
        return RefineConfig.from_mapping(data)
    except ConfigError as err:
        raise ConfigError(f'{path}: {err}') from err


def _floats(values: Any, n: int, where: str) -> list[float]:
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError) as err:
        raise ConfigError(f'{where}: expected {n} numbers, got {values!r}') from err
    if len(out) != n:
        raise ConfigError(f'{where}: expected {n} numbers, got {len(out)}')
    return out


def rig_to_mapping(
    rig: Rig, extra: Mapping[str, Any] | None = None, *, unit: str = 'mm'
) -> dict[str, Any]:
    """The ``mocap_calib/rig/1`` mapping of a rig; ``extra`` keys are added at the top.
    ``unit``: the rig's length unit (the capture's), its ``units`` key; the keys keep
    their ``_mm`` names."""
    cams = []
    for c in rig.cameras:
        cams.append(
            {
                'name': c.name,
                'image_width': int(c.width_px),
                'image_height': int(c.height_px),
                'camera_matrix': [float(v) for v in c.K.ravel()],
                'distortion_model': 'plumb_bob',
                'distortion_coefficients': [float(v) for v in c.dist],
                'rotation': [float(v) for v in c.R_cw.ravel()],
                'translation': [float(v) for v in c.t_cw_mm],
                'projection_matrix': [float(v) for v in c.projection.ravel()],
                'center_mm': [float(v) for v in c.center_w_mm],
            }
        )
    out: dict[str, Any] = {'format': RIG_FORMAT, 'units': unit, 'cameras': cams}
    if extra:
        out.update(extra)
    return out


def rig_from_mapping(data: Any, *, source: str) -> Rig:
    """Parse a ``mocap_calib/rig/1`` mapping; errors name ``source`` and the camera."""
    if not isinstance(data, Mapping):
        raise ConfigError(f'{source}: expected a mapping with format {RIG_FORMAT!r}')
    if data.get('units', 'mm') not in LENGTH_UNITS_MM:
        raise ConfigError(
            f'{source}: units must be one of {sorted(LENGTH_UNITS_MM)}, got {data.get("units")!r}'
        )
    if data.get('format') != RIG_FORMAT:
        if 'camera_matrix' in data and 'camera_name' in data:
            raise ConfigError(
                f'{source}: this is a camera_info file (camera {data.get("camera_name")!r}, '
                "the ROS camera_calibration_parsers format), not a rig: give the rig's "
                'calibration.yaml, written beside it'
            )
        raise ConfigError(f'{source}: format must be {RIG_FORMAT!r}, got {data.get("format")!r}')
    cams_raw = data.get('cameras')
    if not isinstance(cams_raw, list) or not cams_raw:
        raise ConfigError(f'{source}: cameras must be a non-empty list')
    cams = []
    for i, raw in enumerate(cams_raw):
        where = f'{source}: camera #{i}'
        if not isinstance(raw, Mapping):
            raise ConfigError(f'{where}: expected a mapping')
        name = raw.get('name', '')
        if not isinstance(name, str | int) or isinstance(name, bool):
            raise ConfigError(f'{where}: name must be a string, got {name!r}')
        name = str(name)
        where = f'{source}: camera {name!r}' if name else where
        for key in (
            'name',
            'image_width',
            'image_height',
            'camera_matrix',
            'rotation',
            'translation',
        ):
            if key not in raw:
                raise ConfigError(f'{where}: missing key {key!r}')
        model = raw.get('distortion_model', 'plumb_bob')
        if model != 'plumb_bob':
            raise ConfigError(f'{where}: distortion_model must be plumb_bob, got {model!r}')
        dist = raw.get('distortion_coefficients') or [0.0] * 5
        if not isinstance(dist, list):
            raise ConfigError(f'{where}: distortion_coefficients must be a list, got {dist!r}')
        dist = (dist + [0.0] * 5)[:5] if len(dist) in (4, 5) else dist
        for key in ('image_width', 'image_height'):
            if not isinstance(raw[key], int) or isinstance(raw[key], bool):
                raise ConfigError(f'{where}: {key} must be an integer, got {raw[key]!r}')
        try:
            cams.append(
                Camera(
                    name=name,
                    width_px=int(raw['image_width']),
                    height_px=int(raw['image_height']),
                    K=np.array(_floats(raw['camera_matrix'], 9, f'{where} camera_matrix')).reshape(
                        3, 3
                    ),
                    dist=np.array(_floats(dist, 5, f'{where} distortion_coefficients')),
                    R_cw=np.array(_floats(raw['rotation'], 9, f'{where} rotation')).reshape(3, 3),
                    t_cw_mm=np.array(_floats(raw['translation'], 3, f'{where} translation')),
                )
            )
        except (TypeError, ValueError) as err:
            raise ConfigError(f'{where}: {err}') from err
        except MocapCalibError as err:
            raise ConfigError(f'{source}: {err}') from err
        R = cams[-1].R_cw
        if not np.allclose(R @ R.T, np.eye(3), rtol=0.0, atol=1e-6):
            raise ConfigError(f'{where}: rotation is not orthonormal: {R.ravel().tolist()}')
    try:
        return Rig(tuple(cams))
    except MocapCalibError as err:
        raise ConfigError(f'{source}: {err}') from err


def camera_info_mapping(cam: Camera) -> dict[str, Any]:
    """camera_calibration_parsers YAML mapping of one camera (monocular: P = [K | 0])."""
    P = np.hstack([cam.K, np.zeros((3, 1))])
    return {
        'image_width': int(cam.width_px),
        'image_height': int(cam.height_px),
        'camera_name': cam.name,
        'camera_matrix': {'rows': 3, 'cols': 3, 'data': [float(v) for v in cam.K.ravel()]},
        'distortion_model': 'plumb_bob',
        'distortion_coefficients': {'rows': 1, 'cols': 5, 'data': [float(v) for v in cam.dist]},
        'rectification_matrix': {
            'rows': 3,
            'cols': 3,
            'data': [float(v) for v in np.eye(3).ravel()],
        },
        'projection_matrix': {'rows': 3, 'cols': 4, 'data': [float(v) for v in P.ravel()]},
    }


def camera_from_camera_info(data: Any, *, source: str, pose_from: Camera) -> Camera:
    """Intrinsics of a camera_info mapping, with the pose of ``pose_from`` (for checks)."""
    try:
        K = np.array(data['camera_matrix']['data'], dtype=np.float64).reshape(3, 3)
        dist = np.array(data['distortion_coefficients']['data'], dtype=np.float64)
        return pose_from.replace(
            K=K,
            dist=dist,
            width_px=int(data['image_width']),
            height_px=int(data['image_height']),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(f'{source}: not a camera_info file: {err}') from err


#: libyaml's emitter when PyYAML was built with it: the same representer (Python's
#: SafeRepresenter) and the same text as ``yaml.safe_dump``, 4x less CPU
#: (``test_yamlfiles_dumper``); PyYAML's own emitter otherwise.
_DUMPER: Any = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


def _dump(data: Any) -> str:
    return yaml.dump(data, Dumper=_DUMPER, sort_keys=False, default_flow_style=None, width=120)


def write_calibration(
    out_dir: Path, rig: Rig, *, extra: Mapping[str, Any] | None = None, unit: str = 'mm'
) -> Path:
    """Write ``out_dir/calibration.yaml`` and ``out_dir/<camera>.yaml`` atomically
    (``unit``: the rig's length unit, ``calibration.yaml``'s ``units``).

    Existing files are kept as ``*.prev`` (see :func:`atomic_write_text`). The camera_info
    files are written first and the calibration last, so a complete ``calibration.yaml``
    always has its camera files beside it.

    Returns:
        The path of ``calibration.yaml``.
    """
    out_dir = Path(out_dir)
    for cam in rig.cameras:
        _check_file_name(cam.name, out_dir)
    for cam in rig.cameras:
        atomic_write_text(out_dir / f'{cam.name}.yaml', _dump(camera_info_mapping(cam)))
    path = out_dir / 'calibration.yaml'
    atomic_write_text(path, _dump(rig_to_mapping(rig, extra, unit=unit)))
    return path


def sync_camera_files(out_dir: Path) -> list[str]:
    """Rewrite the ``<camera>.yaml`` files that do not match ``out_dir/calibration.yaml``.

    :func:`write_calibration` writes the camera files first: a crash between them and
    ``calibration.yaml`` leaves some camera files one version ahead. Called at start-up,
    this makes the set consistent again with the calibration that is in force.

    Returns:
        The names of the cameras whose files were rewritten.

    Raises:
        ConfigError, InputError: ``calibration.yaml`` is unreadable, or a file cannot be
            written.
    """
    out_dir = Path(out_dir)
    rig = read_calibration(out_dir / 'calibration.yaml')
    fixed = []
    for cam in rig.cameras:
        _check_file_name(cam.name, out_dir)
        path = out_dir / f'{cam.name}.yaml'
        want = _dump(camera_info_mapping(cam))
        try:
            have = path.read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError):
            have = None
        if have != want:
            atomic_write_text(path, want, keep_previous=False)
            fixed.append(cam.name)
    return fixed


def _check_file_name(name: str, out_dir: Path) -> None:
    """A camera name becomes ``<name>.yaml`` in ``out_dir``: it must be a plain file name,
    not that of ``calibration.yaml`` itself."""
    from mocap_calib.io.store import check_camera_names

    check_camera_names([name], out_dir)
    if name in ('.', '..') or any(ch in name for ch in '/\\\0') or name != name.strip():
        raise ConfigError(
            f'camera {name!r}: not usable as a file name in {out_dir} (no path separators, '
            "'..', NUL or surrounding spaces); rename the camera"
        )


def read_calibration(path: Path) -> Rig:
    """Read a ``calibration.yaml``; ConfigError/InputError naming the file and camera."""
    return rig_from_mapping(load_yaml(Path(path)), source=str(path))


def calibration_unit(path: Path) -> str:
    """The length unit a ``calibration.yaml`` says its rig is in (``units``; mm when it
    has none)."""
    data = load_yaml(Path(path))
    unit = data.get('units', 'mm') if isinstance(data, Mapping) else 'mm'
    return str(unit)


def check_calibration_unit(path: Path, unit: str, option: str = '--unit') -> None:
    """Refuse a rig file whose ``units`` is not ``unit`` (the capture's, e.g. ``--unit``).

    Raises:
        ConfigError: naming the file, both units and what to give.
    """
    have = calibration_unit(path)
    if have != unit:
        raise ConfigError(
            f'{path}: the rig is in {have} (its units), the capture in {unit} ({option}): '
            f'give {option} {have}, or a rig in {unit}'
        )


def read_static_samples(path: Path, names: tuple[str, ...]) -> StaticSamples | None:
    """The static samples a ``calibration.yaml`` stores (``static_samples``: the mean
    marker pixels and their mask, so a later ``refine`` keeps the world frame), or None
    when it has none.

    Raises:
        ConfigError: ``static_samples`` is there but unreadable, naming the file.
        InputError: the file cannot be read.
    """
    data = load_yaml(Path(path))
    raw = data.get('static_samples') if isinstance(data, Mapping) else None
    if raw is None:
        return None
    try:
        uv = np.asarray(raw['uv_px'], dtype=np.float64)
        mask = np.asarray(raw['mask'], dtype=bool)
        return StaticSamples(
            names, uv, mask, np.zeros(mask.shape), np.zeros(len(names), dtype=np.int64)
        )
    except (KeyError, TypeError, ValueError, MocapCalibError) as err:
        raise ConfigError(f'{path}: static_samples unreadable: {err}') from err


def load_static_object(path: Path) -> StaticObject:
    """Read a static-object YAML (schema of ``config/three_axis_frame.yaml``)."""
    data = load_yaml(Path(path))
    if not isinstance(data, Mapping):
        raise ConfigError(f'{path}: expected a mapping with markers_mm')
    try:
        return StaticObject.from_mapping(data, source=str(path))
    except ConfigError as err:
        if str(path) in str(err):
            raise
        raise ConfigError(f'{path}: {err}') from err
