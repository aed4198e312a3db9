"""kill -9 of the calibrator process at chosen points of a session, then ``resume:=true``.

Shared by ``test/ros/test_kill_resume.py`` (a few kills in one session) and
``bench/bench_kill_resume.py`` (20 sessions, one kill each). The calibrator runs as a
real process on a private DDS domain; this process plays the cameras and the matcher:
the stream is the static take (one MarkerObservations per camera and frame) then the
wand frames (MatchedFrame, stamped as a recording is), fed in lock-step with the node's
``/mocap/progress`` so no queue overflows. A kill comes right after the chosen message
went out, without waiting for the node: it dies wherever it is, mid-callback or
mid-write. After each restart the feeder plays the stream again from its start, as a
restarted replay would: the node must drop what it has already (static frames by camera
and frame, wand frames by stamp) and end with the calibration of an uninterrupted run,
to the last digit (compared as ``test_offline_equals_live``).

Every wait is on a condition (a status, a progress count, a matched subscription), never
on a sleep; ``spin_until`` is the caller's (the suite's scales its deadlines by
``MOCAP_TEST_PATIENCE``). The calibration is started through ``~/calibrate`` with
:class:`~mocap_calib.ros.service_call.ServiceCaller`: the status topic confirms it when
DDS loses the service's response (a client calling right after ``service_is_ready``).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CAMS = ['cam0', 'cam1', 'cam2', 'cam3']
STATIC_FRAMES = 10
WAND_FRAMES = 200
PARAMS: dict[str, Any] = {
    'static_frames': STATIC_FRAMES,
    'wand_frames_target': WAND_FRAMES,
    'method': 'lm',
    'gates.min_coverage': 0.05,
    'status_rate_hz': 20.0,
}
WAND_T0_NS = 100_000_000_000  # the wand take's first stamp (the static take's is 0)
PERIOD_NS = 8_333_333  # 120 Hz
CHUNK = 10  # messages in flight at most (the node's queues hold 100)
STATUS_TOPIC = '/mocap/calibration/status'
#: Factor on every deadline, as the suite's ``spin_until`` (``MOCAP_TEST_PATIENCE``).
PATIENCE = float(os.environ.get('MOCAP_TEST_PATIENCE', '6'))


def simulated_session() -> Any:
    from mocap_calib.lab.simulate import SimConfig, simulate_session

    return simulate_session(
        SimConfig(wand_frames=300, validation_frames=5, static_frames=12),
        np.random.default_rng(4),
    )


def stream(sim: Any) -> list[tuple[str, Any]]:
    """(topic, message) in publication order: the static take, then the wand frames."""
    import mocap_calib_msgs.msg as msgs

    from mocap_calib.io import messages
    from mocap_calib.lab.simulate import truth_wand_samples
    from mocap_calib.ros import conversions as conv

    out: list[tuple[str, Any]] = []
    obs = sim.static.observations
    for f in range(STATIC_FRAMES):
        for ci, c in enumerate(obs.camera_names):
            rows = (obs.frame == f) & (obs.cam_idx == ci)
            fo = messages.FrameObservation(
                c, f, f * PERIOD_NS, obs.uv_px[rows], np.full(int(rows.sum()), np.nan),
                1280, 1024,
            )  # fmt: skip
            out.append((f'/mocap/{c}/markers', conv.markers_msg(fo)))
    w = truth_wand_samples(sim.wand)
    for i in np.flatnonzero(w.valid)[:WAND_FRAMES]:
        m = msgs.MatchedFrame()
        m.frame_index = int(i)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(
            WAND_T0_NS + int(i) * PERIOD_NS, 1_000_000_000
        )
        m.camera_names = CAMS
        for k in range(2):
            mk = msgs.MatchedMarker()
            mk.track_id = k
            cams = np.flatnonzero(w.mask[i, k])
            mk.camera_indices = [int(c) for c in cams]
            mk.u_px = [float(w.uv_px[i, k, c, 0]) for c in cams]
            mk.v_px = [float(w.uv_px[i, k, c, 1]) for c in cams]
            mk.filled = [False] * len(cams)
            p = sim.wand.points_w_mm[i, k]
            mk.position_mm.x, mk.position_mm.y, mk.position_mm.z = (float(x) for x in p)
            mk.position_valid = True
            m.markers.append(mk)
        m.wand_valid = True
        out.append(('/mocap/matched', m))
    return out


def n_static(items: Sequence[tuple[str, Any]]) -> int:
    """Messages of the static take at the stream's start."""
    return sum(1 for t, _ in items if t != '/mocap/matched')


