"""Tests of the --fix parser (mocap_calib.core.fixing)."""

from __future__ import annotations

import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.fixing import FixSpec, parse_fix

NAMES = ('cam0', 'cam1', 'left:1')


def test_groups_parameters_and_cameras() -> None:
    spec = parse_fix('intrinsics, k1 ,cam0:pose,cam1:k3', NAMES)
    assert spec.everywhere == {'fx', 'fy', 'cx', 'cy', 'skew', 'k1'}
    assert spec.per_camera == {('cam0', p) for p in ('rx', 'ry', 'rz', 'tx', 'ty', 'tz')} | {
        ('cam1', 'k3')
    }
    assert spec.describe().startswith('fx fy cx cy skew k1 (every camera); cam0: rx')


def test_a_camera_name_with_a_colon_and_an_empty_list() -> None:
    assert parse_fix('left:1:distortion', NAMES).per_camera == {
        ('left:1', p) for p in ('k1', 'k2', 'p1', 'p2', 'k3')
    }
    assert parse_fix('', NAMES) == FixSpec()
    assert parse_fix(' , ', NAMES).is_empty()


def test_a_per_camera_entry_inside_an_everywhere_group_is_not_repeated() -> None:
    spec = parse_fix('pose,cam0:pose', NAMES)
    assert spec.per_camera == frozenset()


@pytest.mark.parametrize(
    ('text', 'message'),
    [
        ('intrinsic', r"--fix 'intrinsic': unknown parameter group 'intrinsic'"),
        ('cam0:poses', r"--fix 'cam0:poses': unknown parameter group 'poses'"),
        ('cam9:pose', r"--fix: camera 'cam9' in 'cam9:pose' is not in the rig \['cam0'"),
    ],
)
def test_unknown_groups_and_cameras_are_named(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_fix(text, NAMES)
