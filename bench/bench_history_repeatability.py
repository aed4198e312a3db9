#!/usr/bin/env python3
"""How far two good calibrations of the same rig differ (the tolerances of ``history``).

For each preset and seed, the same simulated rig (0.15 px, 3 % dropout, distortion) is
calibrated by AIRLS from two different wand takes of 1000 frames (one in 8 and one in 9 of
a longer wanding), and :func:`mocap_calib.core.history.compare_rigs` compares the two:
printed are the largest relative centre shift (mm) and rotation (deg) over the cameras and
the cameras the default tolerances (1 mm, 0.1 deg) would flag although none moved.

    ./run python bench/bench_history_repeatability.py [--presets paper4,ring8] [--seeds 1,2,3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_optimize import FRAME, L_MM, make_data  # noqa: E402

from mocap_calib.core.history import compare_rigs  # noqa: E402
from mocap_calib.core.refine.optimize import refine  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--presets', default='paper4,ring8')
    ap.add_argument('--seeds', default='1,2,3')
    args = ap.parse_args()
    print('preset  seed  max shift mm  max rotation deg  flagged by 1 mm / 0.1 deg')
    for preset in args.presets.split(','):
        for seed in (int(s) for s in args.seeds.split(',')):
            rigs = []
            for stride in (8, 9):  # the same rig (drawn first from the seed), two wand takes
                _, static, wand, rig0 = make_data(preset, 1000, 0, seed, stride)
                rigs.append(refine(rig0, static, wand, FRAME, L_MM).rig)
            a, b = rigs
            cmp = compare_rigs(a, b)
            shift = max(c.relative_shift_mm for c in cmp.cameras)
            rot = max(c.relative_rotation_deg for c in cmp.cameras)
            print(
                f'{preset:7s} {seed:4d}  {shift:12.2f}  {rot:16.3f}  {", ".join(cmp.moved)}',
                flush=True,
            )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
