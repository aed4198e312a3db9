"""Normalized DLT, decomposition and the distortion estimate (paper eq. 1-5)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.geometry.dlt import (
    camera_from_projection,
    decompose_projection,
    dlt_resection,
    estimate_distortion,
)
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import make_rig


def test_dlt_recovers_noiseless_camera() -> None:
    rig = make_rig('paper4', np.random.default_rng(0), distortion=False, skew=True)
    X = THREE_AXIS_FRAME.markers_w_mm
    for cam in rig.cameras:
        P = dlt_resection(cam.project(X), X)
        K, R, t = decompose_projection(P)
        assert np.max(np.abs(K - cam.K) / np.abs(cam.K).max()) < 1e-6
        assert np.max(np.abs(R - cam.R_cw)) < 1e-6
        assert np.max(np.abs(t - cam.t_cw_mm) / np.linalg.norm(cam.t_cw_mm)) < 1e-6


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
