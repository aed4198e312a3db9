"""A lossy, slow link in user space: an Ethernet bridge that drops and delays frames.

What ``tc qdisc add dev X root netem loss 2% delay 20ms 10ms`` does, for a kernel
without ``sch_netem``: two interfaces (the two veth ends of a router namespace, or two
NICs of a machine between two networks) are opened as raw ``AF_PACKET`` sockets and
every frame that arrives on one is sent out of the other, both ways, after a delay drawn
uniformly from ``delay_s +- jitter_s`` (so frames can overtake each other, as with
netem's jitter), unless it is lost (probability ``loss``, independently per frame). The
draws come from one seeded generator: the same seed and the same traffic drop the same
frames.

A frame whose sender left the TCP or UDP checksum to the NIC (veth offloads it: the
kernel marks such frames ``TP_STATUS_CSUMNOTREADY``) gets its checksum computed here
before it goes out, or the receiving host would drop it.

Run it (root; ``--help``)::

    python -m mocap_calib.lab.impair IF_A IF_B --loss 0.02 --delay-ms 20 --jitter-ms 10

It runs until SIGINT / SIGTERM and then prints what it did (frames each way, lost,
forwarded). :class:`mocap_calib.lab.netns.Network` builds three namespaces with one in
the middle running it.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import random
import selectors
import signal
import socket
import struct
import sys
import threading
import time
from array import array
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

from mocap_calib.core.errors import ConfigError

__all__ = ['Impairment', 'BridgeStats', 'ImpairBridge', 'fill_checksum', 'main']

ETH_P_ALL = 0x0003
SOL_PACKET = 263
PACKET_AUXDATA = 8
PACKET_STATISTICS = 6
SO_RCVBUFFORCE = 33  # Linux; not in Python's socket module
TP_STATUS_CSUMNOTREADY = 1 << 3
_AUX = struct.Struct('=IIIHHHH')  # struct tpacket_auxdata
_FRAME_MAX = 65_600


@dataclass(frozen=True, slots=True)
class Impairment:
    """What the link does to each frame.

    Attributes:
        loss: probability that a frame is lost, 0..1 (independent per frame).
        delay_s: mean one-way delay added, s.
        jitter_s: the delay is uniform in ``delay_s +- jitter_s``, s (<= ``delay_s``).
        seed: seed of the draws.
    """

    loss: float = 0.02
    delay_s: float = 0.020
    jitter_s: float = 0.010
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.loss) and 0.0 <= self.loss < 1.0):
            raise ConfigError(f'loss must be in [0, 1), got {self.loss}')
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 10.0):
            raise ConfigError(f'delay must be in [0, 10] s, got {self.delay_s}')
        if not (math.isfinite(self.jitter_s) and 0.0 <= self.jitter_s <= self.delay_s):
            raise ConfigError(
                f'jitter must be in [0, delay] = [0, {self.delay_s:g}] s, got {self.jitter_s}'
            )


@dataclass(slots=True)
class BridgeStats:
    """Frames seen, per direction (``a>b``, ``b>a``).

    Attributes:
        received: frames that arrived to be forwarded.
        lost: frames dropped by the draw.
        forwarded: frames sent on.
        checksums: frames whose TCP/UDP checksum was filled in.
        send_errors: frames the kernel refused to send (e.g. the link is down).
        overflows: frames the kernel dropped before this bridge read them (its socket
            buffers full: a bridge too slow for the traffic), both ways.
    """

    received: dict[str, int] = field(default_factory=lambda: {'a>b': 0, 'b>a': 0})
    lost: dict[str, int] = field(default_factory=lambda: {'a>b': 0, 'b>a': 0})
    forwarded: dict[str, int] = field(default_factory=lambda: {'a>b': 0, 'b>a': 0})
    checksums: int = 0
    send_errors: int = 0
    overflows: int = 0

    def line(self) -> str:
        """One line: per direction received, lost (share) and forwarded."""
        parts = []
        for d in ('a>b', 'b>a'):
            n, lost = self.received[d], self.lost[d]
            share = 100.0 * lost / n if n else 0.0
            parts.append(f'{d}: {n} frames, {lost} lost ({share:.2f} %), '
                         f'{self.forwarded[d]} forwarded')  # fmt: skip
        return '; '.join(parts) + (
            f'; {self.checksums} checksums filled, {self.send_errors} send errors, '
            f'{self.overflows} overflows'
        )


def _ones_sum(data: bytes | bytearray | memoryview) -> int:
    """16-bit one's complement sum of big-endian words (RFC 1071), odd length padded."""
    if len(data) % 2:
        data = bytes(data) + b'\0'
    words = array('H', bytes(data))
    if sys.byteorder == 'little':
        words.byteswap()
    s = sum(words)
    while s >> 16:
        s = (s & 0xFFFF) + (s >> 16)
    return s


