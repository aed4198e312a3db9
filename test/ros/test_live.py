"""``mocap-calib live``: the plan, the supervisor's stopping rules, the example parameter
files, the launch file, and one end-to-end run over real DDS in separate processes
(live + replay, trigger and status from other processes, clean shutdown).

Nothing sleeps a fixed time: every wait is a condition with a timeout.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from mocap_calib.core.errors import ConfigError
from mocap_calib.ros.live import (
    RECORDING_PARAMS,
    LiveConfig,
    ProcessSpec,
    Supervisor,
    check_params_file,
    overrides,
    plan,
    write_overrides,
)

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable


def _unmarked(fn: Any) -> Any:
    return fn


try:  # registered in setup.cfg ([tool:pytest] markers); unmarked until it is
    MULTIPROCESS: Any = pytest.mark.multiprocess
except pytest.fail.Exception:
    MULTIPROCESS = _unmarked


# -- plan ------------------------------------------------------------------------------


def test_plan_starts_the_nodes_with_every_params_file(tmp_path: Path) -> None:
    config = LiveConfig(params_files=(ROOT / 'config/paper4.yaml', ROOT / 'config/ring8.yaml'),
                        cameras=('a', 'b'))  # fmt: skip
    ov = tmp_path / 'ov.yaml'
    specs = plan(config, ov)
    assert [s.name for s in specs] == ['calibrator', 'matcher', 'visualizer']
    for s in specs:
        assert s.argv[:4] == (PY, '-m', 'mocap_calib.ros.live', 'node')
        args = list(s.argv)
        assert args[args.index('--ros-args') + 1:] == [
            '--params-file', str(ROOT / 'config/paper4.yaml'),
            '--params-file', str(ROOT / 'config/ring8.yaml'),
            '--params-file', str(ov)]  # fmt: skip
        assert not s.may_finish
    # --cameras goes in the last file (a -p override loses to any params file in rcl)
    write_overrides(ov, config)
    assert check_params_file(ov) == {'/**': {'cameras': ['a', 'b']}}
    assert plan(LiveConfig(params_files=(ROOT / 'config/paper4.yaml',)))[0].argv[-2:] == (
        '--params-file',
        str(ROOT / 'config/paper4.yaml'),
    )  # nothing to set: no extra file
    with pytest.raises(ValueError, match='give overrides_file'):
        plan(config)


def test_plan_replays_markers_or_images_with_the_detector(tmp_path: Path) -> None:
    ov = tmp_path / 'ov.yaml'
    specs = plan(LiveConfig(replay_bag=ROOT / 'bags/paper4_session', replay_rate=2.0), ov)
    assert [s.name for s in specs] == ['calibrator', 'matcher', 'visualizer', 'replay']
    replay = specs[-1]
    assert replay.may_finish and '--start' in replay.argv and 'trigger' in replay.argv
    assert '/mocap/cam0/markers' in replay.argv and '/mocap/session/takes' in replay.argv
    image_config = LiveConfig(replay_bag=ROOT / 'bags/paper4_images', visualizer=False,
                              replay_start='now')  # fmt: skip
    images = plan(image_config, ov)
    assert [s.name for s in images] == ['calibrator', 'matcher', 'detector', 'replay']
    for spec in images[:3]:  # a replayed recording: nothing of it may be lost
        assert spec.argv[-2:] == ('--params-file', str(ov))
    write_overrides(ov, image_config)
    assert check_params_file(ov) == {name: dict(p) for name, p in RECORDING_PARAMS.items()}
    assert RECORDING_PARAMS['matcher']['sync']['max_pending'] == 1200
    assert RECORDING_PARAMS['detector']['image_reliable'] is True
    rate = images[-1].argv[images[-1].argv.index('--rate') + 1]
    assert rate == '0.0'  # the detector is fed: as fast as it acknowledges
    markers = plan(LiveConfig(replay_bag=ROOT / 'bags/paper4_session'), ov)[-1].argv
    assert markers[markers.index('--rate') + 1] == '1.0'  # recorded timing
    argv = images[-1].argv
    assert '/mocap/cam0/image_raw' in argv and '/mocap/cam0/markers' not in argv
    assert '/mocap/cam3/camera_info' in argv  # the driver's, with its images
    assert argv[argv.index('--wait-topic') + 1] == '/mocap/*/image_raw'


def test_a_recording_replayed_on_another_host_gets_the_recording_params(
    tmp_path: Path,
) -> None:
    """``live --recording``: no replay here, but the nodes wait for late cameras as with
    one (a replay on the camera host, across a link that may go down)."""
    ov = tmp_path / 'ov.yaml'
    config = LiveConfig(recording=True, visualizer=False)
    specs = plan(config, ov)
    assert [s.name for s in specs] == ['calibrator', 'matcher']
    assert all(s.argv[-2:] == ('--params-file', str(ov)) for s in specs)
    write_overrides(ov, config)
    assert check_params_file(ov) == {name: dict(p) for name, p in RECORDING_PARAMS.items()}
    assert overrides(LiveConfig()) == {}  # live cameras: the files' sync parameters


def test_live_unit_reaches_the_calibrator_and_the_visualizer(tmp_path: Path) -> None:
    """``live --unit cm``: the calibrator's gates.unit and the visualizer's unit, in the
    overrides file every node gets last (so it wins over the --params files), merged with
    the recording parameters; a unit it does not know is refused before anything starts."""
    from mocap_calib.cli.app import build_parser

    args = build_parser().parse_args(['live', '--unit', 'cm', '--recording'])
    config = LiveConfig(unit=args.unit, recording=args.recording)
    ov = tmp_path / 'ov.yaml'
    specs = plan(config, ov)
    assert all(s.argv[-2:] == ('--params-file', str(ov)) for s in specs)
    write_overrides(ov, config)
    doc = check_params_file(ov)
    assert doc['calibrator'] == {'gates': {'unit': 'cm'}}
    assert doc['visualizer'] == {'unit': 'cm'}
    assert doc['matcher'] == dict(RECORDING_PARAMS['matcher'])
    assert 'unit' not in str(overrides(LiveConfig()))
    with pytest.raises(ConfigError, match=r"unit: 'km' is not one of \['mm', 'cm', 'm', 'in'\]"):
        LiveConfig(unit='km')
    with pytest.raises(SystemExit):
        build_parser().parse_args(['live', '--unit', 'km'])


def test_live_without_unit_gives_the_files_gates_unit_to_the_visualizer(tmp_path: Path) -> None:
    """A parameters file that sets the calibrator's gates.unit (m) and not the visualizer's
    unit: without ``--unit`` the visualizer drew the rig, which is in m, as mm (1000x too
    small, the wand always out of tolerance). It now gets the calibrator's unit; a unit the
    files give the visualizer themselves, or ``--unit``, wins; the last file wins."""
    m = tmp_path / 'm.yaml'
    m.write_text('calibrator:\n  ros__parameters:\n    gates:\n      unit: m\n')
    cm = tmp_path / 'cm.yaml'
    cm.write_text('/**:\n  ros__parameters:\n    gates.unit: cm\n')
    own = tmp_path / 'own.yaml'
    own.write_text('visualizer:\n  ros__parameters:\n    unit: in\n')
    assert overrides(LiveConfig(params_files=(m,))) == {
        'visualizer': {'ros__parameters': {'unit': 'm'}}
    }
    ov = tmp_path / 'ov.yaml'
    specs = plan(LiveConfig(params_files=(m,)), ov)
    assert all(s.argv[-2:] == ('--params-file', str(ov)) for s in specs)
    assert overrides(LiveConfig(params_files=(m, cm))) == {
        'visualizer': {'ros__parameters': {'unit': 'cm'}}
    }  # the last file wins, written flat or nested
    assert overrides(LiveConfig(params_files=(m, own))) == {}  # its own unit stands
    assert overrides(LiveConfig(params_files=(m,), unit='in'))['visualizer'] == {
        'ros__parameters': {'unit': 'in'}
    }


def test_plan_refuses_what_would_fail_later(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='parameters file .*missing.yaml does not exist'):
        plan(LiveConfig(params_files=(tmp_path / 'missing.yaml',)))
    typo = tmp_path / 'typo.yaml'
    typo.write_text('calibrater:\n  ros__parameters: {wand_frames_target: 300}\n')
    with pytest.raises(ConfigError, match="section 'calibrater' matches none of the nodes"):
        plan(LiveConfig(params_files=(typo,)))
    bare = tmp_path / 'bare.yaml'
    bare.write_text('calibrator: {wand_frames_target: 300}\n')
    with pytest.raises(ConfigError, match="section 'calibrator' has no ros__parameters"):
        check_params_file(bare)
    alias = tmp_path / 'alias.yaml'  # rcl: "Will not support aliasing", from every node
    alias.write_text('calibrator:\n  ros__parameters:\n    sync: &s {timeout_ns: 9}\n'
                     'matcher:\n  ros__parameters:\n    sync: *s\n')  # fmt: skip
    with pytest.raises(ConfigError, match=r'alias.yaml, line 6: YAML alias \*s: the ROS'):
        check_params_file(alias)
    with pytest.raises(ConfigError, match=r'no /mocap/\*/image_raw topics for the detector'):
        plan(LiveConfig(replay_bag=ROOT / 'bags/paper4_session', detector=True), tmp_path / 'o')
    with pytest.raises(ConfigError, match='cameras must be unique'):
        LiveConfig(cameras=('a', 'a'))


@MULTIPROCESS
def test_a_replayed_matcher_gets_the_recording_sync_over_the_params_file(
    tmp_path: Path, ros_context: Any, call_service: Any
) -> None:
    """The node as `live` starts it for a replay: config/paper4.yaml sets the live 50 ms
    timeout and the overrides file must win (a -p override did not)."""
    pytest.importorskip('mocap_calib_msgs.msg')
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    config = LiveConfig(
        params_files=(ROOT / 'config/paper4.yaml',),
        replay_bag=ROOT / 'bags/paper4_session',
        cameras=('cam0', 'cam1'),
    )
    ov = tmp_path / 'ov.yaml'
    write_overrides(ov, config)
    (spec,) = [s for s in plan(config, ov) if s.name == 'matcher']
    proc = subprocess.Popen(spec.argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    node = rclpy.create_node('param_probe', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        request = GetParameters.Request(names=['sync.timeout_ns', 'sync.max_pending', 'cameras'])
        answer = call_service(node, executor, GetParameters, '/matcher/get_parameters', request,
                              30.0, idempotent=True)  # fmt: skip
        timeout, pending, cameras = answer.response.values
        assert timeout.integer_value == RECORDING_PARAMS['matcher']['sync']['timeout_ns']
        assert pending.integer_value == RECORDING_PARAMS['matcher']['sync']['max_pending']
        assert list(cameras.string_array_value) == ['cam0', 'cam1']
    finally:
        executor.shutdown()
        node.destroy_node()
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.parametrize('name', ['paper4.yaml', 'ring8.yaml'])
def test_example_params_declare_only_known_parameters(
    name: str, ros_context: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A key the node does not declare would be ignored silently: every key must exist."""
    pytest.importorskip('mocap_calib_msgs.msg')
    monkeypatch.chdir(tmp_path)  # the calibrator opens output_dir (relative) where it runs
    from mocap_calib.ros.calibrator_node import CalibratorNode
    from mocap_calib.ros.detector_node import DetectorNode
    from mocap_calib.ros.matcher_node import MatcherNode
    from mocap_calib.ros.visualizer_node import VisualizerNode

    path = ROOT / 'config' / name
    sections = check_params_file(path)

    def keys(d: dict[str, Any], prefix: str = '') -> list[str]:
        out: list[str] = []
        for k, v in d.items():
            out += keys(v, f'{prefix}{k}.') if isinstance(v, dict) else [prefix + k]
        return out

    classes = {'calibrator': CalibratorNode, 'matcher': MatcherNode, 'detector': DetectorNode,
               'visualizer': VisualizerNode}  # fmt: skip
    for node_name, cls in classes.items():
        node = cls(context=ros_context, cli_args=['--ros-args', '--params-file', str(path)])
        try:
            for key in keys(sections['/**']) + keys(sections.get(node_name, {})):
                assert node.has_parameter(key), f'{name}: {node_name} has no parameter {key!r}'
            file_cams = sections['/**']['cameras']
            assert list(node.get_parameter('cameras').value) == file_cams
        finally:
            node.destroy_node()


