"""``./run calibrate`` idle, then under CPU hogs: does it publish, how much slower, same result?

The issue's target: with 3 CPU hogs on 2 cores, 10 of 10 runs publish, each in at most
3x its idle time, with the same calibration as idle (to the last digit). One idle run is
the baseline of this same invocation; each loaded run goes through
``bench/under_load.sh -n HOGS mocap-calib demo ...`` (the hogs stop with the run). The
calibrations are compared as written (``cameras`` of calibration.yaml: every float as
YAML writes it, i.e. its shortest round-trip repr) and by the wand frames they used.

    ./run python bench/bench_calibrate_under_load.py [--runs 10] [--hogs 3] [--bag BAG]

Prints one line per run and a summary; exits 1 when a target was missed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]


def _demo(out: Path, bag: Path, hogs: int) -> tuple[float, int, str]:
    """One ``mocap-calib demo`` run; (wall s, exit status, last output lines)."""
    cmd = [sys.executable, '-m', 'mocap_calib.cli', 'demo', '--bag', str(bag), '--out', str(out)]
    if hogs:
        cmd = [str(ROOT / 'bench' / 'under_load.sh'), '-n', str(hogs), *cmd]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = '\n'.join((proc.stdout + proc.stderr).strip().splitlines()[-4:])
    return wall, proc.returncode, tail


def _result(out: Path) -> tuple[Any, Any] | None:
    """(cameras, wand frames used) of a run's calibration.yaml, or None."""
    path = out / 'calibration.yaml'
    if not path.is_file():
        return None
    data = yaml.safe_load(path.read_text(encoding='utf-8'))
    return data['cameras'], data.get('provenance', {}).get('wand_frames')


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--runs', type=int, default=10, help='loaded runs (10)')
    p.add_argument('--hogs', type=int, default=3, help='CPU hogs during each loaded run (3)')
    p.add_argument('--bag', type=Path, default=ROOT / 'bags' / 'paper4_session')
    p.add_argument('--max-ratio', type=float, default=3.0, help='target: loaded / idle (3)')
    args = p.parse_args()

    with tempfile.TemporaryDirectory(prefix='bench_under_load_') as tmp:
        idle_out = Path(tmp) / 'idle'
        idle_s, rc, tail = _demo(idle_out, args.bag, 0)
        base = _result(idle_out)
        print(f'idle: exit {rc}, {idle_s:.1f} s, wand frames {base[1] if base else None}')
        if rc != 0 or base is None:
            print(tail)
            return 1
        missed = 0
        times = []
        for i in range(args.runs):
            out = Path(tmp) / f'loaded{i}'
            wall, rc, tail = _demo(out, args.bag, args.hogs)
            got = _result(out)
            same = got is not None and got == base
            ratio = wall / idle_s
            ok = rc == 0 and same and ratio <= args.max_ratio
            missed += not ok
            times.append(wall)
            print(
                f'run {i + 1}/{args.runs} with {args.hogs} hogs: exit {rc}, {wall:.1f} s '
                f'({ratio:.2f}x idle), wand frames {got[1] if got else None}, '
                f'calibration {"identical to idle" if same else "DIFFERENT or missing"}'
                + ('' if ok else '  <- target missed')
            )
            if rc != 0:
                print('  ' + tail.replace('\n', '\n  '))
        print(
            f'summary: {args.runs - missed}/{args.runs} runs published the idle calibration '
            f'within {args.max_ratio:g}x its {idle_s:.1f} s; loaded time max '
            f'{max(times, default=0) / idle_s:.2f}x, median '
            f'{sorted(times)[len(times) // 2] / idle_s if times else 0:.2f}x'
        )
        return 1 if missed else 0


if __name__ == '__main__':
    raise SystemExit(main())
