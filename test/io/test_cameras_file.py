"""--cameras cameras.yaml (io.cameras_file)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, InputError
from mocap_calib.io.cameras_file import read_cameras_file, write_cameras_file
from mocap_calib.io.yamlfiles import write_calibration
from mocap_calib.lab.simulate import make_rig


def test_a_cameras_file_and_a_calibration_give_the_sizes(tmp_path: Path) -> None:
    p = tmp_path / 'cameras.yaml'
    p.write_text(
        'cameras:\n  - {name: cam0, width: 1280, height: 800}\n'
        '  - {name: 3, width: 640, height: 480}\n'
    )
    assert read_cameras_file(p) == {'cam0': (1280, 800), '3': (640, 480)}
    q = tmp_path / 'top.yaml'
    q.write_text('- {name: a, width: 2, height: 3}\n')
    assert read_cameras_file(q) == {'a': (2, 3)}
    rig = make_rig('room16', np.random.default_rng(0))
    cal = write_calibration(tmp_path / 'cal', rig)
    assert read_cameras_file(cal) == {c.name: (2048, 1536) for c in rig.cameras}
    out = write_cameras_file(tmp_path / 'sim' / 'cameras.yaml', rig)
    assert read_cameras_file(out) == read_cameras_file(cal)


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        ('cameras: []\n', 'expected a list of cameras'),
        ('name: x\n', 'expected a list of cameras'),
        ('- 3\n', r'camera 1: expected a mapping with name, width, height, got 3'),
        ('- {width: 1, height: 1}\n', 'camera 1: missing or empty name'),
        ('- {name: a, width: 1}\n', r"camera 'a': missing 'height'"),
        ('- {name: a, width: 0, height: 1}\n', r"camera 'a': width must be a positive integer"),
        ('- {name: a, width: 1.5, height: 1}\n', r"camera 'a': width must be a positive"),
        ('- {name: a, width: 1, height: 1, fps: 3}\n', r"camera 'a': unknown keys \['fps'\]"),
        ('- {name: a, width: 1, height: 1}\n- {name: a, width: 1, height: 1}\n', 'given twice'),
    ],
)
def test_bad_cameras_files_name_file_and_camera(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / 'cams.yaml'
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        read_cameras_file(p)
    with pytest.raises(ConfigError, match='cams.yaml'):
        read_cameras_file(p)


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match='cannot read'):
        read_cameras_file(tmp_path / 'none.yaml')
