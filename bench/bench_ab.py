#!/usr/bin/env python3
"""A/B speed of the refinement: this checkout against another source tree, alternating.

Usage::

    git archive main | tar -x -C /tmp/base          # any earlier version as the baseline
    python bench/bench_ab.py --baseline-src /tmp/base [--presets paper4,ring8,room16]
                             [--frames 1000] [--runs 3] [--seed 1] [--method airls]

Per preset one child process per run and variant (``new`` = this checkout, ``baseline`` =
``--baseline-src`` first on ``sys.path``), alternating ``new, baseline, new, ...``, so
both see the same load. Each child simulates the same session (same seed; the simulator
must agree between the two trees, which the printed validation figures show; this
checkout's ``bench/bench_optimize.py`` builds it, so the baseline needs the same module
layout: after the restructure, e.g. ``git archive 43ac5f6``), refines it
once to warm up (up to 2000 frames) and once timed, and prints the refinement's wall and
CPU time (``time.process_time``: robust to a shared machine), the child's peak RSS, its
linearisations and the
validation wand-length error ratios to the floor (the same numbers from both trees =
the same result). Printed: every run, the medians and the ratios baseline / new.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def child(preset: str, frames: int, seed: int, method: str) -> None:
    """Run in a child process (``sys.path[0]`` chooses the tree): print one JSON line."""
    import time

    # the package first, from PYTHONPATH (the tree under test): bench_optimize puts this
    # checkout on sys.path, which must not win
    import mocap_calib.core.refine.optimize as opt

    sys.path.insert(1, str(ROOT / 'bench'))
    from bench_optimize import FRAME, L_MM, make_data, validation

    calls = [0]
    jacobian = opt.jacobian

    def counted(x, problem):  # type: ignore[no-untyped-def]
        calls[0] += 1
        return jacobian(x, problem)

    opt.jacobian = counted  # type: ignore[assignment]
    session, ss, ws, rig0 = make_data(preset, frames, 1000, seed)
    if frames <= 2000:  # warm caches; a large problem is long enough to need none
        opt.refine(rig0, ss, ws, FRAME, L_MM, method=method)
    calls[0] = 0
    w0, c0 = time.perf_counter(), time.process_time()
    res = opt.refine(rig0, ss, ws, FRAME, L_MM, method=method)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    floor = validation(session.rig, session)
    val = validation(res.rig, session)
    ratio = {k: val[k]['mean'] / floor[k]['mean'] for k in val}
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({'wall_s': wall, 'cpu_s': cpu, 'linearisations': calls[0],
                      'peak_rss_mib': rss_mib,
                      'ratio_to_floor': ratio, 'src': opt.__file__}))  # fmt: skip


def run_alternating(
    variants: Mapping[str, tuple[Mapping[str, str], Path]], cmd: Sequence[str], runs: int
) -> dict[str, list[dict[str, Any]]]:
    """Run the child ``cmd`` ``runs`` times per variant, alternating, and print each run.

    Args:
        variants: name -> (environment, working directory) of its child.
        cmd: the child's command line (it prints one JSON line last, as :func:`child`).
        runs: runs per variant.

    Returns:
        name -> the children's JSON results, in run order.
    """
    got: dict[str, list[dict[str, Any]]] = {k: [] for k in variants}
    for i in range(runs):
        for name, (env, cwd) in variants.items():
            out = subprocess.run(list(cmd), env=dict(env), capture_output=True, text=True, cwd=cwd)
            if out.returncode != 0:
                raise SystemExit(f'{name} child failed:\n{out.stderr}')
            r = json.loads(out.stdout.strip().splitlines()[-1])
            got[name].append(r)
            rat = r['ratio_to_floor']
            print(
                f'   run {i + 1} {name:8s} wall {r["wall_s"]:6.3f} s  '
                f'cpu {r["cpu_s"]:6.3f} s  {r["linearisations"]:3d} linearisations  '
                f'validation 390 {rat["390"]:.5f}x 500 {rat["500"]:.5f}x  '
                f'peak RSS {r["peak_rss_mib"]:.0f} MiB  load {os.getloadavg()[0]:.1f}',
                flush=True,
            )
    return got


def print_medians(
    got: Mapping[str, Sequence[Mapping[str, Any]]],
    labels: Mapping[str, str],
    ratio: str,
) -> None:
    """Print the median CPU and wall time of two variants and the second / the first.

    Args:
        got: :func:`run_alternating`'s results.
        labels: the two variants' names -> how the line calls them, the reference first.
        ratio: how the line calls the ratio second / first, e.g. ``'default / one'``.
    """
    (first, first_label), (second, second_label) = labels.items()
    parts = []
    for key, label in (('cpu_s', 'cpu'), ('wall_s', 'wall')):
        a = statistics.median(float(r[key]) for r in got[first])
        b = statistics.median(float(r[key]) for r in got[second])
        parts.append(f'median {label}: {first_label} {a:.3f} s, {second_label} {b:.3f} s, '
                     f'{ratio} {b / a:.2f}x')  # fmt: skip
    print('   ' + '; '.join(parts), flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument(
        '--baseline-src', type=Path, required=True, help='source tree (has mocap_calib/)'
    )
    ap.add_argument('--presets', default='paper4,ring8,room16')
    ap.add_argument('--frames', type=int, default=1000)
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--method', default='airls')
    ap.add_argument('--child', nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        preset, frames, seed, method = args.child
        child(preset, int(frames), int(seed), method)
        return 0
    base = args.baseline_src.resolve()
    if not (base / 'mocap_calib' / '__init__.py').is_file():
        raise SystemExit(f'--baseline-src {base}: no mocap_calib/ package there')
    variants = {name: (dict(os.environ, PYTHONPATH=str(tree)), tree)
                for name, tree in (('new', ROOT), ('baseline', base))}  # fmt: skip
    for preset in args.presets.split(','):
        print(f'== {preset} x {args.frames} wand frames, {args.method}', flush=True)
        cmd = [sys.executable, __file__, '--baseline-src', str(base), '--child', preset,
               str(args.frames), str(args.seed), args.method]  # fmt: skip
        got = run_alternating(variants, cmd, args.runs)
        print_medians(got, {'new': 'new', 'baseline': 'baseline'}, 'ratio')
    return 0


if __name__ == '__main__':
    sys.exit(main())
