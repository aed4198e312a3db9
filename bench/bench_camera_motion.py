#!/usr/bin/env python3
"""A/B CPU of the camera-motion test alone (core/stability.py): this checkout against another tree.

Usage::

    git archive main | tar -x -C /tmp/base          # any earlier version as the baseline
    python bench/bench_camera_motion.py --baseline-src /tmp/base [--presets paper4,ring8,room16]
                                        [--frames 1000] [--runs 3] [--repeats 5] [--seed 1]

Per preset one child process per run and variant (``new`` = this checkout, ``baseline`` =
``--baseline-src`` first on ``sys.path``), alternating so both see the same load. Each
child calibrates the session ``bench/profile_calibrate.py`` simulates
(:func:`mocap_calib.core.pipeline.calibrate_offline`, as ``bench_calibrate_ab.py``), then
times :func:`~mocap_calib.core.stability.camera_motion` of the refined rig on the samples
it was refined on, with the gates' limit (``GateConfig.max_camera_motion_d2``; no refit:
a good session has no camera over it), once to warm up and ``--repeats`` times, and
reports the smallest CPU time (``time.process_time``) and each camera's ``d2``. Printed:
every run with the load average, the medians and the ratio baseline / new, and the two
trees' ``d2`` per camera with their largest relative difference.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from _offline import Run, ab_arguments, ab_parse, ab_runs, offline_args, run_json_child


def child(preset: str, frames: int, seed: int, repeats: int) -> None:
    """Run in a child process (``sys.path[0]`` chooses the tree): print one JSON line."""
    import time

    from mocap_calib.core.gates import GateConfig
    from mocap_calib.core.pipeline import calibrate_offline
    from mocap_calib.core.stability import camera_motion

    result = calibrate_offline(*offline_args(preset, frames, seed))
    assert result.refined is not None and result.wand is not None
    rig, wand = result.refined.rig, result.wand
    limit = GateConfig().max_camera_motion_d2
    motion = camera_motion(rig, wand, limit=limit)  # warm-up
    best = float('inf')
    for _ in range(repeats):
        t0 = time.process_time()
        motion = camera_motion(rig, wand, limit=limit)
        best = min(best, time.process_time() - t0)
    print(json.dumps({'cpu_s': best, 'd2': [m.d2 for m in motion]}))


def main() -> None:
    ap = ab_arguments(__doc__, runs=3)
    ap.add_argument('--repeats', type=int, default=5)
    a = ab_parse(ap, lambda c: child(c.child, c.frames, c.seed, c.repeats))
    if a is None:
        return
    import numpy as np

    def show(r: int, name: str, d: Run, load: str) -> None:
        print(f'   run {r + 1} {name:8s} cpu {1e3 * d["cpu_s"]:.2f} ms  load {load}', flush=True)

    def run_one(src: Path, preset: str) -> Run:
        args = [preset, '--frames', str(a.frames), '--seed', str(a.seed)]
        return run_json_child(__file__, src, [*args, '--repeats', str(a.repeats)])

    for _preset, runs in ab_runs(a, run_one, show):
        mn, mb = (
            statistics.median(float(d['cpu_s']) for d in runs[k]) for k in ('new', 'baseline')
        )
        print(
            f'   median CPU: new {1e3 * mn:.2f} ms, baseline {1e3 * mb:.2f} ms, '
            f'ratio {mb / mn:.2f}x'
        )
        new = np.asarray(runs['new'][-1]['d2'], dtype=float)
        base = np.asarray(runs['baseline'][-1]['d2'], dtype=float)
        print('   d2 new      ' + ' '.join(f'{v:.2f}' for v in new))
        print('   d2 baseline ' + ' '.join(f'{v:.2f}' for v in base))
        print(f'   d2 largest relative difference {np.nanmax(np.abs(new - base) / base):.1e}')


if __name__ == '__main__':
    main()