def test_launch_file_compiles_and_explains_itself_without_launch() -> None:
    path = ROOT / 'launch' / 'calibration.launch.py'
    code = compile(path.read_text(encoding='utf-8'), str(path), 'exec')
    namespace: dict[str, Any] = {'__name__': 'calibration_launch'}
    exec(code, namespace)  # imports guarded: works with or without launch installed
    try:  # (the repository's launch/ folder alone is a namespace package named launch)
        from launch_ros.actions import Node  # noqa: F401
    except ImportError:
        with pytest.raises(RuntimeError, match='mocap-calib live'):
            namespace['generate_launch_description']()
    else:  # a full Jazzy install
        description = namespace['generate_launch_description']()
        assert type(description).__name__ == 'LaunchDescription'


def _fake_launch_modules() -> dict[str, Any]:
    """Just enough of launch / launch_ros to run the launch file without them: every action
    records its arguments; LaunchConfiguration reads the context's values."""
    import types

    def action(kind: str) -> type:
        def init(self: Any, *args: Any, **kwargs: Any) -> None:
            self.args, self.kwargs = args, kwargs

        return type(kind, (), {'__init__': init})

    class LaunchConfiguration:
        def __init__(self, name: str) -> None:
            self.name = name

        def perform(self, context: Any) -> str:
            return str(context.launch_configurations[self.name])

    contents = {
        'launch': {'LaunchDescription': action('LaunchDescription')},
        'launch.actions': {'DeclareLaunchArgument': action('DeclareLaunchArgument'),
                           'OpaqueFunction': action('OpaqueFunction')},
        'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration,
                                 'PathJoinSubstitution': action('PathJoinSubstitution')},
        'launch_ros': {},
        'launch_ros.actions': {'Node': action('Node')},
        'launch_ros.substitutions': {'FindPackageShare': action('FindPackageShare')},
    }  # fmt: skip
    modules = {}
    for name, attrs in contents.items():
        modules[name] = types.ModuleType(name)
        for attr, value in attrs.items():
            setattr(modules[name], attr, value)
    return modules


