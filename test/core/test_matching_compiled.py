"""The compiled cross-camera matching (core.matching.kernels) against the numpy reference.

``assignment.COMPILED`` switches three-or-more-camera frames between the numba kernels and
the vectorised numpy ``_dense_match``; every decision (tracks, views, blob reasons, slots)
must be the same and every coordinate the same to rounding. Two-camera rigs always take
the numpy path.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from mocap_calib.core.geometry import epipolar
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.matching import assignment, streaming, tracking
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.results import MatchResult
from mocap_calib.core.matching.streaming import Matcher, match_take
from mocap_calib.core.observations import Observations
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM
from mocap_calib.lab.simulate import SimConfig, SimSession, dlt_rig, simulate_session

CONFIG = MatcherConfig(wand_length_mm=PAPER_WAND_LENGTH_MM)


def session(preset: str, *, frames: int, seed: int = 11, **kw: float) -> SimSession:
    cfg = SimConfig(
        preset=preset, wand_frames=frames, validation_frames=0, validation_lengths_mm=(), **kw
    )  # type: ignore[arg-type]
    return simulate_session(cfg, np.random.default_rng(seed))


DISCRETE = (
    'frame',
    'track_id',
    'measured',
    'filled',
    'point_measured',
    'point_filled',
    'row_track_id',
    'row_slot',
    'row_reason',
)
FLOATS = ('uv_px', 'points_w_mm', 'reprojection_rms_px', 'wand_length_mm')


@pytest.fixture()
def reference() -> Iterator[None]:
    """Run the test body's matching with the numpy reference, then restore the switch."""
    before = assignment.COMPILED, streaming.COMPILED, tracking.COMPILED
    assignment.COMPILED = streaming.COMPILED = tracking.COMPILED = False
    try:
        yield
    finally:
        assignment.COMPILED, streaming.COMPILED, tracking.COMPILED = before


def both(
    rig_session: SimSession, config: MatcherConfig, rig: Rig | None = None
) -> tuple[MatchResult, MatchResult]:
    rig = dlt_rig(rig_session) if rig is None else rig
    obs = rig_session.wand.observations
    flags = (assignment, epipolar, streaming, tracking)
    before = [module.COMPILED for module in flags]
    try:
        for module in flags:
            module.COMPILED = False
        ref = match_take(rig, obs, config)
        for module in flags:
            module.COMPILED = True
        new = match_take(rig, obs, config)
    finally:
        for module, flag in zip(flags, before, strict=True):
            module.COMPILED = flag
    return ref, new


def assert_same(ref: MatchResult, new: MatchResult) -> None:
    for name in DISCRETE:
        np.testing.assert_array_equal(getattr(new, name), getattr(ref, name), err_msg=name)
    for name in FLOATS:
        np.testing.assert_allclose(
            getattr(new, name), getattr(ref, name), rtol=0, atol=1e-9, err_msg=name
        )
    np.testing.assert_array_equal(new.stats.wand_valid, ref.stats.wand_valid)
    assert new.stats.totals() == ref.stats.totals()


@pytest.mark.parametrize(
    ('preset', 'changes'),
    [
        ('paper4', {}),
        ('paper4', {'image_term': 'centered', 'image_weight': 1.0}),
        ('paper4', {'image_term': 'raw', 'image_weight': 0.5, 'extra_candidates': 4}),
        ('ring8', {}),
    ],
)
def test_compiled_equals_numpy(preset: str, changes: dict[str, object]) -> None:
    sess = session(preset, frames=150, ghost_rate=0.5, dropout=0.05, noise_px=0.2)
    config = MatcherConfig.from_mapping({'wand_length_mm': PAPER_WAND_LENGTH_MM, **changes})
    ref, new = both(sess, config)
    assert int(np.count_nonzero(ref.stats.wand_valid)) > 100
    assert_same(ref, new)


