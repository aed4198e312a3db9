"""Cross-camera matching, tracking and gap filling of wand blobs (paper section 2.3.1).

Input: unlabelled blob centroids of every camera per synchronised frame
(:class:`Observations`) and a rig (at this stage the static DLT one, so gates are
generous). Output: per frame and per marker identity ("slot"; two for the wand) the blob
each camera contributed, the triangulated position, gap-filled predictions, the reason
every dropped blob was dropped, and :class:`WandSamples` for the optimiser.

How one frame is matched
------------------------
1. **Ideal pixels.** Blobs are undistorted (normalised coordinates, then ``K``), so that
   epipolar lines are straight (:mod:`mocap_calib.core.geometry.epipolar`).
2. **Pair hypotheses (eq. 7-9).** For every camera pair ``(a, b)`` and every blob pair,
   the symmetric epipolar distance (eq. 8) from the pair's fundamental matrix (eq. 7)
   gates the pair (``epipolar_gate_px``); a gated pair is triangulated (two-view linear
   triangulation, eq. 6) into a 3D hypothesis.
3. **Confirmation in all views.** Every hypothesis is projected into every camera; its
   *support* is the set of cameras with a blob within ``reprojection_gate_px`` of the
   projection. Hypotheses are ranked by support, then by a cost: the mean reprojection
   error of the supporting blobs plus ``image_weight`` times the image-distance term of
   eq. 9 of the generating pair (see below).
4. **Selection.** Greedily, per frame: the best hypothesis becomes a marker candidate and
   claims its supporting blobs; hypotheses built on a claimed blob or within
   ``duplicate_radius_mm`` of the candidate die, and the support of the others is
   recounted without the claimed blobs. With two cameras there is no third view: the
   pair is then assigned as in the paper, by the Hungarian algorithm on the eq. 9 cost
   (epipolar distance + weighted image term) among the pairs within the epipolar gate.
5. **Assignment.** Each candidate is re-triangulated from its supporting views; then, per
   camera, blobs are assigned to candidates by the Hungarian algorithm on the reprojection
   error (only where two candidates want the same blob; elsewhere the nearest blob is
   the optimum), looking twice as far as ``reprojection_gate_px`` and then keeping
   only the pairs within it. Candidates whose views changed are triangulated again, and
   the worst view is dropped once if it is outside the gate; a candidate needs two views.
6. **Tracking** (:mod:`mocap_calib.core.matching.tracking`): identities along time (Hungarian on
   the 3D distance to constant-velocity predictions), 2D fallback for markers seen by one
   camera, gap filling of short losses.
7. **Merged blobs.** Where two *tracked* markers project within ``merge_separation_px``
   of each other in a camera and only one of them got a blob there, lying near both
   projections, that blob is the two markers merged in the image (it sits between them
   and fits neither): it is dropped (``merged``) and is no calibration observation.

The image-distance term of eq. 9
--------------------------------
Eq. 9 adds ``||(u_i, v_i) - (u_j, v_j)||`` to the epipolar distance. Between two
different cameras that raw pixel distance is mostly the pair's disparity, of the same
size for right and wrong partners, so by default it has no weight
(``image_weight = 0``): the ranking is by support and reprojection error, which are
meaningful. ``image_term='raw'`` with ``image_weight=1`` is the paper's literal form;
``image_term='centered'`` measures each blob relative to its view's blob centroid, which
helps neighbouring cameras of similar orientation (the paper's stand) to tell apart two
markers on one epipolar line. Both are in ideal pixels of the two cameras.

Why all pairs and not one reference camera
------------------------------------------
The paper aligns every camera to a reference camera (the first; another one where the
reference lost the marker) with a pairwise Hungarian assignment on eq. 9. With the initial
rig the epipolar distance of true pairs reaches 10-30 px, and 10-20 % of *wrong* wand pairs
fall below such a gate (both markers near one epipolar line, e.g. a wand parallel to the
baseline): one pairwise assignment is then a coin toss, and a wrong pairing with the
reference corrupts every view aligned to it. Seeding from *every* pair and confirming by
reprojection in *all* views makes each marker stand on its best-conditioned pair and on
the consensus of the other cameras; the reference camera of the paper becomes implicit:
any camera that sees the marker can seed it, so the "switch" when the first camera loses
a marker needs no special case (each matched marker reports its reference camera, the
first rig camera that measured it). The cost is ``C (C - 1) / 2`` small dense problems
per frame, vectorised over blobs, pairs and frames.

Blob accounting (per frame; the counts add up to ``blobs_total``)
------------------------------------------------------------------
* ``used``: part of a matched marker (including single-view fallback observations);
* ``merged``: two markers merged into one blob (step 7);
* ``ghost``: had an epipolar partner but is inconsistent with every accepted 3D marker
  (or belongs to a consistent 3D point for which no identity is free);
* ``unmatched``: no epipolar partner in any other camera (a blob seen by one camera only,
  e.g. a stray reflection), outside the image, or beyond ``max_blobs_per_camera``.

Gap-filled samples (predictions of a marker that was not triangulated, and projections
into cameras that did not see it) are flagged ``filled``; they never enter
:attr:`MatchResult.wand`'s mask.

The offline :func:`match_take` and the incremental :class:`Matcher` run the same
functions: cross-camera matching vectorised over a batch of frames (a whole take, or the
one pushed frame), then the tracker frame by frame.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.epipolar import (
    BoolArray,
    IntArray,
    RigGeometry,
)
from mocap_calib.core.matching import assignment
from mocap_calib.core.matching.assignment import (
    _camera_map,
    _Cands,
    _cross_view,
    _prepare,
    _project_normalized,
    _Rows,
)
from mocap_calib.core.matching.config import (
    _KEY_SCALE,
    _RIDGE,
    BLOB_GHOST,
    BLOB_MERGED,
    BLOB_REASONS,
    BLOB_UNMATCHED,
    BLOB_USED,
    Int8Array,
    MatcherConfig,
)
from mocap_calib.core.matching.results import FrameStatsTable, MatchedFrameResult, MatchResult
from mocap_calib.core.matching.tracking import Tracker
from mocap_calib.core.observations import Observations
from mocap_calib.core.samples import WandSamples

__all__ = ['Matcher', 'match_take']

_log = logging.getLogger(__name__)

#: A frame's merged views, filled views, blob reasons and stats (:func:`_finish`) by the
#: compiled :func:`~mocap_calib.core.matching.kernels.finish_frames` unless
#: ``MOCAP_CALIB_NUMBA=0``; the numpy :func:`_finish_numpy` is the reference it is tested
#: against (``test/core/test_matching_compiled.py``).
COMPILED: bool = os.environ.get('MOCAP_CALIB_NUMBA', '1') != '0'


@dataclass(frozen=True, slots=True, eq=False)
class _Slots:
    """Tracker output of F frames (M slots, C cameras); rows index the sorted rows."""

    track_id: IntArray  # (F, M)
    rows: IntArray  # (F, M, C)
    X: Array  # (F, M, 3)
    measured: BoolArray  # (F, M)
    filled: BoolArray  # (F, M)
    rms: Array  # (F, M)


def _track(tracker: Tracker, rows: _Rows, cands: _Cands, c_count: int) -> _Slots:
    F = int(rows.frames.size)
    M = tracker.n_slots
    track_id = np.full((F, M), -1, dtype=np.int64)
    srows = np.full((F, M, c_count), -1, dtype=np.int64)
    X = np.zeros((F, M, 3))
    pm = np.zeros((F, M), dtype=bool)
    pf = np.zeros((F, M), dtype=bool)
    rms = np.zeros((F, M))
    free = rows.ok
    start = rows.start.tolist()
    frames = rows.frames.tolist()
    sel = np.zeros((F, M), dtype=np.int64)
    i = 0
    while i < F:
        # the common frames from i on in one call (the tracker's compiled run), their
        # slots gathered at once: what step returns for each (Tracker.run_tracked)
        end = tracker.run_tracked(rows.frames, i, cands.X, cands.ok, sel)
        if end > i:
            fr = np.arange(i, end)[:, None]
            track_id[i:end] = tracker.track_ids
            srows[i:end] = cands.rows[fr, sel[i:end]]
            X[i:end] = cands.X[fr, sel[i:end]]
            pm[i:end] = True
            rms[i:end] = cands.rms[fr, sel[i:end]]
            i = end
            if i == F:
                break
        s0, s1 = start[i], start[i + 1]
        cr = cands.rows[i]
        step = tracker.step(
            frames[i],
            cands.X[i],
            cands.ok[i],
            np.where(cr >= 0, cr - s0, -1),
            cands.rms[i],
            rows.cam[s0:s1],
            rows.xy_n[s0:s1],
            free[s0:s1],
        )
        track_id[i] = step.track_id
        srows[i] = np.where(step.rows >= 0, step.rows + s0, -1)
        X[i] = step.points_w_mm
        pm[i] = step.point_measured
        pf[i] = step.point_filled
        rms[i] = step.reprojection_rms_px
        i += 1
    return _Slots(track_id, srows, X, pm, pf, rms)


@dataclass(frozen=True, slots=True, eq=False)
class _Finished:
    uv_px: Array
    measured: BoolArray
    filled: BoolArray
    wand_length_mm: Array
    length_ok: BoolArray
    stats: FrameStatsTable
    row_track_id: IntArray
    row_slot: IntArray
    row_reason: Int8Array


def _frame_stats(frames: IntArray, counts: IntArray, wand_valid: BoolArray) -> FrameStatsTable:
    """Per-frame stats from ``counts`` (F, len(BLOB_REASONS)), the blobs per reason."""
    return FrameStatsTable(
        frame=frames.copy(),
        blobs_total=counts.sum(axis=1),
        blobs_used=counts[:, BLOB_USED],
        blobs_dropped_ghost=counts[:, BLOB_GHOST],
        blobs_dropped_merged=counts[:, BLOB_MERGED],
        blobs_dropped_unmatched=counts[:, BLOB_UNMATCHED],
        wand_valid=wand_valid,
    )


def _finish(
    geo: RigGeometry, cfg: MatcherConfig, rows: _Rows, cands: _Cands, slots: _Slots
) -> _Finished:
    """Fill views, blob reasons (input row order), wand length and per-frame stats.

    A live frame pays ~40 numpy calls on (1, M, C) arrays here (0.4 ms); compiled, one
    call (:data:`COMPILED`).
    """
    if not COMPILED:
        return _finish_numpy(geo, cfg, rows, cands, slots)
    from mocap_calib.core.matching.kernels import finish_frames

    F, M, C = slots.rows.shape
    N = int(rows.fpos.size)
    srows = slots.rows.copy()
    uv = np.empty((F, M, C, 2))
    measured = np.empty((F, M, C), dtype=bool)
    filled = np.empty((F, M, C), dtype=bool)
    length = np.empty(F)
    length_ok = np.empty(F, dtype=bool)
    wand_valid = np.empty(F, dtype=bool)
    counts = np.empty((F, len(BLOB_REASONS)), dtype=np.int64)
    row_reason = np.empty(N, dtype=np.int8)
    row_track = np.empty(N, dtype=np.int64)
    row_slot = np.empty(N, dtype=np.int64)
    wand_mm = np.nan if cfg.wand_length_mm is None else float(cfg.wand_length_mm)
    finish_frames(
        geo.R_cw, geo.t_cw_mm, geo.focal_px, geo.K, geo.dist, geo.distorted, geo.size_px,
        rows.fpos, rows.uv_px, rows.xy_n, rows.ok, cands.partner, rows.order,
        slots.track_id, srows, slots.X, slots.measured, slots.filled,
        float(cfg.reprojection_gate_px), float(cfg.merge_separation_px),
        float(cfg.min_depth_mm), wand_mm, float(cfg.wand_length_tol_mm), uv, measured,
        filled, length, length_ok, wand_valid, counts, row_reason, row_track, row_slot,
    )  # fmt: skip
    stats = _frame_stats(rows.frames, counts, wand_valid)
    return _Finished(
        uv, measured, filled, length, length_ok, stats, row_track, row_slot, row_reason
    )


def _finish_numpy(
    geo: RigGeometry, cfg: MatcherConfig, rows: _Rows, cands: _Cands, slots: _Slots
) -> _Finished:
    """:func:`_finish` in numpy, vectorised over the frames (the reference)."""
    F, M, C = slots.rows.shape
    N = int(rows.fpos.size)
    srows = slots.rows.copy()
    xy, front = _project_normalized(geo, slots.X, cfg.min_depth_mm)  # (F, M, C, 2)
    merged = _merged_views(geo, cfg, rows, slots, xy, front)
    merged_rows = srows[merged]
    srows[merged] = -1
    measured = srows >= 0
    uv = np.zeros((F, M, C, 2))
    uv[measured] = rows.uv_px[srows[measured]]
    need = ((slots.track_id >= 0) & (slots.measured | slots.filled))[..., None] & ~measured & front
    filled = np.zeros((F, M, C), dtype=bool)
    if need.any():
        fi, mi, ci = np.nonzero(need)
        proj = geo.to_pixels(ci, xy[fi, mi, ci])
        size = geo.size_px[ci]
        inside = np.all((proj >= -0.5) & (proj <= size - 0.5), axis=1)
        filled[fi[inside], mi[inside], ci[inside]] = True
        uv[fi[inside], mi[inside], ci[inside]] = proj[inside]

    reason = np.full(N, BLOB_UNMATCHED, dtype=np.int8)
    reason[rows.ok & cands.partner] = BLOB_GHOST
    reason[merged_rows] = BLOB_MERGED
    track_s = np.full(N, -1, dtype=np.int64)
    slot_s = np.full(N, -1, dtype=np.int64)
    fi, mi, _ = np.nonzero(measured)
    used = srows[measured]
    reason[used] = BLOB_USED
    track_s[used] = slots.track_id[fi, mi]
    slot_s[used] = mi
    row_reason = np.empty(N, dtype=np.int8)
    row_track = np.empty(N, dtype=np.int64)
    row_slot = np.empty(N, dtype=np.int64)
    row_reason[rows.order] = reason
    row_track[rows.order] = track_s
    row_slot[rows.order] = slot_s

    length = np.zeros(F)
    length_ok = np.ones(F, dtype=bool)
    wand_valid = np.zeros(F, dtype=bool)
    if M == 2:
        both = slots.measured[:, 0] & slots.measured[:, 1]
        dist = np.linalg.norm(slots.X[:, 1] - slots.X[:, 0], axis=1)
        length = np.where(both, dist, 0.0)
        if cfg.wand_length_mm is not None:
            length_ok = ~both | (np.abs(dist - cfg.wand_length_mm) <= cfg.wand_length_tol_mm)
        wand_valid = both & length_ok

    nr = len(BLOB_REASONS)
    counts = np.bincount(rows.fpos * nr + reason.astype(np.int64), minlength=F * nr).reshape(F, nr)
    stats = _frame_stats(rows.frames, counts, wand_valid)
    return _Finished(
        uv, measured, filled, length, length_ok, stats, row_track, row_slot, row_reason
    )


def _merged_views(
    geo: RigGeometry, cfg: MatcherConfig, rows: _Rows, slots: _Slots, xy: Array, front: BoolArray
) -> BoolArray:
    """(F, M, C) slot views whose blob is two tracked markers merged into one.

    In camera c, two live markers projecting within ``merge_separation_px`` of each other
    of which only one got a blob, that blob also within ``reprojection_gate_px`` of the
    other's projection: the blob sits between the two (it is their merge) and fits
    neither. Run on the tracked markers, so spurious candidates cannot trigger it.
    ``xy`` (F, M, C, 2) and ``front`` (F, M, C) are the slots' normalised projections.
    """
    F, M, C = slots.rows.shape
    merged = np.zeros((F, M, C), dtype=bool)
    if M < 2:
        return merged
    live = (slots.track_id >= 0) & (slots.measured | slots.filled)
    if not np.any(live.sum(axis=1) >= 2):
        return merged
    meas = slots.rows >= 0
    views = np.count_nonzero(meas, axis=1)  # (F, C) slots measured in each camera
    if not np.any((views > 0) & (views < M)):
        # every camera measured all slots or none: no marker lost its blob to another's
        # (the usual frame; also a frame without blobs, with no rows to index)
        return merged
    blob = rows.xy_n[np.maximum(slots.rows, 0)]  # (F, M, C, 2)
    f = geo.focal_px
    for k in range(M):
        for k2 in range(M):
            if k2 == k:
                continue
            d = xy[:, k] - xy[:, k2]
            sep = np.hypot(d[..., 0], d[..., 1]) * f
            e = blob[:, k] - xy[:, k2]
            near_other = np.hypot(e[..., 0], e[..., 1]) * f < cfg.reprojection_gate_px
            merged[:, k] |= (
                live[:, k, None]
                & live[:, k2, None]
                & front[:, k]
                & front[:, k2]
                & (sep < cfg.merge_separation_px)
                & meas[:, k]
                & ~meas[:, k2]
                & near_other
            )
    return merged


def _prepare_pushed(
    geo: RigGeometry, cfg: MatcherConfig, cam: IntArray, uv_px: Array, frame: int
) -> _Rows:
    """``assignment._prepare`` of one pushed frame by the compiled
    :func:`~mocap_calib.core.matching.kernels.prepare_frame` (the same rows)."""
    from mocap_calib.core.geometry.camera import _UNDISTORT_MAX_ITER, _UNDISTORT_TOL
    from mocap_calib.core.matching.kernels import prepare_frame

    n = int(cam.size)
    order = np.empty(n, dtype=np.int64)
    cam_s = np.empty(n, dtype=np.int64)
    rank = np.empty(n, dtype=np.int64)
    uv_s = np.empty((n, 2))
    xy = np.empty((n, 2))
    uvi = np.empty((n, 2))
    ok = np.empty(n, dtype=bool)
    prepare_frame(
        np.ascontiguousarray(cam, dtype=np.int64),
        np.ascontiguousarray(uv_px, dtype=np.float64),
        geo.K, geo.dist, geo.distorted, geo.size_px, int(cfg.max_blobs_per_camera),
        _UNDISTORT_MAX_ITER, _UNDISTORT_TOL, order, cam_s, uv_s, xy, uvi, ok, rank,
    )  # fmt: skip
    frames = np.array([frame], dtype=np.int64)
    start = np.array([0, n], dtype=np.int64)
    return _Rows(order, np.zeros(n, dtype=np.int64), cam_s, uv_s, xy, uvi, ok, rank, frames, start)


def _cross_view_pushed(geo: RigGeometry, cfg: MatcherConfig, rows: _Rows) -> _Cands:
    """``assignment._cross_view`` of one pushed frame by the compiled
    :func:`~mocap_calib.core.matching.kernels.cross_view_frame` (the same candidates);
    frames it does not cover (fewer than three rig cameras, blobs of fewer than two
    cameras, an image term of eq. 9, ``assignment.COMPILED`` off) take ``_cross_view``."""
    C = geo.n_cameras
    ok = rows.ok
    if C < 3 or not assignment.COMPILED or (cfg.image_weight > 0 and cfg.image_term != 'none'):
        return _cross_view(geo, cfg, rows)
    counts = np.bincount(rows.cam[ok], minlength=C)
    if np.count_nonzero(counts) < 2:
        return _cross_view(geo, cfg, rows)
    from mocap_calib.core.matching.kernels import cross_view_frame

    S = int(counts.max())
    K = cfg.max_candidates
    N = int(ok.size)
    out_ok = np.empty((1, K), dtype=bool)
    out_X = np.empty((1, K, 3))
    out_rows = np.empty((1, K, C), dtype=np.int64)
    out_rms = np.empty((1, K))
    partner = np.empty(N, dtype=bool)
    cross_view_frame(
        geo.F, geo.R_cw, geo.t_cw_mm, geo.focal_px, geo.pair_a, geo.pair_b, rows.cam,
        rows.xy_n, rows.uvi, ok, rows.rank, S, np.zeros((1, int(geo.pair_a.size), S, S)),
        float(cfg.epipolar_gate_px), float(cfg.reprojection_gate_px),
        float(cfg.min_depth_mm), float(cfg.duplicate_radius_mm) ** 2, float(_KEY_SCALE),
        float(_RIDGE), out_ok, out_X, out_rows, out_rms, partner,
    )  # fmt: skip
    return _Cands(out_ok, out_X, out_rows, out_rms, partner)


def _make_tracker(geo: RigGeometry, cfg: MatcherConfig) -> Tracker:
    return Tracker(
        geo,
        n_slots=cfg.expected_markers,
        gate_mm=cfg.track_gate_mm,
        gate_growth_mm=cfg.track_gate_growth_mm,
        max_gap_frames=cfg.max_gap_frames,
        min_views_birth=cfg.min_views_birth,
        birth_separation_mm=max(cfg.duplicate_radius_mm, cfg.track_gate_mm),
        wand_length_mm=cfg.wand_length_mm,
        wand_length_tol_mm=cfg.wand_length_tol_mm,
        fallback_gate_px=cfg.fallback_gate_px,
        reprojection_gate_px=cfg.reprojection_gate_px,
        alpha=cfg.track_alpha,
        beta=cfg.track_beta,
    )


# --------------------------------------------------------------------------------------
# Public entry points


def match_take(rig: Rig, observations: Observations, config: MatcherConfig) -> MatchResult:
    """Match, track and gap-fill a whole take offline.

    Runs the same per-frame core as :class:`Matcher` (cross-camera matching vectorised
    over all frames, then the tracker frame by frame), so the result equals pushing the
    frames one by one into a fresh :class:`Matcher`.

    Args:
        rig: the cameras (at this stage typically the static DLT rig).
        observations: unlabelled blobs; its cameras are matched to the rig by name (any
            order, any subset); rows in any order.
        config: gates and tracking parameters.

    Returns:
        The matched take; its ``wand`` holds the calibration samples (two markers).

    Raises:
        ObservationError: a camera of ``observations`` is not in the rig.
        ConfigError: the rig has fewer than two cameras.
    """
    geo = RigGeometry.from_rig(rig)
    cmap = _camera_map(rig.names, observations.camera_names)
    cam = cmap[observations.cam_idx] if len(observations) else observations.cam_idx
    rows = _prepare(geo, config, observations.frame, cam, observations.uv_px)
    cands = _cross_view(geo, config, rows)
    slots = _track(_make_tracker(geo, config), rows, cands, geo.n_cameras)
    fin = _finish(geo, config, rows, cands, slots)
    wand = None
    if config.expected_markers == 2:
        mask = fin.measured & fin.length_ok[:, None, None]
        wand = WandSamples(rig.names, rows.frames, np.where(mask[..., None], fin.uv_px, 0.0), mask)
    totals = fin.stats.totals()
    _log.info('matched %d frames: %s', rows.frames.size, totals)
    return MatchResult(
        camera_names=rig.names,
        frame=rows.frames,
        track_id=slots.track_id,
        uv_px=fin.uv_px,
        measured=fin.measured,
        filled=fin.filled,
        points_w_mm=slots.X,
        point_measured=slots.measured,
        point_filled=slots.filled,
        reprojection_rms_px=slots.rms,
        wand_length_mm=fin.wand_length_mm,
        stats=fin.stats,
        row_track_id=fin.row_track_id,
        row_slot=fin.row_slot,
        row_reason=fin.row_reason,
        wand=wand,
    )


class Matcher:
    """Incremental matcher for a live stream: one synchronised frame per :meth:`push`.

    Shares every step with :func:`match_take`; its state is the tracker's few arrays per
    slot and running totals, so memory stays flat however long it runs.

    Args:
        rig: the cameras.
        config: gates and tracking parameters.

    Raises:
        ConfigError: the rig has fewer than two cameras.
    """

    __slots__ = ('_rig', '_geo', '_cfg', '_tracker', '_maps', '_totals', '_frames')

    def __init__(self, rig: Rig, config: MatcherConfig) -> None:
        self._rig = rig
        self._geo = RigGeometry.from_rig(rig)
        self._cfg = config
        self._tracker = _make_tracker(self._geo, config)
        self._maps: dict[tuple[str, ...], IntArray] = {}
        self._totals = dict.fromkeys(
            (
                'blobs_total',
                'blobs_used',
                'blobs_dropped_ghost',
                'blobs_dropped_merged',
                'blobs_dropped_unmatched',
                'wand_valid',
            ),
            0,
        )
        self._frames = 0

    @property
    def rig(self) -> Rig:
        """The rig matched against."""
        return self._rig

    @property
    def config(self) -> MatcherConfig:
        """The configuration."""
        return self._cfg

    @property
    def frames_pushed(self) -> int:
        """Frames pushed since construction or :meth:`reset`."""
        return self._frames

    @property
    def totals(self) -> dict[str, int]:
        """Running sums of the per-frame stats (``wand_valid`` counts valid frames)."""
        return dict(self._totals)

    def reset(self) -> None:
        """Forget all tracks and totals (e.g. after a new rig was published)."""
        self._tracker.reset()
        self._totals = dict.fromkeys(self._totals, 0)
        self._frames = 0

    def push(self, frame_obs: Observations, *, frame: int | None = None) -> MatchedFrameResult:
        """Match one synchronised frame and advance the tracks.

        Args:
            frame_obs: the frame's blobs of any cameras of the rig (by name), all with
                the same frame number; may be empty.
            frame: the frame number; required when ``frame_obs`` is empty, else it must
                equal the rows' frame number.

        Returns:
            The frame's matched markers, blob reasons (``frame_obs`` row order) and stats.

        Raises:
            ObservationError: rows of several frames, a frame number that does not
                increase, a missing frame number, or a camera not in the rig.
        """
        n = len(frame_obs)
        if n:
            f0 = int(frame_obs.frame[0])
            if np.any(frame_obs.frame != f0):
                raise ObservationError(
                    f'push: one frame at a time, got frames {np.unique(frame_obs.frame).tolist()}'
                )
            if frame is not None and int(frame) != f0:
                raise ObservationError(f'push: frame={frame} but the blobs are of frame {f0}')
        elif frame is None:
            raise ObservationError('push: an empty frame needs its frame number (frame=...)')
        else:
            f0 = int(frame)
        last = self._tracker.last_frame
        if last is not None and f0 <= last:
            raise ObservationError(f'push: frame {f0} after frame {last}: frames must increase')
        names = frame_obs.camera_names
        cmap = self._maps.get(names)
        if cmap is None:
            cmap = _camera_map(self._rig.names, names)
            if len(self._maps) < 16:
                self._maps[names] = cmap
        geo = self._geo
        cfg = self._cfg
        # an empty frame's rows writable like any frame's: one signature of the kernels
        cam = cmap[frame_obs.cam_idx] if n else np.empty(0, dtype=np.int64)
        if COMPILED:
            rows = _prepare_pushed(geo, cfg, cam, frame_obs.uv_px, f0)
        else:
            rows = _prepare(
                geo,
                cfg,
                frame_obs.frame,
                cam,
                frame_obs.uv_px,
                frames=np.array([f0], dtype=np.int64),
            )
        cands = _cross_view_pushed(geo, cfg, rows) if COMPILED else _cross_view(geo, cfg, rows)
        slots = _track(self._tracker, rows, cands, geo.n_cameras)
        fin = _finish(geo, cfg, rows, cands, slots)
        stats = fin.stats.row(0)
        self._frames += 1
        for key in self._totals:
            self._totals[key] += int(getattr(stats, key))
        return MatchedFrameResult(
            frame=f0,
            camera_names=self._rig.names,
            track_id=slots.track_id[0],
            uv_px=fin.uv_px[0],
            measured=fin.measured[0],
            filled=fin.filled[0],
            points_w_mm=slots.X[0],
            point_measured=slots.measured[0],
            point_filled=slots.filled[0],
            reprojection_rms_px=slots.rms[0],
            wand_length_mm=float(fin.wand_length_mm[0]),
            stats=stats,
            row_track_id=fin.row_track_id,
            row_slot=fin.row_slot,
            row_reason=fin.row_reason,
        )
