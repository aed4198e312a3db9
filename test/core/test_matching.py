"""Cross-camera matching, tracking and gap filling of wand blobs (core.matching).

The rig under test is the realistic *initial* one: every camera resected by DLT from the
simulated static frame (noisy pixels of the seven markers, distortion left at zero), as
the matcher runs before the optimisation; the true rig is tested too.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.matching.config import (
    BLOB_GHOST,
    BLOB_MERGED,
    BLOB_UNMATCHED,
    BLOB_USED,
    MatcherConfig,
)
from mocap_calib.core.matching.results import MatchResult
from mocap_calib.core.matching.streaming import Matcher, match_take
from mocap_calib.core.observations import Observations
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM
from mocap_calib.lab.simulate import (
    MERGED,
    SimConfig,
    SimSession,
    SimTake,
    dlt_rig,
    observe,
    simulate_session,
    truth_wand_samples,
)

WAND = PAPER_WAND_LENGTH_MM
CONFIG = MatcherConfig(wand_length_mm=WAND)


def session(
    preset: str = 'paper4', *, seed: int = 11, frames: int = 400, **kw: float
) -> SimSession:
    cfg = SimConfig(
        preset=preset, wand_frames=frames, validation_frames=0, validation_lengths_mm=(), **kw
    )  # type: ignore[arg-type]
    return simulate_session(cfg, np.random.default_rng(seed))


def with_rows(
    take: SimTake,
    keep: np.ndarray,
    extra_uv: Array | None = None,
    extra_frame: int = 0,
    extra_cam: int = 0,
) -> tuple[Observations, np.ndarray]:
    """The take's observations restricted to ``keep`` plus optionally one extra blob."""
    obs = take.observations.take(keep)
    truth = take.truth_marker[keep]
    if extra_uv is not None:
        extra = Observations(
            obs.camera_names,
            np.array([extra_frame]),
            np.array([extra_cam]),
            extra_uv.reshape(1, 2),
            np.array([-1]),
        )
        obs = Observations.concatenate([obs, extra])
        truth = np.append(truth, -1)
    return obs, truth


def accuracy(res: MatchResult, truth_marker: np.ndarray) -> float:
    """Fraction of used blobs whose truth marker is their track's majority marker."""
    used = res.row_track_id >= 0
    if not used.any():
        return 1.0
    correct = 0
    for t in np.unique(res.row_track_id[used]):
        vals = truth_marker[res.row_track_id == t]
        good = vals[vals >= 0]
        majority = np.bincount(good).argmax() if good.size else -99
        correct += int(np.sum(vals == majority))
    return correct / int(used.sum())


def recovered(res: MatchResult, take: SimTake) -> float:
    """Fraction of the frames with both markers in >= 2 cameras that are wand-valid."""
    truth_valid = truth_wand_samples(take).valid
    valid = np.zeros(truth_valid.size, dtype=bool)
    valid[res.frame] = res.stats.wand_valid
    return float(np.mean(valid[truth_valid]))


@pytest.fixture(scope='module')
def sess4() -> SimSession:
    return session()


@pytest.fixture(scope='module')
def rig4(sess4: SimSession) -> Rig:
    return dlt_rig(sess4)


@pytest.fixture(scope='module')
def res4(sess4: SimSession, rig4: Rig) -> MatchResult:
    return match_take(rig4, sess4.wand.observations, CONFIG)


def slot_of_marker(res: MatchResult, truth: np.ndarray, marker: int) -> int:
    """The slot that carries the truth marker most often."""
    used = res.row_slot >= 0
    return int(np.bincount(res.row_slot[used & (truth == marker)]).argmax())


# ------------------------------------------------------------------------------------------
# Accuracy


