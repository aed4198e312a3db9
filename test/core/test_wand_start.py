"""Tests of the wand-only start (mocap_calib.core.wand.start): no rig, no focal prior."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import CalibrationError, ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.core.wand import (
    WandInitConfig,
    camera_frame_gauge,
    initial_rig_from_wand,
    label_wand_frames,
    pair_geometry,
    two_blob_views,
)
from mocap_calib.lab.simulate import SimConfig, SimTake, simulate_session


@pytest.fixture(scope='module')
def paper4_take() -> tuple[Rig, SimTake]:
    cfg = SimConfig(
        preset='paper4', static_frames=1, wand_frames=300, wand_stride=8, validation_frames=0
    )
    s = simulate_session(cfg, np.random.default_rng(3))
    return s.rig, s.wand


def _sizes(rig: Rig) -> list[tuple[int, int]]:
    return [(c.width_px, c.height_px) for c in rig.cameras]


def _truth_of_two_blob_views(take: SimTake, frames: np.ndarray) -> np.ndarray:
    """(F, C, 2) truth marker of the two blobs per view, in two_blob_views' row order."""
    obs = take.observations
    c_count = len(obs.camera_names)
    out = np.full((frames.size, c_count, 2), -9)
    pos = {int(f): i for i, f in enumerate(frames)}
    order = np.lexsort((obs.cam_idx, obs.frame))
    fill: dict[tuple[int, int], list[int]] = {}
    for r in order:
        fill.setdefault((int(obs.frame[r]), int(obs.cam_idx[r])), []).append(
            int(take.truth_marker[r])
        )
    for (f, c), marks in fill.items():
        if len(marks) == 2 and f in pos:
            out[pos[f], c] = marks
    return out


def test_two_blob_views_keeps_views_with_exactly_two_blobs() -> None:
    obs = Observations(
        ('a', 'b'),
        np.array([0, 0, 0, 0, 0, 1, 1, 1, 2]),
        np.array([0, 0, 1, 1, 1, 0, 0, 1, 1]),
        np.arange(18, dtype=float).reshape(9, 2),
        np.full(9, UNLABELLED),
    )
    frames, uv, has = two_blob_views(obs)
    assert frames.tolist() == [0, 1]
    assert has.tolist() == [[True, False], [True, False]]
    assert uv[0, 0].tolist() == [[0.0, 1.0], [2.0, 3.0]]
    assert uv[1, 0].tolist() == [[10.0, 11.0], [12.0, 13.0]]


def test_pair_geometry_decides_the_end_order_without_intrinsics(
    paper4_take: tuple[Rig, SimTake],
) -> None:
    _, take = paper4_take
    frames, uv, has = two_blob_views(take.observations)
    truth = _truth_of_two_blob_views(take, frames)
    rows = np.flatnonzero(has[:, 0] & has[:, 1] & np.all(truth[:, :2] >= 0, axis=(1, 2)))
    p = pair_geometry(
        uv[rows, 0],
        uv[rows, 1],
        6.5,
        np.random.default_rng(0),
        cams=(0, 1),
        frames=rows,
        config=WandInitConfig(),
    )
    decided = p.swap >= 0
    # a wand along the epipolar lines fits both orders: those frames stay undecided
    assert np.count_nonzero(decided) > 0.5 * rows.size
    true_swap = (truth[rows, 0, 0] != truth[rows, 1, 0]).astype(int)
    assert np.array_equal(p.swap[decided], true_swap[decided])
    # negative control: the second camera's views from other frames fit no geometry
    shuffled = np.random.default_rng(1).permutation(rows.size)
    q = pair_geometry(
        uv[rows, 0],
        uv[rows[shuffled], 1],
        6.5,
        np.random.default_rng(0),
        cams=(0, 1),
        frames=rows,
        config=WandInitConfig(),
    )
    assert q.decided < 0.2 * rows.size


def test_labels_follow_the_physical_wand_ends(paper4_take: tuple[Rig, SimTake]) -> None:
    rig, take = paper4_take
    frames, uv, has = two_blob_views(take.observations)
    truth = _truth_of_two_blob_views(take, frames)
    cfg = WandInitConfig()
    pairs = []
    for i in range(len(rig)):
        for j in range(i + 1, len(rig)):
            rows = np.flatnonzero(has[:, i] & has[:, j])
            pairs.append(
                pair_geometry(
                    uv[rows, i],
                    uv[rows, j],
                    6.5,
                    np.random.default_rng(0),
                    cams=(i, j),
                    frames=rows,
                    config=cfg,
                )
            )
    samples = label_wand_frames(frames, uv, has, pairs, rig.names)
    assert len(samples) > 0.8 * frames.size
    row_of = {int(f): r for r, f in enumerate(frames)}
    wrong = 0
    for k, f in enumerate(samples.frame):
        r = row_of[int(f)]
        cams = np.flatnonzero(samples.mask[k, 0])
        # marker 0 of the sample is the same physical marker in every labelled camera
        ids = set()
        for c in cams:
            blob = int(np.argmin(np.linalg.norm(uv[r, c] - samples.uv_px[k, 0, c], axis=1)))
            ids.add(int(truth[r, c, blob]))
        wrong += len(ids) != 1
    assert wrong <= 0.01 * len(samples)


