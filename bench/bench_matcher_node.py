"""Does the matcher node keep up with 4 cameras x 120 Hz of wand observations?

Publishes a simulated wand take's MarkerObservations at the camera rate into the matcher
node (after a latched RigCalibration), and prints the groups published as MatchedFrame,
how many had a valid wand, the synchroniser's counters (late, dropped, incomplete) and
the resident memory of the process (node, publisher and subscriber in one) when the
replay starts (after 10 s of warm-up, or a tenth of a shorter run) and at its end, and
the CPU time per rig frame of the matcher node's thread and of the bench's own
publishing thread (``time.thread_time``: what the node costs, whatever else runs). A run
longer than ``--take-frames`` replays the simulated take again with increasing stamps.

    ./run python bench/bench_matcher_node.py [--seconds 10] [--preset paper4]
    ./run python bench/bench_matcher_node.py --seconds 1800   # 30 min: memory stays flat
    ./run python bench/bench_matcher_node.py --rate-hz 240 --seconds 5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import mocap_calib_msgs.msg as msgs
import numpy as np
import rclpy
from _paced import run_paced
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from mocap_calib.io import messages
from mocap_calib.lab.simulate import SimConfig, simulate_session
from mocap_calib.ros import conversions as conv
from mocap_calib.ros.matcher_node import MatcherNode

LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


def rss_mib() -> float:
    """Resident set size of this process, MiB (VmRSS of /proc/self/status)."""
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--rate-hz', type=float, default=120.0)
    parser.add_argument('--preset', default='paper4')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument(
        '--take-frames',
        type=int,
        default=12_000,
        help='frames simulated; a longer run replays them again',
    )
    args = parser.parse_args()
    n_frames = int(args.seconds * args.rate_hz)
    n_take = max(1, min(n_frames, args.take_frames))
    session = simulate_session(
        SimConfig(preset=args.preset, wand_frames=n_take, validation_frames=1, static_frames=1),
        np.random.default_rng(args.seed),
    )
    rig = session.rig
    obs = session.wand.observations
    ctx = Context()
    rclpy.init(context=ctx)
    node = MatcherNode(
        context=ctx, parameter_overrides=[Parameter('cameras', value=list(rig.names))]
    )
    peer = rclpy.create_node('bench_peer', context=ctx)
    rig_pub = peer.create_publisher(msgs.RigCalibration, '/mocap/rig', LATCHED)
    rig_pub.publish(
        conv.rig_msg(
            rig,
            stamp_ns=0,
            world_frame='world',
            calibration_id='bench',
            method='truth',
            gates_passed=True,
            message='',
        )
    )
    pubs = [
        peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', 100)
        for c in rig.names
    ]
    matched = [0, 0]  # MatchedFrame received, of them wand-valid (counts: no growing list)

    def on_matched(msg: msgs.MatchedFrame) -> None:
        matched[0] += 1
        matched[1] += int(msg.wand_valid)

    peer.create_subscription(msgs.MatchedFrame, '/mocap/matched', on_matched, 1000)
    period_ns = int(1e9 / args.rate_hz)
    order = np.argsort(obs.frame, kind='stable')
    starts = np.searchsorted(obs.frame[order], np.arange(n_take + 1))
    rows = [order[a:b] for a, b in zip(starts[:-1], starts[1:], strict=True)]
    rss: dict[str, float] = {}
    warm = min(int(10 * args.rate_hz), n_frames // 10)

    def publish(i: int) -> None:
        if i == warm:
            rss['start'] = rss_mib()
        take_rows = rows[i % n_take]
        for c, pub in enumerate(pubs):
            sel = take_rows[obs.cam_idx[take_rows] == c]
            fo = messages.FrameObservation(
                rig.names[c],
                i,
                10**9 + i * period_ns,
                obs.uv_px[sel],
                np.full(sel.size, np.nan),
                0,
                0,
            )
            pub.publish(conv.markers_msg(fo))

    cpu: list[float] = []
    elapsed = run_paced(
        ctx,
        [node, peer],
        ready=lambda: all(p.get_subscription_count() for p in pubs) and not node.waiting_for_rig,
        publish=publish,
        n_frames=n_frames,
        rate_hz=args.rate_hz,
        done=lambda: matched[0] >= n_frames,
        cpu_s=cpu,
    )
    print(f'{len(rig)} cameras x {args.rate_hz:g} Hz, {n_frames} frames in {elapsed:.2f} s')
    print(
        f'  MatchedFrame published: {matched[0]} ({100.0 * matched[0] / n_frames:.2f} %), '
        f'wand valid {matched[1]}'
    )
    print(f'  node counters: {node.counts}')
    taken = max(node.counts['sync_received'], 1) / len(pubs)
    print(
        f'  CPU (thread CPU time): matcher node {cpu[0]:.2f} s = '
        f'{1e3 * cpu[0] / max(matched[0], 1):.2f} ms per MatchedFrame published, '
        f'{1e3 * cpu[0] / taken:.2f} ms per rig frame of observations taken; bench peer '
        f'(publishers, subscriber) {1e3 * cpu[1] / n_frames:.2f} ms per rig frame sent; '
        f'4 x {args.rate_hz:g} Hz needs {cpu[0] / taken * args.rate_hz:.2f} cores of matcher'
    )
    end = rss_mib()
    start = rss.get('start', float('nan'))
    print(
        f'  RSS at frame {warm}: {start:.1f} MiB, at the end: {end:.1f} MiB '
        f'(change {end - start:+.1f} MiB)'
    )
    node.destroy_node()
    peer.destroy_node()
    ctx.try_shutdown()
    return 0 if matched[0] == n_frames else 1


if __name__ == '__main__':
    raise SystemExit(main())
