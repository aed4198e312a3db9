"""Matching a wand whose two ends are told apart (a ``label`` column: 0 and 1).

A wand whose balls differ in size (or colour) lets the camera or the blob detector say
which end a blob is: the CSV's ``label`` column, 0 for one end and 1 for the other. Then
no blob of one end may be paired with a blob of the other, in any camera or frame, and
the two slots are the two ends throughout (no identity swap, as an unlabelled wand
symmetric under end exchange can have). :func:`match_labelled_wand` matches each end on
its own blobs (:func:`~mocap_calib.core.matching.match_take` with one expected marker:
the same epipolar, support, tracking and gap-filling stages) and joins the two into the
two-slot :class:`~mocap_calib.core.matching.MatchResult` of a wand: slot 0 = label 0,
slot 1 = label 1, the wand-length gate applied to the joined frames. Blobs with another
label are counted ``unmatched``.

Without a label column, the blob sizes tell the ends of a wand whose balls differ
(:func:`label_ends_by_size`: small = 0, large = 1), and :func:`match_wand_take` is the one
entry every wand matching goes through (calibrate, the re-matching, validate, match).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.matching.config import BLOB_UNMATCHED, MatcherConfig
from mocap_calib.core.matching.results import FrameStatsTable, MatchResult
from mocap_calib.core.matching.streaming import match_take
from mocap_calib.core.observations import UNLABELLED, IntArray, Observations
from mocap_calib.core.samples import WandSamples

__all__ = [
    'WAND_END_LABELS',
    'SIZE_UNKNOWN',
    'has_wand_end_labels',
    'label_ends_by_size',
    'match_labelled_wand',
    'match_wand_take',
]

WAND_END_LABELS = (0, 1)
"""Labels of the two wand ends: slot 0 and slot 1."""


SIZE_UNKNOWN = 2
"""Label :func:`label_ends_by_size` gives a blob without a usable size (left unmatched)."""

_MIN_SIZE_VIEWS = 20
_MIN_CAMERA_VIEWS = 5


def label_ends_by_size(
    obs: Observations, *, min_ratio: float = 1.2, min_views: int = _MIN_SIZE_VIEWS
) -> Observations | None:
    """The blobs labelled by wand end from their sizes: 0 = the small ball, 1 = the large.

    The views with exactly two blobs say whether the balls differ: the median ratio of
    their larger to their smaller diameter is >= ``min_ratio`` (two equal balls give
    about the ratio of their depths, a few per cent on a capture volume's scale). In
    such a view the smaller blob is the small end (whatever the depth); in any other
    view (one blob, or ghosts beside the wand) a blob is the small end when its diameter
    is below its camera's threshold, the geometric mean of the median small and median
    large diameter of that camera's two-blob views. A blob without a size (NaN, 0) gets
    :data:`SIZE_UNKNOWN` and is left unmatched.

    Args:
        obs: a wand take whose ``size_px`` is known (the detector's or a ``size`` column).
        min_ratio: the median large / small diameter ratio from which the balls differ.
        min_views: two-blob views with both sizes needed to decide.

    Returns:
        The take with the labels, or None: no sizes, too few two-blob views, or balls of
        one size (then the ends are told apart by the matcher's tracking, as without
        sizes).
    """
    size = obs.size_px
    if size is None or len(obs) == 0:
        return None
    order = np.lexsort((obs.cam_idx, obs.frame))
    fr, cam = obs.frame[order], obs.cam_idx[order]
    new = np.ones(fr.size, dtype=bool)
    new[1:] = (fr[1:] != fr[:-1]) | (cam[1:] != cam[:-1])
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, fr.size))
    two = starts[counts == 2]
    a, b = order[two], order[two + 1]
    sa, sb = size[a], size[b]
    ok = np.isfinite(sa) & np.isfinite(sb) & (sa > 0) & (sb > 0)
    if int(ok.sum()) < min_views:
        return None
    a, b, sa, sb = a[ok], b[ok], sa[ok], sb[ok]
    lo, hi = np.minimum(sa, sb), np.maximum(sa, sb)
    if float(np.median(hi / lo)) < min_ratio:
        return None
    label = np.full(len(obs), SIZE_UNKNOWN, dtype=np.int64)
    usable = np.isfinite(size) & (size > 0)
    log_size = np.log(np.where(usable, size, 1.0))
    view_cam = obs.cam_idx[a]
    every = 0.5 * (float(np.median(np.log(lo))) + float(np.median(np.log(hi))))
    threshold = np.full(len(obs.camera_names), every)
    for c in range(len(obs.camera_names)):
        mine = view_cam == c
        if int(mine.sum()) >= _MIN_CAMERA_VIEWS:
            threshold[c] = 0.5 * (
                float(np.median(np.log(lo[mine]))) + float(np.median(np.log(hi[mine])))
            )
    label[usable] = (log_size[usable] >= threshold[obs.cam_idx[usable]]).astype(np.int64)
    small_a = sa < sb  # a two-blob view: by rank, whatever the depth
    label[a] = np.where(small_a, 0, 1)
    label[b] = np.where(small_a, 1, 0)
    return obs.with_labels(label)


def match_wand_take(rig: Rig, obs: Observations, config: MatcherConfig) -> MatchResult:
    """Match a wand take, its ends told apart when the take says which is which.

    A take whose blobs are labelled 0 / 1 (a ``label`` column) is matched end by end
    (:func:`match_labelled_wand`); one without labels but with blob sizes that differ
    between the ends (:func:`label_ends_by_size`) likewise; any other (or a matcher
    that does not expect 2 markers) by
    :func:`~mocap_calib.core.matching.streaming.match_take`.
    """
    if config.expected_markers == 2:
        if not np.any(obs.label != UNLABELLED):
            by_size = label_ends_by_size(obs)
            if by_size is not None:
                obs = by_size
        if has_wand_end_labels(obs):
            return match_labelled_wand(rig, obs, config)
    return match_take(rig, obs, config)


def has_wand_end_labels(obs: Observations) -> bool:
    """True when every blob carries a label and some carry each of 0 and 1."""
    return obs.has_labels and all(bool(np.any(obs.label == k)) for k in WAND_END_LABELS)


def match_labelled_wand(rig: Rig, obs: Observations, config: MatcherConfig) -> MatchResult:
    """Match a wand take whose blobs are labelled by end (module docstring).

    Args:
        rig: the cameras.
        obs: blobs with ``label`` 0 or 1 (other labels are left unmatched).
        config: the wand's matcher settings (``expected_markers`` 2); each end is matched
            with one expected marker and no length gate, the gate applies to the pair.

    Raises:
        ConfigError: ``config`` does not expect 2 markers, or an end has no blob.
    """
    if config.expected_markers != 2:
        raise ConfigError(
            f'labelled wand ends: the matcher must expect 2 markers, got {config.expected_markers}'
        )
    if obs.label.size and np.any(obs.label == UNLABELLED):
        n = int(np.count_nonzero(obs.label == UNLABELLED))
        raise ConfigError(
            f'labelled wand ends: {n} of {len(obs)} blobs have no label; label every blob 0 '
            'or 1 (the two ends), or none'
        )
    single = dataclasses.replace(config, expected_markers=1, wand_length_mm=None)
    parts = []
    for k in WAND_END_LABELS:
        rows = np.flatnonzero(obs.label == k)
        if rows.size == 0:
            raise ConfigError(f'labelled wand ends: no blob has label {k} (one wand end)')
        parts.append((rows, match_take(rig, obs.take(rows), single)))
    return _join(rig, obs, parts, config)


def _join(
    rig: Rig,
    obs: Observations,
    parts: list[tuple[IntArray, MatchResult]],
    config: MatcherConfig,
) -> MatchResult:
    frames = np.union1d(parts[0][1].frame, parts[1][1].frame)
    F, C = frames.size, len(rig)
    track_id = np.full((F, 2), -1, dtype=np.int64)
    uv = np.zeros((F, 2, C, 2))
    measured = np.zeros((F, 2, C), dtype=bool)
    filled = np.zeros((F, 2, C), dtype=bool)
    points = np.zeros((F, 2, 3))
    p_meas = np.zeros((F, 2), dtype=bool)
    p_fill = np.zeros((F, 2), dtype=bool)
    rms = np.zeros((F, 2))
    n = len(obs)
    row_track = np.full(n, -1, dtype=np.int64)
    row_slot = np.full(n, -1, dtype=np.int64)
    row_reason = np.full(n, BLOB_UNMATCHED, dtype=np.int8)
    counts = {
        k: np.zeros(F, dtype=np.int64) for k in ('total', 'used', 'ghost', 'merged', 'unmatched')
    }
    offset = 0
    for slot, (rows, r) in enumerate(parts):
        idx = np.searchsorted(frames, r.frame)
        tid = np.where(r.track_id[:, 0] >= 0, r.track_id[:, 0] + offset, -1)
        track_id[idx, slot] = tid
        uv[idx, slot] = r.uv_px[:, 0]
        measured[idx, slot] = r.measured[:, 0]
        filled[idx, slot] = r.filled[:, 0]
        points[idx, slot] = r.points_w_mm[:, 0]
        p_meas[idx, slot] = r.point_measured[:, 0]
        p_fill[idx, slot] = r.point_filled[:, 0]
        rms[idx, slot] = r.reprojection_rms_px[:, 0]
        used = r.row_track_id >= 0
        row_track[rows] = np.where(used, r.row_track_id + offset, -1)
        row_slot[rows] = np.where(r.row_slot >= 0, slot, -1)
        row_reason[rows] = r.row_reason
        s = r.stats
        for key, col in (
            ('total', s.blobs_total),
            ('used', s.blobs_used),
            ('ghost', s.blobs_dropped_ghost),
            ('merged', s.blobs_dropped_merged),
            ('unmatched', s.blobs_dropped_unmatched),
        ):
            np.add.at(counts[key], idx, col)
        offset = int(max(offset, int(tid.max(initial=-1)) + 1))
    # blobs of neither end: unmatched, in their frames
    other = np.flatnonzero(~np.isin(obs.label, WAND_END_LABELS))
    if other.size:
        pos = np.searchsorted(frames, obs.frame[other])
        inside = (pos < F) & (frames[np.minimum(pos, F - 1)] == obs.frame[other])
        np.add.at(counts['total'], pos[inside], 1)
        np.add.at(counts['unmatched'], pos[inside], 1)
    both = p_meas[:, 0] & p_meas[:, 1]
    length = np.where(both, np.linalg.norm(points[:, 0] - points[:, 1], axis=1), 0.0)
    length_ok = np.ones(F, dtype=bool)  # as match_take: a frame with one end keeps it
    if config.wand_length_mm is not None:
        length_ok = ~both | (np.abs(length - config.wand_length_mm) <= config.wand_length_tol_mm)
    stats = FrameStatsTable(
        frame=frames,
        blobs_total=counts['total'],
        blobs_used=counts['used'],
        blobs_dropped_ghost=counts['ghost'],
        blobs_dropped_merged=counts['merged'],
        blobs_dropped_unmatched=counts['unmatched'],
        wand_valid=both & length_ok,
    )
    mask = measured & length_ok[:, None, None]
    wand = WandSamples(rig.names, frames, np.where(mask[..., None], uv, 0.0), mask)
    return MatchResult(
        camera_names=rig.names,
        frame=frames,
        track_id=track_id,
        uv_px=uv,
        measured=measured,
        filled=filled,
        points_w_mm=points,
        point_measured=p_meas,
        point_filled=p_fill,
        reprojection_rms_px=rms,
        wand_length_mm=length,
        stats=stats,
        row_track_id=row_track,
        row_slot=row_slot,
        row_reason=row_reason,
        wand=wand,
    )
