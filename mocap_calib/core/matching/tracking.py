"""Frame-to-frame identities of matched markers (paper section 2.3.1, steps 6-9).

A :class:`Tracker` owns a fixed number of *slots* (the expected markers; two for the
wand). Each frame it receives the 3D marker candidates that cross-camera matching found
and:

1. predicts every live track with a constant-velocity model,
   ``X(t) = x(t_m) + v (t - t_m)``, ``t_m`` the last frame the track was triangulated;
   ``x`` and ``v`` (mm, mm/frame) come from an alpha-beta filter of the triangulated
   positions (Kalman's steady state for constant velocity): with the initial rig a
   marker's triangulation jumps by tens of millimetres when the set of cameras that see
   it changes, and the raw difference of two triangulations would turn every such jump
   into a velocity;
2. assigns candidates to tracks by the Hungarian algorithm on the 3D distance to the
   prediction, gated by ``gate_mm + gate_growth_mm * (gap - 1)`` (the gate opens while a
   track is unseen, as the prediction gets worse);
3. starts tracks in free slots from unclaimed candidates seen by enough cameras, away
   from live tracks and, for the wand, at the known length from the other marker; a wand
   track seen in the previous frame whose candidate is now beyond its gate gives its
   slot to such candidates (the wand moved further than the gate: a fast wand, a low
   frame rate) instead of coasting with the slot taken;
4. for a live track without a candidate (the marker is seen by fewer than two cameras,
   or its candidate was lost), falls back to 2D: the blobs no candidate took are
   assigned per camera, by the Hungarian algorithm, to the projections of the
   predictions (the paper's frame-to-frame matching, with the motion predicted instead of
   the previous position). Two or more such views that triangulate consistently make the
   track measured again;
5. fills a track that was not triangulated with its prediction (``filled``), for at most
   ``max_gap_frames`` consecutive frames; the next frame without a triangulation ends
   the track and frees its slot.

The state is a few arrays per slot, so memory does not grow with the length of a take.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.geometry.epipolar import BoolArray, IntArray, RigGeometry, assign_gated

__all__ = ['TrackStep', 'Tracker', 'constant_velocity_predict']

_MIN_DEPTH_MM = 1.0

#: The common tracked frame (:meth:`Tracker._step_tracked`) by the compiled
#: :func:`~mocap_calib.core.matching.kernels.track_all` unless ``MOCAP_CALIB_NUMBA=0``;
#: the numpy code is the reference (``test/core/test_matching_compiled.py``).
COMPILED: bool = os.environ.get('MOCAP_CALIB_NUMBA', '1') != '0'


def constant_velocity_predict(
    last_w_mm: Array, velocity_mm_per_frame: Array, gap_frames: IntArray
) -> Array:
    """Constant-velocity prediction ``X + v * gap`` of M tracks.

    Args:
        last_w_mm: (M, 3) last triangulated positions, mm.
        velocity_mm_per_frame: (M, 3) velocities, mm/frame.
        gap_frames: (M,) frames since the last triangulation.

    Returns:
        (M, 3) predicted positions, mm.
    """
    return np.asarray(last_w_mm + velocity_mm_per_frame * gap_frames[:, None], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class TrackStep:
    """What the tracker decided for one frame, per slot (M slots, C cameras).

    Attributes:
        track_id: (M,) id of the track in each slot, -1 for an empty slot.
        rows: (M, C) index of the blob (into the frame's blob arrays) each camera
            contributed to the slot's marker, -1 = none.
        points_w_mm: (M, 3) triangulated or predicted position, mm (0 for empty slots).
        point_measured: (M,) triangulated this frame from >= 2 measured views.
        point_filled: (M,) predicted (gap-filled) this frame.
        reprojection_rms_px: (M,) RMS reprojection error of a measured point, ideal px.
        born: (M,) the track started this frame.
    """

    track_id: IntArray
    rows: IntArray
    points_w_mm: Array
    point_measured: BoolArray
    point_filled: BoolArray
    reprojection_rms_px: Array
    born: BoolArray


class Tracker:
    """Slot-based multi-marker tracker with constant-velocity prediction (steps 6-9).

    Args:
        geometry: the rig (projection of predictions for the 2D fallback).
        n_slots: number of expected markers M.
        gate_mm: 3D association gate one frame after a triangulation, mm.
        gate_growth_mm: gate growth per further unseen frame, mm.
        max_gap_frames: consecutive frames a track may be filled (go untriangulated).
        min_views_birth: cameras a candidate needs to start a track.
        birth_separation_mm: a new track must be at least this far from live tracks.
        wand_length_mm: with two slots, the known marker distance (None = unknown).
        wand_length_tol_mm: accepted deviation from ``wand_length_mm`` at a track start.
        fallback_gate_px: 2D gate of the fallback, ideal px.
        reprojection_gate_px: reprojection gate when fallback views are triangulated.
        alpha: position gain of the alpha-beta filter, in (0, 1].
        beta: velocity gain of the alpha-beta filter, in (0, 1].
    """

    __slots__ = (
        '_geo',
        '_m',
        '_gate',
        '_growth',
        '_max_gap',
        '_min_views',
        '_sep',
        '_length',
        '_length_tol',
        '_gate_2d',
        '_gate_reproj',
        '_active',
        '_id',
        '_last',
        '_vel',
        '_last_frame',
        '_last_seen',
        '_next_id',
        '_alpha',
        '_beta',
        '_updates',
    )

    def __init__(
        self,
        geometry: RigGeometry,
        *,
        n_slots: int,
        gate_mm: float,
        gate_growth_mm: float,
        max_gap_frames: int,
        min_views_birth: int,
        birth_separation_mm: float,
        wand_length_mm: float | None,
        wand_length_tol_mm: float,
        fallback_gate_px: float,
        reprojection_gate_px: float,
        alpha: float = 0.6,
        beta: float = 0.2,
    ) -> None:
        if n_slots < 1:
            raise ConfigError(f'tracker: n_slots must be >= 1, got {n_slots}')
        for name, gain in (('alpha', alpha), ('beta', beta)):
            if not 0.0 < gain <= 1.0:
                raise ConfigError(f'tracker: {name} must be in (0, 1], got {gain}')
        self._alpha = float(alpha)
        self._beta = float(beta)
        self._geo = geometry
        self._m = n_slots
        self._gate = float(gate_mm)
        self._growth = float(gate_growth_mm)
        self._max_gap = int(max_gap_frames)
        self._min_views = int(min(min_views_birth, geometry.n_cameras))
        self._sep = float(birth_separation_mm)
        self._length = None if wand_length_mm is None else float(wand_length_mm)
        self._length_tol = float(wand_length_tol_mm)
        self._gate_2d = float(fallback_gate_px)
        self._gate_reproj = float(reprojection_gate_px)
        self._next_id = 0
        self._active = np.zeros(n_slots, dtype=bool)
        self._id = np.full(n_slots, -1, dtype=np.int64)
        self._last = np.zeros((n_slots, 3))
        self._vel = np.zeros((n_slots, 3))
        self._last_seen = np.zeros(n_slots, dtype=np.int64)
        self._updates = np.zeros(n_slots, dtype=np.int64)
        self._last_frame: int | None = None

    @property
    def n_slots(self) -> int:
        """M."""
        return self._m

    @property
    def last_frame(self) -> int | None:
        """The last frame stepped, or None."""
        return self._last_frame

    @property
    def track_ids(self) -> IntArray:
        """(M,) each slot's track id (-1: no track), a copy."""
        return np.where(self._active, self._id, -1)

    def reset(self) -> None:
        """End every track (ids keep counting up)."""
        self._active[:] = False
        self._id[:] = -1
        self._last_frame = None

    # Long: one tracking step (predict, gate, assign, birth, fill) over arrays of tracks;
    # 18 lines are the docstring.
    def step(
        self,
        frame: int,
        cand_w_mm: Array,
        cand_ok: BoolArray,
        cand_rows: IntArray,
        cand_rms_px: Array,
        blob_cam: IntArray,
        blob_xy_n: Array,
        blob_free: BoolArray,
    ) -> TrackStep:
        """Advance to ``frame`` with its candidates (steps 1-5 of the module docstring).

        Args:
            frame: frame number, larger than the previous one.
            cand_w_mm: (K, 3) candidate positions, mm.
            cand_ok: (K,) which candidates exist.
            cand_rows: (K, C) blob index per camera of each candidate, -1 = none.
            cand_rms_px: (K,) RMS reprojection error of each candidate, ideal px.
            blob_cam: (n,) camera of each blob of the frame.
            blob_xy_n: (n, 2) undistorted normalised coordinates of each blob.
            blob_free: (n,) blobs the fallback may use (valid, not merged).

        Returns:
            The slots' state for this frame.

        Raises:
            ObservationError: ``frame`` does not increase.
        """
        if self._last_frame is not None and frame <= self._last_frame:
            raise ObservationError(
                f'frame {frame} arrived after frame {self._last_frame}: frames must increase'
            )
        prev_frame = self._last_frame
        if prev_frame is not None and self._active.all():
            tracked = self._step_tracked(frame, cand_w_mm, cand_ok, cand_rows, cand_rms_px)
            if tracked is not None:
                return tracked
        self._last_frame = frame
        m = self._m
        c_count = self._geo.n_cameras
        active = self._active
        gap = frame - self._last_seen
        expired = active & (gap - 1 > self._max_gap)
        if expired.any():
            active[expired] = False
            self._id[expired] = -1
        pred = constant_velocity_predict(self._last, self._vel, gap)

        slot_cand = np.full(m, -1, dtype=np.int64)
        ok_idx = np.flatnonzero(cand_ok)
        act_idx = np.flatnonzero(active)
        if act_idx.size and ok_idx.size:
            gate = self._gate + self._growth * (gap[act_idx] - 1).astype(np.float64)
            diff = pred[act_idx][:, None, :] - cand_w_mm[ok_idx][None, :, :]
            dist = np.sqrt(np.einsum('tkd,tkd->tk', diff, diff)) / gate[:, None]
            r, c = assign_gated(dist, 1.0)
            slot_cand[act_idx[r]] = ok_idx[c]

        born = np.zeros(m, dtype=bool)
        if prev_frame is not None and ok_idx.size > np.count_nonzero(slot_cand >= 0):
            # A track measured in the previous frame and beyond its gate now, while
            # well-seen candidates are unclaimed: the marker moved further than the gate
            # (a fast wand, a low frame rate). The track ends and the candidates start new
            # ones, instead of coasting for max_gap_frames with the slot taken while the
            # wand is in full view (ring8 at 15 Hz: 53 of 400 frames lost, 1.19x the floor
            # against 1.10x with every frame). With the wand's length known, a wand starts
            # again only at its length; else only when every track jumped and a full set
            # of candidates is there; a candidate needs a third view (two views of a ghost
            # on an epipolar line agree by construction).
            jumped = active & (slot_cand < 0) & (self._last_seen == prev_frame)
            wand = self._m == 2 and self._length is not None
            if jumped.any() and (wand or np.array_equal(jumped, active)):
                active[jumped] = False
                self._births(
                    frame, cand_w_mm, ok_idx, cand_rows, cand_rms_px, pred, slot_cand, born,
                    pair_only=True, min_views=max(self._min_views, 3),
                )  # fmt: skip
                active[jumped & ~born] = True
        if not active.all() and ok_idx.size > np.count_nonzero(slot_cand >= 0):
            self._births(frame, cand_w_mm, ok_idx, cand_rows, cand_rms_px, pred, slot_cand, born)

        rows = np.full((m, c_count), -1, dtype=np.int64)
        has = slot_cand >= 0
        rows[has] = cand_rows[slot_cand[has]]
        points = np.zeros((m, 3))
        points[has] = cand_w_mm[slot_cand[has]]
        measured = has.copy()
        rms = np.zeros(m)
        rms[has] = cand_rms_px[slot_cand[has]]

        lost = active & ~has
        if lost.any() and blob_free.any():
            free = blob_free.copy()
            used = rows[rows >= 0]
            free[used] = False
            if free.any():
                self._fallback(
                    np.flatnonzero(lost),
                    pred,
                    gap,
                    blob_cam,
                    blob_xy_n,
                    free,
                    rows,
                    points,
                    measured,
                    rms,
                )

        # Update the state of triangulated tracks; predict the others.
        upd = measured & active & ~born
        if upd.any():
            dt = gap[upd].astype(np.float64)[:, None]
            resid = points[upd] - pred[upd]
            first = (self._updates[upd] == 0)[:, None]
            # Two-point start, then the alpha-beta filter.
            self._vel[upd] = np.where(
                first,
                (points[upd] - self._last[upd]) / dt,
                self._vel[upd] + self._beta * resid / dt,
            )
            self._last[upd] = np.where(first, points[upd], pred[upd] + self._alpha * resid)
            self._last_seen[upd] = frame
            self._updates[upd] += 1
        # A track that would be filled for more than max_gap frames ends now.
        over = active & ~measured & (gap > self._max_gap)
        if over.any():
            active[over] = False
            self._id[over] = -1
            rows[over] = -1
        filled = active & ~measured
        points[filled] = pred[filled]
        return TrackStep(
            track_id=np.where(active, self._id, -1),
            rows=rows,
            points_w_mm=points,
            point_measured=measured & active,
            point_filled=filled,
            reprojection_rms_px=rms,
            born=born,
        )

    def _step_tracked(
        self,
        frame: int,
        cand_w_mm: Array,
        cand_ok: BoolArray,
        cand_rows: IntArray,
        cand_rms_px: Array,
    ) -> TrackStep | None:
        """:meth:`step` when every slot is live and each gets a candidate within its gate.

        The common frame of a take (the wand in view, tracked): no expiry, no birth, no
        fallback, no fill. The same operations on the same values as :meth:`step`'s
        general path, so the same result bit for bit; ``None`` (nothing changed) when the
        frame is not such a frame, and :meth:`step` takes the general path.
        """
        m = self._m
        if COMPILED:
            return self._step_tracked_compiled(frame, cand_w_mm, cand_ok, cand_rows, cand_rms_px)
        gap = frame - self._last_seen
        if int(gap.max()) - 1 > self._max_gap:
            return None
        ok_idx = np.flatnonzero(cand_ok)
        if ok_idx.size < m:
            return None
        pred = constant_velocity_predict(self._last, self._vel, gap)
        gate = self._gate + self._growth * (gap - 1).astype(np.float64)
        diff = pred[:, None, :] - cand_w_mm[ok_idx][None, :, :]
        dist = np.sqrt(np.einsum('tkd,tkd->tk', diff, diff)) / gate[:, None]
        r, c = assign_gated(dist, 1.0)
        if r.size < m:
            return None
        # r is 0..m-1 (assign_gated orders by row)
        sel = ok_idx[c]
        points = cand_w_mm[sel]
        dt = gap.astype(np.float64)[:, None]
        resid = points - pred
        first = (self._updates == 0)[:, None]
        self._vel[:] = np.where(
            first, (points - self._last) / dt, self._vel + self._beta * resid / dt
        )
        self._last[:] = np.where(first, points, pred + self._alpha * resid)
        self._last_seen[:] = frame
        self._updates += 1
        return self._every_track_measured(frame, sel, cand_w_mm, cand_rows, cand_rms_px)

    def _step_tracked_compiled(
        self,
        frame: int,
        cand_w_mm: Array,
        cand_ok: BoolArray,
        cand_rows: IntArray,
        cand_rms_px: Array,
    ) -> TrackStep | None:
        """:meth:`_step_tracked` by the compiled ``kernels.track_all`` (the same steps)."""
        from mocap_calib.core.matching.kernels import track_all

        m = self._m
        sel = np.empty(m, dtype=np.int64)
        tracked = track_all(
            int(frame), self._last, self._vel, self._last_seen, self._updates,
            np.ascontiguousarray(cand_w_mm, dtype=np.float64),
            np.ascontiguousarray(cand_ok, dtype=np.bool_), self._gate, self._growth,
            self._max_gap, self._alpha, self._beta, sel,
        )  # fmt: skip
        if not tracked:
            return None
        return self._every_track_measured(frame, sel, cand_w_mm, cand_rows, cand_rms_px)

    def run_tracked(
        self, frames: IntArray, start: int, cand_w_mm: Array, cand_ok: BoolArray, sel: IntArray
    ) -> int:
        """:meth:`step` of frames ``start, start + 1, ...`` of a take in one compiled call
        while each is a common frame (:meth:`_step_tracked`), the tracker left as those
        steps leave it (:func:`~mocap_calib.core.matching.kernels.track_run`).

        Each such step's :class:`TrackStep` follows from the candidate ``sel`` of each
        slot: the slots' track ids (unchanged by it), ``cand_rows[sel]``,
        ``cand_w_mm[sel]`` measured, ``cand_rms_px[sel]``, none filled or born.

        Args:
            frames: (F,) the take's frame numbers (increasing).
            start: the first frame index to step.
            cand_w_mm: (F, K, 3) every frame's candidates, mm; ``cand_ok`` (F, K).
            sel: (F, M) int64, C-contiguous: rows ``start .. end - 1`` written, the
                candidate of each slot (one array for a whole take: allocated per call it
                made a take whose frames are rarely common quadratic).

        Returns:
            ``end``: frames ``start .. end - 1`` were stepped (none when ``end == start``:
            the frame at ``start`` needs :meth:`step`, or the tracker is not compiled, has
            no last frame or a slot without a track).
        """
        if not COMPILED or self._last_frame is None or not self._active.all():
            return start
        from mocap_calib.core.matching.kernels import track_run

        end = int(
            track_run(
                np.ascontiguousarray(frames, dtype=np.int64), int(start),
                int(self._last_frame), self._last, self._vel, self._last_seen,
                self._updates, np.ascontiguousarray(cand_w_mm, dtype=np.float64),
                np.ascontiguousarray(cand_ok, dtype=np.bool_), self._gate, self._growth,
                self._max_gap, self._alpha, self._beta, sel,
            )
        )  # fmt: skip
        if end > start:
            self._last_frame = int(frames[end - 1])
        return end

    def _every_track_measured(
        self,
        frame: int,
        sel: IntArray,
        cand_w_mm: Array,
        cand_rows: IntArray,
        cand_rms_px: Array,
    ) -> TrackStep:
        """The step of a common frame (:meth:`_step_tracked`): slot ``i`` took candidate
        ``sel[i]``, every track measured, none filled or born."""
        m = self._m
        self._last_frame = frame
        return TrackStep(
            track_id=self._id.copy(),
            rows=cand_rows[sel],
            points_w_mm=cand_w_mm[sel],
            point_measured=np.ones(m, dtype=bool),
            point_filled=np.zeros(m, dtype=bool),
            reprojection_rms_px=cand_rms_px[sel],
            born=np.zeros(m, dtype=bool),
        )

    def _births(
        self,
        frame: int,
        cand_w_mm: Array,
        ok_idx: IntArray,
        cand_rows: IntArray,
        cand_rms_px: Array,
        pred: Array,
        slot_cand: IntArray,
        born: BoolArray,
        *,
        pair_only: bool = False,
        min_views: int | None = None,
    ) -> None:
        """Start tracks in the free slots (step 3). ``pair_only``: a wand starts only as
        a pair at its length (or one marker at its length from the other, live one), other
        markers only as a full set of free slots; ``min_views`` (default
        ``min_views_birth``) views a candidate needs."""
        active = self._active
        taken = set(slot_cand[slot_cand >= 0].tolist())
        views = np.count_nonzero(cand_rows >= 0, axis=1)
        need = self._min_views if min_views is None else min_views
        pool = [int(k) for k in ok_idx if int(k) not in taken and views[k] >= need]
        live = np.flatnonzero(active)
        ref = np.zeros((live.size, 3))
        if live.size:
            ref = np.where(slot_cand[live, None] >= 0, cand_w_mm[slot_cand[live]], pred[live])
            pool = [
                k
                for k in pool
                if float(np.min(np.linalg.norm(ref - cand_w_mm[k], axis=1))) >= self._sep
            ]
        if not pool:
            return
        # Most views first, then smallest residual: independent of camera and blob order.
        pool.sort(key=lambda k: (-int(views[k]), float(cand_rms_px[k])))
        free = [int(s) for s in np.flatnonzero(~active)]
        chosen: list[int] = []
        if self._m == 2 and self._length is not None:
            if live.size == 1:
                other = ref[0]
                for k in pool:
                    if abs(float(np.linalg.norm(cand_w_mm[k] - other)) - self._length) <= (
                        self._length_tol
                    ):
                        chosen = [k]
                        break
            else:
                best: tuple[float, int, int] | None = None
                for i, ka in enumerate(pool):
                    for kb in pool[i + 1 :]:
                        err = abs(
                            float(np.linalg.norm(cand_w_mm[ka] - cand_w_mm[kb])) - self._length
                        )
                        if err <= self._length_tol and (best is None or err < best[0]):
                            best = (err, ka, kb)
                if best is not None:
                    chosen = [best[1], best[2]]
                elif not pair_only:
                    chosen = pool[:1]
        elif not pair_only or len(pool) >= len(free):
            chosen = pool[: len(free)]
        if len(chosen) > 1:
            # Slot order by position (x, then y, z): independent of camera order.
            chosen.sort(key=lambda k: tuple(cand_w_mm[k].tolist()))
        for slot, k in zip(free, chosen, strict=False):
            slot_cand[slot] = k
            born[slot] = True
            active[slot] = True
            self._id[slot] = self._next_id
            self._next_id += 1
            self._last[slot] = cand_w_mm[k]
            self._vel[slot] = 0.0
            self._last_seen[slot] = frame
            self._updates[slot] = 0

    def _fallback(
        self,
        lost: IntArray,
        pred: Array,
        gap: IntArray,
        blob_cam: IntArray,
        blob_xy_n: Array,
        free: BoolArray,
        rows: IntArray,
        points: Array,
        measured: BoolArray,
        rms: Array,
    ) -> None:
        geo = self._geo
        pc = geo.to_cameras(pred[lost])  # (T, C, 3)
        z = pc[:, :, 2]
        front = z > _MIN_DEPTH_MM
        xy = pc[:, :, :2] / np.where(front, z, 1.0)[:, :, None]
        free_idx = np.flatnonzero(free)
        dist_px = np.full(rows.shape, np.inf)
        for c in np.unique(blob_cam[free_idx]).tolist():
            b = free_idx[blob_cam[free_idx] == c]
            d = xy[:, None, c, :] - blob_xy_n[None, b, :]
            cost = np.hypot(d[..., 0], d[..., 1]) * geo.focal_px[c]
            cost = np.where(front[:, c, None], cost, np.inf)
            r, k = assign_gated(cost, self._gate_2d)
            for ti, bi in zip(r.tolist(), k.tolist(), strict=True):
                rows[lost[ti], c] = b[bi]
                dist_px[lost[ti], c] = cost[ti, bi]
        for slot in lost.tolist():
            cams = np.flatnonzero(rows[slot] >= 0)
            if cams.size >= 2:
                xy_v = np.zeros((1, geo.n_cameras, 2))
                mask = np.zeros((1, geo.n_cameras), dtype=bool)
                xy_v[0, cams] = blob_xy_n[rows[slot, cams]]
                mask[0, cams] = True
                X, valid = geo.triangulate(xy_v, mask, iterations=2)
                if valid[0]:
                    pcx = geo.to_cameras(X[0])[cams]
                    if np.all(pcx[:, 2] > _MIN_DEPTH_MM):
                        e = np.hypot(*(pcx[:, :2] / pcx[:, 2:3] - xy_v[0, cams]).T)
                        e = e * geo.focal_px[cams]
                        gate = self._gate + self._growth * float(gap[slot] - 1)
                        near = float(np.linalg.norm(X[0] - pred[slot])) <= gate
                        if near and float(e.max()) < self._gate_reproj:
                            points[slot] = X[0]
                            measured[slot] = True
                            rms[slot] = float(np.sqrt(np.mean(e * e)))
                            continue
                # Inconsistent views: keep the one closest to its prediction.
                best = int(cams[np.argmin(dist_px[slot, cams])])
                keep = rows[slot, best]
                rows[slot] = -1
                rows[slot, best] = keep
