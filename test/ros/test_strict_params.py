"""Strict parameters (issue 16): no parameter accepted and ignored.

A parameters-file key no node declares is refused by the node and by ``mocap-calib live``
before anything starts, naming the key and the nearest valid one; a runtime
``set_parameters`` is applied (the log says from when) or refused with a reason. The node
parameter table (``ros/node_parameters.py``) is what each node declares.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.ros.live import check_params_file
from mocap_calib.ros.node_parameters import NODE_PARAMETERS

ROOT = Path(__file__).resolve().parents[2]

# -- parameters files, checked by live before it starts anything ----------------------


@pytest.mark.parametrize(
    'section, body, where, near',
    [
        ('calibrator', 'wand_frames_targt: 100', 'line 3', 'wand_frames_target'),
        ('calibrator', 'gates:\n      min_coverag: 0.5', 'line 4', 'gates.min_coverage'),
        ('calibrator', 'methd: lm', 'line 3', 'method'),
        ('/**', 'sync:\n      tolerance_nss: 3', 'line 4', 'sync.tolerance_ns'),
        ('matcher', 'epipolar_gate: 3.0', 'line 3', 'epipolar_gate_px'),
        ('detector', 'treshold_dn: 40', 'line 3', 'threshold_dn'),
        ('/calibrator', 'refine:\n      ridg: 1.0', 'line 4', 'refine.ridge'),
        ('/**/visualizer', 'frustum_depth: 1.0', 'line 3', 'frustum_depth_mm'),
    ],
)
def test_params_file_typo_is_refused_with_its_line_and_the_nearest_name(
    tmp_path: Path, section: str, body: str, where: str, near: str
) -> None:
    path = tmp_path / 'params.yaml'
    path.write_text(f'{section}:\n  ros__parameters:\n    {body}\n')
    with pytest.raises(ConfigError, match=rf"{where}: .*did you mean '{near}'"):
        check_params_file(path)


def test_params_file_key_of_another_node_in_a_node_section_is_refused(tmp_path: Path) -> None:
    path = tmp_path / 'params.yaml'
    path.write_text('calibrator:\n  ros__parameters:\n    epipolar_gate_px: 3.0\n')
    with pytest.raises(ConfigError, match='it is a parameter of matcher'):
        check_params_file(path)
    path.write_text('/**:\n  ros__parameters:\n    epipolar_gate_px: 3.0\n')
    assert check_params_file(path) == {'/**': {'epipolar_gate_px': 3.0}}  # feeds the matcher


@pytest.mark.parametrize('name', ['paper4.yaml', 'ring8.yaml', 'matcher.yaml', 'detector.yaml'])
def test_shipped_parameter_files_pass(name: str) -> None:
    assert check_params_file(ROOT / 'config' / name)


def test_live_refuses_a_typo_before_starting_anything(tmp_path: Path) -> None:
    from mocap_calib.ros.live import LiveConfig, plan

    path = tmp_path / 'params.yaml'
    path.write_text('calibrator:\n  ros__parameters:\n    wand_frames_targt: 100\n')
    with pytest.raises(ConfigError, match="line 3: .*did you mean 'wand_frames_target'"):
        plan(LiveConfig(params_files=(path,)))


# -- the nodes ------------------------------------------------------------------------


def _node(name: str, context: Any, tmp_path: Path, overrides: dict[str, Any] | None = None):
    pytest.importorskip('mocap_calib_msgs.msg')
    from rclpy.parameter import Parameter

    from mocap_calib.ros.calibrator_node import CalibratorNode
    from mocap_calib.ros.detector_node import DetectorNode
    from mocap_calib.ros.matcher_node import MatcherNode
    from mocap_calib.ros.visualizer_node import VisualizerNode

    classes = {'calibrator': CalibratorNode, 'matcher': MatcherNode, 'detector': DetectorNode,
               'visualizer': VisualizerNode}  # fmt: skip
    values = dict(overrides or {})
    if name == 'calibrator':
        values.setdefault('output_dir', str(tmp_path / 'out'))
    params = [Parameter(k, value=v) for k, v in values.items()]
    return classes[name](context=context, parameter_overrides=params)


@pytest.mark.parametrize('name', sorted(NODE_PARAMETERS))
def test_node_parameter_table_is_what_each_node_declares(
    name: str, ros_context: Any, tmp_path: Path
) -> None:
    from mocap_calib.ros.params import parameter_names

    node = _node(name, ros_context, tmp_path)
    try:
        declared = parameter_names(node)
        assert sorted(declared - NODE_PARAMETERS[name]) == []  # missing from the table
        assert sorted(NODE_PARAMETERS[name] - declared) == []  # no longer declared
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    'name, key, near',
    [
        ('calibrator', 'methd', 'method'),
        ('calibrator', 'wand_frames_targt', 'wand_frames_target'),
        ('calibrator', 'gates.min_coverag', 'gates.min_coverage'),
        ('calibrator', 'rematch.max_pases', 'rematch.max_passes'),
        ('matcher', 'sync.tolerance', 'sync.tolerance_ns'),
        ('detector', 'treshold_dn', 'threshold_dn'),
        ('visualizer', 'frustum_depth', 'frustum_depth_mm'),
    ],
)
def test_node_refuses_an_unknown_override(
    name: str, key: str, near: str, ros_context: Any, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError, match=rf"'{key}' of /{name}: no such .*'{near}'"):
        _node(name, ros_context, tmp_path, {key: 1})


def test_node_takes_a_key_of_another_node(ros_context: Any, tmp_path: Path) -> None:
    """A ``/**`` section feeds every node every key: the calibrator's are no typo for the
    matcher."""
    node = _node('matcher', ros_context, tmp_path, {'output_dir': 'x', 'gates.min_coverage': 0.4})
    node.destroy_node()


@pytest.mark.parametrize('name', sorted(NODE_PARAMETERS))
def test_runtime_change_is_applied_or_refused_never_ignored(
    name: str, ros_context: Any, tmp_path: Path
) -> None:
    """Every declared parameter, set at runtime to its own value: either accepted because
    a ConfigParameters applies it (and logs from when) or refused with a reason."""
    from rclpy.exceptions import ParameterNotDeclaredException
    from rclpy.parameter import Parameter

    from mocap_calib.ros.params import applied_at_runtime

    node = _node(name, ros_context, tmp_path)
    try:
        applied = applied_at_runtime(node)
        outcomes = {True: 0, False: 0}
        for pname in sorted(NODE_PARAMETERS[name]):
            value = node.get_parameter_or(pname, Parameter(pname, value=['x']))  # unset: a list
            (res,) = node.set_parameters([Parameter(pname, value.type_, value.value)])
            outcomes[res.successful] += 1
            if res.successful:
                assert pname in applied, (name, pname)
            else:
                assert res.reason, (name, pname)
        assert outcomes[False] > 0  # each node has start-up parameters
        with pytest.raises(ParameterNotDeclaredException):
            node.set_parameters([Parameter('no_such_parameter', value=1)])
    finally:
        node.destroy_node()


def test_calibrator_runtime_changes_named_in_the_issue(ros_context: Any, tmp_path: Path) -> None:
    """Issue 16, item 5: each was reported successful, echoed, and never applied. Now an
    accepted one is in the next session's config; a refused one keeps its value."""
    from rclpy.parameter import Parameter

    node = _node('calibrator', ros_context, tmp_path)
    try:
        for pname, value, ok in [
            ('wand_frames_target', 200, True),
            ('method', 'bogus', False),
            ('gates.min_coverage', 0.3, True),
            ('wand_length_mm', 300.0, True),
            ('frame_file', '/etc/passwd', False),
            ('resume', True, False),
        ]:
            before = node.get_parameter(pname).value
            (res,) = node.set_parameters([Parameter(pname, value=value)])
            assert res.successful == ok, (pname, res.reason)
            if not ok:
                assert res.reason and node.get_parameter(pname).value == before
        config = node.session.config  # idle: applied at once
        assert config.wand_frames_target == 200
        assert config.pipeline.gates.min_coverage == 0.3
        assert config.pipeline.wand_length_mm == 300.0
    finally:
        node.destroy_node()


def test_node_main_exits_1_with_one_line_on_an_unknown_parameter(tmp_path: Path) -> None:
    pytest.importorskip('mocap_calib_msgs.msg')
    code = 'from mocap_calib.ros.matcher_node import main; main()'
    run = subprocess.run(
        [sys.executable, '-c', code, '--ros-args', '-p', 'epipolar_gate:=3.0'],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 1, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, run.stderr
    assert "matcher_node: error: parameter 'epipolar_gate' of /matcher" in lines[0]
    assert "did you mean 'epipolar_gate_px'" in lines[0]
