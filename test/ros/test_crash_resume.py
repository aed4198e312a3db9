"""kill -9 of the calibrator process mid-wanding, restart with resume:=true: nothing lost.

The calibrator runs as a real process on a private DDS domain; this test process plays
the cameras and the matcher (MarkerObservations, MatchedFrame) and calls the service. The
final calibration must equal an uninterrupted run's on the same inputs to the last digit,
and the previous calibration must stay published (latched CameraInfo) until then.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('mocap_calib_msgs.msg')

from mocap_calib_msgs.srv import StartCalibration  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402

from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.io.yamlfiles import load_yaml, write_calibration  # noqa: E402
from mocap_calib.lab.simulate import SimConfig, simulate_session, truth_wand_samples  # noqa: E402
from mocap_calib.ros.calibrator_node import LATCHED, CalibratorNode  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CAMS = ['cam0', 'cam1', 'cam2', 'cam3']
PARAMS = {
    'static_frames': 10,
    'wand_frames_target': 300,
    'method': 'lm',
    'gates.min_coverage': 0.05,
    'status_rate_hz': 20.0,
}
KILL_AT = 150  # wand frames in when the process is killed


def _domain() -> int:
    """A domain of our own (``./run test`` sets one; plain pytest may not)."""
    base = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    return 100 + (base + os.getpid()) % 100


@pytest.fixture(scope='module')
def session() -> Any:
    return simulate_session(
        SimConfig(wand_frames=400, validation_frames=5, static_frames=12), np.random.default_rng(4)
    )


def _wand_msgs(s: Any, matched_msg: Callable[..., Any]) -> list[Any]:
    """The first 300 valid wand frames as MatchedFrame messages (conftest's matched_msg)."""
    w = truth_wand_samples(s.wand)
    return [
        matched_msg(int(i), w.uv_px[i], w.mask[i], s.wand.points_w_mm[i])
        for i in np.flatnonzero(w.valid)[:300]
    ]


def _uninterrupted(ctx: Context, out: Path, static: list[Any], wand: list[Any]) -> list[Any]:
    """The reference: the same node and inputs in-process, never interrupted."""
    node = CalibratorNode(
        context=ctx,
        parameter_overrides=[Parameter('output_dir', value=str(out))]
        + [Parameter(k, value=v) for k, v in PARAMS.items()],
    )
    try:
        assert node._on_calibrate(
            StartCalibration.Request(mode='full'), StartCalibration.Response()
        )
        for m in static:
            node._on_markers(m)
        node._on_work()
        for m in wand:
            node._on_matched(m)
        node._on_work()
        assert node.session.state.name == 'PUBLISHED', node.session.message
    finally:
        node.destroy_node()
    return load_yaml(out / 'calibration.yaml')['cameras']  # type: ignore[no-any-return]


class _Calibrator:
    """The calibrator_node process (stdout/stderr kept in files for a failing test)."""

    def __init__(self, exe: str, out: Path, env: dict[str, str], log: Path, **extra: Any) -> None:
        args = [exe, '--ros-args', '-p', f'output_dir:={out}']
        for k, v in {**PARAMS, **extra}.items():
            args += ['-p', f'{k}:={str(v).lower() if isinstance(v, bool) else v}']
        self.log = log
        self._fh = open(log, 'w')  # noqa: SIM115
        self.proc = subprocess.Popen(args, env=env, stdout=self._fh, stderr=subprocess.STDOUT)

    def output(self) -> str:
        if not self._fh.closed:  # (stop() closes it; the log is still there)
            self._fh.flush()
        return self.log.read_text()

    def stop(self, sig: int = signal.SIGINT) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._fh.close()
        return self.proc.returncode


@pytest.fixture
def dds(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[Context, dict[str, str]]]:
    """A context on a private domain, and the environment for the node processes."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        monkeypatch.setenv(var, str(ROOT / 'config' / 'fastdds.xml'))
    domain = _domain()
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain)}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        yield ctx, env
    finally:
        ctx.try_shutdown()


def test_kill_9_mid_wanding_then_resume_gives_the_same_calibration(
    dds: tuple[Context, dict[str, str]],
    ros_context: Any,
    session: Any,
    tmp_path: Path,
    spin_until: Callable[..., bool],
    static_marker_msgs: Any,
    call_service: Callable[..., Any],
    matched_msg: Callable[..., Any],
) -> None:
    exe = shutil.which('calibrator_node')
    if exe is None:
        pytest.skip('calibrator_node is not installed')
    ctx, env = dds
    static, wand = static_marker_msgs(session), _wand_msgs(session, matched_msg)
    reference = _uninterrupted(ros_context, tmp_path / 'reference', static, wand)
    out = tmp_path / 'crash'
    previous = Rig(tuple(c.replace(K=c.K + np.diag([3.0, 3.0, 0.0])) for c in session.rig.cameras))
    write_calibration(out, previous)  # the calibration in force before this session

    peer = rclpy.create_node('fake_rig', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(peer)
    statuses: list[Any] = []
    peer.create_subscription(
        msgs.CalibrationStatus, '/mocap/calibration/status', statuses.append, 10
    )
    marker_pubs = [peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', 100)
                   for c in CAMS]  # fmt: skip

    def status(pred: Callable[[Any], bool], timeout_s: float = 20.0) -> bool:
        return spin_until(ex, lambda: bool(statuses) and pred(statuses[-1]), timeout_s)

    def feed(pub: Any, frames: list[Any], first: int) -> None:
        """Lock-step: publish 25 frames, wait until the node has them all."""
        for j in range(0, len(frames), 25):
            for m in frames[j : j + 25]:
                pub.publish(m)
            n = first + min(j + 25, len(frames))
            assert status(lambda st, n=n: st.wand_frames == n), (n, statuses[-1].wand_frames)

    def camera_info() -> list[Any]:
        got: list[Any] = []
        peer.create_subscription(
            CameraInfo, '/mocap/calibration/cam0/camera_info', got.append, LATCHED
        )
        assert spin_until(ex, lambda: bool(got), 10.0)
        return got

    first = _Calibrator(exe, out, env, tmp_path / 'first.log')
    second = None
    try:
        # The product's call (a response DDS lost is made good by the status: CI lost one)
        start = StartCalibration.Request(mode='full')
        answer = call_service(peer, ex, StartCalibration, '/calibrator/calibrate', start, 20.0,
                              started='full')  # fmt: skip
        assert answer.response is None or answer.response.success, (answer, first.output())
        assert list(camera_info()[-1].k) == list(previous.cameras[0].K.ravel())
        assert spin_until(ex, lambda: all(p.get_subscription_count() for p in marker_pubs), 10.0)
        for i, m in enumerate(static):
            marker_pubs[i % 4].publish(m)
        assert status(lambda st: st.state_name == 'collecting_wand'), first.output()
        matched_pub = peer.create_publisher(msgs.MatchedFrame, '/mocap/matched', 100)
        assert spin_until(ex, lambda: matched_pub.get_subscription_count() > 0, 10.0)
        feed(matched_pub, wand[:KILL_AT], 0)

        first.stop(signal.SIGKILL)  # in the middle of wanding
        assert first.proc.returncode == -signal.SIGKILL
        lines = (out / 'session.log').read_text().splitlines()
        assert sum(line.startswith('W ') for line in lines) == KILL_AT
        old = {
            tuple(i.endpoint_gid) for i in peer.get_subscriptions_info_by_topic('/mocap/matched')
        }
        statuses.clear()

        second = _Calibrator(exe, out, env, tmp_path / 'second.log', resume=True)
        # (a status the killed process sent before it died may still come in: not this)
        assert status(
            lambda st: (
                st.state_name == 'collecting_wand'
                and st.wand_frames == KILL_AT
                and 'resumed' in st.message
            )
        ), second.output()
        # Still the previous calibration for anyone who joins now.
        assert list(camera_info()[-1].k) == list(previous.cameras[0].K.ravel())
        # A fresh publisher, matched with the new process's subscription (the killed one's
        # may linger in discovery until its lease ends).
        matched_pub = peer.create_publisher(msgs.MatchedFrame, '/mocap/matched', 100)

        def matched_new() -> bool:
            infos = peer.get_subscriptions_info_by_topic('/mocap/matched')
            fresh = any(tuple(i.endpoint_gid) not in old for i in infos)
            return fresh and matched_pub.get_subscription_count() >= len(infos)

        assert spin_until(ex, matched_new, 20.0)
        feed(matched_pub, wand[KILL_AT:], KILL_AT)
        assert status(lambda st: st.state_name == 'published', 60.0), second.output()
        result = load_yaml(out / 'calibration.yaml')['cameras']
        assert result == reference  # to the last digit
        assert (out / 'session.done').exists() and not (out / 'session.log').exists()
        assert list(camera_info()[-1].k) == result[0]['camera_matrix']
    finally:
        first.stop(signal.SIGKILL)
        if second is not None:
            assert second.stop() in (0, -signal.SIGINT), second.output()
        ex.shutdown()
        peer.destroy_node()
