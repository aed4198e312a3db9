"""Nothing lost: a kill -9 mid-write leaves a whole file, the published calibration stays
published until a new one passes its gates, and a failed session's data are kept.

The crash-and-resume of a whole calibration over real DDS is in
``test/ros/test_crash_resume.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from mocap_calib.core.geometry.camera import Rig
from mocap_calib.io.atomic import remove_stale_temporaries
from mocap_calib.io.yamlfiles import (
    camera_info_mapping,
    load_yaml,
    rig_to_mapping,
    sync_camera_files,
    write_calibration,
)
from mocap_calib.lab.simulate import SimSession, truth_wand_samples

CHILD = r"""
import sys
from pathlib import Path
from mocap_calib.io.yamlfiles import read_calibration, write_calibration
out, a, b = (Path(p) for p in sys.argv[1:4])
rigs = [read_calibration(a / 'calibration.yaml'), read_calibration(b / 'calibration.yaml')]
i = 0
while True:
    write_calibration(out, rigs[i % 2], extra={'version': 'AB'[i % 2]})
    print(i, flush=True)
    i += 1
"""


def _shifted(rig: Rig, mm: float) -> Rig:
    """Another version of ``rig``: moved by ``mm`` and focal lengths ``mm`` px longer."""
    return Rig(tuple(
        c.replace(t_cw_mm=c.t_cw_mm + mm, K=c.K + np.diag([mm, mm, 0.0])) for c in rig.cameras
    ))  # fmt: skip


def test_kill_9_during_the_result_write_leaves_old_or_new_whole(
    sim: SimSession, tmp_path: Path
) -> None:
    versions = {'A': sim.rig, 'B': _shifted(sim.rig, 1.0)}
    for v, rig in versions.items():
        write_calibration(tmp_path / v, rig, extra={'version': v})
    out = tmp_path / 'out'
    rng = np.random.default_rng(0)
    seen_versions = set()
    repaired = stale = 0
    for trial in range(8):
        child = subprocess.Popen(
            [sys.executable, '-c', CHILD, str(out), str(tmp_path / 'A'), str(tmp_path / 'B')],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert child.stdout is not None
            for _ in range(int(rng.integers(1, 6))):  # wait for a few completed writes
                assert child.stdout.readline(), 'the writer died on its own'
            # The fault itself: the kill lands at a random point of the next write.
            t_end = time.perf_counter() + float(rng.uniform(0.0, 0.01))
            while time.perf_counter() < t_end:
                pass
            os.kill(child.pid, signal.SIGKILL)
        finally:
            child.wait(timeout=30)
        assert child.returncode == -signal.SIGKILL
        data = load_yaml(out / 'calibration.yaml')  # parses: never a torn file
        v = data['version']
        seen_versions.add(v)
        assert data['cameras'] == rig_to_mapping(versions[v])['cameras'], trial
        for cam in sim.rig.cameras:  # every camera file is one whole version
            info = load_yaml(out / f'{cam.name}.yaml')
            assert info in (
                yaml.safe_load(yaml.safe_dump(camera_info_mapping(r.cameras[r.index(cam.name)])))
                for r in versions.values()
            )
        prev = load_yaml(out / 'calibration.yaml.prev')
        assert prev['version'] in versions
        # At start-up the camera files are brought back in line with calibration.yaml,
        # and what a killed write left behind is removed (the files only, never a result).
        repaired += bool(sync_camera_files(out))
        stale += len(remove_stale_temporaries(out))
        assert not [p.name for p in out.iterdir() if p.name.endswith('.tmp')]
        assert (out / 'calibration.yaml').is_file()
        for cam in versions[v].cameras:
            assert load_yaml(out / f'{cam.name}.yaml') == yaml.safe_load(
                yaml.safe_dump(camera_info_mapping(cam))
            )
    print(f'kill -9 x8: calibration.yaml versions {sorted(seen_versions)}, camera files '
          f'repaired after {repaired} kills, {stale} stale temporaries removed')  # fmt: skip


# ---------------------------------------------------- the previous one stays published


@pytest.fixture
def ros(ros_context: Any) -> Any:
    pytest.importorskip('mocap_calib_msgs.msg')
    return ros_context


@pytest.mark.usefixtures('no_node_reports')  # reads no report (conftest)
def test_previous_calibration_stays_published_until_a_new_one_passes(
    ros: Any,
    sim: SimSession,
    tmp_path: Path,
    spin_until: Any,
    matched_msg: Any,
    small_calibrator: Any,
) -> None:
    import rclpy
    from mocap_calib_msgs.msg import RigCalibration
    from mocap_calib_msgs.srv import StartCalibration
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CameraInfo

    from mocap_calib.io import messages
    from mocap_calib.ros import conversions as conv
    from mocap_calib.ros.calibrator_node import LATCHED

    previous = _shifted(sim.rig, 0.5)
    write_calibration(tmp_path, previous)  # written by the CLI: no static samples
    before = (tmp_path / 'calibration.yaml').read_bytes()
    # this run must fail its gates
    node = small_calibrator(ros, tmp_path, {'gates.max_reprojection_rms_px': 0.001})
    peer = rclpy.create_node('peer', context=ros)
    ex = SingleThreadedExecutor(context=ros)
    ex.add_node(node)
    ex.add_node(peer)

    def late_joiner() -> tuple[list[Any], list[Any]]:
        """New latched subscribers: what a node starting now would be given."""
        infos: list[Any] = []
        rigs: list[Any] = []
        peer.create_subscription(
            CameraInfo, '/mocap/calibration/cam0/camera_info', infos.append, LATCHED
        )
        peer.create_subscription(RigCalibration, '/mocap/rig', rigs.append, LATCHED)
        assert spin_until(ex, lambda: bool(infos) and bool(rigs), 10.0)
        return infos, rigs

    try:
        infos, rigs = late_joiner()
        assert list(infos[-1].k) == list(previous.cameras[0].K.ravel())
        assert rigs[-1].gates_passed and rigs[-1].message == 'previous calibration'
        req = StartCalibration.Request(mode='full')
        assert node._on_calibrate(req, StartCalibration.Response()).success
        obs = sim.static.observations
        for f in range(10):
            for ci, c in enumerate(previous.names):
                rows = (obs.frame == f) & (obs.cam_idx == ci)
                node._on_markers(
                    conv.markers_msg(
                        messages.FrameObservation(
                            c, f, f, obs.uv_px[rows], np.full(int(rows.sum()), np.nan), 1280, 1024
                        )
                    )
                )
        node._on_work()
        # The initial rig goes to the matcher (gates_passed false); CameraInfo stays.
        infos, rigs = late_joiner()
        assert not rigs[-1].gates_passed
        assert list(infos[-1].k) == list(previous.cameras[0].K.ravel())
        w = truth_wand_samples(sim.wand)
        for i in np.flatnonzero(w.valid)[:300]:
            node._on_matched(matched_msg(int(i), w.uv_px[i], w.mask[i], sim.wand.points_w_mm[i]))
        node._on_work()
        assert node.session.state.name == 'FAILED'
        assert 'max_reprojection_rms_px' in node.session.message
        infos, rigs = late_joiner()
        assert rigs[-1].gates_passed and rigs[-1].message.startswith(
            'previous calibration (the new one failed: quality gates failed'
        )
        assert messages.rig_from_msg(rigs[-1]).cameras[2].t_cw_mm.tolist() == (
            previous.cameras[2].t_cw_mm.tolist()
        )
        assert list(infos[-1].k) == list(previous.cameras[0].K.ravel())
        assert (tmp_path / 'calibration.yaml').read_bytes() == before
        assert (tmp_path / 'candidate' / 'calibration.yaml').exists()
        # The failed session's data are kept: a new start moves them aside, not over.
        log = node.log_path.read_text()
        assert node._on_calibrate(req, StartCalibration.Response()).success
        assert (tmp_path / 'session.log.failed').read_text() == log
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.destroy_node()


def _plain_node(ctx: Any, out: Path, **extra: Any) -> Any:
    from rclpy.parameter import Parameter

    from mocap_calib.ros.calibrator_node import CalibratorNode

    params = {'output_dir': str(out), 'static_frames': 10, **extra}
    return CalibratorNode(
        context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
    )


def test_a_session_file_that_cannot_be_resumed_is_kept(ros: Any, tmp_path: Path) -> None:
    log = tmp_path / 'session.log'
    text = '# mocap_calib/session/1 {"mode": "full", "cameras": ["cam0"]}\nS 0 0 1.0 2.0\n'
    log.write_text(text)  # another camera list: not this rig's session
    node = _plain_node(ros, tmp_path, resume=True)
    try:
        assert node.session.state.name == 'IDLE'
        assert not log.exists() and (tmp_path / 'session.log.unresumable').read_text() == text
    finally:
        node.destroy_node()


def test_an_unresumed_session_file_is_not_overwritten(ros: Any, tmp_path: Path) -> None:
    from mocap_calib_msgs.srv import StartCalibration

    log = tmp_path / 'session.log'
    log.write_text('# mocap_calib/session/1 {}\nW 1 nan 1\n')  # an earlier process's data
    node = _plain_node(ros, tmp_path)  # started without resume:=true
    try:
        assert node._on_calibrate(StartCalibration.Request(), StartCalibration.Response()).success
        assert (tmp_path / 'session.log.abandoned').read_text().endswith('W 1 nan 1\n')
        assert log.read_text().startswith('# mocap_calib/session/1 ')  # the new session
    finally:
        node.destroy_node()
