"""History commands: list archived calibrations and compare two of them."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mocap_calib.cli.common import Subparsers, Verb
from mocap_calib.core.errors import ConfigError

__all__ = ['VERBS']


def add_history(sub: Subparsers) -> None:
    p = sub.add_parser('history', help='list archived calibrations, or compare two')
    p.add_argument('dir', type=Path, help='output directory (or its history/)')
    p.add_argument(
        '--compare',
        nargs=2,
        metavar=('A', 'B'),
        help="two entries (ids, unique id prefixes, paths, or 'current')",
    )
    p.add_argument(
        '--tol-mm',
        type=float,
        default=1.0,
        help="centre shift tolerance, mm whatever the calibrations' unit (1 mm)",
    )
    p.add_argument('--tol-deg', type=float, default=0.1, help='rotation tolerance (0.1 deg)')
    p.add_argument('--check', action='store_true', help='exit 4 when a camera moved')


def _history_pick(directory: Path, key: str):  # type: ignore[no-untyped-def]
    from mocap_calib.io.export import history_entry, list_history

    if key == 'current':
        return history_entry(directory)
    if Path(key).exists():
        return history_entry(Path(key))
    entries = list_history(directory)
    hits = [e for e in entries if e.id == key] or [e for e in entries if e.id.startswith(key)]
    if len(hits) != 1:
        known = ', '.join(e.id for e in entries) or 'none'
        raise ConfigError(
            f'{directory}: {"no" if not hits else "several"} history entries match {key!r} '
            f'(entries: {known})'
        )
    return hits[0]


def run_history(args: argparse.Namespace) -> int:
    from mocap_calib.core.history import compare_rigs
    from mocap_calib.io.export import list_history

    if not args.compare:
        entries = list_history(args.dir)
        if not entries:
            truth = args.dir / 'truth' / 'calibration.yaml'
            hint = (
                f" ({args.dir / 'truth'} is a simulator's truth, not a calibration; compare a "
                f'calibration with it: history CAL_DIR --compare {args.dir / "truth"} current)'
                if truth.is_file()
                else ''
            )
            print(f'{args.dir}: no archived calibrations{hint}')
            return 0
        print(f'{"id":<20} {"method":<16} cameras  wand err   summary')
        for e in entries:
            err = f'{e.wand_error_mm:6.3f} mm' if np.isfinite(e.wand_error_mm) else '     n/a '
            print(f'{e.id:<20} {e.method or "?":<16} {len(e.rig):7d}  {err}  {e.summary[:60]}')
            if e.inputs:
                print(f'{"":<20} inputs: {e.inputs}')
        return 0
    a = _history_pick(args.dir, args.compare[0])
    b = _history_pick(args.dir, args.compare[1])
    cmp = compare_rigs(
        a.rig, b.rig, tol_mm=args.tol_mm, tol_deg=args.tol_deg, unit_a=a.unit, unit_b=b.unit
    )
    # both rigs in mm whatever their units (cm, m): the shifts and the tolerance are mm
    units = '' if a.unit == b.unit == 'mm' else f'; rigs in {a.unit} and {b.unit}, shown in mm'
    print(f'{a.id} -> {b.id}: camera motion (tolerance {args.tol_mm:g} mm, '
          f'{args.tol_deg:g} deg{units})')  # fmt: skip
    print('camera      centre moved   rotated   | common motion removed |  focal  princ.pt')
    for c in cmp.cameras:
        rel = (f'{c.relative_shift_mm:9.3f} mm {c.relative_rotation_deg:7.4f} deg'
               if np.isfinite(c.relative_shift_mm) else f'{"n/a":>22}')  # fmt: skip
        flag = '  MOVED' if c.moved else ''
        print(f'{c.name:<10} {c.shift_mm:9.3f} mm {c.rotation_deg:7.4f} deg | {rel} | '
              f'{c.focal_change_px:+6.2f} px {c.principal_shift_px:5.2f} px{flag}')  # fmt: skip
    if np.isfinite(cmp.common_rotation_deg):
        on = (
            ', '.join(cmp.aligned_on)
            if cmp.aligned_on
            else 'the best 3 cameras (no camera agrees within the tolerances)'
        )
        print(f'common motion (world frame change) fitted on {on}: '
              f'{cmp.common_rotation_deg:.4f} deg, rig centroid moved '
              f'{cmp.common_shift_mm:.3f} mm')  # fmt: skip
    else:
        print('common motion: needs 3 cameras in common; absolute motion only')
    for name in cmp.only_in_a:
        print(f'{name}: only in {a.id}')
    for name in cmp.only_in_b:
        print(f'{name}: only in {b.id}')
    if cmp.moved:
        print(f'moved: {", ".join(cmp.moved)}')
        return 4 if args.check else 0
    print('no camera moved beyond the tolerance')
    return 0


VERBS: dict[str, Verb] = {
    'history': (add_history, run_history),
}
