"""Two-view geometry of matching: eq. 7 (F), eq. 8 (epipolar distance), eq. 9 and the
gated Hungarian assignment (core.epipolar)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Camera, Rig
from mocap_calib.core.geometry.epipolar import (
    RigGeometry,
    assign_gated,
    epipolar_distance_px,
    fundamental_from_projections,
    fundamental_matrices,
    image_distance_px,
    match_pair,
    pair_cost_px,
)
from mocap_calib.core.geometry.triangulate import triangulate, undistort_views
from mocap_calib.lab.simulate import make_rig


@pytest.fixture(scope='module')
def rig() -> Rig:
    return make_rig('ring8', np.random.default_rng(0), skew=True)


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.normal([250.0, 300.0, 800.0], 400.0, (n, 3))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def test_fundamental_annihilates_correspondences(rig: Rig) -> None:
    X = _points(np.random.default_rng(1), 200)
    F = fundamental_matrices(rig.cameras)
    for a in range(len(rig)):
        for b in range(len(rig)):
            if a == b:
                assert not F[a, b].any()
                continue
            ua = rig.cameras[a].undistort_pixels(rig.cameras[a].project(X))
            ub = rig.cameras[b].undistort_pixels(rig.cameras[b].project(X))
            d = epipolar_distance_px(F[a, b], ua, ub)
            # Ideal pixels of true correspondences lie exactly on their epipolar lines,
            # although the cameras have realistic distortion.
            assert np.max(np.diag(d)) < 1e-6
            np.testing.assert_allclose(F[b, a], F[a, b].T)


@pytest.mark.parametrize('preset', ['paper4', 'ring8', 'room16'])
def test_fundamental_matrices_equal_each_pair_to_the_bit(preset: str) -> None:
    """The batched determinants and centres give every pair's F of the single-pair
    function exactly (the matcher's gates see the same numbers)."""
    cams = make_rig(preset, np.random.default_rng(2), skew=True).cameras
    F = fundamental_matrices(cams)
    for a in range(len(cams)):
        assert not F[a, a].any()
        for b in range(a + 1, len(cams)):
            G = fundamental_from_projections(cams[a].projection, cams[b].projection)
            np.testing.assert_array_equal(F[a, b], G)
            np.testing.assert_array_equal(F[b, a], G.T)
    assert not fundamental_matrices(cams[:1]).any()


def test_fundamental_matches_essential_construction(rig: Rig) -> None:
    c1, c2 = rig.cameras[0], rig.cameras[3]
    R = c2.R_cw @ c1.R_cw.T
    t = c2.t_cw_mm - R @ c1.t_cw_mm
    F_ref = np.linalg.inv(c2.K).T @ _skew(t) @ R @ np.linalg.inv(c1.K)
    F_ref /= np.linalg.norm(F_ref)
    F = fundamental_from_projections(c1.projection, c2.projection)
    assert min(np.abs(F - F_ref).max(), np.abs(F + F_ref).max()) < 1e-9


def test_shared_centre_is_refused(rig: Rig) -> None:
    c = rig.cameras[0]
    twin = c.replace(name='twin', K=c.K * np.array([[1.1, 1, 1], [1, 1.1, 1], [1, 1, 1]]))
    with pytest.raises(ConfigError, match="cameras 'cam0' and 'twin'.*share their centre"):
        fundamental_matrices([c, twin])


def test_epipolar_distance_is_a_point_line_distance(rig: Rig) -> None:
    """Moving a point perpendicular to its epipolar line by 3 px changes d by 1.5 px."""
    rng = np.random.default_rng(2)
    X = _points(rng, 50)
    c1, c2 = rig.cameras[1], rig.cameras[2]
    F = fundamental_from_projections(c1.projection, c2.projection)
    u1 = c1.undistort_pixels(c1.project(X))
    u2 = c2.undistort_pixels(c2.project(X))
    line = np.column_stack([u1, np.ones(50)]) @ F.T
    normal = line[:, :2] / np.linalg.norm(line[:, :2], axis=1, keepdims=True)
    d = np.diag(epipolar_distance_px(F, u1, u2 + 3.0 * normal))
    # In image 2 the distance is 3 px; in image 1 it is the induced distance; their mean
    # is reported, and the distance in image 2 alone is exact.
    r = np.abs(np.sum(np.column_stack([u2 + 3.0 * normal, np.ones(50)]) * line, axis=1))
    np.testing.assert_allclose(r / np.linalg.norm(line[:, :2], axis=1), 3.0, rtol=1e-9)
    assert np.all(d > 0.5) and np.all(np.isfinite(d))
    # Symmetric in the two cameras.
    np.testing.assert_allclose(
        epipolar_distance_px(F.T, u2, u1), epipolar_distance_px(F, u1, u2).T, atol=1e-9
    )


def test_image_terms() -> None:
    a = np.array([[0.0, 0.0], [10.0, 0.0]])
    b = np.array([[100.0, 0.0], [110.0, 0.0]])
    np.testing.assert_allclose(image_distance_px(a, b, 'raw'), [[100, 110], [90, 100]])
    np.testing.assert_allclose(image_distance_px(a, b, 'centered'), [[0, 10], [10, 0]])
    assert not image_distance_px(a, b, 'none').any()
    with pytest.raises(ConfigError, match="image_term: unknown 'fancy'"):
        image_distance_px(a, b, 'fancy')  # type: ignore[arg-type]
    F = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # rectified pair
    cost, d = pair_cost_px(F, a, b, image_term='raw', image_weight=1.0)
    np.testing.assert_allclose(cost - d, image_distance_px(a, b, 'raw'))


def test_assign_gated_leaves_unpartnered_points_unmatched() -> None:
    cost = np.array([[1.0, 19.0], [19.0, np.inf]])
    rows, cols = assign_gated(cost, 20.0)
    # Two mediocre pairs (38) cost more than one good pair plus the gate (21).
    assert rows.tolist() == [0] and cols.tolist() == [0]
    rows, cols = assign_gated(np.array([[30.0, 40.0]]), 20.0)
    assert rows.size == 0
    rows, cols = assign_gated(np.zeros((0, 3)), 1.0)
    assert rows.size == 0 and cols.size == 0


@pytest.mark.parametrize('compiled', [True, False])
def test_assignment_is_scipys_even_among_ties(
    compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The compiled Hungarian step gives scipy's assignment, ties and rectangles included."""
    from scipy.optimize import linear_sum_assignment

    from mocap_calib.core.geometry import epipolar

    monkeypatch.setattr(epipolar, 'COMPILED', compiled)
    rng = np.random.default_rng(7)
    for trial in range(3000):
        n1, n2 = (int(k) for k in rng.integers(1, 8, size=2))
        if trial % 3 == 0:  # small integers: many equal costs, several optimal assignments
            cost = rng.integers(0, 4, size=(n1, n2)).astype(np.float64)
        elif trial % 3 == 1:  # clipped at a gate: the rest of a row ties at the gate
            cost = np.minimum(rng.uniform(0.0, 2.0, size=(n1, n2)), 1.0)
        else:
            cost = rng.normal(size=(n1, n2))
        want_rows, want_cols = linear_sum_assignment(cost)
        rows, cols = epipolar._linear_sum_assignment(cost)
        assert rows.dtype == np.int64 and cols.dtype == np.int64
        assert rows.tolist() == want_rows.tolist(), (trial, cost)
        assert cols.tolist() == want_cols.tolist(), (trial, cost)
    for bad in (np.nan, -np.inf):
        with pytest.raises(ObservationError, match=r'\(2, 2\) cost matrix'):
            epipolar._linear_sum_assignment(np.array([[1.0, bad], [0.0, 2.0]]))
    with pytest.raises(ConfigError, match='gate'):
        assign_gated(np.ones((2, 2)), np.inf)


def test_match_pair_noiseless_and_with_a_ghost(rig: Rig) -> None:
    rng = np.random.default_rng(3)
    X = _points(rng, 6)
    c1, c2 = rig.cameras[0], rig.cameras[1]
    F = fundamental_from_projections(c1.projection, c2.projection)
    u1 = c1.undistort_pixels(c1.project(X))
    u2 = c2.undistort_pixels(c2.project(X))
    perm = rng.permutation(6)
    i1, i2 = match_pair(F, u1, u2[perm], gate_px=2.0)
    np.testing.assert_array_equal(perm[i2], i1)
    # A blob far from every epipolar line stays unmatched instead of being forced.
    ghost = np.array([[5.0, 5.0]])
    line = np.column_stack([u1, np.ones(6)]) @ F.T
    assert np.all(
        np.abs(line @ np.array([5.0, 5.0, 1.0])) / np.hypot(line[:, 0], line[:, 1]) > 4.0
    )
    i1, i2 = match_pair(F, u1[:3], np.vstack([ghost, u2[:3]]), gate_px=2.0)
    assert i1.tolist() == [0, 1, 2] and i2.tolist() == [1, 2, 3]
    with pytest.raises(ObservationError, match='non-finite'):
        match_pair(F, np.array([[np.nan, 0.0]]), u2, gate_px=2.0)


def test_geometry_helpers_match_the_camera_model(rig: Rig) -> None:
    rng = np.random.default_rng(4)
    geo = RigGeometry.from_rig(rig)
    X = _points(rng, 300)
    uv = np.stack([c.project(X) for c in rig.cameras], axis=1)  # (N, C, 2)
    cam = np.repeat(np.arange(len(rig))[None], 300, axis=0).ravel()
    xy = geo.undistort(cam, uv.reshape(-1, 2))
    ref = np.stack(
        [c.undistort_to_normalized(uv[:, i]) for i, c in enumerate(rig.cameras)], axis=1
    )
    np.testing.assert_allclose(xy, ref.reshape(-1, 2), atol=1e-12)
    np.testing.assert_allclose(geo.to_pixels(cam, xy), uv.reshape(-1, 2), atol=1e-6)
    pc = geo.to_cameras(X)
    np.testing.assert_allclose(pc[:, 2], rig.cameras[2].to_camera_frame(X))


@settings(max_examples=20)
@given(seed=st.integers(0, 2**32 - 1), iterations=st.integers(1, 3))
def test_geometry_triangulation_matches_core(rig: Rig, seed: int, iterations: int) -> None:
    rng = np.random.default_rng(seed)
    geo = RigGeometry.from_rig(rig)
    X = _points(rng, 40)
    uv = np.stack([c.project(X) for c in rig.cameras], axis=1) + rng.normal(0, 0.3, (40, 8, 2))
    mask = rng.random((40, 8)) < 0.6
    ref, valid = triangulate(rig.cameras, uv, mask)
    xy = undistort_views(rig.cameras, uv, mask)
    got, valid2 = geo.triangulate(xy, mask, iterations=iterations)
    np.testing.assert_array_equal(valid, valid2)
    tol = {1: 5e-3, 2: 1e-5, 3: 1e-8}[iterations]
    np.testing.assert_allclose(got[valid], ref[valid], atol=tol)
    assert not got[~valid].any()


def test_geometry_refuses_a_single_camera() -> None:
    cam = Camera(
        'c',
        100,
        100,
        np.diag([100.0, 100.0, 1.0]),
        np.zeros(5),
        np.eye(3),
        np.array([0.0, 0.0, 1000.0]),
    )
    with pytest.raises(ConfigError, match='matching needs >= 2 cameras, the rig has 1'):
        RigGeometry.from_rig(Rig((cam,)))