def test_distorted_rig_compiled_equals_numpy() -> None:
    """The true rig has lens distortion: undistortion compiled too, the same results."""
    sess = session('paper4', frames=150, ghost_rate=0.5)
    assert any(np.any(c.dist != 0) for c in sess.rig.cameras)
    ref, new = both(sess, CONFIG, rig=sess.rig)
    assert int(np.count_nonzero(ref.stats.wand_valid)) > 100
    assert_same(ref, new)


def test_undistortion_equal_to_the_last_bit() -> None:
    """The compiled Newton iteration is numpy's, operation for operation."""
    rng = np.random.default_rng(3)
    n = 500
    dist = np.column_stack(
        [
            rng.uniform(-0.4, 0.2, n),
            rng.uniform(-0.1, 0.2, n),
            rng.uniform(-2e-3, 2e-3, n),
            rng.uniform(-2e-3, 2e-3, n),
            rng.uniform(-0.05, 0.05, n),
        ]
    )
    xy_d = rng.uniform(-0.6, 0.6, (n, 2))
    from mocap_calib.core.geometry.camera import undistort_normalized
    from mocap_calib.core.geometry.kernels import undistort_rows

    want = undistort_normalized(xy_d, dist)
    got = np.empty((n, 2))
    undistort_rows(xy_d, dist, 50, 1e-15, got)
    np.testing.assert_array_equal(got, want)
    sess = session('ring8', frames=5)
    geo = epipolar.RigGeometry.from_rig(sess.rig)
    obs = sess.wand.observations
    before = epipolar.COMPILED
    try:
        epipolar.COMPILED = False
        ref = geo.undistort(obs.cam_idx, obs.uv_px)
        epipolar.COMPILED = True
        np.testing.assert_array_equal(geo.undistort(obs.cam_idx, obs.uv_px), ref)
    finally:
        epipolar.COMPILED = before


