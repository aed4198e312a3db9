"""The user-space lossy link (mocap_calib.lab.impair) and the namespaces around it."""

from __future__ import annotations

import json
import os
import random
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.lab.impair import Impairment, fill_checksum
from mocap_calib.lab.netns import Network, why_not


def _words_sum(data: bytes) -> int:
    """One's complement sum, word by word (the slow, obvious way)."""
    if len(data) % 2:
        data += b'\0'
    s = 0
    for i in range(0, len(data), 2):
        s += (data[i] << 8) | data[i + 1]
        s = (s & 0xFFFF) + (s >> 16)
    return s


def _frame(proto: int, payload: bytes, *, flags_frag: int = 0) -> bytearray:
    src, dst = bytes([10, 231, 0, 1]), bytes([10, 231, 0, 2])
    if proto == 17:
        seg = struct.pack('!HHHH', 7400, 7411, 8 + len(payload), 0x1234) + payload
    else:  # TCP: 20-byte header, checksum at 16
        seg = struct.pack('!HHIIBBHHH', 5000, 6000, 1, 0, 5 << 4, 0x18, 512, 0x1234, 0)
        seg += payload
    ip = struct.pack('!BBHHHBBH4s4s', 0x45, 0, 20 + len(seg), 1, flags_frag, 64, proto, 0,
                     src, dst)  # fmt: skip
    return bytearray(b'\x02' * 6 + b'\x04' * 6 + b'\x08\x00' + ip + seg + b'\0' * 3)


@pytest.mark.parametrize('proto', [17, 6], ids=['udp', 'tcp'])
@pytest.mark.parametrize('size', [0, 1, 57, 1000])
def test_fill_checksum_makes_a_segment_that_verifies(proto: int, size: int) -> None:
    frame = _frame(proto, (bytes(range(256)) * 4)[:size])
    assert fill_checksum(frame)
    seg = bytes(frame[34 : 14 + int.from_bytes(frame[16:18], 'big')])
    pseudo = bytes(frame[26:34]) + bytes((0, proto)) + len(seg).to_bytes(2, 'big')
    assert _words_sum(pseudo + seg) == 0xFFFF  # a correct checksum sums to all ones
    assert frame[-3:] == b'\0\0\0'  # the Ethernet padding is left alone


def test_fill_checksum_leaves_other_frames_alone() -> None:
    frag = _frame(17, b'abc', flags_frag=0x2000)  # more fragments follow
    assert not fill_checksum(frag) and frag == _frame(17, b'abc', flags_frag=0x2000)
    arp = bytearray(b'\xff' * 6 + b'\x02' * 6 + b'\x08\x06' + b'\0' * 28)
    assert not fill_checksum(arp)
    icmp = _frame(17, b'x')
    icmp[23] = 1
    assert not fill_checksum(icmp)


