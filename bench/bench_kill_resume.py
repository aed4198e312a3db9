#!/usr/bin/env python3
"""kill -9 of the live calibrator at 20 seeded random points, then ``resume:=true``.

Issue 16's target: 20 sessions, each killed once at a random message of its static
capture (a fifth of the points) or wand collection, restarted with ``resume:=true`` and
fed again from the start (a restarted replay); each must end with the calibration of
one uninterrupted run, to the last digit. Prints one line per session (kill point, the
state it was killed in, the seconds it took against the uninterrupted run's) and
``N/20 equal``. The harness is ``test/ros/resume_harness.py`` (the suite's test with a
few kills uses it too). Deadlines scale by ``MOCAP_TEST_PATIENCE`` (default 6), as the
suite's.

    ./run python bench/bench_kill_resume.py [--sessions 20] [--seed 16]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PATIENCE = float(os.environ.get('MOCAP_TEST_PATIENCE', '6'))


def _harness() -> Any:
    from mocap_calib.lab.scripts import load_script

    return load_script(ROOT / 'test' / 'ros' / 'resume_harness.py')


def _spin_until(ex: Any, pred: Any, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s * PATIENCE
    while not pred():
        if time.monotonic() >= end:
            return bool(pred())
        ex.spin_once(timeout_sec=0.05)
    return True


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--sessions', type=int, default=20)
    p.add_argument('--seed', type=int, default=16)
    args = p.parse_args()
    import rclpy
    from rclpy.context import Context

    h = _harness()
    items = h.stream(h.simulated_session())
    ctx = Context()
    rclpy.init(context=ctx, domain_id=h.domain())
    equal = 0
    try:
        with tempfile.TemporaryDirectory(prefix='bench_kill_resume_') as tmp:
            root = Path(tmp)
            t0 = time.perf_counter()
            reference = h.uninterrupted(ctx, items, root / 'reference')
            base_s = time.perf_counter() - t0
            print(f'uninterrupted reference (in-process): {base_s:.1f} s, '
                  f'{h.n_static(items)} static messages, {len(items) - h.n_static(items)} '
                  'wand frames')  # fmt: skip
            rng = np.random.default_rng(args.seed)
            points = h.kill_points(rng, items, args.sessions, max(1, args.sessions // 5))
            rng.shuffle(points)
            for n, kill in enumerate(points):
                out, logs = root / f's{n}', root / f's{n}_logs'
                logs.mkdir()
                t0 = time.perf_counter()
                outcome = h.run_session(ctx, _spin_until, items, out, [kill], logs)
                took_s = time.perf_counter() - t0
                same = not outcome.error and outcome.cameras == reference
                equal += same
                if not same:  # its output folder and process logs, kept
                    kept = Path(tempfile.mkdtemp(prefix=f'bench_kill_resume_s{n + 1}_'))
                    shutil.copytree(root, kept, symlinks=True, dirs_exist_ok=True)
                    print(f'session {n + 1}: kept in {kept}')
                where = 'static' if kill < h.n_static(items) else 'wand'
                state = outcome.kills[0][1] if outcome.kills else '?'
                print(f'session {n + 1:2d}: killed after message {kill:3d} ({where}, state '
                      f'{state}), {took_s:5.1f} s ({took_s / base_s:.1f}x the reference): '
                      f'{"equal" if same else "DIFFERENT " + outcome.error[:300]}',
                      flush=True)  # fmt: skip
    finally:
        ctx.try_shutdown()
    print(f'{equal}/{len(points)} equal to the uninterrupted calibration')
    return 0 if equal == len(points) else 1


if __name__ == '__main__':
    sys.exit(main())
