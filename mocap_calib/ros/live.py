"""Process supervisor of ``mocap-calib live``: the calibration nodes as separate processes.

What ``ros2 launch mocap_calib calibration.launch.py`` does on a full Jazzy install, for a
venv without ``launch``: one process per node (calibrator, matcher, visualizer, and the
detector when images are used), all given the same ``ros__parameters`` file(s) with
``--ros-args --params-file`` (``/**:`` sections and per-node sections both work, as with
``ros2 run``), optionally one more process replaying a bag into the graph.

Stopping is the launch system's: SIGINT to every child, SIGTERM to those still running
after ``stop_timeout_s``, SIGKILL after ``kill_timeout_s`` more; a second Ctrl-C escalates at
once. Before SIGKILL a child still running is asked where it is stuck
(:data:`~mocap_calib.ros.stacks.STACKS_SIGNAL`: every thread's stack, copied into the
log, up to ``STACKS_WAIT_S``; a process that registered no handler for it ends by it).
It happens on Ctrl-C / SIGTERM / SIGHUP of the supervisor and as soon as any child fails
(a node that exits at all, a replay that exits non-zero). Each child runs in its own
process group (so a terminal's Ctrl-C reaches the supervisor only, which then stops the
children in order) and, on Linux, gets SIGTERM from the kernel should the supervisor die
without stopping it (``PR_SET_PDEATHSIG``): no process is left behind.

Children's output is prefixed with ``[name]`` and copied to the supervisor's stderr.

The replay child (``python -m mocap_calib.ros.live replay BAG``) by default holds the bag
back until a calibration has started (``/mocap/calibration/status`` leaves ``idle``), so
that the static-frame take at the start of a session bag reaches a calibrator that is
capturing it: run ``mocap-calib trigger`` from another shell. It then paces the session
as an operator would: the ``wand`` take (from the bag's ``/mocap/session/takes``
records) is held until the calibrator has calibrated the static frame and asks for the
wand (``collecting_wand``), so that no wand frame reaches the matcher before the
initial rig; a calibration that fails or is cancelled meanwhile stops the replay.
"""

from __future__ import annotations

import argparse
import fnmatch
import logging
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal, TextIO

from mocap_calib.core.errors import ConfigError, MocapCalibError
from mocap_calib.core.states import State
from mocap_calib.core.units import LENGTH_UNITS_MM
from mocap_calib.ros.stacks import STACKS_HEADER, STACKS_SIGNAL, dump_stacks_on_signal

__all__ = [
    'NODES',
    'ProcessSpec',
    'LiveConfig',
    'check_params_file',
    'plan',
    'Supervisor',
    'run_live',
    'replay_main',
]

log = logging.getLogger(__name__)

# Node name -> module whose main(args) runs it (the console scripts' entry points).
NODES = {
    'calibrator': 'mocap_calib.ros.calibrator_node',
    'matcher': 'mocap_calib.ros.matcher_node',
    'detector': 'mocap_calib.ros.detector_node',
    'visualizer': 'mocap_calib.ros.visualizer_node',
}

_MODULE = 'mocap_calib.ros.live'
_IMAGE_TOPICS = '/mocap/*/image_raw'
_MARKER_TOPICS = '/mocap/*/markers'
_TAKES_TOPIC = '/mocap/session/takes'

#: How long a child still running after SIGTERM has to write its stacks before SIGKILL
#: (it writes them from its signal handler: milliseconds, unless starved), s.
STACKS_WAIT_S = 5.0

#: The stacks are taken as whole once their writer has been silent this long, s.
STACKS_QUIET_S = 0.5

#: After SIGKILL, how long the supervisor copies what the children left in their pipes, s.
DRAIN_S = 2.0


@dataclass(frozen=True, slots=True)
class ProcessSpec:
    """One child process.

    Attributes:
        name: short name, used as the output prefix (``calibrator``, ``replay``, ...).
        argv: the command line.
        may_finish: True for a child whose exit with status 0 is normal (the replay);
            any exit of another child is a failure that stops the whole set.
    """

    name: str
    argv: tuple[str, ...]
    may_finish: bool = False


