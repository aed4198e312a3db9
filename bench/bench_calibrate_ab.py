#!/usr/bin/env python3
"""A/B CPU of the whole calibration in one warm process: this checkout against another tree.

Usage::

    git archive main | tar -x -C /tmp/base          # any earlier version as the baseline
    python bench/bench_calibrate_ab.py --baseline-src /tmp/base [--presets paper4,ring8,room16]
                                       [--frames 1000] [--runs 3] [--repeats 2] [--seed 1]

What ``calibrate --static --wand`` prints as its calibration time, without the process
around it: :func:`mocap_calib.core.pipeline.calibrate_offline` (static labelling + DLT,
the frame selection, matching, ``airls`` refinements and re-matches, the quality gates)
on the session ``bench/profile_calibrate.py`` simulates (0.15 px noise, 3 % dropout, 1 %
ghosts, distortion; room16 at 2048x1536). Per preset one child process per run and
variant (``new`` = this checkout, ``baseline`` = ``--baseline-src`` first on
``sys.path``), alternating ``new, baseline, new, ...`` so both see the same load; each
child calibrates once to warm up (numba's cache, imports) and ``--repeats`` times timed,
and reports the smallest CPU time (``time.process_time``: robust to a shared machine),
the stage times of that run, the CPU of that run's refinements
(:func:`mocap_calib.core.refine.in_mm.refine_in_unit` as the pipeline calls it, and
:func:`~mocap_calib.core.refine.optimize.finish_refine`, the maximum-likelihood step it
runs after a pass's AIRLS alone: the solver) and the calibrated rig. Printed: every run
with the load average, the medians and the ratio baseline / new, the same for the CPU outside the
solver (matching, checks, frame selection, static stage, gates), and the largest difference between
the two trees' calibrations (K in px, distortion, camera centres in mm).
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path
from typing import Any

from _offline import Run, ab_arguments, ab_parse, ab_runs, offline_args, run_json_child


def child(preset: str, frames: int, seed: int, repeats: int) -> None:
    """Run in a child process (``sys.path[0]`` chooses the tree): print one JSON line."""
    import time

    from mocap_calib.core import pipeline
    from mocap_calib.core.pipeline import calibrate_offline

    solver = [0.0]

    def timing(fn: Any) -> Any:
        def timed(*args: object, **kwargs: object) -> object:
            t = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                solver[0] += time.process_time() - t

        return timed

    pipeline.refine_in_unit = timing(pipeline.refine_in_unit)
    if hasattr(pipeline, 'finish_refine'):  # the maximum-likelihood step run after a draft
        pipeline.finish_refine = timing(pipeline.finish_refine)
    args = offline_args(preset, frames, seed)
    calibrate_offline(*args)  # warm-up
    best = float('inf')
    best_solver = float('nan')
    timings: dict[str, float] = {}
    result = None
    for _ in range(repeats):
        solver[0] = 0.0
        t0 = time.process_time()
        result = calibrate_offline(*args)
        cpu = time.process_time() - t0
        if cpu < best:
            best, timings, best_solver = cpu, dict(result.timings_s), solver[0]
    assert result is not None and result.refined is not None
    cams = result.refined.rig.cameras
    print(
        json.dumps(
            {
                'cpu_s': best,
                'solver_cpu_s': best_solver,
                'timings_s': timings,
                'K': [c.K.tolist() for c in cams],
                'dist': [c.dist.tolist() for c in cams],
                'centre_mm': [c.center_w_mm.tolist() for c in cams],
            }
        )
    )


def run_child(src: Path, preset: str, frames: int, seed: int, repeats: int) -> dict[str, object]:
    args = [preset, '--frames', str(frames), '--seed', str(seed), '--repeats', str(repeats)]
    return run_json_child(__file__, src, args)


def main() -> None:
    ap = ab_arguments(__doc__, runs=3)
    ap.add_argument('--repeats', type=int, default=2)
    a = ab_parse(ap, lambda c: child(c.child, c.frames, c.seed, c.repeats))
    if a is None:
        return
    import numpy as np

    def show(r: int, name: str, d: Run, load: str) -> None:
        stages = ', '.join(f'{k} {v:.3f}' for k, v in d['timings_s'].items())
        print(
            f'   run {r + 1} {name:8s} cpu {d["cpu_s"]:.3f} s, outside the solver '
            f'{d["cpu_s"] - d["solver_cpu_s"]:.3f} s  (wall stages: {stages})'
            f'  load {load}',
            flush=True,
        )

    def run_one(src: Path, preset: str) -> Run:
        return run_child(src, preset, a.frames, a.seed, a.repeats)

    for _preset, runs in ab_runs(a, run_one, show):
        mn, mb = (
            statistics.median(float(d['cpu_s']) for d in runs[k]) for k in ('new', 'baseline')
        )
        print(f'   median CPU: new {mn:.3f} s, baseline {mb:.3f} s, ratio {mb / mn:.2f}x')
        on, ob = (
            statistics.median(float(d['cpu_s']) - float(d['solver_cpu_s']) for d in runs[k])
            for k in ('new', 'baseline')
        )
        print(
            f'   median CPU outside the solver: new {on:.3f} s, baseline {ob:.3f} s, '
            f'ratio {ob / on:.2f}x'
        )
        new, base = runs['new'][-1], runs['baseline'][-1]
        diff = {
            k: float(np.max(np.abs(np.asarray(new[k]) - np.asarray(base[k]))))
            for k in ('K', 'dist', 'centre_mm')
        }
        print(
            f'   calibrations new - baseline: K {diff["K"]:.2e} px, distortion '
            f'{diff["dist"]:.2e}, centre {diff["centre_mm"]:.2e} mm',
            flush=True,
        )


if __name__ == '__main__':
    main()