@pytest.mark.parametrize('preset', ['paper4', 'telephoto4'])
def test_start_finds_the_focal_length_and_a_metric_rig(preset: str) -> None:
    cfg = SimConfig(
        preset=preset, static_frames=1, wand_frames=250, wand_stride=8, validation_frames=0
    )
    s = simulate_session(cfg, np.random.default_rng(5))
    init = initial_rig_from_wand(
        s.wand.observations,
        _sizes(s.rig),
        cfg.wand_length(),
        np.random.default_rng(0),
        config=WandInitConfig(max_frames=200),
    )
    f_true = np.mean([c.K[0, 0] for c in s.rig.cameras])
    assert abs(init.focal_px / f_true - 1.0) < 0.08
    # metric: camera distances match the truth's within a few % (no distortion modelled)
    d = np.linalg.norm(init.rig.cameras[0].center_w_mm - init.rig.cameras[1].center_w_mm)
    dt = np.linalg.norm(s.rig.cameras[0].center_w_mm - s.rig.cameras[1].center_w_mm)
    assert abs(d / dt - 1.0) < 0.05
    scores = [sc.wand_score for sc in init.scan]
    assert min(scores) < 0.5 * np.median([x for x in scores if np.isfinite(x)])


def test_one_camera_is_refused(paper4_take: tuple[Rig, SimTake]) -> None:
    rig, take = paper4_take
    obs = take.observations
    keep = obs.cam_idx == 0
    one = Observations(
        ('cam0',), obs.frame[keep], obs.cam_idx[keep], obs.uv_px[keep], obs.label[keep]
    )
    with pytest.raises(ObservationError, match=r"needs >= 2 cameras.*\['cam0'\]"):
        initial_rig_from_wand(one, _sizes(rig)[:1], 250.0, np.random.default_rng(0))


def test_wand_length_must_be_positive(paper4_take: tuple[Rig, SimTake]) -> None:
    rig, take = paper4_take
    for bad in (0.0, -250.0, float('nan')):
        with pytest.raises(ConfigError, match='wand length must be > 0'):
            initial_rig_from_wand(take.observations, _sizes(rig), bad, np.random.default_rng(0))


def test_a_camera_sharing_no_frame_is_named(paper4_take: tuple[Rig, SimTake]) -> None:
    rig, take = paper4_take
    obs = take.observations
    frame = np.where(obs.cam_idx == 2, obs.frame + 100_000, obs.frame)
    moved = Observations(obs.camera_names, frame, obs.cam_idx, obs.uv_px, obs.label)
    with pytest.raises(ObservationError, match=r"\['cam2'\] share no wand frame"):
        initial_rig_from_wand(moved, _sizes(rig), 250.0, np.random.default_rng(0))


def test_a_camera_the_wand_does_not_connect_is_named(paper4_take: tuple[Rig, SimTake]) -> None:
    rig, take = paper4_take
    obs = take.observations
    # cam3 sees the frames, but only one blob of each (never both ends): no pair geometry
    rows = np.flatnonzero(obs.cam_idx == 3)
    _, first = np.unique(obs.frame[rows], return_index=True)
    keep = np.ones(len(obs), dtype=bool)
    keep[rows] = False
    keep[rows[first]] = True
    cut = Observations(
        obs.camera_names, obs.frame[keep], obs.cam_idx[keep], obs.uv_px[keep], obs.label[keep]
    )
    with pytest.raises(CalibrationError, match=r"\['cam3'\] are not connected"):
        initial_rig_from_wand(cut, _sizes(rig), 250.0, np.random.default_rng(0))


def test_camera_frame_gauge_keeps_every_image(paper4_take: tuple[Rig, SimTake]) -> None:
    rig, _ = paper4_take
    moved = camera_frame_gauge(rig, 1)
    assert np.allclose(moved.cameras[1].R_cw, np.eye(3))
    assert np.allclose(moved.cameras[1].t_cw_mm, 0.0, atol=1e-9)
    X = np.random.default_rng(0).uniform(-500, 500, (20, 3)) + [250, 350, 600]
    R1, t1 = rig.cameras[1].R_cw, rig.cameras[1].t_cw_mm
    Xm = X @ R1.T + t1
    for a, b in zip(rig.cameras, moved.cameras, strict=True):
        assert np.allclose(a.project(X), b.project(Xm), atol=1e-6)


def test_two_blob_views_do_not_depend_on_row_order() -> None:
    # a take whose blob rows are in any order gives the same views
    s = simulate_session(
        SimConfig(preset='paper4', static_frames=1, wand_frames=40, validation_frames=0),
        np.random.default_rng(8),
    )
    obs = s.wand.observations
    perm = np.random.default_rng(2).permutation(len(obs))
    shuffled = Observations(
        obs.camera_names, obs.frame[perm], obs.cam_idx[perm], obs.uv_px[perm], obs.label[perm]
    )
    f1, uv1, h1 = two_blob_views(obs)
    f2, uv2, h2 = two_blob_views(shuffled)
    assert np.array_equal(f1, f2) and np.array_equal(h1, h2)
    # the two blobs of a view may come in either order
    same = np.all(np.isclose(uv1, uv2), axis=(2, 3)) | np.all(
        np.isclose(uv1, uv2[:, :, ::-1]), axis=(2, 3)
    )
    assert np.all(same[h1])