@dataclass(frozen=True, slots=True)
class LiveConfig:
    """What ``mocap-calib live`` starts.

    Attributes:
        params_files: ``ros__parameters`` YAML files given to every node, in order (a
            later file overrides an earlier one, as repeated ``--params-file`` do).
        cameras: camera names overriding the files' ``cameras`` parameter; None keeps them.
        replay_bag: a bag to replay into the graph; None for live cameras.
        replay_rate: replay time scale (1 = recorded speed, 0 = as fast as the nodes
            acknowledge); None = 0 when the detector is fed (one detector process does
            not take 4 x 120 Hz of 1280x1024 on two cores), else 1.
        replay_start: ``trigger``: hold the bag until a calibration is started;
            ``now``: as soon as the subscribers are matched.
        recording: the nodes are fed by a recording replayed on another host: they get
            :data:`RECORDING_PARAMS` as with ``replay_bag`` (implied by it).
        detector: start the detector; None = only when the replayed bag has image topics
            (live cameras that centroid on board, or a detector per camera computer, need
            none here).
        visualizer: start the visualizer node.
        unit: the capture's length unit (``mm``, ``cm``, ``m``, ``in``) for the calibrator's
            ``gates.unit`` and the visualizer's ``unit`` alike (the rig it draws is in
            the calibrator's unit); None keeps the files': the visualizer then takes the
            calibrator's ``gates.unit`` from them unless they give it a ``unit`` of its own
            (default mm).
        stop_timeout_s: how long the children get to exit after SIGINT, s.
        kill_timeout_s: how long after SIGTERM before SIGKILL, s.
        timeout_s: stop everything after this long and exit 1 (None: until stopped).
        python: interpreter of the children (default: this one).
    """

    params_files: tuple[Path, ...] = ()
    cameras: tuple[str, ...] | None = None
    replay_bag: Path | None = None
    replay_rate: float | None = None
    replay_start: Literal['trigger', 'now'] = 'trigger'
    recording: bool = False
    detector: bool | None = None
    visualizer: bool = True
    unit: str | None = None
    stop_timeout_s: float = 10.0
    kill_timeout_s: float = 3.0
    timeout_s: float | None = None
    python: str = field(default_factory=lambda: sys.executable)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'params_files', tuple(Path(p) for p in self.params_files))
        if self.cameras is not None:
            cams = tuple(self.cameras)
            if not cams or len(set(cams)) != len(cams) or not all(cams):
                raise ConfigError(f'cameras must be unique, non-empty names, got {list(cams)}')
            object.__setattr__(self, 'cameras', cams)
        if self.replay_start not in ('trigger', 'now'):
            raise ConfigError(
                f"replay_start must be 'trigger' or 'now', got {self.replay_start!r}"
            )
        if self.unit is not None and self.unit not in LENGTH_UNITS_MM:
            raise ConfigError(f'unit: {self.unit!r} is not one of {list(LENGTH_UNITS_MM)}')
        if self.replay_rate is not None and not self.replay_rate >= 0.0:
            raise ConfigError(f'replay rate must be >= 0, got {self.replay_rate}')
        for name in ('stop_timeout_s', 'kill_timeout_s'):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f'{name} must be > 0, got {getattr(self, name)}')
        if self.timeout_s is not None and not self.timeout_s > 0.0:
            raise ConfigError(f'timeout must be > 0 s, got {self.timeout_s}')


def check_params_file(path: Path) -> dict[str, dict[str, Any]]:
    """Read a ``ros__parameters`` file and check its layout before any node starts.

    Every top-level key must be a node pattern (``/**``, ``calibrator``, ``/calibrator``,
    ``/**/calibrator``, ...) naming one of :data:`NODES` or a wildcard, with a
    ``ros__parameters`` mapping under it, whose every key (``gates: {min_coverage: ..}``
    is ``gates.min_coverage``) a node that the section feeds declares
    (:data:`~mocap_calib.ros.node_parameters.NODE_PARAMETERS`).

    Returns:
        Section name -> its ``ros__parameters`` mapping.

    Raises:
        ConfigError: not a mapping, a section without ``ros__parameters``, a section
            that matches none of the nodes (a typo would otherwise be ignored silently),
            or a YAML alias (``*name``), which rcl's parameter parser refuses; a key
            no node of its section declares (its line and the nearest valid name).
        InputError: the file cannot be read or is not YAML.
    """
    import yaml

    from mocap_calib.io.yamlfiles import load_yaml

    data = load_yaml(path)
    for event in yaml.parse(path.read_text(encoding='utf-8')):  # load_yaml read it: valid
        if isinstance(event, yaml.AliasEvent):
            line = event.start_mark.line + 1 if event.start_mark else '?'
            raise ConfigError(
                f'{path}, line {line}: YAML alias *{event.anchor}: the ROS parameter parser '
                'does not support aliases; write the value out'
            )
    if not isinstance(data, dict) or not data:
        raise ConfigError(f'{path}: expected node sections with ros__parameters (e.g. /**:)')
    out: dict[str, dict[str, Any]] = {}
    for key, section in data.items():
        name = str(key)
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'), dict):
            raise ConfigError(f'{path}: section {name!r} has no ros__parameters mapping')
        extra = sorted(set(section) - {'ros__parameters'})
        if extra:
            raise ConfigError(f'{path}: section {name!r}: unknown keys {extra}')
        matched = [node for node in NODES if _section_matches(name, node)]
        if not matched:
            raise ConfigError(
                f'{path}: section {name!r} matches none of the nodes {list(NODES)} '
                "(use '/**' for all of them)"
            )
        _check_keys(path, key, section['ros__parameters'], matched)
        out[name] = section['ros__parameters']
    return out


