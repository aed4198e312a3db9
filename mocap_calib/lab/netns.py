"""Machines on a network, on one Linux box: network namespaces joined by veth links.

Two hosts, ``a`` (the camera computer) and ``b`` (the calibration computer), on one
subnet (10.231.0.1 and 10.231.0.2/24), either on one veth link (a cable) or through a
third namespace ``r`` in the middle whose two veth ends are bridged by
:class:`mocap_calib.lab.impair.ImpairBridge` (a lossy, slow link: ``tc netem`` in user
space). DDS runs over UDP only between them (:data:`UDP_ONLY`: processes in two
namespaces of one kernel would otherwise meet through shared memory and never use the
link), with multicast discovery routed over the link and the other host as a static
peer: what two machines on a switch see. Needs root and ``ip netns``
(:func:`why_not` says what is missing).

Nothing is left behind when the process is stopped: a network that is up is removed by
:meth:`Network.down` (the processes :meth:`Network.run` started, the bridge, the
namespaces) from the caller's ``finally``, and at interpreter exit what is still up. A
SIGTERM or SIGHUP would end the process without either (``bench/under_load.sh`` stopping
its command, pytest, a benchmark), so while a network is up they raise
``KeyboardInterrupt`` instead, where the process had no handler of its own.

The test ``test/ros/test_several_hosts.py`` and the benchmark
``bench/bench_lossy_link.py`` use it; a user can try a rig's graph the same way::

    sudo python -m mocap_calib.lab.netns --lossy   # prints the commands; Ctrl-C removes it
"""

from __future__ import annotations

import argparse
import atexit
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from mocap_calib.core.errors import MocapCalibError
from mocap_calib.lab.impair import Impairment

__all__ = ['UDP_ONLY', 'why_not', 'Network', 'stop', 'main']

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


_NO_IPV6 = (
    'echo 1 > /proc/sys/net/ipv6/conf/all/disable_ipv6; '
    'echo 1 > /proc/sys/net/ipv6/conf/default/disable_ipv6'
)


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=60)


_UP: dict[int, Network] = {}  # the networks up in this process (id -> network)
_GUARDED: list[bool] = []


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f'signal {signum}: removing the network namespaces')


def _down_all() -> None:
    for net in list(_UP.values()):
        net.down()


def _guard() -> None:
    """Once per process: remove what is up at exit; SIGTERM / SIGHUP (where nothing
    handles them) raise KeyboardInterrupt, so that ``finally`` blocks and exit run."""
    if _GUARDED:
        return
    _GUARDED.append(True)
    atexit.register(_down_all)
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGHUP):
            if signal.getsignal(sig) == signal.SIG_DFL:
                signal.signal(sig, _interrupt)


def why_not() -> str:
    """Why namespaces cannot be made here ('' when they can)."""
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


