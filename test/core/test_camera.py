"""Camera model: OpenCV agreement, round trips, validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import (
    Camera,
    Rig,
    distort_normalized,
    rotation_from_rvec,
    rvec_from_rotation,
)
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.lab.simulate import make_rig


@pytest.fixture(scope='module')
def rig() -> Rig:
    return make_rig('paper4', np.random.default_rng(3))


def _points(rng: np.random.Generator, n: int = 50) -> np.ndarray:
    return rng.uniform([-200, -200, 0], [800, 900, 900], (n, 3))


def test_project_matches_opencv(rig: Rig) -> None:
    X = _points(np.random.default_rng(0))
    for cam in rig.cameras:
        rvec, _ = cv2.Rodrigues(cam.R_cw)
        uv_cv, _ = cv2.projectPoints(X, rvec, cam.t_cw_mm, cam.K, cam.dist)
        assert np.max(np.abs(uv_cv[:, 0] - cam.project(X))) < 1e-9


def test_undistort_matches_opencv_iterative(rig: Rig) -> None:
    X = _points(np.random.default_rng(1))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-16)
    for cam in rig.cameras:
        uv = cam.project(X)
        ours = cam.undistort_to_normalized(uv)
        if hasattr(cv2, 'undistortPointsIter'):  # OpenCV 4 (an apt Jazzy's python3-opencv)
            ref = cv2.undistortPointsIter(uv[:, None], cam.K, cam.dist, None, None, crit)[:, 0]
        else:  # OpenCV 5: undistortPoints takes the criteria itself
            ref = cv2.undistortPoints(uv[:, None], cam.K, cam.dist, None, None, criteria=crit)
            ref = ref[:, 0]
        # Compare in pixels of the ideal camera.
        assert np.max(np.abs(ours - ref)) * cam.K[0, 0] < 1e-9
        pc = cam.to_camera_frame(X)
        assert np.max(np.abs(ours - pc[:, :2] / pc[:, 2:3])) * cam.K[0, 0] < 1e-9


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-400, 900), min_size=3, max_size=3),
    st.integers(0, 2**31 - 1),
    st.booleans(),
)
def test_project_undistort_round_trip_and_opencv(xyz: list[float], seed: int, skew: bool) -> None:
    """Any camera of a random rig, any point it sees: projection agrees with OpenCV, and
    undistorting the projection gives back the point's ideal normalised coordinates."""
    rig = make_rig('paper4', np.random.default_rng(seed), skew=skew)
    X = np.array([xyz])
    seen = 0
    for cam in rig.cameras:
        pc = cam.to_camera_frame(X)
        uv = cam.project(X)
        inside = (0 <= uv[0, 0] <= cam.width_px - 1) and (0 <= uv[0, 1] <= cam.height_px - 1)
        if pc[0, 2] <= 0 or not inside:
            continue
        seen += 1
        ideal = pc[:, :2] / pc[:, 2:3]
        assert np.max(np.abs(cam.undistort_to_normalized(uv) - ideal)) * cam.K[0, 0] < 1e-9
        again = cam.normalized_to_pixels(distort_normalized(ideal, cam.dist))
        assert np.max(np.abs(again - uv)) < 1e-9
        if not skew:  # cv2.projectPoints has no skew term
            rvec, _ = cv2.Rodrigues(cam.R_cw)
            uv_cv, _ = cv2.projectPoints(X, rvec, cam.t_cw_mm, cam.K, cam.dist)
            assert np.max(np.abs(uv_cv[:, 0] - uv)) < 1e-9
    assume(seen > 0)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-400, 900), min_size=3, max_size=3),
    st.integers(0, 2**31 - 1),
)
def test_project_triangulate_identity(xyz: list[float], seed: int) -> None:
    rig = make_rig('ring8', np.random.default_rng(seed))
    X = np.array([xyz])
    uv = np.stack([c.project(X) for c in rig.cameras], axis=1)
    P, valid = triangulate(rig.cameras, uv, np.ones((1, len(rig)), dtype=bool))
    assert valid[0]
    assert np.max(np.abs(P - X)) < 1e-6


def test_triangulate_camera_permutation_invariant(rig: Rig) -> None:
    rng = np.random.default_rng(5)
    X = _points(rng, 30)
    uv = np.stack([c.project(X) for c in rig.cameras], axis=1) + rng.normal(0, 0.2, (30, 4, 2))
    mask = rng.random((30, 4)) > 0.2
    P1, v1 = triangulate(rig.cameras, uv, mask)
    perm = [2, 0, 3, 1]
    P2, v2 = triangulate([rig.cameras[i] for i in perm], uv[:, perm], mask[:, perm])
    assert np.array_equal(v1, v2)
    assert np.allclose(P1[v1], P2[v2], atol=1e-9)
    assert not np.any(v1 & (mask.sum(axis=1) < 2))


