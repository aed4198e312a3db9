"""The compiled wand reprojection (core.refine.kernels) against the numpy reference.

``projection.COMPILED`` switches :func:`project_wand` between the numba kernel and
:func:`project_points`; the pixels and both Jacobian blocks must agree to rounding, for
every free-parameter set, and a refinement through either must give the same rig.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.refine import projection
from mocap_calib.core.refine.config import RefineConfig
from mocap_calib.core.refine.cost import jacobian, residuals
from mocap_calib.core.refine.optimize import refine
from mocap_calib.core.refine.parameters import (
    CameraModel,
    CostTerms,
    camera_params_from_rig,
    full_camera_params,
)
from mocap_calib.core.refine.problem import build_problem
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import (
    SimConfig,
    SimSession,
    dlt_rig,
    simulate_session,
    truth_static_samples,
    truth_wand_samples,
)

L_MM = 250.03


@pytest.fixture(scope='module')
def session() -> SimSession:
    cfg = SimConfig(preset='paper4', wand_frames=60, validation_frames=0, noise_px=0.15)
    return simulate_session(cfg, np.random.default_rng(5))


def _both(fn):  # type: ignore[no-untyped-def]
    before = projection.COMPILED
    try:
        projection.COMPILED = True
        a = fn()
        projection.COMPILED = False
        b = fn()
    finally:
        projection.COMPILED = before
    return a, b


@pytest.mark.parametrize(
    'fixed',
    [frozenset(), frozenset({'skew'}), frozenset({'skew', 'k3', 'p1', 'p2'})],
    ids=['all-free', 'no-skew', 'radial-only'],
)
def test_project_wand_equals_reference(session: SimSession, fixed: frozenset[str]) -> None:
    rig = session.rig
    cp = camera_params_from_rig(rig)
    cp[:, 4] = 1.5  # a skew, so its column is exercised
    rng = np.random.default_rng(2)
    n = 500
    cam = rng.integers(0, len(rig), n)
    pts = rng.normal(0.0, 300.0, (n // 2, 3)) + np.array([0.0, 0.0, 100.0])
    pt = rng.integers(0, pts.shape[0], n)
    free = CameraModel(fixed=fixed).free_index
    (uv_c, jc_c, jx_c), (uv_r, jc_r, jx_r) = _both(
        lambda: projection.project_wand(cp, cam, pt, pts, free)
    )
    assert jc_c.shape == (n, 2, free.size) and jc_c.flags.c_contiguous
    np.testing.assert_allclose(uv_c, uv_r, rtol=0, atol=1e-9)
    scale = np.max(np.abs(jc_r), axis=(0, 1))
    np.testing.assert_allclose(jc_c / scale, jc_r / scale, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jx_c, jx_r, rtol=1e-12, atol=1e-15)
    (uv2, jc2, jx2), _ = _both(
        lambda: projection.project_wand(cp, cam, pt, pts, free, with_jacobian=False)
    )
    np.testing.assert_array_equal(uv2, uv_c)
    assert jc2.shape[0] == 0 and jx2.shape[0] == 0


def test_cost_jacobian_equals_reference(session: SimSession) -> None:
    ss = truth_static_samples(session)
    problem, x0 = build_problem(
        dlt_rig(session, ss),
        ss,
        truth_wand_samples(session.wand),
        THREE_AXIS_FRAME,
        L_MM,
        terms=CostTerms.COMPREHENSIVE,
    )
    (r_c, jac_c), (r_r, jac_r) = _both(lambda: jacobian(x0, problem))
    np.testing.assert_allclose(r_c, r_r, rtol=0, atol=1e-9)
    np.testing.assert_allclose(jac_c.wand_reproj_pt, jac_r.wand_reproj_pt, rtol=1e-12, atol=1e-15)
    scale = np.max(np.abs(jac_r.wand_reproj_cam), axis=(0, 1))
    np.testing.assert_allclose(
        jac_c.wand_reproj_cam / scale, jac_r.wand_reproj_cam / scale, rtol=0, atol=1e-12
    )
    rr_c, rr_r = _both(lambda: residuals(x0, problem))
    np.testing.assert_allclose(rr_c, rr_r, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(rr_c, r_c)


def test_refinement_equals_reference(session: SimSession) -> None:
    ss = truth_static_samples(session)
    args = (
        dlt_rig(session, ss),
        ss,
        truth_wand_samples(session.wand),
        THREE_AXIS_FRAME,
        L_MM,
    )
    cfg = RefineConfig()
    out_c, out_r = _both(lambda: refine(*args, method='airls', config=cfg))
    assert out_c.iterations == out_r.iterations
    # the same minimum to the solver's tolerance (ftol 1e-6: rounding moves where it
    # stops): the two rigs project the scene's points to the same pixels
    pts = session.wand.points_w_mm.reshape(-1, 3)
    for a, b in zip(out_c.rig.cameras, out_r.rig.cameras, strict=True):
        np.testing.assert_allclose(a.project(pts), b.project(pts), rtol=0, atol=1e-4)
        np.testing.assert_allclose(a.center_w_mm, b.center_w_mm, rtol=0, atol=1e-3)


@pytest.mark.parametrize('chunk', [1024, 16], ids=['one-chunk', 'chunks-of-16'])
def test_schur_blocks_equal_reference(
    session: SimSession, chunk: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mocap_calib.core.refine import lm

    monkeypatch.setattr(lm, '_CHUNK_FRAMES', chunk)
    ss = truth_static_samples(session)
    problem, x0 = build_problem(
        dlt_rig(session, ss), ss, truth_wand_samples(session.wand), THREE_AXIS_FRAME, L_MM
    )
    r, jac = jacobian(x0, problem)
    sw = np.random.default_rng(4).uniform(0.5, 1.5, r.size)  # AIRLS-like row weights
    ridge = np.full(problem.n_camera_params, 1e-3)
    rw = np.concatenate([sw * r, np.zeros(problem.n_camera_params)])
    pattern = lm.SchurPattern.of(problem)
    assert pattern.frame_edges.size - 1 == -(-problem.n_frames // chunk)
    v = np.random.default_rng(6).normal(size=problem.n_params)  # a step for J v
    before = lm.COMPILED
    out = {}
    try:
        for compiled in (True, False):
            lm.COMPILED = compiled
            system = lm.SchurSystem(problem, jac, sw, ridge, rw, pattern)
            out[compiled] = (system.gradient, system.solve(1e-3), system.jv(v))
    finally:
        lm.COMPILED = before
    # the points' gradient summed in the same order (equal to the bit), the cameras' in
    # observation order against numpy's GEMM per camera (rounding)
    nc = problem.n_camera_params
    g_c, g_r = out[True][0], out[False][0]
    np.testing.assert_array_equal(g_c[nc:], g_r[nc:])
    np.testing.assert_allclose(g_c[:nc], g_r[:nc], rtol=0, atol=1e-13 * float(np.max(np.abs(g_r))))
    jv_c, jv_r = out[True][2], out[False][2]
    assert jv_c.shape == jv_r.shape == rw.shape
    np.testing.assert_allclose(jv_c, jv_r, rtol=0, atol=1e-12 * float(np.max(np.abs(jv_r))))
    step_c, step_r = out[True][1], out[False][1]
    assert step_c is not None and step_r is not None
    np.testing.assert_allclose(step_c, step_r, rtol=0, atol=1e-9 * float(np.max(np.abs(step_r))))


def test_schur_step_refuses_a_non_finite_point_block(session: SimSession) -> None:
    """A point block that is not positive definite (here NaN) gives no step (the LM loop
    then raises the damping) in the compiled path as in the reference."""
    from mocap_calib.core.refine import lm
    from mocap_calib.core.refine.cost import Jacobian

    ss = truth_static_samples(session)
    problem, x0 = build_problem(
        dlt_rig(session, ss), ss, truth_wand_samples(session.wand), THREE_AXIS_FRAME, L_MM
    )
    r, jac = jacobian(x0, problem)
    jp = jac.wand_reproj_pt.copy()
    jp[np.flatnonzero(problem.w_pt_idx // 2 == 7)] = np.nan
    bad = Jacobian(
        static=jac.static,
        wand_length=jac.wand_length,
        wand_reproj_cam=jac.wand_reproj_cam,
        wand_reproj_pt=jp,
    )
    sw = np.ones(r.size)
    ridge = np.full(problem.n_camera_params, 1e-3)
    rw = np.concatenate([r, np.zeros(problem.n_camera_params)])
    before = lm.COMPILED
    try:
        for compiled in (True, False):
            lm.COMPILED = compiled
            assert lm.SchurSystem(problem, bad, sw, ridge, rw).solve(1e-3) is None
            assert lm.SchurSystem(problem, jac, sw, ridge, rw).solve(1e-3) is not None
    finally:
        lm.COMPILED = before


def test_static_triangulation_equals_reference(session: SimSession) -> None:
    """The compiled Gauss-Newton (static_kernels) against the numpy loop: the markers, the
    derivative and the residuals at the converged markers, from cameras off the DLT's (so
    it takes several steps) and with one marker left out (it stays NaN)."""
    import dataclasses

    ss = truth_static_samples(session)
    problem, x0 = build_problem(
        dlt_rig(session, ss), ss, truth_wand_samples(session.wand), THREE_AXIS_FRAME, L_MM
    )
    used = problem.marker_used.copy()
    used[int(np.flatnonzero(used)[-1])] = False
    problem = dataclasses.replace(problem, marker_used=used)
    cp = full_camera_params(x0, problem)
    cp[:, 13:16] += np.random.default_rng(3).normal(0.0, 2.0, (cp.shape[0], 3))
    cp[:, 5] += 0.01
    out_c, out_r = _both(lambda: projection._static_triangulation(cp, problem, with_jacobian=True))
    X_c, X_r = out_c[0], out_r[0]
    assert np.array_equal(np.isnan(X_c), ~used[:, None].repeat(3, axis=1))
    np.testing.assert_array_equal(np.isnan(X_c), np.isnan(X_r))
    np.testing.assert_allclose(X_c, X_r, rtol=0, atol=1e-9)
    for a, b in zip(out_c[1:], out_r[1:], strict=True):
        scale = max(float(np.nanmax(np.abs(b))), 1e-300)
        np.testing.assert_allclose(a / scale, b / scale, rtol=0, atol=1e-9)


def test_refinement_calls_the_warmed_static_kernels(session: SimSession) -> None:
    """The static kernels as the refinement calls them (a frozen problem: its marker_used
    read-only) have the types static_kernels.warm() compiles (./run setup): a read-only
    bool array is another numba type, and a user's first calibration compiled both
    kernels again (the first ./run calibrate's optimisation 23 s against 2.5 s after)."""
    if not projection.COMPILED:
        pytest.skip('MOCAP_CALIB_NUMBA=0: the numpy path')
    from mocap_calib.core import compiled
    from mocap_calib.core.refine import static_kernels

    static_kernels.warm()
    kernels = (static_kernels.static_gn_rows, static_kernels.implicit_rows)

    def compiles() -> object:
        """The JIT's signatures, or the calls the extension's entries did not fit."""
        if compiled.status().path == 'aot':
            return set(compiled.status().fallbacks)
        return [set(k.signatures) for k in kernels]

    warmed = compiles()
    ss = truth_static_samples(session)
    problem, x0 = build_problem(
        dlt_rig(session, ss), ss, truth_wand_samples(session.wand), THREE_AXIS_FRAME, L_MM
    )
    problem.marker_used.flags.writeable = False  # as a frozen problem holds it
    cp = full_camera_params(x0, problem)
    X = projection._static_triangulation(cp, problem, with_jacobian=False)[0]
    projection._implicit_derivative(cp, problem, X, projection._rotations(cp[:, 10:13]))
    assert compiles() == warmed


def test_implicit_derivative_equals_reference(session: SimSession) -> None:
    """The compiled implicit derivative (static_kernels.implicit_rows) against the numpy
    differences, with a marker left out (its rows NaN in both), at a distorted rotated rig;
    and both against re-triangulating with one camera parameter moved (central
    differences of the converged markers themselves: the derivative is dX/dtheta)."""
    import dataclasses

    ss = truth_static_samples(session)
    problem, x0 = build_problem(
        dlt_rig(session, ss), ss, truth_wand_samples(session.wand), THREE_AXIS_FRAME, L_MM
    )
    used = problem.marker_used.copy()
    gone = int(np.flatnonzero(used)[0])
    used[gone] = False
    problem = dataclasses.replace(problem, marker_used=used)
    cp = full_camera_params(x0, problem)
    cp[:, 5] += 0.02
    cp[:, 10:13] += np.random.default_rng(4).normal(0.0, 0.01, (cp.shape[0], 3))
    X = projection._static_triangulation(cp, problem, with_jacobian=False)[0]
    rot = projection._rotations(cp[:, 10:13])
    d_c, d_r = _both(lambda: projection._implicit_derivative(cp, problem, X, rot))
    lost = problem.s_pt_idx == gone
    assert np.all(np.isnan(d_c[lost])) and np.all(np.isnan(d_r[lost]))
    assert np.all(np.isfinite(d_c[~lost]))
    # both are central differences: they agree to their rounding, ~1e-10 of a column's
    # largest entry, ~1e-6 for k2 and k3 (h = 1e-6 on terms of order r^4, r^6)
    scale = np.max(np.abs(d_r[~lost]), axis=(0, 1))  # per parameter
    np.testing.assert_allclose(d_c[~lost] / scale, d_r[~lost] / scale, rtol=0, atol=1e-5)
    assert float(np.median(np.abs(d_c[~lost] - d_r[~lost]) / scale)) < 1e-9
    # against the triangulation itself: camera 1's fx, k1, rx and tz moved by +-eps
    o = int(np.flatnonzero((problem.s_cam_idx == 1) & ~lost)[0])
    j = int(problem.s_pt_idx[o])
    for k in (0, 5, 10, 15):
        eps = 1e-5 * abs(cp[1, k]) if k in (0, 15) else 1e-6
        moved = []
        for sign in (1.0, -1.0):
            cpk = cp.copy()
            cpk[1, k] += sign * eps
            moved.append(projection._static_triangulation(cpk, problem, with_jacobian=False)[0])
        fd = (moved[0][j] - moved[1][j]) / (2 * eps)
        err = float(np.max(np.abs(d_c[o, :, k] - fd)))
        assert err < 1e-6 * float(np.max(np.abs(fd))), (k, d_c[o, :, k], fd)


def test_rotations_equal_reference() -> None:
    """The compiled rotations and their derivatives (static_kernels.rotation_rows) against
    the numpy Rodrigues formula, for general, near-pi, tiny and zero rotation vectors (the
    last two on the ``[e_i]x`` branch), and the derivative against central differences."""
    rng = np.random.default_rng(7)
    rvecs = np.concatenate(
        [rng.normal(0.0, 0.8, (6, 3)), [[0.0, 3.1, 0.05], [1e-12, 0.0, 0.0], [0.0, 0.0, 0.0]]]
    )
    (R_c, dR_c), (R_r, dR_r) = _both(lambda: projection._rotations(rvecs))
    np.testing.assert_allclose(R_c, R_r, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dR_c, dR_r, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(dR_c[-1, 0], [[0, 0, 0], [0, 0, -1], [0, 1, 0]])
    h = 1e-6
    for i, e in enumerate(np.eye(3)):
        plus = projection._rotations(rvecs[:6] + h * e)[0]
        minus = projection._rotations(rvecs[:6] - h * e)[0]
        np.testing.assert_allclose(dR_c[:6, i], (plus - minus) / (2 * h), rtol=0, atol=1e-8)
