#!/usr/bin/env python3
"""Confusion matrix of the quality gates: every good calibration published, every bad refused.

Usage::

    python bench/bench_gates.py [--quick] [--cases PATTERN[,PATTERN...]] [--list]
                                [--live] [--no-reference] [--no-prior-reference]
                                [--no-whole-image] [--cache DIR] [--json out.json]
                                [--frame-tolerance-mm T]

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

Two more figures per good case, beside the target (they do not change it):
- **a second reference**, ``lm`` as the reference runs it plus the rows of our refinement's
  distortion prior (``RefineConfig.distortion_prior_sd``, k2 sd 0.1 by default: a row
  ``(k2 - k2_start) / sd`` per camera in ``lm``'s unit-weighted cost, with the same
  ``CameraBounds``): its validation ratio (``ref+prior``);
- **the whole image** (``--no-whole-image`` leaves it out): the validation takes are waved
  where the calibration wand was and never reach the image edges, so per camera the true
  points at the wand's median depth over the whole image (a 33 x 25 grid of pixels,
  back-projected through the true camera) are projected through the calibrated camera:
  the RMS px of the worst camera and of the median camera, for our published rig, the
  reference's and the prior reference's. The true rig scores 0.

Live is off by default: ``test/core/test_offline_live_verdict.py`` checks the same
verdict offline and live (a good session, a bumped camera, a moved frame), and the live
session doubles a case's time. The reference BA's figures are cached (``--cache``, default
``~/.cache/mocap_calib/bench_gates``: ``reference.json`` the ratio, ``reference_more.json``
the prior reference and the whole-image figures), keyed by the case, its frame counts and a
hash of the sources they depend on (the refinement, the simulator, the triangulation): a
second run of a case costs only the pipeline.
"""

from __future__ import annotations

import argparse
import fnmatch
import functools
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, replace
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
from mocap_calib.core.refine import optimize  # noqa: E402
from mocap_calib.core.refine.config import CameraBounds, RefineConfig  # noqa: E402
from mocap_calib.core.refine.optimize import (  # noqa: E402
    condition_initial_rig,
    distortion_prior,
    refine,
)
from mocap_calib.core.refine.parameters import (  # noqa: E402
    CostTerms,
    full_camera_params,
    rig_from_params,
)
from mocap_calib.core.refine.problem import build_problem  # noqa: E402
from mocap_calib.core.samples import StaticSamples, WandSamples  # noqa: E402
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
    every source the reference figures depend on (:func:`sources_hash`)."""
    sim = case.scenario.sim
    frames = f'{sim.wand_frames}:{sim.validation_frames}'
    return f'{case.name}:{case.seed}:{frames}:{sources_hash()}'


@functools.cache
def sources_hash() -> str:
    """The hash of the reference's sources as this process read them: taken once, so a
    source edited while a bench runs does not file the old code's figures under the new
    code's key."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for part in _REFERENCE_SOURCES:
        p = root / part
        for f in sorted(p.rglob('*.py')) if p.is_dir() else [p]:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def reference_samples(session: SimSession) -> tuple[Rig, StaticSamples, WandSamples]:
    """The reference's start and data: the static stage's DLT rig on the truth-labelled
    static samples, and the truth-matched wand samples (no matching error)."""
    ss = truth_static_samples(session)
    ws = truth_wand(session.wand, len(session.rig))
    return dlt_rig(session, ss), ss, ws.take(ws.valid)


def reference_rig(session: SimSession) -> Rig:
    """``lm`` from the DLT rig on the truth-matched samples: the reference BA."""
    rig0, ss, ws = reference_samples(session)
    obj = session.config.static_object
    length = float(session.wand.wand_length_mm or 0.0)
    return refine(rig0, ss, ws, obj, length, method='lm').rig


def prior_reference_rig(
    initial: Rig,
    static: StaticSamples,
    wand: WandSamples,
    obj: StaticObject,
    wand_length_mm: float,
    config: RefineConfig | None = None,
) -> Rig:
    """``refine(method='lm')`` with the rows of ``config.distortion_prior_sd`` added: the
    same conditioned start, comprehensive cost (eq. 16) with unit weights, ``CameraBounds``
    box and LM as the reference, plus per camera the prior row ``(k - k_start) / sd`` of
    each named coefficient that AIRLS's maximum-likelihood step has (centred, as there, on
    the conditioned start). With ``distortion_prior_sd=()`` it is ``lm`` itself (the
    test proves it). ``refine`` has no such method, so this drives its LM solver."""
    cfg = config if config is not None else RefineConfig()
    start = condition_initial_rig(initial, static, obj, zero_skew='skew' in cfg.camera_model.fixed)
    problem, x0 = build_problem(
        start,
        static,
        wand,
        obj,
        wand_length_mm,
        terms=CostTerms.COMPREHENSIVE,
        camera_model=cfg.camera_model,
        min_wand_frames=cfg.min_wand_frames,
    )
    prior = distortion_prior(problem, cfg)
    out = optimize._run_lm(  # the solver of refine's 'lm', with the prior rows
        problem, x0, cfg, ridge=0.0, prior=(prior, x0) if np.any(prior) else None
    )
    return rig_from_params(full_camera_params(out.x, problem), initial)


