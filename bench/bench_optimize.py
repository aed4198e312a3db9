#!/usr/bin/env python3
"""Benchmark of the refinement methods on simulated rigs (accuracy, speed, memory).

Usage::

    python bench/bench_optimize.py [--quick] [--seed S] [--methods airls,lm,...]
                                   [--presets paper4,ring8,room16] [--json out.json]
                                   [--noise-px 0.15] [--wand-strides 1,8]
                                   [--skip-large] [--skip-trf] [--skip-speed]

Accuracy: per rig preset (0.15 px noise or ``--noise-px``, 3 % dropout, realistic
distortion) the initial rig is what the static stage gives (per-camera normalised DLT on
the frame's mean centroids, distortion zero), wand samples are matched by the simulator's
truth. Every method refines the same data; the 390 mm and 500 mm validation takes are triangulated
with the calibrated rig and with the TRUE rig (the noise floor), and the wand-length error
(mean / SD / min / max) and the ratio of means to the floor are reported. Twice by
default (``--wand-strides 1,8``): with 1000 consecutive wand frames (8.3 s at 120 Hz, the
paper's count) and with 1000 frames kept one in 8 of a 67 s wanding (the calibrator's
``wand_frame_stride``). The gap to the floor is coverage, not the method: the short take
reaches only part of the volume and of each image, and the distortion it fits there is
extrapolated where the validation wand goes.

Speed (ratios are measured in the same run; the machine may be shared): the refinement
of 4 cameras x 1000 frames (``lm`` and ``airls``) against
``scipy.optimize.least_squares(method='trf', jac_sparsity=...)`` on the same
unweighted comprehensive cost, and 16 cameras x 10,000 frames (``airls`` and ``lm``) in a
child process whose peak RSS is reported (``resource.getrusage``).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy.optimize

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.core.refine.cost import jac_sparsity, residuals
from mocap_calib.core.refine.optimize import METHODS, refine  # noqa: E402
from mocap_calib.core.refine.problem import build_problem
from mocap_calib.core.static_object import THREE_AXIS_FRAME  # noqa: E402
from mocap_calib.lab.simulate import (
    SimConfig,
    SimSession,
    dlt_rig,
    simulate_session,
    truth_static_samples,
    truth_wand_samples,
)

FRAME = THREE_AXIS_FRAME
L_MM = 250.03


def validation(rig: Rig, session: SimSession) -> dict[str, dict[str, float]]:
    """Wand-length error statistics of each validation take triangulated with ``rig``."""
    from mocap_calib.core.geometry.triangulate import triangulate

    out = {}
    for take in session.validation:
        w = truth_wand_samples(take)
        w = w.take(w.valid)
        X, ok = triangulate(
            rig.cameras, w.uv_px.reshape(-1, len(rig), 2), w.mask.reshape(-1, len(rig))
        )
        X = X.reshape(-1, 2, 3)
        good = ok.reshape(-1, 2).all(axis=1)
        e = np.abs(np.linalg.norm(X[good, 1] - X[good, 0], axis=1) - take.wand_length_mm)
        out[f'{take.wand_length_mm:g}'] = {
            'mean': float(e.mean()),
            'sd': float(e.std()),
            'min': float(e.min()),
            'max': float(e.max()),
            'n': int(e.size),
        }
    return out


def make_data(
    preset: str,
    wand_frames: int,
    val_frames: int,
    seed: int,  # type: ignore[no-untyped-def]
    stride: int = 1,
    noise_px: float = 0.15,
):
    cfg = SimConfig(
        preset=preset,
        noise_px=noise_px,
        dropout=0.03,
        wand_frames=wand_frames,
        wand_stride=stride,
        validation_frames=val_frames,
        distortion=True,
    )
    session = simulate_session(cfg, np.random.default_rng(seed))
    ss = truth_static_samples(session)
    return session, ss, truth_wand_samples(session.wand), dlt_rig(session, ss)


def accuracy(
    presets: list[str],
    methods: list[str],
    frames: int,
    val_frames: int,
    seed: int,
    stride: int = 1,
    noise_px: float = 0.15,
) -> dict[str, object]:
    results: dict[str, object] = {}
    for preset in presets:
        session, ss, ws, rig0 = make_data(preset, frames, val_frames, seed, stride, noise_px)
        floor = validation(session.rig, session)
        rows = {}
        for method in methods:
            res = refine(rig0, ss, ws, FRAME, L_MM, method=method)
            val = validation(res.rig, session)
            rows[method] = {
                'validation': val,
                'ratio_to_floor': {k: val[k]['mean'] / floor[k]['mean'] for k in val},
                'time_s': res.time_s,
                'status': res.status,
                'iterations': res.iterations,
                'static_mm': res.after.static_mm.mean,
                'wand_length_mm': res.after.wand_length_mm.mean,
            }
            r = rows[method]['ratio_to_floor']
            print(
                f'  {preset:7s} {method:17s} {res.status:15s} it={res.iterations:3d} '
                f't={res.time_s:7.2f}s  390: {val["390"]["mean"]:.4f} ({r["390"]:.3f}x)  '
                f'500: {val["500"]["mean"]:.4f} ({r["500"]:.3f}x)',
                flush=True,
            )
        results[preset] = {
            'floor': floor,
            'methods': rows,
            'wand_frames': frames,
            'wand_stride': stride,
            'cameras': len(session.rig),
            'noise_px': noise_px,
        }
    return results


def speed_small(seed: int, skip_trf: bool, trf_max_nfev: int) -> dict[str, object]:
    session, ss, ws, rig0 = make_data('paper4', 1000, 0, seed)
    out: dict[str, object] = {}
    for method in ('lm', 'airls'):
        res = refine(rig0, ss, ws, FRAME, L_MM, method=method)
        out[method] = {'time_s': res.time_s, 'cost': res.cost, 'iterations': res.iterations}
        print(f'  paper4 x 1000 {method:6s} {res.time_s:.3f} s ({res.iterations} it)', flush=True)
    # The whole job from blobs: static labelling + DLT, matching, AIRLS (best of 3 runs,
    # the first one warms up imports and caches).
    from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline

    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        calibrate_offline(session.static.observations, session.wand.observations, FRAME,
                          sizes, PipelineConfig(method='airls'))  # fmt: skip
        walls.append(time.perf_counter() - t0)
    out['end_to_end_airls'] = {'time_s': min(walls), 'runs_s': walls}
    print(
        f'  paper4 x 1000 end to end (static + matching + airls): {min(walls):.3f} s '
        f'(runs {", ".join(f"{w:.3f}" for w in walls)})',
        flush=True,
    )
    if not skip_trf:
        problem, x0 = build_problem(rig0, ss, ws, FRAME, L_MM)
        t0 = time.perf_counter()
        # the same start as refine(): build from the conditioned rig
        from mocap_calib.core.refine.optimize import condition_initial_rig

        start = condition_initial_rig(rig0, ss, FRAME, zero_skew=True)
        problem, x0 = build_problem(start, ss, ws, FRAME, L_MM)
        t0 = time.perf_counter()
        ref = scipy.optimize.least_squares(
            lambda x: residuals(x, problem),
            x0,
            jac_sparsity=jac_sparsity(problem),
            method='trf',
            x_scale='jac',
            ftol=1e-8,
            xtol=1e-10,
            gtol=1e-10,
            max_nfev=trf_max_nfev,
        )
        t_trf = time.perf_counter() - t0
        lm = out['lm']
        assert isinstance(lm, dict)
        capped = ref.status == 0
        out['trf'] = {
            'time_s': t_trf,
            'cost': float(ref.cost),
            'nfev': int(ref.nfev),
            'capped': capped,
            'speedup_lm': t_trf / lm['time_s'],
        }
        note = f' (stopped at max_nfev={trf_max_nfev}: a lower bound)' if capped else ''
        print(
            f'  paper4 x 1000 trf    {t_trf:.3f} s, cost {ref.cost:.4f} vs LM '
            f'{lm["cost"]:.4f}; LM is {t_trf / lm["time_s"]:.1f}x faster{note}',
            flush=True,
        )
    return out


def large_child(seed: int, frames: int) -> None:
    """Run in a child process: simulate room16 x frames, refine, print JSON."""
    session, ss, ws, rig0 = make_data('room16', frames, 300, seed)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out: dict[str, object] = {'rss_before_refine_mib': rss_before}
    floor = validation(session.rig, session)
    for method in ('airls', 'lm'):
        res = refine(rig0, ss, ws, FRAME, L_MM, method=method)
        val = validation(res.rig, session)
        out[method] = {
            'time_s': res.time_s,
            'iterations': res.iterations,
            'status': res.status,
            'validation_mean_mm': {k: val[k]['mean'] for k in val},
            'ratio_to_floor': {k: val[k]['mean'] / floor[k]['mean'] for k in val},
        }
    out['peak_rss_mib'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps(out))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='fewer frames, paper4 only for speed')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--methods', default=','.join(m for m in METHODS))
    ap.add_argument('--presets', default='paper4,ring8,room16')
    ap.add_argument('--json', type=Path, default=None)
    ap.add_argument('--skip-large', action='store_true')
    ap.add_argument('--skip-trf', action='store_true')
    ap.add_argument(
        '--trf-max-nfev',
        type=int,
        default=60,
        help='cap of the trf comparison (each evaluation is a full FD Jacobian)',
    )
    ap.add_argument('--skip-accuracy', action='store_true')
    ap.add_argument(
        '--wand-strides',
        default='1,8',
        help='accuracy with the wand frames one in k of a longer take: 1 = '
        'consecutive (8.3 s of wanding), 8 = spread over 67 s (default 1,8)',
    )
    ap.add_argument(
        '--noise-px',
        type=float,
        default=0.15,
        help='centroid noise of the accuracy runs, px (default 0.15)',
    )
    ap.add_argument('--skip-speed', action='store_true', help='accuracy only')
    ap.add_argument('--large-child', type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.large_child:
        large_child(args.seed, args.large_child)
        return 0
    frames = 300 if args.quick else 1000
    report: dict[str, object] = {'seed': args.seed, 'quick': args.quick}

    def save() -> None:
        if args.json is not None:
            args.json.write_text(json.dumps(report, indent=1))

    if not args.skip_accuracy:
        for stride in (int(k) for k in args.wand_strides.split(',')):
            span = frames * stride / 120.0
            print(
                f'accuracy ({frames} wand frames, one in {stride} of a {span:.1f} s take at '
                f'120 Hz; {args.noise_px:g} px, 3 % dropout, distortion):',
                flush=True,
            )
            report[f'accuracy_stride{stride}'] = accuracy(
                args.presets.split(','),
                args.methods.split(','),
                frames,
                frames,
                args.seed,
                stride,
                args.noise_px,
            )
            save()
    if args.skip_speed:
        return 0
    print('speed, 4 cameras x 1000 frames:', flush=True)
    report['speed_small'] = speed_small(args.seed, args.skip_trf, args.trf_max_nfev)
    save()
    if not args.skip_large:
        big = 2000 if args.quick else 10000
        print(f'speed and memory, 16 cameras x {big} frames (child process):', flush=True)
        proc = subprocess.run(
            [sys.executable, __file__, '--large-child', str(big), '--seed', str(args.seed)],
            capture_output=True,
            text=True,
            check=True,
        )
        large = json.loads(proc.stdout.strip().splitlines()[-1])
        report['speed_large'] = large
        print('  ' + json.dumps(large), flush=True)
    save()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
