"""Matching a wand whose ends are labelled (core.labelled_wand)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.matching import BLOB_UNMATCHED, MatcherConfig, match_take
from mocap_calib.core.matching.labelled import (
    SIZE_UNKNOWN,
    has_wand_end_labels,
    label_ends_by_size,
    match_labelled_wand,
    match_wand_take,
)
from mocap_calib.core.observations import Observations
from mocap_calib.core.static.calibrate import calibrate_static
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM, THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, simulate_session


@pytest.fixture(scope='module')
def labelled():  # type: ignore[no-untyped-def]
    """paper4 DLT rig; the wand take labelled by end (ghosts get a random end)."""
    sess = simulate_session(
        SimConfig(preset='paper4', static_frames=10, wand_frames=300, validation_frames=0),
        np.random.default_rng(11),
    )
    sizes = [(c.width_px, c.height_px) for c in sess.rig.cameras]
    rig = calibrate_static(sess.static.observations, THREE_AXIS_FRAME, sizes).rig
    take = sess.wand
    truth = take.truth_marker
    rnd = np.random.default_rng(0).integers(0, 2, truth.size)
    label = np.where(truth >= 0, truth, rnd)
    return rig, take, take.observations.with_labels(label)


def test_each_slot_is_one_wand_end_and_the_take_matches_as_well(labelled) -> None:  # type: ignore[no-untyped-def]
    rig, take, obs = labelled
    assert has_wand_end_labels(obs) and not has_wand_end_labels(take.observations)
    cfg = MatcherConfig(wand_length_mm=PAPER_WAND_LENGTH_MM)
    r = match_labelled_wand(rig, obs, cfg)
    used = r.row_slot >= 0
    real = take.truth_marker >= 0
    # every used blob of a real marker is in the slot of its end: no end swap, ever
    assert np.array_equal(r.row_slot[used & real], take.truth_marker[used & real])
    ids0, ids1 = (set(r.track_id[:, k][r.track_id[:, k] >= 0].tolist()) for k in (0, 1))
    assert ids0 and ids1 and not ids0 & ids1  # the ends' tracks are distinct
    plain = match_take(rig, take.observations, cfg)
    assert r.stats.wand_valid.sum() >= 0.98 * plain.stats.wand_valid.sum() > 250
    # the bookkeeping adds up per frame, and the wand samples are the valid frames'
    s = r.stats
    assert np.array_equal(
        s.blobs_total,
        s.blobs_used + s.blobs_dropped_ghost + s.blobs_dropped_merged + s.blobs_dropped_unmatched,
    )
    assert int(s.blobs_total.sum()) == len(obs)
    assert r.wand is not None and np.all(
        r.wand.mask.any(axis=(1, 2)) <= (r.measured.any(axis=(1, 2)))
    )
    lengths = r.wand_length_mm[s.wand_valid]
    assert abs(float(np.median(lengths)) - PAPER_WAND_LENGTH_MM) < 5.0


def test_other_labels_are_unmatched_and_bad_labelling_is_refused(labelled) -> None:  # type: ignore[no-untyped-def]
    rig, _, obs = labelled
    lab = np.array(obs.label)
    lab[:5] = 7
    r = match_labelled_wand(rig, obs.with_labels(lab), MatcherConfig())
    assert np.all(r.row_reason[:5] == BLOB_UNMATCHED) and int(r.stats.blobs_total.sum()) == len(
        obs
    )
    with pytest.raises(ConfigError, match='the matcher must expect 2 markers, got 3'):
        match_labelled_wand(rig, obs, MatcherConfig(expected_markers=3))
    lab[:5] = -1
    with pytest.raises(ConfigError, match='5 of .* blobs have no label; label every blob 0 or 1'):
        match_labelled_wand(rig, obs.with_labels(lab), MatcherConfig())
    with pytest.raises(ConfigError, match='no blob has label 1'):
        match_labelled_wand(rig, obs.with_labels(np.zeros(len(obs), np.int64)), MatcherConfig())


def _with_sizes(take, small: float, large: float):  # type: ignore[no-untyped-def]
    """The take's blobs with the simulator's diameters, end 0 scaled by ``small`` and end 1
    by ``large`` (a wand whose balls differ); ghosts keep theirs."""
    truth = take.truth_marker
    scale = np.where(truth == 0, small, np.where(truth == 1, large, 1.0))
    o = take.observations
    return Observations(o.camera_names, o.frame, o.cam_idx, o.uv_px, o.label, take.size_px * scale)


def test_wand_ends_are_labelled_by_blob_size(labelled) -> None:  # type: ignore[no-untyped-def]
    """Issue 14: balls of 14 and 20 mm (the simulator's diameter x 0.82 / 1.18) and no
    label column: the sizes label the ends and each slot is one end throughout."""
    rig, take, _ = labelled
    obs = _with_sizes(take, 0.82, 1.18)
    by_size = label_ends_by_size(obs)
    assert by_size is not None
    real = take.truth_marker >= 0
    right = float(np.mean(by_size.label[real] == take.truth_marker[real]))
    assert right > 0.99, right
    cfg = MatcherConfig(wand_length_mm=PAPER_WAND_LENGTH_MM)
    r = match_wand_take(rig, obs, cfg)
    used = (r.row_slot >= 0) & real
    assert np.mean(r.row_slot[used] == take.truth_marker[used]) > 0.999  # no end swap
    plain = match_take(rig, take.observations, cfg)
    assert r.stats.wand_valid.sum() >= 0.97 * plain.stats.wand_valid.sum()
    # the same balls without sizes: the matcher's slots follow its tracks, not the ends
    assert label_ends_by_size(take.observations) is None
    # a blob without a size is left out, not guessed
    sizes = np.array(obs.size_px)
    sizes[:10] = np.nan
    part = label_ends_by_size(Observations(*_columns(obs), sizes))
    assert part is not None and np.all(part.label[:10] == SIZE_UNKNOWN)
    # a label column wins over the sizes
    given = obs.with_labels(np.where(real, 1 - np.maximum(take.truth_marker, 0), 0))
    swapped = match_wand_take(rig, given, cfg)
    assert np.mean(swapped.row_slot[used] == 1 - take.truth_marker[used]) > 0.999


def _columns(obs):  # type: ignore[no-untyped-def]
    return obs.camera_names, obs.frame, obs.cam_idx, obs.uv_px, obs.label


def test_balls_of_one_size_are_not_labelled_by_size(labelled) -> None:  # type: ignore[no-untyped-def]
    """Equal balls (their blobs differ by the ratio of their depths only), and too few
    two-blob views, leave the take as it is: matched as without sizes."""
    rig, take, _ = labelled
    same = _with_sizes(take, 1.0, 1.0)
    assert label_ends_by_size(same) is None
    cfg = MatcherConfig(wand_length_mm=PAPER_WAND_LENGTH_MM)
    a, b = match_wand_take(rig, same, cfg), match_take(rig, take.observations, cfg)
    assert np.array_equal(a.row_slot, b.row_slot) and np.array_equal(a.track_id, b.track_id)
    few = _with_sizes(take, 0.8, 1.2).take(np.flatnonzero(take.observations.frame < 5))
    assert label_ends_by_size(few) is None


def test_a_size_column_is_read_and_written(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from mocap_calib.io.csv_layout import CsvLayout
    from mocap_calib.io.csvfiles import read_observations, write_observations

    path = tmp_path / 'w.csv'
    path.write_text('Frame,Camera,X,Y,Diameter\n0,cam0,10.5,20.5,6.25\n0,cam1,30,40,\n')
    layout = CsvLayout(columns={'frame': 'Frame', 'camera': 'Camera', 'u': 'X', 'v': 'Y',
                                'size': 'Diameter'})  # fmt: skip
    obs = read_observations(path, layout=layout)
    assert obs.size_px is not None and obs.size_px[0] == 6.25 and np.isnan(obs.size_px[1])
    write_observations(tmp_path / 'back.csv', obs)
    again = read_observations(tmp_path / 'back.csv')
    assert again.size_px is not None and again.size_px[0] == 6.25
    assert read_observations(tmp_path / 'back.csv').take(np.array([1])).size_px is not None
    path.write_text('frame,camera,u,v,size\n0,cam0,10.5,20.5,-1\n')
    with pytest.raises(ObservationError, match=r'w.csv:2: size must be >= 0 px, got -1'):
        read_observations(path)
    assert read_observations(tmp_path / 'back.csv', layout=CsvLayout()).size_px is not None
    plain = tmp_path / 'plain.csv'
    plain.write_text('frame,camera,u,v\n0,cam0,1,2\n')
    assert read_observations(plain).size_px is None


def test_every_rematch_pass_matches_the_labelled_ends() -> None:
    """Match, refine, re-match on a labelled take: every pass is matched end by end, so
    the samples the last refinement fitted hold label 0's blobs in slot 0 and label 1's
    in slot 1 (the unlabelled matcher orders the ends by position at each track start)."""
    from mocap_calib.core.pipeline import PipelineConfig, wand_stage

    sess = simulate_session(
        SimConfig(preset='paper4', static_frames=10, wand_frames=300, validation_frames=0),
        np.random.default_rng(11),
    )
    sizes = [(c.width_px, c.height_px) for c in sess.rig.cameras]
    static = calibrate_static(sess.static.observations, THREE_AXIS_FRAME, sizes)
    truth = sess.wand.truth_marker
    label = np.where(truth >= 0, truth, np.random.default_rng(0).integers(0, 2, truth.size))
    obs = sess.wand.observations.with_labels(label)
    stage = wand_stage(
        static.rig, static.samples, obs, THREE_AXIS_FRAME, PAPER_WAND_LENGTH_MM, PipelineConfig()
    )
    assert stage.rematch.passes >= 2 and len(stage.wand) > 250
    w = stage.wand
    end_of = {
        (int(f), int(c), float(u), float(v)): int(k)
        for f, c, (u, v), k in zip(obs.frame, obs.cam_idx, obs.uv_px, obs.label, strict=True)
    }
    fi, slot, cam = np.nonzero(w.mask)
    ends = [
        end_of[(int(w.frame[i]), int(c), *map(float, w.uv_px[i, k, c]))]
        for i, k, c in zip(fi, slot, cam, strict=True)
    ]
    assert np.array_equal(np.array(ends), slot)