WHOLE_IMAGE_GRID = (33, 25)
"""Pixels per image row and column of the whole-image check."""
_ROUND_TRIP_PX = 1e-3
"""A grid pixel the true camera projects back further than this from itself is unscored."""


@dataclass(frozen=True, slots=True)
class WholeImage:
    """Per camera, how a calibrated camera extrapolates over its whole image: the RMS px
    between the grid's pixels and where the calibrated camera projects the true points
    behind them (at the wand's median depth in that camera), over the whole image and
    within half the image's half-diagonal of its centre; ``kept``: the share of the grid
    scored, the pixels the true lens maps a ray to (a strong barrel lens folds back
    before its image corners: no ray reaches them, :func:`whole_image`)."""

    cameras: tuple[str, ...]
    rms_px: tuple[float, ...]
    inner_rms_px: tuple[float, ...]
    kept: tuple[float, ...]

    @property
    def worst(self) -> int:
        return int(np.argmax(self.rms_px))

    @property
    def worst_px(self) -> float:
        return self.rms_px[self.worst]

    @property
    def median_px(self) -> float:
        return float(np.median(self.rms_px))

    def figures(self, prefix: str) -> dict[str, float | str]:
        """The worst and median camera's RMS, the worst camera's name and the smallest
        share of a camera's grid scored, for a row."""
        return {
            f'{prefix}whole_image_px': self.worst_px,
            f'{prefix}whole_image_median_px': self.median_px,
            f'{prefix}whole_image_camera': self.cameras[self.worst],
            f'{prefix}whole_image_kept': min(self.kept),
        }


def whole_image(
    rig: Rig, truth: Rig, points_w_mm: np.ndarray, grid: tuple[int, int] = WHOLE_IMAGE_GRID
) -> WholeImage:
    """Score ``rig`` against the ``truth`` over each whole image: a ``grid`` (columns, rows)
    of pixels from corner to corner of each true camera's image, back-projected through
    the true camera (eq. 4-5 inverted) to the median depth of ``points_w_mm`` (N, 3) (the
    calibration wand's markers) and projected through ``rig``'s camera of the same index
    (eq. 1, 4-5). The truth itself scores 0: a pixel the true camera does not project
    back onto itself within ``_ROUND_TRIP_PX`` (no ray of the true lens reaches it: its
    distortion polynomial folds back before that radius, and the iterative undistortion
    returns a point elsewhere) is left out and counted in ``kept``."""
    if len(rig) != len(truth):
        raise ValueError(f'whole_image: {len(rig)} cameras against {len(truth)} true ones')
    full: list[float] = []
    inner: list[float] = []
    kept: list[float] = []
    for true, cam in zip(truth.cameras, rig.cameras, strict=True):
        depth = float(np.median(true.depth_mm(points_w_mm)))
        u, v = np.meshgrid(
            np.linspace(0.0, true.width_px - 1.0, grid[0]),
            np.linspace(0.0, true.height_px - 1.0, grid[1]),
        )
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        xy = true.undistort_to_normalized(uv)
        x_cam = np.concatenate([xy * depth, np.full((len(xy), 1), depth)], axis=1)
        x_w = (x_cam - np.asarray(true.t_cw_mm)) @ np.asarray(true.R_cw)
        ok = np.linalg.norm(true.project(x_w) - uv, axis=1) < _ROUND_TRIP_PX
        err = np.linalg.norm(cam.project(x_w[ok]) - uv[ok], axis=1)
        centre = np.array([true.width_px, true.height_px]) / 2.0
        radius = np.linalg.norm(uv[ok] - centre, axis=1) / float(np.linalg.norm(centre))
        full.append(float(np.sqrt(np.mean(err**2))))
        inner.append(float(np.sqrt(np.mean(err[radius < 0.5] ** 2))))
        kept.append(float(np.mean(ok)))
    return WholeImage(truth.names, tuple(full), tuple(inner), tuple(kept))


