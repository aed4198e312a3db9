"""Does the detector node keep up with 2 cameras x 120 Hz of 1280x1024 mono8 images?

Publishes rendered images at the real camera rate (paced against absolute deadlines) from
a peer node into the detector node (same process, private context, a separate executor
thread per side, so the publisher is never blocked by the detector), then prints images
published, received by the node, observations published, and the achieved rate.

    ./run python bench/bench_detector_node.py [--seconds 5] [--rate-hz 120] [--cameras 2]
"""

from __future__ import annotations

import argparse

import mocap_calib_msgs.msg as msgs
import numpy as np
import rclpy
from _paced import run_paced
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from mocap_calib.lab.render import render_frame
from mocap_calib.ros import conversions as conv
from mocap_calib.ros.detector_node import DetectorNode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--rate-hz', type=float, default=120.0)
    parser.add_argument('--cameras', type=int, default=2)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    cams = [f'cam{i}' for i in range(args.cameras)]
    rng = np.random.default_rng(args.seed)
    images = [
        render_frame(
            rng.uniform([50, 50], [1230, 974], (6, 2)),
            rng.uniform(3, 8, 6),
            width=1280,
            height=1024,
            rng=rng,
            noise_sigma=3.0,
        )
        for _ in range(8)
    ]
    ctx = Context()
    rclpy.init(context=ctx)
    node = DetectorNode(context=ctx, parameter_overrides=[Parameter('cameras', value=cams)])
    peer = rclpy.create_node('bench_peer', context=ctx)
    received = {c: 0 for c in cams}
    pubs = {
        c: peer.create_publisher(Image, f'/mocap/{c}/image_raw', qos_profile_sensor_data)
        for c in cams
    }
    for c in cams:
        peer.create_subscription(
            msgs.MarkerObservations,
            f'/mocap/{c}/markers',
            lambda _m, c=c: received.__setitem__(c, received[c] + 1),
            1000,
        )
    n_frames = int(args.seconds * args.rate_hz)
    msgs_by_frame = [
        [
            conv.image_msg(
                images[i % len(images)],
                encoding='mono8',
                stamp_ns=int(i * 1e9 / args.rate_hz),
                frame_id=c,
            )
            for c in cams
        ]
        for i in range(len(images))
    ]

    def publish(i: int) -> None:
        for c, m in zip(cams, msgs_by_frame[i % len(images)], strict=True):
            pubs[c].publish(m)

    elapsed = run_paced(
        ctx,
        [node, peer],
        ready=lambda: all(p.get_subscription_count() for p in pubs.values()),
        publish=publish,
        n_frames=n_frames,
        rate_hz=args.rate_hz,
        done=lambda: sum(received.values()) >= n_frames * len(cams),
    )
    node_in = sum(c['received'] for c in node.counts.values())
    out = sum(received.values())
    total = n_frames * len(cams)
    print(f'{len(cams)} cameras x {args.rate_hz:g} Hz, 1280x1024 mono8, {args.seconds:g} s')
    print(f'  published {total} images in {elapsed:.2f} s ({total / elapsed:.0f} images/s)')
    print(
        f'  detector received {node_in} ({100.0 * node_in / total:.2f} %), '
        f'published {out} observations ({100.0 * out / total:.2f} %)'
    )
    node.destroy_node()
    peer.destroy_node()
    ctx.try_shutdown()
    return 0 if out == total else 1


if __name__ == '__main__':
    raise SystemExit(main())