def test_crowded_frames_take_the_hungarian_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ghost-heavy frames where two candidates want one blob: solved the same way."""
    calls = []
    real = epipolar.assign_gated

    def counting(cost: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
        calls.append(cost.shape)
        return real(cost, gate)

    monkeypatch.setattr(assignment, 'assign_gated', counting)
    sess = session('paper4', frames=120, ghost_rate=4.0, noise_px=0.3, seed=5)
    config = MatcherConfig(wand_length_mm=PAPER_WAND_LENGTH_MM, extra_candidates=4)
    before = assignment.COMPILED
    try:
        assignment.COMPILED = True
        n0 = len(calls)
        new = match_take(dlt_rig(sess), sess.wand.observations, config)
        assert len(calls) > n0
        assignment.COMPILED = False
        ref = match_take(dlt_rig(sess), sess.wand.observations, config)
    finally:
        assignment.COMPILED = before
    assert_same(ref, new)


def test_live_compiled_equals_offline_reference(reference: None) -> None:
    """Frames pushed one by one through the compiled path equal the numpy take."""
    sess = session('paper4', frames=120, ghost_rate=0.5)
    rig = dlt_rig(sess)
    obs = sess.wand.observations
    ref = match_take(rig, obs, CONFIG)
    assignment.COMPILED = streaming.COMPILED = tracking.COMPILED = True
    matcher = Matcher(rig, CONFIG)
    for i, f in enumerate(ref.frame.tolist()):
        rows = np.flatnonzero(obs.frame == f)
        out = matcher.push(obs.take(rows))
        np.testing.assert_array_equal(out.track_id, ref.track_id[i])
        np.testing.assert_array_equal(out.measured, ref.measured[i])
        np.testing.assert_array_equal(out.row_reason, ref.row_reason[rows])
        np.testing.assert_array_equal(out.row_slot, ref.row_slot[rows])
        np.testing.assert_allclose(out.points_w_mm, ref.points_w_mm[i], rtol=0, atol=1e-9)


def test_frame_without_pairs_and_empty_frame() -> None:
    """Blobs in one camera only (no pair hypothesis), then nothing: no candidate."""
    sess = session('paper4', frames=5)
    rig = dlt_rig(sess)
    matcher = Matcher(rig, CONFIG)
    uv = np.array([[100.0, 100.0], [200.0, 220.0]])
    one_cam = Observations(
        rig.names, np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64), uv, np.full(2, -1)
    )
    out = matcher.push(one_cam)
    assert not out.point_measured.any()
    assert out.stats.blobs_dropped_unmatched == 2
    out = matcher.push(Observations.empty(rig.names), frame=1)
    assert out.stats.blobs_total == 0


@pytest.mark.parametrize(
    ('preset', 'ghosts', 'changes'),
    [
        ('paper4', 0.5, {'merge_separation_px': 120.0}),
        ('paper4', 4.0, {'extra_candidates': 4}),  # crowded: the Hungarian step in kernels
        ('ring8', 1.0, {}),
    ],
)
def test_live_push_compiled_equals_numpy_frame_by_frame(
    preset: str, ghosts: float, changes: dict[str, float]
) -> None:
    """Each pushed frame's rows, tracks, merged and gap-filled views, reasons and stats:
    the compiled single-frame path (``streaming._prepare_pushed``, ``_finish``, the
    tracker's ``track_all``) equals the numpy one (distorted rig: filled views distorted;
    a wide merge separation so that merged blobs occur; dropout: tracks lost and born)."""
    sess = session(preset, frames=200, ghost_rate=ghosts, dropout=0.15, noise_px=0.3, seed=4)
    config = MatcherConfig.from_mapping({'wand_length_mm': PAPER_WAND_LENGTH_MM, **changes})
    obs = sess.wand.observations
    matchers = {flag: Matcher(sess.rig, config) for flag in (False, True)}
    merged = filled = 0
    before = streaming.COMPILED, tracking.COMPILED
    try:
        for f in np.unique(obs.frame).tolist():
            rows = np.flatnonzero(obs.frame == f)
            out = {}
            for flag, matcher in matchers.items():
                streaming.COMPILED = tracking.COMPILED = flag
                out[flag] = matcher.push(obs.take(rows))
            ref, new = out[False], out[True]
            for name in DISCRETE:
                np.testing.assert_array_equal(getattr(new, name), getattr(ref, name), name)
            for name in FLOATS:
                np.testing.assert_allclose(
                    getattr(new, name), getattr(ref, name), rtol=0, atol=1e-9, err_msg=name
                )
            assert new.stats == ref.stats
            merged += ref.stats.blobs_dropped_merged
            filled += int(np.count_nonzero(ref.filled))
    finally:
        streaming.COMPILED, tracking.COMPILED = before
    assert merged > 0 or 'merge_separation_px' not in changes
    assert filled > 0


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_pushed_frame_rows_equal_numpy(seed: int) -> None:
    """The compiled sort, undistortion and rank of a pushed frame (``_prepare_pushed``)
    equal ``assignment._prepare``'s to the bit: ties, NaN, blobs outside the image and
    beyond ``max_blobs_per_camera``, on a distorted rig."""
    sess = session('paper4', frames=3)
    geo = epipolar.RigGeometry.from_rig(sess.rig)
    config = MatcherConfig(max_blobs_per_camera=5)
    rng = np.random.default_rng(seed)
    n = 40
    cam = rng.integers(0, 4, n)
    uv = rng.uniform(-30.0, 1300.0, (n, 2)).round(0)  # rounded: ties in u and v
    uv[rng.random(n) < 0.1, 0] = np.nan
    uv[rng.random(n) < 0.1, 1] = np.inf
    uv[5:8] = uv[0]  # identical rows keep their input order
    cam[5:8] = cam[0]
    ref = assignment._prepare(geo, config, np.zeros(n, dtype=np.int64), cam, uv, np.zeros(1, int))
    new = streaming._prepare_pushed(geo, config, cam, uv, 0)
    for name in ('order', 'fpos', 'cam', 'xy_n', 'uvi', 'ok', 'rank', 'frames', 'start'):
        np.testing.assert_array_equal(getattr(new, name), getattr(ref, name), err_msg=name)
    np.testing.assert_array_equal(new.uv_px, ref.uv_px)
    assert ref.ok.any() and not ref.ok.all()
    assert (ref.rank >= config.max_blobs_per_camera).any()