def uninterrupted(ctx: Any, items: Sequence[tuple[str, Any]], out: Path) -> list[Any]:
    """The reference: the same node and stream in-process, never interrupted."""
    from mocap_calib_msgs.srv import StartCalibration
    from rclpy.parameter import Parameter

    from mocap_calib.io.yamlfiles import load_yaml
    from mocap_calib.ros.calibrator_node import CalibratorNode

    node = CalibratorNode(
        context=ctx,
        parameter_overrides=[Parameter('output_dir', value=str(out))]
        + [Parameter(k, value=v) for k, v in PARAMS.items()],
    )
    try:
        assert node._on_calibrate(
            StartCalibration.Request(mode='full'), StartCalibration.Response()
        ).success
        for topic, m in items:
            if topic == '/mocap/matched':
                if node.session.state.name != 'COLLECTING_WAND':
                    node._on_work()
                node._on_matched(m)
            else:
                node._on_markers(m)
        node._on_work()
        assert node.session.state.name == 'PUBLISHED', node.session.message
    finally:
        node.destroy_node()
    return load_yaml(out / 'calibration.yaml')['cameras']  # type: ignore[no-any-return]


def domain() -> int:
    """A domain of our own (``./run test`` sets one; plain pytest may not)."""
    base = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    return 100 + (base + os.getpid()) % 100


