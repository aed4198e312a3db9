"""The two-segment pose test (core/stability.py) names a camera bumped mid-take."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.pipeline import PipelineConfig, refine_stage
from mocap_calib.core.samples import WandSamples
from mocap_calib.core.stability import camera_motion, without_moved
from mocap_calib.lab.scenarios import Scenario, simulate_scenario
from mocap_calib.lab.simulate import SimConfig, dlt_rig, truth_static_samples, truth_wand_samples

SIM = SimConfig(
    preset='ring8',
    noise_px=0.15,
    dropout=0.0,
    ghost_rate=0.0,
    wand_frames=300,
    wand_stride=4,
    validation_frames=0,
    validation_lengths_mm=(),
)


@pytest.mark.parametrize(('fault', 'amount'), [('bump_deg', 0.1), ('bump_mm', 2.0)])
def test_a_camera_bumped_mid_take_stands_out(fault: str, amount: float) -> None:
    sc = Scenario(sim=SIM, fault=fault, amount=amount, camera=3, frame_in_wand_take=False)
    s = simulate_scenario(sc, np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    motion = camera_motion(s.rig, w.take(w.valid))
    d2 = np.array([m.d2 for m in motion])
    assert int(np.argmax(d2)) == 3
    assert d2[3] > 100.0
    assert motion[3].frame > 0


def test_without_a_bump_no_camera_stands_out() -> None:
    s = simulate_scenario(Scenario(sim=SIM, frame_in_wand_take=False), np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    motion = camera_motion(s.rig, w.take(w.valid))
    assert max(m.d2 for m in motion) < 40.0
    assert all(m.rotation_deg < 0.05 for m in motion)


@pytest.mark.parametrize(('fault', 'amount'), [('bump_deg', 0.1), ('bump_mm', 2.0)])
def test_only_the_bumped_camera_is_named(fault: str, amount: float) -> None:
    """The others are tested again with the moved camera held out of their points'
    triangulation: its error no longer spreads to them (#15)."""
    sc = Scenario(sim=SIM, fault=fault, amount=amount, camera=3, frame_in_wand_take=False)
    s = simulate_scenario(sc, np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    once = camera_motion(s.rig, w)
    held = camera_motion(s.rig, w, limit=100.0)
    assert held[3].d2 == once[3].d2 > 100.0
    assert held[3].held == ()
    innocent = [m for c, m in enumerate(held) if c != 3]
    assert all(m.held == ('cam3',) for m in innocent)
    # one pass: 54-755 (0.1 degree), 21-119 (2 mm); held out: 3-8
    assert max(m.d2 for m in innocent) < 40.0


def test_without_a_bump_the_limit_changes_nothing() -> None:
    s = simulate_scenario(Scenario(sim=SIM, frame_in_wand_take=False), np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    assert camera_motion(s.rig, w, limit=100.0) == camera_motion(s.rig, w)


def test_the_others_are_tested_on_a_rig_refitted_without_the_moved_camera() -> None:
    """A rig refined on a bumped camera's two poses takes a share of the move into the
    other cameras; their d2 grew with the sample count (bench_gates' bump 2 mm paper4 at
    1000 wand frames named all four cameras). The gates refine again without the moved
    camera's later samples, and the others' d2 is that of the chi-square null (#15)."""
    sim = SimConfig(
        preset='paper4',
        noise_px=0.1,
        dropout=0.03,
        ghost_rate=0.01,
        wand_frames=1000,
        validation_frames=0,
        validation_lengths_mm=(),
    )
    sc = Scenario(sim=sim, fault='bump_mm', amount=2.0, camera=0, frame_in_wand_take=False)
    s = simulate_scenario(sc, np.random.default_rng(105))
    ss = truth_static_samples(s)
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    length = float(s.wand.wand_length_mm or 0.0)
    obj = s.config.static_object
    _, report = refine_stage(dlt_rig(s, ss), ss, w, obj, length, PipelineConfig())
    d2 = {r.camera: r.value for r in report.results if r.name == 'max_camera_motion_d2'}
    failed = {r.camera for r in report.failures if r.name == 'max_camera_motion_d2'}
    assert failed == {'cam0'} and d2['cam0'] > 1000.0
    # on the rig refined with cam0: 43-59; refitted without cam0 after its move: 3-4
    assert max(d2[n] for n in ('cam1', 'cam2', 'cam3')) < 20.0


def test_without_moved_drops_the_later_samples_of_the_moved_camera_only() -> None:
    s = simulate_scenario(Scenario(sim=SIM, frame_in_wand_take=False), np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    first = int(w.frame[len(w) // 2])
    out = without_moved(w, {2: first})
    assert not out.mask[out.frame >= first, :, 2].any()
    early = np.isin(w.frame, out.frame[out.frame < first])
    assert np.array_equal(out.mask[out.frame < first], w.mask[early])
    later = np.isin(w.frame, out.frame[out.frame >= first])
    kept = np.delete(np.arange(w.mask.shape[2]), 2)
    assert np.array_equal(out.mask[out.frame >= first][:, :, kept], w.mask[later][:, :, kept])
    assert out.valid.all()


def test_a_refit_that_fails_leaves_the_rig_it_was_given() -> None:
    sc = Scenario(sim=SIM, fault='bump_mm', amount=2.0, camera=3, frame_in_wand_take=False)
    s = simulate_scenario(sc, np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    calls: list[int] = []

    def refit(samples: WandSamples) -> Rig:
        calls.append(len(samples))
        raise CalibrationError('too few frames')

    assert camera_motion(s.rig, w, limit=100.0, refit=refit) == camera_motion(
        s.rig, w, limit=100.0
    )
    assert calls


@pytest.mark.parametrize(
    ('turn_rad', 'shift_mm', 'within'),
    [(0.0, 0.0, 1e-2), (0.0, 2.0, 1e-2), (np.radians(0.1), 0.0, 1e-2), (0.0, 20.0, 1.0)],
)
def test_the_gauss_newton_step_gives_the_pose_pnp_gives(
    turn_rad: float, shift_mm: float, within: float
) -> None:
    """A segment's pose by one Gauss-Newton step from the refined pose (``_pose``) is the
    pose the iterative PnP from there finds, to a small part of its own uncertainty: its
    Mahalanobis distance under ``within`` (a 2 mm or 0.1 degree bump; 20 mm: under one
    sigma, the linearisation's error grows with the move)."""
    import cv2

    from mocap_calib.core.stability import _pose

    rng = np.random.default_rng(3)
    K = np.array([[1100.0, 0.0, 640.0], [0.0, 1100.0, 512.0], [0.0, 0.0, 1.0]])
    dist = np.array([-0.1, 0.05, 0.0005, -0.0003, 0.0])
    p0 = np.array([0.1, -0.2, 0.05, 50.0, -30.0, 3000.0])  # (rvec, t_cw_mm)
    X = rng.uniform([-800.0, -600.0, -500.0], [800.0, 600.0, 500.0], size=(400, 3))
    moved = p0 + np.array([turn_rad, 0.0, 0.0, shift_mm, 0.0, 0.0])
    uv, _ = cv2.projectPoints(X, moved[:3], moved[3:], K, dist)
    uv = uv.reshape(-1, 2) + rng.normal(0.0, 0.15, size=(len(X), 2))
    proj, jac = cv2.projectPoints(X, p0[:3], p0[3:], K, dist)
    J = np.asarray(jac[:, :6], dtype=np.float64)
    r = (uv - proj.reshape(-1, 2)).ravel()
    out = _pose(J.T @ J, J.T @ r, float(r @ r), len(X), p0)
    assert out is not None
    p, S = out
    ok, rvec, tvec = cv2.solvePnP(
        X, uv, K, dist, p0[:3].reshape(3, 1).copy(), p0[3:].reshape(3, 1).copy(), True,
        cv2.SOLVEPNP_ITERATIVE,
    )  # fmt: skip
    assert ok
    d = p - np.concatenate([rvec.ravel(), tvec.ravel()])
    assert float(d @ np.linalg.solve(S, d)) < within
    # and the move it found, against the move made: a stand-out
    e = moved - p
    if shift_mm > 0 or turn_rad > 0:
        assert float((moved - p0) @ np.linalg.solve(S, moved - p0)) > 100.0
    assert float(e @ np.linalg.solve(S, e)) < 30.0


def test_the_views_undistorted_already_give_the_same_tests() -> None:
    """views_xy (FrameErrors.views_xy of the same rig and samples, here out of frame
    order) stands for the test's own undistortion: the same tests to the bit; other
    views are read."""
    from mocap_calib.core.inliers import frame_errors

    sc = Scenario(sim=SIM, fault='bump_mm', amount=2.0, camera=3, frame_in_wand_take=False)
    s = simulate_scenario(sc, np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    w = w.take(np.flatnonzero(w.valid)[::-1])  # camera_motion sorts by frame
    xy = frame_errors(s.rig, w, 0.0).views_xy
    assert xy is not None
    own = camera_motion(s.rig, w, limit=100.0)
    assert camera_motion(s.rig, w, limit=100.0, views_xy=xy) == own
    assert camera_motion(s.rig, w, limit=100.0, views_xy=xy * 1.001) != own
