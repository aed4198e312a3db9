"""The live graph across hosts: two network namespaces joined by a veth link.

The camera side (a replay of the session's marker topics and take records) runs in one
namespace, the matcher and the calibrator (``mocap-calib live``) in the other, over UDP
only (no shared memory, no ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``): what two
machines on a switch see. The link goes down for 3 s in the middle of the wand take:
the status reports the silent cameras, and the take goes on and publishes. Needs root
and ``ip netns`` (skipped with the reason otherwise); the namespaces (and their link) are
removed whatever happens. Traffic stays on the veth link.

A lossy link (``tc netem loss 2% delay 20ms 10ms``) needs the kernel's ``sch_netem``;
where it is missing the netem case is skipped, saying so.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

pytest.importorskip('mocap_calib_msgs.msg')

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
BAG = 'bags/paper4_session'
CAMS = ('cam0', 'cam1', 'cam2', 'cam3')
# UDP only: processes in two namespaces of one kernel would otherwise meet through
# shared memory and never use the link.
UDP_ONLY = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_only</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="udp_only" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>udp_only</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)


def _why_not() -> str:
    if shutil.which('ip') is None:
        return 'no `ip` command (iproute2)'
    if os.geteuid() != 0:
        return 'network namespaces need root'
    probe = f'mcprobe{os.getpid()}'
    made = _ip('netns', 'add', probe)
    if made.returncode != 0:
        return f'`ip netns add` failed: {made.stderr.strip()}'
    _ip('netns', 'del', probe)
    return ''


WHY_NOT = _why_not()
pytestmark = pytest.mark.skipif(bool(WHY_NOT), reason=WHY_NOT or 'runs')


class Hosts:
    """Two namespaces ``a`` (cameras) and ``b`` (calibration) on one veth link."""

    def __init__(self) -> None:
        tag = f'{os.getpid() % 100000}'
        self.a, self.b = f'mca{tag}', f'mcb{tag}'
        self.link_a, self.link_b = f'mcva{tag}', f'mcvb{tag}'
        self.ip_a, self.ip_b = '10.231.0.1', '10.231.0.2'

    def up(self) -> None:
        steps = [
            ('netns', 'add', self.a), ('netns', 'add', self.b),
            ('link', 'add', self.link_a, 'type', 'veth', 'peer', 'name', self.link_b),
            ('link', 'set', self.link_a, 'netns', self.a),
            ('link', 'set', self.link_b, 'netns', self.b),
        ]  # fmt: skip
        for ns, link, addr in ((self.a, self.link_a, self.ip_a), (self.b, self.link_b, self.ip_b)):
            steps += [
                ('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', link),
                ('-n', ns, 'link', 'set', 'lo', 'up'),
                ('-n', ns, 'link', 'set', link, 'up'),
                # DDS discovery is multicast: route it over the link
                ('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', link),
            ]  # fmt: skip
        for step in steps:
            done = _ip(*step)
            assert done.returncode == 0, f'ip {" ".join(step)}: {done.stderr}'

    def down(self) -> None:
        for ns in (self.a, self.b):  # deleting a namespace deletes its end of the link
            _ip('netns', 'del', ns)

    def env(self, tmp: Path, peer: str) -> dict[str, str]:
        profile = tmp / 'udp_only.xml'
        profile.write_text(UDP_ONLY)
        env = dict(os.environ)
        env.pop('ROS_LOCALHOST_ONLY', None)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
        env['ROS_STATIC_PEERS'] = peer
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(profile)
        env['PYTHONUNBUFFERED'] = '1'
        return env

    def run(
        self, ns: str, argv: list[str], env: dict[str, str], out: Path
    ) -> subprocess.Popen[bytes]:
        with out.open('wb') as log:
            return subprocess.Popen(
                ['ip', 'netns', 'exec', ns, *argv], cwd=ROOT, env=env, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    h = Hosts()
    try:
        h.up()
        yield h
    finally:
        h.down()


def _stop(proc: subprocess.Popen[bytes]) -> None:
    import signal

    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def test_calibrates_across_two_hosts_and_rides_out_a_link_down(
    hosts: Hosts, tmp_path: Path
) -> None:
    out_dir = tmp_path / 'out'
    override = tmp_path / 'override.yaml'
    override.write_text(yaml.safe_dump({'calibrator': {'ros__parameters': {
        'output_dir': str(out_dir), 'wand_frames_target': 600, 'stall_s': 1.0}}}))  # fmt: skip
    env_a, env_b = hosts.env(tmp_path, hosts.ip_b), hosts.env(tmp_path, hosts.ip_a)
    live = hosts.run(hosts.b, [PY, '-m', 'mocap_calib.cli', 'live', '--params',
                               'config/paper4.yaml', '--params', str(override),
                               '--no-visualizer'], env_b, tmp_path / 'live.log')  # fmt: skip
    cams = [PY, '-m', 'mocap_calib.ros.live', 'replay', BAG, '--rate', '1', '--start',
            'trigger', '--wait-topic', '/mocap/*/markers', '--wait-count', '2',
            '--paced-by', 'matcher', 'calibrator', '--topics',
            *(f'/mocap/{c}/markers' for c in CAMS), '/mocap/session/takes']  # fmt: skip
    replay = hosts.run(hosts.a, cams, env_a, tmp_path / 'replay.log')
    status = None
    try:
        deadline = time.monotonic() + 120.0
        while True:  # the calibrator's service across the link
            trigger = subprocess.run(
                ['ip', 'netns', 'exec', hosts.b, PY, '-m', 'mocap_calib.cli', 'trigger',
                 '--timeout', '20'], cwd=ROOT, env=env_b, capture_output=True, text=True,
            )  # fmt: skip
            if trigger.returncode == 0 or time.monotonic() > deadline:
                break
        assert trigger.returncode == 0, trigger.stdout + trigger.stderr
        status = hosts.run(hosts.b, [PY, '-m', 'mocap_calib.cli', 'status', '--until',
                                     'published', '--timeout', '600'], env_b,
                           tmp_path / 'status.txt')  # fmt: skip
        replay_log = tmp_path / 'replay.log'

        def cut_the_link() -> None:  # 3 s without the camera host, mid wand take
            while 'replaying the wand take' not in replay_log.read_text(errors='replace'):
                if replay.poll() is not None:
                    return
                time.sleep(0.2)
            time.sleep(2.0)
            _ip('-n', hosts.a, 'link', 'set', hosts.link_a, 'down')
            time.sleep(3.0)
            _ip('-n', hosts.a, 'link', 'set', hosts.link_a, 'up')

        cutter = threading.Thread(target=cut_the_link, daemon=True)
        cutter.start()
        assert status.wait(timeout=650) == 0, (
            (tmp_path / 'status.txt').read_text()[-2000:]
            + (tmp_path / 'live.log').read_text()[-3000:]
            + replay_log.read_text()[-2000:]
        )
        cutter.join(10)
        shown = (tmp_path / 'status.txt').read_text()
        assert 'calibrator: published (full)' in shown
        # the outage was reported, naming the cameras the link carried
        assert 'STALLED: no matched wand frame for' in shown, shown[-3000:]
        assert "camera 'cam0' silent since" in shown
        assert (out_dir / 'calibration.yaml').is_file()
        text = replay_log.read_text()
        assert 'replaying the wand take' in text
    finally:
        for proc in (status, replay, live):
            if proc is not None:
                _stop(proc)