def _flat_params(params: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """``{'gates': {'min_coverage': 1}}`` -> ``{'gates.min_coverage': 1}`` (rcl's nesting;
    a key written dotted, ``gates.min_coverage: 1``, stays as it is)."""
    out: dict[str, Any] = {}
    for k, v in params.items():
        name = f'{prefix}{k}'
        out.update(_flat_params(v, name + '.') if isinstance(v, Mapping) else {name: v})
    return out


def _check_keys(path: Path, section: object, params: Mapping[str, Any], nodes: list[str]) -> None:
    """Every key of a section must be a parameter of a node the section feeds; a typo
    is named with its line and the nearest valid name (strict parameters)."""
    from mocap_calib.core.checks import nearest_name
    from mocap_calib.ros.node_parameters import NODE_PARAMETERS, ROS_PARAMETERS

    known = frozenset().union(*(NODE_PARAMETERS[n] for n in nodes))
    for key in _flat_params(params):
        if key in known or key in ROS_PARAMETERS:
            continue
        near = nearest_name(key, known)
        hint = f' (did you mean {near!r}?)' if near else ''
        others = sorted(n for n, names in NODE_PARAMETERS.items() if key in names)
        elsewhere = f'; it is a parameter of {", ".join(others)}' if others else ''
        raise ConfigError(
            f'{path}{_line_of(path, section, key)}: section {str(section)!r}: {key!r} is no '
            f'parameter of {", ".join(nodes)}{hint}{elsewhere}'
        )


def _line_of(path: Path, section: object, key: str) -> str:
    """``', line N'`` of ``key`` (dotted) under ``section``, or '' if not found."""
    import yaml

    node: Any = yaml.compose(path.read_text(encoding='utf-8'))
    mark = None
    for part in [str(section), 'ros__parameters', *key.split('.')]:
        if not isinstance(node, yaml.MappingNode):
            return ''
        found = [(k, v) for k, v in node.value if str(k.value) == part]
        if not found:
            return ''
        mark, node = found[0][0].start_mark, found[0][1]
    return f', line {mark.line + 1}' if mark is not None else ''


def _section_matches(section: str, node: str) -> bool:
    """Whether a params-file section applies to node ``/node`` (rcl's wildcard rules)."""
    pattern = section if section.startswith('/') else '/' + section
    if pattern in ('/**', '/*'):
        return True
    return fnmatch.fnmatchcase('/' + node, pattern.replace('/**/', '/*'))


def _bag_topics(bag: Path) -> list[str]:
    from mocap_calib.io.bags.reader import bag_info

    return [t.name for t in bag_info(bag).topics]


#: How long a frame's group waits for its late cameras when a recording is replayed, ns:
#: an hour (the matcher's upper bound), i.e. no time limit. In a paced replay one camera
#: lags the others by up to the pacing window (50 frames) of the detector's time, not by
#: a time: at load 12 with one CPU hog, cam0 was silent for 14 s while the detector took
#: the other cameras' images, and with 10 s its frames came late for 38 of the 200 wand
#: frames (162 collected). A group a camera never completes still goes out when a newer
#: group completes (superseded), at ``max_pending``, or at the replay's end (flushed).
RECORDING_SYNC_TIMEOUT_NS = 3600 * 1_000_000_000
#: Frames the matcher holds open meanwhile (a camera may lag by the pacing window).
RECORDING_SYNC_MAX_PENDING = 1200

#: Parameters of the nodes fed by a replayed recording (``ros__parameters`` per node), so
#: that they lose none of it. The detector takes every image, queued while it is busy
#: (``image_reliable``). The matcher waits for a frame's late cameras without a time
#: limit instead of the live 50 ms, and holds up to 1200 frames open instead of 16: a
#: node that lags the replay (one detector for every camera, a loaded machine) handles a
#: frame's messages far apart in its own time although they were recorded together, and
#: with the live values their groups go out before the last cameras (the image bag on a
#: loaded machine, target 120 wand frames: 24 of 178 groups complete and 108 wand frames
#: with 50 ms).
RECORDING_PARAMS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    'matcher': {'sync': {'timeout_ns': RECORDING_SYNC_TIMEOUT_NS,
                         'max_pending': RECORDING_SYNC_MAX_PENDING}},
    'detector': {'image_reliable': True},
})  # fmt: skip


