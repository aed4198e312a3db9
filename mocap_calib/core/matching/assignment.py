"""Cross-camera assignment: epipolar candidate pairs, dense hypotheses and the Hungarian step."""

from __future__ import annotations

import functools
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.geometry.epipolar import (
    BoolArray,
    IntArray,
    RigGeometry,
    assign_gated,
)
from mocap_calib.core.matching.config import _BATCH_ELEMENTS, _KEY_SCALE, _RIDGE, MatcherConfig
from mocap_calib.core.order_stats import unique

__all__ = []

#: Frames of three or more cameras matched by the compiled kernels (:mod:`.kernels`)
#: unless ``MOCAP_CALIB_NUMBA=0``; the numpy :func:`_dense_match` is the reference they
#: are tested against (and the path of two-camera rigs). Benchmarks switch it to compare
#: the two in one run.
COMPILED: bool = os.environ.get('MOCAP_CALIB_NUMBA', '1') != '0'


# --------------------------------------------------------------------------------------
# The shared per-frame core


@dataclass(frozen=True, slots=True, eq=False)
class _Rows:
    """Blobs of a batch of frames, sorted by (frame, camera, u, v) (N rows, F frames).

    Attributes:
        order: (N,) input row of each sorted row.
        fpos: (N,) frame position, 0..F-1.
        cam: (N,) rig camera index.
        uv_px: (N, 2) observed centroids, px.
        xy_n: (N, 2) undistorted normalised coordinates (0 where not ``ok``).
        uvi: (N, 2) ideal pixels ``K xy_n``.
        ok: (N,) taken into matching (inside the image, finite, within the per-camera cap).
        rank: (N,) index of the blob among the ``ok`` blobs of its camera and frame.
        frames: (F,) frame numbers.
        start: (F + 1,) first sorted row of each frame.
    """

    order: IntArray
    fpos: IntArray
    cam: IntArray
    uv_px: Array
    xy_n: Array
    uvi: Array
    ok: BoolArray
    rank: IntArray
    frames: IntArray
    start: IntArray


@dataclass(frozen=True, slots=True, eq=False)
class _Cands:
    """Marker candidates of F frames (K per frame) and blob flags of the N sorted rows."""

    ok: BoolArray  # (F, K)
    X: Array  # (F, K, 3) mm
    rows: IntArray  # (F, K, C) sorted row per camera, -1 = none
    rms: Array  # (F, K) ideal px
    partner: BoolArray  # (N,)


def _camera_map(rig_names: tuple[str, ...], obs_names: tuple[str, ...]) -> IntArray:
    index = {n: i for i, n in enumerate(rig_names)}
    out = np.empty(len(obs_names), dtype=np.int64)
    for j, name in enumerate(obs_names):
        if name not in index:
            raise ObservationError(
                f'observations of camera {name!r}: not a camera of the rig {list(rig_names)}'
            )
        out[j] = index[name]
    return out


def _canonical_order(frame: IntArray, cam: IntArray, uv_px: Array, c_count: int) -> IntArray:
    """(N,) ``np.lexsort((v, u, cam, frame))``: the rows by frame, camera, u, v, ties in
    their order.

    (frame, camera) is one integer key (``frame * C + cam``, 0 <= cam < C) and v decides
    only between equal u of one frame and camera, so two stable sorts (u, then the key)
    give the same order as lexsort's four; when such a tie (or a NaN u) exists, lexsort
    itself sorts.
    """
    n = int(frame.size)
    limit = np.iinfo(np.int64).max // (2 * max(c_count, 1))
    if n < 2 or int(np.max(np.abs(frame))) >= limit:
        return np.lexsort((uv_px[:, 1], uv_px[:, 0], cam, frame)).astype(np.int64)
    key = frame.astype(np.int64) * c_count + cam
    by_u = np.argsort(uv_px[:, 0], kind='stable')
    order = by_u[np.argsort(key[by_u], kind='stable')].astype(np.int64)
    key_s = key[order]
    u_s = uv_px[order, 0]
    if np.isnan(u_s).any() or np.any((key_s[1:] == key_s[:-1]) & (u_s[1:] == u_s[:-1])):
        return np.lexsort((uv_px[:, 1], uv_px[:, 0], cam, frame)).astype(np.int64)
    return order


