"""The live graph across hosts: network namespaces joined by veth links.

The camera side (a replay of the session's marker topics and take records) runs in one
namespace, the matcher and the calibrator (``mocap-calib live``) in another, over UDP
only (no shared memory, no ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``): what two
machines on a switch see (:mod:`mocap_calib.lab.netns`). Needs root and ``ip netns``
(skipped with the reason otherwise); the namespaces (and their links) are removed
whatever happens. Traffic stays on the veth links.

Nothing here depends on timing: the link goes down while the camera host's replay holds
at a known point of the wand take (so the cut is mid-take whatever the load), and it
stays down for at least 3 s and until the status has reported the silent cameras.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

pytest.importorskip('mocap_calib_msgs.msg')

from mocap_calib.io.session_log import read_session_log  # noqa: E402
from mocap_calib.lab.netns import Network, stop, why_not  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
BAG = 'bags/paper4_session'
CAMS = ('cam0', 'cam1', 'cam2', 'cam3')
CAMERA_HOST = Path(__file__).with_name('camera_host.py')
#: Where the camera host holds while the link is cut: seconds of recording into the wand
#: take (240 of its 1000 frames at 120 Hz; the target below needs more).
PAUSE_S = 2.0
FIRST_WAND_FRAME = 30  # the bag's wand take: frames 30..1029
#: How the status names the camera host's silence: its cameras, all at once.
SILENT = "cameras 'cam0', 'cam1', 'cam2', 'cam3' silent since"
#: Shortest outage, s (the issue's 3 s).
OUTAGE_S = 3.0
#: Longest wait for any one step, s: a bound on a hang, far above what a loaded machine
#: needs, never a measure of speed.
STEP_S = 600.0

WHY_NOT = why_not()
pytestmark = pytest.mark.skipif(bool(WHY_NOT), reason=WHY_NOT or 'runs')


@pytest.fixture
def network(tmp_path: Path) -> Iterator[Network]:
    net = Network(f'{os.getpid() % 100000}')
    try:
        net.up(tmp_path)
        yield net
    finally:
        net.down()


def _wait(done: Callable[[], bool], what: str, procs: dict[str, subprocess.Popen[bytes]],
          logs: dict[str, Path]) -> None:  # fmt: skip
    """Poll ``done`` until true; fail naming ``what`` (and showing the logs) if a process
    died first or :data:`STEP_S` passed."""
    deadline = time.monotonic() + STEP_S
    while not done():
        dead = [f'{n} exited {p.returncode}' for n, p in procs.items() if p.poll() is not None]
        if dead or time.monotonic() > deadline:
            tails = ''.join(f'\n--- {n}:\n' + f.read_text(errors='replace')[-3000:]
                            for n, f in logs.items() if f.exists())  # fmt: skip
            pytest.fail(f'waiting for {what}: {", ".join(dead) or "no end"}{tails}')
        time.sleep(0.1)


def _trigger(net: Network, env: dict[str, str]) -> None:
    """Start a full calibration across the link (the service may take a while to show)."""
    deadline = time.monotonic() + STEP_S
    while True:
        done = net.exec(net.b, [PY, '-m', 'mocap_calib.cli', 'trigger', '--timeout', '20'],
                        env, cwd=ROOT, timeout_s=120)  # fmt: skip
        if done.returncode == 0 or time.monotonic() > deadline:
            break
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.timeout(2 * STEP_S)
def test_calibrates_across_two_hosts_and_rides_out_a_link_down(
    network: Network, tmp_path: Path
) -> None:
    net = network
    out_dir = tmp_path / 'out'
    override = tmp_path / 'override.yaml'
    override.write_text(yaml.safe_dump({'calibrator': {'ros__parameters': {
        'output_dir': str(out_dir), 'wand_frames_target': 600, 'stall_s': 1.0}}}))  # fmt: skip
    env_a, env_b = net.env_a(tmp_path), net.env_b(tmp_path)
    logs = {n: tmp_path / f'{n}.log' for n in ('status', 'live', 'cameras')}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    ready, go = tmp_path / 'held', tmp_path / 'go'
    try:
        # --recording: the camera host replays a recording (the matcher waits for late
        # cameras as live --replay has it, so the outage loses no frame)
        live = [PY, '-m', 'mocap_calib.cli', 'live', '--params', 'config/paper4.yaml',
                '--params', str(override), '--no-visualizer', '--recording']  # fmt: skip
        procs['live'] = net.run(net.b, live, env_b, logs['live'], cwd=ROOT)
        replay = ['--rate', '1', '--start', 'trigger', '--wait-topic', '/mocap/*/markers',
                  '--wait-count', '2', '--paced-by', 'matcher', 'calibrator', '--topics',
                  *(f'/mocap/{c}/markers' for c in CAMS), '/mocap/session/takes']  # fmt: skip
        procs['cameras'] = net.run(
            net.a, [PY, str(CAMERA_HOST), str(PAUSE_S), str(ready), str(go), '--', BAG, *replay],
            env_a, logs['cameras'], cwd=ROOT,
        )  # fmt: skip
        _trigger(net, env_b)
        procs['status'] = net.run(net.b, [PY, '-m', 'mocap_calib.cli', 'status', '--until',
                                          'published', '--timeout', str(STEP_S)], env_b,
                                  logs['status'], cwd=ROOT)  # fmt: skip
        # The camera host holds PAUSE_S into the wand take: cut its link there.
        _wait(ready.exists, 'the camera host to hold mid wand take', procs, logs)
        shown_before = len(logs['status'].read_bytes())
        net.link_down()
        go.touch()  # the replay goes on, into a link that is down
        t_down = time.monotonic()

        def reported() -> bool:  # the status names the silent cameras, after the cut
            lines = logs['status'].read_bytes()[shown_before:].decode(errors='replace')
            return time.monotonic() - t_down >= OUTAGE_S and any(
                line.startswith('STALLED: no matched wand frame for') and SILENT in line
                for line in lines.splitlines()
            )  # fmt: skip

        _wait(reported, 'the status to report the silent cameras', procs, logs)
        net.link_up()
        # ... and the take continues, to a published calibration
        status = procs['status']
        # (the camera host may be done: its replay ends with the bag)
        _wait(lambda: status.poll() is not None, 'a published calibration',
              {'live': procs['live']}, logs)  # fmt: skip
        shown = logs['status'].read_text()
        assert status.returncode == 0, shown[-2000:] + logs['live'].read_text()[-3000:]
        assert 'calibrator: published (full)' in shown
        assert (out_dir / 'calibration.yaml').is_file()
        assert 'camera host: going on' in logs['cameras'].read_text()
        # The session file: wand frames from both sides of the cut, and the stall in words
        # (begun and over), as the calibrator's log has them.
        records = read_session_log(out_dir / 'session.done', len(CAMS))
        held_at = FIRST_WAND_FRAME + round(PAUSE_S * 120)
        frames = [w[0] for w in records.wand]
        assert len(frames) == 600
        assert min(frames) < held_at < max(frames)
        events = [text for _, text in records.events]
        assert any(e.startswith('stall: no matched wand frame for') and SILENT in e
                   for e in events), events  # fmt: skip
        assert any(e.startswith('stall over after') for e in events), events
        assert 'no matched wand frame for' in logs['live'].read_text()
        table = shown[shown.rindex('camera  static') :].splitlines()[: len(CAMS) + 1]
        print('\n'.join(['', 'last status (received dropped late per camera):', *table]))
    finally:
        for name in ('status', 'cameras', 'live'):
            stop(procs.get(name))