def test_launch_file_declares_its_arguments_and_starts_the_live_set(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """What ``ros2 launch mocap_calib calibration.launch.py`` starts, for each argument, is
    what ``mocap-calib live`` starts: the same executables (console scripts of setup.py),
    node names that the sections of config/paper4.yaml address, the same parameters."""
    import types

    for name, module in _fake_launch_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    path = ROOT / 'launch' / 'calibration.launch.py'
    namespace: dict[str, Any] = {'__name__': 'calibration_launch'}
    exec(compile(path.read_text(encoding='utf-8'), str(path), 'exec'), namespace)
    description = namespace['generate_launch_description']()
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs for e in entities
                if type(e).__name__ == 'DeclareLaunchArgument'}  # fmt: skip
    assert sorted(declared) == ['cameras', 'params_file', 'use_detector', 'use_visualizer']
    default = declared['params_file']['default_value']
    assert default.args[0][1:] == ['config', 'paper4.yaml']
    assert default.args[0][0].args == ('mocap_calib',)
    (opaque,) = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    nodes_of = opaque.kwargs['function']

    def launched(**values: str) -> list[dict[str, Any]]:
        config = {'params_file': '/p/paper4.yaml', 'cameras': '', 'use_detector': 'false',
                  'use_visualizer': 'true', **values}  # fmt: skip
        return [n.kwargs for n in nodes_of(types.SimpleNamespace(launch_configurations=config))]

    setup_py = (ROOT / 'setup.py').read_text(encoding='utf-8')
    sections = check_params_file(ROOT / 'config' / 'paper4.yaml')
    default_set = launched()
    assert [n['name'] for n in default_set] == [s.name for s in plan(LiveConfig())]
    for n in default_set:
        assert n['package'] == 'mocap_calib' and n['parameters'] == ['/p/paper4.yaml']
        assert f"'{n['executable']} = mocap_calib.ros.{n['executable']}:main'" in setup_py
        assert n['executable'] == n['name'] + '_node' and n['name'] in sections
    full = launched(cameras='[a, b]', use_detector='true', use_visualizer='false')
    assert [n['name'] for n in full] == ['calibrator', 'matcher', 'detector']
    assert all(n['parameters'] == ['/p/paper4.yaml', {'cameras': ['a', 'b']}] for n in full)
    with pytest.raises(ValueError, match='cameras must be a list of names like'):
        launched(cameras='cam0')


