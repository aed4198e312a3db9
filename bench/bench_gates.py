#!/usr/bin/env python3
"""Confusion matrix of the quality gates: every good calibration published, every bad refused.

Usage::

    python bench/bench_gates.py [--quick] [--cases PATTERN[,PATTERN...]] [--list]
                                [--live] [--no-reference] [--cache DIR] [--json out.json]

Good sessions (``good-*``): the three rig presets, 0.1-0.3 px centroid noise, 0-5 %
dropout, 0-2 ghost blobs per 100 camera-frames, five wand trajectories with different
coverage (:mod:`mocap_calib.lab.scenarios`), one in 1 or 8 wand frames, seeds 5000+
(not used by the tests). Bad sessions (``bad-*``): each preset with a camera bumped
sideways by 2 mm or turned by 0.1 degree in the middle of the wand take, a wand length
0.5 % and 1 % wrong, a frame 1 % too large or too small (with validation takes), 5 % of
the wand frames with two cameras' blobs swapped, a camera with 20 wand samples, and the
frame moved by 10 mm between the static and the wand take.

Each session is calibrated offline (``calibrate_offline`` with its validation takes) and,
with ``--live``, live (the calibrator's
:class:`~mocap_calib.core.session.CalibrationSession` fed the
static frame's blobs and the matched wand frames as the nodes deliver them; the live
graph has no validation takes, so its verdict leaves out the validation gates and is
compared with the offline verdict without them). Printed per case: published or refused
and the gates that refused it; for a published one the validation ratio to the floor
(the mean wand-length error of the 390 and 500 mm takes with the calibrated rig over that
with the simulator's true rig, the larger of the two) and the same ratio of a reference
bundle adjustment (``lm`` from the same DLT rig on the truth-matched samples: what
matching without a single error would give). Target: good ones within
max(1.05, reference) of the floor.

Live is off by default: ``test/core/test_offline_live_verdict.py`` checks the same
verdict offline and live (a good session, a bumped camera, a moved frame), and the live
session doubles a case's time. The reference BA's ratio is cached (``--cache``, default
``~/.cache/mocap_calib/bench_gates``), keyed by the case, its frame counts and a hash of
the sources it depends on (the refinement, the simulator, the triangulation): a second
run of a case costs only the pipeline.
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.core.errors import MocapCalibError  # noqa: E402
from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.core.geometry.triangulate import triangulate  # noqa: E402
from mocap_calib.core.matching.relative import matcher_for_rig  # noqa: E402
from mocap_calib.core.pipeline import (  # noqa: E402
    PipelineConfig,
    PipelineResult,
    calibrate_offline,
    match_wand,
)
from mocap_calib.core.refine.optimize import refine  # noqa: E402
from mocap_calib.core.samples import WandSamples  # noqa: E402
from mocap_calib.core.session import CalibrationSession, SessionConfig, State  # noqa: E402
from mocap_calib.core.static.calibrate import calibrate_static  # noqa: E402
from mocap_calib.core.static_object import StaticObject  # noqa: E402
from mocap_calib.lab.scenarios import TRAJECTORIES, Scenario, simulate_scenario  # noqa: E402
from mocap_calib.lab.simulate import (  # noqa: E402
    SimConfig,
    SimSession,
    SimTake,
    dlt_rig,
    truth_static_samples,
)

PRESETS = ('paper4', 'ring8', 'room16')
NOISES = (0.1, 0.15, 0.2, 0.25, 0.3)
DROPOUTS = (0.0, 0.02, 0.05)
GHOSTS = (0.0, 0.01, 0.02)
BAD = (
    ('bump2mm', 'bump_mm', 2.0),
    ('bump0.1deg', 'bump_deg', 0.1),
    ('wand+0.5%', 'wand_error', 0.005),
    ('wand-0.5%', 'wand_error', -0.005),
    ('wand+1%', 'wand_error', 0.01),
    ('frame+1%', 'frame_scale', 0.01),
    ('frame-1%', 'frame_scale', -0.01),
    ('swap5%', 'swap_share', 0.05),
    ('starve20', 'starve', 20.0),
    ('frame-moved10mm', 'frame_moved_mm', 10.0),
)


@dataclass(frozen=True, slots=True)
class Case:
    name: str
    good: bool
    scenario: Scenario
    seed: int


def cases(quick: bool) -> list[Case]:
    """33 good and 30 bad sessions (fewer frames with ``quick``)."""
    wand_frames = 400 if quick else 1000
    val_frames = 300 if quick else 600
    out = []
    for i in range(33):
        preset = PRESETS[i % 3]
        traj = TRAJECTORIES[(i // 3) % len(TRAJECTORIES)]
        sim = SimConfig(
            preset=preset,
            noise_px=NOISES[(i // 2) % len(NOISES)],
            dropout=DROPOUTS[(i // 4) % 3],
            ghost_rate=GHOSTS[(i // 5) % 3],
            wand_frames=wand_frames,
            wand_stride=8 if i % 2 else 1,
            validation_frames=val_frames,
        )
        name = (
            f'good-{i:02d}-{preset}-{traj}-{sim.noise_px:g}px-d{sim.dropout:g}-'
            f'g{sim.ghost_rate:g}-s{sim.wand_stride}'
        )
        out.append(Case(name, True, Scenario(sim=sim, trajectory=traj), 5000 + i))
    for j, (label, fault, amount) in enumerate(BAD):
        for p, preset in enumerate(PRESETS):
            k = 3 * j + p
            traj = TRAJECTORIES[k % len(TRAJECTORIES)]
            sim = SimConfig(
                preset=preset,
                noise_px=NOISES[k % len(NOISES)],
                dropout=0.03,
                ghost_rate=0.01,
                wand_frames=wand_frames,
                validation_frames=val_frames,
            )
            sc = Scenario(sim=sim, trajectory=traj, fault=fault, amount=amount, camera=k)
            out.append(Case(f'bad-{label}-{preset}-{traj}', False, sc, 7000 + k))
    return out


def truth_wand(take: SimTake, n_cams: int) -> WandSamples:
    """Samples of the wand's two markers labelled by the truth (the frame's rest left out)."""
    obs = take.observations
    n = take.points_w_mm.shape[0]
    uv = np.zeros((n, 2, n_cams, 2))
    mask = np.zeros((n, 2, n_cams), dtype=bool)
    ok = (take.truth_marker >= 0) & (take.truth_marker < 2)
    uv[obs.frame[ok], take.truth_marker[ok], obs.cam_idx[ok]] = obs.uv_px[ok]
    mask[obs.frame[ok], take.truth_marker[ok], obs.cam_idx[ok]] = True
    return WandSamples(obs.camera_names, np.arange(n), uv, mask)


def validation_error(rig: Rig, session: SimSession) -> list[float]:
    """Mean |wand-length error| of each validation take (truth-matched) with ``rig``, mm."""
    out = []
    for take in session.validation:
        w = truth_wand(take, len(rig))
        w = w.take(w.valid)
        X, ok = triangulate(
            rig.cameras, w.uv_px.reshape(-1, len(rig), 2), w.mask.reshape(-1, len(rig))
        )
        X = X.reshape(-1, 2, 3)
        good = ok.reshape(-1, 2).all(axis=1)
        length = take.wand_length_mm or 0.0
        e = np.abs(np.linalg.norm(X[good, 1] - X[good, 0], axis=1) - length)
        out.append(float(e.mean()))
    return out


def ratio(rig: Rig, session: SimSession, floor: list[float]) -> float:
    return max(a / b for a, b in zip(validation_error(rig, session), floor, strict=True))


def verdict(result: PipelineResult | None, error: str, *, validation: bool) -> tuple[bool, str]:
    """(published, the gates that refused it or the error)."""
    if result is None:
        return False, f'error: {error}'
    if result.gates is None:
        return True, ''
    failures = [r for r in result.gates.failures if validation or not r.take]
    return (not failures, '; '.join(r.describe() for r in failures))


def failed_gates(result: PipelineResult | None) -> frozenset[tuple[str, str]]:
    """The (gate, camera) pairs that refused ``result``, the validation takes' left out."""
    if result is None or result.gates is None:
        return frozenset()
    return frozenset((r.name, r.camera or '') for r in result.gates.failures if not r.take)


