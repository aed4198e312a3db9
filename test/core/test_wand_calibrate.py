"""Tests of the wand-only pipeline and the world frame (mocap_calib.core.wand)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.geometry.camera import Rig, rotation_from_rvec
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.metrics import wand_length_errors
from mocap_calib.core.observations import Observations
from mocap_calib.core.refine.optimize import RefineConfig
from mocap_calib.core.samples import StaticSamples
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.core.wand import (
    WandOnlyConfig,
    align_to_static,
    calibrate_wand_only,
    refine_on_wand,
    similarity_to_points,
    transform_rig,
)
from mocap_calib.core.wand.start import WandInitConfig
from mocap_calib.lab.simulate import (
    SimConfig,
    SimSession,
    simulate_session,
    truth_static_samples,
    truth_wand_samples,
)


def _val_error(rig: Rig, session: SimSession) -> float:
    take = session.validation[0]
    w = truth_wand_samples(take)
    w = w.take(w.valid)
    X, ok = triangulate(
        rig.cameras, w.uv_px.reshape(-1, len(rig), 2), w.mask.reshape(-1, len(rig))
    )
    good = ok.reshape(-1, 2).all(axis=1)
    X = X.reshape(-1, 2, 3)[good]
    assert take.wand_length_mm is not None
    return float(np.mean(np.abs(np.linalg.norm(X[:, 1] - X[:, 0], axis=1) - take.wand_length_mm)))


@pytest.fixture(scope='module')
def paper4() -> SimSession:
    cfg = SimConfig(
        preset='paper4',
        static_frames=5,
        wand_frames=400,
        wand_stride=8,
        validation_frames=300,
        validation_lengths_mm=(390.0,),
    )
    return simulate_session(cfg, np.random.default_rng(11))


def test_wand_only_calibration_reaches_the_floor(paper4: SimSession) -> None:
    s = paper4
    sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
    cfg = WandOnlyConfig(init=WandInitConfig(max_frames=200))
    res = calibrate_wand_only(
        s.wand.observations, sizes, 250.03, np.random.default_rng(0), config=cfg
    )
    assert res.published, res.gates.summary()
    # world = the first camera's optical frame
    assert np.allclose(res.rig.cameras[0].R_cw, np.eye(3))
    assert np.allclose(res.rig.cameras[0].t_cw_mm, 0.0, atol=1e-9)
    assert res.world_frame['camera'] == 'cam0'
    f = np.array([c.K[0, 0] for c in res.rig.cameras])
    f_true = np.array([c.K[0, 0] for c in s.rig.cameras])
    assert np.all(np.abs(f / f_true - 1.0) < 0.01)
    # the validation wand (never seen by the calibration) at the rig's own scale
    floor = _val_error(s.rig, s)
    assert _val_error(res.rig, s) < 1.15 * floor
    # negative control: the start alone (no distortion, a shared focal) is far worse
    assert res.init is not None
    assert _val_error(res.init.rig, s) > 2.0 * floor


def test_static_reflections_and_ghosts_do_not_defeat_the_start(paper4: SimSession) -> None:
    """A static reflection in every camera makes every view 3 blobs and 2 % more ghosts
    come on top: the start leaves the static blobs out (the control without that is
    refused: no camera has two-blob views left)."""
    s = paper4
    obs = s.wand.observations
    rng = np.random.default_rng(3)
    frames = np.unique(obs.frame)
    names = obs.camera_names
    extra_f, extra_c, extra_uv = [], [], []
    for c in range(len(names)):
        spot = rng.uniform([50, 50], [1200, 950])  # one reflection per camera
        extra_f.append(frames)
        extra_c.append(np.full(frames.size, c))
        extra_uv.append(spot + rng.normal(0, 0.1, (frames.size, 2)))
        ghosts = frames[rng.random(frames.size) < 0.02]
        extra_f.append(ghosts)
        extra_c.append(np.full(ghosts.size, c))
        extra_uv.append(rng.uniform([0, 0], [1279, 1023], (ghosts.size, 2)))
    noisy = Observations.concatenate([
        obs,
        Observations(
            names, np.concatenate(extra_f), np.concatenate(extra_c),
            np.concatenate(extra_uv), np.full(sum(f.size for f in extra_f), -1),
        ),
    ]).sorted()  # fmt: skip
    sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
    cfg = WandOnlyConfig(init=WandInitConfig(max_frames=200))
    res = calibrate_wand_only(noisy, sizes, 250.03, np.random.default_rng(0), config=cfg)
    assert res.published, res.gates.summary()
    assert _val_error(res.rig, s) < 1.15 * _val_error(s.rig, s)
    with pytest.raises(CalibrationError, match='not connected'):
        calibrate_wand_only(
            noisy, sizes, 250.03, np.random.default_rng(0),
            config=WandOnlyConfig(init=WandInitConfig(max_frames=200), static_share=0.0),
        )  # fmt: skip


def test_similarity_and_transform_keep_every_image(paper4: SimSession) -> None:
    rig = paper4.rig
    rng = np.random.default_rng(3)
    R = rotation_from_rvec(rng.normal(0, 1, 3))
    T = rng.normal(0, 300, 3)
    moved = transform_rig(rig, 1.7, R, T)
    X = rng.uniform(-400, 400, (30, 3)) + [250.0, 350.0, 650.0]
    for a, b in zip(rig.cameras, moved.cameras, strict=True):
        assert np.allclose(a.project(X), b.project(1.7 * X @ R.T + T), atol=1e-6)
    s, R2, T2 = similarity_to_points(X, 1.7 * X @ R.T + T)
    assert s == pytest.approx(1.7)
    assert np.allclose(R2, R) and np.allclose(T2, T)


def test_a_static_frame_seen_later_sets_the_world(paper4: SimSession) -> None:
    rng = np.random.default_rng(5)
    R = rotation_from_rvec(rng.normal(0, 1, 3))
    # the rig in some other gauge and 0.2 % too large: what a wand-only rig looks like
    other = transform_rig(paper4.rig, 1.002, R, rng.normal(0, 500, 3))
    samples = truth_static_samples(paper4)
    out = align_to_static(other, samples, THREE_AXIS_FRAME)
    assert out.markers_used == THREE_AXIS_FRAME.n_markers
    assert out.scale == pytest.approx(1 / 1.002, rel=2e-4)
    for a, b in zip(paper4.rig.cameras, out.rig.cameras, strict=True):
        assert np.linalg.norm(a.center_w_mm - b.center_w_mm) < 2.0
    assert float(np.nanmax(out.residual_mm)) < 0.5


def test_a_static_frame_with_too_few_markers_is_refused(paper4: SimSession) -> None:
    samples = truth_static_samples(paper4)
    mask = np.zeros_like(samples.mask)
    mask[:, :2] = True
    few = StaticSamples(
        samples.camera_names, samples.uv_px, mask, samples.spread_px, samples.n_frames
    )
    with pytest.raises(CalibrationError, match='only 2 markers are seen by >= 2 cameras'):
        align_to_static(paper4.rig, few, THREE_AXIS_FRAME)


def test_a_telephoto_rig_converges_from_no_prior() -> None:
    cfg = SimConfig(
        preset='telephoto4', static_frames=1, wand_frames=200, wand_stride=8, validation_frames=0
    )
    s = simulate_session(cfg, np.random.default_rng(2))
    sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
    L = cfg.wand_length()
    res = calibrate_wand_only(
        s.wand.observations,
        sizes,
        L,
        np.random.default_rng(0),
        config=WandOnlyConfig(init=WandInitConfig(max_frames=200)),
    )
    assert res.published, res.gates.summary()
    ref = refine_on_wand(s.rig, res.wand, L, RefineConfig())

    def score(rig: Rig) -> float:
        err, _ = wand_length_errors(rig, res.wand, L)
        return float(np.std(L + err) / np.mean(L + err))

    assert score(res.rig) < 1.05 * score(ref.rig)
    f = np.array([c.K[0, 0] for c in res.rig.cameras])
    f_true = np.array([c.K[0, 0] for c in s.rig.cameras])
    # at ~3 degrees the views are nearly affine: focal length and depth trade against each
    # other (200 frames leave ~10 %), the wand score does not depend on it
    assert np.all(np.abs(f / f_true - 1.0) < 0.2)
