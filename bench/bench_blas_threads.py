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
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'bench'))
from bench_ab import print_medians, run_alternating  # noqa: E402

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
        cmd = [sys.executable, str(ROOT / 'bench' / 'bench_ab.py'), '--baseline-src', str(ROOT),
               '--child', preset, str(args.frames), str(args.seed), args.method]  # fmt: skip
        got = run_alternating({name: (env, ROOT) for name, env in envs.items()}, cmd, args.runs)
        print_medians(got, {'one': 'one thread', 'default': 'default'}, 'default / one')
    return 0


if __name__ == '__main__':
    sys.exit(main())
