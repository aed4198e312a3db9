"""Calibration and camera_info YAML; atomic writes keep the previous result."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from mocap_calib.core.errors import ConfigError, InputError
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.io import atomic
from mocap_calib.io.yamlfiles import (
    calibration_unit,
    check_calibration_unit,
    load_static_object,
    load_yaml,
    read_calibration,
    rig_to_mapping,
    write_calibration,
)
from mocap_calib.lab.simulate import make_rig

REPO = Path(__file__).resolve().parents[2]


def test_calibration_round_trip(tmp_path: Path) -> None:
    rig = make_rig('ring8', np.random.default_rng(0), skew=True)
    path = write_calibration(tmp_path, rig, extra={'method': 'test'})
    back = read_calibration(path)
    assert back.names == rig.names
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist)
        assert np.array_equal(a.R_cw, b.R_cw) and np.array_equal(a.t_cw_mm, b.t_cw_mm)
    data = yaml.safe_load(path.read_text())
    assert data['format'] == 'mocap_calib/rig/1' and data['method'] == 'test'
    cam0 = data['cameras'][0]
    assert list(cam0)[:9] == [
        'name',
        'image_width',
        'image_height',
        'camera_matrix',
        'distortion_model',
        'distortion_coefficients',
        'rotation',
        'translation',
        'projection_matrix',
    ]
    info = yaml.safe_load((tmp_path / 'cam0.yaml').read_text())
    assert info['camera_name'] == 'cam0' and info['distortion_model'] == 'plumb_bob'
    assert info['camera_matrix']['data'] == cam0['camera_matrix']
    assert info['projection_matrix']['rows'] == 3 and info['projection_matrix']['cols'] == 4


def test_previous_calibration_is_kept(tmp_path: Path) -> None:
    r1 = make_rig('paper4', np.random.default_rng(1))
    r2 = make_rig('paper4', np.random.default_rng(2))
    write_calibration(tmp_path, r1)
    first = (tmp_path / 'calibration.yaml').read_text()
    write_calibration(tmp_path, r2)
    assert (tmp_path / 'calibration.yaml.prev').read_text() == first
    assert np.array_equal(
        read_calibration(tmp_path / 'calibration.yaml').cameras[0].K, r2.cameras[0].K
    )
    assert not [p for p in os.listdir(tmp_path) if p.endswith('.tmp')]


def test_atomic_writes_get_open_permissions(tmp_path: Path) -> None:
    """A new file gets 0o666 less the umask, as open() gives (mkstemp's 0o600 would hide a
    camera_info file from a driver running as another user); a replaced one keeps its mode."""
    old_umask = os.umask(0o022)
    try:
        write_calibration(tmp_path, make_rig('paper4', np.random.default_rng(1)))
        target = tmp_path / 'calibration.yaml'
        assert target.stat().st_mode & 0o777 == 0o644
        assert (tmp_path / 'cam0.yaml').stat().st_mode & 0o777 == 0o644
        os.chmod(target, 0o640)
        os.umask(0o077)
        write_calibration(tmp_path, make_rig('paper4', np.random.default_rng(2)))
        assert target.stat().st_mode & 0o777 == 0o640  # kept, whatever the umask
        assert (tmp_path / 'calibration.yaml.prev').stat().st_mode & 0o777 == 0o640
        atomic.atomic_write_text(tmp_path / 'new.txt', 'x\n')
        assert (tmp_path / 'new.txt').stat().st_mode & 0o777 == 0o600  # umask 077
    finally:
        os.umask(old_umask)
    assert not [p for p in os.listdir(tmp_path) if p.endswith('.tmp')]


def test_failed_write_leaves_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / 'calibration.yaml'
    target.write_text('old\n')

    def boom(src: object, dst: object) -> None:
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr(atomic.os, 'replace', boom)
    with pytest.raises(InputError, match='calibration.yaml: cannot write: No space left'):
        atomic.atomic_write_text(target, 'new\n', keep_previous=False)
    assert target.read_text() == 'old\n'
    assert not [p for p in os.listdir(tmp_path) if p.endswith('.tmp')]


@pytest.mark.parametrize(
    ('mutate', 'match'),
    [
        (lambda d: d.update(format='x'), 'format must be'),
        (lambda d: d['cameras'][1].pop('rotation'), "camera 'cam1': missing key 'rotation'"),
        (
            lambda d: d['cameras'][0].update(camera_matrix=[1, 2]),
            "camera 'cam0' camera_matrix: expected 9",
        ),
        (lambda d: d['cameras'][0].update(distortion_model='fisheye'), 'must be plumb_bob'),
        (lambda d: d['cameras'][2].update(name='cam0'), 'repeated'),
        (lambda d: d.update(cameras=[]), 'non-empty list'),
        (lambda d: d.update(units='furlong'), r"units must be one of \['cm', 'in', 'm', 'mm'\]"),
    ],
)
def test_bad_calibration_file(tmp_path: Path, mutate, match: str) -> None:  # type: ignore[no-untyped-def]
    data = rig_to_mapping(make_rig('paper4', np.random.default_rng(0)))
    mutate(data)
    p = tmp_path / 'c.yaml'
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=match):
        read_calibration(p)


def test_a_camera_info_file_given_as_the_rig_is_named_so(tmp_path: Path) -> None:
    rig = make_rig('paper4', np.random.default_rng(0))
    write_calibration(tmp_path, rig)
    with pytest.raises(
        ConfigError,
        match=r"cam2\.yaml: this is a camera_info file \(camera 'cam2', the ROS "
        r"camera_calibration_parsers format\), not a rig: give the rig's calibration\.yaml",
    ):
        read_calibration(tmp_path / 'cam2.yaml')


def test_invalid_yaml_names_line(tmp_path: Path) -> None:
    p = tmp_path / 'c.yaml'
    p.write_text('format: x\ncameras: [\n')
    with pytest.raises(InputError, match=r'c.yaml:\d+: not valid YAML'):
        read_calibration(p)


def test_config_frame_matches_the_paper() -> None:
    obj = load_static_object(REPO / 'config' / 'three_axis_frame.yaml')
    assert np.array_equal(obj.markers_w_mm, THREE_AXIS_FRAME.markers_w_mm)
    assert obj.axes == THREE_AXIS_FRAME.axes and obj.wand_length_mm == 250.03
    z = obj.markers_w_mm[6] - obj.markers_w_mm[5]
    assert abs(np.linalg.norm(z) - 250.03) < 0.01


def test_calibration_says_its_unit(tmp_path: Path) -> None:
    rig = make_rig('paper4', np.random.default_rng(0))
    path = write_calibration(tmp_path, rig, unit='cm')
    assert calibration_unit(path) == 'cm' and read_calibration(path).names == rig.names
    check_calibration_unit(path, 'cm')
    with pytest.raises(ConfigError, match=r'the rig is in cm \(its units\), the capture in mm'):
        check_calibration_unit(path, 'mm')
    assert calibration_unit(write_calibration(tmp_path / 'mm', rig)) == 'mm'


def test_libyaml_writes_the_text_of_pyyamls_own_emitter(tmp_path: Path) -> None:
    """calibration.yaml and the camera_info files are dumped by libyaml's emitter when
    PyYAML has it (4x less CPU): the same text as ``yaml.safe_dump``, so the files do not
    depend on how PyYAML was built. Awkward values included: non-ASCII and YAML-special
    names, a path longer than the 120-character width, tiny, huge and integral floats."""
    from mocap_calib.io import yamlfiles

    if not hasattr(yaml, 'CSafeDumper'):
        pytest.skip('PyYAML without libyaml: yaml.SafeDumper is the only emitter')
    assert yamlfiles._DUMPER is yaml.CSafeDumper
    rig = make_rig('room16', np.random.default_rng(4), skew=True)
    extra = {
        'method': 'airls',
        'inputs': {'wand': '/data/' + 'sessions/' * 20 + 'wand: take #1.csv', 'static': None},
        'notes': ['café', 'a: b', "it's", '', 'yes', '0123', '1e3', '- x', '{x}'],
        'numbers': [1e-300, 1.7976931348623157e308, 2.0, -0.0, 123456789012345678, True],
    }
    write_calibration(tmp_path, rig, extra=extra)
    mapping = {**rig_to_mapping(rig), **extra}
    safe = yaml.safe_dump(mapping, sort_keys=False, default_flow_style=None, width=120)
    assert yamlfiles._dump(mapping) == safe
    for cam in rig.cameras:
        text = (tmp_path / f'{cam.name}.yaml').read_text(encoding='utf-8')
        data = yaml.safe_load(text)
        assert text == yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120)


def test_yaml_files_read_as_safe_load_does(tmp_path: Path) -> None:
    """Every YAML file (the store's calibration.yaml too) is parsed with libyaml's parser
    when PyYAML has it: the same values as ``yaml.safe_load``, and a broken file still an
    InputError naming it and its line."""
    from mocap_calib.io import store

    assert store.load_yaml is load_yaml
    rig = make_rig('ring8', np.random.default_rng(6))
    path = write_calibration(tmp_path, rig, extra={'method': 'test', 'note': 'café'})
    assert load_yaml(path) == yaml.safe_load(path.read_text(encoding='utf-8'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('cameras: [\n', encoding='utf-8')
    with pytest.raises(InputError, match=r'bad.yaml:\d+: not valid YAML'):
        load_yaml(bad)
