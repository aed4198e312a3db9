#!/usr/bin/env python3
"""Peak memory of reading a large observations CSV (``mocap_calib.io.csvfiles``).

Writes a CSV of unique rows (4 cameras x 4 blobs per frame) of ``--size-mb`` and reads it
in a fresh process with the default limits (a 1 GB file has ~37 M blobs, more than twice
the default ``max_blobs`` of 10 M: refused from its size before reading), then a file of
``--read-mb`` that is read whole. Printed per file: rows, outcome, seconds, the reader
process's peak RSS and its baseline (the same process after its imports, before reading),
and the peak over the parsed table (40 bytes per blob).

    ./run python bench/bench_csv_memory.py [--size-mb 1024] [--read-mb 200] [--dir /tmp]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

CHILD = r"""
import json, resource, sys, time
from mocap_calib.io.csvfiles import read_observations
from mocap_calib.core.errors import MocapCalibError
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
try:
    obs = read_observations(sys.argv[1])
    outcome, rows = 'read', len(obs)
except MocapCalibError as err:
    outcome, rows = f'refused: {err}', 0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({'outcome': outcome, 'rows': rows, 'time_s': time.perf_counter() - t0,
                  'base_mb': base / 1024, 'peak_mb': peak / 1024}))
"""


def write_csv(path: Path, size_mb: float) -> int:
    """A CSV of unique rows of about ``size_mb``; returns its number of rows."""
    target = size_mb * 1024 * 1024
    written = rows = 0
    frame = 0
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write('frame,camera,u,v\n')
        while written < target:
            lines = [
                f'{f},cam{c},{100.0 + 3 * b + c * 0.25 + (f % 97) * 0.5:.3f},'
                f'{200.0 + b * 7.125 + (f % 89) * 0.75:.3f}\n'
                for f in range(frame, frame + 20_000)
                for c in range(4)
                for b in range(4)
            ]
            chunk = ''.join(lines)
            fh.write(chunk)
            written += len(chunk)
            rows += len(lines)
            frame += 20_000
    return rows


def read_in_child(path: Path) -> dict[str, Any]:
    done = subprocess.run(
        [sys.executable, '-c', CHILD, str(path)], capture_output=True, text=True, check=True
    )
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--size-mb', type=float, default=1024.0)
    ap.add_argument('--read-mb', type=float, default=200.0)
    ap.add_argument('--dir', type=Path, default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        for size in (args.size_mb, args.read_mb):
            path = Path(tmp) / f'obs_{int(size)}mb.csv'
            t0 = time.perf_counter()
            rows = write_csv(path, size)
            mb = path.stat().st_size / 2**20
            print(f'{path.name}: {mb:.0f} MB, {rows} rows (written in '
                  f'{time.perf_counter() - t0:.0f} s)', flush=True)  # fmt: skip
            r = read_in_child(path)
            peak, base, secs = float(r['peak_mb']), float(r['base_mb']), float(r['time_s'])
            blobs = int(r['rows'])
            table_mb = blobs * 40 / 2**20
            ratio = f', {(peak - base) / table_mb:.2f}x the parsed table' if table_mb else ''
            print(f'  {r["outcome"]}')
            print(
                f'  {blobs} blobs in {secs:.1f} s; peak RSS {peak:.0f} MB (baseline '
                f'{base:.0f} MB, {peak / mb:.2f}x the file{ratio})',
                flush=True,
            )
            path.unlink()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
