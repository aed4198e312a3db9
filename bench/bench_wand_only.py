#!/usr/bin/env python3
"""Benchmark of the wand-only calibration (no static object, no prior) against references.

Usage::

    python bench/bench_wand_only.py [--presets paper4,ring8,room16,telephoto4] [--seed S]
                                    [--wand-frames N] [--wand-stride K] [--json OUT]
                                    [--ghost-rate G] [--reflections R] [--control]

Per simulated rig (0.15 px noise, 3 % dropout, 1 % ghosts per camera-frame, realistic
distortion; the wand take ``--wand-frames`` frames kept one in ``--wand-stride``) the
unlabelled wand take alone goes through :func:`mocap_calib.core.wand.calibrate.calibrate_wand_only`
(focal scan, pairwise geometry, resection, AIRLS, re-match, AIRLS). Printed, each against
its reference measured in the same run:

- the validation takes (390 / 500 mm wands, or 1.6 / 2 x the wand on ``telephoto4``),
  labelled by the simulator's truth and triangulated with the wand-only rig after a
  similarity alignment to the truth (Umeyama: the calibration wand's midpoints as the rig
  triangulates them onto the true ones), and at the rig's own scale (the wand length's):
  mean |length error| against the floor (the same takes triangulated with the TRUE rig),
  target <= 1.05x;
- easyWand's wand score (100 SD / mean of the re-triangulated calibration wand lengths)
  of the wand-only rig against a reference: the same refinement on the same matched wand
  frames started from the TRUE rig (target <= 1.05x on ``telephoto4``);
- the focal length found by the scan and after refinement against the truth.

``--ghost-rate 0.02 --reflections 1 --control``: 2 % ghosts and a static reflection per
camera; the start leaves static blobs out first (``WandOnlyConfig.static_share``), the
control runs without that filter.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.core.errors import MocapCalibError  # noqa: E402
from mocap_calib.core.geometry.camera import Rig  # noqa: E402
from mocap_calib.core.geometry.triangulate import triangulate  # noqa: E402
from mocap_calib.core.metrics import wand_length_errors  # noqa: E402
from mocap_calib.core.refine.optimize import RefineConfig  # noqa: E402
from mocap_calib.core.samples import WandSamples  # noqa: E402
from mocap_calib.core.wand import (  # noqa: E402
    WandOnlyConfig,
    calibrate_wand_only,
    refine_on_wand,
    similarity_to_points,
    transform_rig,
)
from mocap_calib.lab.simulate import (  # noqa: E402
    SimConfig,
    SimSession,
    simulate_session,
    truth_wand_samples,
)


def validation_errors(rig: Rig, session: SimSession) -> dict[str, float]:
    """Mean |wand-length error| per validation take, truth-labelled, triangulated by rig."""
    out = {}
    for take in session.validation:
        w = truth_wand_samples(take)
        w = w.take(w.valid)
        X, ok = triangulate(
            rig.cameras, w.uv_px.reshape(-1, len(rig), 2), w.mask.reshape(-1, len(rig))
        )
        X = X.reshape(-1, 2, 3)
        good = ok.reshape(-1, 2).all(axis=1)
        assert take.wand_length_mm is not None
        e = np.abs(np.linalg.norm(X[good, 1] - X[good, 0], axis=1) - take.wand_length_mm)
        out[f'{take.wand_length_mm:g}'] = float(e.mean())
    return out


def wand_score(rig: Rig, wand: WandSamples, length_mm: float) -> float:
    """easyWand's wand score: 100 SD / mean of the re-triangulated wand lengths."""
    err, _ = wand_length_errors(rig, wand, length_mm)
    lengths = length_mm + err
    return 100.0 * float(np.std(lengths)) / float(np.mean(lengths))


def align(rig: Rig, wand: WandSamples, session: SimSession) -> tuple[Rig, float]:
    """``rig`` moved by the similarity that best fits the wand midpoints it triangulates
    onto the true ones (Umeyama; midpoints do not depend on which end is which)."""
    f_count = len(wand)
    X, ok = triangulate(
        rig.cameras,
        wand.uv_px.reshape(f_count * 2, len(rig), 2),
        wand.mask.reshape(f_count * 2, len(rig)),
    )
    good = ok.reshape(f_count, 2).all(axis=1)
    mid = X.reshape(f_count, 2, 3)[good].mean(axis=1)
    mid_true = session.wand.points_w_mm[wand.frame[good]].mean(axis=1)
    s, R, T = similarity_to_points(mid, mid_true)
    return transform_rig(rig, s, R, T), s