#: The nodes a replay is paced by (their ``/mocap/progress``): every frame of the
#: recording reaches them whatever the load (:mod:`mocap_calib.ros.progress`), and the
#: replay ends only once they took all of it. The detector too when it is fed: unpaced, it
#: queued the images its DDS reader had acknowledged, and the replay's end lost the last
#: of them (the image demo at load 17: 28-30 of 230 images per camera never detected,
#: the wand take never reached its end, the calibrator waited in collecting_wand).
PACED_BY = ('matcher', 'calibrator')


def overrides(config: LiveConfig) -> dict[str, dict[str, Any]]:
    """What ``live`` sets over every ``--params`` file, as a parameters-file document.

    ``--cameras`` for every node, ``--unit`` for the calibrator (``gates.unit``) and the
    visualizer (``unit``; without ``--unit``, the visualizer gets the calibrator's
    ``gates.unit`` from the files when they set it and no ``unit`` of the visualizer's, so
    it draws the rig in the unit it is in), and :data:`RECORDING_PARAMS` when a bag is
    replayed (here or, ``recording``, on another host). They go to the nodes as one more
    ``--params-file``, given last: rcl lets a parameters file win over a ``-p`` override
    whatever their order on the command line (measured on Jazzy: ``--params-file
    config/paper4.yaml -p sync.timeout_ns:=...`` kept the file's 50 ms), and among files
    the last one wins.

    Returns:
        Section -> ``{'ros__parameters': ...}``; empty when there is nothing to set.
    """
    doc: dict[str, dict[str, Any]] = {}
    if config.cameras is not None:
        doc['/**'] = {'ros__parameters': {'cameras': list(config.cameras)}}
    if config.replay_bag is not None or config.recording:
        for node, params in RECORDING_PARAMS.items():
            doc[node] = {'ros__parameters': dict(params)}
    units: list[tuple[str, dict[str, Any]]] = []
    if config.unit is not None:
        units = [('calibrator', {'gates': {'unit': config.unit}}),
                 ('visualizer', {'unit': config.unit})]  # fmt: skip
    elif (unit := files_value(config.params_files, 'calibrator', 'gates.unit')) is not None:
        if files_value(config.params_files, 'visualizer', 'unit') is None:
            units = [('visualizer', {'unit': unit})]  # it draws the calibrator's rig
    for node, params in units:
        doc.setdefault(node, {'ros__parameters': {}})['ros__parameters'].update(params)
    return doc


def files_value(files: Sequence[Path], node: str, key: str) -> Any | None:
    """The value the ``--params`` ``files`` give parameter ``key`` (dotted:
    ``gates.unit``) of ``node``, as rcl would: the last file that sets it wins, and in a
    file the last section that applies to the node (``/**``, ``calibrator``, ...);
    None when no file sets it. The files must be readable (:func:`check_params_file`)."""
    from mocap_calib.io.yamlfiles import load_yaml

    found: Any | None = None
    for path in files:
        data = load_yaml(Path(path))
        if not isinstance(data, Mapping):
            continue
        for section, body in data.items():
            params = body.get('ros__parameters') if isinstance(body, Mapping) else None
            if not isinstance(params, Mapping) or not _section_matches(str(section), node):
                continue
            value = _flat_params(params).get(key)
            if value is not None:
                found = value
    return found


def write_overrides(path: Path, config: LiveConfig) -> None:
    """Write :func:`overrides` of ``config`` to ``path`` (YAML, atomically)."""
    import yaml

    from mocap_calib.io.atomic import atomic_write_text

    atomic_write_text(
        path, yaml.safe_dump(overrides(config), sort_keys=False), keep_previous=False
    )


