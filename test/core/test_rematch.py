"""Match, refine, re-match (core/rematch.py): static blobs, the frame check, the loop."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.gates import GateConfig, evaluate_gates
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.inliers import frame_errors
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.observations import Observations
from mocap_calib.core.pipeline import FRAME_OFFSET_SINCE, PipelineConfig, wand_stage
from mocap_calib.core.refine.optimize import finish_refine, refine
from mocap_calib.core.rematch import (
    RematchConfig,
    check_frames,
    frames_equal,
    lost_frames,
    match_refine,
    static_blob_rows,
    unexplained_views,
)
from mocap_calib.core.static.calibrate import calibrate_static
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.scenarios import Scenario, simulate_scenario
from mocap_calib.lab.simulate import (
    SimConfig,
    dlt_rig,
    simulate_session,
    truth_static_samples,
    truth_wand_samples,
)

L_MM = 250.03


@pytest.fixture(scope='module')
def session():  # type: ignore[no-untyped-def]
    cfg = SimConfig(
        preset='paper4',
        noise_px=0.15,
        dropout=0.0,
        ghost_rate=0.0,
        wand_frames=120,
        wand_stride=8,
        validation_frames=0,
    )
    return simulate_session(cfg, np.random.default_rng(41))


def test_static_blobs_are_found_and_moving_ones_kept(session) -> None:  # type: ignore[no-untyped-def]
    obs = session.wand.observations
    frames = np.unique(obs.frame)
    still = Observations(
        obs.camera_names,
        frames,
        np.zeros(frames.size, dtype=np.int64),
        np.tile([[400.3, 300.7]], (frames.size, 1))
        + np.random.default_rng(0).normal(0, 0.1, (frames.size, 2)),
        np.full(frames.size, -1, dtype=np.int64),
    )
    both = Observations.concatenate([obs, still])
    flagged = static_blob_rows(both, share=0.3, radius_px=1.0)
    assert np.all(flagged[len(obs) :])
    assert np.count_nonzero(flagged[: len(obs)]) <= 2  # a wand blob passing by, at most
    assert not np.any(static_blob_rows(both, share=0.0, radius_px=1.0))


def test_a_static_blob_counts_once_per_frame() -> None:
    """A cell's share is of the frames it holds a blob in: two blobs of one frame in it
    count once (25 of 100 frames with two blobs each is 25 %, not 50 %)."""
    frames = np.repeat(np.arange(25), 2)
    uv = np.tile([[400.2, 300.2], [400.6, 300.5]], (25, 1))
    moving = np.arange(25, 100)
    obs = Observations(
        ('c0',),
        np.concatenate([frames, moving]),
        np.zeros(50 + moving.size, dtype=np.int64),
        np.vstack([uv, np.column_stack([moving * 7.0, moving * 5.0])]),
        np.full(50 + moving.size, -1, dtype=np.int64),
    )
    assert np.all(static_blob_rows(obs, share=0.25, radius_px=1.0)[:50])
    assert not np.any(static_blob_rows(obs, share=0.3, radius_px=1.0))


def test_a_frame_with_two_cameras_swapped_is_lost_and_a_whole_one_is_not(session) -> None:  # type: ignore[no-untyped-def]
    obs = session.wand.observations
    wand = truth_wand_samples(session.wand)
    frames = [int(f) for f in wand.frame[wand.mask.all(axis=(1, 2))][:3]]
    assert len(frames) == 3  # three frames every camera saw both markers in
    take = obs.take(np.isin(obs.frame, frames))
    cam = take.cam_idx.copy()
    swap = take.frame == frames[0]  # cameras 0 and 1 swapped in the first frame
    cam[swap & (take.cam_idx == 0)], cam[swap & (take.cam_idx == 1)] = 1, 0
    few = (take.frame == frames[2]) & (take.cam_idx >= 2)  # the third: two cameras only
    take = Observations(take.camera_names, take.frame, cam, take.uv_px, take.label).take(~few)
    config = MatcherConfig()
    ought, lost = lost_frames(
        session.rig, take, config, L_MM,
        reprojection_gate_px=2.0, length_gate_mm=2.0, length_z=None, sigma_px=None,
    )  # fmt: skip
    assert ought == 2  # the third frame is not one that ought to hold a wand
    assert set(lost) == {frames[0]}
    assert 'cameras saw >= 2 blobs' in lost[frames[0]]
    empty = Observations.empty(obs.camera_names)
    assert lost_frames(
        session.rig, empty, config, L_MM,
        reprojection_gate_px=2.0, length_gate_mm=2.0, length_z=None, sigma_px=None,
    ) == (0, {})  # fmt: skip


def test_the_frame_check_drops_a_wrong_view_and_rejects_a_wrong_length(session) -> None:  # type: ignore[no-untyped-def]
    wand = truth_wand_samples(session.wand)
    wand = wand.take(wand.valid)
    uv = wand.uv_px.copy()
    uv[3, 0, 1] += 15.0  # one camera's blob of marker 0 in frame 3 is wrong
    bad = type(wand)(wand.camera_names, wand.frame, uv, wand.mask)
    check = check_frames(session.rig, bad, L_MM, reprojection_gate_px=3.0, length_gate_mm=5.0)
    assert check.dropped_views[3] == 1 and not check.wand.mask[3, 0, 1]
    assert check.dropped_views.sum() == 1
    short = check_frames(
        session.rig, wand, L_MM + 20.0, reprojection_gate_px=3.0, length_gate_mm=5.0
    )
    assert np.all(short.rejected) and not np.any(short.wand.valid)


def test_the_checks_points_are_its_kept_views_triangulation(session) -> None:  # type: ignore[no-untyped-def]
    """FrameCheck.points_w_mm (reused for the length SD and the unexplained views) is the
    triangulation of the valid frames from their kept views, views dropped in the first
    and the second pass among them; NaN for the rejected and invalid frames."""
    wand = truth_wand_samples(session.wand)
    wand = wand.take(wand.mask.all(axis=(1, 2)))  # every camera sees both markers
    uv = wand.uv_px.copy()
    uv[3, 0, 1] += 15.0  # dropped in the first pass
    uv[5, 1, 0] += 15.0
    uv[5, 1, 2] += 40.0  # two bad views: the second dropped in the second pass
    mask = wand.mask.copy()
    mask[7, 0, 2:] = False
    uv[7, 0, 1] += 40.0  # two views, one bad: marker 0 lost, the frame rejected
    bad = type(wand)(wand.camera_names, wand.frame, uv, mask)
    check = check_frames(
        session.rig, bad, L_MM, reprojection_gate_px=3.0, length_gate_mm=50.0, length_z=4.0,
        sigma_px=0.15,
    )  # fmt: skip
    assert check.dropped_views[3] == 1 and check.dropped_views[5] == 2 and check.rejected[7]
    f, _, c = mask.shape
    want, _ = triangulate(
        session.rig.cameras, uv.reshape(f * 2, c, 2), check.wand.mask.reshape(f * 2, c)
    )
    want = want.reshape(f, 2, 3)
    valid = check.wand.valid
    assert valid[3] and valid[5] and not valid[7]
    np.testing.assert_allclose(check.points_w_mm[valid], want[valid], rtol=0, atol=1e-9)
    assert np.all(np.isnan(check.points_w_mm[~valid]))
    obs = session.wand.observations
    np.testing.assert_array_equal(
        unexplained_views(session.rig, obs, check.wand, points_w_mm=check.points_w_mm),
        unexplained_views(session.rig, obs, check.wand),
    )


def test_the_check_takes_known_points_of_the_same_views_only(session, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """check_frames(known=(samples, points)): a marker with the same frame, mask and
    pixels as one of ``samples`` takes its point, every other marker is triangulated
    (another pixel, another view, the markers swapped, a frame not there); the check
    comes out equal to the bit to the one that triangulates everything."""
    from mocap_calib.core import rematch
    from mocap_calib.core.inliers import wand_points

    wand = truth_wand_samples(session.wand)
    wand = wand.take(np.flatnonzero(wand.mask.all(axis=(1, 2)))[:40])
    uv = wand.uv_px.copy()
    uv[3, 0, 1] += 15.0  # a view dropped
    uv[7, 1, 0] += 40.0
    bad = type(wand)(wand.camera_names, wand.frame, uv, wand.mask)
    # the known samples: frame 2 missing, frame 5's markers swapped, frame 9 one view
    # less, frame 11 one pixel moved (of a view the check keeps)
    k_uv = uv.copy()
    k_uv[5] = uv[5, ::-1]
    k_uv[11, 1, 2] += 1e-6
    k_mask = wand.mask.copy()
    k_mask[9, 0, 3] = False
    keep = np.arange(len(wand)) != 2
    known = type(wand)(wand.camera_names, wand.frame[keep], k_uv[keep], k_mask[keep])
    points = wand_points(session.rig, known)
    kw = {'reprojection_gate_px': 3.0, 'length_gate_mm': 50.0, 'length_z': 4.0, 'sigma_px': 0.15}
    rows: list[int] = []
    tri = rematch.triangulate

    def counted(cameras, uv_px, mask):  # type: ignore[no-untyped-def]
        rows.append(len(mask))
        return tri(cameras, uv_px, mask)

    monkeypatch.setattr(rematch, 'triangulate', counted)
    want = check_frames(session.rig, bad, L_MM, **kw)
    n_want = rows[0]
    rows.clear()
    got = check_frames(session.rig, bad, L_MM, known=(known, points), **kw)
    assert rows[0] == 2 + 2 + 1 + 1  # frames 2 and 5, marker 0 of frame 9, 1 of frame 11
    assert n_want == 2 * len(wand)
    for name in ('dropped_views', 'rejected', 'points_w_mm'):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
    assert frames_equal(got.wand, want.wand) and got.dropped_views[3] == 1
    wrong = points.copy()
    wrong[0, 0] += 1.0  # frame 0's marker 0 taken as given
    moved = check_frames(session.rig, bad, L_MM, known=(known, wrong), **kw)
    np.testing.assert_array_equal(moved.points_w_mm[0, 0], want.points_w_mm[0, 0] + 1.0)


def test_match_refine_stops_when_the_matches_stop_changing(session) -> None:  # type: ignore[no-untyped-def]
    ss = truth_static_samples(session)
    rig0 = dlt_rig(session, ss)
    calls = []

    def fit(w):  # type: ignore[no-untyped-def]
        calls.append(len(w))
        return refine(rig0, ss, w, THREE_AXIS_FRAME, L_MM, method='lm')

    out = match_refine(
        rig0,
        session.wand.observations,
        L_MM,
        MatcherConfig(),
        RematchConfig(),
        fit,
        lambda r: r.rig,
    )
    assert 1 <= out.passes <= 3 and len(calls) == out.passes
    assert out.converged
    assert len(out.history) == out.passes + 1
    truth = truth_wand_samples(session.wand)
    truth = truth.take(np.isin(truth.frame, out.wand.frame))
    # every matched view is the truth's (up to the order of the two markers)
    same = np.all((out.wand.uv_px == truth.uv_px) | ~out.wand.mask[..., None], axis=(1, 2, 3))
    swapped = np.all(
        (out.wand.uv_px == truth.uv_px[:, ::-1]) | ~out.wand.mask[..., None], axis=(1, 2, 3)
    )
    assert np.all(same | swapped)
    assert frames_equal(out.wand, out.wand)
    once = match_refine(
        rig0,
        session.wand.observations,
        L_MM,
        MatcherConfig(),
        RematchConfig(max_passes=1),
        fit,
        lambda r: r.rig,
    )
    assert once.passes == 1
    # the loop's frame errors are those of its last samples under its last rig, whichever
    # way it stopped, and the gates given them report what they compute themselves
    for mr in (out, once):
        again = frame_errors(mr.refined.rig, mr.wand, L_MM)
        for name in ('length_mm', 'reprojection_px', 'points_w_mm'):
            np.testing.assert_array_equal(getattr(mr.errors, name), getattr(again, name))
        shared = evaluate_gates(mr.refined.rig, mr.wand, L_MM, GateConfig(), errors=mr.errors)
        assert shared == evaluate_gates(mr.refined.rig, mr.wand, L_MM, GateConfig())


def test_match_refine_finishes_only_the_refinement_whose_samples_stand(session) -> None:  # type: ignore[no-untyped-def]
    """With ``draft_fn`` / ``finish_fn`` (AIRLS alone, then its maximum-likelihood step) a
    pass that may not be the last is drafted and the one whose samples stand finished:
    the result is ``refine_fn`` of the kept samples bit for bit, its errors the finished
    rig's; the ``max_passes``-th pass is refined whole (one pass: as without a draft)."""
    ss = truth_static_samples(session)
    rig0 = dlt_rig(session, ss)
    calls: list[str] = []

    def fit(w):  # type: ignore[no-untyped-def]
        calls.append('refine')
        return refine(rig0, ss, w, THREE_AXIS_FRAME, L_MM)

    def draft(w):  # type: ignore[no-untyped-def]
        calls.append('draft')
        return refine(rig0, ss, w, THREE_AXIS_FRAME, L_MM, ml_step=False)

    def finish(r):  # type: ignore[no-untyped-def]
        calls.append('finish')
        return finish_refine(r)

    def run(config, **kw):  # type: ignore[no-untyped-def]
        calls.clear()
        return match_refine(
            rig0, session.wand.observations, L_MM, MatcherConfig(), config, fit,
            lambda r: r.rig, **kw,
        )  # fmt: skip

    both = {'draft_fn': draft, 'finish_fn': finish}
    out = run(RematchConfig(), **both)
    assert out.converged and out.passes < 3
    assert calls == ['draft'] * out.passes + ['finish']
    again = refine(rig0, ss, out.wand, THREE_AXIS_FRAME, L_MM)
    np.testing.assert_array_equal(out.refined.x, again.x)
    assert out.refined.message == again.message and out.refined.ml_step is None
    errors = frame_errors(out.refined.rig, out.wand, L_MM)
    for name in ('length_mm', 'reprojection_px', 'points_w_mm'):
        np.testing.assert_array_equal(getattr(out.errors, name), getattr(errors, name))
    # the samples are those of the loop that refines whole on this clean take
    whole = run(RematchConfig())
    assert frames_equal(whole.wand, out.wand) and whole.passes == out.passes
    np.testing.assert_array_equal(whole.refined.x, out.refined.x)
    assert calls == ['refine'] * whole.passes
    # the last pass max_passes allows is refined whole, never drafted
    once = run(RematchConfig(max_passes=1), **both)
    assert calls == ['refine'] and once.passes == 1
    plain = run(RematchConfig(max_passes=1))
    np.testing.assert_array_equal(once.refined.x, plain.refined.x)
    assert once.history == plain.history and once.flagged == plain.flagged
    with pytest.raises(ConfigError, match='draft_fn and finish_fn'):
        run(RematchConfig(), draft_fn=draft)