def test_noiseless_exact_with_true_rig() -> None:
    s = session(noise_px=0.0, dropout=0.0, ghost_rate=0.0, frames=200)
    res = match_take(s.rig, s.wand.observations, CONFIG)
    truth = s.wand.truth_marker
    real = truth >= 0
    assert np.all(res.row_reason[real] == BLOB_USED)
    assert accuracy(res, truth) == 1.0
    assert np.all(res.row_reason[truth == MERGED] == BLOB_MERGED)
    # Identities: each track is one physical marker, and the samples equal the truth's.
    ref = truth_wand_samples(s.wand)
    perm = [slot_of_marker(res, truth, 0), slot_of_marker(res, truth, 1)]
    assert res.wand is not None
    np.testing.assert_array_equal(res.wand.mask, ref.mask[res.frame][:, perm])
    np.testing.assert_allclose(res.wand.uv_px, ref.uv_px[res.frame][:, perm], atol=0)
    assert res.stats.wand_valid.all()
    err = np.linalg.norm(res.points_w_mm - s.wand.points_w_mm[res.frame][:, perm], axis=2)
    assert err.max() < 0.5


def test_noiseless_exact_with_dlt_rig() -> None:
    s = session(noise_px=0.0, dropout=0.0, ghost_rate=0.0, frames=200)
    res = match_take(dlt_rig(s), s.wand.observations, CONFIG)
    truth = s.wand.truth_marker
    assert np.all(res.row_reason[truth >= 0] == BLOB_USED)
    assert accuracy(res, truth) == 1.0
    assert len(np.unique(res.track_id)) == 2


def test_realistic_take_with_dlt_rig(sess4: SimSession, res4: MatchResult) -> None:
    truth = sess4.wand.truth_marker
    assert accuracy(res4, truth) >= 0.999
    assert recovered(res4, sess4.wand) >= 0.98
    st_ = res4.stats
    total = st_.blobs_used + st_.blobs_dropped_ghost + st_.blobs_dropped_merged
    np.testing.assert_array_equal(total + st_.blobs_dropped_unmatched, st_.blobs_total)
    assert int(st_.blobs_total.sum()) == len(sess4.wand.observations)
    assert np.count_nonzero(res4.row_used) == int(st_.blobs_used.sum())
    # Every simulated ghost is dropped, as ghost or unmatched.
    ghosts = truth == -1
    assert np.all(np.isin(res4.row_reason[ghosts], [BLOB_GHOST, BLOB_UNMATCHED]))
    # Samples: measured observations only, never a filled one.
    assert res4.wand is not None
    assert not np.any(res4.wand.mask & res4.filled)
    assert np.all(res4.wand.mask <= res4.measured)


def test_realistic_take_with_true_rig(sess4: SimSession) -> None:
    res = match_take(sess4.rig, sess4.wand.observations, CONFIG)
    assert accuracy(res, sess4.wand.truth_marker) >= 0.999
    assert recovered(res, sess4.wand) >= 0.99
    lengths = res.wand_length_mm[res.stats.wand_valid]
    assert np.median(np.abs(lengths - WAND)) < 2.0


def test_ring8_with_dlt_rig() -> None:
    s = session('ring8', seed=5, frames=150)
    res = match_take(dlt_rig(s), s.wand.observations, CONFIG)
    assert accuracy(res, s.wand.truth_marker) >= 0.999
    assert recovered(res, s.wand) >= 0.98


def test_offline_equals_incremental(sess4: SimSession, rig4: Rig, res4: MatchResult) -> None:
    obs = sess4.wand.observations
    matcher = Matcher(rig4, CONFIG)
    for i, f in enumerate(res4.frame[:150].tolist()):
        rows = np.flatnonzero(obs.frame == f)
        out = matcher.push(obs.take(rows))
        assert out.frame == f
        np.testing.assert_array_equal(out.track_id, res4.track_id[i])
        np.testing.assert_array_equal(out.measured, res4.measured[i])
        np.testing.assert_array_equal(out.filled, res4.filled[i])
        np.testing.assert_allclose(out.points_w_mm, res4.points_w_mm[i], atol=1e-9)
        np.testing.assert_array_equal(out.row_track_id, res4.row_track_id[rows])
        np.testing.assert_array_equal(out.row_reason, res4.row_reason[rows])
        assert out.stats == res4.stats.row(i)
    assert matcher.frames_pushed == 150
    assert matcher.totals['blobs_total'] == int(res4.stats.blobs_total[:150].sum())