def environment(dom: int) -> dict[str, str]:
    """The node process's environment: domain ``dom``, this host only."""
    env = {**os.environ, 'ROS_DOMAIN_ID': str(dom), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        env[var] = str(ROOT / 'config' / 'fastdds.xml')
    return env


class Calibrator:
    """The calibrator_node process (its output kept in a file for a failing run)."""

    def __init__(self, out: Path, env: dict[str, str], log: Path, resume: bool) -> None:
        exe = shutil.which('calibrator_node')
        if exe is None:
            raise FileNotFoundError('calibrator_node is not installed')
        args = [exe, '--ros-args', '-p', f'output_dir:={out}']
        args += ['-p', f'resume:={str(resume).lower()}']
        for k, v in PARAMS.items():
            args += ['-p', f'{k}:={v}']
        self.log = log
        self._fh = open(log, 'w')  # noqa: SIM115
        self.started_ns = time.time_ns()
        self.proc = subprocess.Popen(args, env=env, stdout=self._fh, stderr=subprocess.STDOUT)

    def output(self) -> str:
        self._fh.flush()
        return self.log.read_text()

    def stop(self, sig: int = signal.SIGINT) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if not self._fh.closed:
            self._fh.close()
        return self.proc.returncode


@dataclass
class Outcome:
    """What one session with kills did."""

    cameras: list[Any] | None = None
    kills: list[tuple[int, str]] = field(default_factory=list)  # (message, state then)
    lives: int = 0
    error: str = ''


class Feeder:
    """This process's side: publishers, the status and progress it hears, the service."""

    def __init__(self, ctx: Any, spin_until: Callable[..., bool]) -> None:
        import mocap_calib_msgs.msg as msgs
        import rclpy
        from mocap_calib_msgs.srv import StartCalibration
        from rclpy.executors import SingleThreadedExecutor

        from mocap_calib.ros.progress import PROGRESS_TOPIC, progress_from_msg, progress_qos
        from mocap_calib.ros.service_call import ServiceCaller

        self.msgs = msgs
        self.spin_until = spin_until
        self.peer = rclpy.create_node('fake_rig', context=ctx)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.peer)
        self.statuses: list[Any] = []
        self.progress: list[Any] = []
        self.since_ns = 0  # statuses older than this are a dead node's

        def status(m: Any) -> None:
            if m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec >= self.since_ns:
                self.statuses.append(m)

        self.peer.create_subscription(msgs.CalibrationStatus, STATUS_TOPIC, status, 10)
        self.peer.create_subscription(
            msgs.StreamProgress,
            PROGRESS_TOPIC,
            lambda m: self.progress.append(progress_from_msg(m)),
            progress_qos(),
        )
        self.caller = ServiceCaller(
            self.peer, self.ex, StartCalibration, '/calibrator/calibrate',
            status_topic=STATUS_TOPIC,
        )  # fmt: skip
        self._srv = StartCalibration
        self.pubs: dict[str, Any] = {}
        self.seen: dict[str, set[tuple[int, ...]]] = {}  # topic -> endpoints of dead nodes

    def close(self) -> None:
        self.ex.shutdown()
        self.peer.destroy_node()

    def spin(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        return bool(self.spin_until(self.ex, pred, timeout_s))

    def state(self) -> str:
        return str(self.statuses[-1].state_name) if self.statuses else ''

    def start(self) -> str:
        """Start a full calibration; '' once it is under way, else why not.

        Through :class:`~mocap_calib.ros.service_call.ServiceCaller`: the status topic
        proves the start when DDS loses the service's response.
        """
        from mocap_calib.core.errors import MocapCalibError
        from mocap_calib.ros.service_call import started_run

        if not self.caller.wait_ready(30.0 * PATIENCE):
            return 'no calibrate service'
        try:
            answer = self.caller.call(
                self._srv.Request(mode='full'),
                timeout_s=30.0 * PATIENCE,
                confirm=started_run('full', STATUS_TOPIC),
            )
        except MocapCalibError as err:
            return str(err)
        if answer.answered and not answer.response.success:
            return f'calibrate refused: {answer.response.message}'
        return ''

    def connect(self, topics: Sequence[str]) -> bool:
        """Fresh publishers matched with the new process's subscriptions (a killed one's
        may linger in discovery until its lease ends)."""
        for topic in topics:
            if topic in self.pubs:
                self.peer.destroy_publisher(self.pubs[topic])
            msg_type = self.msgs.MatchedFrame if topic == '/mocap/matched' else (
                self.msgs.MarkerObservations)  # fmt: skip
            self.pubs[topic] = self.peer.create_publisher(msg_type, topic, 100)

        def matched() -> bool:
            for topic in topics:
                infos = self.peer.get_subscriptions_info_by_topic(topic)
                old = self.seen.get(topic, set())
                fresh = any(tuple(i.endpoint_gid) not in old for i in infos)
                if not fresh or self.pubs[topic].get_subscription_count() < len(infos):
                    return False
            return True

        return self.spin(matched, 30.0)

    def forget(self, topics: Sequence[str]) -> None:
        """The endpoints now on the graph belong to a node about to die."""
        for topic in topics:
            self.seen.setdefault(topic, set()).update(
                tuple(i.endpoint_gid) for i in self.peer.get_subscriptions_info_by_topic(topic)
            )

    def taken(self, since_ns: int) -> dict[str, int]:
        """The calibrator's per-topic counts of messages taken (this life's)."""
        mine = [p for p in self.progress if p.node == 'calibrator' and p.stamp_ns >= since_ns]
        return dict(mine[-1].received) if mine else {}


def run_session(
    ctx: Any,
    spin_until: Callable[..., bool],
    items: Sequence[tuple[str, Any]],
    out: Path,
    kill_at: Sequence[int],
    logs: Path,
) -> Outcome:
    """One session killed after each message index of ``kill_at`` (ascending), resumed
    each time, fed from the start after every restart; the calibration it ends with."""
    from mocap_calib.core.errors import MocapCalibError
    from mocap_calib.io.yamlfiles import load_yaml

    env = environment(ctx.get_domain_id())
    topics = sorted({t for t, _ in items})
    outcome = Outcome()
    feeder = Feeder(ctx, spin_until)
    proc: Calibrator | None = None
    try:
        kills = list(kill_at)
        life = 0
        while True:
            proc = Calibrator(out, env, logs / f'life{life}.log', resume=life > 0)
            outcome.lives += 1
            feeder.since_ns = proc.started_ns
            feeder.statuses.clear()
            if not feeder.spin(lambda: bool(feeder.statuses), 60.0):
                outcome.error = f'life {life}: no status\n{proc.output()}'
                return outcome
            if life == 0:
                why = feeder.start()
                if why:
                    outcome.error = f'{why}\n{proc.output()}'
                    return outcome
            if not feeder.connect(topics):
                outcome.error = f'life {life}: the calibrator did not subscribe\n{proc.output()}'
                return outcome
            kill = kills.pop(0) if kills else None
            sent: dict[str, int] = dict.fromkeys(topics, 0)
            for j, (topic, m) in enumerate(items):
                if topic == '/mocap/matched' and feeder.state() != 'collecting_wand':
                    if not feeder.spin(lambda: feeder.state() == 'collecting_wand', 60.0):
                        outcome.error = f'life {life}: state {feeder.state()}\n{proc.output()}'
                        return outcome
                feeder.pubs[topic].publish(m)
                sent[topic] += 1
                if kill is not None and j == kill:
                    break
                if sum(sent.values()) % CHUNK == 0 or j == len(items) - 1:
                    want = tuple(sent.items())

                    def caught_up(
                        since: int = proc.started_ns, want: tuple[tuple[str, int], ...] = want
                    ) -> bool:
                        got = feeder.taken(since)
                        return all(got.get(t, 0) >= n for t, n in want)

                    if not feeder.spin(caught_up, 60.0):
                        outcome.error = f'life {life}: message {j} not taken\n{proc.output()}'
                        return outcome
            if kill is not None:
                feeder.forget(topics)
                proc.stop(signal.SIGKILL)
                outcome.kills.append((kill, feeder.state()))
                life += 1
                continue
            if not feeder.spin(lambda: feeder.state() in ('published', 'failed'), 180.0):
                outcome.error = f'life {life}: never published ({feeder.state()})\n{proc.output()}'
                return outcome
            if feeder.state() != 'published':
                outcome.error = f'{feeder.statuses[-1].message}\n{proc.output()}'
                return outcome
            try:
                outcome.cameras = load_yaml(out / 'calibration.yaml')['cameras']
            except MocapCalibError as err:
                listing = sorted(str(f.relative_to(out)) for f in out.rglob('*'))
                outcome.error = f'published, but {err}; {out}: {listing}\n{proc.output()}'
            return outcome
    finally:
        if proc is not None:
            proc.stop()
        feeder.close()


def kill_points(
    rng: np.random.Generator, items: Sequence[tuple[str, Any]], n: int, n_static_kills: int
) -> list[int]:
    """``n`` distinct message indices, ascending, ``n_static_kills`` of them in the static
    take: any point of static capture and wand collection but the last message (the one
    that ends the collection)."""
    static = n_static(items)
    a = rng.choice(static, size=n_static_kills, replace=False)
    b = static + rng.choice(len(items) - 1 - static, size=n - n_static_kills, replace=False)
    return sorted(int(x) for x in np.concatenate([a, b]))
