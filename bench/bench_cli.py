#!/usr/bin/env python3
"""Process wall time of ``mocap-calib calibrate --static --wand`` on simulated sessions.

Usage::

    python bench/bench_cli.py [--presets paper4,ring8,room16] [--runs 3] [--seed 1]
                              [--baseline-report wait | --baseline-src DIR]

Per preset (4 and 8 cameras at 1280x1024, 16 at 2048x1536; 1000 wand frames, 0.15 px
noise, 3 % dropout, 1 % ghosts) the session is simulated once into CSV files, then the
command runs as a fresh process (``python -m mocap_calib.cli``, interpreter start-up and
imports included) ``--runs`` times in each of two variants, alternating:

- ``new``: the command as a user runs it (the report drawn by a background process after
  the calibration is written and published);
- ``baseline``: the same command with ``--report wait`` (the report drawn before the
  command returns, as it was before the background report); or, with ``--baseline-src
  DIR`` (e.g. ``git archive main | tar -x -C DIR``), the same command as ``new`` run by
  the code of another source tree (``DIR`` first on ``PYTHONPATH``), and the two
  calibrations compared (the largest difference of a camera parameter, of a centre).

Printed per run: wall and CPU seconds of the command's own process (children excluded:
the background report is not the command's), the calibration time it reports, and the
load average; then the medians and the ratio baseline / new in the same run. The machine
may be shared: compare the ratios, not the seconds.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
_CALIBRATION_S = re.compile(r'calibration of \d+ cameras in ([0-9.]+) s')
_BACKGROUND_PID = re.compile(r'in the background, pid (\d+)')


def _user_env() -> dict[str, str]:
    """This environment as a user's: bytecode written (``PYTHONDONTWRITEBYTECODE`` unset).

    With it set (some CI and sandbox shells), every run compiles the package's sources
    again: ~0.2 s of CPU and up to 1 s of wall at load per process, which no installed
    package pays. The first run of each side writes the ``.pyc`` files.
    """
    env = dict(os.environ)
    env.pop('PYTHONDONTWRITEBYTECODE', None)
    return env


def _wait_gone(pid: int) -> None:
    """Wait until process ``pid`` (not our child: the command's detached report) ended."""
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.02)


def _run(
    cmd: list[str], env: dict[str, str] | None = None, cwd: Path | None = None
) -> tuple[float, float, float, float | None]:
    """(wall s, CPU s of the process itself, calibration s it printed, s until its
    background report was drawn or None). The next run starts after that report."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the detached report is no child of ours: RUSAGE_CHILDREN counts the command only
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    m = _CALIBRATION_S.search(proc.stdout)
    if m is None:
        raise SystemExit(f'{" ".join(cmd)}: no calibration line in its output:\n'
                         f'{proc.stdout}\n{proc.stderr}')  # fmt: skip
    ready = None
    bg = _BACKGROUND_PID.search(proc.stdout)
    if bg is not None:
        _wait_gone(int(bg.group(1)))
        ready = time.perf_counter() - t0
    return wall, cpu, float(m.group(1)), ready


def _compare(a: Path, b: Path) -> str:
    """The largest differences between two calibration.yaml files, in words."""
    from mocap_calib.io.yamlfiles import read_calibration

    pairs = list(zip(read_calibration(a).cameras, read_calibration(b).cameras, strict=True))
    k = max(float(np.max(np.abs(x.K - y.K))) for x, y in pairs)
    d = max(float(np.max(np.abs(x.dist - y.dist))) for x, y in pairs)
    c = max(float(np.linalg.norm(x.center_w_mm - y.center_w_mm)) for x, y in pairs)
    return f'K {k:.2e} px, distortion {d:.2e}, centre {c:.2e} mm'


def bench_preset(
    preset: str, runs: int, seed: int, tmp: Path, baseline: str, baseline_src: Path | None
) -> None:
    data = tmp / preset
    size = '2048x1536' if preset == 'room16' else '1280x1024'
    py = [sys.executable, '-m', 'mocap_calib.cli']
    subprocess.run(
        [*py, 'simulate', '--preset', preset, '--seed', str(seed), '--out', str(data),
         '--validation-frames', '0'],
        check=True, capture_output=True,
    )  # fmt: skip
    base = [*py, 'calibrate', '--static', str(data / 'static.csv'), '--wand',
            str(data / 'wand.csv'), '--image-size', size]  # fmt: skip
    variants = {
        'new': [*base, '--out', str(tmp / f'{preset}_new')],
        'baseline': [*base, '--out', str(tmp / f'{preset}_base'), '--report', baseline],
    }
    envs: dict[str, dict[str, str] | None] = {'new': _user_env(), 'baseline': _user_env()}
    cwds: dict[str, Path | None] = {'new': ROOT, 'baseline': ROOT}
    if baseline_src is not None:
        variants['baseline'] = [*base, '--out', str(tmp / f'{preset}_base')]
        env = _user_env()
        env['PYTHONPATH'] = os.pathsep.join(
            [str(baseline_src), *filter(None, [os.environ.get('PYTHONPATH')])]
        )
        envs['baseline'] = env
        # python -m puts the working directory first on sys.path: the tree's own
        cwds['baseline'] = baseline_src
        for name in variants:
            where = subprocess.run(
                [sys.executable, '-c', 'import mocap_calib; print(mocap_calib.__file__)'],
                capture_output=True, text=True, env=envs[name], cwd=cwds[name], check=True,
            ).stdout.strip()  # fmt: skip
            print(f'   {name}: {where}', flush=True)
    walls: dict[str, list[float]] = {k: [] for k in variants}
    cpus: dict[str, list[float]] = {k: [] for k in variants}
    print(f'== {preset} ({size}), 1000 wand frames', flush=True)
    for i in range(runs):
        for name, cmd in variants.items():
            wall, cpu, calib, ready = _run(cmd, envs[name], cwds[name])
            walls[name].append(wall)
            cpus[name].append(cpu)
            load = os.getloadavg()[0]
            note = f'  report ready at {ready:.2f} s' if ready is not None else ''
            print(f'   run {i + 1} {name:8s} wall {wall:6.2f} s  cpu {cpu:6.2f} s  '
                  f'calibration {calib:5.2f} s  load {load:.1f}{note}', flush=True)  # fmt: skip
    med = {k: statistics.median(v) for k, v in walls.items()}
    cpu = {k: statistics.median(v) for k, v in cpus.items()}
    print(f'   median wall: new {med["new"]:.2f} s, baseline {med["baseline"]:.2f} s, '
          f'ratio {med["baseline"] / med["new"]:.2f}x; median CPU: new {cpu["new"]:.2f} s, '
          f'baseline {cpu["baseline"]:.2f} s, ratio {cpu["baseline"] / cpu["new"]:.2f}x',
          flush=True)  # fmt: skip
    if baseline_src is not None:
        diff = _compare(
            tmp / f'{preset}_new' / 'calibration.yaml', tmp / f'{preset}_base' / 'calibration.yaml'
        )
        print(f'   calibrations new - baseline: {diff}', flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--presets', default='paper4,ring8,room16')
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--baseline-report', default='wait', help='--report of the baseline (wait)')
    ap.add_argument(
        '--baseline-src', type=Path, help='baseline: this command from another source tree'
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix='bench_cli_') as tmp:
        for preset in args.presets.split(','):
            bench_preset(
                preset, args.runs, args.seed, Path(tmp), args.baseline_report, args.baseline_src
            )
    return 0


if __name__ == '__main__':
    sys.exit(main())