def _prepare(
    geo: RigGeometry,
    cfg: MatcherConfig,
    frame: IntArray,
    cam: IntArray,
    uv_px: Array,
    frames: IntArray | None = None,
) -> _Rows:
    """Sort blobs canonically, undistort them and rank them per (frame, camera).

    Args:
        geo: rig constants.
        cfg: ``max_blobs_per_camera``.
        frame: (N,) frame numbers; ``cam``: (N,) rig camera indices; ``uv_px``: (N, 2).
        frames: the frame numbers of the batch (sorted) when known (the pushed frame);
            else the unique frame numbers.
    """
    n = int(frame.size)
    c_count = geo.n_cameras
    if frames is not None and frames.size == 1:  # a pushed frame: one frame number
        order = np.lexsort((uv_px[:, 1], uv_px[:, 0], cam)).astype(np.int64)
        frames_u = frames
        fpos = np.zeros(n, dtype=np.int64)
        start = np.array([0, n], dtype=np.int64)
    else:
        order = _canonical_order(frame, cam, uv_px, c_count)
        frame_s = frame[order]
        if frames is None:
            frames_u, fpos = np.unique(frame_s, return_inverse=True)
        else:
            frames_u = frames
            fpos = np.searchsorted(frames_u, frame_s)
        fpos = fpos.astype(np.int64).reshape(-1)
        start = np.append(np.searchsorted(frame_s, frames_u), n).astype(np.int64)
    cam_s = cam[order]
    uv_s = uv_px[order]
    size = geo.size_px[cam_s]
    ok = np.all(uv_s >= -0.5, axis=1) & np.all(uv_s <= size - 0.5, axis=1)
    xy = np.zeros((n, 2))
    if ok.any():
        with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
            xy[ok] = geo.undistort(cam_s[ok], uv_s[ok])
    ok &= np.all(np.isfinite(xy), axis=1)
    xy[~ok] = 0.0
    uvi = geo.ideal_pixels(cam_s, xy)
    rank = np.full(n, -1, dtype=np.int64)
    idx = np.flatnonzero(ok)
    if idx.size:
        key = fpos[idx] * c_count + cam_s[idx]
        first = np.empty(idx.size, dtype=bool)
        first[0] = True
        first[1:] = key[1:] != key[:-1]
        group_start = np.flatnonzero(first)
        rank[idx] = np.arange(idx.size) - group_start[np.cumsum(first) - 1]
        ok &= rank < cfg.max_blobs_per_camera
    return _Rows(order, fpos, cam_s, uv_s, xy, uvi, ok, rank, frames_u.astype(np.int64), start)


def _support(e: Array, gate: float) -> tuple[IntArray, BoolArray, IntArray, Array]:
    """Nearest blob per camera, supporting cameras, their count and mean error."""
    emin = e.min(axis=-1)
    arg = e.argmin(axis=-1)
    sup = emin < gate
    nsup = np.count_nonzero(sup, axis=-1)
    cost = np.where(sup, emin, 0.0).sum(axis=-1) / np.maximum(nsup, 1)
    return arg, sup, nsup, cost


def _project_normalized(geo: RigGeometry, X: Array, min_depth: float) -> tuple[Array, BoolArray]:
    """(..., 3) points -> (..., C, 2) normalised projections and (..., C) in-front mask."""
    shape = X.shape[:-1]
    c_count = geo.n_cameras
    pc = (X.reshape(-1, 3) @ geo.R_cw.reshape(-1, 3).T).reshape(-1, c_count, 3) + geo.t_cw_mm
    z = pc[:, :, 2]
    front = z > min_depth
    xy = pc[:, :, :2] / np.where(front, z, 1.0)[:, :, None]
    return xy.reshape(shape + (c_count, 2)), front.reshape(shape + (c_count,))


