#!/usr/bin/env python3
"""CPU of the command's ``report_data.npz`` write: this checkout against another tree.

Usage::

    git archive main | tar -x -C /tmp/base          # any earlier version as the baseline
    python bench/bench_report_data.py --baseline-src /tmp/base [--presets paper4,ring8,room16]
                                      [--frames 1000] [--runs 5] [--repeats 20] [--seed 1]

:func:`mocap_calib.io.report.write_report_data` (what ``calibrate`` writes for its
background report: the wand samples, (F, 2, C, 2) pixels, their mask and frames) on the
truth-labelled wand take of the seeded simulated session of each preset, into a fresh
directory each call (the atomic write's fsyncs included: CPU time leaves their wait out).
One child process per run and variant (``new`` = this checkout, ``baseline`` =
``--baseline-src`` first on ``sys.path``), alternating so both see the same load; each
reports the smallest CPU time (``time.process_time``) of ``--repeats`` calls after a
warm-up, and the file's size. Printed: every run with the load average, the medians and the
ratio baseline / new, and whether the two trees' files load to equal arrays.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _offline import Run, ab_arguments, ab_parse, ab_runs, run_json_child  # noqa: E402


def child(a: argparse.Namespace) -> None:
    """Run in a child process (``sys.path[0]`` chooses the tree): print one JSON line."""
    import tempfile
    import time

    import numpy as np

    from mocap_calib.io.report import ReportData, write_report_data
    from mocap_calib.lab.simulate import SimConfig, simulate_session, truth_wand_samples

    cfg = SimConfig(preset=a.child, wand_frames=a.frames, validation_frames=0)
    session = simulate_session(cfg, np.random.default_rng(a.seed))
    wand = truth_wand_samples(session.wand)
    data = ReportData(session.rig, {}, 'bench', wand=wand, wand_length_mm=250.03)
    best = float('inf')
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.repeats + 1):  # the first: the warm-up
            out = Path(tmp) / f'w{i}'
            out.mkdir()
            t0 = time.process_time()
            path = write_report_data(out, data)
            dt = time.process_time() - t0
            best = min(best, dt) if i else best
        with np.load(path) as z:
            arrays = {k: z[k].tolist() for k in z.files}
        size = path.stat().st_size
    print(json.dumps({'cpu_s': best, 'bytes': size, 'arrays': arrays}))


def main() -> None:
    ap = ab_arguments(__doc__ or '', runs=5)
    ap.add_argument('--repeats', type=int, default=20)
    a = ab_parse(ap, child)
    if a is None:
        return
    args = ['--frames', str(a.frames), '--seed', str(a.seed), '--repeats', str(a.repeats)]

    def run_one(src: Path, preset: str) -> Run:
        return run_json_child(__file__, src, [preset, *args])

    def show(r: int, name: str, d: Run, load: str) -> None:
        print(f'   run {r + 1} {name:8s} cpu {1e3 * d["cpu_s"]:6.2f} ms  '
              f'{d["bytes"] / 1024:7.1f} KiB  load {load}', flush=True)  # fmt: skip

    for _preset, res in ab_runs(a, run_one, show):
        new = statistics.median(d['cpu_s'] for d in res['new'])
        base = statistics.median(d['cpu_s'] for d in res['baseline'])
        print(f'   median CPU: new {1e3 * new:.2f} ms, baseline {1e3 * base:.2f} ms, '
              f'ratio {base / new:.2f}x; size {res["new"][0]["bytes"] / 1024:.1f} against '
              f'{res["baseline"][0]["bytes"] / 1024:.1f} KiB')  # fmt: skip
        same = all(d['arrays'] == res['new'][0]['arrays'] for d in res['new'] + res['baseline'])
        print(f'   arrays loaded from both trees equal: {same}', flush=True)


if __name__ == '__main__':
    main()