@pytest.mark.parametrize(
    ('kw', 'match'),
    [
        ({'max_passes': 0}, 'max_passes'),
        ({'factor': -1.0}, 'factor'),
        ({'first_length_gate': 1.5}, 'first_length_gate'),
        ({'static_share': 2.0}, 'static_share'),
        ({'static_radius_px': 0.0}, 'static_radius_px'),
    ],
)
def test_rematch_config_refuses_bad_values(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        RematchConfig(**kw)  # type: ignore[arg-type]


def test_the_frame_offset_gates_a_run_with_its_own_static_take_only() -> None:
    """The frame moved 10 mm between the static and the wand take: a full run is refused
    by ``max_frame_offset_px``. A ``refine`` run has no static take of its own (its static
    samples are an earlier calibration's), so the same offset is a warning that a camera
    or the frame moved since, not that gate."""
    sim = SimConfig(preset='paper4', wand_frames=150, wand_stride=8, static_frames=10,
                    validation_frames=0)  # fmt: skip
    s = simulate_scenario(
        Scenario(sim=sim, fault='frame_moved_mm', amount=10.0), np.random.default_rng(43)
    )
    sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
    static = calibrate_static(s.static.observations, THREE_AXIS_FRAME, sizes)
    args = (static.rig, static.samples, s.wand.observations, THREE_AXIS_FRAME, L_MM)
    full = wand_stage(*args, PipelineConfig())
    gate = [r for r in full.gates.results if r.name == 'max_frame_offset_px']
    moved = {r.camera for r in gate if not r.passed}
    assert len(gate) == len(s.rig) and moved and not full.gates.passed
    again = wand_stage(*args, PipelineConfig(), static_this_run=False)
    assert not [r for r in again.gates.results if r.name.startswith('max_frame_offset')]
    warned = [r for r in again.gates.warnings if r.name == FRAME_OFFSET_SINCE]
    assert {r.camera for r in warned} == moved
    assert 'moved since the calibration' in warned[0].describe()


def test_the_selections_matching_serves_as_the_first_pass(session, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Offline, the frame selection matched the take with the static rig and the first
    pass's gates already: when it kept every blob, match_refine takes that matching as
    its first pass's (one matching less) and comes out the same; a matching of other
    blobs or another rig is not taken."""
    from dataclasses import replace

    from mocap_calib.core import pipeline, rematch

    obs = session.wand.observations
    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
    static = calibrate_static(session.static.observations, THREE_AXIS_FRAME, sizes)
    config = PipelineConfig()
    selected, unmatched, first = pipeline._select_wand_take(
        static.rig, obs, config, wand_length_mm=L_MM, take='wand', obj=THREE_AXIS_FRAME
    )
    assert len(selected) == len(obs) and first.answers(
        static.rig, selected, pipeline.take_matcher(config, config.matcher, L_MM)
    )
    calls: list[int] = []
    matched = rematch.match_wand_take

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(1)
        return matched(*args, **kwargs)

    monkeypatch.setattr(rematch, 'match_wand_take', counted)
    args = (static.rig, static.samples, selected, THREE_AXIS_FRAME, L_MM, config)
    again = wand_stage(*args, unmatched=unmatched)
    n_again = len(calls)
    calls.clear()
    reused = wand_stage(*args, unmatched=unmatched, first_matching=first)
    assert len(calls) == n_again - 1
    assert reused.rematch.history == again.rematch.history
    assert frames_equal(reused.wand, again.wand)
    for a, b in zip(reused.refined.rig.cameras, again.refined.rig.cameras, strict=True):
        assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist)
        assert np.array_equal(a.R_cw, b.R_cw) and np.array_equal(a.t_cw_mm, b.t_cw_mm)
    assert reused.gates.summary() == again.gates.summary()
    one_less = replace(first, obs=obs.take(np.arange(1, len(obs))))
    assert not one_less.answers(static.rig, selected, first.matcher)
    moved = replace(first, obs=replace(obs, uv_px=obs.uv_px + 1e-9))
    assert not moved.answers(static.rig, selected, first.matcher)
    assert not first.answers(replace(static.rig), selected, first.matcher)
    assert not first.answers(static.rig, selected, replace(first.matcher, fallback_gate_px=1.0))


def test_a_later_pass_starts_warm_where_the_last_one_ended(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """wand_stage refines the static stage's rig in every pass (the same cost); a later
    pass's AIRLS starts where the last one's reweighting ended, so it needs fewer
    reweightings than the first (paper4, 300 frames, 3 % dropout, 1 % ghosts: 9 then 2)."""
    from mocap_calib.core import pipeline

    cfg = SimConfig(preset='paper4', wand_frames=300, validation_frames=0)
    sim = simulate_session(cfg, np.random.default_rng(1))
    sizes = [(c.width_px, c.height_px) for c in sim.rig.cameras]
    static = calibrate_static(sim.static.observations, THREE_AXIS_FRAME, sizes)
    seen: list[tuple[object, object]] = []
    real = pipeline.refine_in_unit

    def spy(*args, warm_start=None, **kwargs):  # type: ignore[no-untyped-def]
        out = real(*args, warm_start=warm_start, **kwargs)
        seen.append((warm_start, out))
        return out

    monkeypatch.setattr(pipeline, 'refine_in_unit', spy)
    stage = wand_stage(
        static.rig, static.samples, sim.wand.observations, THREE_AXIS_FRAME, L_MM,
        PipelineConfig(),
    )  # fmt: skip
    assert stage.rematch.passes >= 2 and len(seen) == stage.rematch.passes
    assert seen[0][0] is None
    first = seen[0][1]
    for (_, prev), (warm, out) in zip(seen[:-1], seen[1:], strict=True):
        assert warm is prev.warm and warm is not None  # type: ignore[attr-defined]
        assert out.iterations < first.iterations  # type: ignore[attr-defined]
