"""Errors of a calibration against the simulated truth, after aligning it to the truth's frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap_calib.core.error_stats import ErrorStats, error_stats
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Camera, Rig
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.metrics import wand_length_errors
from mocap_calib.core.refine.cost_stats import static_error_values as cost_static_errors
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import StaticObject

__all__ = ['CalibrationErrors', 'calibration_errors', 'align_rig_to_frame']


# --------------------------------------------------------------------------------------
# error groups of a rig on its calibration data


@dataclass(frozen=True, slots=True)
class CalibrationErrors:
    """A rig's errors on its calibration data (Table 1, Table S2, Figure 4 / S1).

    Attributes:
        static: eq. 10 and eq. 11 errors pooled, mm.
        dynamic: |wand length error| (eq. 15), mm.
        total: static and dynamic pooled, mm.
        three_d, distance: eq. 10 and eq. 11 alone, mm.
        angle: eq. 12-13, deg.
        static_reprojection: eq. 14, px.
    """

    static: ErrorStats
    dynamic: ErrorStats
    total: ErrorStats
    three_d: ErrorStats
    distance: ErrorStats
    angle: ErrorStats
    static_reprojection: ErrorStats

    def as_dict(self) -> dict[str, dict[str, object]]:
        """JSON-ready mapping group -> statistics."""
        return {k: getattr(self, k).as_dict() for k in self.__dataclass_fields__}


def calibration_errors(
    rig: Rig,
    static_samples: StaticSamples,
    wand: WandSamples,
    obj: StaticObject,
    wand_length_mm: float,
) -> CalibrationErrors:
    """Re-triangulate the frame and the wand with ``rig`` and summarise every error group.

    The same definitions as :func:`~mocap_calib.core.refine.cost_stats.term_statistics`
    (static = eq. 10 and 11 pooled), summarised with :func:`~mocap_calib.core.metrics.error_stats`.
    """
    s = cost_static_errors(rig, static_samples, obj)
    dyn, _ = wand_length_errors(rig, wand, wand_length_mm)
    dyn = np.abs(dyn)
    static = np.concatenate([s['three_d_mm'], s['distance_mm']])
    return CalibrationErrors(
        static=error_stats('static', 'mm', static),
        dynamic=error_stats('dynamic', 'mm', dyn),
        total=error_stats('total', 'mm', np.concatenate([static, dyn])),
        three_d=error_stats('three_d', 'mm', s['three_d_mm']),
        distance=error_stats('distance', 'mm', s['distance_mm']),
        angle=error_stats('angle', 'deg', s['angle_deg']),
        static_reprojection=error_stats('static_reprojection', 'px', s['static_reprojection_px']),
    )


def align_rig_to_frame(
    rig: Rig, static_samples: StaticSamples, obj: StaticObject, *, with_scale: bool
) -> Rig:
    """Move a rig by the similarity that puts its reconstruction of the frame on the truth.

    A cost without the 3D coordinate term (eq. 10) leaves the world frame (and without a
    distance or wand-length term, the scale) free; this fixes that gauge after the fact,
    as :func:`~mocap_calib.core.refine.optimize.refine` does for ``reproj-wand``: the frame
    markers triangulated with ``rig`` are mapped onto ``obj``'s by Umeyama's least-squares
    similarity ``X' = s R X + T`` (Umeyama 1991; s = 1 when ``with_scale`` is False), and
    every camera is moved by it (``R' = R_c R^T``, ``t' = s t_c - R' T``).

    Raises:
        ConfigError: fewer than 3 frame markers triangulate.
    """
    uv = np.swapaxes(static_samples.uv_px, 0, 1)
    mask = np.swapaxes(static_samples.mask, 0, 1)
    X, ok = triangulate(rig.cameras, uv, mask)
    if int(np.count_nonzero(ok)) < 3:
        raise ConfigError(
            f'only {int(np.count_nonzero(ok))} frame markers triangulate; cannot align the rig'
        )
    src = X[ok]
    dst = obj.markers_w_mm[ok]
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    A, B = src - cs, dst - cd
    U, S, Vt = np.linalg.svd(B.T @ A)
    d = np.ones(3)
    d[2] = float(np.sign(np.linalg.det(U @ Vt))) or 1.0
    R = U @ np.diag(d) @ Vt
    s = float(np.sum(S * d) / np.sum(A * A)) if with_scale else 1.0
    T = cd - s * (R @ cs)
    cams: list[Camera] = []
    for cam in rig.cameras:
        Rn = cam.R_cw @ R.T
        cams.append(cam.replace(R_cw=Rn, t_cw_mm=s * cam.t_cw_mm - Rn @ T))
    return Rig(tuple(cams))
