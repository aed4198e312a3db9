#!/usr/bin/env python3
"""Benchmark of wand matching (core.matching) on simulated takes.

For the presets paper4, ring8 and room16 (0.15 px noise, 3 % dropout, 1 % ghosts per
camera-frame, realistic lens distortion) the rig is the one the matcher meets in
practice: every camera resected by DLT from the simulated static frame alone (noisy
pixels of the seven markers, distortion zero). Printed per preset:

* correct: % of the emitted correspondences (the blobs in ``MatchResult.wand.mask``)
  whose simulator truth is the marker their track carries most often;
* recovered: % of the frames in which both wand markers are seen by >= 2 cameras
  (merged blobs excluded) that come out ``wand_valid``;
* frames/s of :func:`match_take` on one core (CPU time of this single-threaded process:
  BLAS limited to one thread; ``--pin`` also pins it to one CPU), and of
  :meth:`Matcher.push` (one frame at a time, as the node calls it).

Then a long run through the incremental :class:`Matcher` with the four-camera rig
(default 216,000 frames = 30 min at 120 Hz; a simulated take replayed with increasing
frame numbers), printing the resident memory (VmRSS from /proc/self/status) at its
start and end.

Usage: ``python bench/bench_match.py [--seed S] [--frames N] [--long-frames N] [--pin]``
"""

from __future__ import annotations

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.core.matching.config import MatcherConfig  # noqa: E402
from mocap_calib.core.matching.results import MatchResult  # noqa: E402
from mocap_calib.core.matching.streaming import Matcher, match_take  # noqa: E402
from mocap_calib.core.observations import Observations  # noqa: E402
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM  # noqa: E402
from mocap_calib.lab.simulate import (  # noqa: E402
    SimConfig,
    SimSession,
    SimTake,
    dlt_rig,
    simulate_session,
    truth_wand_samples,
)


def rss_kib() -> int:
    """Resident set size of this process, KiB (VmRSS of /proc/self/status)."""
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    return -1


def score(res: MatchResult, take: SimTake) -> tuple[float, float, int]:
    """(% correct emitted correspondences, % recovered frames, emitted count)."""
    assert res.wand is not None
    obs = take.observations
    truth = take.truth_marker
    used = np.flatnonzero(res.row_track_id >= 0)
    fi = np.searchsorted(res.frame, obs.frame[used])
    emitted = used[res.wand.mask[fi, res.row_slot[used], obs.cam_idx[used]]]
    majority = {}
    for t in np.unique(res.row_track_id[used]):
        vals = truth[used[res.row_track_id[used] == t]]
        vals = vals[vals >= 0]
        majority[int(t)] = int(np.bincount(vals).argmax()) if vals.size else -99
    good = sum(int(truth[i] == majority[int(res.row_track_id[i])]) for i in emitted)
    tv = truth_wand_samples(take).valid
    valid = np.zeros(tv.size, dtype=bool)
    valid[res.frame] = res.stats.wand_valid
    return 100.0 * good / max(emitted.size, 1), 100.0 * float(np.mean(valid[tv])), emitted.size


def per_frame(obs: Observations) -> list[tuple[np.ndarray, np.ndarray]]:
    """(cam_idx, uv_px) of every frame 0..F-1."""
    starts = np.searchsorted(obs.frame, np.arange(int(obs.frame.max()) + 2))
    return [
        (obs.cam_idx[a:b], obs.uv_px[a:b]) for a, b in zip(starts[:-1], starts[1:], strict=True)
    ]


def push_all(
    matcher: Matcher,
    names: tuple[str, ...],
    frames: list[tuple[np.ndarray, np.ndarray]],
    first: int,
    count: int,
) -> None:
    n = len(frames)
    for i in range(count):
        cam, uv = frames[i % n]
        f = first + i
        obs = Observations(names, np.full(cam.size, f), cam, uv, np.full(cam.size, -1))
        matcher.push(obs, frame=f)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--frames', type=int, default=2000, help='wand frames per preset')
    parser.add_argument(
        '--long-frames',
        type=int,
        default=216_000,
        help='frames of the incremental long run (0 = skip)',
    )
    parser.add_argument(
        '--pin',
        action='store_true',
        help='pin the process to one CPU (frames/s are CPU time either way)',
    )
    args = parser.parse_args()
    if args.pin and hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    config = MatcherConfig(wand_length_mm=PAPER_WAND_LENGTH_MM)
    print(
        f'seed {args.seed}, {args.frames} wand frames per preset, 0.15 px noise, '
        '3 % dropout, 1 % ghosts per camera-frame, DLT rig from the static frame'
    )
    header = (
        f'{"preset":8} {"cams":>4} {"blobs":>7} {"correct %":>10} {"recovered %":>12} '
        f'{"take fps":>9} {"push fps":>9}'
    )
    print(header)
    print('-' * len(header))
    paper4: tuple[Rig, SimSession] | None = None
    for preset in ('paper4', 'ring8', 'room16'):
        rng = np.random.default_rng(args.seed)
        sim = SimConfig(
            preset=preset,
            noise_px=0.15,
            dropout=0.03,
            ghost_rate=0.01,
            wand_frames=args.frames,
            validation_frames=0,
            validation_lengths_mm=(),
        )
        session = simulate_session(sim, rng)
        rig = dlt_rig(session)
        obs = session.wand.observations
        t0 = time.process_time()
        res = match_take(rig, obs, config)
        take_fps = args.frames / (time.process_time() - t0)
        correct, recovered, _ = score(res, session.wand)
        frames = per_frame(obs)
        n_push = min(len(frames), 500)
        matcher = Matcher(rig, config)
        t0 = time.process_time()
        push_all(matcher, rig.names, frames, 0, n_push)
        push_fps = n_push / (time.process_time() - t0)
        print(
            f'{preset:8} {len(rig):4d} {len(obs):7d} {correct:10.3f} {recovered:12.2f} '
            f'{take_fps:9.0f} {push_fps:9.0f}',
            flush=True,
        )
        if preset == 'paper4':
            paper4 = (rig, session)

    if args.long_frames > 0 and paper4 is not None:
        rig, session = paper4
        frames = per_frame(session.wand.observations)
        matcher = Matcher(rig, config)
        push_all(matcher, rig.names, frames, 0, min(1000, len(frames)))  # warm-up
        valid0 = matcher.totals['wand_valid']
        start = rss_kib()
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        step = max(1, args.long_frames // 10)
        done = 0
        print(
            f'long run: {args.long_frames} frames through Matcher.push (paper4, replaying '
            f'{len(frames)} simulated frames)'
        )
        print(f'  RSS at start: {start / 1024:.1f} MiB', flush=True)
        while done < args.long_frames:
            n = min(step, args.long_frames - done)
            push_all(matcher, rig.names, frames, 10_000 + done, n)
            done += n
            print(
                f'  {done:7d} frames  RSS {rss_kib() / 1024:.1f} MiB  '
                f'{done / (time.perf_counter() - t0):.0f} frames/s',
                file=sys.stderr,
                flush=True,
            )
        end = rss_kib()
        valid = matcher.totals['wand_valid'] - valid0
        cpu = time.process_time() - cpu0
        print(f'  RSS at end:   {end / 1024:.1f} MiB  (change {(end - start) / 1024:+.1f} MiB)')
        print(
            f'  {done} frames in {cpu:.0f} s CPU ({done / cpu:.0f} frames/s), wand valid in '
            f'{100.0 * valid / done:.1f} % of them'
        )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