# -- supervisor ------------------------------------------------------------------------


class _Lines:
    def __init__(self) -> None:
        self.text = ''

    def write(self, s: str) -> int:
        self.text += s
        return len(s)

    def flush(self) -> None:
        pass


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_a_failing_child_stops_the_others() -> None:
    out = _Lines()
    """The sleeper would never end by itself: it ends by the SIGINT the failer's exit
    brought (its status says so), without SIGTERM; no clock is read."""
    sup = Supervisor([
        ProcessSpec('sleeper', (PY, '-c', 'import time; time.sleep(10 ** 6)')),
        ProcessSpec('failer', (PY, '-c', 'print("boom"); raise SystemExit(3)')),
    ], stop_timeout_s=600.0, out=out)  # type: ignore[arg-type]  # fmt: skip
    assert sup.run() == 1
    assert '[failer] boom' in out.text and 'failer exited with status 3' in out.text
    assert 'SIGINT to sleeper' in out.text and 'all processes stopped' in out.text
    assert 'SIGTERM' not in out.text
    sleeper, failer = sup.children
    assert sleeper.returncode == -signal.SIGINT and failer.returncode == 3
    assert all(c.returncode is not None and _gone(c.proc.pid) for c in sup.children)


def test_timeout_stops_everything_as_a_failure() -> None:
    out = _Lines()
    sup = Supervisor(
        [ProcessSpec('sleeper', (PY, '-c', 'import time; time.sleep(120)'))],
        timeout_s=0.5,
        out=out,  # type: ignore[arg-type]
    )
    assert sup.run() == 1
    assert '--timeout 0.5 s reached' in out.text and 'SIGINT to sleeper' in out.text
    assert all(_gone(c.proc.pid) for c in sup.children)
    with pytest.raises(ConfigError, match='timeout must be > 0 s, got 0.0'):
        LiveConfig(timeout_s=0.0)


