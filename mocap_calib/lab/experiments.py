"""Validation of a calibration and the paper's experiments, reproducible on simulated rigs.

Two things live here, both pure (numbers in, numbers and text out):

1. :func:`~mocap_calib.core.validation.validate_take` and `summarize_validation`: score a
   rig on validation takes with a wand of known length (paper section 2.4, Table 3): match and
   triangulate every frame, wand-length error mean / SD / min / max, reprojection RMS per
   camera, and which frames were rejected and why.
2. :func:`run_experiments`: the paper's experiments (section 3) on simulated sessions
   with named seeds, each beside the figures the paper reports (typed in from its text):

   - Table 1: initial (normalized DLT) / SBA / LM / AIRLS static, dynamic and total error
     on the calibration data (and, as the paper's Table S2, every cost term before and
     after AIRLS);
   - Table 2: every camera's parameters before and after AIRLS, beside the truth;
   - Table 3: normalized DLT, the two related cost functions (``reproj-wand`` for the
     orthogonal-wand-triad method of refs. 10-12, ``3d-wand`` for the 3-axis frame and wand
     method of refs. 2-3) and the proposed method (``airls``), validated with 390 mm and
     500 mm wands over independent trials, with one-way ANOVA and Tukey's HSD per row;
   - Figure 4 / S1: the sensitivity analysis over every combination of the four static
     terms (eq. 10-14), with and without the dynamic term.

Definitions (as :class:`~mocap_calib.core.refine.cost_stats.TermStatistics`): *static error* =
the 3D coordinate errors (eq. 10) and distance errors (eq. 11) of the re-triangulated
frame, pooled, mm (the angle error is in degrees and is reported on its own, Table S2);
*dynamic error* = |wand length error| (eq. 15) of every calibration wand frame, mm;
*total error* = static and dynamic errors pooled. A *trial* is an independent simulated
session (rig drawn from the preset, static capture, calibration wand, validation wands)
from the seed ``seed + i``. SDs of errors are population SDs (ddof = 0, as
:mod:`mocap_calib.core.metrics`); the ``+-`` over trials is the sample SD (ddof = 1).

The *dynamic term* of the sensitivity analysis is ``CostTerms.DYNAMIC``: the wand length
(eq. 15) with the wand points' reprojection, which is what determines the wand points in
this parameterisation (the paper re-triangulates them instead). The related methods of
Table 3 are represented by their cost functions (:mod:`mocap_calib.core.refine.optimize`), not
by re-implementations of those papers.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.error_stats import ErrorStats
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.pipeline import match_wand
from mocap_calib.core.refine.airls import airls
from mocap_calib.core.refine.cost import error_groups, jacobian_matrix, residuals
from mocap_calib.core.refine.lm import DenseSystem, NormalSystem
from mocap_calib.core.refine.optimize import RefineConfig, camera_bounds, refine, ridge_scales
from mocap_calib.core.refine.parameters import (
    TERM_ORDER,
    CostTerms,
    full_camera_params,
    rig_from_params,
)
from mocap_calib.core.refine.problem import build_problem
from mocap_calib.core.samples import WandSamples
from mocap_calib.core.static.calibrate import StaticCalibration, calibrate_static
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.core.validation import ValidationResult, validate_take
from mocap_calib.lab.experiment_config import ExperimentConfig
from mocap_calib.lab.experiment_results import (
    CameraParameters,
    ExperimentResults,
    SensitivityRow,
    Table1Row,
    Table3Cell,
    Table3Row,
    Table3Wand,
    _camera_params,
    _rotation_error_deg,
    sensitivity_combinations,
)
from mocap_calib.lab.paper_tables import _STATS, STATIC_TERMS, TABLE1_METHODS, TABLE3_METHODS
from mocap_calib.lab.simulate import SimSession, simulate_session
from mocap_calib.lab.stats import (
    mean_sd,
    one_way_anova,
    posthoc_order,
    tukey_hsd,
)
from mocap_calib.lab.truth import CalibrationErrors, align_rig_to_frame, calibration_errors

__all__ = ['MethodRun', 'run_experiments']


_log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]
"""``progress(step, done, total)``: a step starts, ``done`` of ``total`` steps done."""


@dataclass(frozen=True, slots=True)
class _Trial:
    seed: int
    session: SimSession
    static: StaticCalibration
    wand: WandSamples
    wand_length_mm: float


@dataclass(frozen=True, slots=True)
class MethodRun:
    """One calibration of one trial by one method (or one cost of the sensitivity).

    Attributes:
        seed: the trial's seed.
        method: refine method (``dlt`` = the static stage's rig).
        terms: the cost's terms, ``|``-joined names.
        rig: the calibrated rig.
        errors: its :class:`CalibrationErrors`.
        status, iterations, time_s: the optimiser's.
    """

    seed: int
    method: str
    terms: str
    rig: Rig
    errors: CalibrationErrors
    status: str
    iterations: int
    time_s: float


def _terms_name(terms: CostTerms) -> str:
    return '|'.join(str(m.name).lower() for m in TERM_ORDER if m in terms)


def _prepare_trial(config: ExperimentConfig, seed: int, obj: StaticObject) -> _Trial:
    session = simulate_session(config.sim_config(), np.random.default_rng(seed))
    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
    static = calibrate_static(session.static.observations, obj, sizes)
    wand = match_wand(static.rig, session.wand.observations, MatcherConfig(), take='wand')
    length = session.wand.wand_length_mm
    if length is None:
        raise ConfigError('simulated wand take has no wand length')
    return _Trial(seed, session, static, wand, float(length))


def _refine_static_only(
    trial: _Trial, obj: StaticObject, terms: CostTerms, cfg: RefineConfig
) -> tuple[Rig, str, int]:
    """AIRLS of a cost with static terms only, over the camera parameters alone.

    Such a cost does not involve the wand points, so the refinement is the camera block
    of :func:`~mocap_calib.core.refine.optimize.refine`'s (same residuals, ridge, bounds and
    AIRLS loop) with a dense normal system. ``refine`` itself cannot run it yet: its Schur
    system fails when no residual involves the wand points.
    """
    problem, x0 = build_problem(
        trial.static.rig,
        trial.static.samples,
        trial.wand,
        obj,
        trial.wand_length_mm,
        terms=terms,
        camera_model=cfg.camera_model,
        min_wand_frames=cfg.min_wand_frames,
    )
    nc = problem.n_camera_params
    xw = x0[nc:]
    xc0 = x0[:nc]
    lo, hi = camera_bounds(problem, cfg.bounds)
    ridge_sqrt = np.sqrt(cfg.ridge) / ridge_scales(problem)
    comp, dyn = error_groups(problem)

    def full(xc: Array) -> Array:
        return np.concatenate([xc, xw])

    def residual(xc: Array) -> Array:
        return residuals(full(xc), problem)

    def ridge_res(xc: Array) -> Array:
        return np.asarray(ridge_sqrt * (xc - xc0))

    def linearize(xc: Array, sqrt_w: Array) -> tuple[Array, NormalSystem]:
        xf = full(xc)
        J = jacobian_matrix(xf, problem)[:, :nc].toarray()
        Jw = np.vstack([sqrt_w[:, None] * J, np.diag(ridge_sqrt)])
        rw = np.concatenate([sqrt_w * residuals(xf, problem), ridge_res(xc)])
        return rw, DenseSystem(Jw, rw)

    out = airls(
        xc0,
        residual,
        linearize,
        ridge_res,
        comp,
        dyn,
        lower=lo[:nc],
        upper=hi[:nc],
        config=cfg.airls,
    )
    rig = rig_from_params(full_camera_params(full(out.x), problem), trial.static.rig)
    return rig, out.status, out.iterations


def _run(
    trial: _Trial,
    obj: StaticObject,
    method: str,
    cfg: RefineConfig,
    terms: CostTerms | None = None,
) -> MethodRun:
    t0 = time.perf_counter()
    if method == 'dlt':
        rig, status, iters = trial.static.rig, 'initial', 0
        used = CostTerms(0)
    elif terms is not None and not terms & CostTerms.DYNAMIC:
        rig, status, iters = _refine_static_only(trial, obj, terms, cfg)
        used = terms
    else:
        rcfg = cfg if terms is None else _with_terms(cfg, terms)
        res = refine(
            trial.static.rig,
            trial.static.samples,
            trial.wand,
            obj,
            trial.wand_length_mm,
            method=method,
            config=rcfg,
        )
        rig, status, iters = res.rig, res.status, res.iterations
        used = terms if terms is not None else CostTerms(0)
    elapsed = time.perf_counter() - t0
    errors = calibration_errors(rig, trial.static.samples, trial.wand, obj, trial.wand_length_mm)
    return MethodRun(
        trial.seed, method, _terms_name(used) or method, rig, errors, status, iters, elapsed
    )


def _with_terms(cfg: RefineConfig, terms: CostTerms) -> RefineConfig:
    return RefineConfig(
        terms=terms,
        camera_model=cfg.camera_model,
        bounds=cfg.bounds,
        ridge=cfg.ridge,
        airls=cfg.airls,
        lm=cfg.lm,
        projection_bound=cfg.projection_bound,
        min_wand_frames=cfg.min_wand_frames,
    )


def _stat(s: ErrorStats, name: str) -> float:
    return float(getattr(s, name))


def _table3(
    length: float,
    vals: Mapping[tuple[str, int], ValidationResult],
    seeds: Sequence[int],
    alpha: float,
) -> Table3Wand:
    """Table 3 of one wand from ``(method, seed) -> validation`` (``'truth'``: the floor)."""
    labels = {m: lab for m, lab, _ in TABLE3_METHODS}
    rows = []
    for stat in _STATS:
        groups = {
            m: [_stat(vals[(m, s)].stats, stat) for s in seeds] for m, _, _ in TABLE3_METHODS
        }
        cells = tuple(Table3Cell(m, tuple(v), mean_sd(v)) for m, v in groups.items())
        anova = one_way_anova(groups)
        tukey = tukey_hsd(groups, alpha=alpha)
        floor = mean_sd([_stat(vals[('truth', s)].stats, stat) for s in seeds])
        rows.append(
            Table3Row(
                stat, cells, anova, tukey, posthoc_order(tukey, labels=labels, alpha=alpha), floor
            )
        )
    frames = {k: (v.frames, v.rejected_frames) for k, v in vals.items() if k[0] != 'truth'}
    return Table3Wand(length, tuple(rows), frames)


# Long: the three experiments of the paper in one loop over seeds sharing the simulated sessions;
# lab code, not the product.
def run_experiments(
    config: ExperimentConfig,
    *,
    static_object: StaticObject = THREE_AXIS_FRAME,
    progress: Progress | None = None,
) -> ExperimentResults:
    """Run the paper's experiments on simulated sessions (section 3, Tables 1-3, Fig. 4/S1).

    Every trial is simulated from its seed, the static frame labelled and every camera
    initialised by normalized DLT, the calibration wand matched (epipolar + Hungarian) with
    the initial rig; every method then refines the same samples, and every validation take
    is matched and triangulated with each calibrated rig. Deterministic for a config.

    Args:
        config: what to run.
        static_object: the three-axis frame.
        progress: called as each step starts with a short line and the steps done of
            all (a trial's simulation, each method of a trial, each sensitivity cost).

    Raises:
        ConfigError, CalibrationError: from the stages (e.g. too few wand frames).
    """
    combos = sensitivity_combinations(config.sensitivity)
    first_extra = [m for m in TABLE1_METHODS if m not in {x for x, _, _ in TABLE3_METHODS}]
    total = config.trials * (1 + len(TABLE3_METHODS)) + len(first_extra) + len(combos)
    done = 0

    def say(text: str) -> None:
        nonlocal done
        if progress is not None:
            progress(text, done, total)
        done += 1

    t0 = time.perf_counter()
    obj = static_object
    cfg = config.refine
    runs: dict[tuple[int, str], MethodRun] = {}
    vals: dict[float, dict[tuple[str, int], ValidationResult]] = {
        float(L): {} for L in config.validation_lengths_mm
    }
    first: _Trial | None = None
    for i, seed in enumerate(config.seeds):
        say(f'trial {i + 1}/{config.trials} (seed {seed}): simulating {config.preset}')
        trial = _prepare_trial(config, seed, obj)
        if first is None:
            first = trial
        methods = [m for m, _, _ in TABLE3_METHODS]
        if i == 0:
            methods += [m for m in TABLE1_METHODS if m not in methods]
        for take in trial.session.validation:
            if take.wand_length_mm is not None:
                vals[float(take.wand_length_mm)][('truth', seed)] = validate_take(
                    trial.session.rig,
                    take.observations,
                    take.wand_length_mm,
                    name=take.name,
                    matcher=MatcherConfig(),
                ).result
        for m in methods:
            say(f'trial {i + 1}/{config.trials} (seed {seed}): {m}')
            run = _run(trial, obj, m, cfg)
            runs[(seed, m)] = run
            if m not in {x for x, _, _ in TABLE3_METHODS}:
                continue
            for take in trial.session.validation:
                length = take.wand_length_mm
                if length is None:
                    continue
                vals[float(length)][(m, seed)] = validate_take(
                    run.rig, take.observations, length, name=take.name, matcher=MatcherConfig()
                ).result
    if first is None:
        raise ConfigError('no trial was run')
    s0 = first.seed
    initial = calibration_errors(
        first.static.rig, first.static.samples, first.wand, obj, first.wand_length_mm
    )
    table1 = [Table1Row('initial', initial, 'initial', 0, 0.0)]
    for m in TABLE1_METHODS:
        r = runs[(s0, m)]
        table1.append(Table1Row(m, r.errors, r.status, r.iterations, r.time_s))
    after = runs[(s0, 'airls')]
    table2 = []
    for truth, before_cam, after_cam in zip(
        first.session.rig.cameras, first.static.rig.cameras, after.rig.cameras, strict=True
    ):
        table2.append(
            CameraParameters(
                name=truth.name,
                truth=_camera_params(truth),
                before=_camera_params(before_cam),
                after=_camera_params(after_cam),
                center_error_mm=(
                    float(np.linalg.norm(before_cam.center_w_mm - truth.center_w_mm)),
                    float(np.linalg.norm(after_cam.center_w_mm - truth.center_w_mm)),
                ),
                rotation_error_deg=(
                    _rotation_error_deg(before_cam, truth),
                    _rotation_error_deg(after_cam, truth),
                ),
            )
        )
    table3 = tuple(_table3(L, v, config.seeds, config.alpha) for L, v in vals.items())
    sens = []
    for k, (names, dyn) in enumerate(combos):
        terms = CostTerms(0)
        for n, t in STATIC_TERMS:
            if n in names:
                terms |= t
        if dyn:
            terms |= CostTerms.DYNAMIC
        label = '+'.join(names) + ('+dynamic' if dyn else '')
        say(f'sensitivity {k + 1}/{len(combos)}: {label}')
        if terms == CostTerms.COMPREHENSIVE and (s0, 'airls') in runs:
            r = runs[(s0, 'airls')]
        else:
            r = _run(first, obj, 'airls', cfg, terms)
        if terms & CostTerms.THREE_D:
            aligned = r.errors.static
        else:
            scale = not terms & (CostTerms.DISTANCE | CostTerms.WAND_LENGTH)
            rig_a = align_rig_to_frame(r.rig, first.static.samples, obj, with_scale=bool(scale))
            aligned = calibration_errors(
                rig_a, first.static.samples, first.wand, obj, first.wand_length_mm
            ).static
        sens.append(
            SensitivityRow(names, dyn, r.errors, aligned, r.status, r.iterations, r.time_s)
        )
    elapsed = time.perf_counter() - t0
    _log.info(
        'experiments: %d trials, %d sensitivity costs in %.1f s', config.trials, len(sens), elapsed
    )
    return ExperimentResults(
        config=config,
        table1=tuple(table1),
        table_s2=(initial, after.errors),
        table2=tuple(table2),
        table3=table3,
        sensitivity=tuple(sens),
        time_s=elapsed,
    )
