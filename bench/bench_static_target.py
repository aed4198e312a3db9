#!/usr/bin/env python3
"""Benchmark of the static-target refinement (core.resection) on simulated targets.

A stepped plate of 400 points (20 x 20, four depth levels) seen by three cameras
(1280x1024, plumb_bob distortion a few px at the corner, 0.15 px centroid noise), at a
narrow (11 degrees, as a real 437-point target was) and a wide field of view. Printed
per case and camera: the 5-fold cross-validated reprojection RMS (px, on points not used
in the fit) of

* ``dlt``: the normalized DLT alone (paper eq. 1-3);
* ``refined``: what ``mocap-calib calibrate`` does with such a target (DLT, then the
  nonlinear resection with distortion and zero skew, :func:`resect_camera`);
* ``truth-BA``: the same nonlinear resection started from the true camera (the
  reference of issue #14: the refined RMS must be within 1.05x of it);

and the ratio refined / truth-BA; ``floor`` is the noise's RMS (sqrt(2) x noise).

Usage: ``python bench/bench_static_target.py [--seeds 1 2 3] [--fov 11 50] [--points 20]``
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.core.static.resection import (  # noqa: E402
    cross_validated_rms_px,
    refine_resection,
    resect_camera,
)
from mocap_calib.lab.sim_target import simulate_static_target, stepped_plate  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3])
    ap.add_argument('--fov', type=float, nargs='+', default=[11.0, 50.0])
    ap.add_argument('--points', type=int, default=20, help='grid side (20 -> 400 points)')
    ap.add_argument('--noise-px', type=float, default=0.15)
    args = ap.parse_args()
    target = stepped_plate(args.points, args.points)
    floor = math.sqrt(2.0) * args.noise_px
    print(
        f'{target.n_markers}-point stepped plate, 3 cameras, noise {args.noise_px} px '
        f'(floor {floor:.4f} px); 5-fold cross-validated reprojection RMS, px'
    )
    print('fov  seed camera points      dlt  refined truth-BA  refined/truth-BA')
    worst = 0.0
    t0 = time.perf_counter()
    for fov in args.fov:
        for seed in args.seeds:
            s = simulate_static_target(
                np.random.default_rng(seed), target=target, fov_deg=fov, noise_px=args.noise_px
            )
            w, h = s.image_size_px
            for c, true_cam in enumerate(s.truth.cameras):
                rows = s.observations.for_camera(c)
                uv, X = rows.uv_px, target.markers_w_mm[rows.label]
                name = true_cam.name

                def dlt(u, p, name=name, w=w, h=h):  # type: ignore[no-untyped-def]
                    return resect_camera(
                        u, p, name=name, width_px=w, height_px=h, refine_min_points=0
                    )[0]

                def refined(u, p, name=name, w=w, h=h):  # type: ignore[no-untyped-def]
                    return resect_camera(u, p, name=name, width_px=w, height_px=h)[0]

                def truth_ba(u, p, true_cam=true_cam):  # type: ignore[no-untyped-def]
                    return refine_resection(true_cam, u, p, from_dlt=False).camera

                cv = [cross_validated_rms_px(f, uv, X) for f in (dlt, refined, truth_ba)]
                ratio = cv[1] / cv[2]
                worst = max(worst, ratio)
                print(
                    f'{fov:4.0f} {seed:5d} {name:<6} {uv.shape[0]:6d}  {cv[0]:7.4f}  '
                    f'{cv[1]:7.4f}  {cv[2]:7.4f}  {ratio:.4f}x'
                )
    verdict = 'within' if worst <= 1.05 else 'NOT within'
    print(
        f'worst refined/truth-BA {worst:.4f}x: {verdict} the 1.05x target '
        f'({time.perf_counter() - t0:.1f} s)'
    )
    return 0 if worst <= 1.05 else 1


if __name__ == '__main__':
    raise SystemExit(main())
