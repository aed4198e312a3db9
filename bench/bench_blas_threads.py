#!/usr/bin/env python3
"""A/B of the BLAS / OpenMP thread count: the refinement with one thread against the default.

Usage::

    python bench/bench_blas_threads.py [--presets paper4,ring8] [--frames 1000] [--runs 3]

Per preset one child process per run and variant, alternating ``one, default, one, ...``
so both see the same load: ``one`` runs with ``OPENBLAS_NUM_THREADS=1``,
``OMP_NUM_THREADS=1``, ``MKL_NUM_THREADS=1``; ``default`` with those variables removed (the
libraries then start a thread per core). Each child is ``bench_ab.py``'s: the same
simulated session refined once to warm up and once timed, printing wall and CPU time
(``time.process_time``, all threads), peak RSS, linearisations and the validation ratios
to the floor (equal in both = the same result). Printed: every run, the medians and the
ratios default / one. ``./run`` sets one thread unless the caller set the variables.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THREAD_VARS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--presets', default='paper4,ring8')
    ap.add_argument('--frames', type=int, default=1000)
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--method', default='airls')
    args = ap.parse_args()
    base = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    base['PYTHONPATH'] = str(ROOT)
    envs = {'one': dict(base, **dict.fromkeys(THREAD_VARS, '1')), 'default': base}
    print(f'{os.cpu_count()} CPUs; load {os.getloadavg()[0]:.1f}', flush=True)
    for preset in args.presets.split(','):
        print(f'== {preset} x {args.frames} wand frames, {args.method}', flush=True)
        got: dict[str, list[dict[str, float]]] = {k: [] for k in envs}
        for i in range(args.runs):
            for name, env in envs.items():
                cmd = [sys.executable, str(ROOT / 'bench' / 'bench_ab.py'), '--baseline-src',
                       str(ROOT), '--child', preset, str(args.frames), str(args.seed),
                       args.method]  # fmt: skip
                out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
                if out.returncode != 0:
                    raise SystemExit(f'{name} child failed:\n{out.stderr}')
                r = json.loads(out.stdout.strip().splitlines()[-1])
                got[name].append(r)
                rat = r['ratio_to_floor']
                print(
                    f'   run {i + 1} {name:8s} wall {r["wall_s"]:6.3f} s  '
                    f'cpu {r["cpu_s"]:6.3f} s  {r["linearisations"]:3d} linearisations  '
                    f'validation 390 {rat["390"]:.5f}x 500 {rat["500"]:.5f}x  '
                    f'load {os.getloadavg()[0]:.1f}',
                    flush=True,
                )
        parts = []
        for key, label in (('cpu_s', 'cpu'), ('wall_s', 'wall')):
            one = statistics.median(float(r[key]) for r in got['one'])
            default = statistics.median(float(r[key]) for r in got['default'])
            parts.append(f'median {label}: one thread {one:.3f} s, default {default:.3f} s, '
                         f'default / one {default / one:.2f}x')  # fmt: skip
        print('   ' + '; '.join(parts), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
