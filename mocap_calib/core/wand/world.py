"""The world frame of a rig calibrated without a static object, and moving it.

A wand-only refinement (eq. 15 and the wand reprojection) fixes the scale but not the
world frame. Its result is put in the first camera's optical frame
(:func:`camera_frame_gauge`); a static object seen later sets the world by the Umeyama
similarity of its triangulated markers onto their known coordinates
(:func:`align_to_static`); a refinement from a given rig keeps that rig's world by the
rigid motion that best fits the camera poses (:func:`keep_world_of`). Every one of them
moves all cameras together (:func:`transform_rig`): the images, hence the calibration's
internal geometry, do not change.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.errors import CalibrationError, ObservationError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.samples import StaticSamples
from mocap_calib.core.static_object import StaticObject

__all__ = [
    'camera_frame_gauge',
    'similarity_to_points',
    'transform_rig',
    'FrameAlignment',
    'align_to_static',
    'keep_world_of',
]

_log = logging.getLogger(__name__)


def camera_frame_gauge(rig: Rig, camera: int = 0) -> Rig:
    """The same rig expressed in the frame of one camera (rigid motion, shape unchanged).

    With ``X' = R_0 X + t_0`` (camera ``camera``'s world -> camera transform), every
    camera becomes ``R' = R R_0^T``, ``t' = t - R' t_0``; camera ``camera`` gets the
    identity.
    """
    R0 = rig.cameras[camera].R_cw
    t0 = rig.cameras[camera].t_cw_mm
    cams = []
    for cam in rig.cameras:
        R = cam.R_cw @ R0.T
        cams.append(cam.replace(R_cw=R, t_cw_mm=cam.t_cw_mm - R @ t0))
    return Rig(tuple(cams))


def similarity_to_points(src_mm: Array, dst_mm: Array) -> tuple[float, Array, Array]:
    """Umeyama (1991) similarity ``dst ~ s R src + T`` by least squares.

    Args:
        src_mm, dst_mm: (N, 3) corresponding points, N >= 3 not collinear.

    Returns:
        (s, R (3, 3), T (3,)).
    """
    cs = src_mm.mean(axis=0)
    cd = dst_mm.mean(axis=0)
    a = src_mm - cs
    b = dst_mm - cd
    H = a.T @ b / src_mm.shape[0]
    U, S, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)))])
    R = Vt.T @ D @ U.T
    var = float(np.mean(np.sum(a * a, axis=1)))
    s = float(np.trace(np.diag(S) @ D)) / var
    return s, R, cd - s * R @ cs


def transform_rig(rig: Rig, s: float, R: Array, T: Array) -> Rig:
    """The rig moved by the similarity ``X' = s R X + T`` (its shape unchanged).

    A camera ``x = R_c X + t_c`` becomes ``R_c' = R_c R^T``, ``t_c' = s t_c - R_c' T``
    (the same image of the moved points, depths scaled by s).
    """
    cams = []
    for cam in rig.cameras:
        Rn = cam.R_cw @ R.T
        cams.append(cam.replace(R_cw=Rn, t_cw_mm=s * cam.t_cw_mm - Rn @ T))
    return Rig(tuple(cams))


@dataclass(frozen=True, slots=True)
class FrameAlignment:
    """A rig moved into a static object's frame by a similarity (its shape unchanged).

    Attributes:
        rig: the moved rig (world = the static object's frame).
        scale: the similarity's scale (1 + the relative scale error of the rig's wand
            length against the object's geometry).
        residual_mm: (M,) distance of each triangulated marker from its known position
            after the similarity (NaN: marker seen by < 2 cameras).
        markers_used: markers seen by >= 2 cameras.
    """

    rig: Rig
    scale: float
    residual_mm: Array
    markers_used: int


def align_to_static(rig: Rig, samples: StaticSamples, obj: StaticObject) -> FrameAlignment:
    """Set a rig's world frame from a static object seen after the calibration.

    The object's labelled markers (mean centroids per camera, e.g. from
    :func:`mocap_calib.core.static.calibrate.calibrate_static`) are triangulated with the
    rig; the Umeyama similarity that best maps them onto the object's known coordinates
    moves every camera (:func:`transform_rig`). Only the gauge changes: every
    reprojection, and every length ratio, stays what it was.

    Raises:
        ObservationError: samples of other cameras than the rig's.
        CalibrationError: fewer than 3 markers seen by >= 2 cameras, or collinear ones.
    """
    if tuple(samples.camera_names) != rig.names:
        raise ObservationError(
            f'static cameras {list(samples.camera_names)} differ from the rig {list(rig.names)}'
        )
    uv = np.swapaxes(samples.uv_px, 0, 1)  # (M, C, 2)
    mask = np.swapaxes(samples.mask, 0, 1)
    X, ok = triangulate(rig.cameras, uv, mask)
    n = int(np.count_nonzero(ok))
    if n < 3:
        raise CalibrationError(
            f'static object {obj.name!r}: only {n} markers are seen by >= 2 cameras; the '
            'world frame needs >= 3'
        )
    truth = obj.markers_w_mm[ok]
    centred = truth - truth.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] < 1e-6 * max(sv[0], 1e-12):
        raise CalibrationError(
            f'static object {obj.name!r}: the {n} markers seen by >= 2 cameras are collinear'
        )
    s, R, T = similarity_to_points(X[ok], truth)
    moved = transform_rig(rig, s, R, T)
    res = np.full(obj.n_markers, np.nan)
    res[ok] = np.linalg.norm(s * X[ok] @ R.T + T - truth, axis=1)
    _log.info(
        'world frame from %r: scale %.6f, residual RMS %.3f mm on %d markers',
        obj.name,
        s,
        float(np.sqrt(np.nanmean(res**2))),
        n,
    )
    return FrameAlignment(rig=moved, scale=s, residual_mm=res, markers_used=n)


def _pose_points(rig: Rig, size_mm: float) -> Array:
    """(4 C, 3) every camera's centre and the tips of its axes, ``size_mm`` long."""
    pts = []
    for cam in rig.cameras:
        c = cam.center_w_mm
        pts.append(c)
        pts.extend(c + size_mm * cam.R_cw[k] for k in range(3))
    return np.asarray(pts)


def keep_world_of(rig: Rig, reference: Rig) -> Rig:
    """``rig`` moved by the rigid motion that best fits its camera poses onto
    ``reference``'s (Kabsch on the centres and axis tips): the world frame of the
    reference kept for a refinement whose terms leave the gauge free."""
    centres = np.array([c.center_w_mm for c in reference.cameras])
    size = max(1.0, float(np.max(np.linalg.norm(centres - centres.mean(axis=0), axis=1))))
    a = _pose_points(rig, size)
    b = _pose_points(reference, size)
    _, R, _ = similarity_to_points(a, b)
    T = b.mean(axis=0) - R @ a.mean(axis=0)
    return transform_rig(rig, 1.0, R, T)
