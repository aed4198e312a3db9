"""What the gates read (core/inliers.py): noise, predicted length SD, outliers, coverage."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.inliers import (
    frame_errors,
    noise_sigma_px,
    outlier_frames,
    predicted_length_sd,
    reachable_coverage,
)
from mocap_calib.core.samples import WandSamples
from mocap_calib.lab.simulate import SimConfig, simulate_session, truth_wand_samples

L_MM = 250.03


@pytest.fixture(scope='module')
def session():  # type: ignore[no-untyped-def]
    cfg = SimConfig(
        preset='paper4',
        noise_px=0.2,
        dropout=0.0,
        ghost_rate=0.0,
        wand_frames=300,
        wand_stride=4,
        validation_frames=0,
    )
    return simulate_session(cfg, np.random.default_rng(43))


def _wand(session) -> WandSamples:  # type: ignore[no-untyped-def]
    w = truth_wand_samples(session.wand)
    return w.take(w.valid)


def test_the_noise_and_the_length_sd_it_predicts_match_the_true_ones(session) -> None:  # type: ignore[no-untyped-def]
    w = _wand(session)
    fe = frame_errors(session.rig, w, L_MM)
    sigma = noise_sigma_px(fe, w.mask)
    assert sigma == pytest.approx(0.2, rel=0.1)
    sd = predicted_length_sd(session.rig, w, 0.2)
    z = fe.length_mm / sd
    assert np.std(z) == pytest.approx(1.0, rel=0.15)  # the errors are as wide as predicted
    assert np.std(predicted_length_sd(session.rig, w, 0.4) / sd) == pytest.approx(0.0, abs=1e-6)


def _finite_difference_sd(rig, w: WandSamples, sigma_px: float, step_px: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The definition: every observed coordinate stepped, the whole frame triangulated
    again, the length's central difference; ``sigma`` times the root sum of squares."""
    mask = w.mask
    f, _, c = mask.shape

    def lengths(uv: np.ndarray) -> np.ndarray:
        X, _ = triangulate(rig.cameras, uv.reshape(f * 2, c, 2), mask.reshape(f * 2, c))
        X = X.reshape(f, 2, 3)
        return np.asarray(np.linalg.norm(X[:, 1] - X[:, 0], axis=1))

    var = np.zeros(f)
    for k in range(2):
        for cam in range(c):
            for a in range(2):
                up = w.uv_px.copy()
                down = w.uv_px.copy()
                up[mask[:, k, cam], k, cam, a] += step_px
                down[mask[:, k, cam], k, cam, a] -= step_px
                d = (lengths(up) - lengths(down)) / (2.0 * step_px)
                var += np.where(mask[:, k, cam] & np.isfinite(d), d**2, 0.0)
    return np.asarray(sigma_px * np.sqrt(var))


def test_the_predicted_length_sd_is_the_whole_frames_finite_difference(session) -> None:  # type: ignore[no-untyped-def]
    """The analytic propagation (the triangulation's Jacobian, the distortion's, K^-1)
    gives the SD of stepping every view of the whole frame's triangulation (the
    definition), with views missing, a frame seen once (SD 0) and, on a second rig, the
    cameras' K skewed: to 5e-4 of the SD (what the analytic form leaves out is the
    residuals' second-order term, ~sigma / f = 2e-4 here: 1.3e-4 measured)."""
    w = _wand(session)
    mask = w.mask.copy()
    mask[::3, 0, 1] = False
    mask[::5, 1, 3] = False
    mask[4, 1, :] = False
    mask[4, 1, 2] = True  # one view: no length
    w = WandSamples(w.camera_names, w.frame, w.uv_px, mask)
    f = mask.shape[0]
    assert any(np.any(cam.dist) for cam in session.rig.cameras)

    def skew(K: np.ndarray) -> np.ndarray:
        out = np.array(K, dtype=np.float64)
        out[0, 1] = 2.5
        out[1, 1] *= 1.01
        return out

    skewed = Rig(tuple(cam.replace(K=skew(cam.K)) for cam in session.rig.cameras))
    for rig in (session.rig, skewed):
        want = _finite_difference_sd(rig, w, 0.2, 0.01)
        got = predicted_length_sd(rig, w, 0.2)
        assert got[4] == 0.0 and np.all(want[np.arange(f) != 4] > 0.0)
        np.testing.assert_allclose(got, want, rtol=5e-4, atol=0.0)
        # the points triangulated already give the same SD
        X, _ = triangulate(rig.cameras, w.uv_px.reshape(f * 2, -1, 2), mask.reshape(f * 2, -1))
        again = predicted_length_sd(rig, w, 0.2, points_w_mm=X.reshape(f, 2, 3))
        np.testing.assert_array_equal(again, got)