@functools.lru_cache(maxsize=64)
def _hypothesis_index(C: int, S: int) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Index arrays of the ``H = P S S`` hypotheses of C cameras with S blob slots.

    Hypothesis ``h = (p * S + i) * S + j`` pairs blob ``i`` of camera ``pair_a[p]`` with
    blob ``j`` of camera ``pair_b[p]`` (pairs in :func:`numpy.triu_indices` order, as in
    :class:`RigGeometry`). Returns the flat ``(camera, blob)`` index of both generating
    blobs and the flat ``(hypothesis, camera)`` index of both generating cameras.
    """
    pa, pb = np.triu_indices(C, k=1)
    P = pa.size
    H = P * S * S
    hh = np.arange(H)
    gen_ca = np.repeat(pa, S * S)
    gen_cb = np.repeat(pb, S * S)
    gen_a = gen_ca * S + np.tile(np.repeat(np.arange(S), S), P)
    gen_b = gen_cb * S + np.tile(np.arange(S), P * S)
    out = tuple(a.astype(np.int64) for a in (gen_a, gen_b, hh * C + gen_ca, hh * C + gen_cb))
    for arr in out:
        arr.setflags(write=False)
    return out[0], out[1], out[2], out[3]


# Long: one vectorised pass over B frames (steps 2-5 of the module docstring); split, its (B, P, S,
# S) intermediates would be passed between helpers.
def _dense_match(
    geo: RigGeometry, cfg: MatcherConfig, X: Array, U: Array, V: BoolArray
) -> tuple[BoolArray, Array, IntArray, Array, BoolArray]:
    """Steps 2-5 of the module docstring for B frames padded to S blobs per camera.

    Args:
        geo: rig constants.
        cfg: gates.
        X: (B, C, S, 2) undistorted normalised blob coordinates.
        U: (B, C, S, 2) the same in ideal pixels.
        V: (B, C, S) which entries are blobs.

    Returns:
        ``ok (B, K)``, ``points_w_mm (B, K, 3)``, ``slot (B, K, C)`` (blob index per
        camera, -1 = none), ``rms_px (B, K)``, ``partner (B, C, S)`` (blob has an
        epipolar partner).
    """
    B, C, S, _ = X.shape
    K = cfg.max_candidates
    pa, pb = geo.pair_a, geo.pair_b
    P = int(pa.size)
    H = P * S * S
    ar = np.arange(B)
    f = geo.focal_px
    gate = cfg.reprojection_gate_px

    # Eq. 8 for every pair of cameras and blobs: (B, P, S_a, S_b).
    hU = np.concatenate([U, np.ones(U.shape[:-1] + (1,))], axis=-1)
    xa = hU[:, pa]
    xb = hU[:, pb]
    Fp = geo.F[pa, pb]
    lb = np.matmul(xa, np.swapaxes(Fp, 1, 2))  # lines in b of the blobs of a
    la = np.matmul(xb, Fp)  # lines in a of the blobs of b
    r = np.abs(np.matmul(lb, np.swapaxes(xb, 2, 3)))
    tiny = 1e-300
    d = 0.5 * (
        r / np.maximum(np.hypot(lb[..., 0], lb[..., 1]), tiny)[..., :, None]
        + r / np.maximum(np.hypot(la[..., 0], la[..., 1]), tiny)[..., None, :]
    )
    pv = V[:, pa][..., :, None] & V[:, pb][..., None, :] & (d < cfg.epipolar_gate_px)
    # (B, P, S) -> (B, C, S) through the pair-camera incidence.
    partner = (
        np.matmul(geo.pair_incidence_a.T, pv.any(axis=3).astype(np.float64))
        + np.matmul(geo.pair_incidence_b.T, pv.any(axis=2).astype(np.float64))
    ) > 0

    img = _image_term(cfg, geo, U, V)

    # Two-view linear triangulation of the gated pairs (eq. 6, inhomogeneous form).
    R = geo.R_cw
    t = geo.t_cw_mm
    x = X[..., 0]
    y = X[..., 1]
    a1 = x[..., None] * R[None, :, None, 2] - R[None, :, None, 0]  # (B, C, S, 3)
    a2 = y[..., None] * R[None, :, None, 2] - R[None, :, None, 1]
    b1 = t[None, :, None, 0] - x * t[None, :, None, 2]
    b2 = t[None, :, None, 1] - y * t[None, :, None, 2]
    bi, pi, ii, jj = np.nonzero(pv)
    ca = pa[pi]
    cb = pb[pi]
    A1a, A2a, A1b, A2b = a1[bi, ca, ii], a2[bi, ca, ii], a1[bi, cb, jj], a2[bi, cb, jj]
    M = (
        A1a[:, :, None] * A1a[:, None, :]
        + A2a[:, :, None] * A2a[:, None, :]
        + A1b[:, :, None] * A1b[:, None, :]
        + A2b[:, :, None] * A2b[:, None, :]
    )
    g = (
        A1a * b1[bi, ca, ii, None]
        + A2a * b2[bi, ca, ii, None]
        + A1b * b1[bi, cb, jj, None]
        + A2b * b2[bi, cb, jj, None]
    )
    M += np.eye(3) * (_RIDGE * np.trace(M, axis1=1, axis2=2))[:, None, None]
    Xg = np.zeros((B, P, S, S, 3))
    if bi.size:
        Xg[bi, pi, ii, jj] = np.linalg.solve(M, g[:, :, None])[:, :, 0]
    Xh = Xg.reshape(B, H, 3)

    # Confirmation in all views: (B, H, C, S) reprojection errors, ideal px.
    xy, front = _project_normalized(geo, Xh, cfg.min_depth_mm)
    ex = xy[..., 0, None] - X[:, None, :, :, 0]
    ey = xy[..., 1, None] - X[:, None, :, :, 1]
    e = np.sqrt(ex * ex + ey * ey) * f[None, None, :, None]
    e = np.where(front[..., None] & V[:, None], e, np.inf)
    gen_a, gen_b, sup_a, sup_b = _hypothesis_index(C, S)
    arg, sup, nsup, cost = _support(e, gate)
    img_h = img.reshape(B, H)
    alive = pv.reshape(B, H)
    alive &= sup.reshape(B, H * C)[:, sup_a] & sup.reshape(B, H * C)[:, sup_b]

    cand_ok = np.zeros((B, K), dtype=bool)
    cand_slot = np.full((B, K, C), -1, dtype=np.int64)
    n_rounds = 0
    if C == 2:
        pair_cost = (d + img).reshape(B, H)
        for b in np.flatnonzero(alive.any(axis=1)).tolist():
            cst = np.where(alive[b], pair_cost[b], np.inf).reshape(S, S)
            finite = np.isfinite(cst)
            rr, cc = assign_gated(cst, float(cst[finite].max()) * (S + 1) + 1.0)
            for k, (i, j) in enumerate(zip(rr.tolist()[:K], cc.tolist()[:K], strict=True)):
                cand_ok[b, k] = True
                cand_slot[b, k] = (i, j)
                n_rounds = max(n_rounds, k + 1)
    else:
        claimed = np.zeros((B, C, S), dtype=bool)
        key = nsup * _KEY_SCALE - (cost + img_h)
        r2 = cfg.duplicate_radius_mm**2
        for k in range(K):
            kk = np.where(alive, key, -np.inf)
            best = kk.argmax(axis=1)
            ok = alive[ar, best]
            if not ok.any():
                break
            cand_ok[:, k] = ok
            sel = sup[ar, best] & ok[:, None]
            slot = arg[ar, best]
            cand_slot[:, k] = np.where(sel, slot, -1)
            n_rounds = k + 1
            if k == K - 1:
                break
            bb, cc = np.nonzero(sel)
            claimed[bb, cc, slot[bb, cc]] = True
            dx = Xh - Xh[ar, best][:, None, :]
            dup = (dx * dx).sum(axis=-1) < r2
            flat = claimed.reshape(B, C * S)
            alive &= ~(flat[:, gen_a] | flat[:, gen_b] | (dup & ok[:, None]))
            if not alive.any():
                break
            e = np.where(claimed[:, None], np.inf, e)
            arg, sup, nsup, cost = _support(e, gate)
            key = nsup * _KEY_SCALE - (cost + img_h)
            alive &= sup.reshape(B, H * C)[:, sup_a] & sup.reshape(B, H * C)[:, sup_b]

    # Later stages work on the candidate columns actually filled.
    K_all = K
    K = n_rounds
    cand_ok = cand_ok[:, :K]
    cand_slot = cand_slot[:, :K]

    # Re-triangulate every candidate from its supporting views.
    Xr, vr, er = _triangulate_assigned(geo, cfg, X, cand_slot)
    vr &= cand_ok

    # Per-camera assignment of blobs to candidates on the reprojection error.
    xy2, front2 = _project_normalized(geo, Xr, cfg.min_depth_mm)  # (B, K, C, 2)
    ex = xy2[..., 0, None] - X[:, None, :, :, 0]
    ey = xy2[..., 1, None] - X[:, None, :, :, 1]
    e2 = np.sqrt(ex * ex + ey * ey) * f[None, None, :, None]
    e2 = np.where(front2[..., None] & V[:, None] & vr[:, :, None, None], e2, np.inf)
    # The assignment looks twice as far as the gate and then drops what is beyond it:
    # truncating at the gate first would let a marker whose own blob is just outside take
    # its neighbour's blob (leaving a blob unmatched "costs" only the gate).
    wide = 2.0 * gate
    e2w = np.where(e2 < wide, e2, np.inf)
    nb = e2w.argmin(axis=-1)
    assign = np.where(np.isfinite(e2w.min(axis=-1)), nb, -1)  # (B, K, C)
    taken = np.zeros((B, C, S), dtype=np.int64)
    for k in range(K):
        taken += assign[:, k, :, None] == np.arange(S)
    for b, c in zip(*np.nonzero((taken > 1).any(axis=-1)), strict=True):
        rr, cc = assign_gated(e2w[b, :, c, :], wide)
        assign[b, :, c] = -1
        assign[b, rr, c] = cc
    e_as = np.take_along_axis(e2, np.maximum(assign, 0)[..., None], axis=-1)[..., 0]
    assign[e_as >= gate] = -1

    # Final triangulation where the assignment changed the views; then drop the worst
    # view once if it is outside the gate.
    Xf, vf, ef = Xr, vr, er
    changed = vr & np.any(assign != cand_slot, axis=-1)
    if changed.any():
        bb, kk = np.nonzero(changed)
        Xf2, vf2, ef2 = _triangulate_assigned(geo, cfg, X[bb], assign[bb, kk][:, None])
        Xf[bb, kk] = Xf2[:, 0]
        vf[bb, kk] = vf2[:, 0]
        ef[bb, kk] = ef2[:, 0]
    nv = np.count_nonzero(assign >= 0, axis=-1)
    worst = np.where(assign >= 0, ef, -1.0)
    wc = worst.argmax(axis=-1)
    bad = (worst.max(axis=-1) >= gate) & (nv > 2) & vf
    if bad.any():
        bb, kk = np.nonzero(bad)
        assign[bb, kk, wc[bb, kk]] = -1
        Xf2, vf2, ef2 = _triangulate_assigned(geo, cfg, X[bb], assign[bb, kk][:, None])
        Xf[bb, kk] = Xf2[:, 0]
        vf[bb, kk] = vf2[:, 0]
        ef[bb, kk] = ef2[:, 0]
    views = assign >= 0
    ok_f = vf & (np.count_nonzero(views, axis=-1) >= 2) & np.all(~views | (ef < gate), axis=-1)
    # Two candidates that converged onto one marker: keep the better supported one.
    if K > 1:
        dx = Xf[:, :, None, :] - Xf[:, None, :, :]
        nvv = np.count_nonzero(views, axis=-1)
        same = (
            ok_f[:, :, None]
            & ok_f[:, None, :]
            & ((dx * dx).sum(axis=-1) < _r2_dup(cfg))
            & ~np.eye(K, dtype=bool)
        )
        # k loses to k2 when k2 has more views, or as many and comes first.
        loses = same & (
            (nvv[:, None, :] > nvv[:, :, None])
            | ((nvv[:, None, :] == nvv[:, :, None]) & np.tri(K, k=-1, dtype=bool).T[None])
        )
        ok_f &= ~loses.any(axis=2)
    assign[~ok_f] = -1
    sq = np.where(assign >= 0, ef * ef, 0.0).sum(axis=-1)
    rms = np.where(ok_f, np.sqrt(sq / np.maximum(np.count_nonzero(assign >= 0, axis=-1), 1)), 0.0)
    out_ok = np.zeros((B, K_all), dtype=bool)
    out_X = np.zeros((B, K_all, 3))
    out_assign = np.full((B, K_all, C), -1, dtype=np.int64)
    out_rms = np.zeros((B, K_all))
    out_ok[:, :K] = ok_f
    out_X[:, :K] = np.where(ok_f[..., None], Xf, 0.0)
    out_assign[:, :K] = assign
    out_rms[:, :K] = rms
    return out_ok, out_X, out_assign, out_rms, partner


def _image_term(cfg: MatcherConfig, geo: RigGeometry, U: Array, V: BoolArray) -> Array:
    """(B, P, S, S) weighted image term of eq. 9 of every blob pair of B frames."""
    B, _, S, _ = U.shape
    pa, pb = geo.pair_a, geo.pair_b
    if not (cfg.image_weight > 0 and cfg.image_term != 'none'):
        return np.zeros((B, int(pa.size), S, S))
    Ua = U[:, pa]
    Ub = U[:, pb]
    if cfg.image_term == 'centered':
        cnt = np.maximum(V.sum(axis=2), 1)[..., None]
        cen = (U * V[..., None]).sum(axis=2) / cnt  # (B, C, 2)
        Ua = Ua - cen[:, pa, None, :]
        Ub = Ub - cen[:, pb, None, :]
    diff = Ua[..., :, None, :] - Ub[..., None, :, :]
    # C order (hypot of strided views need not be), the one layout the kernels take
    return np.ascontiguousarray(cfg.image_weight * np.hypot(diff[..., 0], diff[..., 1]))


def _dense_match_compiled(
    geo: RigGeometry, cfg: MatcherConfig, X: Array, U: Array, V: BoolArray
) -> tuple[BoolArray, Array, IntArray, Array, BoolArray]:
    """:func:`_dense_match` of C >= 3 cameras by the compiled kernels, frame by frame.

    Same arguments and results; only a camera where two candidates want one blob is
    solved here, by the Hungarian algorithm on that frame's candidates.
    """
    from mocap_calib.core.matching.kernels import dense_candidates, dense_finish

    B, C, S, _ = X.shape
    K = cfg.max_candidates
    gate = float(cfg.reprojection_gate_px)
    X = np.ascontiguousarray(X, dtype=np.float64)
    U = np.ascontiguousarray(U, dtype=np.float64)
    V = np.ascontiguousarray(V, dtype=np.bool_)
    cand_ok = np.empty((B, K), dtype=bool)
    cand_slot = np.empty((B, K, C), dtype=np.int64)
    n_rounds = np.empty(B, dtype=np.int64)
    partner = np.empty((B, C, S), dtype=bool)
    Xr = np.empty((B, K, 3))
    vr = np.empty((B, K), dtype=bool)
    er = np.empty((B, K, C))
    e2 = np.empty((B, K, C, S))
    assign = np.empty((B, K, C), dtype=np.int64)
    conflict = np.empty((B, C), dtype=bool)
    r2 = float(cfg.duplicate_radius_mm) ** 2
    min_depth = float(cfg.min_depth_mm)
    dense_candidates(
        geo.F, geo.R_cw, geo.t_cw_mm, geo.focal_px, geo.pair_a, geo.pair_b, X, U, V,
        _image_term(cfg, geo, U, V), float(cfg.epipolar_gate_px), gate, min_depth, r2,
        float(_KEY_SCALE), float(_RIDGE), cand_ok, cand_slot, n_rounds, partner, Xr, vr,
        er, e2, assign, conflict,
    )  # fmt: skip
    if conflict.any():
        wide = 2.0 * gate
        for b, c in zip(*np.nonzero(conflict), strict=True):
            k_b = int(n_rounds[b])
            e2w = e2[b, :k_b, c, :]
            rr, cc = assign_gated(np.where(e2w < wide, e2w, np.inf), wide)
            assign[b, :, c] = -1
            assign[b, rr, c] = cc
    out_ok = np.empty((B, K), dtype=bool)
    out_X = np.empty((B, K, 3))
    out_rms = np.empty((B, K))
    dense_finish(
        geo.R_cw, geo.t_cw_mm, geo.focal_px, X, gate, min_depth, _r2_dup(cfg), cand_slot,
        n_rounds, Xr, vr, er, e2, assign, out_ok, out_X, out_rms,
    )  # fmt: skip
    return out_ok, out_X, assign, out_rms, partner


def _r2_dup(cfg: MatcherConfig) -> float:
    """Squared duplicate radius, mm^2."""
    return float(cfg.duplicate_radius_mm) ** 2


def _triangulate_assigned(
    geo: RigGeometry, cfg: MatcherConfig, X: Array, assign: IntArray
) -> tuple[Array, BoolArray, Array]:
    """Triangulate (B, K) candidates from blobs ``assign`` (B, K, C) of ``X`` (B, C, S, 2).

    Returns points (B, K, 3) (0 where invalid), valid (B, K) and per-view reprojection
    errors (B, K, C), ideal px (inf where no view).
    """
    B, K, C = assign.shape
    ar = np.arange(B)
    have = assign >= 0
    xy = X[ar[:, None, None], np.arange(C)[None, None, :], np.maximum(assign, 0)]
    P, valid = geo.triangulate(xy.reshape(-1, C, 2), have.reshape(-1, C), iterations=1)
    valid = valid.reshape(B, K)
    P = np.where(valid[..., None], P.reshape(B, K, 3), 0.0)
    proj, front = _project_normalized(geo, P, cfg.min_depth_mm)
    d = proj - xy
    err = np.sqrt(np.einsum('bkcd,bkcd->bkc', d, d)) * geo.focal_px
    err = np.where(have & front & valid[..., None], err, np.inf)
    return P, valid & np.all(front | ~have, axis=-1), err


def _batches(
    geo: RigGeometry, rows: _Rows, okr: IntArray
) -> Iterator[tuple[IntArray, IntArray, IntArray, int]]:
    """Batches of :func:`_cross_view`: frames with blobs of >= 2 cameras, bucketed by S.

    Yields ``(fc, idx, b_of, S)``: the batch's frame positions (B,), its ``ok`` sorted
    rows, the batch position of each, and the most blobs of a camera in these frames.
    """
    F = int(rows.frames.size)
    C = geo.n_cameras
    if F == 1:  # a pushed frame: its rows are all the rows
        counts1 = np.bincount(rows.cam[okr], minlength=C)
        if np.count_nonzero(counts1) >= 2:
            yield (
                np.zeros(1, dtype=np.int64),
                okr,
                np.zeros(okr.size, dtype=np.int64),
                int(counts1.max()),
            )
        return
    counts = np.bincount(rows.fpos[okr] * C + rows.cam[okr], minlength=F * C).reshape(F, C)
    s_f = counts.max(axis=1)
    two = np.count_nonzero(counts, axis=1) >= 2
    P = int(geo.pair_a.size)
    lens_all = np.diff(rows.start)
    for s in unique(s_f[two]).tolist():
        fr = np.flatnonzero(two & (s_f == s))
        chunk = max(1, _BATCH_ELEMENTS // (P * s * s * C * s))
        for i0 in range(0, fr.size, chunk):
            fc = fr[i0 : i0 + chunk]
            lens = lens_all[fc]
            total = int(lens.sum())
            offs = np.repeat(rows.start[fc] - (np.cumsum(lens) - lens), lens)
            idx = offs + np.arange(total)
            b_of = np.repeat(np.arange(fc.size), lens)
            keep = rows.ok[idx]
            yield fc, idx[keep], b_of[keep], int(s)


def _cross_view(geo: RigGeometry, cfg: MatcherConfig, rows: _Rows) -> _Cands:
    """Run :func:`_dense_match` over all frames, bucketed by blobs per camera."""
    F = int(rows.frames.size)
    N = int(rows.fpos.size)
    C = geo.n_cameras
    K = cfg.max_candidates
    ok = np.zeros((F, K), dtype=bool)
    Xc = np.zeros((F, K, 3))
    crows = np.full((F, K, C), -1, dtype=np.int64)
    rms = np.zeros((F, K))
    partner = np.zeros(N, dtype=bool)
    okr = np.flatnonzero(rows.ok)
    if okr.size == 0:
        return _Cands(ok, Xc, crows, rms, partner)
    for fc, idx, b_of, s in _batches(geo, rows, okr):
        B = fc.size
        Xd = np.zeros((B, C, s, 2))
        Ud = np.zeros((B, C, s, 2))
        Vd = np.zeros((B, C, s), dtype=bool)
        Rd = np.full((B, C, s), -1, dtype=np.int64)
        cc = rows.cam[idx]
        ss = rows.rank[idx]
        Xd[b_of, cc, ss] = rows.xy_n[idx]
        Ud[b_of, cc, ss] = rows.uvi[idx]
        Vd[b_of, cc, ss] = True
        Rd[b_of, cc, ss] = idx
        dense = _dense_match_compiled if COMPILED and C >= 3 else _dense_match
        k_ok, k_X, k_slot, k_rms, k_partner = dense(geo, cfg, Xd, Ud, Vd)
        ok[fc] = k_ok
        Xc[fc] = k_X
        rms[fc] = k_rms
        bq = np.arange(B)[:, None, None]
        cq = np.arange(C)[None, None, :]
        crows[fc] = np.where(k_slot >= 0, Rd[bq, cq, np.maximum(k_slot, 0)], -1)
        partner[Rd[k_partner]] = True
    return _Cands(ok, Xc, crows, rms, partner)
