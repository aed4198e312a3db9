#!/usr/bin/env python3
"""Start-up of ``mocap-calib calibrate``: the CPU and wall its imports take, A/B.

Usage::

    python bench/bench_startup.py [--runs 8] [--baseline-src DIR]

A fresh interpreter (``python -c``, ``-I``-free so ``PYTHONPATH`` picks the tree) does
what ``calibrate --static --wand`` does before its first computation and at its first
compiled calls: builds the CLI's parser (which imports the command's modules), imports
the modules the command imports lazily (pipeline, gates, cameras/results/report files,
the background report's launcher, the numba kernels), and makes one gated assignment
(the matcher's Hungarian step) and one undistortion through the compiled kernels (their
numba cache loaded). Printed per run: the child's CPU (user + system) and wall from
interpreter start, how many ``scipy`` / ``numba`` modules it holds, and the load average;
then the medians and the ratio baseline / new. With ``--baseline-src DIR`` (e.g.
``git worktree add --detach DIR main``) the same runs alternate with that tree's code
(``DIR`` first on ``PYTHONPATH``, run from ``DIR``); without, the two sides are this tree
(a noise check: the ratio should be ~1). The children write and use ``.pyc`` files, as
an installed package does, even where ``PYTHONDONTWRITEBYTECODE`` is set (``--no-bytecode``
keeps it: every run compiles the sources again, ~0.2 s of CPU more). The machine may be
shared: compare the ratios.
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

_CHILD = r"""
import resource, sys, time
t0 = time.perf_counter()
from mocap_calib.cli.app import build_parser
build_parser()
import importlib
for name in ('mocap_calib.core.pipeline', 'mocap_calib.core.gates',
             'mocap_calib.io.cameras_file', 'mocap_calib.io.results', 'mocap_calib.io.report',
             'mocap_calib.cli.report_job', 'mocap_calib.core.static.resection',
             'mocap_calib.core.matching.kernels', 'mocap_calib.core.geometry.kernels'):
    importlib.import_module(name)
import numpy as np
from mocap_calib.core.geometry.camera import Camera, Rig
from mocap_calib.core.geometry.epipolar import RigGeometry, assign_gated
assign_gated(np.array([[0.1, 3.0], [2.0, 0.2], [0.3, 0.4]]), 1.0)
K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
dist = np.array([-0.1, 0.01, 0.0, 0.0, 0.0])
cams = tuple(Camera(f'c{c}', 640, 480, K, dist, np.eye(3), np.array([100.0 * c, 0.0, 1e3]))
             for c in range(2))
RigGeometry.from_rig(Rig(cams)).undistort(np.array([0, 1]), np.array([[10.0, 20.0], [30.0, 40.0]]))
ru = resource.getrusage(resource.RUSAGE_SELF)
import json
print(json.dumps({
    'cpu_s': ru.ru_utime + ru.ru_stime,
    'wall_s': time.perf_counter() - t0,
    'scipy': sum(1 for m in sys.modules if m == 'scipy' or m.startswith('scipy.')),
    'numba': sum(1 for m in sys.modules if m == 'numba' or m.startswith('numba.')),
    'scipy_optimize': 'scipy.optimize' in sys.modules,
}))
"""


def _child(env: dict[str, str], cwd: Path) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, '-c', _CHILD], env=env, cwd=cwd, capture_output=True, text=True
    )
    if out.returncode != 0:
        raise SystemExit(f'start-up child failed in {cwd}:\n{out.stderr}')
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--runs', type=int, default=8)
    ap.add_argument('--baseline-src', type=Path, default=None)
    ap.add_argument(
        '--no-bytecode',
        action='store_true',
        help='keep PYTHONDONTWRITEBYTECODE as set (the sources compiled in every run)',
    )
    args = ap.parse_args()
    base_src = (args.baseline_src or ROOT).resolve()
    sides = {'new': ROOT, 'baseline': base_src}
    envs = {}
    for name, src in sides.items():
        env = dict(os.environ)
        if not args.no_bytecode:  # as a user's: an installed package has its .pyc files
            env.pop('PYTHONDONTWRITEBYTECODE', None)
        env['PYTHONPATH'] = os.pathsep.join([str(src), *filter(None, [env.get('PYTHONPATH')])])
        envs[name] = env
        _child(env, src)  # warm: numba's cache and the OS's file cache
    cpu: dict[str, list[float]] = {k: [] for k in sides}
    wall: dict[str, list[float]] = {k: [] for k in sides}
    for i in range(args.runs):
        for name, src in sides.items():
            r = _child(envs[name], src)
            cpu[name].append(r['cpu_s'])
            wall[name].append(r['wall_s'])
            print(
                f'run {i + 1} {name:8s} cpu {r["cpu_s"]:.3f} s  wall {r["wall_s"]:.3f} s  '
                f'scipy modules {r["scipy"]:3d}  numba {r["numba"]:3d}  '
                f'scipy.optimize {"yes" if r["scipy_optimize"] else "no "}  '
                f'load {os.getloadavg()[0]:.1f}',
                flush=True,
            )
    c = {k: statistics.median(v) for k, v in cpu.items()}
    w = {k: statistics.median(v) for k, v in wall.items()}
    print(
        f'median CPU: new {c["new"]:.3f} s, baseline {c["baseline"]:.3f} s, ratio '
        f'{c["baseline"] / c["new"]:.2f}x; median wall: new {w["new"]:.3f} s, baseline '
        f'{w["baseline"]:.3f} s, ratio {w["baseline"] / w["new"]:.2f}x'
    )


if __name__ == '__main__':
    main()