def run(
    preset: str,
    seed: int,
    frames: int,
    stride: int,
    *,
    ghost_rate: float = 0.01,
    reflections: int = 0,
    static_share: float | None = None,
) -> dict[str, object]:
    cfg = SimConfig(
        preset=preset,
        noise_px=0.15,
        dropout=0.03,
        ghost_rate=ghost_rate,
        reflections=reflections,
        static_frames=1,
        wand_frames=frames,
        wand_stride=stride,
        validation_frames=1000,
    )
    session = simulate_session(cfg, np.random.default_rng(seed))
    truth = session.rig
    length = session.wand.wand_length_mm
    assert length is not None
    sizes = [(c.width_px, c.height_px) for c in truth.cameras]
    t0 = time.perf_counter()
    wcfg = WandOnlyConfig() if static_share is None else WandOnlyConfig(static_share=static_share)
    label = f'{preset} ghosts {ghost_rate:g}/camera-frame, {reflections} reflection(s)/camera' + (
        '' if static_share is None else f', static_share {static_share:g}'
    )
    try:
        res = calibrate_wand_only(
            session.wand.observations, sizes, length, np.random.default_rng(seed), config=wcfg
        )
    except MocapCalibError as err:
        print(f'{label}: REFUSED: {err}', flush=True)
        return {'preset': preset, 'label': label, 'refused': str(err)}
    elapsed = time.perf_counter() - t0
    print(label, flush=True)
    aligned, scale = align(res.rig, res.wand, session)
    val = validation_errors(aligned, session)
    val_own = validation_errors(res.rig, session)
    floor = validation_errors(truth, session)
    ref = refine_on_wand(truth, res.wand, length, RefineConfig())
    ws = wand_score(res.rig, res.wand, length)
    ws_ref = wand_score(ref.rig, res.wand, length)
    ws_truth = wand_score(truth, res.wand, length)
    f_true = np.array([c.K[0, 0] for c in truth.cameras])
    f_out = np.array([c.K[0, 0] for c in res.rig.cameras])
    assert res.init is not None
    row: dict[str, object] = {
        'preset': preset,
        'label': label,
        'cameras': len(truth),
        'time_s': elapsed,
        'timings_s': res.timings_s,
        'gates': res.gates.summary(),
        'focal_scan_px': res.init.focal_px,
        'focal_true_px': f_true.tolist(),
        'focal_error_rel_max': float(np.max(np.abs(f_out / f_true - 1.0))),
        'alignment_scale': scale,
        'validation_mm': val,
        'validation_own_scale_mm': val_own,
        'floor_mm': floor,
        'ratio_to_floor': {k: val[k] / floor[k] for k in val},
        'wand_score': ws,
        'wand_score_reference': ws_ref,
        'wand_score_truth': ws_truth,
        'wand_score_ratio': ws / ws_ref,
        'wand_frames_used': len(res.wand),
    }
    r = row['ratio_to_floor']
    assert isinstance(r, dict)
    vals = '  '.join(f'{k} mm: {val[k]:.4f} vs floor {floor[k]:.4f} ({r[k]:.3f}x)' for k in val)
    print(
        f'{preset:10s} {len(truth):2d} cams  {elapsed:6.1f} s  scan f {res.init.focal_px:8.0f} '
        f'(true {f_true.mean():8.0f}), refined |f/f_true - 1| <= '
        f'{row["focal_error_rel_max"]:.4f}',
        flush=True,
    )
    print(f'{"":10s} validation after similarity to truth (s = {scale:.6f}): {vals}', flush=True)
    own = '  '.join(f'{k} mm: {val_own[k]:.4f} ({val_own[k] / floor[k]:.3f}x)' for k in val)
    print(f"{'':10s} validation at the wand's own scale (no alignment): {own}", flush=True)
    print(
        f'{"":10s} wand score {ws:.4f} vs reference BA from the true rig {ws_ref:.4f} '
        f'({ws / ws_ref:.3f}x; true rig {ws_truth:.4f}) on {len(res.wand)} frames; '
        f'{res.gates.summary()}',
        flush=True,
    )
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--presets', default='paper4,ring8,room16,telephoto4')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--wand-frames', type=int, default=1000)
    ap.add_argument('--wand-stride', type=int, default=8)
    ap.add_argument('--ghost-rate', type=float, default=0.01, help='ghosts per camera-frame')
    ap.add_argument('--reflections', type=int, default=0, help='static reflections per camera')
    ap.add_argument(
        '--control',
        action='store_true',
        help='also run without the static-blob filter (static_share 0), the former start',
    )
    ap.add_argument('--json', type=Path)
    args = ap.parse_args()
    rows = []
    for p in args.presets.split(','):
        shares = (None, 0.0) if args.control else (None,)
        for share in shares:
            rows.append(
                run(
                    p,
                    args.seed,
                    args.wand_frames,
                    args.wand_stride,
                    ghost_rate=args.ghost_rate,
                    reflections=args.reflections,
                    static_share=share,
                )  # fmt: skip
            )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
