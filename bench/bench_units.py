#!/usr/bin/env python3
"""Benchmark: the same wand capture in other units gives the same matches.

A simulated paper4 take (0.15 px noise, 3 % dropout, 1 % ghosts; the DLT rig of its
static frame, as the matcher meets it) is matched with the rig's translations and the
wand length scaled by 0.001 (metres), 0.1 (cm), 1 (mm), 25.4^-1 (inches) and 1000 (um).
Printed per unit: the frames with a valid wand and whether every blob's assignment
equals the millimetre run's, for the gates relative to the wand length (what
``calibrate``, ``match`` and ``validate`` use) and for the fixed millimetre gates of
``MatcherConfig`` read in that unit (the former behaviour).

Usage: ``python bench/bench_units.py [--seed S] [--frames N]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.core.matching import MatcherConfig, MatchResult, match_take  # noqa: E402
from mocap_calib.core.matching.relative import matcher_for_wand  # noqa: E402
from mocap_calib.core.static.calibrate import calibrate_static  # noqa: E402
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM, THREE_AXIS_FRAME  # noqa: E402
from mocap_calib.lab.simulate import SimConfig, simulate_session  # noqa: E402

UNITS = (('m', 1e-3), ('cm', 0.1), ('mm', 1.0), ('in', 1 / 25.4), ('um', 1e3))


def _key(r: MatchResult) -> tuple[list[int], list[int], list[bool]]:
    return r.row_reason.tolist(), r.row_slot.tolist(), r.stats.wand_valid.tolist()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--frames', type=int, default=2000)
    args = ap.parse_args()
    sess = simulate_session(
        SimConfig(preset='paper4', wand_frames=args.frames, validation_frames=0),
        np.random.default_rng(args.seed),
    )
    sizes = [(c.width_px, c.height_px) for c in sess.rig.cameras]
    rig = calibrate_static(sess.static.observations, THREE_AXIS_FRAME, sizes).rig
    obs = sess.wand.observations
    L = PAPER_WAND_LENGTH_MM
    base = MatcherConfig(wand_length_mm=L)
    ref_rel = _key(match_take(rig, obs, matcher_for_wand(L, base=base)))
    ref_mm = _key(match_take(rig, obs, base))
    n = int(np.unique(obs.frame).size)
    print(f'paper4 seed {args.seed}: {n} wand frames, DLT rig; valid frames and identical to mm')
    print('unit    scale     relative gates            millimetre gates')
    ok = True
    for unit, s in UNITS:
        scaled = Rig(tuple(c.replace(t_cw_mm=c.t_cw_mm * s) for c in rig.cameras))
        rel = _key(match_take(scaled, obs, matcher_for_wand(L * s, base=base)))
        mm = _key(match_take(scaled, obs, MatcherConfig(wand_length_mm=L * s)))
        same_rel, same_mm = rel == ref_rel, mm == ref_mm
        ok &= same_rel
        print(
            f'{unit:<4} {s:9.4g}  {sum(rel[2]):6d} / {n}  '
            f'{"identical" if same_rel else "DIFFER":9}'
            f'   {sum(mm[2]):6d} / {n}  {"identical" if same_mm else "differ"}'
        )
    print('relative gates: ' + ('identical matches in every unit' if ok else 'NOT identical'))
    return 0 if ok else 1


if __name__ == '__main__':
    raise SystemExit(main())