def fill_checksum(frame: bytearray) -> bool:
    """Compute the TCP or UDP checksum of an unfragmented IPv4 Ethernet frame in place.

    Returns:
        True when the frame carried TCP or UDP over IPv4 (not fragmented) and its
        checksum was written; False for anything else (left as it is).
    """
    if len(frame) < 34 or frame[12:14] != b'\x08\x00' or frame[14] >> 4 != 4:
        return False
    ihl = (frame[14] & 0x0F) * 4
    if int.from_bytes(frame[20:22], 'big') & 0x3FFF:  # more fragments, or an offset
        return False
    proto = frame[23]
    offset = {17: 6, 6: 16}.get(proto)
    if offset is None:
        return False
    total = int.from_bytes(frame[16:18], 'big')
    start, end = 14 + ihl, 14 + total
    if end > len(frame) or end - start < offset + 2:
        return False
    frame[start + offset : start + offset + 2] = b'\0\0'
    length = end - start
    pseudo = bytes(frame[26:34]) + bytes((0, proto)) + length.to_bytes(2, 'big')
    s = _ones_sum(pseudo + bytes(frame[start:end]))
    csum = ~s & 0xFFFF
    if proto == 17 and csum == 0:
        csum = 0xFFFF  # 0 means 'no checksum' in UDP
    frame[start + offset : start + offset + 2] = csum.to_bytes(2, 'big')
    return True


