"""Bad input gets a clear answer: every malformed file is refused naming file, line, value.

Files go through the ``mocap-calib`` command in-process (``main(argv)``): the answer is
exit status 1 and one line on stderr naming where; nothing is written. A few cases run
the real command in a subprocess to show there is no traceback. Configuration mappings
(the YAML behind ``--params-file`` and offline runs) are checked against the core
configs directly.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from mocap_calib.cli import main
from mocap_calib.core.errors import ConfigError, InputError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.session import SessionConfig
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.io.session_log import read_session_log
from mocap_calib.io.yamlfiles import (
    load_static_object,
    read_calibration,
    rig_to_mapping,
)

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / 'bags' / 'paper4_session'


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    err = capsys.readouterr().err
    return code, err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert 'Traceback' not in err
    return lines[0]


# ------------------------------------------------------------------------------- CSV

HDR = 'frame,camera,u,v\n'

# (id, file that is bad, its text, what the one line must say after '<file>:<line>')
CSV_CASES = [
    ('missing-column', 'static', 'frame,camera,u\n0,cam0,1\n', r":1: missing column\(s\) \['v'\]"),
    ('no-header', 'static', '', r': empty file, expected a header frame,camera,u,v'),
    ('header-only', 'static', HDR, r': no observation rows after the header'),
    ('text-in-u', 'static', HDR + '0,cam0,abc,1\n', r":2: u must be a number, got 'abc'"),
    ('text-in-frame', 'static', HDR + 'x,cam0,1,1\n', r":2: frame must be an integer, got 'x'"),
    ('float-frame', 'static', HDR + '1.5,cam0,1,1\n', r":2: frame must be an integer, got '1.5'"),
    ('nan-u', 'static', HDR + '0,cam0,nan,1\n', r":2: u must be finite, got 'nan'"),
    ('inf-v', 'static', HDR + '0,cam0,1,-inf\n', r":2: v must be finite, got '-inf'"),
    ('negative-pixel', 'static', HDR + '0,cam0,-3,4\n', r':2: pixel \(-3, 4\) outside any image'),
    (
        'out-of-image',
        'static',
        HDR + '0,cam0,1300,4\n',
        r":2: pixel \(1300, 4\) outside the 1280x1024 image of camera 'cam0'",
    ),
    ('negative-frame', 'static', HDR + '-1,cam0,1,1\n', r':2: frame must be >= 0, got -1'),
    (
        'huge-frame',
        'static',
        HDR + f'{10**30},cam0,1,1\n',
        r":2: frame '1" + '0' * 30 + "' is out of range",
    ),
    ('short-row', 'static', HDR + '0,cam0,1\n', r':2: 3 fields, header has 4'),
    ('empty-camera', 'static', HDR + '0, ,1,1\n', r':2: empty camera field'),
    ('duplicate-row', 'static', HDR + '0,cam0,1,1\n0,cam0,1,1\n', r':3: duplicate of line 2'),
    ('bad-label', 'static', 'frame,camera,u,v,label\n0,cam0,1,1,-2\n', r':2: label must be >= 0'),
    ('unknown-camera', 'wand', HDR + '0,cam9,1,1\n', r":2: unknown camera 'cam9'; the rig has"),
    ('camera-index', 'wand', HDR + '0,7,1,1\n', r':2: camera index 7 outside the 4 cameras'),
    ('wand-out-of-image', 'wand', HDR + '0,cam1,5,2000\n', r'outside the 1280x1024 image'),
]


@pytest.mark.parametrize(
    ('bad', 'text', 'match'), [c[1:] for c in CSV_CASES], ids=[c[0] for c in CSV_CASES]
)
def test_bad_csv(
    sim_csv: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    bad: str,
    text: str,
    match: str,
) -> None:
    path = tmp_path / f'{bad}.csv'
    path.write_text(text, encoding='utf-8')
    static = path if bad == 'static' else sim_csv / 'static.csv'
    out = tmp_path / 'out'
    code, err = _cli(
        capsys,
        'calibrate',
        '--static',
        str(static),
        '--wand',
        str(path),
        '--out',
        str(out),
        '--image-size',
        '1280x1024',
    )
    line = _one_line(err)
    assert code == 1
    assert line.startswith('mocap-calib calibrate: error: ' + str(path))
    assert re.search(match, line), line
    assert not out.exists()


def test_not_utf8_and_missing_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    binary = tmp_path / 'b.csv'
    binary.write_bytes(b'frame,camera,u,v\n\xff\xfe\x00\x01\n')
    code, err = _cli(capsys, 'calibrate', '--static', str(binary), '--out', str(tmp_path / 'o'))
    assert code == 1 and _one_line(err).endswith(f'{binary}: not a UTF-8 text file')
    code, err = _cli(capsys, 'calibrate', '--static', str(tmp_path / 'no.csv'), '--out', 'x')
    assert code == 1 and 'no.csv: cannot read: No such file' in _one_line(err)


def test_spreadsheet_bom_is_accepted(sim_csv: Path, tmp_path: Path) -> None:
    from mocap_calib.io.csvfiles import read_observations

    text = (sim_csv / 'static.csv').read_text()
    bom = tmp_path / 'bom.csv'
    bom.write_text('\ufeff' + text, encoding='utf-8')
    assert len(read_observations(bom)) == len(read_observations(sim_csv / 'static.csv'))


def test_no_traceback_from_the_real_command(tmp_path: Path) -> None:
    bad = tmp_path / 's.csv'
    bad.write_text(HDR + '0,cam0,1,inf\n')
    r = subprocess.run(
        [sys.executable, '-m', 'mocap_calib.cli', 'calibrate', '--static', str(bad), '--out', 'o'],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=tmp_path,
    )
    assert r.returncode == 1 and r.stdout == ''
    assert r.stderr == f"mocap-calib calibrate: error: {bad}:2: v must be finite, got 'inf'\n"


# ------------------------------------------------------------------ calibration YAML


def _rig_yaml(sim: Any, tmp_path: Path, mutate: Any) -> Path:
    data = rig_to_mapping(sim.rig)
    mutate(data)
    path = tmp_path / 'calibration.yaml'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _cam(i: int, key: str, value: Any) -> Any:
    return lambda d: d['cameras'][i].__setitem__(key, value)


RIG_CASES = [
    ('not-a-mapping', lambda d: d.clear(), r"format must be 'mocap_calib/rig/1', got None"),
    ('wrong-format', lambda d: d.update(format='rig/0'), r"format must be 'mocap_calib/rig/1'"),
    ('units-metres', lambda d: d.update(units='metres'), r"units must be one of .*, got 'metres'"),
    ('units-number', lambda d: d.update(units=1000), r'units must be one of .*, got 1000'),
    ('cameras-not-list', lambda d: d.update(cameras={'a': 1}), r'cameras must be a non-empty'),
    ('missing-key', lambda d: d['cameras'][1].pop('rotation'), r"camera 'cam1': missing key"),
    ('width-text', _cam(0, 'image_width', 'wide'), r"camera 'cam0': image_width must be an int"),
    ('width-float', _cam(0, 'image_width', 1280.5), r'image_width must be an integer'),
    ('width-inf', _cam(0, 'image_height', float('inf')), r'image_height must be an integer'),
    ('width-zero', _cam(2, 'image_width', 0), r"camera 'cam2': image size must be positive"),
    ('k-short', _cam(0, 'camera_matrix', [1.0, 2.0]), r'camera_matrix: expected 9 numbers'),
    ('k-text', _cam(0, 'camera_matrix', ['a'] * 9), r'camera_matrix: expected 9 numbers'),
    ('k-nan', _cam(3, 'camera_matrix', [float('nan')] * 9), r"'cam3' K: contains NaN"),
    ('negative-f', _cam(0, 'camera_matrix', [-900, 0, 640, 0, 900, 512, 0, 0, 1]), r'focal'),
    ('dist-scalar', _cam(0, 'distortion_coefficients', 3), r'must be a list, got 3'),
    ('dist-model', _cam(0, 'distortion_model', 'fisheye'), r'must be plumb_bob'),
    ('rotation-shear', _cam(1, 'rotation', [1, 0.5, 0, 0, 1, 0, 0, 0, 1]), r'not orthonormal'),
    ('rotation-flip', _cam(1, 'rotation', [1, 0, 0, 0, 1, 0, 0, 0, -1]), r'not proper'),
    ('name-list', _cam(0, 'name', ['cam0']), r"camera #0: name must be a string, got \['cam0'\]"),
    ('name-duplicate', _cam(1, 'name', 'cam0'), r'camera names must be unique'),
    ('translation-inf', _cam(0, 'translation', [0, 0, float('inf')]), r'contains NaN or inf'),
]


@pytest.mark.parametrize(
    ('mutate', 'match'), [c[1:] for c in RIG_CASES], ids=[c[0] for c in RIG_CASES]
)
def test_bad_calibration_yaml(
    sim: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str], mutate: Any, match: str
) -> None:
    path = _rig_yaml(sim, tmp_path, mutate)
    with pytest.raises(ConfigError, match=match) as info:
        read_calibration(path)
    assert str(path) in str(info.value)
    obs = tmp_path / 'o.csv'
    obs.write_text(HDR + '0,cam0,1,1\n')
    code, err = _cli(
        capsys, 'match', '--rig', str(path), '--observations', str(obs), '--out', 'm.csv'
    )
    assert code == 1 and str(path) in _one_line(err)


def test_yaml_syntax_encoding_and_depth(tmp_path: Path) -> None:
    p = tmp_path / 'c.yaml'
    p.write_text('format: mocap_calib/rig/1\ncameras: [\n')
    with pytest.raises(InputError, match=r'c.yaml:\d+: not valid YAML'):
        read_calibration(p)
    p.write_bytes(b'format: \xff\n')
    with pytest.raises(InputError, match=r'c.yaml: not a UTF-8 text file'):
        read_calibration(p)
    p.write_text('[' * 5000 + ']' * 5000)
    with pytest.raises(InputError, match=r'c.yaml(:\d+)?: not valid YAML'):
        read_calibration(p)


# --------------------------------------------------------------- static object YAML

FRAME_CASES = [
    (
        'unknown-key',
        {'markers_mm': [[0, 0, 0]] * 7, 'colour': 'red'},
        r"unknown keys \['colour'\]",
    ),
    ('no-markers', {'name': 'f'}, r'missing key markers_mm'),
    ('markers-text', {'markers_mm': 'many'}, r'markers_mm must be a list of \[x, y, z\]'),
    ('too-few', {'markers_mm': [[0, 0, 0], [1, 0, 0]]}, r'needs >= 6 markers, got 2'),
    ('nan', {'markers_mm': [[0, 0, float('nan')]] * 7}, r'marker coordinates must be finite'),
    (
        'wand-negative',
        {'markers_mm': THREE_AXIS_FRAME.markers_w_mm.tolist(), 'wand_length_mm': -250},
        r'wand_length_mm must be > 0',
    ),
    (
        'wand-text',
        {'markers_mm': THREE_AXIS_FRAME.markers_w_mm.tolist(), 'wand_length_mm': 'long'},
        r"wand_length_mm must be a number, got 'long'",
    ),
    (
        'axes-range',
        {'markers_mm': THREE_AXIS_FRAME.markers_w_mm.tolist(), 'axes': {'x': [0, 99]}},
        r'axes must use every marker index',
    ),
]


@pytest.mark.parametrize(
    ('data', 'match'), [c[1:] for c in FRAME_CASES], ids=[c[0] for c in FRAME_CASES]
)
def test_bad_frame_yaml(tmp_path: Path, data: dict[str, Any], match: str) -> None:
    path = tmp_path / 'frame.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=match) as info:
        load_static_object(path)
    assert str(path) in str(info.value)  # the file is named, whichever check refused it


# ------------------------------------------------------------ configuration mappings

CONFIG_CASES = [
    ('gates-unknown', GateConfig, {'max_sd': 1.0}, r"gates: unknown keys \['max_sd'\]"),
    (
        'gates-text',
        GateConfig,
        {'max_wand_sd_mm': 'one'},
        r"'max_wand_sd_mm': expected a finite number, got 'one'",
    ),
    ('gates-negative', GateConfig, {'max_wand_max_mm': -1.0}, r'max_wand_max_mm must be a fin'),
    ('gates-nan', GateConfig, {'max_wand_bias_mm': float('nan')}, r'max_wand_bias_mm must be'),
    ('gates-inf', GateConfig, {'max_static_reprojection_px': float('inf')}, r'finite number'),
    ('gates-bool', GateConfig, {'min_samples_per_camera': True}, r'expected an integer, got True'),
    ('gates-count-text', GateConfig, {'min_samples_per_camera': 'x'}, r'expected an integer'),
    ('gates-coverage', GateConfig, {'min_coverage': 1.5}, r'min_coverage must be in \[0, 1\]'),
    (
        'gates-cells',
        GateConfig,
        {'coverage_cells': 8},
        r"'coverage_cells': expected a list of 2 integers, got 8",
    ),
    ('gates-cells-0', GateConfig, {'coverage_cells': [8, 0]}, r'coverage_cells must be two'),
    ('matcher-unknown', MatcherConfig, {'gate': 1.0}, r"unknown matcher parameter 'gate'"),
    ('matcher-text', MatcherConfig, {'epipolar_gate_px': 'x'}, r'expected a finite number'),
    ('matcher-range', MatcherConfig, {'epipolar_gate_px': -1.0}, r'must be > 0.0, got -1.0'),
    ('matcher-int', MatcherConfig, {'expected_markers': 2.5}, r'expected an integer, got 2.5'),
]


@pytest.mark.parametrize(
    ('cls', 'data', 'match'), [c[1:] for c in CONFIG_CASES], ids=[c[0] for c in CONFIG_CASES]
)
def test_bad_config_mapping(cls: Any, data: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        cls.from_mapping(data)


@pytest.mark.parametrize(
    ('kw', 'match'),
    [
        ({'static_frames': 0}, r'static_frames must be in \[1, 100000\], got 0'),
        ({'wand_frames_target': 5}, r'wand_frames_target must be in \[20, 1000000\], got 5'),
        ({'wand_frame_stride': 0}, r'wand_frame_stride must be in \[1, 10000\], got 0'),
    ],
    ids=['static-frames-0', 'wand-target-5', 'wand-stride-0'],
)
def test_bad_session_config(kw: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SessionConfig(**kw)


# ----------------------------------------------------------------------- session file


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        ('hello\n', r':1: not a mocap_calib session file'),
        ('# mocap_calib/session/1 {"mode": \n', r':1: corrupt session header'),
        ('# mocap_calib/session/1 [1, 2]\n', r':1: corrupt session header: not a JSON object'),
        ('# mocap_calib/session/1 {}\nS 0 x 1.0 2.0\nW 1\n', r':2: corrupt session record'),
        ('# mocap_calib/session/1 {}\nW 3 nan 1010 1 2\nS 0 0\n', r':2: corrupt session record'),
        ('# mocap_calib/session/1 {}\nQ 1\nS 0 0\n', r':2: corrupt session record: unknown'),
        ('# mocap_calib/session/1 {}\nS 0 -4 1 2\nS 0 0\n', r':2: .*frame index -4 out of'),
    ],
    ids=['magic', 'header-json', 'header-list', 'static-frame', 'wand-bits', 'record', 'frame'],
)
def test_bad_session_file(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / 'session.log'
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        read_session_log(path, 2)


# ------------------------------------------------------------------------------- bags


def _cut(tmp_path: Path) -> Path:
    path = tmp_path / 'cut'
    shutil.copytree(BAG, path)
    mcap = path / 'paper4_session_0.mcap'
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 3])
    return path


def _zero(tmp_path: Path) -> Path:
    path = tmp_path / 'zero'
    shutil.copytree(BAG, path)
    (path / 'paper4_session_0.mcap').write_bytes(b'')
    return path


def _meta(tmp_path: Path) -> Path:
    path = tmp_path / 'meta'
    shutil.copytree(BAG, path)
    (path / 'metadata.yaml').write_text('rosbag2_bagfile_information: [\n')
    return path


def _empty(tmp_path: Path) -> Path:
    from mocap_calib.io.bags.writer import BagWriter

    with BagWriter(tmp_path / 'empty') as bag:
        bag.add_topic('/mocap/cam0/markers', 'mocap_calib_msgs/msg/MarkerObservations')
    return tmp_path / 'empty'


def _wrong_type(tmp_path: Path) -> Path:
    from mocap_calib.io.bags.writer import BagWriter
    from mocap_calib.io.typestore import make_typestore

    store = make_typestore()
    with BagWriter(tmp_path / 'wrong') as bag:
        bag.add_topic('/mocap/cam0/markers', 'std_msgs/msg/String')
        bag.write_message('/mocap/cam0/markers', 1, store.types['std_msgs/msg/String'](data='x'))
    return tmp_path / 'wrong'


def _not_a_bag(tmp_path: Path) -> Path:
    (tmp_path / 'nothing').mkdir()
    return tmp_path / 'nothing'


BAG_CASES = [
    pytest.param(_cut, r'paper4_session_0\.mcap: cannot read the bag.*truncated', id='truncated'),
    pytest.param(_zero, r'paper4_session_0\.mcap: empty file \(0 bytes\)', id='zero-bytes'),
    pytest.param(_meta, r'metadata\.yaml(:\d+)?: not valid YAML', id='metadata-garbage'),
    pytest.param(_empty, r'empty: empty bag, no messages', id='empty'),
    pytest.param(
        _wrong_type,
        r'/mocap/cam0/markers: a std_msgs/msg/String message is not a M',
        id='wrong-type',
    ),
    pytest.param(_not_a_bag, r'nothing: not a rosbag2 bag directory', id='not-a-bag'),
]


@pytest.mark.parametrize(('make', 'match'), BAG_CASES)
def test_bad_bag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Any, match: str
) -> None:
    path = make(tmp_path)
    out = tmp_path / 'out'
    code, err = _cli(capsys, 'demo', '--bag', str(path), '--out', str(out))
    line = _one_line(err)
    assert code == 1
    assert re.search(match, line), line
    assert str(path) in line and not out.exists()
