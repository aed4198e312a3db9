#!/usr/bin/env python3
"""Where AIRLS and the reference BA (``lm``) part on a bench_gates case (issue 15).

Usage::

    python bench/bench_reference_basin.py [--quick] CASE_PATTERN [CASE_PATTERN ...]

Both refine the case's truth-matched samples (no matching error) from the static stage's
DLT rig, as ``bench/bench_gates.py``'s reference does. Printed per method: the validation
ratio to the floor (bench_gates' figure), the unit-weighted comprehensive cost (eq. 16,
``lm``'s own objective), the distortion coefficients left on a ``CameraBounds`` bound,
and how the refined cameras extrapolate: truth points at the wand's median depth over
each whole image (a 33 x 25 grid of pixels, back-projected through the true camera)
projected through the refined camera, RMS px of the median camera and of the worst, and
the worst within half the image's half-diagonal (``bench_gates.whole_image``). Then
``lm`` again, started from AIRLS's rig (no re-conditioning): the same unit-weighted cost
from another start, to tell a different optimum of one cost from a different cost. Every
figure is a ratio or an error of this run; nothing is timed.
"""

from __future__ import annotations

import argparse
import fnmatch
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_gates as bg  # noqa: E402

from mocap_calib.core.refine.config import RefineConfig  # noqa: E402
from mocap_calib.core.refine.optimize import RefineResult, refine  # noqa: E402
from mocap_calib.lab.scenarios import simulate_scenario  # noqa: E402
from mocap_calib.lab.simulate import SimSession, dlt_rig, truth_static_samples  # noqa: E402


def describe(label: str, result: RefineResult, session: SimSession, floor: list[float]) -> str:
    w = bg.session_whole_image(result.rig, session)
    med, worst, worst_cam, inner = w.median_px, w.worst_px, w.cameras[w.worst], max(w.inner_rms_px)
    bound = ', '.join(bg.on_bound(result.rig)) or 'none'
    return (
        f'  {label:18s} ratio {bg.ratio(result.rig, session, floor):.4f}  '
        f'{unit_cost(result)}on a bound: {bound}\n'
        f'  {"":18s} whole image px RMS: median camera {med:.2f}, worst {worst:.2f} '
        f'({worst_cam}), worst within half the radius {inner:.2f}'
    )


def unit_cost(result: RefineResult) -> str:
    """``lm``'s own cost at the result, or nothing (``airls``' ``cost`` is its last
    weighted solve's, not comparable)."""
    return f'unit cost {result.cost:.3f}  ' if result.method == 'lm' else ''


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('patterns', nargs='+', help='bench_gates case names (fnmatch patterns)')
    ap.add_argument('--quick', action='store_true', help="bench_gates' --quick frame counts")
    args = ap.parse_args()
    for pattern in args.patterns:
        matched = [c for c in bg.cases(args.quick) if fnmatch.fnmatch(c.name, pattern)]
        if not matched:
            print(f'no case matches {pattern!r} (bench/bench_gates.py --list)', file=sys.stderr)
            return 2
        for case in matched:
            session = simulate_scenario(case.scenario, np.random.default_rng(case.seed))
            floor = bg.validation_error(session.rig, session)
            wand = bg.truth_wand(session.wand, len(session.rig))
            wand = wand.take(wand.valid)
            static = truth_static_samples(session)
            start = dlt_rig(session, static)
            obj = session.config.static_object
            length = float(session.wand.wand_length_mm or 0.0)
            print(f'{case.name} (seed {case.seed}, {len(wand)} wand frames)', flush=True)
            lm = refine(start, static, wand, obj, length, method='lm')
            print(describe('lm (reference)', lm, session, floor), flush=True)
            airls = refine(start, static, wand, obj, length, method='airls')
            print(describe('airls', airls, session, floor), flush=True)
            again = refine(
                airls.rig, static, wand, obj, length, method='lm',
                config=replace(RefineConfig(), condition_start=False),
            )  # fmt: skip
            print(describe('lm from airls', again, session, floor), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