class ImpairBridge:
    """Forward frames between two interfaces, dropping and delaying them.

    Args:
        if_a: the first interface (its frames go out of ``if_b``).
        if_b: the second interface.
        impairment: what happens to each frame.

    Raises:
        ConfigError: an interface cannot be opened (no such interface, not root).
    """

    def __init__(self, if_a: str, if_b: str, impairment: Impairment | None = None) -> None:
        self.names = (if_a, if_b)
        self.impairment = impairment or Impairment()
        self.stats = BridgeStats()
        self._rng = random.Random(self.impairment.seed)
        self._socks: list[socket.socket] = []
        try:
            for name in self.names:
                sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
                self._socks.append(sock)
                sock.bind((name, 0))
                sock.setsockopt(SOL_PACKET, PACKET_AUXDATA, 1)
                try:  # root may pass net.core.rmem_max
                    sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 8 << 20)
                except OSError:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
                sock.setblocking(False)
        except OSError as err:
            self.close()
            raise ConfigError(
                f'impairment bridge: cannot open interface {name!r}: {err.strerror or err} '
                '(needs root and an existing interface)'
            ) from err

    def close(self) -> None:
        """Close both sockets."""
        for sock in self._socks:
            sock.close()
        self._socks = []

    def _take(self, side: int, now: float, queue: list[tuple[float, int, int, bytes]]) -> None:
        """Drain the socket of ``side``: lose or schedule each frame that arrived."""
        sock, direction = self._socks[side], ('a>b', 'b>a')[side]
        imp = self.impairment
        while True:
            try:
                data, anc, _flags, addr = sock.recvmsg(_FRAME_MAX, socket.CMSG_SPACE(_AUX.size))
            except (BlockingIOError, InterruptedError):
                return
            if addr[2] == socket.PACKET_OUTGOING:  # what this bridge (or the host) sent
                continue
            self.stats.received[direction] += 1
            # Both draws for every frame: the sequence of draws is the frame sequence.
            lost = self._rng.random() < imp.loss
            delay = imp.delay_s + self._rng.uniform(-imp.jitter_s, imp.jitter_s)
            if lost:
                self.stats.lost[direction] += 1
                continue
            for level, kind, payload in anc:
                if level == SOL_PACKET and kind == PACKET_AUXDATA and len(payload) >= _AUX.size:
                    if _AUX.unpack_from(payload)[0] & TP_STATUS_CSUMNOTREADY:
                        frame = bytearray(data)
                        if fill_checksum(frame):
                            self.stats.checksums += 1
                            data = bytes(frame)
            heapq.heappush(queue, (now + delay, self._seq, 1 - side, data))
            self._seq += 1

    def run(self, stop: threading.Event) -> BridgeStats:
        """Forward until ``stop`` is set; returns the counts."""
        queue: list[tuple[float, int, int, bytes]] = []
        self._seq = 0
        sel = selectors.DefaultSelector()
        for side, sock in enumerate(self._socks):
            sel.register(sock, selectors.EVENT_READ, side)
        try:
            while not stop.is_set():
                wait = 0.1
                if queue:
                    wait = min(wait, max(0.0, queue[0][0] - time.monotonic()))
                for key, _ in sel.select(wait):
                    self._take(key.data, time.monotonic(), queue)
                now = time.monotonic()
                while queue and queue[0][0] <= now:
                    _due, _seq, side, data = heapq.heappop(queue)
                    try:
                        self._socks[side].send(data)
                        self.stats.forwarded[('b>a', 'a>b')[side]] += 1
                    except OSError:
                        self.stats.send_errors += 1
        finally:
            sel.close()
            for sock in self._socks:  # struct tpacket_stats {tp_packets, tp_drops}
                self.stats.overflows += struct.unpack(
                    '=II', sock.getsockopt(SOL_PACKET, PACKET_STATISTICS, 8)
                )[1]
        return self.stats


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mocap_calib.lab.impair IF_A IF_B [options]`` (see the module doc)."""
    p = argparse.ArgumentParser(
        prog='python -m mocap_calib.lab.impair',
        description='Forward Ethernet frames between two interfaces with loss and delay '
        '(netem in user space; needs root). Runs until SIGINT/SIGTERM, then prints the '
        'counts.',
    )
    p.add_argument('if_a', help='first interface')
    p.add_argument('if_b', help='second interface')
    p.add_argument('--loss', type=float, default=0.02, help='share of frames lost (0.02)')
    p.add_argument('--delay-ms', type=float, default=20.0, help='mean one-way delay, ms (20)')
    p.add_argument('--jitter-ms', type=float, default=10.0, help='delay +- this, ms (10)')
    p.add_argument('--seed', type=int, default=0, help='seed of the draws (0)')
    p.add_argument('--json', action='store_true', help='print the counts as JSON')
    args = p.parse_args(argv)
    try:
        imp = Impairment(args.loss, args.delay_ms * 1e-3, args.jitter_ms * 1e-3, args.seed)
        bridge = ImpairBridge(args.if_a, args.if_b, imp)
    except ConfigError as err:
        print(f'impair: error: {err}', file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f'impair: {args.if_a} <-> {args.if_b}: loss {100 * imp.loss:g} %, delay '
          f'{1e3 * imp.delay_s:g} +- {1e3 * imp.jitter_s:g} ms, seed {imp.seed}',
          flush=True)  # fmt: skip
    try:
        stats = bridge.run(stop)
    finally:
        bridge.close()
    print(json.dumps(asdict(stats)) if args.json else f'impair: {stats.line()}', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
