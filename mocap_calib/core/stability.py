"""Did a camera move during the wand take? A two-segment pose test per camera.

A camera bumped in the middle of the take (2 mm sideways, or 0.1 degree) cannot be
fitted by one pose: the refinement settles between the two, and the error it leaves is
small against the wand's (0.7 px at 3 m for 2 mm) but systematic. For every camera and
split point (a quarter, half and three quarters of its samples, in frame order), the
wand markers it saw are triangulated by the *other* cameras of the refined rig, its pose
is solved on each segment separately with its intrinsics held, and the two poses are
compared by their Mahalanobis distance

    d2 = (p1 - p2)^T (S1 + S2)^-1 (p1 - p2),   p = (rvec, t) (6,)

with ``S = s^2 (J^T J)^-1`` each segment's covariance (J the reprojection Jacobian of
the pose, ``s`` the segment's RMS residual per coordinate). Without motion ``d2`` is
chi-square with 6 degrees of freedom (mean 6); the gate refuses a camera whose largest
``d2`` over the split points exceeds its limit.

A segment's pose is one Gauss-Newton step from the refined pose: the segments' poses
differ from it by far less than the linearisation's reach (a 2 mm bump moves the image
by ~0.7 px), so the camera's points are projected once at the refined pose with J, and
each segment's normal equations (``J^T J``, ``J^T r``, ``r^T r`` summed over its rows,
the sums between split points shared by the three splits) give p, s (``|r - J dp|`` at
the step) and S. Against the iterative PnP from the refined pose on each segment
(cv2.solvePnP, 6 per camera, which it replaced), on the true rig of 1000-frame sessions
(paper4, the camera's whole move in the second segment): d2 within 4e-4 relative
without motion, 2e-3 for a 2 mm bump, 3e-3 for 0.1 degree, 2 % for 20 mm or 1 degree
(d2 in the 10^5), every split frame the same.

That holds for a rig that fits every camera's samples. A rig refined on a bumped camera's
two poses does not: it settles between them, and the other cameras' poses and intrinsics
take a share of the misfit, a static error that the two segments see differently where
the wand went to other parts of the volume. Its ``d2`` grows with the sample count as the
segments' covariances shrink (paper4, a camera bumped 2 mm: the innocent cameras 134-185
at 1000 wand frames, under 100 at 400). So once a camera is found moved, the rig is
refined again (``refit``) without that camera's samples from its split frame on, and the
others are tested on the rig that fits them (10-12 at 1000 frames, as with the true rig).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.geometry.camera import Array, Rig, rvec_from_rotation
from mocap_calib.core.geometry.triangulate import triangulate_normalized, undistort_views
from mocap_calib.core.observations import IntArray
from mocap_calib.core.samples import BoolArray, WandSamples

__all__ = ['CameraMotion', 'Refit', 'camera_motion', 'without_moved']

Refit = Callable[[WandSamples], Rig]
"""Refines the rig again on the given samples, as the calibration refined it."""

_SPLITS = (0.25, 0.5, 0.75)
_MIN_SEGMENT = 30


@dataclass(frozen=True, slots=True)
class CameraMotion:
    """The two-segment pose test of one camera.

    Attributes:
        camera: its name.
        d2: largest Mahalanobis distance of the two segments' poses over the split points
            (NaN: too few samples to test).
        frame: the first frame of the second segment at that split.
        rotation_deg, translation_mm: the poses' difference at that split.
        held: the cameras left out of the triangulation (found moved before this test).
    """

    camera: str
    d2: float
    frame: int
    rotation_deg: float
    translation_mm: float
    held: tuple[str, ...] = ()


def _pose(A: Array, g: Array, rss: float, rows: int, p0: Array) -> tuple[Array, Array] | None:
    """One segment's pose by one Gauss-Newton step from the refined pose ``p0`` (6,).

    Args:
        A: (6, 6) ``J^T J`` over the segment's rows, J the reprojection Jacobian at ``p0``
            (px per rad of rvec and per mm of ``t_cw_mm``).
        g: (6,) ``J^T r``, r the residuals ``uv - project(p0)`` (px).
        rss: ``r^T r`` (px^2).
        rows: the segment's points (2 residuals each).
        p0: (6,) ``(rvec, t_cw_mm)`` of the refined rig.

    Returns:
        (p (6,), covariance (6, 6)) or None (``J^T J`` singular).
    """
    try:
        A_inv = np.asarray(np.linalg.inv(A), dtype=np.float64)
    except np.linalg.LinAlgError:
        return None
    dp = A_inv @ g
    # |r - J dp|^2 at the solution of the normal equations
    s2 = max(rss - float(g @ dp), 0.0) / max(2 * rows - 6, 1)
    return p0 + dp, s2 * A_inv


def _test_camera(
    rig: Rig,
    c: int,
    uv_all: Array,
    xy_all: Array,
    mask_all: BoolArray,
    frames: IntArray,
    held: frozenset[int],
) -> CameraMotion:
    """The two-segment pose test of camera ``c``, its points triangulated by the other
    cameras except ``held`` (those found moved); ``xy_all`` (2F, C, 2): ``uv_all``
    undistorted by ``rig`` (:func:`~mocap_calib.core.geometry.triangulate.undistort_views`
    of every view, once for all the cameras' tests)."""
    cam = rig.cameras[c]
    held_names = tuple(rig.cameras[h].name for h in sorted(held))
    nan = CameraMotion(cam.name, float('nan'), -1, float('nan'), float('nan'), held_names)
    others = mask_all.copy()
    others[:, c] = False
    for h in held:
        others[:, h] = False
    rows = np.flatnonzero(mask_all[:, c] & (others.sum(axis=1) >= 2))
    if rows.size < 2 * _MIN_SEGMENT:
        return nan
    views = others[rows]
    # what triangulate would undistort of these rows (0 elsewhere), from one undistortion
    # of every row: the batch's Newton steps go on until every point's is below the
    # tolerance, and a point converged before moves no more (the coordinates and the
    # tests of paper4, ring8 and room16, a camera bumped or not, equal to the bit)
    xy = np.where(views[:, :, None], xy_all[rows], 0.0)
    X, ok = triangulate_normalized(rig.cameras, xy, views)
    rows, X = rows[ok], X[ok]
    uv = uv_all[rows, c]
    K = np.array(cam.K)
    dist = np.array(cam.dist)
    rvec0 = rvec_from_rotation(cam.R_cw)
    tvec0 = np.array(cam.t_cw_mm)
    p0 = np.concatenate([rvec0, tvec0])
    splits = [int(round(q * rows.size)) for q in _SPLITS]
    splits = [k for k in splits if k >= _MIN_SEGMENT and rows.size - k >= _MIN_SEGMENT]
    if not splits:
        return nan
    # one projection of every row at the refined pose; the normal equations of each
    # segment are sums over the rows between the splits (px, px^2)
    proj, jac = cv2.projectPoints(X, rvec0.reshape(3, 1), tvec0.reshape(3, 1), K, dist)
    J = jac[:, :6]
    r = (uv - proj.reshape(-1, 2)).ravel()
    edges = [0, *splits, rows.size]
    pairs = zip(edges[:-1], edges[1:], strict=True)
    parts = [(J[2 * i : 2 * j], r[2 * i : 2 * j]) for i, j in pairs]
    JtJ = np.array([Jp.T @ Jp for Jp, _ in parts])  # (P, 6, 6), P = len(splits) + 1
    Jtr = np.array([Jp.T @ rp for Jp, rp in parts])  # (P, 6)
    rtr = np.array([rp @ rp for _, rp in parts])  # (P,)
    # segment 1 of split n: parts 0..n (head[n]); segment 2: parts n+1.. (tail[n + 1])
    head = [np.cumsum(x, axis=0) for x in (JtJ, Jtr, rtr)]
    tail = [np.cumsum(x[::-1], axis=0)[::-1] for x in (JtJ, Jtr, rtr)]
    best = nan
    for n, k in enumerate(splits):
        a = _pose(head[0][n], head[1][n], float(head[2][n]), k, p0)
        b = _pose(tail[0][n + 1], tail[1][n + 1], float(tail[2][n + 1]), rows.size - k, p0)
        if a is None or b is None:
            continue
        d = a[0] - b[0]
        try:
            d2 = float(d @ np.linalg.solve(a[1] + b[1], d))
        except np.linalg.LinAlgError:
            continue
        if not np.isnan(best.d2) and d2 <= best.d2:
            continue
        Ra, _ = cv2.Rodrigues(a[0][:3])
        Rb, _ = cv2.Rodrigues(b[0][:3])
        ang = float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))
        ca = -Ra.T @ a[0][3:]
        cb = -Rb.T @ b[0][3:]
        best = CameraMotion(
            cam.name, d2, int(frames[rows[k]]), ang, float(np.linalg.norm(ca - cb)), held_names
        )
    return best


