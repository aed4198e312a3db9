"""Validation commands: score a rig with a validation wand, write a report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mocap_calib.cli.common import Subparsers, Verb, _csv_options, _load_frame
from mocap_calib.cli.inputs import add_csv_options, add_gate_options, add_unit_option
from mocap_calib.core.errors import ConfigError

__all__ = ['VERBS']


def add_validate(sub: Subparsers) -> None:
    p = sub.add_parser('validate', help='score a calibration with a validation wand (Table 3)')
    p.add_argument('--rig', type=Path, required=True, help='calibration.yaml to score')
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        '--observations',
        type=Path,
        metavar='VAL.csv',
        help='validation blobs, CSV frame,camera,u,v (needs --wand-length)',
    )
    src.add_argument('--bag', type=Path, help="session bag: every take named 'val...'")
    src.add_argument('bag_arg', type=Path, nargs='?', metavar='BAG', help='the same as --bag')
    p.add_argument(
        '--wand-length',
        type=float,
        metavar='L',
        help='validation wand length, in --unit (with --bag default: take record / name)',
    )
    p.add_argument('--json', type=Path, metavar='OUT', help='also write the figures as JSON')
    add_csv_options(p)
    add_gate_options(p)
    add_unit_option(p)


def add_report(sub: Subparsers) -> None:
    p = sub.add_parser('report', help='write DIR/report.html for a calibration output directory')
    p.add_argument('dir', type=Path, metavar='DIR', help='has calibration.yaml and errors.json')
    p.add_argument('--frame', type=Path, help='static object YAML (default: the paper frame)')
    p.add_argument(
        '--archive',
        action='store_true',
        help="then archive DIR's calibration into DIR/history (what calibrate does after "
        'its report)',
    )


def _bag_validation_takes(bag: Path, rig, wand_length_mm: float | None):  # type: ignore[no-untyped-def]
    """(take name, observations, wand length, frame count) of every 'val...' take."""
    from mocap_calib.io.bags.session import read_session_bag, validation_takes

    takes = read_session_bag(bag)
    out = []
    for v in validation_takes(bag, takes):
        if v.observations.camera_names != rig.names:
            raise ConfigError(
                f'{bag}: take {v.name!r} has cameras {list(v.observations.camera_names)}, the '
                f'rig has {list(rig.names)}'
            )
        length = wand_length_mm if wand_length_mm is not None else v.wand_length_mm
        if length is None:
            raise ConfigError(
                f'{bag}: take {v.name!r}: no wand length in its take record or name; '
                'give --wand-length'
            )
        out.append((v.name, v.observations, float(length), v.frame_count))
    if not out:
        raise ConfigError(f"{bag}: no validation take (named 'val...'); takes are {list(takes)}")
    return out


def run_validate(args: argparse.Namespace) -> int:
    from mocap_calib.cli.inputs import csv_layout, rate_hz, relative_gates, unit_of
    from mocap_calib.core.errors import CalibrationError
    from mocap_calib.core.gates import LENGTH_UNITS_MM
    from mocap_calib.core.validation import format_validation, summarize_validation, validate_take
    from mocap_calib.io.report import write_json
    from mocap_calib.io.yamlfiles import check_calibration_unit, read_calibration

    unit = unit_of(args)
    longest = 10_000 / LENGTH_UNITS_MM[unit]  # 10 m in the capture's unit
    if args.wand_length is not None and not 0 < args.wand_length < longest:
        raise ConfigError(
            f'--wand-length must be in (0, {longest:g}) {unit}, got {args.wand_length}'
        )
    gates, rate = relative_gates(args), rate_hz(args)
    check_calibration_unit(args.rig, unit)
    rig = read_calibration(args.rig)
    results = []
    bag = args.bag or args.bag_arg
    if args.observations is not None:
        from mocap_calib.io.csvfiles import read_observations

        if args.wand_length is None:
            raise ConfigError('--observations needs --wand-length L (the validation wand)')
        sizes = [(c.width_px, c.height_px) for c in rig.cameras]
        obs = read_observations(
            args.observations,
            camera_names=rig.names,
            image_sizes_px=sizes,
            layout=csv_layout(args),
            **_csv_options(args),
        )
        source = str(args.observations)
        results.append(
            validate_take(
                rig, obs, args.wand_length, name=args.observations.stem, gates=gates, rate_hz=rate
            )
        )
    else:
        source = str(bag)
        for name, obs, length, count in _bag_validation_takes(bag, rig, args.wand_length):
            results.append(
                validate_take(
                    rig, obs, length, name=name, frame_count=count, gates=gates, rate_hz=rate
                )
            )
    summary = summarize_validation(results)
    if summary.pooled.count == 0:
        raise CalibrationError(
            f'{source}: no validation frame gave a wand length with {args.rig} '
            f'({summary.rejected_frames} of {summary.frames} frames rejected: '
            + ', '.join(f'{k} {v}' for k, v in summary.rejected.items())
            + ')'
        )
    print(f'validation of {args.rig} ({len(rig)} cameras) on {source}')
    print(format_validation(summary, unit=unit))
    from mocap_calib.core.advice import wand_length_hint

    for t in summary.takes:
        hint = wand_length_hint(
            t.result.wand_length_mm, t.result.errors_mm, take=t.result.name, unit=unit
        )
        if hint:
            print(f'warning: {hint}', file=sys.stderr)
    if args.json is not None:
        doc = {'rig': str(args.rig), 'source': source, **summary.as_dict()}
        print(f'-> {write_json(args.json, doc)}')
    return 0


def run_report(args: argparse.Namespace) -> int:
    from mocap_calib.io.report import write_report

    frame = _load_frame(args.frame) if args.frame is not None else None
    print(f'report -> {write_report(args.dir, frame=frame)}')
    if args.archive:
        from mocap_calib.io.export import archive_calibration

        print(f'archived -> {archive_calibration(args.dir)}')
    return 0


VERBS: dict[str, Verb] = {
    'validate': (add_validate, run_validate),
    'report': (add_report, run_report),
}
