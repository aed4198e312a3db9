"""Refinement: Schur LM, AIRLS (eq. 17-21), baselines, robustness, determinism, errors."""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest
import scipy.optimize

from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.refine.airls import AIRLSConfig, airls_weights, balancing_factor
from mocap_calib.core.refine.cost import jacobian, jacobian_matrix, residuals
from mocap_calib.core.refine.lm import SchurSystem
from mocap_calib.core.refine.optimize import (
    METHODS,
    RefineConfig,
    RefineResult,
    finish_refine,
    noise_weights,
    refine,
)
from mocap_calib.core.refine.parameters import CameraModel, CostTerms, camera_params_from_rig
from mocap_calib.core.refine.problem import build_problem
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import (
    SimConfig,
    SimSession,
    dlt_rig,
    simulate_session,
    truth_static_samples,
    truth_wand_samples,
)

FRAME = THREE_AXIS_FRAME
L_MM = 250.03
_log = logging.getLogger(__name__)


def _validation_mm(rig: Rig, session: SimSession) -> float:
    """Mean wand-length error of the validation takes triangulated with ``rig``."""
    errs = []
    for take in session.validation:
        w = truth_wand_samples(take)
        w = w.take(w.valid)
        X, _ = triangulate(
            rig.cameras, w.uv_px.reshape(-1, len(rig), 2), w.mask.reshape(-1, len(rig))
        )
        X = X.reshape(-1, 2, 3)
        errs.append(np.abs(np.linalg.norm(X[:, 1] - X[:, 0], axis=1) - take.wand_length_mm))
    return float(np.mean(np.concatenate(errs)))


def _corrupt(w: WandSamples, rng: np.random.Generator, fraction: float = 0.05) -> WandSamples:
    """Displace one marker in one camera by 5-20 px in ``fraction`` of the frames."""
    uv = np.array(w.uv_px)
    for f in rng.choice(len(w), int(fraction * len(w)), replace=False):
        k = int(rng.integers(2))
        cams = np.flatnonzero(w.mask[f, k])
        c = int(rng.choice(cams))
        a = rng.uniform(0, 2 * np.pi)
        uv[f, k, c] += rng.uniform(5.0, 20.0) * np.array([np.cos(a), np.sin(a)])
    return WandSamples(w.camera_names, w.frame, uv, w.mask)


@pytest.fixture(scope='module')
def data() -> tuple[SimSession, StaticSamples, WandSamples, Rig]:
    cfg = SimConfig(preset='paper4', wand_frames=300, validation_frames=300)
    session = simulate_session(cfg, np.random.default_rng(11))
    ss = truth_static_samples(session)
    return session, ss, truth_wand_samples(session.wand), dlt_rig(session, ss)