def test_status_once_without_a_calibrator_says_so() -> None:
    """Nothing publishes the status on this test domain: exit 1 within seconds, saying
    why, instead of waiting forever."""
    pytest.importorskip('mocap_calib_msgs.msg')
    once = _cli('status', '--once')
    assert once.returncode == 1, once.stdout + once.stderr
    assert 'no calibrator on the graph: nothing publishes /mocap/calibration/status' in (
        once.stderr
    )


def _stop_one_that_ignores_sigint_and_sigterm(
    tmp_path: Path, name: str, prelude: str = ''
) -> tuple[Supervisor, str]:
    """Supervise a child that ignores SIGINT and SIGTERM (after ``prelude``) beside one that
    fails once it is up; returns the supervisor after its run (exit 1) and its output."""
    ready = tmp_path / 'ready'
    stubborn = (
        'import signal, time, pathlib\n'
        f'{prelude}'
        'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
        'signal.signal(signal.SIGTERM, signal.SIG_IGN)\n'
        f'pathlib.Path({str(ready)!r}).touch()\n'
        'time.sleep(120)\n'
    )
    waits = (f'import os, time\nwhile not os.path.exists({str(ready)!r}):\n'
             '    time.sleep(0.01)\nraise SystemExit(2)\n')  # fmt: skip
    out = _Lines()
    sup = Supervisor(
        [ProcessSpec(name, (PY, '-c', stubborn)), ProcessSpec('failer', (PY, '-c', waits))],
        stop_timeout_s=0.5,
        kill_timeout_s=0.5,
        out=out,
        env={**os.environ, 'PYTHONPATH': str(ROOT)},
    )  # type: ignore[arg-type]
    assert sup.run() == 1
    assert f'SIGTERM to {name}' in out.text and f'SIGUSR1 to {name}' in out.text
    return sup, out.text


def test_stubborn_children_get_sigterm_then_the_stacks_signal(tmp_path: Path) -> None:
    sup, text = _stop_one_that_ignores_sigint_and_sigterm(tmp_path, 'stubborn')
    # it registered no stack dump (not a node of ours): SIGUSR1's default action ended it
    assert sup.children[0].returncode == -signal.SIGUSR1 and 'SIGKILL' not in text
    assert _gone(sup.children[0].proc.pid)


def test_a_child_that_does_not_stop_says_where_before_sigkill(tmp_path: Path) -> None:
    """A node stuck after SIGINT and SIGTERM writes every thread's stack on the
    supervisor's SIGUSR1, which the log keeps, and is killed after that; the wait is for
    the stacks to come, not a fixed time."""
    prelude = (
        'import threading\n'
        'from mocap_calib.ros.stacks import dump_stacks_on_signal\n'
        'dump_stacks_on_signal()\n'
        'def held_in_shutdown():\n'
        '    threading.Event().wait()\n'
        'threading.Thread(target=held_in_shutdown, daemon=True).start()\n'
    )
    sup, text = _stop_one_that_ignores_sigint_and_sigterm(tmp_path, 'stuck', prelude)
    assert text.index('SIGTERM to stuck') < text.index('SIGUSR1 to stuck: where each is stuck')
    assert text.index('SIGUSR1 to stuck') < text.index('SIGKILL to stuck')
    stacks = [line for line in text.splitlines() if line.startswith('[stuck] ')]
    assert any('(most recent call first):' in line for line in stacks), text
    assert any('in held_in_shutdown' in line for line in stacks), text  # the other thread
    assert sup.children[0].returncode == -signal.SIGKILL
    assert _gone(sup.children[0].proc.pid)


