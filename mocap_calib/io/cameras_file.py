"""``--cameras cameras.yaml``: the name and image size of every camera.

Accepted layouts (``yaml.safe_load``)::

    cameras:                       # or the list alone, at the top level
      - {name: cam0, width: 1280, height: 800}
      - {name: cam1, width: 1280, height: 1024}

and a ``calibration.yaml`` (``format: mocap_calib/rig/1``, keys ``image_width`` /
``image_height``), so the rig of an earlier calibration sizes a new one.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.io.atomic import atomic_write_text
from mocap_calib.io.yamlfiles import load_yaml

__all__ = ['read_cameras_file', 'write_cameras_file']


def _size_of(entry: Mapping[str, Any], where: str) -> tuple[int, int]:
    keys = ('width', 'height') if 'width' in entry else ('image_width', 'image_height')
    values = []
    for key in keys:
        if key not in entry:
            raise ConfigError(f'{where}: missing {key!r} (need name, width, height)')
        value = entry[key]
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise ConfigError(f'{where}: {key} must be a positive integer, got {value!r}')
        values.append(value)
    return values[0], values[1]


def read_cameras_file(path: Path) -> dict[str, tuple[int, int]]:
    """Camera name -> (width, height) px, in the file's order.

    Raises:
        InputError: the file cannot be read or is not YAML.
        ConfigError: naming the file and the entry: no camera list, an entry without a
            name, width or height, a size that is no positive integer, a name twice,
            unknown keys.
    """
    path = Path(path)
    data = load_yaml(path)
    cams = data.get('cameras') if isinstance(data, Mapping) else data
    if not isinstance(cams, list) or not cams:
        raise ConfigError(
            f'{path}: expected a list of cameras (name, width, height), under "cameras:" or '
            'at the top level'
        )
    out: dict[str, tuple[int, int]] = {}
    allowed = {'name', 'width', 'height'}
    for i, entry in enumerate(cams):
        where = f'{path}: camera {i + 1}'
        if not isinstance(entry, Mapping):
            raise ConfigError(
                f'{where}: expected a mapping with name, width, height, got {entry!r}'
            )
        name = entry.get('name')
        if not isinstance(name, str | int) or isinstance(name, bool) or str(name) == '':
            raise ConfigError(f'{where}: missing or empty name')
        name = str(name)
        where = f'{path}: camera {name!r}'
        if 'width' in entry or 'height' in entry:
            unknown = sorted(set(entry) - allowed)
            if unknown:
                raise ConfigError(f'{where}: unknown keys {unknown}; allowed: {sorted(allowed)}')
        if name in out:
            raise ConfigError(f'{where}: given twice')
        out[name] = _size_of(entry, where)
    return out


def write_cameras_file(path: Path, rig: Rig) -> Path:
    """Write the rig's camera names and image sizes as a ``--cameras`` file (atomically)."""
    doc = {
        'cameras': [
            {'name': c.name, 'width': c.width_px, 'height': c.height_px} for c in rig.cameras
        ]
    }
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
    atomic_write_text(Path(path), text, keep_previous=False)
    return Path(path)
