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
the worst within half the image's half-diagonal. Then ``lm`` again, started from AIRLS's
rig (no re-conditioning): the same unit-weighted cost from another start, to tell a
different optimum of one cost from a different cost. Every figure is a ratio or an error
of this run; nothing is timed.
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

from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.core.refine.config import CameraBounds, RefineConfig  # noqa: E402
from mocap_calib.core.refine.optimize import RefineResult, refine  # noqa: E402
from mocap_calib.lab.scenarios import simulate_scenario  # noqa: E402
from mocap_calib.lab.simulate import SimSession, dlt_rig, truth_static_samples  # noqa: E402

_GRID = (33, 25)


def extrapolation_px(rig: Rig, session: SimSession) -> tuple[float, float, str, float]:
    """(median camera RMS, worst camera RMS, its name, worst RMS within half the radius),
    px: truth points at the wand's median depth over the whole image through ``rig``."""
    points = session.wand.points_w_mm.reshape(-1, 3)
    full: list[float] = []
    inner: list[float] = []
    for true, cam in zip(session.rig.cameras, rig.cameras, strict=True):
        depth = float(np.median(true.depth_mm(points)))
        u, v = np.meshgrid(
            np.linspace(0.0, true.width_px - 1.0, _GRID[0]),
            np.linspace(0.0, true.height_px - 1.0, _GRID[1]),
        )
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        xy = true.undistort_to_normalized(uv)
        x_cam = np.concatenate([xy * depth, np.full((len(xy), 1), depth)], axis=1)
        x_w = (x_cam - np.asarray(true.t_cw_mm)) @ np.asarray(true.R_cw)
        err = np.linalg.norm(cam.project(x_w) - uv, axis=1)
        centre = np.array([true.width_px, true.height_px]) / 2.0
        radius = np.linalg.norm(uv - centre, axis=1) / float(np.linalg.norm(centre))
        full.append(float(np.sqrt(np.mean(err**2))))
        inner.append(float(np.sqrt(np.mean(err[radius < 0.5] ** 2))))
    worst = int(np.argmax(full))
    return float(np.median(full)), full[worst], rig.cameras[worst].name, max(inner)


def on_bound(rig: Rig, bounds: CameraBounds) -> list[str]:
    """The radial / tangential coefficients within 1e-6 of their box bound."""
    out = []
    for cam in rig.cameras:
        for name, value, limit in zip(
            ('k1', 'k2', 'p1', 'p2'),
            np.asarray(cam.dist)[:4],
            (bounds.radial, bounds.radial, bounds.tangential, bounds.tangential),
            strict=True,
        ):
            if abs(value) >= limit - 1e-6:
                out.append(f'{cam.name} {name} {value:+.3f}')
    return out


def describe(label: str, result: RefineResult, session: SimSession, floor: list[float]) -> str:
    med, worst, worst_cam, inner = extrapolation_px(result.rig, session)
    bound = ', '.join(on_bound(result.rig, CameraBounds())) or 'none'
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
