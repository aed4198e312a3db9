#!/usr/bin/env python3
"""The gates' predicted length SD, this checkout against another tree: CPU, SDs, gate figures.

Usage::

    git archive main | tar -x -C /tmp/base          # any earlier version as the baseline
    python bench/bench_length_sd.py --baseline-src /tmp/base [--presets paper4,ring8,room16]
                                    [--frames 1000] [--runs 2] [--seed 1]

Per preset and run one child process per variant (``new`` = this checkout, ``baseline``
= ``--baseline-src`` first on ``sys.path``), alternating: each calibrates the session
``bench/profile_calibrate.py`` simulates (:func:`~mocap_calib.core.pipeline.calibrate_offline`,
``airls``), then on its refined rig and matched samples times
:func:`~mocap_calib.core.inliers.predicted_length_sd` (the noise sigma of the gates; the
smallest CPU time of 5 calls) and evaluates the quality gates. Printed: the CPU per call
with the load average, the medians and the ratio baseline / new, the largest relative
difference of the two trees' SDs, and every gate figure that differs between them.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from _offline import Run, ab_arguments, ab_parse, ab_runs, offline_args, run_json_child


def child(preset: str, frames: int, seed: int) -> None:
    """Run in a child process (``sys.path[0]`` chooses the tree): print one JSON line."""
    import time

    from mocap_calib.core.gates import evaluate_gates
    from mocap_calib.core.inliers import frame_errors, noise_sigma_px, predicted_length_sd
    from mocap_calib.core.pipeline import calibrate_offline
    from mocap_calib.core.static_object import THREE_AXIS_FRAME

    args = offline_args(preset, frames, seed)
    config = args[-1]
    res = calibrate_offline(*args)
    assert res.wand is not None and res.refined is not None
    rig, wand = res.refined.rig, res.wand
    length = config.resolved_wand_length(THREE_AXIS_FRAME)
    fe = frame_errors(rig, wand, length)
    sigma = noise_sigma_px(fe, wand.mask)
    sd = predicted_length_sd(rig, wand, sigma)
    best = float('inf')
    for _ in range(5):
        t0 = time.process_time()
        predicted_length_sd(rig, wand, sigma)
        best = min(best, time.process_time() - t0)
    report = evaluate_gates(rig, wand, length, config.gates)
    gates = {f'{g.name} {g.camera}'.strip(): g.value for g in report.results}
    print(json.dumps({'cpu_s': best, 'sd_mm': sd.tolist(), 'gates': gates}))


def run_child(src: Path, preset: str, frames: int, seed: int) -> dict[str, object]:
    return run_json_child(__file__, src, [preset, '--frames', str(frames), '--seed', str(seed)])


def main() -> None:
    ap = ab_arguments(__doc__, runs=2)
    a = ab_parse(ap, lambda c: child(c.child, c.frames, c.seed))
    if a is None:
        return
    import numpy as np

    def show(r: int, name: str, d: Run, load: str) -> None:
        print(f'   run {r + 1} {name:8s} {1e3 * d["cpu_s"]:.1f} ms per call  load {load}')

    def run_one(src: Path, preset: str) -> Run:
        return run_child(src, preset, a.frames, a.seed)

    for _preset, runs in ab_runs(a, run_one, show):
        mn, mb = (
            statistics.median(float(d['cpu_s']) for d in runs[k]) for k in ('new', 'baseline')
        )
        print(
            f'   median: new {1e3 * mn:.1f} ms, baseline {1e3 * mb:.1f} ms, ratio {mb / mn:.2f}x'
        )
        sn = np.asarray(runs['new'][-1]['sd_mm'])
        sb = np.asarray(runs['baseline'][-1]['sd_mm'])
        ok = sb > 0
        rel = np.abs(sn[ok] / sb[ok] - 1.0) if np.any(ok) else np.zeros(1)
        print(
            f'   SD new / baseline - 1: max {rel.max():.2e}, median {np.median(rel):.2e}; '
            f'zero SDs {int(np.sum(sn == 0))} / {int(np.sum(sb == 0))} of {sn.size}'
        )
        gn = runs['new'][-1]['gates']
        gb = runs['baseline'][-1]['gates']
        assert isinstance(gn, dict) and isinstance(gb, dict)
        moved = [f'{k} {gn[k]:.7g} against {gb[k]:.7g}' for k in gn if gn[k] != gb.get(k)]
        print(f'   gate figures that differ: {"; ".join(moved) if moved else "none"}', flush=True)


if __name__ == '__main__':
    main()