def test_an_outlier_frame_is_left_out_and_listed_first(session) -> None:  # type: ignore[no-untyped-def]
    w = _wand(session)
    uv = w.uv_px.copy()
    uv[7, 1, 2] += 9.0
    bad = WandSamples(w.camera_names, w.frame, uv, w.mask)
    fe = frame_errors(session.rig, bad, L_MM)
    sd = predicted_length_sd(session.rig, bad, 0.2)
    inlier, outs = outlier_frames(
        fe,
        bad.frame,
        factor=6.0,
        length_sd_mm=sd,
        flagged={int(w.frame[11]): 'rejected by the check'},
    )
    assert outs[0].frame == int(w.frame[7]) and 'reprojection' in outs[0].reason
    assert not inlier[7] and not inlier[11]
    assert {o.frame for o in outs} == {int(w.frame[7]), int(w.frame[11])}
    assert outs[0].as_dict()['frame'] == int(w.frame[7])


def test_coverage_counts_only_the_cells_the_volume_reaches(session) -> None:  # type: ignore[no-untyped-def]
    w = _wand(session)
    fe = frame_errors(session.rig, w, L_MM)
    full, reach = reachable_coverage(session.rig, w, fe.points_w_mm, (8, 8))
    assert min(full) > 0.75 and all(0 < n <= 64 for n in reach)
    left = w.uv_px[:, :, 0, 0] < np.median(w.uv_px[:, :, 0, 0][w.mask[:, :, 0]])
    mask = w.mask.copy()
    mask[:, :, 0] &= left  # camera 0 kept only its samples in the left half
    half = WandSamples(w.camera_names, w.frame, w.uv_px, mask)
    cov, _ = reachable_coverage(session.rig, half, fe.points_w_mm, (8, 8))
    assert 0.3 < cov[0] < 0.8 and cov[1] == full[1]


def test_the_wand_scale_check_reads_given_points_as_its_own(session) -> None:  # type: ignore[no-untyped-def]
    """check_wand_scale on the frame selection's wand_points: the same gate to the bit;
    a point that did not triangulate sends it back to its own triangulation."""
    from mocap_calib.core.gates import GateConfig, check_wand_scale
    from mocap_calib.core.inliers import wand_points

    w = _wand(session)
    rig = session.rig
    own = check_wand_scale(rig, w, L_MM, GateConfig())
    points = wand_points(rig, w)
    given = check_wand_scale(rig, w, L_MM, GateConfig(), points_w_mm=points)
    assert given == own and np.float64(given.value).tobytes() == np.float64(own.value).tobytes()
    wrong = points.copy()
    wrong[:, 1] = points[:, 0] + 1.01 * (points[:, 1] - points[:, 0])  # read: 1 % longer
    assert check_wand_scale(rig, w, L_MM, GateConfig(), points_w_mm=wrong).value != own.value
    wrong[0, 0] = np.nan  # one not triangulated: its own triangulation, not these points
    assert check_wand_scale(rig, w, L_MM, GateConfig(), points_w_mm=wrong) == own