def run_offline(
    session: SimSession, config: PipelineConfig, obj: StaticObject | None = None
) -> tuple[PipelineResult | None, str]:
    """``calibrate_offline`` of the session with its validation takes (``obj``: the static
    frame as the user defines it, default the session's own): the result, or None and the
    error that refused it."""
    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
    val = {t.name: (t.observations, float(t.wand_length_mm or 0.0)) for t in session.validation}
    try:
        res = calibrate_offline(
            session.static.observations,
            session.wand.observations,
            session.config.static_object if obj is None else obj,
            sizes,
            config,
            validation=val,
        )
    except MocapCalibError as err:
        return None, str(err)
    return res, ''


def run_live(
    session: SimSession, config: PipelineConfig
) -> tuple[bool, str, frozenset[tuple[str, str]]]:
    """The calibrator's session fed as the nodes feed it: the static frame's blobs, then
    per wand frame every camera's blobs and the matcher's matched frame (the streaming
    matcher runs the same pipeline as ``match_take``, test_matching proves it)."""
    names = session.rig.names
    sizes = tuple((c.width_px, c.height_px) for c in session.rig.cameras)
    st = session.static.observations
    obs = session.wand.observations
    live = None
    try:
        rig0 = calibrate_static(st, session.config.static_object, sizes, config=config.static).rig
        # the matcher node's matcher on the static rig it receives (its 3D gates in the
        # rig's scale, no length gate: the node's defaults)
        node_matcher = matcher_for_rig(
            rig0, config.matcher, gates=config.match_gates, rate_hz=config.rate_hz
        )
        matched = match_wand(rig0, obs, node_matcher, take='wand')
        # the matcher node sends every frame: those without a valid wand too
        lost = np.setdiff1d(np.unique(obs.frame), matched.frame[matched.valid])
        matched = matched.take(matched.valid)
        cfg = SessionConfig(
            static_frames=int(np.unique(st.frame).size),
            wand_frames_target=max(20, len(matched)),
            pipeline=config,
        )
        live = CalibrationSession(names, sizes, session.config.static_object, cfg)
        live.start('full')
        for f in np.unique(st.frame):
            for c in range(len(names)):
                rows = (st.frame == f) & (st.cam_idx == c)
                live.add_static(c, int(f), st.uv_px[rows])
        live.finish_static()
        order = np.argsort(obs.frame, kind='stable')
        fo, co, uo = obs.frame[order], obs.cam_idx[order], obs.uv_px[order]
        index = {int(f): i for i, f in enumerate(matched.frame.tolist())}
        for f in sorted({*index, *lost.tolist()}):
            lo, hi = int(np.searchsorted(fo, f)), int(np.searchsorted(fo, f, 'right'))
            for c in range(len(names)):
                live.add_wand_blobs(c, f, uo[lo:hi][co[lo:hi] == c])
            if f in index:
                i = index[f]
                live.add_wand(f, matched.uv_px[i], matched.mask[i], None)
            else:
                live.add_unmatched(f)
        _, gates = live.optimise()
    except MocapCalibError as err:
        return False, f'error: {err}', frozenset()
    failures = [r for r in gates.failures if not r.take]
    named = frozenset((r.name, r.camera or '') for r in failures)
    return live.state == State.VALIDATED, '; '.join(r.describe() for r in failures), named