# ------------------------------------------------------------------------------------------
# Ghosts, merged blobs, reference camera, occlusion


def _ghost_on_epipolar_line(s: SimSession, f: int, marker: int, far_mm: float) -> Array:
    """Pixel in camera 1 of a point on camera 0's ray through ``marker``, ``far_mm`` behind."""
    X = s.wand.points_w_mm[f, marker]
    c0 = s.rig.cameras[0].center_w_mm
    ray = (X - c0) / np.linalg.norm(X - c0)
    return s.rig.cameras[1].project((X + far_mm * ray)[None])[0]


@pytest.mark.parametrize('drop_true_blob', [False, True])
def test_ghost_on_epipolar_line_far_in_3d_is_rejected(
    sess4: SimSession, rig4: Rig, drop_true_blob: bool
) -> None:
    take = sess4.wand
    obs = take.observations
    f = 200
    ghost_uv = _ghost_on_epipolar_line(sess4, f, 0, 400.0)
    keep = np.ones(len(obs), dtype=bool)
    if drop_true_blob:
        keep &= ~((obs.frame == f) & (obs.cam_idx == 1) & (take.truth_marker == 0))
    new, truth = with_rows(take, keep, ghost_uv, f, 1)
    res = match_take(rig4, new, CONFIG)
    g = len(new) - 1
    assert res.row_reason[g] == BLOB_GHOST
    assert res.row_track_id[g] == -1
    fi = int(np.searchsorted(res.frame, f))
    assert res.stats.wand_valid[fi]
    assert res.stats.blobs_dropped_ghost[fi] >= 1
    assert accuracy(res, truth) >= 0.999


def test_ghost_on_epipolar_line_two_cameras_gated_by_track(sess4: SimSession) -> None:
    """Without a third view, the track's 3D gate rejects the far ghost."""
    take = sess4.wand
    obs = take.observations
    rig2 = Rig(sess4.rig.cameras[:2])
    f = 200
    ghost_uv = _ghost_on_epipolar_line(sess4, f, 0, 400.0)
    keep = obs.cam_idx < 2
    keep &= ~((obs.frame == f) & (obs.cam_idx == 1) & (take.truth_marker == 0))
    new, truth = with_rows(take, keep, ghost_uv, f, 1)
    new = Observations(rig2.names, new.frame, new.cam_idx, new.uv_px, new.label)
    res = match_take(rig2, new, CONFIG)
    g = len(new) - 1
    assert res.row_track_id[g] == -1
    assert res.row_reason[g] != BLOB_USED
    assert accuracy(res, truth) >= 0.995


def test_reference_camera_switch(sess4: SimSession, rig4: Rig) -> None:
    """Camera 0 (the reference) loses marker 1 for 40 frames; the others keep it."""
    take = sess4.wand
    obs = take.observations
    lost = (obs.frame >= 100) & (obs.frame < 140) & (obs.cam_idx == 0) & (take.truth_marker == 1)
    new, truth = with_rows(take, ~lost)
    matcher = Matcher(rig4, CONFIG)
    ids = set()
    refs = {}
    for f in range(160):
        out = matcher.push(new.take(new.frame == f), frame=f)
        rows = np.flatnonzero(new.frame == f)
        marker1 = out.row_track_id[truth[rows] == 1]
        if marker1.size and 90 <= f < 150:
            ids.update(marker1.tolist())
        if f == 120:
            refs = {m.track_id: m.reference_camera for m in out.markers}
            slot1 = int(out.row_slot[truth[rows] == 1][0])
            assert not out.measured[slot1, 0]
            assert out.measured[slot1, 1:].sum() >= 2
            assert out.point_measured[slot1]
            assert out.stats.wand_valid
    assert len(ids) == 1  # one identity through the switch
    assert sorted(refs.values()) == [0, 1]
    res = match_take(rig4, new, CONFIG)
    assert accuracy(res, truth) >= 0.999
    s1 = slot_of_marker(res, truth, 1)
    ref = res.reference_camera[:, s1]
    assert np.all(ref[100:140] >= 1) and np.mean(ref[:100] == 0) > 0.9


