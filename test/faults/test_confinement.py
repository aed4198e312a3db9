"""Confinement: names from parameters and files cannot escape the output directory, YAML is
loaded safely, and nothing read from a file, bag or message is ever evaluated.

Output names today: ``output_dir`` and ``session_file`` (calibrator parameters), the
camera names (parameter ``cameras``, CSV ``camera`` column, calibration files) that become
``<camera>.yaml`` files and topic names, and the fixed ``calibration.yaml``,
``candidate/``, ``session.log`` and ``*.prev`` names. Service requests carry no names.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mocap_calib.core.errors import BagError, ConfigError, InputError
from mocap_calib.io.yamlfiles import load_static_object, read_calibration, write_calibration

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / 'mocap_calib'


def _node(ctx: Any, out: Path, **params: Any) -> Any:
    from rclpy.parameter import Parameter

    from mocap_calib.ros.calibrator_node import CalibratorNode

    values = {'output_dir': str(out), **params}
    return CalibratorNode(
        context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]
    )


@pytest.mark.parametrize(
    'name',
    ['../../etc/x', '/etc/x', 'sub/../../x', '.', 'link/s.log'],
    ids=['dotdot', 'absolute-elsewhere', 'dotdot-inside-path', 'the-dir-itself', 'symlink-out'],
)
def test_session_file_cannot_escape_output_dir(
    ros_context: Any, tmp_path: Path, name: str
) -> None:
    pytest.importorskip('rclpy')
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'link').symlink_to(tmp_path)  # a directory link that leads out
    with pytest.raises(ConfigError, match=r'parameter session_file: .* outside output_dir'):
        _node(ros_context, out, session_file=name)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']


@pytest.mark.parametrize('name', ['my.log', 'logs/today.log', '{out}/abs.log'])
def test_session_file_inside_output_dir(ros_context: Any, tmp_path: Path, name: str) -> None:
    pytest.importorskip('rclpy')
    node = _node(ros_context, tmp_path, session_file=name.format(out=tmp_path))
    try:
        assert node.log_path.is_relative_to(tmp_path.resolve())
    finally:
        node.destroy_node()


def test_camera_names_must_be_plain(ros_context: Any, tmp_path: Path) -> None:
    pytest.importorskip('rclpy')
    with pytest.raises(ConfigError, match=r"parameter cameras: .* \(refused: \['\.\./x'\]\)"):
        _node(ros_context, tmp_path, cameras=['cam0', '../x'])
    with pytest.raises(ConfigError, match=r'parameter cameras: .*repeats or empty'):
        _node(ros_context, tmp_path, cameras=['cam0', 'cam0'])


@pytest.mark.parametrize('name', ['../evil', 'a/b', '..', 'x\\y', ' cam0'])
def test_calibration_files_refuse_path_like_camera_names(
    sim: Any, tmp_path: Path, name: str
) -> None:
    from mocap_calib.core.geometry.camera import Rig

    cams = list(sim.rig.cameras)
    cams[1] = cams[1].replace(name=name)
    out = tmp_path / 'out'
    with pytest.raises(ConfigError, match=r'not usable as a file name'):
        write_calibration(out, Rig(tuple(cams)))
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    'args, match',
    [
        (['-p', 'session_file:=../../etc/x'], r"parameter session_file: '\.\./\.\./etc/x'"),
        (['-p', 'static_frames:=abc'], r"parameter 'static_frames' to 'abc' of type 'STRING'"),
        (['-p', 'gates.min_coverage:=2.0'], r'gates\.min_coverage out of range'),
        (['-p', 'cameras:=[cam0,../x]'], r'parameter cameras:'),
    ],
    ids=['escape', 'wrong-type', 'out-of-range', 'camera-name'],
)
def test_node_refuses_bad_parameters_in_one_line(
    tmp_path: Path, args: list[str], match: str
) -> None:
    import re

    exe = shutil.which('calibrator_node')
    if exe is None:
        pytest.skip('calibrator_node is not installed')
    r = subprocess.run(
        [exe, '--ros-args', '-p', f'output_dir:={tmp_path / "out"}', *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('calibrator_node: error: '), r.stderr
    assert re.search(match, lines[0]), lines[0]


# -------------------------------------------------------------------- safe loading

EVIL = "!!python/object/apply:os.system ['touch {flag}']"


def test_yaml_python_tags_are_refused(tmp_path: Path) -> None:
    flag = tmp_path / 'pwned'
    cal = tmp_path / 'calibration.yaml'
    cal.write_text(f'format: {EVIL.format(flag=flag)}\n')
    with pytest.raises(InputError, match=r'calibration\.yaml:1: not valid YAML'):
        read_calibration(cal)
    frame = tmp_path / 'frame.yaml'
    frame.write_text(f'markers_mm: {EVIL.format(flag=flag)}\n')
    with pytest.raises(InputError, match=r'frame\.yaml:1: not valid YAML'):
        load_static_object(frame)
    bag = tmp_path / 'bag'
    shutil.copytree(ROOT / 'bags' / 'paper4_session', bag)
    meta = bag / 'metadata.yaml'
    meta.write_text(
        meta.read_text().replace(
            'storage_identifier: mcap', f'storage_identifier: {EVIL.format(flag=flag)}'
        )
    )
    from mocap_calib.io.bags.reader import bag_info

    with pytest.raises(BagError, match=r'metadata\.yaml:\d+: not valid YAML'):
        bag_info(bag)
    assert not flag.exists()


def test_take_records_of_a_bag_are_loaded_safely(tmp_path: Path) -> None:
    from mocap_calib.io.bags.session import TakeRecord

    flag = tmp_path / 'pwned'
    with pytest.raises(BagError, match=r'b: malformed take record'):
        TakeRecord.from_yaml(f'name: {EVIL.format(flag=flag)}\n', source='b')
    assert not flag.exists()


_UNSAFE_CALLS = {'eval', 'exec', 'compile', '__import__'}
_UNSAFE_MODULES = {'pickle', 'marshal', 'shelve', 'dill', 'cloudpickle'}
_UNSAFE_YAML = {'load', 'unsafe_load', 'full_load', 'load_all', 'Loader', 'UnsafeLoader',
                'FullLoader'}  # fmt: skip


def test_nothing_read_is_evaluated() -> None:
    """No eval/exec/pickle and no unsafe YAML loader anywhere in the package."""
    found = []
    for path in sorted(PACKAGE.rglob('*.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
        for node in ast.walk(tree):
            where = f'{path.relative_to(ROOT)}:{getattr(node, "lineno", 0)}'
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                if node.func.id in _UNSAFE_CALLS:
                    found.append(f'{where}: {node.func.id}()')
            if isinstance(node, ast.Import | ast.ImportFrom):
                mods = (
                    [a.name for a in node.names]
                    if isinstance(node, ast.Import)
                    else [node.module or '']
                )
                found += [f'{where}: import {m}' for m in mods
                          if m.split('.')[0] in _UNSAFE_MODULES]  # fmt: skip
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id == 'yaml'
                and node.attr in _UNSAFE_YAML
            ):
                found.append(f'{where}: yaml.{node.attr}')
            if isinstance(node, ast.Call) and any(
                k.arg == 'allow_pickle'
                and not (isinstance(k.value, ast.Constant) and k.value.value is False)
                for k in node.keywords
            ):
                found.append(f'{where}: allow_pickle not False')
    assert found == []


def test_npz_and_numbers_from_files_are_data() -> None:
    """CSV numbers go through float()/int(), never eval: an expression is refused."""
    from mocap_calib.io.csvfiles import _float

    with pytest.raises(Exception, match=r'u must be a number'):
        _float('__import__("os").getcwd()', 'u', 'x.csv:2')
    assert np.isfinite(_float('1e3', 'u', 'x.csv:2'))
