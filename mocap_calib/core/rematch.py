"""Match, refine, re-match: the wand take is matched again with each refined rig.

The static stage's DLT rig is off by 5-25 px across the volume, so the first matching
needs wide gates and gets some frames wrong: on an independent 16-camera room the DLT rig
matched 97.97 % of the rows right (445 wrong rows in 268 of 1000 frames), and every wrong
row stays in the samples the refinement fits and the gates read. Matched again with the
refined rig and tight gates, the same take matches as with the true rig. So the stage is:

1. static blobs out: a blob that sits at one pixel in a large share of the frames is a
   reflection or a marker of the frame lying in view, not the wand
   (:func:`static_blob_rows`);
2. match with the given rig and the matcher's (wide) gates;
3. a consistency check of every frame across all its cameras (:func:`check_frames`):
   each marker is triangulated from every camera that saw it, the view that reprojects
   worst is dropped while it exceeds the pass's reprojection gate (a marker keeps at
   least two views), and the frame is rejected when its wand length is off by more than
   the pass's length gate. Pass 1 uses the matcher's own wide reprojection gate and a
   length gate of a few % of the wand; later passes gates from the refined rig's
   residuals: ``factor`` times their median reprojection error, and ``factor`` times
   the SD the centroid noise predicts for each frame's length;
4. refine (``refine_fn``: the pipeline refines the static stage's rig each time, a later
   pass's AIRLS started warm where the last one's reweighting ended);
5. back to 2 with the refined rig and gates tightened to its residuals, until the
   samples stop changing or ``max_passes`` refinements have run.

Only the last refinement's result is kept; the others' rigs re-match the take. With
``draft_fn`` / ``finish_fn`` (the pipeline: AIRLS alone, then its maximum-likelihood
step) a pass that may not be the last refines only that far, and the pass whose samples
stand (the next matching gives the same, or keeps too few) is finished from there: the
calibration is that of ``refine_fn`` on those samples, bit for bit, without the ML steps
whose rigs only re-matched (paper4 seed 1: 1 of 2, ~30 ms).

Live and offline run this one function on the same raw blobs of the same frames, so they
give the same result (``test/ros/test_offline_equals_live.py``).
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Generic, TypeVar

import numpy as np

from mocap_calib.core.checks import Span, check_field_types, check_ranges, is_int
from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.triangulate import reprojection_px, triangulate
from mocap_calib.core.inliers import (
    FrameErrors,
    frame_errors,
    noise_sigma_px,
    predicted_length_sd,
    wand_points,
)
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.labelled import match_wand_take
from mocap_calib.core.matching.streaming import match_take
from mocap_calib.core.observations import IntArray, Observations
from mocap_calib.core.order_stats import median, unique
from mocap_calib.core.samples import BoolArray, WandSamples
from mocap_calib.core.units import LENGTH_UNITS_MM

__all__ = [
    'RematchConfig',
    'FrameCheck',
    'static_blob_rows',
    'check_frames',
    'tight_matcher',
    'frames_equal',
    'unexplained_views',
    'match_checked',
    'FirstMatching',
    'UNMATCHED_MIN_CAMERAS',
    'lost_frames',
    'MatchRefine',
    'match_refine',
    'frame_offsets_px',
    'frame_marker_pairs',
    'match_frame_off_frame',
]


@dataclass(frozen=True, slots=True, kw_only=True)
class RematchConfig:
    """Settings of match-refine-rematch.

    Attributes:
        max_passes: refinements at most (1 = match once, as the paper does).
        factor: a later pass's gates are this many times the refined rig's median
            reprojection error / median |wand-length error| of the kept frames.
        min_reprojection_gate_px: floor of a later pass's reprojection and epipolar gates.
        min_length_gate_mm: floor of a later pass's wand-length gate (its gate is
            ``factor`` times the SD the noise predicts for each frame's length), mm:
            :func:`match_refine` converts it into the capture's unit (its ``unit``).
        first_length_gate: pass 1's wand-length gate relative to the wand's length (the
            DLT rig's lengths scatter by a few %).
        first_gate_px: pass 1's epipolar, reprojection and fallback gates, px (wide: the
            static stage's rig is 5-25 px off across the volume); 0 = the matcher's own.
        static_share: a pixel that holds a blob in at least this share of the frames is a
            static blob (reflection, frame marker); 0 = keep every blob.
        static_radius_px: how close blobs must be to count as the same static blob.
        min_kept: a re-matching that keeps fewer than this share of the last matching's
            frames is not taken (the last refinement stands).
        frame_pair_radius: a matched wand whose two markers both lie within this many
            wand lengths of markers of the static frame, where it defines the world, is
            the frame's axes lying in view (two markers about a wand length apart), not
            the wand: the frame is not collected (:func:`frame_marker_pairs`).
    """

    max_passes: int = 3
    factor: float = 6.0
    min_reprojection_gate_px: float = 1.5
    min_length_gate_mm: float = 0.5
    first_length_gate: float = 0.2
    first_gate_px: float = 0.0
    static_share: float = 0.3
    static_radius_px: float = 1.0
    min_kept: float = 0.8
    frame_pair_radius: float = 0.1

    def __post_init__(self) -> None:
        check_field_types(self, 'rematch parameter')
        check_ranges(
            self,
            {'max_passes': Span(1, 20, integer=True)},
            'rematch.{name} must be an integer {span}, got {value!r}',
        )
        positive = Span(low=0, low_open=True)
        check_ranges(
            self,
            {
                'factor': positive,
                'min_reprojection_gate_px': positive,
                'min_length_gate_mm': positive,
                'static_radius_px': positive,
                'frame_pair_radius': positive,
                'first_gate_px': Span(low=0),
            },
            'rematch.{name} must be a finite number {span}, got {value!r}',
        )
        check_ranges(
            self,
            {
                'first_length_gate': Span(0, 1, low_open=True, high_open=True),
                'static_share': Span(0, 1),
                'min_kept': Span(0, 1),
            },
            'rematch.{name} must be {span}, got {value!r}',
        )

    @classmethod
    def from_mapping(cls, data: Mapping[str, object]) -> RematchConfig:
        """From ``{name: value}`` (a ``rematch:`` section of a parameters file, the node's
        ``rematch.*`` parameters, ``calibrate --rematch NAME=VALUE,...``); text values
        are read as numbers.

        Raises:
            ConfigError: an unknown key (the nearest known one named) or a bad value.
        """
        known = [f.name for f in fields(cls)]
        values: dict[str, object] = {}
        for key, value in data.items():
            if key not in known:
                near = difflib.get_close_matches(str(key), known, n=1)
                hint = f" (did you mean '{near[0]}'?)" if near else ''
                raise ConfigError(f'rematch: unknown key {key!r}{hint}; known: {known}')
            if isinstance(value, str):
                try:
                    value = int(value) if key == 'max_passes' else float(value)
                except ValueError:
                    raise ConfigError(f'rematch.{key} must be a number, got {value!r}') from None
            elif key != 'max_passes' and is_int(value):
                value = float(value)  # type: ignore[arg-type]
            values[key] = value
        return cls(**values)  # type: ignore[arg-type]


def frame_marker_pairs(
    rig: Rig,
    wand: WandSamples,
    markers_w_mm: Array,
    *,
    radius_mm: float,
    points_w_mm: Array | None = None,
) -> BoolArray:
    """(F,) matched wands that are two markers of the static frame lying in view.

    The world is the static frame (its markers ``markers_w_mm`` (M, 3) sit at their
    definition while it lies where it was captured), and its X axis markers are about a
    wand length apart: a matcher whose wand left the view pairs them as a wand that
    passes every length gate. Each marker is triangulated from all its views with
    ``rig``; a frame whose two markers both lie within ``radius_mm`` of a frame marker is
    such a pair (a waved wand has its two ends on two of the frame's markers at once
    never, in practice). ``points_w_mm``: (F, 2, 3) those triangulations done already
    (:func:`wand_points`; None = triangulated here).
    """
    f = wand.mask.shape[0]
    out = np.zeros(f, dtype=bool)
    if f == 0:
        return out
    X = wand_points(rig, wand) if points_w_mm is None else points_w_mm
    d = np.linalg.norm(X[:, :, None, :] - np.asarray(markers_w_mm)[None, None], axis=3)
    near = d.min(axis=2) <= radius_mm  # False where NaN: not triangulated
    return np.asarray(near.all(axis=1), dtype=bool)


def match_frame_off_frame(
    rig: Rig,
    frame_obs: Observations,
    matcher: MatcherConfig,
    markers_w_mm: Array,
    *,
    radius_px: float,
    pair_radius_mm: float,
) -> tuple[Array, BoolArray] | None:
    """The wand of one frame whose first matching paired two markers of the static frame
    (:func:`frame_marker_pairs`): its blobs matched again, alone, without those within
    ``radius_px`` of the frame markers' projections by ``rig``.

    A matcher started while the frame's X axis lies in view locks onto it (two markers
    250.02 mm apart, seen by every camera in every frame: 216 of 227 frames of a
    simulated paper4 take); the wand's blobs are in the same frame. Live and offline
    call this on the same blobs, frame by frame.

    Returns:
        The (2, C, 2) pixels and (2, C) mask of the frame's wand, or None when the blobs
        left hold no valid wand (or again two frame markers).
    """
    keep = np.ones(len(frame_obs), dtype=bool)
    pts = np.asarray(markers_w_mm, dtype=np.float64)
    for c, cam in enumerate(rig.cameras):
        rows = np.flatnonzero(frame_obs.cam_idx == c)
        front = cam.depth_mm(pts) > 0
        if rows.size == 0 or not np.any(front):
            continue
        uv = cam.project(pts[front])
        d = np.linalg.norm(frame_obs.uv_px[rows][:, None, :] - uv[None], axis=2).min(axis=1)
        keep[rows] = d > radius_px
    rest = frame_obs.take(keep)
    if len(rest) == 0:
        return None
    wand = match_take(rig, rest, matcher).wand
    if wand is None or len(wand) == 0:
        return None
    i = int(np.argmax(wand.valid))
    one = wand.take(np.arange(len(wand)) == i)
    if not one.valid[0] or frame_marker_pairs(rig, one, pts, radius_mm=pair_radius_mm)[0]:
        return None
    return one.uv_px[0], one.mask[0]


def static_blob_rows(obs: Observations, *, share: float, radius_px: float) -> BoolArray:
    """(N,) True for the blobs that sit still: within ``radius_px`` of a pixel that holds
    a blob in at least ``share`` of the take's frames, per camera.

    Pixels are binned at ``radius_px``; a bin and its 8 neighbours that together hold
    blobs in ``share`` of the frames are static (so a blob on a bin edge counts).
    """
    n_frames = int(unique(obs.frame).size)
    out = np.zeros(len(obs), dtype=bool)
    if share <= 0 or n_frames < 10:
        return out
    need = share * n_frames
    for c in range(len(obs.camera_names)):
        rows = np.flatnonzero(obs.cam_idx == c)
        if rows.size < need:
            continue
        cell = np.floor(obs.uv_px[rows] / radius_px).astype(np.int64)
        key = cell[:, 0] * 1_000_003 + cell[:, 1]
        # frames per cell (a cell counts once per frame): the distinct (cell, frame) pairs
        # of the rows sorted by both (np.unique(axis=0) of the pairs, 14x slower)
        frame = obs.frame[rows]
        order = np.lexsort((frame, key))
        key_s, frame_s = key[order], frame[order]
        new_pair = np.ones(rows.size, dtype=bool)
        new_pair[1:] = (key_s[1:] != key_s[:-1]) | (frame_s[1:] != frame_s[:-1])
        cells, counts = np.unique(key_s[new_pair], return_counts=True)
        lookup = dict(zip(cells.tolist(), counts.tolist(), strict=True))
        hot: set[int] = set()
        for k in cells[counts >= need / 9.0].tolist():
            cu, cv = divmod(k, 1_000_003)
            if cv > 1_000_003 // 2:  # negative v wrapped by divmod
                cu, cv = cu + 1, cv - 1_000_003
            total = sum(
                lookup.get((cu + du) * 1_000_003 + (cv + dv), 0)
                for du in (-1, 0, 1)
                for dv in (-1, 0, 1)
            )
            if total >= need:
                hot.update(
                    (cu + du) * 1_000_003 + (cv + dv) for du in (-1, 0, 1) for dv in (-1, 0, 1)
                )
        if hot:
            out[rows] = np.isin(key, np.array(sorted(hot), dtype=np.int64))
    return out


@dataclass(frozen=True, slots=True)
class FrameCheck:
    """What :func:`check_frames` did.

    Attributes:
        wand: the samples with the inconsistent views dropped and the rejected frames'
            masks cleared (same frames, same order).
        dropped_views: (F,) views dropped per frame.
        rejected: (F,) frames rejected (wand length off, or a marker left with < 2 views).
        points_w_mm: (F, 2, 3) the markers of the valid frames of ``wand`` triangulated
            from their kept views (eq. 6), mm; NaN elsewhere.
    """

    wand: WandSamples
    dropped_views: IntArray
    rejected: BoolArray
    points_w_mm: Array


def check_frames(
    rig: Rig,
    wand: WandSamples,
    wand_length_mm: float,
    *,
    reprojection_gate_px: float,
    length_gate_mm: float,
    length_z: float | None = None,
    sigma_px: float | None = None,
    known: tuple[WandSamples, Array] | None = None,
) -> FrameCheck:
    """Consistency of every frame across all its cameras (module docstring, step 3).

    Args:
        rig: the rig the frames were matched with.
        wand: matched samples (F, 2, C).
        wand_length_mm: the wand's length.
        reprojection_gate_px: a view reprojecting worse than this is dropped.
        length_gate_mm: a frame whose length (from all its kept views) is off by more is
            rejected; with ``length_z`` and ``sigma_px``, the floor of the frame's gate
            ``length_z`` times the SD the noise ``sigma_px`` predicts for its length
            (:func:`~mocap_calib.core.inliers.predicted_length_sd`: a frame seen by two
            close cameras measures the wand ten times less precisely than one seen by
            eight).
        known: samples and their (F', 2, 3) markers triangulated under ``rig`` from all
            their views already, mm (NaN where not): a marker of ``wand`` with the same
            views (:func:`_same_views`) takes its point from there, not triangulated
            again (triangulate is per point: the same point); the samples the loop
            refined on and their :func:`~mocap_calib.core.inliers.frame_errors`, or the
            first matching's and :attr:`FirstMatching.points_w_mm`.
    """
    f, _, c = wand.mask.shape
    uv = wand.uv_px.reshape(f * 2, c, 2)
    mask = wand.mask.reshape(f * 2, c).copy()
    known_row = _same_views(wand, known[0]) if known is not None else None
    seen = mask.any(axis=1)
    dropped = np.zeros(f * 2, dtype=np.int64)
    active = seen & (mask.sum(axis=1) >= 2)
    # each marker's last triangulation in the loop is that of its views after it (the
    # valid frames' points, reused: triangulate is per point): a marker leaves the loop
    # when none of its views is dropped, or with < 2 views (a marker still in it after
    # C passes would have lost C views)
    X_all = np.full((f * 2, 3), np.nan)
    for it in range(c):
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        if it == 0 and known is not None and known_row is not None:
            X, ok = _triangulate_known(rig, uv, mask, rows, known_row[rows], known[1])
        else:
            X, ok = triangulate(rig.cameras, uv[rows], mask[rows])
        X_all[rows] = X
        err = reprojection_px(rig.cameras, X, uv[rows], mask[rows] & ok[:, None])
        err = np.where(np.isfinite(err), err, -1.0)
        worst = np.argmax(err, axis=1)
        bad = err[np.arange(rows.size), worst] > reprojection_gate_px
        if not np.any(bad):
            break
        r = rows[bad]
        mask[r, worst[bad]] = False
        dropped[r] += 1
        active[rows[~bad]] = False
        active[r] = mask[r].sum(axis=1) >= 2
    per_frame = mask.reshape(f, 2, c)
    lost = (per_frame.sum(axis=2) < 2) & wand.mask.reshape(f, 2, c).any(axis=2)
    rejected = lost.any(axis=1) & (dropped.reshape(f, 2).sum(axis=1) > 0)
    valid = np.all(per_frame.sum(axis=2) >= 2, axis=1)
    idx = np.flatnonzero(valid)
    points = np.full((f, 2, 3), np.nan)
    if idx.size:
        X = X_all.reshape(f, 2, 3)[idx]
        points[idx] = X
        length = np.linalg.norm(X[:, 1] - X[:, 0], axis=1)
        gate = np.full(idx.size, length_gate_mm)
        if length_z is not None and sigma_px is not None and np.isfinite(sigma_px):
            kept = WandSamples(wand.camera_names, wand.frame[idx], wand.uv_px[idx], per_frame[idx])
            sd = predicted_length_sd(rig, kept, sigma_px, points_w_mm=X)
            gate = np.maximum(gate, length_z * np.where(np.isfinite(sd), sd, np.inf))
        off = ~(np.abs(length - wand_length_mm) <= gate)
        rejected[idx[off]] = True
    per_frame[rejected] = False
    points[rejected] = np.nan
    out = WandSamples(wand.camera_names, wand.frame, wand.uv_px, per_frame)
    return FrameCheck(out, dropped.reshape(f, 2).sum(axis=1), rejected, points)


def _same_views(wand: WandSamples, known: WandSamples) -> IntArray:
    """(F * 2,) per marker row of ``wand`` (frame-major, marker-minor): the row of
    ``known`` (same order) of the same frame and marker with the same views (the same
    mask and the same pixels where it is set), -1 where none (or ``known``'s frames are
    not increasing)."""
    f, _, c = wand.mask.shape
    out = np.full(f * 2, -1, dtype=np.int64)
    kf = known.frame
    if f == 0 or kf.size == 0 or known.mask.shape[2] != c or np.any(np.diff(kf) <= 0):
        return out
    pos = np.minimum(np.searchsorted(kf, wand.frame), kf.size - 1)
    hit = np.flatnonzero(kf[pos] == wand.frame)
    k = pos[hit]
    wm = wand.mask[hit]  # (n, 2, C)
    same = np.all(known.mask[k] == wm, axis=2) & np.all(
        ~wm[..., None] | (known.uv_px[k] == wand.uv_px[hit]), axis=(2, 3)
    )  # (n, 2)
    out.reshape(f, 2)[hit] = np.where(same, k[:, None] * 2 + np.arange(2)[None], -1)
    return out


def _triangulate_known(
    rig: Rig, uv: Array, mask: BoolArray, rows: IntArray, known_row: IntArray, known_w_mm: Array
) -> tuple[Array, BoolArray]:
    """:func:`triangulate` of the marker rows ``rows`` of ``uv`` (N, C, 2) / ``mask``
    (N, C): those with a finite known point (``known_row`` >= 0, a row of
    ``known_w_mm`` (F', 2, 3)) take it, the others are triangulated."""
    pts = known_w_mm.reshape(-1, 3)
    X = np.full((rows.size, 3), np.nan)
    X[known_row >= 0] = pts[known_row[known_row >= 0]]
    ok = np.all(np.isfinite(X), axis=1)
    new = np.flatnonzero(~ok)
    if new.size:
        X[new], ok[new] = triangulate(rig.cameras, uv[rows[new]], mask[rows[new]])
    return X, ok


def tight_matcher(
    base: MatcherConfig,
    rig: Rig,
    wand: WandSamples,
    config: RematchConfig,
    *,
    errors: FrameErrors | None = None,
) -> tuple[MatcherConfig, float]:
    """The matcher for a later pass: pixel gates at ``factor`` times the median
    reprojection error of ``wand`` under ``rig`` (floored, never wider than ``base``).
    ``errors``: :func:`~mocap_calib.core.inliers.frame_errors` of ``wand`` under ``rig``
    when computed already (None = computed here).

    Returns:
        The config and the gate, px.
    """
    if errors is None:
        errors = frame_errors(rig, wand, 0.0)
    err = errors.reprojection_px
    e = err[np.isfinite(err)]
    if e.size == 0:
        raise CalibrationError('wand: no observation reprojects; nothing to re-match with')
    gate = max(config.factor * median(e), config.min_reprojection_gate_px)
    gate = min(gate, base.epipolar_gate_px, base.reprojection_gate_px)
    tight = replace(
        base,
        epipolar_gate_px=min(gate, base.epipolar_gate_px),
        reprojection_gate_px=min(gate, base.reprojection_gate_px),
        fallback_gate_px=min(gate, base.fallback_gate_px),
    )
    return tight, gate


def frames_equal(a: WandSamples, b: WandSamples) -> bool:
    """The same matches: same frames, masks and pixels."""
    return (
        np.array_equal(a.frame, b.frame)
        and np.array_equal(a.mask, b.mask)
        and np.array_equal(
            np.where(a.mask[..., None], a.uv_px, 0.0), np.where(b.mask[..., None], b.uv_px, 0.0)
        )
    )


def _same_blobs(a: Observations, b: Observations) -> bool:
    """The same blobs in the same order: cameras, frames, pixels, labels and sizes."""
    if a.camera_names != b.camera_names or len(a) != len(b):
        return False
    if a.size_px is None or b.size_px is None:
        sizes = a.size_px is None and b.size_px is None
    else:
        sizes = np.array_equal(a.size_px, b.size_px)
    return (
        sizes
        and np.array_equal(a.frame, b.frame)
        and np.array_equal(a.cam_idx, b.cam_idx)
        and np.array_equal(a.uv_px, b.uv_px)
        and np.array_equal(a.label, b.label)
    )


@dataclass(frozen=True, slots=True)
class FirstMatching:
    """A matching done before :func:`match_refine` (offline, the frame selection's:
    :func:`~mocap_calib.core.pipeline.select_wand_take`), handed over so that its first
    pass need not match the same blobs again.

    Attributes:
        rig: the rig it matched with.
        obs: the blobs it matched.
        matcher: its gates.
        wand: what :func:`~mocap_calib.core.matching.labelled.match_wand_take` gave, every
            frame as matched (before any check).
        points_w_mm: (F, 2, 3) its markers triangulated under ``rig`` from all their
            views (:func:`wand_points`, the frame-marker test's), mm; None = not done.
            The first pass's consistency check takes them (``check_frames`` ``known``).
    """

    rig: Rig
    obs: Observations
    matcher: MatcherConfig
    wand: WandSamples
    points_w_mm: Array | None = None

    def answers(self, rig: Rig, obs: Observations, matcher: MatcherConfig) -> bool:
        """It is the matching of ``obs`` with ``rig`` (the same object) and ``matcher``:
        the matching is deterministic, so matching again would give ``wand``."""
        return rig is self.rig and matcher == self.matcher and _same_blobs(obs, self.obs)


def match_checked(
    rig: Rig,
    obs: Observations,
    matcher: MatcherConfig,
    wand_length_mm: float,
    *,
    reprojection_gate_px: float,
    length_gate_mm: float,
    length_z: float | None = None,
    sigma_px: float | None = None,
    matched: WandSamples | None = None,
    known: tuple[WandSamples, Array] | None = None,
) -> tuple[WandSamples, FrameCheck, IntArray, WandSamples]:
    """Match ``obs`` with ``rig`` and check every frame (steps 2-3). A take whose blobs
    are labelled by wand end is matched end by end
    (:func:`~mocap_calib.core.matching.labelled.match_wand_take`), every pass.
    ``matched``: that matching's samples when done already (:class:`FirstMatching`).
    ``known``: samples triangulated under ``rig`` already and their points
    (:func:`check_frames`).

    Returns:
        The checked samples' valid frames, the check (over every matched frame), the
        (F,) count per matched frame of cameras that should have seen the wand, saw >= 2
        blobs and gave it none of them (an unexplained view: swapped or misplaced
        blobs), and the samples as matched (before the check).
    """
    if matched is None:
        result = match_wand_take(rig, obs, matcher)  # ends by label or blob size when known
        if result.wand is None:
            raise ConfigError('wand: the matcher must expect 2 markers for a wand take')
        matched = result.wand
    check = check_frames(
        rig,
        matched,
        wand_length_mm,
        reprojection_gate_px=reprojection_gate_px,
        length_gate_mm=length_gate_mm,
        length_z=length_z,
        sigma_px=sigma_px,
        known=known,
    )
    unexplained = unexplained_views(rig, obs, check.wand, points_w_mm=check.points_w_mm)
    return check.wand.take(check.wand.valid), check, unexplained, matched


def unexplained_views(
    rig: Rig, obs: Observations, wand: WandSamples, *, points_w_mm: Array | None = None
) -> IntArray:
    """(F,) per frame of ``wand``: cameras that should have seen the wand (its frame is
    valid and both triangulated markers project into the camera's image, in front of
    it), saw >= 2 blobs in ``obs`` and gave the wand none of them. ``points_w_mm``:
    (F, 2, 3) the valid frames' markers triangulated under ``rig`` already, mm
    (:attr:`FrameCheck.points_w_mm`; None = triangulated here)."""
    f, _, c = wand.mask.shape
    out = np.zeros(f, dtype=np.int64)
    if f == 0:
        return out
    frames = wand.frame
    pos = np.clip(np.searchsorted(frames, obs.frame), 0, f - 1)
    inside = frames[pos] == obs.frame
    counts = np.zeros((f, c), dtype=np.int64)
    np.add.at(counts, (pos[inside], obs.cam_idx[inside]), 1)
    used: BoolArray = np.asarray(wand.mask.any(axis=1), dtype=bool)
    valid = np.asarray(wand.valid, dtype=bool)
    X = wand_points(rig, wand) if points_w_mm is None else points_w_mm
    both = np.isfinite(X).all(axis=(1, 2)) & valid
    for cam_i, cam in enumerate(rig.cameras):
        rows = np.flatnonzero(both & (counts[:, cam_i] >= 2) & ~used[:, cam_i])
        if rows.size == 0:
            continue
        P = X[rows].reshape(-1, 3)
        uv = cam.project(P)
        seen = (
            (
                (cam.depth_mm(P) > 1.0)
                & (uv[:, 0] >= 0)
                & (uv[:, 0] <= cam.width_px - 1)
                & (uv[:, 1] >= 0)
                & (uv[:, 1] <= cam.height_px - 1)
            )
            .reshape(-1, 2)
            .all(axis=1)
        )
        out[rows[seen]] += 1
    return out


UNMATCHED_MIN_CAMERAS = 3
"""A frame that this many cameras saw with >= 2 moving blobs each ought to hold a wand."""


def lost_frames(
    rig: Rig,
    obs: Observations,
    matcher: MatcherConfig,
    wand_length_mm: float,
    *,
    reprojection_gate_px: float,
    length_gate_mm: float,
    length_z: float | None,
    sigma_px: float | None,
    min_cameras: int = UNMATCHED_MIN_CAMERAS,
) -> tuple[int, dict[int, str]]:
    """The frames of ``obs`` (blobs of frames the first matching found no wand in, or
    only two markers of the frame lying in view; static blobs left out) that ought to
    hold a wand and still give none with ``rig``.

    A frame ought to hold one when >= ``min_cameras`` cameras saw >= 2 blobs in it. It is
    matched again with ``rig`` and the last pass's gates (:func:`match_checked`); it is
    lost unless that gives a valid wand the consistency check left whole, without an
    unexplained view. Two of four cameras' blobs swapped in a frame (a mislabelled
    stream) leave no wand in it at all: without this count the frame is simply dropped
    and a session with 5 % of its frames swapped looks clean.

    Returns:
        The frames that ought to hold a wand, and frame number -> reason for the lost ones.
    """
    if len(obs) == 0:
        return 0, {}
    key = obs.frame * len(obs.camera_names) + obs.cam_idx
    cams, per_cam = np.unique(key, return_counts=True)
    frames, seen = np.unique(cams[per_cam >= 2] // len(obs.camera_names), return_counts=True)
    ought = frames[seen >= min_cameras]
    if ought.size == 0:
        return 0, {}
    cameras = dict(zip(frames.tolist(), seen.tolist(), strict=True))
    take = obs.take(np.isin(obs.frame, ought))
    wand, check, unexplained, _ = match_checked(
        rig,
        take,
        matcher,
        wand_length_mm,
        reprojection_gate_px=reprojection_gate_px,
        length_gate_mm=length_gate_mm,
        length_z=length_z,
        sigma_px=sigma_px,
    )
    whole = check.wand.valid & ~check.rejected & (check.dropped_views == 0) & (unexplained == 0)
    clean = set(check.wand.frame[whole].tolist())
    lost = {
        int(f): f'no wand matched though {cameras[int(f)]} cameras saw >= 2 blobs'
        for f in ought.tolist()
        if int(f) not in clean
    }
    return int(ought.size), lost


R = TypeVar('R')


@dataclass(frozen=True, slots=True)
class MatchRefine(Generic[R]):
    """Outcome of :func:`match_refine`.

    Attributes:
        refined: the last refinement's result.
        wand: the samples it was refined on (valid frames only).
        passes: refinements run.
        converged: the last matching gave the same samples as the one before.
        flagged: frame number -> reason, frames the last matching's consistency check
            touched (a view dropped, the frame rejected) or with an unexplained view.
        frames: frames the matching saw with a blob (the share's denominator).
        history: per matching, a one-line summary.
        static_rows: blobs left out as static.
        static_obs: those blobs.
        errors: :func:`~mocap_calib.core.inliers.frame_errors` of ``wand`` under the
            refined rig (what the loop computed for its gates; the quality gates read
            the same, :func:`~mocap_calib.core.gates.evaluate_gates` ``errors``).
    """

    refined: R
    wand: WandSamples
    passes: int
    converged: bool
    flagged: dict[int, str]
    frames: int
    history: tuple[str, ...]
    static_rows: int
    static_obs: Observations
    errors: FrameErrors


# Long: the match-refine-rematch loop (module docstring) with its stopping rules in one place.
def match_refine(
    initial: Rig,
    obs: Observations,
    wand_length_mm: float,
    matcher: MatcherConfig,
    config: RematchConfig,
    refine_fn: Callable[[WandSamples], R],
    rig_of: Callable[[R], Rig],
    *,
    before_first: Callable[[WandSamples], object] | None = None,
    unit: str = 'mm',
    unmatched: Observations | None = None,
    first: FirstMatching | None = None,
    draft_fn: Callable[[WandSamples], R] | None = None,
    finish_fn: Callable[[R], R] | None = None,
) -> MatchRefine[R]:
    """Steps 1-5 of the module docstring on the raw blobs ``obs`` of the wand take.

    Args:
        initial: the rig of the first matching (the static stage's).
        obs: the take's blobs (unlabelled).
        wand_length_mm: the wand's length.
        matcher: the first matching's (wide) gates (its pixel gates replaced by
            ``config.first_gate_px`` when that is > 0); later passes tighten them.
        config: passes and gates.
        refine_fn: refines on samples (always from the same start).
        rig_of: the refined rig of ``refine_fn``'s result.
        before_first: called with the first matching's valid samples as matched (before
            the consistency check) before the first refinement (the wand-scale check).
        unit: the capture's length unit (that of the rig and ``wand_length_mm``), one of
            :data:`~mocap_calib.core.gates.LENGTH_UNITS_MM`: ``config.min_length_gate_mm``
            is converted into it, and the history says the length gate in it.
        unmatched: the blobs of the take's frames in which the first matching found no
            wand, or only two of the frame's markers (not collected); those that ought
            to hold one and still give none with the last refined rig
            (:func:`lost_frames`) are flagged, and every one that ought to hold one
            counts in ``frames``.
        first: a matching done already (offline, the frame selection's): taken as the
            first pass's when it is that of the same blobs (static ones left out) with
            ``initial`` and the first pass's gates (:meth:`FirstMatching.answers`), not
            matched again; the same samples either way.
        draft_fn, finish_fn: both or neither: ``draft_fn`` refines on samples as far
            as a re-matching needs, ``finish_fn`` completes its result into
            ``refine_fn``'s (``finish_fn(draft_fn(w))`` is ``refine_fn(w)``). A pass
            before the ``max_passes``-th runs ``draft_fn``; the one whose samples stand
            is finished (module docstring); the ``max_passes``-th runs ``refine_fn``.
            Its re-matching used the draft's rig and gates; the returned ``errors`` and
            the lost frames' matching are of the finished rig.

    Raises:
        ConfigError: only one of ``draft_fn`` and ``finish_fn`` given.
        CalibrationError: no frame has both markers seen by >= 2 cameras.
    """
    if (draft_fn is None) != (finish_fn is None):
        raise ConfigError('match_refine: give both draft_fn and finish_fn, or neither')
    if config.first_gate_px > 0:
        g = float(config.first_gate_px)
        matcher = replace(matcher, epipolar_gate_px=g, reprojection_gate_px=g, fallback_gate_px=g)
    static = static_blob_rows(obs, share=config.static_share, radius_px=config.static_radius_px)
    extra = unmatched if unmatched is not None else Observations.empty(obs.camera_names)
    if len(extra):  # static blobs judged over every frame; those of ``obs`` as without
        both = Observations.concatenate([obs, extra])
        still_all = static_blob_rows(
            both, share=config.static_share, radius_px=config.static_radius_px
        )
        extra = extra.take(~still_all[len(obs) :])
    still = obs.take(static)
    if np.any(static):
        obs = obs.take(~static)
    rig = initial
    tight = matcher
    rep_gate = matcher.reprojection_gate_px
    len_gate = config.first_length_gate * wand_length_mm
    sigma: float | None = None
    prev: WandSamples | None = None
    result: R | None = None
    history: list[str] = []
    passes = 0
    converged = False
    drafted = False
    reuse = first.wand if first is not None and first.answers(rig, obs, tight) else None
    # markers triangulated under ``rig`` already (the first matching's, then those of
    # each refinement's samples under its rig): check_frames takes their points
    known = None
    if reuse is not None and first is not None and first.points_w_mm is not None:
        known = (reuse, first.points_w_mm)
    while True:
        wand, check, unexplained, matched = match_checked(
            rig,
            obs,
            tight,
            wand_length_mm,
            reprojection_gate_px=rep_gate,
            length_gate_mm=len_gate,
            length_z=config.factor if sigma is not None else None,
            sigma_px=sigma,
            matched=reuse,
            known=known,
        )
        reuse = None
        flagged: dict[int, str] = {}
        for i in np.flatnonzero(check.rejected):
            flagged[int(check.wand.frame[i])] = (
                f'rejected by the consistency check (pass {passes + 1})'
            )
        for i in np.flatnonzero((check.dropped_views > 0) & ~check.rejected):
            flagged[int(check.wand.frame[i])] = (
                f'{int(check.dropped_views[i])} inconsistent view(s) dropped (pass {passes + 1})'
            )
        for i in np.flatnonzero(unexplained > 0):
            flagged.setdefault(
                int(check.wand.frame[i]),
                f'{int(unexplained[i])} camera(s) saw the wand but none of their blobs matched',
            )
        history.append(
            f'matching {passes + 1}: {len(wand)} frames, gates {rep_gate:.2f} px / '
            f'{len_gate:.3g} {unit}, {int(check.dropped_views.sum())} views dropped, '
            f'{int(check.rejected.sum())} frames rejected, '
            f'{int((unexplained > 0).sum())} with unexplained views'
        )
        if before_first is not None and result is None:
            # the wand's scale against the static frame's, on the frames as matched: a
            # wrong wand length is named before the length gate rejects every frame
            before_first(matched.take(matched.valid))
        if len(wand) == 0:
            raise CalibrationError('wand: no frame has both markers seen by >= 2 cameras')
        if prev is not None and frames_equal(prev, wand):
            converged = True
            break
        if prev is not None and len(wand) < config.min_kept * len(prev):
            # the tight matching followed something else (a second wand in view): the
            # refined rig of the last matching stands
            history.append(
                f'matching {passes + 1} kept {len(wand)} of {len(prev)} frames (< '
                f'{config.min_kept:g}): the samples of matching {passes} are kept'
            )
            break
        if result is not None and passes >= config.max_passes:
            break
        drafted = draft_fn is not None and passes + 1 < config.max_passes
        result = draft_fn(wand) if draft_fn is not None and drafted else refine_fn(wand)
        passes += 1
        prev = wand
        last_flagged = flagged
        rig, last_errors, tight, rep_gate, sigma = _refined_gates(
            matcher, config, rig_of(result), wand, wand_length_mm
        )
        known = (wand, last_errors.points_w_mm)
        len_gate = config.min_length_gate_mm / LENGTH_UNITS_MM[unit]
    if result is None or prev is None:  # pragma: no cover - the loop refines at least once
        raise CalibrationError('wand: nothing was refined')
    if drafted and finish_fn is not None:
        # the samples of the drafted pass stand: its refinement is finished, the errors
        # and the lost frames' gates are the finished rig's
        result = finish_fn(result)
        rig, last_errors, tight, rep_gate, sigma = _refined_gates(
            matcher, config, rig_of(result), prev, wand_length_mm
        )
    if not converged:
        flagged = last_flagged
    ought, lost = lost_frames(
        rig,
        extra,
        tight,
        wand_length_mm,
        reprojection_gate_px=rep_gate,
        length_gate_mm=len_gate,
        length_z=config.factor,
        sigma_px=sigma,
    )
    if ought:
        history.append(
            f'{ought} frames without a wand in the first matching were seen by >= '
            f'{UNMATCHED_MIN_CAMERAS} cameras with >= 2 blobs: {len(lost)} give none with '
            f'the refined rig either'
        )
    return MatchRefine(
        refined=result,
        wand=prev,
        passes=passes,
        converged=converged,
        flagged={**flagged, **lost},
        frames=int(len(check.wand)) + ought,
        history=tuple(history),
        static_rows=int(np.count_nonzero(static)),
        static_obs=still,
        errors=last_errors,
    )


def _refined_gates(
    matcher: MatcherConfig,
    config: RematchConfig,
    rig: Rig,
    wand: WandSamples,
    wand_length_mm: float,
) -> tuple[Rig, FrameErrors, MatcherConfig, float, float]:
    """``rig`` refined on ``wand``: its frame errors, the tight matcher and reprojection
    gate of the next matching (:func:`tight_matcher`) and the noise SD of those errors,
    px (:func:`~mocap_calib.core.inliers.noise_sigma_px`)."""
    errors = frame_errors(rig, wand, wand_length_mm)
    tight, rep_gate = tight_matcher(matcher, rig, wand, config, errors=errors)
    if tight.expected_markers == 2:
        # the refined rig measures the wand within a fraction of a mm: tracks start at
        # its length (pass 1 leaves it out, the wand's scale is checked on its matches)
        tight = replace(tight, wand_length_mm=float(wand_length_mm))
    return rig, errors, tight, rep_gate, noise_sigma_px(errors, wand.mask)


def frame_offsets_px(
    still: Observations,
    static_uv_px: Array,
    static_mask: BoolArray,
    *,
    search_px: float,
    min_markers: int = 3,
) -> Array:
    """(C,) per camera, the median distance between the static frame's markers as the
    static capture saw them and the static blobs of the wand take near them, px.

    The frame's markers that stay in view while the wand is waved (paper section 2.1:
    its Z axis is the wand, its X and Y axes stay on the floor) sit still in every wand
    frame. If the frame stayed where it was captured, they sit at the pixels of the
    static capture (a few hundredths of a pixel off: both are averages); if it was moved
    in between, they sit elsewhere, and the world the static capture defined is not the
    frame the user sees. For each marker the nearest static blob within ``search_px``
    is taken, its cluster (blobs within 1.5 px) averaged; markers without one (the
    wand's, or a frame taken away) are left out; NaN for a camera with fewer than
    ``min_markers`` found (a reflection next to one marker is not the frame).

    Args:
        still: the wand take's static blobs (:func:`static_blob_rows`).
        static_uv_px: (C, M, 2) the static capture's mean marker pixels.
        static_mask: (C, M) which of them were seen.
        search_px: how far from a marker a static blob may be to count as it.
        min_markers: markers a camera must find to be judged.
    """
    c_count = static_uv_px.shape[0]
    out = np.full(c_count, np.nan)
    for c in range(c_count):
        uv = still.uv_px[still.cam_idx == c]
        if uv.shape[0] == 0:
            continue
        offsets = []
        for m in np.flatnonzero(static_mask[c]):
            p = static_uv_px[c, m]
            d = np.linalg.norm(uv - p, axis=1)
            i = int(np.argmin(d))
            if d[i] > search_px:
                continue
            near = np.linalg.norm(uv - uv[i], axis=1) <= 1.5
            offsets.append(float(np.linalg.norm(uv[near].mean(axis=0) - p)))
        if len(offsets) >= min_markers:
            out[c] = median(offsets)
    return out