def plan(config: LiveConfig, overrides_file: Path | None = None) -> tuple[ProcessSpec, ...]:
    """The child processes for ``config``, in start order (validated, nothing started).

    Args:
        config: what to start.
        overrides_file: where :func:`write_overrides` puts :func:`overrides` before the
            children start; every node gets it as its last ``--params-file``. Needed when
            ``config`` has cameras or a bag to replay.

    Raises:
        ConfigError: a parameters file with a bad layout, a missing bag, or a detector
            requested for a bag without image topics.
        InputError, BagError: a file or bag that cannot be read.
    """
    for path in config.params_files:
        if not path.is_file():
            raise ConfigError(f'parameters file {path} does not exist')
        check_params_file(path)
    detector = config.detector
    replay: ProcessSpec | None = None
    if config.replay_bag is not None:
        bag = Path(config.replay_bag)
        if not bag.exists():
            raise ConfigError(f'replay bag {bag} does not exist')
        topics = _bag_topics(bag)
        images = [t for t in topics if fnmatch.fnmatchcase(t, _IMAGE_TOPICS)]
        markers = [t for t in topics if fnmatch.fnmatchcase(t, _MARKER_TOPICS)]
        if detector is None:
            detector = bool(images)
        if detector and not images:
            raise ConfigError(f'{bag}: no {_IMAGE_TOPICS} topics for the detector')
        if not detector and not markers:
            raise ConfigError(
                f'{bag}: no {_MARKER_TOPICS} topics; a bag of images needs the detector'
            )
        # With the detector the recorded markers would compete with its output; the
        # cameras' camera_info goes with their images, as their driver publishes it.
        infos = [t for t in topics if t in {f'{i.rpartition("/")[0]}/camera_info' for i in images}]
        feed = [*images, *infos] if detector else markers
        rate = config.replay_rate if config.replay_rate is not None else (0.0 if detector else 1.0)
        wait_topic, wait_count = (_IMAGE_TOPICS, 1) if detector else (_MARKER_TOPICS, 2)
        argv = [config.python, '-m', _MODULE, 'replay', str(bag),
                '--rate', repr(rate), '--start', config.replay_start,
                '--wait-topic', wait_topic, '--wait-count', str(wait_count),
                '--paced-by', *PACED_BY, *(['detector'] if detector else []),
                '--topics', *feed]  # fmt: skip
        if _TAKES_TOPIC in topics:
            argv.append(_TAKES_TOPIC)
        replay = ProcessSpec('replay', tuple(argv), may_finish=True)
    ros_args = ['--ros-args']
    for path in config.params_files:
        ros_args += ['--params-file', str(path)]
    if overrides(config):
        if overrides_file is None:
            raise ValueError('plan: this configuration sets parameters; give overrides_file')
        ros_args += ['--params-file', str(overrides_file)]
    names = ['calibrator', 'matcher']
    if detector:
        names.append('detector')
    if config.visualizer:
        names.append('visualizer')

    specs = [
        ProcessSpec(name, (config.python, '-m', _MODULE, 'node', name, *ros_args))
        for name in names
    ]
    if replay is not None:
        specs.append(replay)
    return tuple(specs)


def _set_pdeathsig() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Ask the kernel for SIGTERM when the parent dies (Linux; a no-op elsewhere)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


@dataclass
class _Child:
    spec: ProcessSpec
    proc: subprocess.Popen[bytes]
    partial: bytes = b''
    returncode: int | None = None
    stacks: bool = False  # it wrote a thread's stack (STACKS_HEADER)
    heard_s: float = 0.0  # when it last wrote a line (time.monotonic)


