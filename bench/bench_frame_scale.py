#!/usr/bin/env python3
"""What the frame-scale gate measures, against the frame's own noise and a frame's tolerance.

Usage::

    python bench/bench_frame_scale.py [--cases PATTERN[,PATTERN...]] [--full]
                                      [--tolerance-mm SD[,SD...]] [--frame-scale E[,E...]]
                                      [--refine-tolerance-mm T[,T...]]

``max_frame_scale_error`` (:mod:`mocap_calib.core.gates`) is |s - 1|, s the static
frame's size as the refined rig triangulates the static samples over its definition
(:func:`mocap_calib.core.metrics.static_frame_scale`). Per case of
``bench/bench_gates.py`` (``--quick`` frame counts unless ``--full``) it prints:

- ``true``: s - 1 of the simulator's true rig on the pipeline's static samples (the
  baseline: how far the samples' noise alone puts the frame's size) and ``noise sd``,
  the SD of that figure over 200 draws of the samples' noise (each mean centroid moved by
  its per-frame scatter / sqrt(2 frames));
- ``gate``: s - 1 of the refined rig on the same samples, the gate's value, and its
  ratio to the limit;
- ``wand``: the mean wand-length error of the refined rig over the length it was told.

With ``--tolerance-mm`` the pipeline is told a frame whose markers are off the physical
ones by that SD per coordinate (a frame's manufacturing tolerance; two draws each) and
with ``--frame-scale`` one scaled by 1 + E (markers only, the wand right): the gate's
value, the verdict and the validation ratio to the floor (as bench_gates').

``--refine-tolerance-mm`` (default ``0``): the tolerance the refinement is told the frame
was built to (``RefineConfig.frame_tolerance_mm``); with several, every run of a case is
repeated for each, one after the other (A/B in the same run of the machine).
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_gates as bg  # noqa: E402

from mocap_calib.core.gates import GateConfig  # noqa: E402
from mocap_calib.core.metrics import static_frame_scale, wand_length_errors  # noqa: E402
from mocap_calib.core.pipeline import PipelineConfig  # noqa: E402
from mocap_calib.core.static_object import StaticObject  # noqa: E402
from mocap_calib.lab.scenarios import simulate_scenario  # noqa: E402
from mocap_calib.lab.simulate import SimSession  # noqa: E402

LIMIT = GateConfig().max_frame_scale_error


def run(session: SimSession, obj: StaticObject, tol_mm: float) -> tuple[object, str]:
    cfg = PipelineConfig()
    cfg = replace(cfg, refine=replace(cfg.refine, frame_tolerance_mm=tol_mm))
    return bg.run_offline(session, cfg, obj)


def failed(res: object) -> list[str]:
    gates = res.gates.results if res.gates else ()  # type: ignore[attr-defined]
    return [f'{g.name}{":" + g.camera if g.camera else ""}' for g in gates if not g.passed]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--cases', default='good-0[0-2]-*', help='bench_gates case patterns')
    ap.add_argument('--full', action='store_true', help="bench_gates' full frame counts")
    ap.add_argument('--tolerance-mm', default='', help='frame marker SDs per coordinate, mm')
    ap.add_argument('--frame-scale', default='', help='frame scale errors, e.g. 2e-4')
    ap.add_argument(
        '--refine-tolerance-mm', default='0', help="the refinement's frame_tolerance_mm(s)"
    )
    args = ap.parse_args()
    pats = [p.strip() for p in args.cases.split(',') if p.strip()]
    todo = [c for c in bg.cases(not args.full) if any(fnmatch.fnmatch(c.name, p) for p in pats)]
    tols = [float(v) for v in args.tolerance_mm.split(',') if v.strip()]
    scales = [float(v) for v in args.frame_scale.split(',') if v.strip()]
    refine_tols = [float(v) for v in args.refine_tolerance_mm.split(',') if v.strip()]
    print(f'max_frame_scale_error limit {LIMIT:.1e}; load average {os.getloadavg()}')
    for case, rt in ((c, t) for c in todo for t in refine_tols):
        t0 = time.perf_counter()
        session = simulate_scenario(case.scenario, np.random.default_rng(case.seed))
        obj = session.config.static_object
        res, err = run(session, obj, rt)
        name = f'{case.name} [refine tol {rt:g}]'
        if res is None:
            print(f'{name:56s} error: {err}')
            continue
        ps = res.static.samples  # type: ignore[attr-defined]
        s_true = static_frame_scale(session.rig, ps, obj) - 1.0
        s_gate = static_frame_scale(res.rig, ps, obj) - 1.0  # type: ignore[attr-defined]
        rng = np.random.default_rng(0)
        sd_px = ps.spread_px / np.sqrt(2.0 * np.maximum(ps.n_frames, 1))[:, None]
        draws = [
            static_frame_scale(
                session.rig,
                replace(ps, uv_px=ps.uv_px + rng.normal(0, 1, ps.uv_px.shape) * sd_px[..., None]),
                obj,
            )
            for _ in range(200)
        ]
        length = float(obj.wand_length_mm or 0.0)
        e, _ = wand_length_errors(res.rig, res.wand, length)  # type: ignore[attr-defined]
        floor = bg.validation_error(session.rig, session)
        print(
            f'{name:56s} true {s_true:+.2e} (noise sd {np.std(draws):.1e})  gate '
            f'{s_gate:+.2e} ({abs(s_gate) / LIMIT:.3f} of the limit)  wand '
            f'{float(np.mean(e)) / length:+.2e}  published {res.published}  '  # type: ignore[attr-defined]
            f'ratio {bg.ratio(res.rig, session, floor):.3f}  '  # type: ignore[attr-defined]
            f'{failed(res)}  [{time.perf_counter() - t0:.0f} s]',
            flush=True,
        )
        variants = [('tolerance', t, d) for t in tols for d in range(2)]
        variants += [('scale', s, 0) for s in scales]
        for kind, amount, draw in variants:
            t0 = time.perf_counter()
            m = obj.markers_w_mm
            if kind == 'tolerance':
                told = m + np.random.default_rng(100 + draw).normal(0, amount, m.shape)
            else:
                told = m * (1.0 + amount)
            res, err = run(session, replace(obj, markers_w_mm=told), rt)
            if res is None:
                print(f'    {kind} {amount:g} draw {draw}: error: {err}')
                continue
            gate = next(g for g in res.gates.results if g.name == 'max_frame_scale_error')  # type: ignore[attr-defined]
            print(
                f'    frame {kind} {amount:g} draw {draw}: gate {gate.value:.2e} '
                f'({gate.value / LIMIT:.3f} of the limit)  published {res.published}  '  # type: ignore[attr-defined]
                f'ratio {bg.ratio(res.rig, session, floor):.3f}  {failed(res)}  '  # type: ignore[attr-defined]
                f'[{time.perf_counter() - t0:.0f} s]',
                flush=True,
            )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
