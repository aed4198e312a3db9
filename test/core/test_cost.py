"""Cost terms of the paper (eq. 10-15): hand-computed cases, Jacobians, statistics, errors."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.error_stats import error_stats
from mocap_calib.core.errors import CalibrationError, ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Camera, Rig
from mocap_calib.core.refine.cost import (
    jac_sparsity,
    jacobian,
    jacobian_matrix,
    jmul,
    residuals,
    term_errors,
    term_layout,
)
from mocap_calib.core.refine.cost_stats import term_statistics
from mocap_calib.core.refine.parameters import (
    CAMERA_PARAMS,
    CameraModel,
    CostTerms,
    camera_params_from_rig,
    rig_from_params,
)
from mocap_calib.core.refine.problem import build_problem
from mocap_calib.core.refine.projection import axis_angles, project_points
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
ALL_FREE = CameraModel(fixed=frozenset())


def _static_samples(session: SimSession, shift_mm: np.ndarray | None = None) -> StaticSamples:
    """Truth-labelled static samples; with ``shift_mm`` the exact projections of shifted
    markers (a hand-made case)."""
    ss = truth_static_samples(session)
    if shift_mm is None:
        return ss
    uv = np.stack([cam.project(FRAME.markers_w_mm + shift_mm) for cam in session.rig.cameras])
    return StaticSamples(ss.camera_names, uv, ss.mask, ss.spread_px, ss.n_frames)


@pytest.fixture(scope='module')
def session() -> SimSession:
    cfg = SimConfig(preset='paper4', wand_frames=40, validation_frames=0, noise_px=0.15)
    return simulate_session(cfg, np.random.default_rng(7))


@pytest.fixture(scope='module')
def clean_session() -> SimSession:
    cfg = SimConfig(
        preset='paper4',
        wand_frames=30,
        validation_frames=0,
        noise_px=0.0,
        dropout=0.0,
        ghost_rate=0.0,
    )
    return simulate_session(cfg, np.random.default_rng(3))


def test_projection_hand_computed() -> None:
    K = np.array([[1000.0, 0.0, 640.0], [0.0, 1010.0, 512.0], [0.0, 0.0, 1.0]])
    dist = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    cam = Camera('c', 1280, 1024, K, dist, np.eye(3), np.array([0.0, 0.0, 1000.0]))
    X = np.array([[100.0, 50.0, 0.0]])
    # x = 0.1, y = 0.05, r2 = 0.0125, radial = 1.00125
    expected = np.array([[1000.0 * 0.1 * 1.00125 + 640.0, 1010.0 * 0.05 * 1.00125 + 512.0]])
    uv, _, _ = project_points(camera_params_from_rig(Rig((cam,))), np.zeros(1, np.int64), X)
    np.testing.assert_allclose(uv, expected, atol=1e-9)
    np.testing.assert_allclose(uv, cam.project(X), atol=1e-9)


def test_projection_gather_and_per_camera_paths_agree(session: SimSession) -> None:
    """project_points gathers per point for few points per camera and loops over cameras
    (one GEMM each) for many: both give the same projections and Jacobians."""
    cp = camera_params_from_rig(session.rig)
    rng = np.random.default_rng(2)
    n = 80 * len(session.rig)  # > 64 per camera: the per-camera path
    cam = rng.integers(0, len(session.rig), n)
    X = rng.normal(0.0, 300.0, (n, 3)) + np.array([0.0, 0.0, 2500.0])
    many = project_points(cp, cam, X)
    assert np.all(np.isfinite(many[1]))
    few = [project_points(cp, cam[i : i + 50], X[i : i + 50]) for i in range(0, n, 50)]
    for k in range(3):
        np.testing.assert_allclose(
            many[k], np.concatenate([f[k] for f in few]), rtol=1e-12, atol=1e-9
        )
    uv, _, _ = project_points(cp, cam, X, with_jacobian=False)
    np.testing.assert_array_equal(uv, many[0])


def test_axis_angle_hand_computed() -> None:
    X = np.array([[0.0, 0, 0], [2.0, 0, 0], [0, 0, 0], [3.0, 3.0, 0]])
    theta, dA, dB = axis_angles(X, np.array([[0, 1, 2, 3]]))
    assert theta[0] == pytest.approx(np.pi / 4)
    # d theta / dA: -(b^ - cos a^) / (|A| sin) with A = (2, 0, 0), b^ = (1, 1, 0)/sqrt 2
    np.testing.assert_allclose(dA[0], [0.0, -0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(dB[0], [-1 / 6, 1 / 6, 0.0], atol=1e-12)  # toward A: smaller


def test_static_terms_hand_computed_shift(clean_session: SimSession) -> None:
    """Observations of the frame shifted by delta: eq. 10 = delta, eq. 11-14 = 0."""
    delta = np.array([0.8, -0.3, 0.5])
    ss = _static_samples(clean_session, shift_mm=delta)
    ws = truth_wand_samples(clean_session.wand)
    problem, x0 = build_problem(clean_session.rig, ss, ws, FRAME, L_MM)
    r = residuals(x0, problem)
    lay = term_layout(problem)
    three_d = r[lay[CostTerms.THREE_D][0]].reshape(-1, 3)
    np.testing.assert_allclose(three_d, np.tile(delta, (7, 1)), atol=1e-7)
    for term in (CostTerms.DISTANCE, CostTerms.ANGLE, CostTerms.STATIC_REPROJECTION):
        np.testing.assert_allclose(r[lay[term][0]], 0.0, atol=1e-7)
    errs = term_errors(r, problem)
    np.testing.assert_allclose(errs[CostTerms.THREE_D], np.linalg.norm(delta), atol=1e-7)


def test_wand_terms_hand_computed(clean_session: SimSession) -> None:
    ss = _static_samples(clean_session)
    ws = truth_wand_samples(clean_session.wand)
    problem, x0 = build_problem(clean_session.rig, ss, ws, FRAME, L_MM, terms=CostTerms.DYNAMIC)
    lay = term_layout(problem)
    r = residuals(x0, problem)
    # noise-free data through the true rig: both wand terms vanish
    np.testing.assert_allclose(r, 0.0, atol=1e-6)
    # stretch frame 0 by 0.5 mm along the wand: eq. 15 residual 0.5
    x = x0.copy()
    pts = x[problem.n_camera_params :].reshape(-1, 2, 3)
    d = pts[0, 1] - pts[0, 0]
    pts[0, 1] += 0.5 * d / np.linalg.norm(d)
    r = residuals(x, problem)
    assert r[lay[CostTerms.WAND_LENGTH][0]][0] == pytest.approx(0.5, abs=1e-9)
    # its reprojection in each camera that sees it moves by the projected offset
    moved = problem.w_pt_idx == 1
    cp = camera_params_from_rig(clean_session.rig)
    uv, _, _ = project_points(cp, problem.w_cam_idx[moved], pts[0, 1][None].repeat(moved.sum(), 0))
    rep = r[lay[CostTerms.WAND_REPROJECTION][0]].reshape(-1, 2)
    np.testing.assert_allclose(rep[moved], uv - problem.w_uv_px[moved], atol=1e-9)


def _fd_jacobian(x: np.ndarray, problem: object, cols: np.ndarray) -> np.ndarray:
    out = []
    for i in cols:
        h = 1e-6 * max(1.0, abs(x[i]))
        e = np.zeros_like(x)
        e[i] = h
        out.append((residuals(x + e, problem) - residuals(x - e, problem)) / (2 * h))  # type: ignore[arg-type]
    return np.stack(out, axis=1)


@pytest.mark.parametrize(
    'term',
    [
        CostTerms.THREE_D,
        CostTerms.DISTANCE,
        CostTerms.ANGLE,
        CostTerms.STATIC_REPROJECTION,
        CostTerms.WAND_LENGTH,
        CostTerms.WAND_REPROJECTION,
    ],
)
def test_jacobian_matches_finite_differences(session: SimSession, term: CostTerms) -> None:
    """Each term alone, at a DLT start with perturbed distortion (static reprojection
    residuals of ~1 px); every camera parameter free (incl. skew and k3)."""
    ss = _static_samples(session)
    rig0 = dlt_rig(session, ss)
    rig0 = rig_from_params(
        camera_params_from_rig(rig0)
        + np.r_[np.zeros(5), 0.02, -0.01, 1e-4, -1e-4, 0.001, np.zeros(6)],
        rig0,
    )
    ws = truth_wand_samples(session.wand)
    problem, x0 = build_problem(
        rig0, ss, ws, FRAME, L_MM, terms=term, camera_model=ALL_FREE, min_wand_frames=5
    )
    J = jacobian_matrix(x0, problem).toarray()
    rng = np.random.default_rng(0)
    cols = np.concatenate(
        [
            np.arange(problem.n_camera_params),
            problem.n_camera_params + rng.choice(6 * problem.n_frames, 12, replace=False),
        ]
    )
    Jn = _fd_jacobian(x0, problem, cols)
    # static terms: the implicit derivative of the reconstructed markers is exact (its
    # second-order parts are central differences of an analytic gradient)
    rel = np.abs(J[:, cols] - Jn).max(axis=0) / (np.abs(Jn).max(axis=0) + 1e-9)
    tol = 3e-4  # FD noise of the tiny k3 column; other columns agree to ~1e-7
    assert rel.max() < tol, (term, CAMERA_PARAMS[int(np.argmax(rel)) % 16], rel.max())
    # the sparsity pattern covers every non-zero
    sp = jac_sparsity(problem).toarray()[:, cols]
    assert np.abs(Jn[sp == 0]).max(initial=0.0) < 1e-6
    # J v from the blocks equals the sparse product
    v = rng.normal(size=problem.n_params)
    _, blocks = jacobian(x0, problem)
    np.testing.assert_allclose(jmul(blocks, v, problem), J @ v, rtol=1e-10, atol=1e-8)


def test_static_jacobian_exact_at_zero_residual(clean_session: SimSession) -> None:
    ss = _static_samples(clean_session)
    ws = truth_wand_samples(clean_session.wand)
    problem, x0 = build_problem(
        clean_session.rig, ss, ws, FRAME, L_MM, terms=CostTerms.STATIC, camera_model=ALL_FREE
    )
    cols = np.arange(problem.n_camera_params)
    J = jacobian_matrix(x0, problem).toarray()[:, cols]
    Jn = _fd_jacobian(x0, problem, cols)
    np.testing.assert_allclose(J, Jn, rtol=1e-5, atol=1e-6 * np.abs(Jn).max())


def test_term_statistics_zero_at_truth(clean_session: SimSession) -> None:
    ss = _static_samples(clean_session)
    ws = truth_wand_samples(clean_session.wand)
    st = term_statistics(clean_session.rig, ss, ws, FRAME, L_MM)
    assert st.three_d_mm.count == 7 and st.distance_mm.count == 21 and st.angle_deg.count == 3
    for stat in (st.three_d_mm, st.distance_mm, st.wand_length_mm, st.static_mm):
        assert stat.max < 1e-6
    assert st.angle_deg.max < 1e-7 and st.wand_reprojection_px.max < 1e-6
    assert st.as_dict()['wand_length_mm']['unit'] == 'mm'
    assert st.as_dict()['wand_length_mm']['name'] == 'wand_length_mm'


def test_error_stats_hand_computed() -> None:
    s = error_stats('e', 'mm', np.array([1.0, 2.0, 3.0, np.nan]))
    assert (s.count, s.mean, s.min, s.max) == (3, 2.0, 1.0, 3.0)
    assert s.sd == pytest.approx(np.sqrt(2.0 / 3.0))
    assert error_stats('e', 'px', np.zeros(0)).count == 0
    assert set(s.as_dict()) == {'name', 'unit', 'mean', 'sd', 'min', 'max', 'count'}


def test_terms_and_camera_model_config_errors() -> None:
    assert CostTerms.from_names(['three_d', 'WAND_LENGTH']) == (
        CostTerms.THREE_D | CostTerms.WAND_LENGTH
    )
    with pytest.raises(ConfigError, match="cost term 'bogus' is unknown"):
        CostTerms.from_names(['bogus'])
    with pytest.raises(ConfigError, match='at least one term'):
        CostTerms.from_names([])
    with pytest.raises(ConfigError, match=r"unknown fixed parameters \['focal'\]"):
        CameraModel(fixed=frozenset({'focal'}))
    with pytest.raises(ConfigError, match=r'unknown keys \[\'free\'\]'):
        CameraModel.from_mapping({'free': ['fx']})
    assert CameraModel.from_mapping({'fixed': ['k3']}).free_index.size == 15


def test_build_problem_errors(session: SimSession) -> None:
    ss = _static_samples(session)
    ws = truth_wand_samples(session.wand)
    with pytest.raises(CalibrationError, match='only 5 usable wand frames'):
        build_problem(session.rig, ss, ws.take(np.arange(5)), FRAME, L_MM)
    mask = np.array(ws.mask)
    mask[:, :, 2] = False
    blind = WandSamples(ws.camera_names, ws.frame, ws.uv_px, mask)
    smask = np.array(ss.mask)
    smask[2] = False
    blind_s = StaticSamples(ss.camera_names, ss.uv_px, smask, ss.spread_px, ss.n_frames)
    with pytest.raises(CalibrationError, match="camera 'cam2' has no observations"):
        build_problem(session.rig, blind_s, blind, FRAME, L_MM)
    renamed = StaticSamples(('a', 'b', 'c', 'd'), ss.uv_px, ss.mask, ss.spread_px, ss.n_frames)
    with pytest.raises(ObservationError, match='static samples cameras'):
        build_problem(session.rig, renamed, ws, FRAME, L_MM)
    with pytest.raises(ConfigError, match='wand_length_mm must be > 0'):
        build_problem(session.rig, ss, ws, FRAME, -1.0)