def test_rodrigues_round_trip() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        r = rng.normal(size=3)
        r *= rng.uniform(0, np.pi - 1e-3) / np.linalg.norm(r)
        R = rotation_from_rvec(r)
        assert np.allclose(R, cv2.Rodrigues(r)[0], atol=1e-12)
        assert np.allclose(rvec_from_rotation(R), r, atol=1e-9)


def test_camera_validation() -> None:
    good = dict(
        name='c',
        width_px=10,
        height_px=10,
        K=np.eye(3),
        dist=np.zeros(5),
        R_cw=np.eye(3),
        t_cw_mm=np.zeros(3),
    )
    with pytest.raises(ConfigError, match="camera 'c' K: expected shape"):
        Camera(**{**good, 'K': np.eye(2)})
    with pytest.raises(ConfigError, match='NaN or inf'):
        Camera(**{**good, 't_cw_mm': np.array([0, np.nan, 0])})
    with pytest.raises(ConfigError, match='rotation is not proper'):
        Camera(**{**good, 'R_cw': -np.eye(3)})
    with pytest.raises(ConfigError, match='focal lengths must be positive'):
        Camera(**{**good, 'K': np.diag([-1.0, 1.0, 1.0])})
    with pytest.raises(ConfigError, match='image size'):
        Camera(**{**good, 'width_px': 0})
    cam = Camera(**good)
    with pytest.raises(ConfigError, match='repeated'):
        Rig((cam, cam))
    with pytest.raises(ConfigError, match="camera 'x' is not in the rig"):
        Rig((cam,)).index('x')
    with pytest.raises(ValueError, match='read-only'):
        cam.K[0, 0] = 2.0


def test_undistort_normalized_row_wise_coefficients_equal_one_camera_at_a_time() -> None:
    from mocap_calib.core.geometry.camera import distort_normalized, undistort_normalized

    rng = np.random.default_rng(8)
    dists = np.array([[-0.2, 0.05, 1e-3, -5e-4, 0.0], [0.1, -0.02, 0.0, 2e-3, 0.01]])
    xy = rng.uniform(-0.4, 0.4, size=(10, 2))
    cam = np.arange(10) % 2
    distorted = np.concatenate([distort_normalized(xy[cam == c], dists[c]) for c in (0, 1)])
    order = np.concatenate([np.flatnonzero(cam == c) for c in (0, 1)])
    rows = undistort_normalized(distorted, dists[cam[order]])
    np.testing.assert_allclose(rows, xy[order], atol=1e-12)
    for c in (0, 1):
        one = undistort_normalized(distort_normalized(xy[cam == c], dists[c]), dists[c])
        np.testing.assert_allclose(one, xy[cam == c], atol=1e-12)