class Network:
    """Hosts ``a`` (cameras) and ``b`` (calibration), directly or through a lossy link.

    Args:
        tag: suffix of the namespace and link names (unique per network on the box).
        impairment: None for one veth link; else the middle namespace bridges the two
            links with this loss and delay.
        python: interpreter of the bridge process.
    """

    def __init__(
        self, tag: str, impairment: Impairment | None = None, *, python: str = sys.executable
    ) -> None:
        self.a, self.b, self.r = f'mca{tag}', f'mcb{tag}', f'mcr{tag}'
        self.link_a, self.link_b = f'mcva{tag}', f'mcvb{tag}'  # the hosts' ends
        self.mid_a, self.mid_b = f'mcra{tag}', f'mcrb{tag}'  # the router's ends
        self.ip_a, self.ip_b = '10.231.0.1', '10.231.0.2'
        self.impairment = impairment
        self.python = python
        self.bridge: subprocess.Popen[str] | None = None
        self.bridge_log: Path | None = None
        self._procs: list[subprocess.Popen[bytes]] = []  # started by run()

    @property
    def namespaces(self) -> tuple[str, ...]:
        """The namespaces this network makes."""
        return (self.a, self.b) + ((self.r,) if self.impairment is not None else ())

    def _steps(self) -> list[tuple[str, ...]]:
        steps: list[tuple[str, ...]] = []
        for ns in self.namespaces:  # IPv4 only: no IPv6 chatter on the links
            steps += [('netns', 'add', ns), ('netns', 'exec', ns, 'sh', '-c', _NO_IPV6)]
        if self.impairment is None:
            steps += [
                ('link', 'add', self.link_a, 'type', 'veth', 'peer', 'name', self.link_b),
                ('link', 'set', self.link_a, 'netns', self.a),
                ('link', 'set', self.link_b, 'netns', self.b),
            ]  # fmt: skip
        else:
            for host_end, mid_end, ns in ((self.link_a, self.mid_a, self.a),
                                          (self.link_b, self.mid_b, self.b)):  # fmt: skip
                steps += [
                    ('link', 'add', host_end, 'type', 'veth', 'peer', 'name', mid_end),
                    ('link', 'set', host_end, 'netns', ns),
                    ('link', 'set', mid_end, 'netns', self.r),
                    ('-n', self.r, 'link', 'set', mid_end, 'promisc', 'on'),
                    ('-n', self.r, 'link', 'set', mid_end, 'up'),
                ]  # fmt: skip
        for ns, link, addr in ((self.a, self.link_a, self.ip_a), (self.b, self.link_b, self.ip_b)):
            steps += [
                ('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', link),
                ('-n', ns, 'link', 'set', 'lo', 'up'),
                ('-n', ns, 'link', 'set', link, 'up'),
                *self._routes(ns, link),
            ]  # fmt: skip
        return steps

    @staticmethod
    def _routes(ns: str, link: str) -> list[tuple[str, ...]]:
        # DDS discovery is multicast: route it over the link (a link that goes down loses
        # this route; link_up puts it back).
        return [('-n', ns, 'route', 'replace', '224.0.0.0/4', 'dev', link)]

    def up(self, log_dir: Path | None = None) -> None:
        """Make the namespaces and links (and start the bridge of a lossy network).

        Args:
            log_dir: where the bridge writes ``bridge.log`` (default: the current folder).

        Raises:
            MocapCalibError: an ``ip`` step failed (the message names it); what was made
                is removed again.
        """
        _guard()
        _UP[id(self)] = self
        try:
            for step in self._steps():
                done = _ip(*step)
                if done.returncode != 0:
                    raise MocapCalibError(f'ip {" ".join(step)}: {done.stderr.strip()}')
            if self.impairment is not None:
                self._start_bridge(Path(log_dir or '.'))
        except BaseException:
            self.down()
            raise

    def _start_bridge(self, log_dir: Path) -> None:
        imp = self.impairment
        assert imp is not None
        self.bridge_log = log_dir / 'bridge.log'
        argv = ['ip', 'netns', 'exec', self.r, self.python, '-m', 'mocap_calib.lab.impair',
                self.mid_a, self.mid_b, '--loss', repr(imp.loss),
                '--delay-ms', repr(imp.delay_s * 1e3), '--jitter-ms', repr(imp.jitter_s * 1e3),
                '--seed', str(imp.seed)]  # fmt: skip
        with self.bridge_log.open('w') as log:
            self.bridge = subprocess.Popen(
                argv, stdout=log, stderr=subprocess.STDOUT, text=True, start_new_session=True
            )
        while not self.bridge_log.read_text().startswith('impair: '):  # its first line: up
            if self.bridge.poll() is not None:
                raise MocapCalibError(
                    f'the impairment bridge exited {self.bridge.returncode}: '
                    + self.bridge_log.read_text()[-2000:]
                )
            time.sleep(0.05)

    def stop_bridge(self) -> str:
        """Stop the bridge; its last line (the counts), or '' without a bridge."""
        proc, self.bridge = self.bridge, None
        if proc is None:
            return ''
        stop(proc, signal.SIGTERM)
        lines = self.bridge_log.read_text().splitlines() if self.bridge_log else []
        return lines[-1] if lines else ''

    def down(self) -> str:
        """Remove everything (the processes :meth:`run` started, the bridge, the
        namespaces and so their links); the bridge's counts line ('' without one). Again
        after a first time: nothing."""
        procs, self._procs = self._procs, []
        for proc in procs:  # a namespace is gone only once no process is left in it
            stop(proc, signal.SIGTERM, timeout_s=10.0)
        counts = self.stop_bridge()
        if _UP.pop(id(self), None) is not None:
            for ns in self.namespaces:  # deleting a namespace deletes its ends of the links
                _ip('netns', 'del', ns)
        return counts

    def link_down(self) -> None:
        """Take the camera host's link down (its cable pulled)."""
        self._check(_ip('-n', self.a, 'link', 'set', self.link_a, 'down'))

    def link_up(self) -> None:
        """Bring the camera host's link back, with its multicast route."""
        self._check(_ip('-n', self.a, 'link', 'set', self.link_a, 'up'))
        for step in self._routes(self.a, self.link_a):
            self._check(_ip(*step))

    @staticmethod
    def _check(done: subprocess.CompletedProcess[str]) -> None:
        if done.returncode != 0:
            raise MocapCalibError(f'{" ".join(map(str, done.args))}: {done.stderr.strip()}')

    def env(self, folder: Path, peer: str) -> dict[str, str]:
        """The environment of a ROS process on one host: UDP only, subnet discovery,
        ``peer`` (the other host's address) as a static peer. Writes the DDS profile
        into ``folder``."""
        profile = Path(folder) / 'udp_only.xml'
        profile.write_text(UDP_ONLY)
        env = dict(os.environ)
        env.pop('ROS_LOCALHOST_ONLY', None)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
        env['ROS_STATIC_PEERS'] = peer
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(profile)
        env['PYTHONUNBUFFERED'] = '1'
        return env

    def env_a(self, folder: Path) -> dict[str, str]:
        """:meth:`env` of the camera host."""
        return self.env(folder, self.ip_b)

    def env_b(self, folder: Path) -> dict[str, str]:
        """:meth:`env` of the calibration host."""
        return self.env(folder, self.ip_a)

    def run(
        self, ns: str, argv: Sequence[str], env: dict[str, str], out: Path, *, cwd: Path
    ) -> subprocess.Popen[bytes]:
        """Start ``argv`` in namespace ``ns``, its output (both streams) into ``out``."""
        with Path(out).open('wb') as log:
            proc = subprocess.Popen(
                ['ip', 'netns', 'exec', ns, *argv], cwd=cwd, env=env, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip
        self._procs.append(proc)
        return proc

    def exec(
        self, ns: str, argv: Sequence[str], env: dict[str, str], *, cwd: Path, timeout_s: float
    ) -> subprocess.CompletedProcess[str]:
        """Run ``argv`` in namespace ``ns`` to its end (output captured)."""
        return subprocess.run(
            ['ip', 'netns', 'exec', ns, *argv], cwd=cwd, env=env, capture_output=True,
            text=True, timeout=timeout_s,
        )  # fmt: skip


def stop(
    proc: subprocess.Popen[bytes] | subprocess.Popen[str] | None,
    sig: signal.Signals = signal.SIGINT,
    *,
    timeout_s: float = 30.0,
) -> None:
    """``sig`` to the process group of ``proc`` (started in a session of its own, as by
    :meth:`Network.run`), then SIGKILL after ``timeout_s``; nothing when it has ended."""
    if proc is None or proc.poll() is not None:
        return
    os.killpg(proc.pid, sig)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mocap_calib.lab.netns [--lossy] [--tag T]``: make the network, print how
    to use it, keep it (and its bridge) until Ctrl-C / SIGTERM, then remove it all."""
    p = argparse.ArgumentParser(
        prog='python -m mocap_calib.lab.netns',
        description='two hosts in network namespaces, on one link or a lossy one (root); '
        'removed again on Ctrl-C',
    )
    p.add_argument('--tag', default='0', help='suffix of the names (0)')
    p.add_argument('--lossy', action='store_true', help='through the impairment bridge')
    p.add_argument('--loss', type=float, default=0.02, help='share of frames lost (0.02)')
    p.add_argument('--delay-ms', type=float, default=20.0, help='mean one-way delay (20)')
    p.add_argument('--jitter-ms', type=float, default=10.0, help='delay +- this (10)')
    p.add_argument('--seed', type=int, default=0, help='seed of the losses and delays (0)')
    args = p.parse_args(argv)
    why = why_not()
    if why:
        print(f'netns: {why}', file=sys.stderr)
        return 1
    imp = (Impairment(args.loss, args.delay_ms * 1e-3, args.jitter_ms * 1e-3, args.seed)
           if args.lossy else None)  # fmt: skip
    net = Network(args.tag, imp)
    folder = Path(tempfile.mkdtemp(prefix='mocap_calib_netns_'))
    stopped = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, lambda *_: stopped.set())
    try:
        net.up(folder)
        env = net.env(folder, '')
        common = ' '.join(f'{k}={env[k]}' for k in (
            'ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTDDS_DEFAULT_PROFILES_FILE',
            'FASTRTPS_DEFAULT_PROFILES_FILE'))  # fmt: skip
        print(f'camera host:      ip netns exec {net.a} env {common} '
              f'ROS_STATIC_PEERS={net.ip_b} COMMAND')  # fmt: skip
        print(f'calibration host: ip netns exec {net.b} env {common} '
              f'ROS_STATIC_PEERS={net.ip_a} COMMAND')  # fmt: skip
        print(f'pull the cable:   ip -n {net.a} link set {net.link_a} down (and up)')
        if net.bridge_log is not None:
            print(f'the lossy link:   {net.bridge_log}')
        print('Ctrl-C removes it all', flush=True)
        stopped.wait()
    except MocapCalibError as err:
        print(f'netns: {err}', file=sys.stderr)
        return 1
    finally:
        counts = net.down()
        if counts:
            print(counts)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