def session_whole_image(rig: Rig, session: SimSession) -> WholeImage:
    """:func:`whole_image` of ``rig`` at the depth of the session's calibration wand."""
    return whole_image(rig, session.rig, session.wand.points_w_mm.reshape(-1, 3))


def on_bound(rig: Rig, bounds: CameraBounds | None = None) -> list[str]:
    """The radial / tangential coefficients within 1e-6 of their box bound, e.g.
    ``'cam5 k2 -1.000'``."""
    b = bounds if bounds is not None else CameraBounds()
    out = []
    for cam in rig.cameras:
        for name, value, limit in zip(
            ('k1', 'k2', 'p1', 'p2'),
            np.asarray(cam.dist)[:4],
            (b.radial, b.radial, b.tangential, b.tangential),
            strict=True,
        ):
            if abs(value) >= limit - 1e-6:
                out.append(f'{cam.name} {name} {value:+.3f}')
    return out


def reference_ratio(session: SimSession, floor: list[float]) -> float:
    """The validation ratio of ``lm`` from the DLT rig on the truth-matched samples."""
    return ratio(reference_rig(session), session, floor)


def reference_figures(session: SimSession, floor: list[float]) -> dict[str, float | str]:
    """The reference's ratio, the prior reference's (:func:`prior_reference_rig` with the
    default ``RefineConfig``'s prior), both over the whole image and the coefficients each
    leaves on a bound (``prior_`` in front of the prior reference's names)."""
    rig0, ss, ws = reference_samples(session)
    obj = session.config.static_object
    length = float(session.wand.wand_length_mm or 0.0)
    out: dict[str, float | str] = {}
    ref = refine(rig0, ss, ws, obj, length, method='lm').rig
    with_prior = prior_reference_rig(rig0, ss, ws, obj, length)
    for prefix, rig in (('reference_', ref), ('prior_', with_prior)):
        out[f'{prefix}ratio'] = ratio(rig, session, floor)
        out.update(session_whole_image(rig, session).figures(prefix))
        out[f'{prefix}on_bound'] = ', '.join(on_bound(rig))
    return out


def load_cache(path: Path) -> dict[str, float]:
    """The reference ratios of ``reference.json``: {} when missing or unreadable."""
    data = _load_json(path)
    out = {}
    for k, v in data.items():
        if isinstance(v, int | float):
            out[str(k)] = float(v)
    return out


def load_figures(path: Path) -> dict[str, dict[str, float | str]]:
    """The reference figures of ``reference_more.json`` (:func:`reference_figures` per
    key): {} when missing or unreadable, an entry of another shape left out."""
    out = {}
    for k, v in _load_json(path).items():
        if isinstance(v, dict) and all(isinstance(x, int | float | str) for x in v.values()):
            out[str(k)] = {str(a): b for a, b in v.items()}
    return out


