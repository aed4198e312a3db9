"""Label the static object's markers among one camera's blobs, however the camera is mounted.

The paper (section 2.2) sorts blobs by image row and column, which breaks for a camera
rolled 90 degrees, upside down or seeing the frame mirrored, and for any reflection.
Here every labelling the object's geometry allows is hypothesised and verified:

1. for each axis with >= 3 markers, candidate blob tuples must be collinear in the image
   and ordered along the line (projection preserves betweenness in front of a camera);
2. the remaining axes take every ordered tuple of the unused blobs;
3. every complete hypothesis is verified by a normalized DLT (eq. 1-2) on its M points,
   batched over hypotheses; a hypothesis is kept only when the resulting camera is
   physical (points in front, aspect ratio and skew plausible);
4. the lowest RMS residual wins, provided it is below a gate and clearly better than the
   best labelling that differs from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations, islice, permutations

import numpy as np
import numpy.typing as npt

from mocap_calib.core.checks import Span, check_field_types, check_ranges
from mocap_calib.core.errors import LabelingError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.geometry.dlt import hartley_normalization_3d
from mocap_calib.core.observations import IntArray
from mocap_calib.core.static_object import StaticObject

__all__ = ['LabelingConfig', 'Labeling', 'label_static_blobs', 'batched_dlt_rms']


@dataclass(frozen=True, slots=True)
class LabelingConfig:
    """Gates of the labelling search.

    Attributes:
        max_rms_px: the winning hypothesis' DLT residual must be below this (px).
        min_margin: the best differing hypothesis must have an RMS at least this many
            times larger than the winner's (a clear margin, or the labelling is ambiguous).
        collinear_tol: max distance of an inner axis blob from the line through the axis
            ends, as a fraction of the axis' image length (lens distortion bends lines).
        collinear_min_px: floor of that tolerance, px.
        max_aspect_error: |fx / fy - 1| allowed for a physical camera.
        max_skew_ratio: |s| / fx allowed.
        max_hypotheses: refuse to search beyond this many hypotheses (too many blobs).
    """

    max_rms_px: float = 3.0
    min_margin: float = 2.0
    collinear_tol: float = 0.03
    collinear_min_px: float = 2.0
    max_aspect_error: float = 0.2
    max_skew_ratio: float = 0.1
    max_hypotheses: int = 200_000

    def __post_init__(self) -> None:
        check_field_types(self, 'labelling parameter')
        check_ranges(
            self,
            {
                'max_rms_px': Span(low=0, low_open=True, finite=False),
                'min_margin': Span(low=1, finite=False),
                'collinear_tol': Span(0, 0.5, low_open=True, high_open=True),
                'max_hypotheses': Span(low=1, integer=True),
            },
            'labelling {name} must be {span}, got {value}',
        )


@dataclass(frozen=True, slots=True)
class Labeling:
    """The result for one camera.

    Attributes:
        blob_of_marker: (M,) index into the camera's blobs of each object marker.
        rms_px: DLT residual RMS of the winning hypothesis, px.
        runner_up_rms_px: the best hypothesis that labels differently (inf if none).
        hypotheses: how many hypotheses were verified.
    """

    blob_of_marker: IntArray
    rms_px: float
    runner_up_rms_px: float
    hypotheses: int


def batched_dlt_rms(uv_px: Array, points_w_mm: Array) -> tuple[Array, Array]:
    """Normalized DLT (eq. 1-2) for H hypotheses at once, and its RMS residual.

    Args:
        uv_px: (H, M, 2) image points of each hypothesis (same order as the world points).
        points_w_mm: (M, 3) world points.

    Returns:
        P (H, 3, 4) with positive depth for the points, and rms_px (H,).
    """
    h, m, _ = uv_px.shape
    c = uv_px.mean(axis=1, keepdims=True)
    d = np.linalg.norm(uv_px - c, axis=2).mean(axis=1)
    s = np.sqrt(2.0) / np.maximum(d, 1e-12)
    uvn = (uv_px - c) * s[:, None, None]
    Tw = hartley_normalization_3d(points_w_mm)
    Xn = np.column_stack([points_w_mm, np.ones(m)]) @ Tw.T  # (M, 4)
    A = np.zeros((h, 2 * m, 12))
    A[:, 0::2, 0:4] = -Xn[None]
    A[:, 0::2, 8:12] = uvn[:, :, 0:1] * Xn[None]
    A[:, 1::2, 4:8] = -Xn[None]
    A[:, 1::2, 8:12] = uvn[:, :, 1:2] * Xn[None]
    _, _, vt = np.linalg.svd(A)
    Pn = vt[:, -1].reshape(h, 3, 4)
    Tinv = np.zeros((h, 3, 3))
    Tinv[:, 0, 0] = 1.0 / s
    Tinv[:, 1, 1] = 1.0 / s
    Tinv[:, 0, 2] = c[:, 0, 0]
    Tinv[:, 1, 2] = c[:, 0, 1]
    Tinv[:, 2, 2] = 1.0
    P = Tinv @ Pn @ Tw[None]
    Xh = np.column_stack([points_w_mm, np.ones(m)])
    proj = np.einsum('hij,mj->hmi', P, Xh)
    depth_sign = np.sign(np.sum(proj[:, :, 2], axis=1))
    P = P * depth_sign[:, None, None]
    proj = proj * depth_sign[:, None, None]
    with np.errstate(divide='ignore', invalid='ignore'):
        uv = proj[:, :, :2] / proj[:, :, 2:3]
        rms = np.sqrt(np.mean(np.sum((uv - uv_px) ** 2, axis=2), axis=1))
    in_front = np.all(proj[:, :, 2] > 0, axis=1)
    rms = np.where(in_front & np.isfinite(rms), rms, np.inf)
    return P, rms


def _collinear_ordered(uv: Array, size: int, config: LabelingConfig) -> list[tuple[int, ...]]:
    """Ordered blob tuples of ``size`` that are collinear, ends first, in both directions.

    The subsets' ends and distances across their line are computed
    :data:`_SUBSET_BATCH` subsets at a time, by the same elementwise operations as one
    subset at a time (:func:`_maybe_collinear`); only the subsets that may be within the
    tolerance are taken one by one.
    """
    out: list[tuple[int, ...]] = []
    n = uv.shape[0]
    every = combinations(range(n), size)
    while subsets := list(islice(every, _SUBSET_BATCH)):
        out.extend(_collinear_of(uv, subsets, config))
    return out


#: Blob subsets per batch of the collinear test: bounds its arrays (~100 bytes a subset
#: per blob of it) whatever the blob count (60 blobs, 4-marker axes: 487,635 subsets).
_SUBSET_BATCH = 20_000


def _collinear_of(
    uv: Array, subsets: list[tuple[int, ...]], config: LabelingConfig
) -> list[tuple[int, ...]]:
    """:func:`_collinear_ordered` on the index tuples ``subsets`` of one size."""
    out: list[tuple[int, ...]] = []
    for s in np.flatnonzero(_maybe_collinear(uv, subsets, config)).tolist():
        subset = subsets[s]
        pts = uv[list(subset)]
        # The ends are the farthest pair; the others must lie between them on the line.
        dists = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        i, j = np.unravel_index(int(np.argmax(dists)), dists.shape)
        a, b = pts[i], pts[j]
        length = float(dists[i, j])
        if length < 1e-9:
            continue
        direction = (b - a) / length
        rel = pts - a
        along = rel @ direction
        across = np.abs(rel[:, 0] * direction[1] - rel[:, 1] * direction[0])
        tol = max(config.collinear_min_px, config.collinear_tol * length)
        if np.any(across > tol):
            continue
        order = np.argsort(along)
        if np.any(np.diff(along[order]) < 1e-6):
            continue
        ordered = tuple(subset[k] for k in order)
        out.append(ordered)
        out.append(ordered[::-1])
    return out


def _maybe_collinear(
    uv: Array, subsets: list[tuple[int, ...]], config: LabelingConfig
) -> npt.NDArray[np.bool_]:
    """(S,) False for the blob subsets that :func:`_collinear_ordered`'s test rejects for
    certain (ends closer than 1e-9 px, or a blob off their line by more than the
    tolerance), True for the rest (NaN pixels included: they are taken one by one).

    Args:
        uv: (N, 2) blob pixels.
        subsets: S index tuples of one size k.
    """
    if not subsets:
        return np.zeros(0, dtype=bool)
    pts = uv[np.array(subsets, dtype=np.int64)]  # (S, k, 2)
    s_count, k = pts.shape[:2]
    # the ends: the farthest pair (the first maximum of the k x k distances, row major)
    dists = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=3)  # (S, k, k)
    i, j = np.divmod(np.argmax(dists.reshape(s_count, k * k), axis=1), k)
    s = np.arange(s_count)
    a, b = pts[s, i], pts[s, j]  # (S, 2)
    length = dists[s, i, j]
    with np.errstate(divide='ignore', invalid='ignore'):
        direction = (b - a) / length[:, None]
    rel = pts - a[:, None]
    across = np.abs(rel[:, :, 0] * direction[:, None, 1] - rel[:, :, 1] * direction[:, None, 0])
    tol = np.maximum(config.collinear_min_px, config.collinear_tol * length)
    off = np.any(across > tol[:, None], axis=1)
    return np.asarray(~((length < 1e-9) | off), dtype=bool)


def _hypotheses(uv: Array, obj: StaticObject, config: LabelingConfig) -> IntArray:
    """(H, M) blob index per marker for every labelling the axis geometry allows."""
    n = uv.shape[0]
    m = obj.n_markers
    long_axes = [ax for ax in obj.axes if len(ax) >= 3]
    short_markers = [i for ax in obj.axes if len(ax) < 3 for i in ax]
    candidates = [_collinear_ordered(uv, len(ax), config) for ax in long_axes]
    partial: list[tuple[list[int], set[int]]] = [([-1] * m, set())]
    for ax, cands in zip(long_axes, candidates, strict=True):
        grown = []
        for assign, used in partial:
            for tup in cands:
                if used.intersection(tup):
                    continue
                a = list(assign)
                for marker, blob in zip(ax, tup, strict=True):
                    a[marker] = blob
                grown.append((a, used | set(tup)))
        partial = grown
    blocks = []
    total = 0
    for assign, used in partial:
        free = np.array([i for i in range(n) if i not in used], dtype=np.int64)
        if free.size < len(short_markers):
            continue
        perms = np.array(list(permutations(range(free.size), len(short_markers))), dtype=np.int64)
        total += perms.shape[0]
        if total > config.max_hypotheses:
            raise LabelingError(
                f'more than {config.max_hypotheses} labelling hypotheses for {n} blobs; '
                'mask reflections or tighten the blob filters'
            )
        block = np.tile(np.array(assign, dtype=np.int64), (max(perms.shape[0], 1), 1))
        if short_markers:
            block[:, short_markers] = free[perms]
        if long_axes:
            block = block[_origin_side_ok(uv, block, long_axes[0], obj)]
        blocks.append(block)
    if not blocks:
        return np.zeros((0, m), dtype=np.int64)
    return np.concatenate(blocks)


def _origin_side_ok(
    uv: Array, block: IntArray, long_axis: tuple[int, ...], obj: StaticObject
) -> npt.NDArray[np.bool_]:
    """Prune hypotheses whose short axes point away from the frame's origin.

    Axes run from the origin outwards, and projection keeps the order of collinear points
    in front of the camera, so the image line of every short axis must cross the long
    axis' line on the origin side of both axes' inner markers. Nearly parallel image
    lines (an axis seen end-on) decide nothing and pass.
    """
    keep = np.ones(block.shape[0], dtype=bool)
    a0 = uv[block[:, long_axis[0]]]  # (H, 2) long axis inner
    a1 = uv[block[:, long_axis[-1]]]  # (H, 2) long axis outer
    da = a1 - a0
    for ax in obj.axes:
        if len(ax) >= 3:
            continue
        b0 = uv[block[:, ax[0]]]
        b1 = uv[block[:, ax[-1]]]
        db = b1 - b0
        cross = da[:, 0] * db[:, 1] - da[:, 1] * db[:, 0]
        norm = np.linalg.norm(da, axis=1) * np.linalg.norm(db, axis=1)
        decisive = np.abs(cross) > 0.25 * norm
        w = b0 - a0
        with np.errstate(divide='ignore', invalid='ignore'):
            ta = (w[:, 0] * db[:, 1] - w[:, 1] * db[:, 0]) / cross  # along the long axis
            tb = (w[:, 0] * da[:, 1] - w[:, 1] * da[:, 0]) / cross  # along the short axis
        # Origin side: before the inner marker on both lines (parameter < 0), with slack.
        keep &= ~decisive | ((ta < 0.5) & (tb < 0.5))
    return keep


def _physical(P: Array, config: LabelingConfig) -> npt.NDArray[np.bool_]:
    """(H,) True where P (H, 3, 4) decomposes into a plausible camera (aspect, skew).

    Uses ``K K^T ~ M M^T`` for the left 3x3 block M, solved for the upper-triangular K
    in closed form (a vectorised Cholesky-like split), instead of an RQ per hypothesis.
    """
    M = P[:, :, :3]
    A = M @ np.swapaxes(M, 1, 2)
    A = A / A[:, 2:3, 2:3]
    cx = A[:, 0, 2]
    cy = A[:, 1, 2]
    fy2 = A[:, 1, 1] - cy**2
    fy = np.sqrt(np.maximum(fy2, 1e-300))
    s = (A[:, 0, 1] - cx * cy) / fy
    fx2 = A[:, 0, 0] - cx**2 - s**2
    fx = np.sqrt(np.maximum(fx2, 1e-300))
    ok = (fy2 > 0) & (fx2 > 0)
    ok &= np.abs(fx / fy - 1.0) <= config.max_aspect_error
    ok &= np.abs(s) <= config.max_skew_ratio * fx
    return np.asarray(ok)


def label_static_blobs(
    uv_px: Array,
    obj: StaticObject,
    *,
    camera: str,
    config: LabelingConfig | None = None,
) -> Labeling:
    """Identify the static object's M markers among one camera's blobs.

    Args:
        uv_px: (N, 2) blob centroids of one camera, N >= M (extra blobs are reflections).
        obj: the static object; it must have axes.
        camera: camera name, for messages.
        config: search gates.

    Returns:
        The winning labelling.

    Raises:
        LabelingError: too few blobs (a marker missing), no hypothesis fits, or the
            labelling is ambiguous; the message names the camera.
    """
    cfg = config or LabelingConfig()
    if not obj.axes:
        raise LabelingError(
            f'camera {camera!r}: static object {obj.name!r} has no axes, so its markers '
            'cannot be labelled automatically; give a label column in the observations'
        )
    n = uv_px.shape[0]
    m = obj.n_markers
    if n < m:
        raise LabelingError(
            f'camera {camera!r}: saw {n} blobs of the static frame, need {m} '
            f'({m - n} marker(s) missing or merged)'
        )
    try:
        hyps = _hypotheses(uv_px, obj, cfg)
    except LabelingError as err:
        raise LabelingError(f'camera {camera!r}: {err}') from err
    if hyps.shape[0] == 0:
        raise LabelingError(
            f'camera {camera!r}: no {len(obj.axes[0])}-blob collinear set among {n} blobs fits '
            f'the axes of {obj.name!r}'
        )
    P, rms = batched_dlt_rms(uv_px[hyps], obj.markers_w_mm)
    rms = np.where(_physical(P, cfg), rms, np.inf)
    best = int(np.argmin(rms))
    if not rms[best] <= cfg.max_rms_px:
        finite = rms[np.isfinite(rms)]
        seen = f'{float(finite.min()):.2f} px' if finite.size else 'no physical camera'
        raise LabelingError(
            f'camera {camera!r}: no labelling of {n} blobs fits {obj.name!r} '
            f'(best DLT residual {seen}, gate {cfg.max_rms_px} px)'
        )
    differs = np.any(hyps != hyps[best], axis=1)
    runner = float(np.min(rms[differs])) if np.any(differs) else float('inf')
    if runner < cfg.min_margin * max(float(rms[best]), 0.05):
        raise LabelingError(
            f'camera {camera!r}: ambiguous labelling of {obj.name!r}: best residual '
            f'{rms[best]:.3f} px, a different labelling {runner:.3f} px '
            f'(need a {cfg.min_margin:g}x margin)'
        )
    return Labeling(
        blob_of_marker=hyps[best].copy(),
        rms_px=float(rms[best]),
        runner_up_rms_px=runner,
        hypotheses=int(hyps.shape[0]),
    )