def without_moved(wand: WandSamples, moved_from: dict[int, int]) -> WandSamples:
    """``wand`` without the samples of each moved camera from its split frame on.

    Args:
        wand: the samples (any frame order).
        moved_from: camera index -> the first frame after its move
            (:attr:`CameraMotion.frame`).

    Returns:
        The frames where both markers are still seen by >= 2 cameras.
    """
    mask = wand.mask.copy()
    for c, first in moved_from.items():
        mask[wand.frame >= first, :, c] = False
    out = WandSamples(wand.camera_names, wand.frame, wand.uv_px, mask)
    return out.take(out.valid)


def camera_motion(
    rig: Rig,
    wand: WandSamples,
    *,
    limit: float | None = None,
    refit: Refit | None = None,
    views_xy: Array | None = None,
) -> tuple[CameraMotion, ...]:
    """The two-segment pose test of every camera of ``rig`` (module docstring).

    A moved camera spoils the points the others are tested on: with its one refined pose
    it triangulates the wand off by a share of its move, one way before the bump and the
    other way after, so the cameras that share its points see their own two segments
    differ too (simulated 2 mm bumps: the moved camera's d2 625-1334, innocent cameras
    120-270). With ``limit``, the test is therefore repeated with the cameras found
    moved held out: the camera with the largest ``d2`` above ``limit`` is taken as
    moved, the others are tested again on points triangulated without it, and so on
    until no camera left exceeds ``limit`` (at most all but three are held, so that each
    camera tested keeps two to triangulate its points). The rig itself took a share of
    the move too (module docstring): with ``refit``, each repeat tests the others on the
    rig refined again without the moved cameras' samples from their split frames on
    (:func:`without_moved`); a refit that fails (CalibrationError) leaves the last rig.

    Args:
        rig: the refined rig.
        wand: the samples it was refined on, in frame order.
        limit: the ``d2`` above which a camera is taken as moved (None: one pass, every
            camera tested on points triangulated by all the others).
        refit: refines the rig again on given samples (None: the others are tested on
            ``rig``).
        views_xy: (F, 2, C, 2) the views of ``wand`` undistorted by ``rig`` already
            (:attr:`~mocap_calib.core.inliers.FrameErrors.views_xy`, 0 where not seen;
            undistortion is per view), for the test on ``rig``; None = undistorted here.

    Returns:
        Per camera (rig order) its test; a moved camera's is that of the pass that found
        it, the others' that of the last pass (``held`` names the cameras left out).
    """
    f, _, c_count = wand.mask.shape
    order = np.argsort(wand.frame, kind='stable')
    uv_all = wand.uv_px[order].reshape(f * 2, c_count, 2)
    mask_all = wand.mask[order].reshape(f * 2, c_count)
    frames = np.repeat(wand.frame[order], 2)
    held: frozenset[int] = frozenset()
    result: dict[int, CameraMotion] = {}
    tested = rig
    while True:
        if tested is rig and views_xy is not None:
            xy_all = np.asarray(views_xy)[order].reshape(f * 2, c_count, 2)
        else:
            xy_all = undistort_views(tested.cameras, uv_all, mask_all)
        tests = {
            c: _test_camera(tested, c, uv_all, xy_all, mask_all, frames, held)
            for c in range(c_count)
            if c not in held
        }
        result.update(tests)
        if limit is None or len(held) >= c_count - 3:
            break
        over = [(m.d2, c) for c, m in tests.items() if m.d2 > limit]
        if not over:
            break
        held = held | {max(over)[1]}
        if refit is not None:
            try:
                tested = refit(without_moved(wand, {h: result[h].frame for h in held}))
            except CalibrationError:
                pass  # the others are tested on the last rig, as without refit
    return tuple(result[c] for c in range(c_count))