class Supervisor:
    """Start the children of a plan, copy their output, stop them all cleanly.

    Args:
        specs: the children, in start order.
        stop_timeout_s: time between SIGINT and SIGTERM, s.
        kill_timeout_s: time between SIGTERM and SIGKILL, s.
        timeout_s: stop every child after this long, a failure (None: no limit).
        out: where the prefixed child output and the supervisor's own lines go.
        env: environment of the children (default: this one, unbuffered Python).
    """

    def __init__(
        self,
        specs: Sequence[ProcessSpec],
        *,
        stop_timeout_s: float = 10.0,
        kill_timeout_s: float = 3.0,
        timeout_s: float | None = None,
        out: TextIO | None = None,
        env: dict[str, str] | None = None,
    ) -> None:
        if not specs:
            raise ConfigError('nothing to supervise')
        self.specs = tuple(specs)
        self.stop_timeout_s = stop_timeout_s
        self.kill_timeout_s = kill_timeout_s
        self.timeout_s = timeout_s
        self.out = out or sys.stderr
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault('PYTHONUNBUFFERED', '1')
        self.children: list[_Child] = []
        self.failed = False
        self._out_broken = False
        self._signals = 0
        self._stop_reason = ''

    def _write(self, text: str) -> None:
        # A closed output (a pipe whose reader went away) must not stop the stopping.
        if self._out_broken:
            return
        try:
            print(text, file=self.out, flush=True)
        except (OSError, ValueError):
            self._out_broken = True

    def _say(self, text: str) -> None:
        self._write(f'[live] {text}')

    def _start(self) -> None:
        preexec = _set_pdeathsig if sys.platform.startswith('linux') else None
        for spec in self.specs:
            proc = subprocess.Popen(
                spec.argv,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                env=self.env,
                start_new_session=True,
                preexec_fn=preexec,  # the supervisor runs no threads
            )
            self.children.append(_Child(spec, proc))
            self._say(f'started {spec.name} (pid {proc.pid})')

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._signals += 1
        if not self._stop_reason:
            self._stop_reason = f'got {signal.Signals(signum).name}'

    def _pump(self, sel: selectors.BaseSelector, timeout: float) -> None:
        for key, _ in sel.select(timeout):
            child: _Child | None = key.data
            if child is None:  # the signal wake-up pipe
                try:
                    os.read(key.fd, 512)
                except OSError:
                    pass
                continue
            try:
                chunk = os.read(key.fd, 65536)
            except OSError:
                chunk = b''
            if not chunk:
                sel.unregister(key.fd)
                if child.partial:
                    self._emit(child, child.partial)
                    child.partial = b''
                continue
            lines = (child.partial + chunk).split(b'\n')
            child.partial = lines.pop()
            for line in lines:
                self._emit(child, line)

    def _emit(self, child: _Child, line: bytes) -> None:
        text = line.decode('utf-8', errors='replace').rstrip('\r')
        child.stacks = child.stacks or STACKS_HEADER in text
        child.heard_s = time.monotonic()
        self._write(f'[{child.spec.name}] {text}')

    def _reap(self) -> None:
        for child in self.children:
            if child.returncode is not None:
                continue
            rc = child.proc.poll()
            if rc is None:
                continue
            child.returncode = rc
            if self._stop_reason:
                continue
            if child.spec.may_finish and rc == 0:
                self._say(f'{child.spec.name} finished')
            else:
                self._stop_reason = f'{child.spec.name} exited with status {rc}'
                self.failed = True
                self._say(self._stop_reason)

    def _alive(self) -> list[_Child]:
        return [c for c in self.children if c.returncode is None]

    def _signal_all(self, sig: signal.Signals) -> None:
        for child in self._alive():
            try:
                os.killpg(child.proc.pid, sig)
            except ProcessLookupError:
                pass

    def _wait_all(self, sel: selectors.BaseSelector, timeout_s: float, level: int) -> bool:
        """Pump output until every child exited, the time is up or a new Ctrl-C came."""
        deadline = time.monotonic() + timeout_s
        while self._alive():
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._signals > level:
                return False
            self._pump(sel, min(0.1, remaining))
            self._reap()
        return True

    def run(self) -> int:
        """Start, supervise until a stop is asked for or a child fails, stop everything.

        Returns:
            0 after a requested stop in which every child exited by itself, 1 when a child
            failed or had to be killed.
        """
        self.failed = False
        sel = selectors.DefaultSelector()
        wake_r, wake_w = os.pipe()
        os.set_blocking(wake_w, False)
        sel.register(wake_r, selectors.EVENT_READ, None)
        handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        previous = {s: signal.signal(s, self._on_signal) for s in handled}
        old_wakeup = signal.set_wakeup_fd(wake_w)
        try:
            self._start()
            for child in self.children:
                if child.proc.stdout is not None:
                    sel.register(child.proc.stdout, selectors.EVENT_READ, child)
            deadline = None if self.timeout_s is None else time.monotonic() + self.timeout_s
            while not self._stop_reason:
                self._pump(sel, 0.2)
                self._reap()
                if deadline is not None and time.monotonic() >= deadline and not self._stop_reason:
                    self._stop_reason = f'--timeout {self.timeout_s:g} s reached'
                    self.failed = True
                    self._say(self._stop_reason)
        finally:
            self._stop(sel)  # also after an exception in the loop
            signal.set_wakeup_fd(old_wakeup)
            for s, h in previous.items():
                signal.signal(s, h)
            sel.close()
            os.close(wake_r)
            os.close(wake_w)
            for child in self.children:
                if child.proc.stdout is not None:
                    child.proc.stdout.close()
        return 1 if self.failed else 0

    def _stop(self, sel: selectors.BaseSelector) -> None:
        if not self._alive():
            return
        level = self._signals
        self._say(f'stopping ({self._stop_reason or "cleanup"}): SIGINT to '
                  + ', '.join(c.spec.name for c in self._alive()))  # fmt: skip
        self._signal_all(signal.SIGINT)
        if self._wait_all(sel, self.stop_timeout_s, level):
            self._say('all processes stopped')
            return
        self.failed = True
        self._say('SIGTERM to ' + ', '.join(c.spec.name for c in self._alive()))
        self._signal_all(signal.SIGTERM)
        if self._wait_all(sel, self.kill_timeout_s, self._signals):
            return
        self._ask_stacks(sel)
        if not self._alive():
            return
        self._say('SIGKILL to ' + ', '.join(c.spec.name for c in self._alive()))
        self._signal_all(signal.SIGKILL)
        for child in self._alive():
            child.returncode = child.proc.wait()
        self._drain(sel)

    def _ask_stacks(self, sel: selectors.BaseSelector) -> None:
        """Every child still running writes its threads' stacks (:mod:`~mocap_calib.ros.
        stacks`): wait until each has written them (a stack header, then STACKS_QUIET_S
        of silence) or exited, up to STACKS_WAIT_S or a new Ctrl-C."""
        stuck = self._alive()
        self._say(f'{STACKS_SIGNAL.name} to ' + ', '.join(c.spec.name for c in stuck)
                  + ": where each is stuck (every thread's stack)")  # fmt: skip
        for child in stuck:
            child.stacks = False
        self._signal_all(STACKS_SIGNAL)
        deadline, level = time.monotonic() + STACKS_WAIT_S, self._signals

        def writing(c: _Child) -> bool:
            return not c.stacks or time.monotonic() - c.heard_s < STACKS_QUIET_S

        while any(c.returncode is None and writing(c) for c in stuck):
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._signals > level:
                return
            self._pump(sel, min(0.1, remaining))
            self._reap()

    def _drain(self, sel: selectors.BaseSelector) -> None:
        """Copy what the killed children left in their pipes (the rest of their stacks),
        until every pipe is closed or DRAIN_S passed (a grandchild may hold one open)."""
        deadline = time.monotonic() + DRAIN_S
        while any(isinstance(k.data, _Child) for k in sel.get_map().values()):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self._pump(sel, min(0.1, remaining))


