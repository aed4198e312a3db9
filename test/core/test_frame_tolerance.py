"""The static frame's definition tolerance (``RefineConfig.frame_tolerance_mm``): the
variance it adds to eq. 10-13, the calibration of a mis-built frame, config errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.refine.cost import residuals
from mocap_calib.core.refine.optimize import (
    RefineConfig,
    frame_tolerance_variance,
    noise_weights,
    refine,
)
from mocap_calib.core.refine.parameters import CostTerms
from mocap_calib.core.refine.problem import build_problem
from mocap_calib.core.refine.projection import axis_angles
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.scenarios import Scenario, simulate_scenario
from mocap_calib.lab.simulate import (
    SimConfig,
    SimSession,
    SimTake,
    dlt_rig,
    truth_static_samples,
)

FRAME = THREE_AXIS_FRAME
L_MM = 250.03
GEOMETRY = CostTerms.THREE_D | CostTerms.DISTANCE | CostTerms.ANGLE


@pytest.fixture(scope='module')
def data() -> tuple[SimSession, StaticSamples, WandSamples, Rig]:
    # bench_gates' good-00 (--quick, seed 5000): paper4 at 0.1 px, where a mis-built frame
    # pulls the four cameras off (README, What the frame-scale gate measures)
    sim = SimConfig(
        preset='paper4', noise_px=0.1, dropout=0.0, ghost_rate=0.0, wand_frames=400,
        wand_stride=1, validation_frames=300,
    )  # fmt: skip
    session = simulate_scenario(
        Scenario(sim=sim, trajectory='tumble'), np.random.default_rng(5000)
    )
    ss = truth_static_samples(session)
    return session, ss, _wand(session.wand, len(session.rig)), dlt_rig(session, ss)


def _wand(take: SimTake, n_cams: int) -> WandSamples:
    """The take's two wand markers labelled by the truth (the frame's markers in view left
    out), the frames where both are seen."""
    obs = take.observations
    uv = np.zeros((take.points_w_mm.shape[0], 2, n_cams, 2))
    mask = np.zeros(uv.shape[:3], dtype=bool)
    ok = (take.truth_marker >= 0) & (take.truth_marker < 2)
    uv[obs.frame[ok], take.truth_marker[ok], obs.cam_idx[ok]] = obs.uv_px[ok]
    mask[obs.frame[ok], take.truth_marker[ok], obs.cam_idx[ok]] = True
    w = WandSamples(obs.camera_names, np.arange(uv.shape[0]), uv, mask)
    return w.take(w.valid)


def _validation_mm(rig: Rig, session: SimSession) -> float:
    """Mean |wand-length error| of the validation takes triangulated with ``rig``, mm."""
    errs = []
    for take in session.validation:
        w = _wand(take, len(rig))
        X, _ = triangulate(
            rig.cameras, w.uv_px.reshape(-1, len(rig), 2), w.mask.reshape(-1, len(rig))
        )
        X = X.reshape(-1, 2, 3)
        errs.append(np.abs(np.linalg.norm(X[:, 1] - X[:, 0], axis=1) - take.wand_length_mm))
    return float(np.mean(np.concatenate(errs)))


def test_variance_is_the_first_order_propagation_of_the_marker_tolerance(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """tol^2 per 3D coordinate, 2 tol^2 per distance, and per angle the sum of squares of
    its derivatives by every marker coordinate (central differences) times tol^2, deg^2."""
    _, ss, ws, rig0 = data
    problem, _ = build_problem(rig0, ss, ws.take(np.arange(30)), FRAME, L_MM, terms=GEOMETRY)
    tol = 0.07
    var = frame_tolerance_variance(problem, tol)
    used = int(np.count_nonzero(problem.marker_used))
    np.testing.assert_array_equal(var[CostTerms.THREE_D], np.full(used, tol**2))
    np.testing.assert_array_equal(
        var[CostTerms.DISTANCE], np.full(len(problem.pair_idx), 2 * tol**2)
    )
    X = problem.markers_true_w_mm
    h = 1e-4
    grad_sq = np.zeros(len(problem.angle_idx))
    for m in range(X.shape[0]):
        for c in range(3):
            dx = np.zeros_like(X)
            dx[m, c] = h
            plus = axis_angles(X + dx, problem.angle_idx)[0]
            minus = axis_angles(X - dx, problem.angle_idx)[0]
            grad_sq += (np.rad2deg(plus - minus) / (2 * h)) ** 2
    np.testing.assert_allclose(var[CostTerms.ANGLE], tol**2 * grad_sq, rtol=1e-6)
    assert np.all(var[CostTerms.ANGLE] > 0)


def test_noise_weights_add_the_tolerance_to_the_frame_terms_only(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    _, ss, ws, rig0 = data
    terms = GEOMETRY | CostTerms.STATIC_REPROJECTION | CostTerms.WAND_LENGTH
    problem, x0 = build_problem(rig0, ss, ws.take(np.arange(40)), FRAME, L_MM, terms=terms)
    r = residuals(x0, problem)
    w0, s0 = noise_weights(problem, r, outlier_factor=6.0)
    w1, s1 = noise_weights(problem, r, outlier_factor=6.0, frame_tolerance_mm=0.1)
    n3 = 3 * int(np.count_nonzero(problem.marker_used))
    n_geom = n3 + len(problem.pair_idx) + len(problem.angle_idx)
    # the 3D term: 1 / sqrt(sigma^2 + tol^2) with the same sigma
    np.testing.assert_allclose(w1[:n3], 1.0 / np.sqrt(w0[:n3] ** -2.0 + 0.01), rtol=1e-12)
    assert np.all(w1[:n_geom] < w0[:n_geom])
    np.testing.assert_array_equal(w1[n_geom:], w0[n_geom:])  # reprojection, wand length
    assert 'frame tolerance 0.1 mm' in s1 and 'frame tolerance' not in s0


def test_a_stated_tolerance_moves_a_mis_built_frame_calibration_toward_the_truth(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """A frame whose markers are 0.1 mm off their definition (two seeded draws): told that
    tolerance, the refinement follows the wrong definition less, and the validation takes'
    wand-length error comes closer to the true rig's (measured: 2.34x and 2.32x the floor
    without, 1.73x and 1.65x with; bench_frame_scale's larger-take ratio 4.10 / 3.78 ->
    2.71 / 2.45)."""
    session, ss, ws, rig0 = data
    floor = _validation_mm(session.rig, session)
    frame = session.config.static_object
    for draw in range(2):
        rng = np.random.default_rng(100 + draw)
        told = replace(frame, markers_w_mm=frame.markers_w_mm + rng.normal(0, 0.1, (7, 3)))
        plain = refine(rig0, ss, ws, told, L_MM)
        tolerant = refine(rig0, ss, ws, told, L_MM, config=RefineConfig(frame_tolerance_mm=0.1))
        e_plain = _validation_mm(plain.rig, session) / floor
        e_tol = _validation_mm(tolerant.rig, session) / floor
        assert e_tol < 0.8 * e_plain, (draw, e_tol, e_plain)
        assert 'frame tolerance 0.1 mm' in tolerant.message
        assert 'frame tolerance' not in plain.message


@pytest.mark.parametrize(
    ('data_in', 'message'),
    [
        (
            {'frame_tolerance_mm': -0.05},
            r'refine.frame_tolerance_mm must be finite and >= 0, got -0.05',
        ),
        ({'frame_tolerance_mm': '0.1'}, r"refine.frame_tolerance_mm must be a number, got '0.1'"),
        ({'frame_tolerance_mm': float('nan')}, r'refine.frame_tolerance_mm must be finite'),
    ],
)
def test_config_errors_name_the_key(data_in: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        RefineConfig.from_mapping(data_in)


def test_config_reads_the_tolerance() -> None:
    assert RefineConfig.from_mapping({'frame_tolerance_mm': 0.05}).frame_tolerance_mm == 0.05
    assert RefineConfig().frame_tolerance_mm == 0.0