@pytest.mark.parametrize('gap', [10, 11])
def test_track_through_occlusion(sess4: SimSession, rig4: Rig, gap: int) -> None:
    take = sess4.wand
    obs = take.observations
    f0 = 150
    hidden = (obs.frame >= f0) & (obs.frame < f0 + gap) & (take.truth_marker == 1)
    new, truth = with_rows(take, ~hidden)
    res = match_take(rig4, new, CONFIG)
    assert res.wand is not None
    s1 = slot_of_marker(res, truth, 1)
    before = res.track_id[np.searchsorted(res.frame, f0 - 1), s1]
    after = res.track_id[np.searchsorted(res.frame, f0 + gap), s1]
    inside = np.searchsorted(res.frame, np.arange(f0, f0 + gap))
    if gap <= CONFIG.max_gap_frames:
        assert before == after
        assert np.all(res.point_filled[inside, s1])
        assert not np.any(res.point_measured[inside, s1])
        assert np.all(res.filled[inside, s1].sum(axis=1) >= 2)  # filled views, flagged
        err = np.linalg.norm(
            res.points_w_mm[inside, s1] - take.points_w_mm[f0 : f0 + gap, 1], axis=1
        )
        assert err.max() < 100.0
    else:
        assert before != after  # the track ended after max_gap_frames; a new one began
    assert not np.any(res.wand.mask[inside, s1])
    assert not np.any(res.stats.wand_valid[inside])
    assert not np.any(res.wand.mask & res.filled)
    assert accuracy(res, truth) >= 0.999


def test_single_camera_fallback_keeps_identity(sess4: SimSession, rig4: Rig) -> None:
    """Marker 1 seen by camera 2 only for 8 frames: matched in 2D to its prediction."""
    take = sess4.wand
    obs = take.observations
    f0, n = 250, 8
    hidden = (
        (obs.frame >= f0) & (obs.frame < f0 + n) & (take.truth_marker == 1) & (obs.cam_idx != 2)
    )
    new, truth = with_rows(take, ~hidden)
    res = match_take(rig4, new, CONFIG)
    s1 = slot_of_marker(res, truth, 1)
    rows = np.flatnonzero((new.frame >= f0) & (new.frame < f0 + n) & (truth == 1))
    assert rows.size >= n - 1
    assert np.all(res.row_slot[rows] == s1)
    assert np.all(res.row_reason[rows] == BLOB_USED)
    inside = np.searchsorted(res.frame, np.arange(f0, f0 + n))
    assert np.all(res.point_filled[inside, s1])
    assert res.wand is not None and not np.any(res.stats.wand_valid[inside])
    assert len(np.unique(res.track_id[:, s1])) == 1


