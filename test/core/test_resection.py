"""Nonlinear resection on a static target: DLT start, zero skew, cross-validation."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.static.resection import (
    ResectionConfig,
    check_resection_points,
    cross_validated_rms_px,
    dlt_camera,
    refine_resection,
    resect_camera,
)
from mocap_calib.lab.sim_target import simulate_static_target, stepped_plate

_TARGET = stepped_plate(10, 10)  # 100 points: fast, still far above the 20-point minimum


def _one_camera(seed: int = 3, fov_deg: float = 50.0):  # type: ignore[no-untyped-def]
    s = simulate_static_target(
        np.random.default_rng(seed), target=_TARGET, cameras=1, fov_deg=fov_deg
    )
    rows = s.observations.for_camera(0)
    return s.truth.cameras[0], rows.uv_px, _TARGET.markers_w_mm[rows.label]


def test_refinement_from_the_dlt_reaches_the_optimum_of_the_true_start() -> None:
    truth, uv, X = _one_camera()
    cam, res = resect_camera(uv, X, name='cam0', width_px=1280, height_px=1024)
    assert res is not None and res.points == 100
    ref = refine_resection(truth, uv, X, from_dlt=False).camera
    assert cam.K[0, 1] == 0.0  # zero skew, whatever the DLT had
    assert np.allclose(cam.K, ref.K, rtol=1e-5, atol=1e-3)
    assert np.allclose(cam.dist, ref.dist, atol=1e-5)
    assert np.allclose(cam.center_w_mm, ref.center_w_mm, atol=1e-3)
    assert res.rms_px < 0.25 < res.start_rms_px  # the DLT has no distortion: ~1 px
    assert abs(cam.K[0, 0] - truth.K[0, 0]) < 0.01 * truth.K[0, 0]


def test_cross_validation_prefers_the_refinement_to_the_dlt_and_to_a_pinhole() -> None:
    _, uv, X = _one_camera()

    def dlt(u, p):  # type: ignore[no-untyped-def]
        return dlt_camera(u, p, name='cam0', width_px=1280, height_px=1024)

    def refined(u, p):  # type: ignore[no-untyped-def]
        return resect_camera(u, p, name='cam0', width_px=1280, height_px=1024)[0]

    cv_dlt = cross_validated_rms_px(dlt, uv, X)
    cv_ref = cross_validated_rms_px(refined, uv, X)
    assert cv_ref < 0.3 < cv_dlt
    # negative control: the same resection without distortion terms fits far worse
    no_dist = ResectionConfig(fixed=frozenset({'k1', 'k2', 'p1', 'p2', 'k3'}))

    def pinhole(u, p):  # type: ignore[no-untyped-def]
        return refine_resection(dlt(u, p), u, p, config=no_dist).camera

    assert cross_validated_rms_px(pinhole, uv, X) > 2 * cv_ref


def test_few_points_stay_dlt_and_the_refinement_refuses_them() -> None:
    _, uv, X = _one_camera()
    cam, res = resect_camera(
        uv[:12], X[:12] + [[0, 0, 0]], name='c', width_px=1280, height_px=1024
    )
    assert res is None
    with pytest.raises(CalibrationError, match="camera 'c': 12 static-object points.*>= 20"):
        refine_resection(cam, uv[:12], X[:12])


def test_dlt_refuses_too_few_or_coplanar_points_naming_the_camera() -> None:
    _, uv, X = _one_camera()
    with pytest.raises(CalibrationError, match="camera 'cam7': saw 5 static-object points"):
        check_resection_points(X[:5], camera='cam7')
    flat = X[X[:, 2] == 0.0]  # one step of the plate: a plane
    assert flat.shape[0] >= 20
    with pytest.raises(CalibrationError, match="camera 'cam7': the .* points it saw are coplanar"):
        dlt_camera(uv[: flat.shape[0]], flat, name='cam7', width_px=1280, height_px=1024)


def test_configuration_errors() -> None:
    with pytest.raises(ConfigError, match=r"unknown fixed parameters \['skew'\]"):
        ResectionConfig(fixed=frozenset({'skew'}))
    with pytest.raises(ConfigError, match='max_evaluations must be >= 1'):
        ResectionConfig(max_evaluations=0)
    _, uv, X = _one_camera()
    with pytest.raises(ConfigError, match='folds must be in 2..100, got 1'):
        cross_validated_rms_px(
            lambda u, p: dlt_camera(u, p, name='c', width_px=1, height_px=1), uv, X, folds=1
        )


def test_fixed_parameters_keep_their_start_value() -> None:
    truth, uv, X = _one_camera()
    res = refine_resection(
        truth,
        uv,
        X,
        from_dlt=False,
        config=ResectionConfig(fixed=frozenset({'k3', 'p1', 'p2', 'cx'})),
    )
    assert res.camera.dist[2:].tolist() == truth.dist[2:].tolist()
    assert res.camera.K[0, 2] == truth.K[0, 2]


def test_the_static_stage_refines_a_target_and_cross_validates_it() -> None:
    from mocap_calib.core.static.calibrate import StaticConfig, calibrate_static
    from mocap_calib.core.static.resection import cross_validate_cameras

    s = simulate_static_target(np.random.default_rng(4), target=_TARGET, cameras=2, fov_deg=50.0)
    sizes = [s.image_size_px] * 2
    static = calibrate_static(s.observations, _TARGET, sizes)
    assert [r.points for r in static.resections if r is not None] == [100, 98]
    assert all(c.K[0, 1] == 0.0 and np.any(c.dist) for c in static.rig.cameras)
    dlt_only = calibrate_static(
        s.observations, _TARGET, sizes, config=StaticConfig(refine_min_points=0)
    )
    assert dlt_only.resections == (None, None)
    assert (
        static.errors['static_reprojection'].mean
        < 0.5 * dlt_only.errors['static_reprojection'].mean
    )
    cv = cross_validate_cameras(
        static.rig.cameras, static.samples.uv_px, static.samples.mask, _TARGET.markers_w_mm
    )
    assert [c.camera for c in cv] == ['cam0', 'cam1']
    assert all(c.refined_px < 0.3 < c.dlt_px for c in cv)
    with pytest.raises(ConfigError, match='refine_min_points must be 0 .DLT only. or >= 20'):
        StaticConfig(refine_min_points=10)


def test_the_static_stage_names_a_camera_with_coplanar_points() -> None:
    from mocap_calib.core.static.calibrate import calibrate_static

    s = simulate_static_target(np.random.default_rng(4), target=_TARGET, cameras=2, fov_deg=50.0)
    obs = s.observations
    flat = _TARGET.markers_w_mm[obs.label][:, 2] == 0.0  # cam1 sees one plate step only
    keep = (obs.cam_idx == 0) | flat
    with pytest.raises(
        CalibrationError, match="camera 'cam1': the 30 static-object points it saw are coplanar"
    ):
        calibrate_static(obs.take(keep), _TARGET, [s.image_size_px] * 2)