@pytest.mark.parametrize('preset', ['paper4', 'room16'])
def test_compiled_triangulation_equals_the_numpy_batch(
    preset: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The compiled triangulation gives the numpy batch's points to rounding and the same
    validity: points seen once or never, a camera's view missing, noise, distortion."""
    import importlib

    tri = importlib.import_module('mocap_calib.core.geometry.triangulate')
    rng = np.random.default_rng(3)
    cams = list(make_rig(preset, rng).cameras)
    n = 400
    X = np.column_stack([rng.uniform(-800, 800, (n, 2)), rng.uniform(0, 1500, n)])
    uv = np.stack([c.project(X) for c in cams], axis=1) + rng.normal(0, 0.2, (n, len(cams), 2))
    mask = rng.random((n, len(cams))) < 0.7
    mask[:3] = False
    mask[3:6] = False
    mask[3:6, 1] = True
    xy = tri.undistort_views(cams, uv, mask)
    results = {}
    for compiled in (False, True):
        monkeypatch.setattr(tri, 'COMPILED', compiled)
        for iterations in (0, 3):
            results[compiled, iterations] = tri.triangulate_normalized(
                cams, xy, mask, refine_iterations=iterations
            )
    for iterations in (0, 3):
        want, want_valid = results[False, iterations]
        got, got_valid = results[True, iterations]
        np.testing.assert_array_equal(got_valid, want_valid)
        assert not got_valid[:6].any() and np.isnan(got[:6]).all()
        tol = 1e-9 if iterations else 1e-6  # the linear solution alone: its 3 x 3 solve's rounding
        np.testing.assert_allclose(got[got_valid], want[want_valid], rtol=0, atol=tol)
    # and the refined points are the least-squares points: near the truth
    err = np.linalg.norm(results[True, 3][0] - X, axis=1)[results[True, 3][1]]
    assert np.median(err) < 1.0


def _null_vector_points(cams: list, xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(N, 3) eq. 6's homogeneous DLT (the smallest eigenvector of A^T A, as triangulate
    started before the inhomogeneous DLT) polished by the same 3 Gauss-Newton steps."""
    import importlib

    tri = importlib.import_module('mocap_calib.core.geometry.triangulate')
    n, c_count = mask.shape
    Rt = np.stack([np.hstack([c.R_cw * 1000.0, c.t_cw_mm[:, None]]) for c in cams])
    A = np.zeros((n, 2 * c_count, 4))
    A[:, 0::2] = (xy[:, :, 0:1] * Rt[None, :, 2] - Rt[None, :, 0]) * mask[:, :, None]
    A[:, 1::2] = (xy[:, :, 1:2] * Rt[None, :, 2] - Rt[None, :, 1]) * mask[:, :, None]
    Xh = np.linalg.eigh(np.matmul(np.transpose(A, (0, 2, 1)), A))[1][:, :, 0]
    X = Xh[:, :3] / Xh[:, 3:4] * 1000.0
    out: np.ndarray = tri._gauss_newton(cams, xy, mask, X, 3)
    return out


@pytest.mark.parametrize('compiled', [False, True])
def test_the_inhomogeneous_start_polishes_to_the_null_vectors_point(
    compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The inhomogeneous DLT start and eq. 6's null vector give the same points after the
    Gauss-Newton steps: a room's points where they are in the images, and two cameras
    100 mm apart seeing points 3 and 10 m away, 10 mm apart at 3 m (nearly parallel
    rays: there 3 steps leave ~1e-8 mm from either start)."""
    import importlib

    tri = importlib.import_module('mocap_calib.core.geometry.triangulate')
    monkeypatch.setattr(tri, 'COMPILED', compiled)
    rng = np.random.default_rng(11)
    cams = list(make_rig('paper4', rng).cameras)
    centre = -cams[0].R_cw.T @ cams[0].t_cw_mm
    room = np.column_stack([rng.uniform(-1500, 1500, (600, 2)), rng.uniform(0, 2000, 600)])
    cases = [(cams, room, 1e-9, 0.0)]  # (rig, points, atol mm, rtol)
    for baseline_mm, distance_mm, atol_mm, rtol in (
        (100.0, 3e3, 1e-9, 0.0),
        (100.0, 1e4, 1e-9, 0.0),
        (10.0, 3e3, 0.0, 1e-10),
    ):
        other = cams[0].replace(t_cw_mm=cams[0].t_cw_mm + np.array([baseline_mm, 0.0, 0.0]))
        ahead = centre + distance_mm * cams[0].R_cw[2]
        ahead = ahead + rng.normal(0.0, 0.05 * distance_mm, (300, 3))
        cases.append(([cams[0], other], ahead, atol_mm, rtol))
    for rig, X, atol_mm, rtol in cases:
        uv = np.stack([c.project(X) for c in rig], axis=1)
        uv += rng.normal(0.0, 0.15, uv.shape)
        size = np.array([[c.width_px, c.height_px] for c in rig])
        mask = np.all((uv >= 0) & (uv < size[None]), axis=2)
        xy = tri.undistort_views(rig, uv, mask)
        got, valid = tri.triangulate_normalized(rig, xy, mask)
        rows = mask.sum(axis=1) >= 2
        assert rows.sum() > 250 and np.array_equal(valid, rows)
        want = _null_vector_points(rig, xy[rows], mask[rows])
        np.testing.assert_allclose(got[rows], want, rtol=rtol, atol=atol_mm)


def test_compiled_undistort_views_equal_to_the_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """undistort_views through the compiled Newton iteration: the numpy values bit for bit
    (each camera's points stop together, as Camera.undistort_to_normalized's batch)."""
    import importlib

    tri = importlib.import_module('mocap_calib.core.geometry.triangulate')
    rng = np.random.default_rng(5)
    cams = list(make_rig('ring8', rng).cameras)
    cams[1] = cams[1].replace(dist=np.zeros(5))  # a camera without distortion
    uv = rng.uniform(0, 1200, size=(300, len(cams), 2))
    mask = rng.random((300, len(cams))) < 0.7
    mask[:, 2] = False  # a camera that saw nothing
    out = {}
    for compiled in (False, True):
        monkeypatch.setattr(tri, 'COMPILED', compiled)
        out[compiled] = tri.undistort_views(cams, uv, mask)
    np.testing.assert_array_equal(out[True], out[False])
    assert np.all(out[True][~mask] == 0.0)