def test_a_child_that_may_finish_does_not_stop_the_set(tmp_path: Path) -> None:
    flag = tmp_path / 'done'
    out = _Lines()
    # The node exits only once the replay is reaped (its /proc entry is gone, which needs the
    # supervisor's wait), so the order of the two exits is fixed, not a race.
    watcher = (f'import os, time\nwhile not os.path.exists({str(flag)!r}):\n'
               '    time.sleep(0.01)\n'
               f'pid = open({str(flag)!r}).read().strip()\n'
               'while not pid or os.path.exists("/proc/" + pid):\n'
               f'    time.sleep(0.01); pid = open({str(flag)!r}).read().strip()\n'
               'raise SystemExit(5)\n')  # fmt: skip
    writer = f'import os, pathlib; pathlib.Path({str(flag)!r}).write_text(str(os.getpid()))'
    sup = Supervisor([
        ProcessSpec('replay', (PY, '-c', writer), may_finish=True),
        ProcessSpec('node', (PY, '-c', watcher)),
    ], out=out)  # type: ignore[arg-type]  # fmt: skip
    assert sup.run() == 1  # the node's exit (5) is the failure, after the replay finished
    assert 'replay finished' in out.text and 'node exited with status 5' in out.text


# -- end to end over DDS ---------------------------------------------------------------


