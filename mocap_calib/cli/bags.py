"""Bag commands: replay a recorded bag into the ROS graph, record live topics."""

from __future__ import annotations

import argparse
from pathlib import Path

from mocap_calib.cli.common import Subparsers, Verb

__all__ = ['VERBS']


def add_replay(sub: Subparsers) -> None:
    p = sub.add_parser('replay', help='publish a recorded bag into the live ROS graph')
    p.add_argument('bag', type=Path, help='bag directory or .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='time scale (1; 0: flat out)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='topics or patterns (default all)')
    p.add_argument('--loop', action='store_true', help='start again at the end, until stopped')
    p.add_argument(
        '--wait-for-subscribers',
        type=int,
        default=0,
        metavar='N',
        help='wait until every replayed topic has N matched subscribers (default 0: start)',
    )
    p.add_argument('--wait-timeout', type=float, default=10.0, help='give up waiting after S s')
    p.add_argument(
        '--paced-by',
        nargs='+',
        default=[],
        metavar='NODE',
        help='pace by what these nodes say they took on /mocap/progress, e.g. matcher '
        'calibrator: no queue on the way overflows, every message arrives whatever the load',
    )
    p.add_argument(
        '--window',
        type=int,
        default=50,
        metavar='N',
        help='paced: messages allowed on the way per node and topic (50)',
    )
    p.add_argument(
        '--paced-timeout',
        type=float,
        default=60.0,
        metavar='S',
        help='paced: a node that takes none of its waiting messages for S s: they are '
        'counted lost, named, and the replay goes on (60)',
    )


def add_record(sub: Subparsers) -> None:
    p = sub.add_parser('record', help='record live topics into an MCAP bag (rosbag2 layout)')
    p.add_argument('out', type=Path, help='bag directory to create')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='topics or patterns (default all)')
    p.add_argument('--duration', type=float, help='stop after S seconds (default: Ctrl-C)')
    p.add_argument('--flush-interval', type=float, default=1.0, help='flush to disk every S s')
    p.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd')


def run_replay(args: argparse.Namespace) -> int:
    from mocap_calib.ros.replay import ReplayConfig, run_replay

    cfg = ReplayConfig(
        rate=args.rate,
        topics=tuple(args.topics) if args.topics else None,
        loop=args.loop,
        wait_for_subscribers=args.wait_for_subscribers,
        wait_timeout_s=args.wait_timeout,
        paced_by=tuple(args.paced_by),
        window=args.window,
        paced_timeout_s=args.paced_timeout,
    )
    stats = run_replay(args.bag, cfg)
    state = 'stopped' if stats.stopped else 'done'
    print(
        f'replayed {stats.messages} messages on {len(stats.per_topic)} topics in '
        f'{stats.wall_s:.2f} s ({stats.loops} loop(s), {state})'
        + (
            f'; {stats.paced_wait_s:.1f} s waiting for {", ".join(cfg.paced_by)}'
            if cfg.paced_by
            else ''
        )
    )
    if stats.paced_lost:
        print('given up as lost after --paced-timeout: '
              + ', '.join(f'{n} to {key}' for key, n in stats.paced_lost.items()))  # fmt: skip
    return 0


def run_record(args: argparse.Namespace) -> int:
    from mocap_calib.ros.record import RecordConfig, run_record

    cfg = RecordConfig(
        topics=tuple(args.topics) if args.topics else None,
        duration_s=args.duration,
        flush_interval_s=args.flush_interval,
        compression=args.compression,
    )
    info = run_record(args.out, cfg)
    print(
        f'recorded {info.message_count} messages on {len(info.topics)} topics '
        f'({info.duration_ns * 1e-9:.2f} s) -> {info.path}'
    )
    return 0


VERBS: dict[str, Verb] = {
    'replay': (add_replay, run_replay),
    'record': (add_record, run_record),
}