@pytest.mark.parametrize(
    ('kw', 'match'),
    [
        ({'loss': 1.0}, r'loss must be in \[0, 1\)'),
        ({'loss': float('nan')}, 'loss must be'),
        ({'delay_s': -0.1}, r'delay must be in \[0, 10\] s'),
        ({'delay_s': 0.01, 'jitter_s': 0.02}, r'jitter must be in \[0, delay\]'),
    ],
)
def test_impairment_refuses(kw: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        Impairment(**kw)


WHY_NOT = why_not()
N = 3000
PORT = 17811
RECEIVE = textwrap.dedent("""
    import json, socket, sys, time
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(('0.0.0.0', int(sys.argv[1])))
    open(sys.argv[3], 'w').close()  # bound: the sender may start
    s.settimeout(120.0)
    got, delays, order = set(), [], []
    while True:
        data = s.recv(2048)
        now = time.monotonic_ns()
        seq, sent = int.from_bytes(data[:4], 'big'), int.from_bytes(data[4:12], 'big')
        if seq == 0xFFFFFFFF:
            break
        got.add(seq)
        order.append(seq)
        delays.append(now - sent)
    overtaken = sum(1 for a, b in zip(order, order[1:]) if b < a)
    json.dump({'got': len(got), 'min_delay_ns': min(delays), 'overtaken': overtaken},
              open(sys.argv[2], 'w'))
""")
SEND = textwrap.dedent("""
    import socket, sys, time
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    to = (sys.argv[1], int(sys.argv[2]))
    for seq in range(int(sys.argv[3])):
        s.sendto(seq.to_bytes(4, 'big') + time.monotonic_ns().to_bytes(8, 'big') + bytes(200), to)
        time.sleep(0.0005)
    time.sleep(0.2)
    for _ in range(50):  # the end, many times over a lossy link
        s.sendto(b'\\xff' * 12, to)
        time.sleep(0.01)
""")


def _mac(ns: str, link: str) -> str:
    info = subprocess.run(['ip', '-n', ns, '-j', 'link', 'show', link], capture_output=True,
                          text=True, check=True)  # fmt: skip
    return str(json.loads(info.stdout)[0]['address'])


@pytest.mark.skipif(bool(WHY_NOT), reason=WHY_NOT or 'runs')
@pytest.mark.timeout(600)
def test_the_bridge_loses_and_delays_as_configured(tmp_path: Path) -> None:
    """3000 UDP datagrams from host a to host b through the middle namespace: about 2 %
    lost (the draws are seeded), none faster than the shortest delay (20 - 10 ms), some
    overtaken by later ones (the jitter), every one that arrives with a checksum b takes
    (veth leaves it to the NIC; the bridge fills it in)."""
    imp = Impairment(loss=0.02, delay_s=0.020, jitter_s=0.010, seed=7)
    net = Network(f'i{os.getpid() % 100000}', imp)
    try:
        net.up(tmp_path)
        for ns, link, ip, peer_ns, peer_link in (
            (net.a, net.link_a, net.ip_b, net.b, net.link_b),
            (net.b, net.link_b, net.ip_a, net.a, net.link_a),
        ):  # no ARP over the lossy link: the draws fall on the datagrams alone
            subprocess.run(['ip', '-n', ns, 'neigh', 'replace', ip, 'lladdr',
                            _mac(peer_ns, peer_link), 'dev', link], check=True)  # fmt: skip
        result, bound = tmp_path / 'received.json', tmp_path / 'bound'
        rx = subprocess.Popen(['ip', 'netns', 'exec', net.b, sys.executable, '-c', RECEIVE,
                               str(PORT), str(result), str(bound)])  # fmt: skip
        try:
            while not bound.exists():
                assert rx.poll() is None, 'the receiver died'
                subprocess.run(['sleep', '0.05'], check=True)
            subprocess.run(['ip', 'netns', 'exec', net.a, sys.executable, '-c', SEND, net.ip_b,
                            str(PORT), str(N)], check=True, timeout=300)  # fmt: skip
            assert rx.wait(timeout=300) == 0
        finally:
            if rx.poll() is None:
                rx.kill()
                rx.wait()
        counts = net.stop_bridge()
    finally:
        net.down()
    got = json.loads(result.read_text())
    lost = 1.0 - got['got'] / N
    # what the seeded draws give for N frames (two draws per frame: loss, delay)
    rng, n_drawn = random.Random(imp.seed), 0
    for _ in range(N):
        n_drawn += rng.random() < imp.loss
        rng.uniform(-imp.jitter_s, imp.jitter_s)
    drawn = n_drawn / N
    print(
        f'\nlost {100 * lost:.2f} % of {N} (the draws: {100 * drawn:.2f} %), shortest delay '
        f'{got["min_delay_ns"] * 1e-6:.1f} ms, {got["overtaken"]} overtaken; bridge: {counts}'
    )
    assert 0.01 <= lost <= 0.03
    assert got['min_delay_ns'] >= (imp.delay_s - imp.jitter_s) * 1e9
    assert got['overtaken'] > 0
    assert 'checksums filled' in counts and ' 0 overflows' in counts