def run_live(config: LiveConfig, *, out: TextIO | None = None) -> int:
    """Plan, then supervise (the ``mocap-calib live`` command); returns the exit status."""
    with tempfile.TemporaryDirectory(prefix='mocap_calib_live_') as tmp:
        overrides_file = Path(tmp) / 'live_overrides.yaml'
        specs = plan(config, overrides_file)
        write_overrides(overrides_file, config)
        return _supervise(config, specs, out)


def _supervise(config: LiveConfig, specs: tuple[ProcessSpec, ...], out: TextIO | None) -> int:
    sup = Supervisor(
        specs,
        stop_timeout_s=config.stop_timeout_s,
        kill_timeout_s=config.kill_timeout_s,
        timeout_s=config.timeout_s,
        out=out,
    )
    stream = out or sys.stderr
    print(
        '[live] nodes: ' + ', '.join(s.name for s in specs if s.name != 'replay')
        + (f'; params: {", ".join(map(str, config.params_files))}' if config.params_files else '')
        + f'; ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0 (default)")}',
        file=stream, flush=True,
    )  # fmt: skip
    if config.replay_bag is not None and config.replay_start == 'trigger':
        print('[live] the replay waits for a calibration to start: run `mocap-calib trigger`',
              file=stream, flush=True)  # fmt: skip
    return sup.run()


# -- child entry points (python -m mocap_calib.ros.live node|replay ...) ----------------


def _node_main(name: str, ros_args: list[str]) -> int:
    import importlib

    if name not in NODES:
        raise ConfigError(f'unknown node {name!r}; one of {list(NODES)}')
    module = importlib.import_module(NODES[name])
    module.main([f'{name}_node', *ros_args])
    return 0


_BUSY_STATES = (State.CAPTURING_STATIC, State.STATIC_CALIBRATED, State.COLLECTING_WAND)
_COLLECTING_WAND = State.COLLECTING_WAND
_ENDED_STATES = (State.IDLE, State.FAILED)  # idle: cancelled


def _dispatch(steps: Mapping[int, Callable[[int], bool]]) -> Callable[[int], bool]:
    """One hold callable for :meth:`BagReplayer.run` from a hold per log time."""
    return lambda t_ns: steps[t_ns](t_ns)


