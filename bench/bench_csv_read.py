#!/usr/bin/env python3
"""CPU of reading an observations CSV: the column reader against the row reader, A/B.

Usage::

    python bench/bench_csv_read.py [--presets paper4,ring8,room16] [--runs 7] [--seed 1]

Per preset a session is simulated (1000 wand frames) and its ``wand.csv`` written; then
``read_observations`` (which takes a plain file column by column,
``csvfiles._read_plain``) and the row-by-row reader it falls back to (``csvfiles._read``,
the code before the column reader) read it ``--runs`` times each, alternating, with the
rig's camera names and image sizes as ``calibrate`` gives them. Printed: the rows, the
load average, the median CPU of each side, the ratio, and whether the tables are equal
(they must be).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.io import csvfiles  # noqa: E402
from mocap_calib.io.csvfiles import read_observations, write_observations  # noqa: E402
from mocap_calib.lab.simulate import SimConfig, simulate_session  # noqa: E402


def _ab(
    path: Path, names: tuple[str, ...], sizes: list[tuple[int, int]], runs: int
) -> tuple[dict[str, Any], dict[str, list[float]]]:
    """The table each reader read and its CPU seconds per run, alternating."""

    def by_rows() -> Any:
        with open(path, encoding='utf-8-sig', newline='') as fh:
            return csvfiles._read(fh, path, names, sizes, None, csvfiles.CsvLimits(), None)

    def by_columns() -> Any:
        return read_observations(path, camera_names=names, image_sizes_px=sizes)

    sides = {'new': by_columns, 'baseline': by_rows}
    cpu: dict[str, list[float]] = {k: [] for k in sides}
    tables: dict[str, Any] = {}
    for _ in range(runs):
        for name, read in sides.items():
            t = time.process_time()
            tables[name] = read()
            cpu[name].append(time.process_time() - t)
    return tables, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--presets', default='paper4,ring8,room16')
    ap.add_argument('--runs', type=int, default=7)
    ap.add_argument('--seed', type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix='bench_csv_read_') as tmp:
        for preset in args.presets.split(','):
            session = simulate_session(
                SimConfig(preset=preset, wand_frames=1000, validation_frames=0),
                np.random.default_rng(args.seed),
            )
            path = Path(tmp) / f'{preset}_wand.csv'
            write_observations(path, session.wand.observations)
            names = session.rig.names
            sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]

            tables, cpu = _ab(path, names, sizes, args.runs)
            a, b = tables['new'], tables['baseline']
            same = a.camera_names == b.camera_names and all(
                np.array_equal(getattr(a, k), getattr(b, k))
                for k in ('frame', 'cam_idx', 'uv_px', 'label')
            )
            med = {k: statistics.median(v) for k, v in cpu.items()}
            ratio = med['baseline'] / med['new']
            print(f'{preset}: {len(a)} rows; median CPU new {med["new"] * 1e3:.1f} ms, '
                  f'baseline {med["baseline"] * 1e3:.1f} ms, ratio {ratio:.2f}x; tables equal: '
                  f'{same}; load {os.getloadavg()[0]:.1f}', flush=True)  # fmt: skip
    return 0


if __name__ == '__main__':
    sys.exit(main())