def test_merged_blob_is_dropped_and_counted(sess4: SimSession, rig4: Rig) -> None:
    """A wand pointing along camera 0's view ray: its two blobs merge in camera 0."""
    rig = sess4.rig
    cam0 = rig.cameras[0]
    n = 60
    t = np.arange(n) / 120.0
    centre = np.array([250.0, 300.0, 500.0]) + np.stack(
        [200 * np.sin(2 * t), 150 * np.cos(3 * t), 100 * np.sin(t)], axis=1
    )
    towards = cam0.center_w_mm - centre
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    side = np.cross(towards, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    angle = np.where((t > 0.15) & (t < 0.3), 0.01, 0.6)[:, None]  # along the ray mid-take
    d = np.cos(angle) * towards + np.sin(angle) * side
    pts = np.stack([centre - 0.5 * WAND * d, centre + 0.5 * WAND * d], axis=1)
    take = observe(
        rig,
        pts,
        np.random.default_rng(3),
        name='wand',
        noise_px=0.15,
        dropout=0.0,
        ghost_rate=0.0,
        wand_length_mm=WAND,
    )
    truth = take.truth_marker
    assert np.any(truth == MERGED)
    res = match_take(rig4, take.observations, CONFIG)
    merged = truth == MERGED
    assert np.all(res.row_reason[merged] == BLOB_MERGED)
    assert int(res.stats.blobs_dropped_merged.sum()) >= int(merged.sum())
    assert res.wand is not None
    frames = np.unique(take.observations.frame[merged])
    fi = np.searchsorted(res.frame, frames)
    assert not np.any(res.wand.mask[fi, :, 0])  # no camera-0 sample from a merged blob
    assert np.all(res.stats.wand_valid[fi])  # the other three cameras still triangulate
    assert accuracy(res, truth) >= 0.999


def test_three_markers_generic() -> None:
    s = session(frames=120, seed=2)
    rng = np.random.default_rng(4)
    third = s.wand.points_w_mm.mean(axis=1) + np.array([0.0, 0.0, 180.0])
    pts = np.concatenate([s.wand.points_w_mm, third[:, None]], axis=1)
    take = observe(s.rig, pts, rng, name='three', noise_px=0.15, dropout=0.03, ghost_rate=0.01)
    res = match_take(dlt_rig(s), take.observations, MatcherConfig(expected_markers=3))
    assert res.wand is None
    assert res.track_id.shape[1] == 3
    assert accuracy(res, take.truth_marker) >= 0.999
    assert np.mean(res.point_measured.all(axis=1)) > 0.95


def test_two_camera_rig_uses_pairwise_hungarian() -> None:
    s = session(frames=150, seed=8, noise_px=0.1, dropout=0.0, ghost_rate=0.0)
    rig2 = Rig(s.rig.cameras[:2])
    obs = s.wand.observations
    keep = obs.cam_idx < 2
    new = Observations(
        rig2.names, obs.frame[keep], obs.cam_idx[keep], obs.uv_px[keep], obs.label[keep]
    )
    for cfg in (CONFIG, replace(CONFIG, image_term='centered', image_weight=0.2)):
        res = match_take(rig2, new, cfg)
        assert accuracy(res, s.wand.truth_marker[keep]) >= 0.99
        assert np.mean(res.stats.wand_valid) > 0.9


# ------------------------------------------------------------------------------------------
# Invariance


@pytest.fixture(scope='module')
def short_take(sess4: SimSession) -> tuple[Observations, np.ndarray]:
    obs = sess4.wand.observations
    keep = obs.frame < 40
    return obs.take(keep), sess4.wand.truth_marker[keep]


@settings(max_examples=8)
@given(seed=st.integers(0, 2**32 - 1))
def test_blob_and_camera_order_do_not_matter(
    seed: int, sess4: SimSession, rig4: Rig, short_take: tuple[Observations, np.ndarray]
) -> None:
    obs, _ = short_take
    rng = np.random.default_rng(seed)
    base = match_take(rig4, obs, CONFIG)
    # Shuffle rows, and permute the rig's cameras and the observations' camera list.
    rows = rng.permutation(len(obs))
    cam_perm = rng.permutation(len(rig4))  # new position -> old camera
    rig_p = Rig(tuple(rig4.cameras[i] for i in cam_perm))
    obs_perm = rng.permutation(len(rig4))
    names = tuple(obs.camera_names[i] for i in obs_perm)
    inv = np.argsort(obs_perm)
    shuffled = Observations(
        names, obs.frame[rows], inv[obs.cam_idx[rows]], obs.uv_px[rows], obs.label[rows]
    )
    res = match_take(rig_p, shuffled, CONFIG)
    np.testing.assert_array_equal(res.row_track_id, base.row_track_id[rows])
    np.testing.assert_array_equal(res.row_reason, base.row_reason[rows])
    np.testing.assert_array_equal(res.track_id, base.track_id)
    np.testing.assert_allclose(res.points_w_mm, base.points_w_mm, atol=1e-6)
    assert res.wand is not None and base.wand is not None
    np.testing.assert_array_equal(res.wand.mask, base.wand.mask[:, :, cam_perm])
    np.testing.assert_array_equal(res.wand.uv_px, base.wand.uv_px[:, :, cam_perm])


# ------------------------------------------------------------------------------------------
# Malformed input


def test_nan_centroid_is_refused() -> None:
    with pytest.raises(ObservationError, match='non-finite centroid'):
        Observations(
            ('cam0',), np.array([0]), np.array([0]), np.array([[np.nan, 1.0]]), np.array([-1])
        )


def test_camera_not_in_rig(rig4: Rig) -> None:
    obs = Observations(
        ('cam0', 'camX'),
        np.array([0, 0]),
        np.array([0, 1]),
        np.array([[10.0, 10.0], [20.0, 20.0]]),
        np.array([-1, -1]),
    )
    with pytest.raises(ObservationError, match="camera 'camX': not a camera of the rig"):
        match_take(rig4, obs, CONFIG)
    with pytest.raises(ObservationError, match="camera 'camX'"):
        Matcher(rig4, CONFIG).push(obs)


def test_subset_of_cameras_in_any_order(sess4: SimSession, rig4: Rig) -> None:
    obs = sess4.wand.observations
    keep = (obs.cam_idx != 2) & (obs.frame < 100)
    names = ('cam3', 'cam1', 'cam0')
    index = {'cam0': 2, 'cam1': 1, 'cam3': 0}
    cam = np.array([index[obs.camera_names[c]] for c in obs.cam_idx[keep]])
    sub = Observations(names, obs.frame[keep], cam, obs.uv_px[keep], obs.label[keep])
    res = match_take(rig4, sub, CONFIG)
    assert res.camera_names == rig4.names
    assert not res.measured[:, :, 2].any()
    assert accuracy(res, sess4.wand.truth_marker[keep]) >= 0.999


def test_empty_frame_and_empty_take(rig4: Rig) -> None:
    empty = Observations.empty(rig4.names)
    res = match_take(rig4, empty, CONFIG)
    assert len(res) == 0 and res.wand is not None and len(res.wand) == 0
    matcher = Matcher(rig4, CONFIG)
    out = matcher.push(empty, frame=3)
    assert out.stats.blobs_total == 0 and not out.stats.wand_valid
    assert out.markers == ()
    with pytest.raises(ObservationError, match='needs its frame number'):
        matcher.push(empty)


def test_push_errors(sess4: SimSession, rig4: Rig) -> None:
    obs = sess4.wand.observations
    matcher = Matcher(rig4, CONFIG)
    with pytest.raises(ObservationError, match='one frame at a time'):
        matcher.push(obs.take(obs.frame < 2))
    matcher.push(obs.take(obs.frame == 5))
    with pytest.raises(ObservationError, match='frame 5 after frame 5'):
        matcher.push(obs.take(obs.frame == 5))
    with pytest.raises(ObservationError, match='frame=7 but the blobs are of frame 6'):
        matcher.push(obs.take(obs.frame == 6), frame=7)
    matcher.reset()
    assert matcher.frames_pushed == 0
    matcher.push(obs.take(obs.frame == 0))


def test_blob_outside_image_is_counted_unmatched(sess4: SimSession, rig4: Rig) -> None:
    take = sess4.wand
    keep = take.observations.frame < 30
    new, _ = with_rows(take, keep, np.array([-40.0, 5000.0]), 10, 2)
    res = match_take(rig4, new, CONFIG)
    assert res.row_reason[-1] == BLOB_UNMATCHED
    assert res.stats.row(10).blobs_dropped_unmatched >= 1


def test_too_many_blobs_per_camera_are_counted(sess4: SimSession, rig4: Rig) -> None:
    take = sess4.wand
    obs = take.observations
    f = 20
    keep = obs.frame <= f
    rng = np.random.default_rng(0)
    extra = Observations(
        obs.camera_names,
        np.full(30, f),
        np.zeros(30, dtype=np.int64),
        rng.uniform(0, 1000, (30, 2)),
        np.full(30, -1),
    )
    new = Observations.concatenate([obs.take(keep), extra])
    cfg = replace(CONFIG, max_blobs_per_camera=8)
    res = match_take(rig4, new, cfg)
    st_ = res.stats.row(f)
    assert st_.blobs_total == int(np.count_nonzero(new.frame == f))
    assert st_.blobs_dropped_unmatched + st_.blobs_dropped_ghost >= 30 - 8


# ------------------------------------------------------------------------------------------
# Configuration


def test_config_from_mapping() -> None:
    cfg = MatcherConfig.from_mapping({'wand_length_mm': 250, 'epipolar_gate_px': 12})
    assert cfg.wand_length_mm == 250.0 and isinstance(cfg.epipolar_gate_px, float)
    assert MatcherConfig.from_mapping({'wand_length_mm': 0.0}).wand_length_mm is None
    with pytest.raises(ConfigError, match="unknown matcher parameter 'epipolar_gate'"):
        MatcherConfig.from_mapping({'epipolar_gate': 3.0})


@pytest.mark.parametrize(
    ('changes', 'match'),
    [
        ({'expected_markers': 0}, "'expected_markers': must be >= 1"),
        ({'epipolar_gate_px': -1.0}, "'epipolar_gate_px': must be > 0"),
        ({'reprojection_gate_px': float('nan')}, "'reprojection_gate_px': expected a finite"),
        ({'image_term': 'fancy'}, "'image_term': expected one of"),
        ({'image_weight': -0.5}, "'image_weight': must be >= 0"),
        ({'max_gap_frames': 2.5}, "'max_gap_frames': expected an integer"),
        ({'min_views_birth': 1}, "'min_views_birth': must be >= 2"),
        ({'track_alpha': 1.5}, "'track_alpha': must be <= 1"),
        ({'expected_markers': 3, 'wand_length_mm': 250.0}, 'a wand has 2 markers'),
    ],
)
def test_config_rejects(changes: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        MatcherConfig(**changes)  # type: ignore[arg-type]


def test_rig_needs_two_cameras(rig4: Rig) -> None:
    with pytest.raises(ConfigError, match='matching needs >= 2 cameras'):
        Matcher(Rig(rig4.cameras[:1]), CONFIG)


def test_a_frame_without_blobs_while_tracks_are_live(sess4: SimSession, rig4: Rig) -> None:
    """A frame with no blob at all (every camera occluded, or a rig frame that went out
    with only a camera that saw nothing) in the middle of tracked wand frames: nothing
    matched, no error (the live matcher node died of it: IndexError), and tracking goes
    on with the next frame."""
    obs = sess4.wand.observations
    matcher = Matcher(rig4, CONFIG)
    for f in range(20):
        matcher.push(obs.take(obs.frame == f), frame=f)
    out = matcher.push(Observations.empty(rig4.names), frame=20)
    assert out.stats.blobs_total == 0 and not out.stats.wand_valid
    one = obs.take((obs.frame == 21) & (obs.cam_idx == 0))  # one camera only
    assert not matcher.push(one, frame=21).stats.wand_valid
    empty_cam0 = Observations.empty(rig4.names)
    assert not matcher.push(empty_cam0, frame=22).stats.wand_valid
    assert matcher.push(obs.take(obs.frame == 23), frame=23).stats.wand_valid


def test_the_canonical_order_is_lexsorts() -> None:
    """_prepare's row order (two stable sorts, lexsort itself on a tie of u or a NaN u)
    is ``np.lexsort((v, u, cam, frame))``: ties of u within a frame and camera, equal
    rows, NaN and infinite pixels, negative and huge frame numbers."""
    from mocap_calib.core.matching.assignment import _canonical_order

    rng = np.random.default_rng(3)
    for trial in range(200):
        n = int(rng.integers(0, 300))
        frame = np.sort(rng.integers(-5, 40, n)) if trial % 2 else rng.integers(0, 40, n)
        cam = rng.integers(0, 4, n).astype(np.int64)
        uv = rng.uniform(0, 1000, (n, 2))
        if n > 10 and trial % 3 == 0:
            uv[rng.integers(0, n, 5), 0] = uv[0, 0]  # ties of u
        if n > 10 and trial % 5 == 0:
            uv[rng.integers(0, n, 3)] = [np.nan, 1.0]
        if n > 10 and trial % 7 == 0:
            uv[rng.integers(0, n, 3), 0] = np.inf
        if n > 10 and trial % 11 == 0:
            frame = frame + 2**61
        order = _canonical_order(frame, cam, uv, 4)
        np.testing.assert_array_equal(order, np.lexsort((uv[:, 1], uv[:, 0], cam, frame)))
