"""Live commands: run the nodes, watch their status, trigger and cancel a calibration."""

from __future__ import annotations

import argparse
from pathlib import Path

from mocap_calib.cli.common import Subparsers, Verb

__all__ = ['VERBS']


def add_live(sub: Subparsers) -> None:
    from mocap_calib.core.units import LENGTH_UNITS_MM

    p = sub.add_parser('live', help='run the calibration nodes as processes (like ros2 launch)')
    p.add_argument(
        '--params',
        type=Path,
        action='append',
        default=[],
        metavar='FILE',
        help='ros__parameters YAML for every node (repeatable; later wins)',
    )
    p.add_argument('--cameras', nargs='+', metavar='NAME', help="override the files' cameras")
    p.add_argument('--replay', type=Path, metavar='BAG', help='replay a bag into the graph')
    p.add_argument(
        '--replay-rate',
        type=float,
        help='replay time scale (default 1; 0 = as fast as acknowledged, the default '
        'when the detector is fed)',
    )
    p.add_argument(
        '--replay-start',
        choices=('trigger', 'now'),
        default='trigger',
        help='hold the bag until a calibration starts (default) or start at once',
    )
    p.add_argument(
        '--recording',
        action='store_true',
        help='the nodes are fed by a recording replayed on another host: the matcher '
        "waits for a frame's late cameras as with --replay (10 s, not the live sync "
        'timeout), so a network outage loses no frame',
    )
    p.add_argument(
        '--detector',
        action=argparse.BooleanOptionalAction,
        default=None,
        help='start the detector (default: when the replayed bag has images)',
    )
    p.add_argument('--no-visualizer', action='store_true', help='do not start the visualizer')
    p.add_argument(
        '--unit',
        choices=list(LENGTH_UNITS_MM),
        help="the capture's length unit: the calibrator's gates.unit and the visualizer's "
        "unit (default: the files'; the visualizer follows the files' gates.unit; else mm)",
    )
    p.add_argument(
        '--stop-timeout',
        type=float,
        default=10.0,
        help='seconds between SIGINT and SIGTERM when stopping (10)',
    )
    p.add_argument(
        '--timeout',
        type=float,
        metavar='S',
        help='stop everything after S s, exit 1 (default: run until Ctrl-C)',
    )


def add_status(sub: Subparsers) -> None:
    p = sub.add_parser('status', help="show the calibrator's status (live table)")
    p.add_argument('--once', action='store_true', help='print one status and exit')
    p.add_argument(
        '--until',
        nargs='+',
        metavar='STATE',
        default=[],
        help='exit 0 once the state is one of these (e.g. published)',
    )
    p.add_argument('--timeout', type=float, help='give up after S seconds (exit 1)')


def add_trigger(sub: Subparsers) -> None:
    p = sub.add_parser('trigger', help='start a calibration on the running calibrator')
    p.add_argument(
        '--mode',
        choices=('full', 'refine', 'static-only', 'wand-only'),
        default='full',
        help='full, refine, static-only, or wand-only (no static frame, no rig yet)',
    )
    p.add_argument(
        '--wand-length',
        type=float,
        default=0.0,
        metavar='MM',
        help='nominal wand length, mm (default: configured)',
    )
    p.add_argument(
        '--target',
        type=int,
        default=0,
        metavar='N',
        help='good wand frames to collect (default: configured)',
    )
    p.add_argument('--method', default='', help='refinement method (default: configured)')
    p.add_argument('--timeout', type=float, default=10.0, help='wait for the service, s (10)')


def add_cancel(sub: Subparsers) -> None:
    p = sub.add_parser('cancel', help='cancel the calibration in progress')
    p.add_argument('--timeout', type=float, default=10.0, help='wait for the service, s (10)')


def run_live(args: argparse.Namespace) -> int:
    from mocap_calib.ros.live import LiveConfig, run_live

    config = LiveConfig(
        params_files=tuple(args.params),
        cameras=tuple(args.cameras) if args.cameras else None,
        replay_bag=args.replay,
        replay_rate=args.replay_rate,
        replay_start=args.replay_start,
        recording=args.recording,
        detector=args.detector,
        visualizer=not args.no_visualizer,
        unit=args.unit,
        stop_timeout_s=args.stop_timeout,
        timeout_s=args.timeout,
    )
    return run_live(config)


def run_status(args: argparse.Namespace) -> int:
    from mocap_calib.ros.status_cli import watch_status

    return watch_status(once=args.once, until=args.until, timeout_s=args.timeout)


def run_trigger(args: argparse.Namespace) -> int:
    from mocap_calib.ros.status_cli import TriggerRequest, call_trigger

    request = TriggerRequest(
        mode=args.mode,
        wand_length_mm=args.wand_length,
        target_wand_frames=args.target,
        method=args.method,
    )
    answer = call_trigger(request, timeout_s=args.timeout)
    if answer.response is None:  # lost by DDS; the status showed the run started
        print(f'started {args.mode} ({answer.note})')
        return 0
    if not answer.response.success:
        print(f'refused: {answer.response.message}')
        return 1
    print(f'{answer.response.message} (calibration id {answer.response.calibration_id})')
    return 0


def run_cancel(args: argparse.Namespace) -> int:
    from mocap_calib.ros.status_cli import call_cancel

    answer = call_cancel(timeout_s=args.timeout)
    if answer.response is None:  # lost by DDS; the status showed the run cancelled
        print(f'cancelled ({answer.note})')
        return 0
    response = answer.response
    print(response.message if response.success else f'refused: {response.message}')
    return 0 if response.success else 1


VERBS: dict[str, Verb] = {
    'live': (add_live, run_live),
    'status': (add_status, run_status),
    'trigger': (add_trigger, run_trigger),
    'cancel': (add_cancel, run_cancel),
}