def _load_json(path: Path) -> dict[str, object]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def save_cache(path: Path, cache: dict[str, float] | dict[str, dict[str, float | str]]) -> None:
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
        '--no-prior-reference',
        action='store_true',
        help="skip the second reference (lm with our refinement's k2 prior, column ref+prior)",
    )
    ap.add_argument(
        '--no-whole-image',
        action='store_true',
        help='skip the whole-image check (worst camera RMS px, true points at the wand depth '
        'over a 33 x 25 grid of each image, for our rig and the references)',
    )
    ap.add_argument(
        '--cache',
        type=Path,
        default=Path.home() / '.cache' / 'mocap_calib' / 'bench_gates',
        help="the reference BA's cache folder (reference.json, reference_more.json)",
    )
    ap.add_argument('--json', type=Path, default=None)
    ap.add_argument(
        '--frame-tolerance-mm',
        type=float,
        default=None,
        help="the refinement's RefineConfig.frame_tolerance_mm (default: the config's)",
    )
    args = ap.parse_args()
    sources_hash()  # the cache's key for the code this process runs
    live = args.live and not args.no_live
    cache_file = args.cache / 'reference.json'
    ref_cache = load_cache(cache_file)
    more_file = args.cache / 'reference_more.json'
    more_cache = load_figures(more_file)
    prior_ref = not args.no_prior_reference
    whole = not args.no_whole_image
    pats = [p.strip() for p in args.cases.split(',') if p.strip()]
    todo = [c for c in cases(args.quick) if any(fnmatch.fnmatch(c.name, p) for p in pats)]
    if args.list:
        for c in todo:
            print(c.name)
        return 0
    config = PipelineConfig()
    if args.frame_tolerance_mm is not None:
        config = replace(
            config, refine=replace(config.refine, frame_tolerance_mm=args.frame_tolerance_mm)
        )
    print(f'load average {os.getloadavg()}', flush=True)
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
            if whole and case.good:
                row.update(session_whole_image(res.rig, session).figures(''))
        if live:
            off_wand, off_why = verdict(res, err, validation=False)
            live_pub, live_why, live_named = run_live(session, config)
            row['live_published'] = live_pub
            row['live_gates'] = live_why
            # the same verdict and the same failing gates on the same cameras
            row['live_agrees'] = live_pub == off_wand and live_named == failed_gates(res)
        if case.good and not args.no_reference:
            key = reference_key(case)
            if (prior_ref or whole) and key not in more_cache:
                more_cache[key] = reference_figures(session, floor)
                save_cache(more_file, more_cache)
                ref_cache[key] = float(more_cache[key]['reference_ratio'])
                save_cache(cache_file, ref_cache)
            elif key not in ref_cache:
                ref_cache[key] = reference_ratio(session, floor)
                save_cache(cache_file, ref_cache)
            row['reference_ratio'] = ref_cache[key]
            if prior_ref or whole:
                row.update(_chosen(more_cache[key], prior=prior_ref, whole=whole))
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
            if 'prior_ratio' in row:
                line += f' ref+prior {row["prior_ratio"]:.3f}'
        if live:
            line += ' live ' + ('same' if row['live_agrees'] else f'DIFFERS ({row["live_gates"]})')
        line += f'  [{row["time_s"]:.0f} s]'
        if 'whole_image_px' in row or 'reference_whole_image_px' in row:
            line += '\n      whole image, RMS px of the worst camera: ' + _whole_line(row)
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
    scored = [r for r in good if r['published'] and 'prior_ratio' in r]
    if scored:
        beat = sum(1 for r in scored if float(r['ratio']) <= float(r['prior_ratio']))  # type: ignore[arg-type]
        print(f'good published at or below ref+prior (lm with our k2 prior): {beat}/{len(scored)}')
    for label, key in (('reference', 'reference_'), ('ref+prior', 'prior_')):
        both = [r for r in good if 'whole_image_px' in r and f'{key}whole_image_px' in r]
        if both:
            better = sum(
                1
                for r in both
                if float(r['whole_image_px']) < float(r[f'{key}whole_image_px'])  # type: ignore[arg-type]
            )
            print(f'whole image: ours below {label} (worst camera RMS px): {better}/{len(both)}')
    if live:
        agree = sum(1 for r in rows if r['live_agrees'])
        print(f'live verdict equals offline (without validation gates): {agree}/{len(rows)}')
    print(f'total {time.perf_counter() - t_all:.0f} s')
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


def _chosen(
    figures: dict[str, float | str], *, prior: bool, whole: bool
) -> dict[str, float | str]:
    """The cached reference figures the options ask for (the plain ratio is the row's
    ``reference_ratio`` already)."""
    out = {}
    for k, v in figures.items():
        if k == 'reference_ratio':
            continue
        is_whole = 'whole_image' in k
        if (is_whole and not whole) or (k.startswith('prior_') and not prior):
            continue
        out[k] = v
    return out


def _whole_line(row: dict[str, object]) -> str:
    """``ours 19.48 (cam3, median camera 5.49), reference 134.80 (cam5, median camera
    25.87), ...`` and the coefficients each reference leaves on a bound."""
    parts = []
    for label, key in (('ours', ''), ('reference', 'reference_'), ('ref+prior', 'prior_')):
        if f'{key}whole_image_px' in row:
            px = float(row[f'{key}whole_image_px'])  # type: ignore[arg-type]
            med = float(row[f'{key}whole_image_median_px'])  # type: ignore[arg-type]
            cam = row[f'{key}whole_image_camera']
            parts.append(f'{label} {px:.2f} ({cam}, median camera {med:.2f})')
    bound = [f'{label} {row[k]}' for label, k in (('reference', 'reference_on_bound'),
             ('ref+prior', 'prior_on_bound')) if row.get(k)]  # fmt: skip
    text = ', '.join(parts)
    kept = float(row.get('whole_image_kept', row.get('reference_whole_image_kept', 1.0)))  # type: ignore[arg-type]
    if kept < 1.0:
        text += f'; scored: >= {100 * kept:.1f} % of each grid (the true lens reaches no further)'
    if bound:
        text += '; on a bound: ' + '; '.join(bound)
    return text


if __name__ == '__main__':
    raise SystemExit(main())
