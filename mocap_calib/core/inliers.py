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

from mocap_calib.core.geometry.camera import Array, Rig, plumb_bob_jacobian
from mocap_calib.core.geometry.triangulate import (
    reprojection_px,
    triangulate,
    triangulate_normalized,
    undistort_views,
)
from mocap_calib.core.metrics import coverage_grid
from mocap_calib.core.observations import IntArray
from mocap_calib.core.order_stats import median
from mocap_calib.core.samples import BoolArray, WandSamples

__all__ = [
    'OutlierFrame',
    'FrameErrors',
    'frame_errors',
    'wand_points',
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
        views_xy: (F, 2, C, 2) the views undistorted by the rig, ideal normalised
            coordinates, 0 where not seen
            (:func:`~mocap_calib.core.geometry.triangulate.undistort_views`, what the
            triangulation started from; the gates' camera-motion test takes them); None
            when not kept.
    """

    length_mm: Array
    reprojection_px: Array
    points_w_mm: Array
    views_xy: Array | None = None


def wand_points(rig: Rig, wand: WandSamples) -> Array:
    """(F, 2, 3) the markers of ``wand`` triangulated under ``rig`` from all their views,
    mm (NaN where not: fewer than two views)."""
    return _views_and_points(rig, wand)[1]


def _views_and_points(rig: Rig, wand: WandSamples) -> tuple[Array, Array]:
    """(F, 2, C, 2) the views of ``wand`` undistorted by ``rig`` (0 where not seen) and
    the (F, 2, 3) markers triangulated from them, mm (NaN where not): ``triangulate``'s
    two steps, the views kept."""
    f, _, c = wand.mask.shape
    mask = wand.mask.reshape(f * 2, c)
    xy = undistort_views(rig.cameras, wand.uv_px.reshape(f * 2, c, 2), mask)
    X, ok = triangulate_normalized(rig.cameras, xy, mask)
    return xy.reshape(f, 2, c, 2), np.where(ok[:, None], X, np.nan).reshape(f, 2, 3)


def frame_errors(rig: Rig, wand: WandSamples, wand_length_mm: float) -> FrameErrors:
    """Length and reprojection errors of every frame of ``wand`` under ``rig`` (and the
    undistorted views they were triangulated from)."""
    f, _, c = wand.mask.shape
    xy, X = _views_and_points(rig, wand)
    # reprojection_px scores the finite points only: those triangulated
    rep = reprojection_px(
        rig.cameras, X.reshape(f * 2, 3), wand.uv_px.reshape(f * 2, c, 2),
        wand.mask.reshape(f * 2, c),
    ).reshape(f, 2, c)  # fmt: skip
    length = np.linalg.norm(X[:, 1] - X[:, 0], axis=1) - wand_length_mm
    return FrameErrors(length, rep, X, xy)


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
    lim_len_all = np.full(le.shape, factor * median(finite_le) if finite_le.size else np.inf)
    if length_sd_mm is not None:
        lim_len_all = np.where(np.isfinite(length_sd_mm), factor * length_sd_mm, lim_len_all)
    lim_rep = factor * median(finite_rep) if finite_rep.size else np.inf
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
    points_w_mm: Array | None = None,
) -> Array:
    """(F,) SD of each frame's wand length that centroid noise ``sigma_px`` alone gives.

    First-order propagation through the triangulation (eq. 6), analytic. A marker ``X``
    minimises ``sum_c |w_c (pi_c(X) - x_c)|^2`` over its views (``w_c`` the mean focal
    length, ``x_c`` the ideal normalised view, what :func:`triangulate` solves), so at
    its solution ``dX/dx_c = H^-1 J_c^T w_c`` with ``J_c`` (2, 3) the weighted
    projection Jacobian and ``H = sum_c J_c^T J_c`` (the terms of the residuals' size
    dropped: they are ~sigma / f of these). The length ``L = |X_1 - X_0|`` then moves by
    ``dL/duv_c = +-w_c (J_c H^-1 u)^T D_c``, ``u`` the unit wand direction and ``D_c`` (2, 2)
    ``d x_c / d uv_c`` (``K^-1`` through the inverse of the distortion's Jacobian), and
    ``var L = sigma^2 sum |dL/duv|^2`` over both markers' views. A frame with a marker
    that does not triangulate has SD 0 (no length to judge).

    Args:
        rig: the C cameras.
        wand: (F, 2, C) samples.
        sigma_px: the centroid noise per coordinate, px.
        points_w_mm: (F, 2, 3) the markers of ``wand`` triangulated under ``rig``
            already, mm (None = triangulated here).
    """
    f, _, c = wand.mask.shape
    cameras = rig.cameras
    mask = wand.mask.reshape(f * 2, c)
    uv = wand.uv_px.reshape(f * 2, c, 2)
    if points_w_mm is None:
        X0, _ = triangulate(cameras, uv, mask)
        X0 = X0.reshape(f, 2, 3)
    else:
        X0 = points_w_mm
    d = X0[:, 1] - X0[:, 0]
    length = np.linalg.norm(d, axis=1)
    ok = np.isfinite(length) & (length > 0.0)
    var = np.zeros(f)
    if not np.any(ok):
        return var
    rows = np.flatnonzero(ok)
    n = rows.size
    u = d[rows] / length[rows, None]  # (n, 3)
    X = X0[rows].reshape(n * 2, 3)
    seen = wand.mask[rows].reshape(n * 2, c)
    R = np.stack([cam.R_cw for cam in cameras])  # (C, 3, 3)
    t = np.stack([cam.t_cw_mm for cam in cameras])  # (C, 3)
    w = np.array([0.5 * (cam.K[0, 0] + cam.K[1, 1]) for cam in cameras])  # (C,)
    pc = np.einsum('cij,nj->nci', R, X) + t[None]  # (2n, C, 3)
    z = pc[:, :, 2]
    z = np.where(np.abs(z) < 1e-9, 1e-9, z)
    xy = pc[:, :, :2] / z[:, :, None]  # (2n, C, 2)
    # J[p, c, a] = w_c d(x_a)/dX, zero where camera c did not see point p
    J = (R[None, :, :2, :] - xy[:, :, :, None] * R[None, :, None, 2, :]) * (
        (w[None, :] / z) * seen
    )[:, :, None, None]  # (2n, C, 2, 3)
    Jf = J.reshape(n * 2, c * 2, 3)
    H = np.matmul(np.transpose(Jf, (0, 2, 1)), Jf)
    H += np.eye(3)[None] * 1e-12 * np.trace(H, axis1=1, axis2=2)[:, None, None]
    sign = np.stack([-u, u], axis=1).reshape(n * 2, 3)  # dL/dX of marker 0, 1
    g = np.linalg.solve(H, sign[:, :, None])[:, :, 0]  # (2n, 3) H^-1 dL/dX
    a = np.einsum('pcij,pj->pci', J, g) * w[None, :, None]  # (2n, C, 2) dL/dx_c
    # d x / d uv: the ideal view by the pixel, (K^-1 then the distortion's inverse)
    dL = np.zeros((n * 2, c, 2))
    for ci, cam in enumerate(cameras):
        m = seen[:, ci]
        if not np.any(m):
            continue
        K = cam.K
        kinv = np.array(
            [[1.0 / K[0, 0], -K[0, 1] / (K[0, 0] * K[1, 1])], [0.0, 1.0 / K[1, 1]]]
        )  # d xd / d uv
        ai = a[m, ci]  # (S, 2)
        if np.any(cam.dist):
            x = xy[m, ci]
            d00, d01, d11 = plumb_bob_jacobian(x[:, 0], x[:, 1], *cam.dist)
            det = d00 * d11 - d01 * d01
            # a^T Jd^-1 with the symmetric Jd
            ai = np.stack(
                [(ai[:, 0] * d11 - ai[:, 1] * d01) / det, (ai[:, 1] * d00 - ai[:, 0] * d01) / det],
                axis=1,
            )
        dL[m, ci] = ai @ kinv
    per_point = np.sum(dL**2, axis=(1, 2)).reshape(n, 2)
    var[rows] = np.where(np.isfinite(per_point), per_point, 0.0).sum(axis=1)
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
