"""The live graph across hosts: network namespaces joined by veth links.

The camera side (a replay of the session's marker topics and take records) runs in one
namespace, the matcher and the calibrator (``mocap-calib live``) in another, over UDP
only (no shared memory, no ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``): what two
machines on a switch see (:mod:`mocap_calib.lab.netns`). Needs root and ``ip netns``
(skipped with the reason otherwise); the namespaces (and their links) are removed
whatever happens. Traffic stays on the veth links.

Beside it, at the same time, the same calibration runs between two more namespaces
whose link is lossy (a third namespace in the middle runs ``mocap_calib.lab.impair``:
2 % of the frames lost each way, 20 +- 10 ms delay; ``tc netem`` in user space): it
publishes, with a validation mean within 5 % of the clean link's (issue 13's target;
``bench/bench_lossy_link.py`` measures the two apart).

Nothing here depends on timing: the link goes down while the camera host's replay holds
at a known point of the wand take (so the cut is mid-take whatever the load), and it
stays down for at least 3 s and until the status has reported the silent cameras.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

pytest.importorskip('mocap_calib_msgs.msg')

from mocap_calib.io.session_log import read_session_log  # noqa: E402
from mocap_calib.lab.impair import Impairment  # noqa: E402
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


@pytest.fixture
def lossy_network(tmp_path: Path) -> Iterator[Network]:
    net = Network(f'l{os.getpid() % 100000}', Impairment(0.02, 0.020, 0.010, seed=1))
    (tmp_path / 'lossy').mkdir()
    try:
        net.up(tmp_path / 'lossy')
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


class Calibration:
    """One calibration from a camera host's replay to a calibration host's nodes.

    The camera host (test/ros/camera_host.py) holds :data:`PAUSE_S` into the wand take
    until the file ``go`` exists; the calibration host runs ``live --recording`` (the
    matcher waits for late cameras as ``live --replay`` has it, so nothing is lost).
    """

    def __init__(self, net: Network, folder: Path) -> None:
        self.net, self.folder = net, folder
        self.out_dir = folder / 'out'
        self.ready, self.go = folder / 'held', folder / 'go'
        self.logs = {n: folder / f'{n}.log' for n in ('status', 'live', 'cameras')}
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.env_a, self.env_b = net.env_a(folder), net.env_b(folder)

    def start(self) -> None:
        override = self.folder / 'override.yaml'
        override.write_text(yaml.safe_dump({'calibrator': {'ros__parameters': {
            'output_dir': str(self.out_dir), 'wand_frames_target': 600,
            'stall_s': 1.0}}}))  # fmt: skip
        net = self.net
        live = [PY, '-m', 'mocap_calib.cli', 'live', '--params', 'config/paper4.yaml',
                '--params', str(override), '--no-visualizer', '--recording']  # fmt: skip
        self.procs['live'] = net.run(net.b, live, self.env_b, self.logs['live'], cwd=ROOT)
        replay = ['--rate', '1', '--start', 'trigger', '--wait-topic', '/mocap/*/markers',
                  '--wait-count', '2', '--paced-by', 'matcher', 'calibrator', '--topics',
                  *(f'/mocap/{c}/markers' for c in CAMS), '/mocap/session/takes']  # fmt: skip
        cameras = [PY, str(CAMERA_HOST), str(PAUSE_S), str(self.ready), str(self.go), '--',
                   BAG, *replay]  # fmt: skip
        self.procs['cameras'] = net.run(net.a, cameras, self.env_a, self.logs['cameras'],
                                        cwd=ROOT)  # fmt: skip

    def trigger(self) -> None:
        """Start a full calibration across the link (the service may take a while to
        show), then watch its status into ``status.log``."""
        net, deadline = self.net, time.monotonic() + STEP_S
        while True:
            done = net.exec(net.b, [PY, '-m', 'mocap_calib.cli', 'trigger', '--timeout', '20'],
                            self.env_b, cwd=ROOT, timeout_s=120)  # fmt: skip
            if done.returncode == 0 or time.monotonic() > deadline:
                break
        assert done.returncode == 0, done.stdout + done.stderr
        self.procs['status'] = net.run(net.b, [PY, '-m', 'mocap_calib.cli', 'status', '--until',
                                               'published', '--timeout', str(STEP_S)],
                                       self.env_b, self.logs['status'], cwd=ROOT)  # fmt: skip

    def wait(self, done: Callable[[], bool], what: str, *, cameras: bool = True) -> None:
        procs = {k: v for k, v in self.procs.items() if k != 'status'}
        if not cameras:  # (the camera host may be done: its replay ends with the bag)
            procs.pop('cameras', None)
        _wait(done, what, procs, self.logs)

    def published(self) -> str:
        """Wait for the published calibration; the status output."""
        status = self.procs['status']
        self.wait(lambda: status.poll() is not None, 'a published calibration', cameras=False)
        shown = self.logs['status'].read_text()
        assert status.returncode == 0, shown[-2000:] + self.logs['live'].read_text()[-3000:]
        assert 'calibrator: published (full)' in shown
        assert (self.out_dir / 'calibration.yaml').is_file()
        return shown

    def validation(self) -> dict[str, float]:
        """``mocap-calib validate`` of the published rig on the bag's validation takes."""
        out = self.folder / 'validation.json'
        done = subprocess.run([PY, '-m', 'mocap_calib.cli', 'validate', '--rig',
                               str(self.out_dir / 'calibration.yaml'), '--bag', BAG, '--json',
                               str(out)], cwd=ROOT, capture_output=True, text=True)  # fmt: skip
        assert done.returncode == 0, done.stderr
        return dict(json.loads(out.read_text()))

    def stop(self) -> None:
        for name in ('status', 'cameras', 'live'):
            stop(self.procs.get(name))


