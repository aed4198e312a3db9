"""Format commands: export a calibration for other tools, import a wide CSV."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from mocap_calib.cli.common import Subparsers, Verb, _image_size

__all__ = ['VERBS']


def add_export(sub: Subparsers) -> None:
    p = sub.add_parser('export', help='write a calibration for OpenCV, anipose or DLT tools')
    p.add_argument('--rig', type=Path, required=True, help='calibration.yaml')
    p.add_argument('--format', choices=('opencv', 'anipose', 'dlt'), required=True)
    p.add_argument('--out', type=Path, required=True, help='output file')
    p.add_argument(
        '--origin',
        choices=('opencv', 'dltdv8', 'argus'),
        help='pixel convention of the DLT coefficients, required with --format dlt (the '
        "tools' own, not OpenCV's): dltdv8 for DLTdv8 and easyWand 5 (top-left pixel (1, 1)), "
        'argus for argus and DLTdv5 (bottom-left pixel (1, 1), v up), or opencv (top-left '
        '(0, 0)); opencv and anipose are always opencv',
    )


def add_import_wide(sub: Subparsers) -> None:
    p = sub.add_parser('import-wide', help='argus/easyWand wide CSV -> long observations CSV')
    p.add_argument('input', type=Path, metavar='IN.csv')
    p.add_argument('--out', type=Path, required=True, help='long CSV frame,camera,u,v')
    p.add_argument(
        '--cameras',
        nargs='+',
        required=True,
        metavar='NAME',
        help='names of cameras 1..M of the file',
    )
    p.add_argument(
        '--origin',
        choices=('opencv', 'dltdv8', 'argus'),
        required=True,
        help="the file's pixel convention: dltdv8 (top-left, first pixel 1), "
        'argus (bottom-left, first pixel 1) or opencv',
    )
    p.add_argument('--image-size', type=_image_size, help='WIDTHxHEIGHT (needed for argus)')
    p.add_argument('--points', type=int, help='points per frame of a file without header')
    p.add_argument('--first-frame', type=int, default=0, help='frame number of row 1 (0)')
    p.add_argument('--labels', action='store_true', help='keep point numbers as labels')


def run_export(args: argparse.Namespace) -> int:
    from mocap_calib.core.geometry.skew import skew_warning
    from mocap_calib.io.export import export_rig
    from mocap_calib.io.yamlfiles import calibration_unit, read_calibration

    rig = read_calibration(args.rig)
    unit = calibration_unit(args.rig)
    path = export_rig(rig, args.format, args.out, origin=args.origin, unit=unit)
    print(f'{args.format}: {len(rig)} cameras {list(rig.names)} -> {path} (units: {unit})')
    if args.format != 'dlt':  # the DLT coefficients keep the skew; the others cannot
        warning = skew_warning(rig, target={'opencv': 'OpenCV', 'anipose': 'anipose'}[args.format])
        if warning:
            print(warning, file=sys.stderr)
    if args.format == 'dlt':
        print(f'  11 rows x {len(rig)} columns (cameras in that order), pixels: {args.origin}')
        worst = max(float(np.abs(c.dist).max()) for c in rig.cameras)
        if worst > 0:
            print(f'  note: DLT is linear; the lens distortion (max |coefficient| {worst:.3g}) '
                  'is not in it: undistort the 2D points first', file=sys.stderr)  # fmt: skip
    return 0


def run_import_wide(args: argparse.Namespace) -> int:
    from mocap_calib.io.csvfiles import write_observations
    from mocap_calib.io.wide_csv import read_wide_csv

    heights = [args.image_size[1]] * len(args.cameras) if args.image_size else None
    obs = read_wide_csv(
        args.input,
        camera_names=args.cameras,
        origin=args.origin,
        image_heights_px=heights,
        points=args.points,
        first_frame=args.first_frame,
        labels=args.labels,
    )
    write_observations(args.out, obs)
    frames = int(np.unique(obs.frame).size)
    print(f'{args.input}: {len(obs)} blobs in {frames} frames of {len(obs.camera_names)} '
          f'cameras ({args.origin} pixels -> OpenCV) -> {args.out}')  # fmt: skip
    return 0


VERBS: dict[str, Verb] = {
    'export': (add_export, run_export),
    'import-wide': (add_import_wide, run_import_wide),
}