# Long: the replay process's main: its try/finally owns the node, the bag and the shutdown.
def replay_main(
    argv: Sequence[str], *, pauses: Mapping[int, Callable[[int], bool]] | None = None
) -> int:
    """Replay a bag, by default once a calibration has started (see the module doc).

    Args:
        argv: the ``replay`` arguments (``BAG [--rate R] [--start trigger|now] ...``).
        pauses: more holds, by log time (ns): before the first message at or after each,
            its callable runs and returns whether to go on (a harness that acts on the
            graph at a known point of the recording, e.g. cuts a network link mid-take).
    """
    p = argparse.ArgumentParser(prog='mocap_calib.ros.live replay')
    p.add_argument('bag', type=Path)
    p.add_argument('--rate', type=float, default=1.0)
    p.add_argument('--start', choices=('trigger', 'now'), default='trigger')
    p.add_argument('--topics', nargs='+')
    p.add_argument('--wait-topic', default=_MARKER_TOPICS)
    p.add_argument('--wait-count', type=int, default=1)
    p.add_argument('--wait-timeout', type=float, default=60.0)
    p.add_argument('--paced-by', nargs='*', default=[])
    p.add_argument('--paced-timeout', type=float, help='s (default 60: ReplayConfig)')
    args = p.parse_args(list(argv))
    dump_stacks_on_signal()

    import threading

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import get_default_context

    from mocap_calib.ros.replay import BagReplayer, ReplayConfig

    rclpy.init()
    stop = threading.Event()
    get_default_context().on_shutdown(stop.set)
    node = rclpy.create_node('mocap_calib_live_replay')
    logger = node.get_logger()
    replayer = None
    try:
        cfg = ReplayConfig(
            rate=args.rate,
            topics=tuple(args.topics) if args.topics else None,
            wait_for_subscribers=args.wait_count,
            wait_topics=(args.wait_topic,),
            wait_timeout_s=args.wait_timeout,
            paced_by=tuple(args.paced_by),
            **({} if args.paced_timeout is None else {'paced_timeout_s': args.paced_timeout}),
        )
        replayer = BagReplayer(node, args.bag, cfg)
        hold_at: list[int] = []
        hold: Callable[[int], bool] | None = None
        if args.start == 'trigger':
            from mocap_calib_msgs.msg import CalibrationStatus

            from mocap_calib.io.bags.reader import BagReader
            from mocap_calib.io.bags.session import take_records

            states: list[tuple[int, str]] = []  # the latest (state, 'name (mode)')

            def on_status(msg: Any) -> None:
                states[:] = [(int(msg.state), f'{msg.state_name} ({msg.mode})')]

            node.create_subscription(CalibrationStatus, '/mocap/calibration/status',
                                     on_status, 10)  # fmt: skip
            with BagReader(args.bag) as bag:
                hold_at = [t for t, r in take_records(bag) if r.name == 'wand']
            logger.info(f'{args.bag}: waiting for a calibration to start (mocap-calib trigger)')
            while not stop.is_set() and not (states and states[-1][0] in _BUSY_STATES):
                replayer.spin_once(0.1)
            if stop.is_set():
                return 0
            logger.info(f'calibration {states[-1][1]}: replaying {args.bag}')

            window = replayer.window

            def rig_in_use() -> bool:
                """Paced: the matcher matches with the rig the calibrator published last,
                a new one unless refining (else wand frames could meet the previous rig)."""
                if window is None:
                    return True
                cal, mat = window.latest('calibrator'), window.latest('matcher')
                if cal is None or mat is None or not cal.rig_stamp_ns:
                    return False
                first = window.first('calibrator')
                fresh = first is None or cal.rig_stamp_ns != first.rig_stamp_ns
                return mat.rig_stamp_ns == cal.rig_stamp_ns and (fresh or refining[0])

            refining = [False]

            def hold_wand(_t_ns: int) -> bool:
                logger.info('holding the wand take until the calibrator asks for the wand')
                while not stop.is_set():
                    state, name = states[-1]
                    refining[0] = '(refine)' in name
                    if state == _COLLECTING_WAND and rig_in_use():
                        logger.info(f'calibration {name}: replaying the wand take')
                        return True
                    if state in _ENDED_STATES:
                        logger.warning(f'calibration {name} before the wand take: replay stopped')
                        return False
                    replayer.spin_once(0.1)
                return False

            hold = hold_wand
        if pauses:
            steps = dict.fromkeys(hold_at, hold) if hold is not None else {}
            steps.update(pauses)
            hold_at, hold = sorted(steps), _dispatch(steps)
        stats = replayer.run(stop, hold_at_ns=hold_at, hold=hold)
        logger.info(f'replayed {stats.messages} messages in {stats.wall_s:.1f} s'
                    + (' (stopped)' if stats.stopped else ''))  # fmt: skip
        if stats.paced_lost:
            logger.warning('messages given up as lost (paced_timeout_s): ' + ', '.join(
                f'{n} to {key}' for key, n in stats.paced_lost.items()))  # fmt: skip
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except MocapCalibError as err:
        logger.error(f'replay: {err}')
        return 1
    finally:
        if replayer is not None:
            replayer.destroy()
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """Child entry point: ``node NAME [--ros-args ...]`` or ``replay BAG [options]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) >= 2 and args[0] == 'node':
        return _node_main(args[1], args[2:])
    if args and args[0] == 'replay':
        return replay_main(args[1:])
    print('usage: python -m mocap_calib.ros.live node NAME [--ros-args ...] | replay BAG ...',
          file=sys.stderr)  # fmt: skip
    return 2


if __name__ == '__main__':
    raise SystemExit(main())