def _counters(shown: str) -> list[str]:
    """The last status table's camera rows (received, dropped, late at their ends)."""
    return shown[shown.rindex('camera  static') :].splitlines()[: len(CAMS) + 1]


@pytest.mark.timeout(3 * STEP_S)
def test_calibrates_across_two_hosts_rides_out_a_link_down_and_a_lossy_link(
    network: Network, lossy_network: Network, tmp_path: Path
) -> None:
    clean = Calibration(network, tmp_path)
    lossy = Calibration(lossy_network, tmp_path / 'lossy')
    lossy.go.touch()  # the lossy link is not cut: its camera host does not hold
    try:
        clean.start()
        lossy.start()
        clean.trigger()
        lossy.trigger()
        # The camera host holds PAUSE_S into the wand take: cut its link there.
        clean.wait(clean.ready.exists, 'the camera host to hold mid wand take')
        shown_before = len(clean.logs['status'].read_bytes())
        network.link_down()
        clean.go.touch()  # the replay goes on, into a link that is down
        t_down = time.monotonic()

        def reported() -> bool:  # the status names the silent cameras, after the cut
            lines = clean.logs['status'].read_bytes()[shown_before:].decode(errors='replace')
            return time.monotonic() - t_down >= OUTAGE_S and any(
                line.startswith('STALLED: no matched wand frame for') and SILENT in line
                for line in lines.splitlines()
            )  # fmt: skip

        clean.wait(reported, 'the status to report the silent cameras')
        network.link_up()
        # ... and the take continues, to a published calibration
        shown = clean.published()
        assert 'camera host: going on' in clean.logs['cameras'].read_text()
        # The session file: wand frames from both sides of the cut, and the stall in words
        # (begun and over), as the calibrator's log has them.
        records = read_session_log(clean.out_dir / 'session.done', len(CAMS))
        held_at = FIRST_WAND_FRAME + round(PAUSE_S * 120)
        frames = [w[0] for w in records.wand]
        assert len(frames) == 600
        assert min(frames) < held_at < max(frames)
        events = [text for _, text in records.events]
        assert any(e.startswith('stall: no matched wand frame for') and SILENT in e
                   for e in events), events  # fmt: skip
        assert any(e.startswith('stall over after') for e in events), events
        assert 'no matched wand frame for' in clean.logs['live'].read_text()
        # The lossy link: published, as good as the clean link's (validation takes)
        shown_lossy = lossy.published()
    finally:
        clean.stop()
        lossy.stop()
    bridge = lossy_network.stop_bridge()
    lost = [int(n) for n in re.findall(r'(\d+) lost', bridge)]
    assert len(lost) == 2 and min(lost) > 0, bridge  # frames were lost both ways
    v_clean, v_lossy = clean.validation(), lossy.validation()
    ratio = v_lossy['mean_mm'] / v_clean['mean_mm']
    same = (
        yaml.safe_load((clean.out_dir / 'calibration.yaml').read_text())['cameras']
        == (yaml.safe_load((lossy.out_dir / 'calibration.yaml').read_text())['cameras'])
    )
    print('\n'.join([
        '', 'clean link, cut mid-take (received dropped late per camera):', *_counters(shown),
        'lossy link:', *_counters(shown_lossy), f'  {bridge}',
        f'validation mean: clean {v_clean["mean_mm"]:.4f} mm, lossy {v_lossy["mean_mm"]:.4f} mm '
        f'(x{ratio:.4f}); rigs {"identical to the last digit" if same else "differ"}',
    ]))  # fmt: skip
    assert abs(ratio - 1.0) <= 0.05