def test_schur_step_equals_dense_normal_equations(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    session, ss, ws, rig0 = data
    problem, x0 = build_problem(rig0, ss, ws.take(np.arange(60)), FRAME, L_MM)
    r, jac = jacobian(x0, problem)
    rng = np.random.default_rng(1)
    sw = rng.uniform(0.5, 2.0, r.size)
    ridge = rng.uniform(0.0, 1.0, problem.n_camera_params)
    rw = np.concatenate([sw * r, np.zeros(problem.n_camera_params)])
    system = SchurSystem(problem, jac, sw, ridge, rw)
    J = jacobian_matrix(x0, problem).toarray() * sw[:, None]
    J = np.vstack([J, np.hstack([np.diag(ridge), np.zeros((ridge.size, 6 * problem.n_frames))])])
    H = J.T @ J
    g = J.T @ rw
    mu = 1e-3
    D = np.maximum(np.diag(H), 1e-12 * np.diag(H).max())
    dense = np.linalg.solve(H + mu * np.diag(D), -g)
    step = system.solve(mu)
    assert step is not None
    np.testing.assert_allclose(step, dense, rtol=1e-6, atol=1e-9 * np.abs(dense).max())
    np.testing.assert_allclose(system.gradient, g, rtol=1e-9, atol=1e-9 * np.abs(g).max())
    v = rng.standard_normal(problem.n_params)
    np.testing.assert_allclose(system.jv(v), J @ v, rtol=1e-9, atol=1e-9 * np.abs(J @ v).max())


def test_lm_reaches_the_scipy_trf_optimum(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """Same problem, same cost: the Schur LM and scipy's trf with the sparse Jacobian."""
    session, ss, ws, rig0 = data
    sub = ws.take(np.arange(20))
    res = refine(
        rig0, ss, sub, FRAME, L_MM, method='lm', config=RefineConfig(condition_start=False)
    )  # the same start as below
    # (without the conditioning, the fixed skew still starts at 0, not the DLT's)
    no_skew = Rig(
        tuple(c.replace(K=c.K * [[1, 0, 1], [1, 1, 1], [1, 1, 1]]) for c in rig0.cameras)
    )
    assert all(
        c.K[0, 1] == 0 and c.K[0, 0] == r.K[0, 0]
        for c, r in zip(no_skew.cameras, rig0.cameras, strict=True)
    )
    problem, x0 = build_problem(no_skew, ss, sub, FRAME, L_MM)
    ref = scipy.optimize.least_squares(
        lambda x: residuals(x, problem),
        x0,
        jac=lambda x: jacobian_matrix(x, problem),
        method='trf',
        x_scale='jac',
        ftol=1e-9,
        xtol=1e-12,
        gtol=1e-12,
        max_nfev=100,
    )
    assert res.cost <= ref.cost * (1 + 1e-4)
    assert all(c.K[0, 1] == 0.0 for c in res.rig.cameras)  # the refined model has no skew
    assert res.cost == pytest.approx(ref.cost, rel=1e-2)


def test_airls_balances_static_and_dynamic(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    session, ss, ws, rig0 = data
    res = refine(rig0, ss, ws, FRAME, L_MM, method='airls')
    assert res.status == 'converged', res.message
    last = res.history[-1]
    _log.info(
        'AIRLS after %d iterations: static mean %.4f, dynamic mean %.4f, b = %.3f; '
        'static %.4f mm, wand length %.4f mm',
        res.iterations,
        last.static_mean,
        last.dynamic_mean,
        last.balancing_factor,
        res.after.static_mm.mean,
        res.after.wand_length_mm.mean,
    )
    # after the first weighted solve, one warm-started LM step per reweighting (the
    # default inner_max_iterations of the camera model)
    assert all(h.lm_iterations <= 1 for h in res.history[1:])
    # the first solve used b from the DLT rig (dynamic >> static), later ones near 1-3
    assert res.history[0].balancing_factor > 3.0
    assert 0.3 < last.balancing_factor < 5.0
    # both groups end low: the wand error drops several-fold, the static one stays small
    assert res.after.wand_length_mm.mean < 0.5 * res.before.wand_length_mm.mean
    assert res.after.static_mm.mean < 0.15
    assert res.after.angle_deg.mean < 0.05
    # and the validation wands improve on the DLT rig by a wide margin
    assert _validation_mm(res.rig, session) < 0.7 * _validation_mm(rig0, session)


def test_plain_lm_overfits_the_dynamic_term_airls_does_not(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """5 % corrupted wand frames: plain LM bends the cameras to the corrupted dynamic data,
    raising the static error and the validation error; AIRLS keeps both near the clean
    solution (robust reweighting beats plain least squares)."""
    session, ss, ws, rig0 = data
    bad = _corrupt(ws, np.random.default_rng(5))
    clean = refine(rig0, ss, ws, FRAME, L_MM, method='airls')
    lm = refine(rig0, ss, bad, FRAME, L_MM, method='lm')
    ai = refine(rig0, ss, bad, FRAME, L_MM, method='airls')
    v_clean, v_lm, v_ai = (_validation_mm(r.rig, session) for r in (clean, lm, ai))
    _log.info(
        'validation: clean %.4f, LM %.4f, AIRLS %.4f mm; static LM %.4f, AIRLS %.4f mm',
        v_clean,
        v_lm,
        v_ai,
        lm.after.static_mm.mean,
        ai.after.static_mm.mean,
    )
    assert v_ai < 0.75 * v_lm
    assert v_ai < 1.25 * v_clean
    assert ai.after.static_mm.mean < lm.after.static_mm.mean


@pytest.mark.parametrize('method', ['sba', 'reproj-wand', '3d-wand', 'airls-projection'])
def test_baselines_run_and_improve_on_dlt(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
    method: str,
) -> None:
    session, ss, ws, rig0 = data
    sub = ws.take(np.arange(150))
    res = refine(rig0, ss, sub, FRAME, L_MM, method=method)
    assert res.rig.names == rig0.names
    # reprojection-only BA (gauge and intrinsics weakly determined) and the projection
    # variant (L1-like reweighting of few terms) may end at their iteration caps
    done = ('converged', 'ftol', 'xtol', 'gtol', 'max_iterations')
    assert res.status in done, res.message
    assert np.all(np.isfinite(res.x))
    if method != 'sba':
        # Reprojection-only BA has no metric term: with the camera model free its cost is
        # flat along a depth-focal / distortion ambiguity of this narrow-baseline rig and
        # it drifts (even from the true rig; see the report). Every cost with a metric
        # term improves on the DLT rig and keeps the frame's gauge.
        assert res.after.wand_length_mm.mean < res.before.wand_length_mm.mean
        # reproj-wand fixes the frame only through a rigid alignment afterwards, and its
        # static reprojection does not constrain the frame's shape (paper: 2.1 mm)
        assert res.after.three_d_mm.mean < (10.0 if method == 'reproj-wand' else 3.0)


def test_dlt_method_returns_the_initial_rig(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    session, ss, ws, rig0 = data
    res = refine(rig0, ss, ws, FRAME, L_MM, method='dlt')
    assert res.rig is rig0 and res.iterations == 0
    assert res.before == res.after


def test_refine_is_deterministic(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    session, ss, ws, rig0 = data
    sub = ws.take(np.arange(120))
    a = refine(rig0, ss, sub, FRAME, L_MM, method='airls')
    b = refine(rig0, ss, sub, FRAME, L_MM, method='airls')
    assert np.array_equal(camera_params_from_rig(a.rig), camera_params_from_rig(b.rig))
    assert np.array_equal(a.x, b.x)
    assert a.history == b.history


def test_noise_weights_scale_each_term_by_its_noise_and_drop_far_errors(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """The maximum-likelihood step's weights, by hand on the wand-length term: the errors
    are |r| (one component each), one far error gets weight 0, the rest 1 / RMS(rest)."""
    session, ss, ws, rig0 = data
    problem, x0 = build_problem(
        rig0,
        ss,
        ws.take(np.arange(40)),
        FRAME,
        L_MM,
        terms=CostTerms.WAND_LENGTH | CostTerms.THREE_D,
    )
    r = residuals(x0, problem)
    n3 = 3 * int(np.count_nonzero(problem.marker_used))
    wand = np.random.default_rng(3).normal(0.0, 0.4, problem.n_frames)
    wand[7] = 50.0  # corrupted: far beyond 6 x the median of |r|
    r = np.concatenate([r[:n3], wand])
    sw, summary = noise_weights(problem, r, outlier_factor=6.0)
    kept = np.ones(problem.n_frames, bool)
    kept[7] = False
    sigma = np.sqrt(np.mean(wand[kept] ** 2))
    np.testing.assert_allclose(sw[n3:][kept], 1.0 / sigma, rtol=1e-12)
    assert sw[n3 + 7] == 0.0
    # the 3D term: its error norms over 3 components, none far out here
    e3 = np.linalg.norm(r[:n3].reshape(-1, 3), axis=1)
    np.testing.assert_allclose(sw[:n3], 1.0 / np.sqrt(np.mean(e3**2) / 3), rtol=1e-12)
    assert 'wand_length' in summary and '(1 out)' in summary and 'three_d' in summary


def test_polish_false_is_the_airls_loop_as_it_converged(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """``polish: false`` returns the paper's AIRLS result; the default adds the
    maximum-likelihood step from it, which changes the rig and says so."""
    session, ss, ws, rig0 = data
    sub = ws.take(np.arange(150))
    plain = refine(rig0, ss, sub, FRAME, L_MM, config=RefineConfig(polish=False))
    ml = refine(rig0, ss, sub, FRAME, L_MM)
    # with the step, AIRLS hands over once its weights settled: the same reweightings,
    # fewer of them; with polish_handover_tol 0 it runs to the paper's tol as without
    k = len(ml.history)
    assert 2 <= k < len(plain.history) and plain.history[:k] == ml.history
    full = refine(rig0, ss, sub, FRAME, L_MM, config=RefineConfig(polish_handover_tol=0.0))
    assert full.history == plain.history and full.status == plain.status
    assert 'maximum-likelihood step' in full.message
    # warm-started at AIRLS's damping, the step is a few Gauss-Newton iterations (from
    # lm.initial_damping it took 13 on this take: the damping fell by a third per step)
    m = re.search(r'maximum-likelihood step: (\w+) after (\d+) LM iterations', ml.message)
    assert m is not None and m.group(1) == 'ftol' and int(m.group(2)) <= 8, ml.message
    assert 'maximum-likelihood step' in ml.message
    assert 'maximum-likelihood step' not in plain.message
    assert not np.array_equal(plain.x, ml.x)
    # both at the noise floor of this small take, within a few per cent of each other
    v_plain, v_ml = _validation_mm(plain.rig, session), _validation_mm(ml.rig, session)
    assert v_ml < 1.05 * v_plain


def test_warm_start_lands_nearer_the_converged_airls_in_fewer_reweightings(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """A later pass of match-refine-rematch: the samples differ in a few views and frames
    from the last refinement's. Started warm where that one's AIRLS ended, AIRLS needs
    fewer reweightings and lands nearer the optimum of its own cost (AIRLS run to the
    paper's tol 1e-6) than a cold start stopped at the handover tol (measured on this take:
    6 -> 3 reweightings; camera centres 0.024 mm from it warm, 0.22 mm cold)."""
    session, ss, ws, rig0 = data
    first = refine(rig0, ss, ws.take(np.arange(len(ws)) >= 10), FRAME, L_MM)
    assert first.warm is not None and first.warm.frame.size == len(ws) - 10
    mask = np.array(ws.mask)
    rng = np.random.default_rng(3)
    for f in rng.choice(len(ws), 15, replace=False):
        k = int(rng.integers(2))
        cams = np.flatnonzero(mask[f, k])
        if cams.size > 2:
            mask[f, k, rng.choice(cams)] = False
    later = WandSamples(ws.camera_names, ws.frame, ws.uv_px, mask)
    cold = refine(rig0, ss, later, FRAME, L_MM)
    warm = refine(rig0, ss, later, FRAME, L_MM, warm_start=first.warm)
    tight = refine(rig0, ss, later, FRAME, L_MM, config=RefineConfig(polish_handover_tol=1e-6))
    assert warm.iterations < cold.iterations < tight.iterations

    def centres_mm(a: Rig, b: Rig) -> float:
        return max(
            float(np.linalg.norm(p.center_w_mm - q.center_w_mm))
            for p, q in zip(a.cameras, b.cameras, strict=True)
        )

    assert centres_mm(warm.rig, tight.rig) < 0.5 * centres_mm(cold.rig, tight.rig)
    assert abs(_validation_mm(warm.rig, session) / _validation_mm(cold.rig, session) - 1) < 0.01
    # another camera model's state is no start: the cold refinement, bit for bit
    other = refine(
        rig0, ss, later, FRAME, L_MM,
        config=RefineConfig(camera_model=CameraModel(fixed=frozenset({'skew', 'k3', 'p1'}))),
    )  # fmt: skip
    assert np.array_equal(refine(rig0, ss, later, FRAME, L_MM, warm_start=other.warm).x, cold.x)
    assert refine(rig0, ss, later, FRAME, L_MM, method='lm').warm is None


def _assert_same_result(a: RefineResult, b: RefineResult) -> None:
    """Every field of two refinements equal bit for bit (the rigs' cameras, x, cost,
    history, messages, the warm start); the times aside."""
    for p, q in zip(a.rig.cameras, b.rig.cameras, strict=True):
        for name in ('K', 'dist', 'R_cw', 't_cw_mm'):
            np.testing.assert_array_equal(getattr(p, name), getattr(q, name))
    np.testing.assert_array_equal(a.x, b.x)
    assert (a.cost, a.status, a.iterations) == (b.cost, b.status, b.iterations)
    assert a.message == b.message
    assert a.history == b.history
    assert (a.warm is None) == (b.warm is None)
    if a.warm is not None and b.warm is not None:
        np.testing.assert_array_equal(a.warm.x, b.warm.x)
        np.testing.assert_array_equal(a.warm.frame, b.warm.frame)
        assert a.warm.damping == b.warm.damping
    assert a.after == b.after


def test_the_ml_step_left_out_and_run_later_is_the_refinement_bit_for_bit(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """``ml_step=False`` stops ``airls`` after AIRLS (its rig, its warm start, the step's
    rig different); ``finish_refine`` of that is ``refine`` with the step, bit for bit,
    cold and warm-started; without a step to run (``lm``, ``polish: false``) the flag
    changes nothing."""
    session, ss, ws, rig0 = data
    sub = ws.take(np.arange(150))
    full = refine(rig0, ss, sub, FRAME, L_MM)
    draft = refine(rig0, ss, sub, FRAME, L_MM, ml_step=False)
    assert draft.ml_step is not None and full.ml_step is None
    assert draft.history == full.history and draft.status == full.status
    assert 'maximum-likelihood step not run yet' in draft.message
    assert 'maximum-likelihood step:' not in draft.message
    assert not np.array_equal(draft.x, full.x)
    assert draft.warm is not None and full.warm is not None
    np.testing.assert_array_equal(draft.warm.x, full.warm.x)
    done = finish_refine(draft)
    assert done.ml_step is None and done.time_s >= draft.time_s
    _assert_same_result(done, full)
    assert finish_refine(done) is done
    # a later pass started warm from the draft's AIRLS state
    later = ws.take(np.arange(10, 160))
    warm_full = refine(rig0, ss, later, FRAME, L_MM, warm_start=draft.warm)
    warm_draft = refine(rig0, ss, later, FRAME, L_MM, warm_start=draft.warm, ml_step=False)
    _assert_same_result(finish_refine(warm_draft), warm_full)
    # AIRLS alone as the paper's (polish off) and plain LM have no step to leave out
    plain = RefineConfig(polish=False)
    _assert_same_result(
        refine(rig0, ss, sub, FRAME, L_MM, config=plain, ml_step=False),
        refine(rig0, ss, sub, FRAME, L_MM, config=plain),
    )
    lm = refine(rig0, ss, sub, FRAME, L_MM, method='lm', ml_step=False)
    assert lm.ml_step is None
    _assert_same_result(lm, refine(rig0, ss, sub, FRAME, L_MM, method='lm'))


def test_weights_and_balancing_factor() -> None:
    np.testing.assert_allclose(airls_weights(np.array([0.0, 1.0, -3.0]), 1.0), [1.0, 0.5, 0.25])
    e = np.array([1.0, 3.0, 4.0, 8.0])
    dyn = np.array([False, False, True, True])
    assert balancing_factor(e, dyn) == pytest.approx(6.0 / 2.0)
    assert balancing_factor(e, np.ones(4, bool)) == 1.0


def test_error_paths(data: tuple[SimSession, StaticSamples, WandSamples, Rig]) -> None:
    session, ss, ws, rig0 = data
    with pytest.raises(CalibrationError, match=r'only 10 usable wand frames .* need >= 20'):
        refine(rig0, ss, ws.take(np.arange(10)), FRAME, L_MM)
    mask = np.array(ws.mask)
    mask[:, :, 1] = False
    smask = np.array(ss.mask)
    smask[1] = False
    with pytest.raises(CalibrationError, match="camera 'cam1' has no observations"):
        refine(
            rig0,
            StaticSamples(ss.camera_names, ss.uv_px, smask, ss.spread_px, ss.n_frames),
            WandSamples(ws.camera_names, ws.frame, ws.uv_px, mask),
            FRAME,
            L_MM,
        )
    with pytest.raises(ConfigError, match="unknown method 'levenberg'"):
        refine(rig0, ss, ws, FRAME, L_MM, method='levenberg')
    with pytest.raises(ConfigError, match=r"refine: unknown keys \['ridg'\]"):
        RefineConfig.from_mapping({'ridg': 1.0})
    with pytest.raises(ConfigError, match=r"refine.airls: unknown keys \['tolerance'\]"):
        RefineConfig.from_mapping({'airls': {'tolerance': 1e-6}})
    with pytest.raises(ConfigError, match='refine.ridge must be finite and >= 0'):
        RefineConfig(ridge=-1.0)
    with pytest.raises(ConfigError, match='airls.weight_tol must be a finite number > 0'):
        AIRLSConfig(weight_tol=0.0)
    with pytest.raises(
        ConfigError, match=r"refine.airls: airls parameter 'max_iterations': expected an integer"
    ):
        RefineConfig.from_mapping({'airls': {'max_iterations': 'x'}})
    with pytest.raises(
        ConfigError, match=r"refine.airls: airls parameter 'tol': expected a finite number"
    ):
        RefineConfig.from_mapping({'airls': {'tol': '1e-6'}})
    with pytest.raises(ConfigError, match='inner_max_iterations must be an integer >= 0 or null'):
        RefineConfig.from_mapping({'airls': {'inner_max_iterations': -1}})
    with pytest.raises(ConfigError, match="cost term 'static' is unknown|refine.terms"):
        RefineConfig.from_mapping({'terms': 'static'})
    with pytest.raises(ConfigError, match="refine.polish must be true or false, got 'yes'"):
        RefineConfig.from_mapping({'polish': 'yes'})
    with pytest.raises(ConfigError, match='refine.outlier_factor must be a number > 1, got 0.5'):
        RefineConfig.from_mapping({'outlier_factor': 0.5})
    with pytest.raises(
        ConfigError,
        match=r'refine.polish_handover_tol must be a number in '
        r'\[0, 1\), got 1.0',
    ):
        RefineConfig.from_mapping({'polish_handover_tol': 1})


def test_config_from_mapping_round_trip() -> None:
    cfg = RefineConfig.from_mapping(
        {
            'terms': ['three_d', 'wand_length', 'wand_reprojection'],
            'camera_model': {'fixed': ['skew', 'k3', 'p1', 'p2']},
            'bounds': {'rotation_rad': 0.2},
            'ridge': 0.5,
            'airls': {'tol': 1e-5, 'inner_max_iterations': 2, 'lm': {'max_iterations': 20}},
            'min_wand_frames': 50,
            'polish': False,
            'outlier_factor': 4,
        }
    )
    assert cfg.polish is False and cfg.outlier_factor == 4.0
    assert cfg.terms == CostTerms.THREE_D_WAND
    assert cfg.camera_model.free_index.size == 12
    assert cfg.bounds.rotation_rad == 0.2 and cfg.ridge == 0.5
    assert cfg.airls.tol == 1e-5 and cfg.airls.lm.max_iterations == 20
    assert cfg.airls.inner_max_iterations == 2
    assert set(METHODS) >= {'airls', 'airls-projection', 'lm', 'sba', 'dlt'}


def test_refine_reports_each_airls_reweighting_and_the_polish(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """``progress`` is called once before AIRLS, once per reweighting iteration (its
    history), once at AIRLS's end and once for the maximum-likelihood pass, and leaves the
    result as it is; plain LM reports its one pass."""
    _, ss, ws, rig0 = data
    sub = ws.take(np.arange(150))
    said: list[tuple[str, int, int]] = []
    out = refine(rig0, ss, sub, FRAME, L_MM, progress=lambda *a: said.append(a))
    assert out.history == refine(rig0, ss, sub, FRAME, L_MM).history
    k, cap = len(out.history), AIRLSConfig().max_iterations
    assert [(d, t) for _, d, t in said] == [(0, cap), *((i, cap) for i in range(1, k + 1)),
                                           (k, k), (k, k)]  # fmt: skip
    assert said[1][0].startswith(f'AIRLS 1/{cap}: total error ')
    assert said[-2][0] == f'AIRLS {out.status} after {k} iterations'
    assert said[-1][0].startswith('maximum-likelihood LM pass: ')
    lm_said: list[tuple[str, int, int]] = []
    refine(rig0, ss, sub, FRAME, L_MM, method='lm', progress=lambda *a: lm_said.append(a))
    assert len(lm_said) == 1 and lm_said[0][0].startswith('LM pass: ') and lm_said[0][1:] == (1, 1)