def _cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    """``mocap-calib ARGS`` in a process of its own; ``trigger`` gets a bound on its wait
    of 120 s (the default 10 s is an operator's; a fresh process under 3 CPU hogs took more
    than 30 s to discover the calibrator)."""
    if args[0] == 'trigger' and '--timeout' not in args:
        args = (*args, '--timeout', '120')
    return subprocess.run([PY, '-m', 'mocap_calib.cli', *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip


def _start_live(
    tmp_path: Path, override: Path, bag: str, *extra: str
) -> tuple[subprocess.Popen[bytes], Path]:
    """``mocap-calib live`` with config/paper4.yaml + ``override`` replaying ``bag``."""
    log_path = tmp_path / 'live.log'
    with log_path.open('w') as log:
        live = subprocess.Popen(
            [PY, '-m', 'mocap_calib.cli', 'live', '--params', 'config/paper4.yaml', '--params',
             str(override), '--replay', bag, *extra],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    return live, log_path


def _camera_infos(node: Any) -> dict[str, Any]:
    """The latest latched calibrated CameraInfo of each paper4 camera (the calibrator's
    ``/mocap/calibration/<cam>/camera_info``), filled as ``node`` spins."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)  # fmt: skip
    infos: dict[str, Any] = {}
    for cam in ('cam0', 'cam1', 'cam2', 'cam3'):
        node.create_subscription(CameraInfo, f'/mocap/calibration/{cam}/camera_info',
                                 lambda m, c=cam: infos.__setitem__(c, m), latched)  # fmt: skip
    return infos


def _pids(log_path: Path) -> list[int]:
    """The children ``mocap-calib live`` reported starting."""
    text = log_path.read_text()
    return [int(p) for p in re.findall(r'\[live\] started \w+ \(pid (\d+)\)', text)]


def _kill_live(live: subprocess.Popen[bytes], log_path: Path) -> None:
    """Leave no process behind, whatever the test did."""
    if live.poll() is None:
        os.killpg(live.pid, signal.SIGKILL)
        live.wait(timeout=10)
    for pid in _pids(log_path):
        if not _gone(pid):
            os.killpg(pid, signal.SIGKILL)


@MULTIPROCESS
def test_live_replay_trigger_status_and_clean_shutdown(
    tmp_path: Path, ros_context: Any, spin_until: Any
) -> None:
    pytest.importorskip('mocap_calib_msgs.msg')
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from mocap_calib_msgs.msg import CalibrationStatus
    from rclpy.executors import SingleThreadedExecutor
    from visualization_msgs.msg import MarkerArray

    out_dir = tmp_path / 'out'
    override = tmp_path / 'override.yaml'
    # The bag's wand take has 1000 frames (about 950 a wand sample); at 120 Hz a loaded
    # machine's matcher loses some (648 arrived in one run): 600 keep the test short and
    # safe (the first 400 frames alone already pass every gate offline).
    override.write_text(yaml.safe_dump({'calibrator': {'ros__parameters': {
        'output_dir': str(out_dir), 'wand_frames_target': 600}}}))  # fmt: skip
    live, log_path = _start_live(tmp_path, override, 'bags/paper4_session')
    node = rclpy.create_node('live_test_observer', context=ros_context)
    got: dict[str, list[Any]] = {'status': [], 'viz': [], 'diag': []}
    infos = _camera_infos(node)
    node.create_subscription(CalibrationStatus, '/mocap/calibration/status',
                             got['status'].append, 10)  # fmt: skip
    node.create_subscription(MarkerArray, '/mocap/markers_viz', got['viz'].append, 10)

    def on_diagnostics(msg: Any) -> None:  # the visualizer's camera entries, not the matcher's
        if any(st.hardware_id != 'matcher' for st in msg.status):
            got['diag'].append(msg)

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)

    try:
        assert spin_until(executor, lambda: bool(got['status']), 40.0), log_path.read_text()
        assert got['status'][-1].state_name == 'idle'

        refused = _cli('trigger', '--mode', 'refine')
        assert refused.returncode == 1, refused.stdout + refused.stderr
        assert 'refused: refine needs a current calibration' in refused.stdout

        started = _cli('trigger', '--mode', 'full')
        assert started.returncode == 0, started.stdout + started.stderr
        assert started.stdout.startswith('started full')

        # Into files, not pipes: a table per change is more than a pipe holds unread.
        with (tmp_path / 'status.out').open('w') as so, (tmp_path / 'status.err').open('w') as se:
            status = subprocess.Popen(
                [PY, '-m', 'mocap_calib.cli', 'status', '--until', 'published', '--timeout',
                 '300'], cwd=ROOT, stdout=so, stderr=se, text=True,
            )  # fmt: skip
        # Bounds, not expectations: idle it publishes within 30 s, under 3 CPU hogs later.
        assert spin_until(executor, lambda: status.poll() is not None, 310.0)
        s_out = (tmp_path / 'status.out').read_text()
        s_err = (tmp_path / 'status.err').read_text()
        assert status.returncode == 0, s_out[-2000:] + s_err + log_path.read_text()[-3000:]
        assert 'calibrator: published (full)' in s_out and 'cam3' in s_out
        assert 'wand frames:' in s_out and 'live wand-length error:' in s_out
        # a table per change, no tty redraws (which state it shows first depends on when
        # the status process is up: under 3 hogs the wand was collected by then)
        assert '\x1b[' not in s_out and '\r' not in s_out

        # The status topic, as this process saw it: forward through the states to published,
        # the wand frames counting up on the way.
        assert spin_until(executor, lambda: got['status'][-1].state_name == 'published', 10.0)
        run = [m for m in got['status'] if m.state_name != 'idle']
        assert [m.state for m in run] == sorted(m.state for m in run), [
            m.state_name for m in run]  # fmt: skip
        wand_counts = [m.wand_frames for m in run if m.state_name == 'collecting_wand']
        assert len(set(wand_counts)) >= 2 and wand_counts == sorted(wand_counts), wand_counts
        assert run[-1].wand_frames >= 600 and run[-1].progress == 1.0
        assert all(n > 0 for n in run[-1].wand_sample_counts)

        assert spin_until(executor, lambda: len(infos) == 4, 10.0), sorted(infos)
        assert all(infos[c].width == 1280 and infos[c].k[0] > 1000 for c in infos)

        def viz_complete() -> bool:
            return any({m.ns for m in a.markers} >= {'frustums', 'frame', 'wand', 'volume'}
                       for a in got['viz'])  # fmt: skip

        assert spin_until(executor, viz_complete, 10.0), [
            sorted({m.ns for m in a.markers}) for a in got['viz'][-3:]]  # fmt: skip

        def residuals_known() -> bool:  # the validation takes after the wand are matched
            return bool(got['diag']) and all(
                kv.value != 'n/a' for s in got['diag'][-1].status for kv in s.values
                if kv.key == 'residual_rms_px')  # fmt: skip

        assert spin_until(executor, residuals_known, 10.0)
        diag = {s.hardware_id: s for s in got['diag'][-1].status}
        assert sorted(diag) == ['cam0', 'cam1', 'cam2', 'cam3']
        for cam, st in diag.items():  # every camera delivered, matched blobs near the rig
            values = {kv.key: kv.value for kv in st.values}
            assert st.name == f'mocap_calib: {cam}' and int(values['frames']) > 0, values
            assert float(values['residual_rms_px']) < 2.0, (cam, st.message, values)

        once = _cli('status', '--once', '--timeout', '20')
        assert once.returncode == 0 and 'calibrator: published' in once.stdout, once.stderr
        assert (out_dir / 'calibration.yaml').is_file()

        children = _pids(log_path)
        assert len(children) == 4  # calibrator, matcher, visualizer, replay
        live.send_signal(signal.SIGINT)  # what Ctrl-C does
        assert live.wait(timeout=30) == 0, log_path.read_text()[-8000:]  # a hung exit: stacks
        text = log_path.read_text()
        assert 'stopping (got SIGINT)' in text and 'all processes stopped' in text
        assert all(_gone(p) for p in children), [p for p in children if not _gone(p)]
        # (no bound on the wall time: 109 s under a load average of 15; speed is measured
        # by bench/under_load.sh ./run calibrate, not here)
    finally:
        executor.shutdown()
        node.destroy_node()
        _kill_live(live, log_path)


@MULTIPROCESS
def test_images_through_detector_matcher_calibrator_to_camera_info(
    tmp_path: Path, ros_context: Any, spin_until: Any
) -> None:
    """replay (images) -> detector -> matcher -> calibrator, each its own process on real
    DDS; the calibration is triggered from another process and its CameraInfo arrives
    here, in the test's process."""
    pytest.importorskip('mocap_calib_msgs.msg')
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mocap_calib.io.yamlfiles import read_calibration
    from mocap_calib.ros.demo import demo_parameters

    out_dir = tmp_path / 'out'
    override = tmp_path / 'override.yaml'
    # The demo's parameters, with gates for the image bag's 200 wand frames (145-191 of
    # them a wand sample in our runs): the defaults ask for 1000 frames' coverage and
    # precision (120 frames gave a wand SD of 1.33 mm). `live` adds what a replayed recording needs
    # (RECORDING_PARAMS); the images go out as fast as the detector acknowledges them.
    params = demo_parameters(out_dir, 120)
    params['calibrator']['ros__parameters']['gates'] = {
        'min_coverage': 0.02, 'min_samples_per_camera': 30, 'max_wand_sd_mm': 2.5,
        'max_frame_scale_error': 1e-3}  # fmt: skip
    override.write_text(yaml.safe_dump(params))
    live, log_path = _start_live(tmp_path, override, 'bags/paper4_images', '--replay-rate', '0',
                                 '--no-visualizer')  # fmt: skip
    node = rclpy.create_node('image_chain_observer', context=ros_context)
    infos = _camera_infos(node)
    from mocap_calib_msgs.msg import CalibrationStatus
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo

    driver: list[Any] = []  # the recorded driver's camera_info, replayed beside the images
    node.create_subscription(CameraInfo, '/mocap/cam1/camera_info', driver.append,
                             qos_profile_sensor_data)  # fmt: skip
    states: list[str] = []
    node.create_subscription(CalibrationStatus, '/mocap/calibration/status',
                             lambda m: states.append(m.state_name), 10)  # fmt: skip
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        started = _cli('trigger', '--mode', 'full')  # waits for the calibrator to come up
        assert started.returncode == 0, started.stdout + started.stderr + log_path.read_text()
        # 100 + 30 s x PATIENCE (6): 780 s, inside the test's 900 s timeout, so a chain
        # that stalls fails here with the nodes' log, not by pytest-timeout without it
        # (idle 20 s, 30 s under 3 CPU hogs)
        assert spin_until(executor, lambda: len(infos) == 4, 100.0), (
            sorted(infos), log_path.read_text()[-4000:])  # fmt: skip
        # The calibrator writes its report and history entry after the rig is out: stop
        # it once it says it is done, not while it plots (seconds on a loaded machine).
        assert spin_until(executor, lambda: 'published' in states[-1:], 30.0), (
            states[-3:], log_path.read_text()[-4000:])  # fmt: skip
        text = log_path.read_text()
        assert '[detector]' in text and 'holding the wand take' in text
        rig = read_calibration(out_dir / 'calibration.yaml')
        truth = read_calibration(ROOT / 'bags/paper4_images/truth/calibration.yaml')
        for cam, true in zip(rig.cameras, truth.cameras, strict=True):
            info = infos[cam.name]
            assert info.width == 1280 and info.height == 1024
            assert abs(info.k[0] - cam.K[0, 0]) < 1e-6 * cam.K[0, 0]  # the published rig
            assert abs(cam.K[0, 0] - true.K[0, 0]) < 0.02 * true.K[0, 0]  # and a right one
            assert np.linalg.norm(cam.center_w_mm - true.center_w_mm) < 20.0
        # Both on the graph, apart: the driver's (uncalibrated, K = 0) and the calibration.
        assert driver and all(not np.any(m.k) and m.width == 1280 for m in driver)
        assert infos['cam1'].k[0] > 0
        children = _pids(log_path)
        assert len(children) == 4  # calibrator, matcher, detector, replay
        live.send_signal(signal.SIGINT)
        assert live.wait(timeout=30) == 0, log_path.read_text()[-8000:]  # a hung exit: stacks
        assert all(_gone(p) for p in children)
    finally:
        executor.shutdown()
        node.destroy_node()
        _kill_live(live, log_path)
