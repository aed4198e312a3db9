#!/usr/bin/env python3
"""Where the time of a calibration goes: cProfile of the pipeline on simulated sessions.

Usage::

    python bench/profile_calibrate.py [--presets paper4,ring8,room16] [--frames 1000]
                                      [--seed 1] [--top 20] [--sort tottime|cumtime]
                                      [--out DIR]

Per preset (4, 8 and 16 cameras; room16 is 2048x1536) one session is simulated (0.15 px
noise, 3 % dropout, 1 % ghosts, distortion) and the whole job from blobs
(:func:`mocap_calib.core.pipeline.calibrate_offline`: static labelling + DLT, matching,
``airls`` with its maximum-likelihood step) runs once to warm up and once under cProfile.
Printed: the load average (the machine may be shared: compare the shares, not the
seconds), the stage times, how many linearisations (``cost.jacobian``) and Schur solves
the refinement did, and the ``--top`` functions by ``--sort``. ``--out`` keeps the
``.prof`` files (``python -m pstats FILE`` or snakeviz read them).

The whole command, imports and the report included::

    python -X importtime -m mocap_calib.cli calibrate ... 2> imports.txt
    python -m cProfile -o calibrate.prof -m mocap_calib.cli calibrate --static S --wand W --out O
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _offline import offline_args  # noqa: E402

from mocap_calib.core.pipeline import calibrate_offline  # noqa: E402


def _calls(stats: pstats.Stats, suffix: str, name: str) -> int:
    """Primitive calls of the function ``name`` defined in a file ending with ``suffix``."""
    table = stats.stats  # type: ignore[attr-defined]
    return sum(v[0] for (file, _, fn), v in table.items() if file.endswith(suffix) and fn == name)


def profile_preset(
    preset: str, frames: int, seed: int, top: int, sort: str, out: Path | None
) -> None:
    args = offline_args(preset, frames, seed)
    calibrate_offline(*args)  # warm-up: imports, caches
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    result = calibrate_offline(*args)
    prof.disable()
    wall = time.perf_counter() - t0
    stats = pstats.Stats(prof)
    load = ', '.join(f'{v:.1f}' for v in os.getloadavg())
    stages = ', '.join(f'{k} {v:.3f} s' for k, v in result.timings_s.items())
    jac = _calls(stats, os.path.join('refine', 'cost.py'), 'jacobian')
    solves = _calls(stats, os.path.join('refine', 'lm.py'), 'solve')
    refined = result.refined
    print(f'== {preset}: {len(args[3])} cameras x {frames} wand frames, load {load}')
    print(f'   wall {wall:.3f} s under cProfile; stages: {stages}')
    if refined is not None:
        print(
            f'   refinement: {refined.iterations} AIRLS reweightings, {jac} linearisations, '
            f'{solves} Schur solves; {refined.status}'
        )
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats(sort).print_stats(top)
    lines = buf.getvalue().splitlines()
    start = next((i for i, line in enumerate(lines) if line.lstrip().startswith('ncalls')), 0)
    print('\n'.join(lines[start:]).rstrip())
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        prof.dump_stats(str(out / f'{preset}.prof'))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--presets', default='paper4,ring8,room16')
    ap.add_argument('--frames', type=int, default=1000, help='wand frames (1000)')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--top', type=int, default=20, help='functions listed per preset (20)')
    ap.add_argument('--sort', default='tottime', choices=('tottime', 'cumtime'))
    ap.add_argument('--out', type=Path, help='directory for the .prof files')
    args = ap.parse_args()
    for preset in args.presets.split(','):
        profile_preset(preset, args.frames, args.seed, args.top, args.sort, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
