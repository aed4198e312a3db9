"""Normalized DLT, decomposition and the distortion estimate (paper eq. 1-5)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.geometry.dlt import (
    camera_from_projection,
    decompose_projection,
    dlt_resection,
    estimate_distortion,
    rq_decomposition,
)
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, make_rig, simulate_session, truth_static_samples


def test_dlt_recovers_noiseless_camera() -> None:
    rig = make_rig('paper4', np.random.default_rng(0), distortion=False, skew=True)
    X = THREE_AXIS_FRAME.markers_w_mm
    for cam in rig.cameras:
        P = dlt_resection(cam.project(X), X)
        K, R, t = decompose_projection(P)
        assert np.max(np.abs(K - cam.K) / np.abs(cam.K).max()) < 1e-6
        assert np.max(np.abs(R - cam.R_cw)) < 1e-6
        assert np.max(np.abs(t - cam.t_cw_mm) / np.linalg.norm(cam.t_cw_mm)) < 1e-6


def test_rq_equals_scipy_to_rounding() -> None:
    """numpy's flipped QR gives LAPACK gerqf's R and Q (scipy.linalg.rq), signs included."""
    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 4, 6):
        for _ in range(50):
            M = rng.standard_normal((n, n)) * 10.0 ** rng.uniform(-3, 4)
            R, Q = rq_decomposition(M)
            R_ref, Q_ref = scipy.linalg.rq(M)
            assert np.array_equal(R, np.triu(R))
            np.testing.assert_allclose(R, R_ref, rtol=0, atol=1e-13 * np.abs(M).max())
            np.testing.assert_allclose(Q, Q_ref, rtol=0, atol=1e-13)
            np.testing.assert_allclose(R @ Q, M, rtol=0, atol=1e-13 * np.abs(M).max())


def _scipy_decomposition(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """decompose_projection as it was, with scipy.linalg.rq: the reference."""
    Pm = -P if np.linalg.det(P[:, :3]) < 0 else P
    K, R = scipy.linalg.rq(Pm[:, :3])
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    scale = K[2, 2]
    return K / scale, R, np.linalg.solve(K / scale, Pm[:, 3] / scale)


@pytest.mark.parametrize('preset', ['paper4', 'ring8', 'room16'])
def test_decomposition_of_the_presets_dlts_equals_scipy_rq(preset: str) -> None:
    session = simulate_session(
        SimConfig(preset=preset, wand_frames=10, validation_frames=0), np.random.default_rng(1)
    )
    samples = truth_static_samples(session)
    X = session.config.static_object.markers_w_mm
    for c, cam in enumerate(session.rig.cameras):
        P = dlt_resection(samples.uv_px[c], X, camera=cam.name)
        for sign in (1.0, -1.0):
            got = decompose_projection(sign * P)
            ref = _scipy_decomposition(sign * P)
            np.testing.assert_allclose(got[0], ref[0], rtol=0, atol=1e-12 * np.abs(ref[0]).max())
            np.testing.assert_allclose(got[1], ref[1], rtol=0, atol=1e-13)
            np.testing.assert_allclose(got[2], ref[2], rtol=0, atol=1e-12 * np.abs(ref[2]).max())


@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_decomposition_sign_fixes(sign: float) -> None:
    cam = make_rig('ring8', np.random.default_rng(1), distortion=False).cameras[3]
    K, R, t = decompose_projection(sign * 7.5 * cam.projection)
    assert K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == pytest.approx(1.0)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(K, cam.K) and np.allclose(R, cam.R_cw) and np.allclose(t, cam.t_cw_mm)


def test_dlt_error_paths() -> None:
    X = THREE_AXIS_FRAME.markers_w_mm
    with pytest.raises(CalibrationError, match="camera 'c1': DLT needs >= 6"):
        dlt_resection(np.zeros((5, 2)), X[:5], camera='c1')
    planar = X.copy()
    planar[:, 2] = 0.0
    cam = make_rig('paper4', np.random.default_rng(0), distortion=False).cameras[0]
    with pytest.raises(CalibrationError, match='degenerate'):
        dlt_resection(cam.project(planar), planar, camera='c2')


def test_distortion_estimate_recovers_coefficients() -> None:
    rng = np.random.default_rng(4)
    cam = make_rig('paper4', rng).cameras[0]
    X = rng.uniform([-300, -300, 0], [900, 1000, 900], (300, 3))
    dist = estimate_distortion(cam.project(X), X, cam.K, cam.R_cw, cam.t_cw_mm)
    # Linearised in the ideal coordinates: accurate to second order in the distortion.
    assert np.allclose(dist[:4], cam.dist[:4], atol=2e-3)
    linear = camera_from_projection(cam.projection, name='x', width_px=1280, height_px=1024)
    assert np.allclose(linear.K, cam.K)
