#!/usr/bin/env python3
"""Live matching speed: :meth:`Matcher.push`, one frame at a time, as the matcher node calls it.

Usage::

    git archive 195bab5 | tar -x -C /tmp/base     # a version before the compiled matcher
    python bench/bench_match_live.py --baseline-src /tmp/base [--frames 2000] [--runs 3]
                                     [--preset paper4] [--ghosts 1.0] [--seed 1]
                                     [--rig dlt|truth]

One child process per run and variant, alternating ``new, numpy, baseline, new, ...`` so
that all see the same load: ``new`` is this checkout, ``numpy`` this checkout with
``MOCAP_CALIB_NUMBA=0`` (the numpy reference of the cross-camera matching), ``baseline``
the tree of ``--baseline-src`` (left out without it). Each child simulates the same take
(default paper4: 4 cameras, the wand's 2 markers, ``--ghosts`` ghost blobs per frame on
average, 0.15 px noise, 3 % dropout), builds the rig from the static frame by DLT (no
distortion; ``--rig truth``: the simulator's rig, with lens distortion), pushes
200 frames to warm up and then ``--frames`` frames, timed by ``time.process_time`` (CPU
of this single-threaded process: robust to a shared machine). Printed per run: CPU per
frame, frames/s on one core, the load average, and digests of the results: ``decisions``
(tracks, views, fills, slots and reasons of every blob) and ``points`` (positions and
RMS rounded to 1e-6): equal digests = the same results. Then the medians and the ratios
against ``new``, and how many cores 4 cameras x 240 Hz need at the median.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def child(preset: str, frames: int, seed: int, ghosts: float, rig_kind: str) -> None:
    """Run in a child process (``PYTHONPATH`` chooses the tree): print one JSON line."""
    import time

    import numpy as np

    from mocap_calib.core.matching.config import MatcherConfig
    from mocap_calib.core.matching.streaming import Matcher
    from mocap_calib.core.observations import Observations
    from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM
    from mocap_calib.lab.simulate import SimConfig, dlt_rig, simulate_session

    warm = 200
    n_cams = {'paper4': 4, 'ring8': 8, 'room16': 16}[preset]
    sim = SimConfig(
        preset=preset,
        noise_px=0.15,
        dropout=0.03,
        ghost_rate=ghosts / n_cams,
        wand_frames=frames + warm,
        validation_frames=0,
        validation_lengths_mm=(),
    )
    session = simulate_session(sim, np.random.default_rng(seed))
    rig = dlt_rig(session) if rig_kind == 'dlt' else session.rig
    wand = session.wand.observations
    starts = np.searchsorted(wand.frame, np.arange(frames + warm + 1))
    pushes = [
        Observations(
            rig.names,
            wand.frame[a:b],
            wand.cam_idx[a:b],
            wand.uv_px[a:b],
            np.full(b - a, -1),
        )
        for a, b in zip(starts[:-1], starts[1:], strict=True)
    ]
    matcher = Matcher(rig, MatcherConfig(wand_length_mm=PAPER_WAND_LENGTH_MM))
    for f in range(warm):
        matcher.push(pushes[f], frame=f)
    outs = []
    c0 = time.process_time()
    for f in range(warm, warm + frames):
        outs.append(matcher.push(pushes[f], frame=f))
    cpu = time.process_time() - c0
    decisions = hashlib.sha256()
    points = hashlib.sha256()
    for o in outs:
        for arr in (o.track_id, o.measured, o.filled, o.point_measured, o.point_filled,
                    o.row_track_id, o.row_slot, o.row_reason):  # fmt: skip
            decisions.update(np.ascontiguousarray(arr).tobytes())
        for arr in (o.points_w_mm, o.reprojection_rms_px, o.uv_px):
            points.update(np.round(np.asarray(arr), 6).tobytes())
    print(json.dumps({
        'cpu_s': cpu,
        'blobs_per_frame': float(np.diff(starts[warm:]).mean()),
        'wand_valid': int(sum(bool(o.stats.wand_valid) for o in outs)),
        'decisions': decisions.hexdigest()[:12],
        'points': points.hexdigest()[:12],
    }))  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--baseline-src', type=Path, help='source tree (has mocap_calib/)')
    ap.add_argument('--preset', default='paper4', choices=('paper4', 'ring8', 'room16'))
    ap.add_argument('--frames', type=int, default=2000)
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--ghosts', type=float, default=1.0, help='ghost blobs per frame')
    ap.add_argument(
        '--rig',
        default='dlt',
        choices=('dlt', 'truth'),
        help='the static DLT rig (no distortion, as while the wand is collected) or the '
        'true rig (lens distortion, as after a calibration)',
    )
    ap.add_argument('--child', nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        preset, frames, seed, ghosts, rig_kind = args.child
        child(preset, int(frames), int(seed), float(ghosts), rig_kind)
        return 0
    variants: dict[str, dict[str, str]] = {
        'new': dict(os.environ, PYTHONPATH=str(ROOT)),
        'numpy': dict(os.environ, PYTHONPATH=str(ROOT), MOCAP_CALIB_NUMBA='0'),
    }
    if args.baseline_src is not None:
        base = args.baseline_src.resolve()
        if not (base / 'mocap_calib' / '__init__.py').is_file():
            raise SystemExit(f'--baseline-src {base}: no mocap_calib/ package there')
        variants['baseline'] = dict(os.environ, PYTHONPATH=str(base))
    for env in variants.values():
        for var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
            env.setdefault(var, '1')
    print(
        f'== {args.preset}, Matcher.push of {args.frames} frames (after 200 to warm up), '
        f'{args.ghosts:g} ghost blobs per frame, {args.rig} rig, seed {args.seed}',
        flush=True,
    )
    cmd = [sys.executable, __file__, '--child', args.preset, str(args.frames),
           str(args.seed), str(args.ghosts), args.rig]  # fmt: skip
    got: dict[str, list[dict[str, Any]]] = {k: [] for k in variants}
    for i in range(args.runs):
        for name, env in variants.items():
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
            if out.returncode != 0:
                raise SystemExit(f'{name} child failed:\n{out.stderr}')
            r = json.loads(out.stdout.strip().splitlines()[-1])
            got[name].append(r)
            ms = 1e3 * r['cpu_s'] / args.frames
            print(
                f'   run {i + 1} {name:8s} {ms:6.3f} ms CPU/frame  {1e3 / ms:6.0f} frames/s  '
                f'{r["blobs_per_frame"]:.2f} blobs/frame  wand valid {r["wand_valid"]}  '
                f'decisions {r["decisions"]}  points {r["points"]}  '
                f'load {os.getloadavg()[0]:.1f}',
                flush=True,
            )
    med = {k: statistics.median(1e3 * r['cpu_s'] / args.frames for r in v) for k, v in got.items()}
    line = ', '.join(f'{k} {v:.3f} ms' for k, v in med.items())
    ratios = ', '.join(f'{k} / new {med[k] / med["new"]:.2f}x' for k in med if k != 'new')
    print(f'   median CPU per frame: {line}; {ratios}')
    for k, v in med.items():
        print(f'   {k}: 4 cameras x 240 Hz needs {0.240 * v:.2f} cores ({1e3 / v:.0f} frames/s)')
    same = {k: {(r['decisions'], r['points']) for r in v} for k, v in got.items()}
    print(
        f'   results identical across variants and runs: {len(set().union(*same.values())) == 1}'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
