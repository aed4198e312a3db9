"""Wand-only start, stages 1-3: two-blob views, the pairwise epipolar geometry with
unknown end order, and the labels it gives (:mod:`mocap_calib.core.wand.start`, whose
module docstring describes the stages)."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.observations import IntArray, Observations
from mocap_calib.core.samples import BoolArray, WandSamples

if TYPE_CHECKING:  # the start's config (the start imports this module)
    from mocap_calib.core.wand.start import WandInitConfig

__all__ = ['PairGeometry', 'two_blob_views', 'pair_geometry', 'label_wand_frames']

_log = logging.getLogger(__name__)

_ORDERINGS = np.array([[(m >> k) & 1 for k in range(4)] for m in range(16)], dtype=np.int64)
"""(16, 4): swap flags of the 4 sampled frames, every combination."""
_RANSAC_CONFIDENCE = 0.9999
_SCORE_FRAMES = 200  # frames a RANSAC hypothesis is scored on


@dataclass(frozen=True, slots=True)
class PairGeometry:
    """The epipolar geometry of one camera pair, fitted without intrinsics.

    Attributes:
        cams: (i, j) camera indices, i < j.
        F: (3, 3) fundamental matrix in pixels, ``x_j^T F x_i = 0``.
        frames: (n,) row indices (into the two-blob frame table) of the shared frames.
        swap: (n,) int: 0 = the ends are in the same order in both views, 1 = swapped,
            -1 = undecided (outlier, or both orders fit).
        gate_px: the Sampson gate used.
    """

    cams: tuple[int, int]
    F: Array
    frames: IntArray
    swap: IntArray
    gate_px: float

    @property
    def decided(self) -> int:
        """Frames whose end order this pair decided."""
        return int(np.count_nonzero(self.swap >= 0))


def two_blob_views(obs: Observations) -> tuple[IntArray, Array, BoolArray]:
    """Views with exactly two blobs, as dense arrays.

    Args:
        obs: unlabelled blobs of a wand take.

    Returns:
        frames (F,) frame numbers (sorted) of frames where some camera saw two blobs,
        uv (F, C, 2, 2) the two blobs of camera c (in the order of the rows; 0 where
        absent), has (F, C) True where camera c saw exactly two blobs.
    """
    c_count = len(obs.camera_names)
    if len(obs) == 0:
        return np.zeros(0, np.int64), np.zeros((0, c_count, 2, 2)), np.zeros((0, c_count), bool)
    order = np.lexsort((obs.cam_idx, obs.frame))
    fr = obs.frame[order]
    cam = obs.cam_idx[order]
    uv = obs.uv_px[order]
    key_change = np.ones(fr.size, dtype=bool)
    key_change[1:] = (fr[1:] != fr[:-1]) | (cam[1:] != cam[:-1])
    starts = np.flatnonzero(key_change)
    counts = np.diff(np.append(starts, fr.size))
    two = starts[counts == 2]
    frames, inv = np.unique(fr[two], return_inverse=True)
    out = np.zeros((frames.size, c_count, 2, 2))
    has = np.zeros((frames.size, c_count), dtype=bool)
    out[inv, cam[two], 0] = uv[two]
    out[inv, cam[two], 1] = uv[two + 1]
    has[inv, cam[two]] = True
    return frames.astype(np.int64), out, has


# ---------------------------------------------------------------------------------------
# 2. pairwise epipolar geometry


def _normalizer(points: Array) -> Array:
    """(3, 3) Hartley normalisation: centroid to 0, mean distance sqrt(2)."""
    c = points.mean(axis=0)
    d = float(np.mean(np.linalg.norm(points - c, axis=1)))
    s = math.sqrt(2.0) / max(d, 1e-12)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _eight_point(xi: Array, xj: Array) -> Array:
    """Batched linear fundamental matrices from normalised points (H&Z algorithm 11.1).

    Args:
        xi, xj: (H, N, 2) corresponding normalised points, N >= 8.

    Returns:
        (H, 3, 3) rank-2 matrices with ``x_j^T F x_i = 0``, unit Frobenius norm.
    """
    u1, v1 = xi[..., 0], xi[..., 1]
    u2, v2 = xj[..., 0], xj[..., 1]
    one = np.ones_like(u1)
    A = np.stack([u2 * u1, u2 * v1, u2, v2 * u1, v2 * v1, v2, u1, v1, one], axis=-1)
    # a zero row keeps the null vector among the reduced SVD's rows when N == 8
    A = np.concatenate([A, np.zeros_like(A[:, :1])], axis=1)
    _, _, vt = np.linalg.svd(A, full_matrices=False)
    F = vt[:, -1, :].reshape(-1, 3, 3)
    U, S, Vt = np.linalg.svd(F)
    S[:, 2] = 0.0
    F = U @ (S[:, :, None] * Vt)
    return np.asarray(F / np.linalg.norm(F, axis=(1, 2), keepdims=True))


def _sampson_px(F: Array, xi: Array, xj: Array) -> Array:
    """Sampson distance (first-order geometric error, px) of (..., N) correspondences.

    Args:
        F: (H, 3, 3) fundamental matrices in pixels.
        xi, xj: (N, 2) pixels.

    Returns:
        (H, N) distances.
    """
    hi = np.concatenate([xi, np.ones((xi.shape[0], 1))], axis=1)
    hj = np.concatenate([xj, np.ones((xj.shape[0], 1))], axis=1)
    Fx = np.matmul(hi[None], np.swapaxes(F, 1, 2))  # (H, N, 3): F x_i
    Ftx = np.matmul(hj[None], F)  # (H, N, 3): F^T x_j
    num = np.sum(hj[None] * Fx, axis=2)
    den = Fx[..., 0] ** 2 + Fx[..., 1] ** 2 + Ftx[..., 0] ** 2 + Ftx[..., 1] ** 2
    return np.asarray(np.abs(num) / np.sqrt(np.maximum(den, 1e-300)))


def _order_errors(F: Array, Pi: Array, Pj: Array) -> tuple[Array, Array]:
    """(H, n) error of each frame in the same order and swapped (max over the two ends).

    Pi, Pj: (n, 2, 2) the two blobs per frame in cameras i and j.
    """
    a_i, b_i, a_j, b_j = Pi[:, 0], Pi[:, 1], Pj[:, 0], Pj[:, 1]
    same = np.maximum(_sampson_px(F, a_i, a_j), _sampson_px(F, b_i, b_j))
    swap = np.maximum(_sampson_px(F, a_i, b_j), _sampson_px(F, b_i, a_j))
    return same, swap


def pair_geometry(
    Pi: Array,
    Pj: Array,
    gate_px: float,
    rng: np.random.Generator,
    *,
    cams: tuple[int, int],
    frames: IntArray,
    config: WandInitConfig,
) -> PairGeometry:
    """Fit one pair's fundamental matrix with the wand ends' order unknown (stage 2).

    Args:
        Pi, Pj: (n, 2, 2) the two blobs of each shared frame in cameras i and j, px.
        gate_px: Sampson gate, px.
        rng: draws the RANSAC samples.
        cams: (i, j).
        frames: (n,) the shared frames' row indices (kept in the result).
        config: iterations and margin.

    Returns:
        The pair geometry (``swap`` -1 everywhere when no model fits).
    """
    n = Pi.shape[0]
    if n < 4:
        return PairGeometry(cams, np.zeros((3, 3)), frames, np.full(n, -1, np.int64), gate_px)
    Ti = _normalizer(Pi.reshape(-1, 2))
    Tj = _normalizer(Pj.reshape(-1, 2))
    ni = Pi @ Ti[:2, :2].T + Ti[:2, 2]
    nj = Pj @ Tj[:2, :2].T + Tj[:2, 2]
    best_f = np.zeros((3, 3))
    best_score = -math.inf
    inlier_share = 0.0
    batch = 10
    # hypotheses are scored on at most _SCORE_FRAMES frames, the winner refitted on all
    score_rows = rng.choice(n, min(n, _SCORE_FRAMES), replace=False)
    Pi_s, Pj_s = Pi[score_rows], Pj[score_rows]
    for start in range(0, config.ransac_iterations, batch):
        m = min(batch, config.ransac_iterations - start)
        picks = np.stack([rng.choice(n, 4, replace=False) for _ in range(m)])  # (m, 4)
        si = ni[picks]  # (m, 4, 2, 2)
        sj = nj[picks]
        # every ordering: swap the ends of camera j in the flagged frames
        sw = _ORDERINGS[None, :, :]  # (1, 16, 4)
        sj0 = np.where(sw[..., None] == 1, sj[:, None, :, 1], sj[:, None, :, 0])
        sj1 = np.where(sw[..., None] == 1, sj[:, None, :, 0], sj[:, None, :, 1])
        xi = np.broadcast_to(si[:, None], (m, 16, 4, 2, 2)).reshape(m * 16, 8, 2)
        xj = np.stack([sj0, sj1], axis=3).reshape(m * 16, 8, 2)
        Fn = _eight_point(xi, xj)
        F = np.einsum('ba,hbc,cd->had', Tj, Fn, Ti)
        same, swap = _order_errors(F, Pi_s, Pj_s)
        err = np.minimum(same, swap)
        score = np.sum(np.maximum(0.0, 1.0 - (err / gate_px) ** 2), axis=1)  # MSAC-like
        k = int(np.argmax(score))
        if score[k] > best_score:
            best_score = float(score[k])
            best_f = F[k]
            inlier_share = float(np.mean(err[k] < gate_px))
        # adaptive stop (H&Z 4.7.1): a sample of 4 inlier frames holds the right ordering
        # among its 16, so after N samples one of them was all inliers with probability
        # 1 - (1 - w^4)^N
        w4 = inlier_share**4
        if w4 > 0.0 and (
            w4 >= 1.0 or start + m >= math.log(1.0 - _RANSAC_CONFIDENCE) / math.log(1.0 - w4)
        ):
            break
    F = best_f[None]
    for _ in range(3):  # refit on the inliers in their orders
        same, swap = _order_errors(F, Pi, Pj)
        inl = np.minimum(same, swap)[0] < gate_px
        if np.count_nonzero(inl) < 4:
            break
        flip = swap[0] < same[0]
        a_j = np.where(flip[:, None], Pj[:, 1], Pj[:, 0])
        b_j = np.where(flip[:, None], Pj[:, 0], Pj[:, 1])
        xi = np.concatenate([ni[inl, 0], ni[inl, 1]])[None]
        Pjo = np.stack([a_j, b_j], axis=1)
        njo = Pjo @ Tj[:2, :2].T + Tj[:2, 2]
        xj = np.concatenate([njo[inl, 0], njo[inl, 1]])[None]
        F = np.einsum('ba,hbc,cd->had', Tj, _eight_point(xi, xj), Ti)
    same, swap = _order_errors(F, Pi, Pj)
    same, swap = same[0], swap[0]
    lo = np.minimum(same, swap)
    hi = np.maximum(same, swap)
    decided = (lo < gate_px) & (hi > config.swap_margin * gate_px)
    out = np.where(decided, (swap < same).astype(np.int64), -1)
    return PairGeometry(cams, F[0], frames, out, gate_px)


# ---------------------------------------------------------------------------------------
# 3. labels


def label_wand_frames(
    frames: IntArray,
    uv: Array,
    has: BoolArray,
    pairs: Sequence[PairGeometry],
    camera_names: Sequence[str],
) -> WandSamples:
    """Propagate the pairs' end-order decisions into labelled wand samples (stage 3).

    Per frame, each camera's parity relative to the frame's first decided camera is
    found over the decided pair edges (breadth first); a frame with an edge that
    contradicts the parities is dropped, so is a camera no decided edge reaches.

    Returns:
        Wand samples of the frames where >= 2 cameras are labelled; marker 0 is blob 0 of
        the frame's first labelled camera.
    """
    n_f, c_count = has.shape
    edges: list[list[tuple[int, int, int]]] = [[] for _ in range(n_f)]
    for p in pairs:
        i, j = p.cams
        for row, s in zip(p.frames.tolist(), p.swap.tolist(), strict=True):
            if s >= 0:
                edges[row].append((i, j, s))
    keep_rows: list[int] = []
    out_uv: list[Array] = []
    out_mask: list[BoolArray] = []
    for row in range(n_f):
        e = edges[row]
        if not e:
            continue
        adj: dict[int, list[tuple[int, int]]] = {}
        for i, j, s in e:
            adj.setdefault(i, []).append((j, s))
            adj.setdefault(j, []).append((i, s))
        # the largest connected set of cameras in this frame
        parity: dict[int, int] = {}
        best: dict[int, int] = {}
        seen: set[int] = set()
        for root in sorted(adj):
            if root in seen:
                continue
            comp = {root: 0}
            queue = [root]
            while queue:
                a = queue.pop()
                for b, s in adj[a]:
                    if b not in comp:
                        comp[b] = comp[a] ^ s
                        queue.append(b)
            seen.update(comp)
            if len(comp) > len(best):
                best = comp
        parity = best
        if any(i in parity and j in parity and (parity[i] ^ parity[j]) != s for i, j, s in e):
            continue
        if len(parity) < 2:
            continue
        u = np.zeros((2, c_count, 2))
        mk = np.zeros((2, c_count), dtype=bool)
        for c, par in parity.items():
            u[0, c] = uv[row, c, par]
            u[1, c] = uv[row, c, 1 - par]
            mk[:, c] = True
        keep_rows.append(row)
        out_uv.append(u)
        out_mask.append(mk)
    if not keep_rows:
        return WandSamples(
            tuple(camera_names),
            np.zeros(0, np.int64),
            np.zeros((0, 2, c_count, 2)),
            np.zeros((0, 2, c_count), dtype=bool),
        )
    return WandSamples(
        tuple(camera_names), frames[np.array(keep_rows)], np.stack(out_uv), np.stack(out_mask)
    )


# ---------------------------------------------------------------------------------------
# 4. a rig for a focal length, and its score