_REFERENCE_SOURCES = (
    'mocap_calib/core/refine',
    'mocap_calib/core/geometry',
    'mocap_calib/core/samples.py',
    'mocap_calib/lab',
    'bench/bench_gates.py',
)


def reference_key(case: Case) -> str:
    """The reference BA cache's key: the case, its frame counts, the seed and a hash of
    every source the reference ratio depends on."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for part in _REFERENCE_SOURCES:
        p = root / part
        for f in sorted(p.rglob('*.py')) if p.is_dir() else [p]:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    sim = case.scenario.sim
    frames = f'{sim.wand_frames}:{sim.validation_frames}'
    return f'{case.name}:{case.seed}:{frames}:{h.hexdigest()[:16]}'


def reference_ratio(session: SimSession, floor: list[float]) -> float:
    """The validation ratio of ``lm`` from the DLT rig on the truth-matched samples."""
    ss = truth_static_samples(session)
    ws = truth_wand(session.wand, len(session.rig))
    ref = refine(
        dlt_rig(session, ss),
        ss,
        ws.take(ws.valid),
        session.config.static_object,
        float(session.wand.wand_length_mm or 0.0),
        method='lm',
    )
    return ratio(ref.rig, session, floor)


def load_cache(path: Path) -> dict[str, float]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return {str(k): float(v) for k, v in data.items()} if isinstance(data, dict) else {}


def save_cache(path: Path, cache: dict[str, float]) -> None:
    """Atomic: a second bench writing at the same time leaves one whole file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'{path.name}.{os.getpid()}.tmp')
    tmp.write_text(json.dumps(cache, indent=1, sort_keys=True))
    os.replace(tmp, path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='400 wand frames, 300 validation')
    ap.add_argument(
        '--cases', default='*', help='comma-separated name patterns (fnmatch), e.g. "good-0*"'
    )
    ap.add_argument('--list', action='store_true', help='list the cases and exit')
    ap.add_argument('--live', action='store_true', help='also the live session (same verdict?)')
    ap.add_argument('--no-live', action='store_true', help='offline only (the default)')
    ap.add_argument('--no-reference', action='store_true', help='skip the reference BA')
    ap.add_argument(
        '--cache',
        type=Path,
        default=Path.home() / '.cache' / 'mocap_calib' / 'bench_gates',
        help="the reference BA's cache folder",
    )
    ap.add_argument('--json', type=Path, default=None)
    args = ap.parse_args()
    live = args.live and not args.no_live
    cache_file = args.cache / 'reference.json'
    ref_cache = load_cache(cache_file)
    pats = [p.strip() for p in args.cases.split(',') if p.strip()]
    todo = [c for c in cases(args.quick) if any(fnmatch.fnmatch(c.name, p) for p in pats)]
    if args.list:
        for c in todo:
            print(c.name)
        return 0
    config = PipelineConfig()
    rows = []
    t_all = time.perf_counter()
    for case in todo:
        t0 = time.perf_counter()
        session = simulate_scenario(case.scenario, np.random.default_rng(case.seed))
        res, err = run_offline(session, config)
        published, why = verdict(res, err, validation=True)
        row: dict[str, object] = {'case': case.name, 'good': case.good, 'published': published}
        row['gates'] = why
        floor = validation_error(session.rig, session)
        if res is not None:
            row['ratio'] = ratio(res.rig, session, floor)
        if live:
            off_wand, off_why = verdict(res, err, validation=False)
            live_pub, live_why, live_named = run_live(session, config)
            row['live_published'] = live_pub
            row['live_gates'] = live_why
            # the same verdict and the same failing gates on the same cameras
            row['live_agrees'] = live_pub == off_wand and live_named == failed_gates(res)
        if case.good and not args.no_reference:
            key = reference_key(case)
            if key not in ref_cache:
                ref_cache[key] = reference_ratio(session, floor)
                save_cache(cache_file, ref_cache)
            row['reference_ratio'] = ref_cache[key]
        row['time_s'] = time.perf_counter() - t0
        rows.append(row)
        mark = 'published' if published else 'refused  '
        ok = published == case.good
        line = f'{"ok " if ok else "BAD"} {case.name:48s} {mark}'
        if published and 'ratio' in row:
            line += f' ratio {row["ratio"]:.3f}'
            if 'reference_ratio' in row:
                target = max(1.05, float(row['reference_ratio']))  # type: ignore[arg-type]
                flag = '' if float(row['ratio']) <= target else ' OVER'  # type: ignore[arg-type]
                line += f' (reference {row["reference_ratio"]:.3f}){flag}'
        if live:
            line += ' live ' + ('same' if row['live_agrees'] else f'DIFFERS ({row["live_gates"]})')
        line += f'  [{row["time_s"]:.0f} s]'
        if why:
            line += f'\n      {why}'
        print(line, flush=True)
    good = [r for r in rows if r['good']]
    bad = [r for r in rows if not r['good']]
    gp = sum(1 for r in good if r['published'])
    br = sum(1 for r in bad if not r['published'])
    print(f'\ngood sessions published: {gp}/{len(good)}; bad sessions refused: {br}/{len(bad)}')
    within = [
        r
        for r in good
        if r['published']
        and 'reference_ratio' in r
        and float(r['ratio']) <= max(1.05, float(r['reference_ratio']))  # type: ignore[arg-type]
    ]
    if good and not args.no_reference:
        print(
            f'good published within max(1.05, reference) of the floor: {len(within)}/{len(good)}'
        )
    if live:
        agree = sum(1 for r in rows if r['live_agrees'])
        print(f'live verdict equals offline (without validation gates): {agree}/{len(rows)}')
    print(f'total {time.perf_counter() - t_all:.0f} s')
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
