"""What the quality gates read: the inlier frames, the outlier frames and the reachable image.

A gate that reads every frame is decided by the worst one: one mismatched row left by the
first matching (a 44 px residual) fails a per-camera RMS gate and the 10 mm max gate of
a calibration whose validation error is at its noise floor. So the wand statistics the
gates read are those of the *inlier* frames, frames the robust rule leaves out are
counted, and their share is a gate of its own (:func:`outlier_frames`).

A frame is an outlier when, under the refined rig:

- its wand length is off by more than ``factor`` times the median |length error|, or one
  of its observations reprojects worse than ``factor`` times the median reprojection
  error (the maximum-likelihood step's rule, ``RefineConfig.outlier_factor``), or
- the consistency check of the last matching dropped one of its views or rejected it, or
- a camera that should have seen the wand there (both markers project into its image)
  saw two or more blobs and gave the wand none of them (an unexplained view: blobs of
  another camera, a mislabelled stream).

The SD of the wand-length error is judged against the SD the centroid noise predicts
(:func:`predicted_length_sd`): a 4-camera rig on one stand measures the wand with a
larger SD than a ring at the same noise, and neither is a bad calibration for it.

Coverage is judged against the image region the collected volume projects to
(:func:`reachable_coverage`): a ring camera looking at a central volume sees it in a
small part of its image; what matters is whether the camera saw the wand wherever it
went in that part.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.triangulate import (
    reprojection_px,
    triangulate,
    triangulate_normalized,
    undistort_views,
)
from mocap_calib.core.metrics import coverage_grid
from mocap_calib.core.observations import IntArray
from mocap_calib.core.samples import BoolArray, WandSamples

__all__ = [
    'OutlierFrame',
    'FrameErrors',
    'frame_errors',
    'outlier_frames',
    'noise_sigma_px',
    'predicted_length_sd',
    'reachable_coverage',
]


@dataclass(frozen=True, slots=True)
class OutlierFrame:
    """One outlier frame: its number, why, its |length error| (mm, NaN if none), worst
    reprojection (px, NaN if none) and its |length error| over the outlier limit."""

    frame: int
    reason: str
    length_error_mm: float
    reprojection_px: float
    length_ratio: float = float('nan')

    def as_dict(self) -> dict[str, object]:
        """JSON form (``errors.json``)."""
        return {
            'frame': self.frame,
            'reason': self.reason,
            'length_error_mm': self.length_error_mm,
            'reprojection_px': self.reprojection_px,
        }


@dataclass(frozen=True, slots=True)
class FrameErrors:
    """Per-frame errors of wand samples under a rig.

    Attributes:
        length_mm: (F,) signed length error, NaN where a marker does not triangulate.
        reprojection_px: (F, 2, C) reprojection error, NaN where not observed.
        points_w_mm: (F, 2, 3) triangulated markers (NaN where not).
    """

    length_mm: Array
    reprojection_px: Array
    points_w_mm: Array


def frame_errors(rig: Rig, wand: WandSamples, wand_length_mm: float) -> FrameErrors:
    """Length and reprojection errors of every frame of ``wand`` under ``rig``."""
    f, _, c = wand.mask.shape
    uv = wand.uv_px.reshape(f * 2, c, 2)
    mask = wand.mask.reshape(f * 2, c)
    X, ok = triangulate(rig.cameras, uv, mask)
    rep = reprojection_px(rig.cameras, X, uv, mask & ok[:, None]).reshape(f, 2, c)
    X = np.where(ok[:, None], X, np.nan).reshape(f, 2, 3)
    length = np.linalg.norm(X[:, 1] - X[:, 0], axis=1) - wand_length_mm
    return FrameErrors(length, rep, X)


def outlier_frames(
    errors: FrameErrors,
    frame: IntArray,
    *,
    factor: float,
    length_sd_mm: Array | None = None,
    flagged: dict[int, str] | None = None,
    unit: str = 'mm',
) -> tuple[BoolArray, tuple[OutlierFrame, ...]]:
    """The robust rule of the module docstring on frames with errors ``errors``.

    Args:
        errors: of the F frames.
        frame: (F,) their numbers.
        factor: the outlier factor (> 1).
        length_sd_mm: (F,) the SD the noise predicts for each frame's length
            (:func:`predicted_length_sd`); the length limit is then ``factor`` times it
            per frame instead of ``factor`` times the median |length error|.
        flagged: frame number -> reason, frames the matching stage flagged already (they
            may be absent from ``frame``).
        unit: the capture's length unit (that of ``errors.length_mm``): the reasons' label.

    Returns:
        (F,) inlier mask, and every outlier frame (those of ``flagged`` included), worst
        first.
    """
    le = np.abs(errors.length_mm)
    rep = errors.reprojection_px
    worst_rep = np.where(
        np.isfinite(rep).reshape(rep.shape[0], -1).any(axis=1),
        np.nanmax(np.where(np.isfinite(rep), rep, -np.inf).reshape(rep.shape[0], -1), axis=1),
        np.nan,
    )
    finite_le = le[np.isfinite(le)]
    finite_rep = rep[np.isfinite(rep)]
    lim_len_all = np.full(
        le.shape, factor * float(np.median(finite_le)) if finite_le.size else np.inf
    )
    if length_sd_mm is not None:
        lim_len_all = np.where(np.isfinite(length_sd_mm), factor * length_sd_mm, lim_len_all)
    lim_rep = factor * float(np.median(finite_rep)) if finite_rep.size else np.inf
    bad_len = np.isfinite(le) & (le > lim_len_all)
    bad_rep = np.isfinite(worst_rep) & (worst_rep > lim_rep)
    out: dict[int, OutlierFrame] = {}
    for i in np.flatnonzero(bad_len | bad_rep):
        parts: list[str] = []
        if bad_len[i]:
            parts.append(f'length error {le[i]:.2f} {unit} > {lim_len_all[i]:.2f}')
        if bad_rep[i]:
            parts.append(f'reprojection {worst_rep[i]:.2f} px > {lim_rep:.2f}')
        fr = int(frame[i])
        out[fr] = OutlierFrame(
            fr, '; '.join(parts), float(le[i]), float(worst_rep[i]), float(le[i] / lim_len_all[i])
        )
    index = {int(fr): i for i, fr in enumerate(frame.tolist())}
    for fr, reason in (flagged or {}).items():
        if fr in out:
            continue
        j = index.get(fr)
        out[fr] = OutlierFrame(
            fr,
            reason,
            float(le[j]) if j is not None else float('nan'),
            float(worst_rep[j]) if j is not None else float('nan'),
            float(le[j] / lim_len_all[j]) if j is not None else float('inf'),
        )
    inlier = ~np.isin(frame, np.array(sorted(out), dtype=np.int64))

    def badness(o: OutlierFrame) -> tuple[float, float]:
        a = o.length_ratio if np.isfinite(o.length_ratio) else np.inf
        b = o.reprojection_px / lim_rep if np.isfinite(o.reprojection_px) else np.inf
        return (-max(a, b), float(o.frame))

    return np.asarray(inlier), tuple(sorted(out.values(), key=badness))


def noise_sigma_px(errors: FrameErrors, mask: BoolArray) -> float:
    """Centroid noise per coordinate, px, from the reprojection errors: a point seen in
    n views leaves 2n - 3 degrees of freedom, so ``sigma^2 = sum |r|^2 / sum (2n - 3)``."""
    rep = errors.reprojection_px
    views = mask.sum(axis=2)  # (F, 2)
    ok = np.isfinite(rep)
    ssr = float(np.sum(np.where(ok, rep, 0.0) ** 2))
    tri = np.isfinite(errors.points_w_mm).all(axis=2)
    dof = float(np.sum(np.where(tri & (views >= 2), 2 * views - 3, 0)))
    return float(np.sqrt(ssr / dof)) if dof > 0 else float('nan')


def predicted_length_sd(
    rig: Rig,
    wand: WandSamples,
    sigma_px: float,
    *,
    step_px: float = 0.01,
    points_w_mm: Array | None = None,
) -> Array:
    """(F,) SD of each frame's wand length that centroid noise ``sigma_px`` alone gives.

    First-order propagation through the triangulation (eq. 6): the length's derivative
    by every observed coordinate, by finite differences of ``step_px``. ``points_w_mm``:
    (F, 2, 3) the markers of ``wand`` triangulated under ``rig`` already, mm (None =
    triangulated here).
    """
    f, _, c = wand.mask.shape
    cameras = rig.cameras
    # the views undistorted once: a step moves one camera's coordinate, the others' ideal
    # coordinates are these (they were undistorted again for every camera and marker)
    xy0 = undistort_views(cameras, wand.uv_px.reshape(f * 2, c, 2), wand.mask.reshape(f * 2, c))
    if points_w_mm is None:
        X0, _ = triangulate_normalized(cameras, xy0, wand.mask.reshape(f * 2, c))
        X0 = X0.reshape(f, 2, 3)
    else:
        X0 = points_w_mm
    xy0 = xy0.reshape(f, 2, c, 2)
    base = np.linalg.norm(X0[:, 1] - X0[:, 0], axis=1)
    var = np.zeros(f)
    for k in range(2):
        for cam in range(c):
            seen = np.flatnonzero(wand.mask[:, k, cam])
            if not seen.size:
                continue
            # a step moves one marker of the frames the camera saw it in: only that
            # marker is triangulated again (per point, so the same as the whole frame's
            # triangulation), both coordinates' steps in one call, and only the moved
            # coordinates undistorted
            uv = np.concatenate([wand.uv_px[seen, k, cam]] * 2)  # (2S, 2)
            uv[: seen.size, 0] += step_px
            uv[seen.size :, 1] += step_px
            xy = np.concatenate([xy0[seen, k], xy0[seen, k]])  # (2S, C, 2)
            xy[:, cam] = undistort_views(
                [cameras[cam]], uv[:, None], np.ones((uv.shape[0], 1), dtype=bool)
            )[:, 0]
            X, _ = triangulate_normalized(cameras, xy, np.concatenate([wand.mask[seen, k]] * 2))
            other = X0[seen, 1 - k]
            for a in range(2):
                Xa = X[a * seen.size : (a + 1) * seen.size]
                d = (np.linalg.norm(Xa - other, axis=1) - base[seen]) / step_px
                var[seen] += np.where(np.isfinite(d), d**2, 0.0)
    return np.asarray(sigma_px * np.sqrt(var))


def reachable_coverage(
    rig: Rig, wand: WandSamples, points_w_mm: Array, cells: tuple[int, int]
) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """Per camera, the share of the reachable image cells that hold one of its samples.

    The reachable cells are those the collected volume projects to: the cells of the
    ``cells`` grid that hold the projection of a triangulated wand marker of any frame
    (``points_w_mm`` (F, 2, 3), triangulated by every camera that saw it) in front of the
    camera. A camera that saw the wand wherever it went scores 1; one whose view of part
    of the volume was blocked scores the share it saw.

    Returns:
        The share per camera (1 where no cell is reachable) and the reachable cell
        count per camera.
    """
    pts = points_w_mm.reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    shares = []
    counts = []
    for c, cam in enumerate(rig.cameras):
        front = pts[cam.depth_mm(pts) > 1.0] if pts.size else pts
        uv = cam.project(front) if front.size else np.zeros((0, 2))
        inside = (
            (uv[:, 0] >= -0.5)
            & (uv[:, 0] <= cam.width_px - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] <= cam.height_px - 0.5)
        )
        reach = coverage_grid(uv[inside], cam.width_px, cam.height_px, cells) > 0
        m = wand.mask[:, :, c]
        grid = coverage_grid(wand.uv_px[:, :, c][m], cam.width_px, cam.height_px, cells) > 0
        n = int(reach.sum())
        counts.append(n)
        shares.append(float(np.sum(grid & reach) / n) if n else 1.0)
    return tuple(shares), tuple(counts)
