"""Matching a wand whose ends are labelled (core.labelled_wand)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.matching import BLOB_UNMATCHED, MatcherConfig, match_take
from mocap_calib.core.matching.labelled import has_wand_end_labels, match_labelled_wand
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
