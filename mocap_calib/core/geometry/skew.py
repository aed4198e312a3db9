"""What a camera's skew costs where it cannot be represented (OpenCV, anipose, CameraInfo).

The DLT's K is upper triangular with a skew ``s = K[0, 1]`` (paper eq. 3): ``u = fx x_d +
s y_d + cx``. ``cv2.projectPoints``, aniposelib and ROS ``image_geometry`` use only fx,
fy, cx, cy, so a camera exported with a skew projects every point ``s y_d`` px off in u:
``|s| |v - cy| / fy`` at image row ``v``. The refined models have zero skew
(:mod:`mocap_calib.core.static.resection`, the wand refinement's ``camera_model.fixed``); a rig
that still has one (a DLT-only calibration) is exported with a warning that gives this
cost over the camera's image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap_calib.core.geometry.camera import Camera, Rig

__all__ = ['SkewCost', 'skew_cost', 'rig_skew_costs', 'skew_warning']

_GRID = 65  # image rows sampled


@dataclass(frozen=True, slots=True)
class SkewCost:
    """The u error of dropping one camera's skew, over its image.

    Attributes:
        camera: its name.
        skew_px: ``K[0, 1]``.
        max_px: the largest error (top or bottom image row).
        rms_px: RMS over the image (uniform over the rows).
    """

    camera: str
    skew_px: float
    max_px: float
    rms_px: float


def skew_cost(cam: Camera) -> SkewCost:
    """The u displacement ``|s| |v - cy| / fy`` of dropping the skew, over ``cam``'s image."""
    v = np.linspace(0.0, cam.height_px - 1.0, _GRID)
    s = float(cam.K[0, 1])
    d = np.abs(s) * np.abs(v - cam.K[1, 2]) / cam.K[1, 1]
    return SkewCost(cam.name, s, float(d.max()), float(np.sqrt(np.mean(d * d))))


def rig_skew_costs(rig: Rig) -> tuple[SkewCost, ...]:
    """:func:`skew_cost` of every camera with a non-zero skew, rig order."""
    return tuple(skew_cost(c) for c in rig.cameras if c.K[0, 1] != 0.0)


def skew_warning(rig: Rig, *, target: str) -> str:
    """One warning line per skewed camera for an export to ``target`` ('' when none)."""
    costs = rig_skew_costs(rig)
    if not costs:
        return ''
    lines = [
        f'warning: {len(costs)} camera(s) have a skew, which {target} ignores: points '
        'it projects move in u by'
    ]
    lines += [
        f'  {c.camera}: skew {c.skew_px:+.3g} px -> up to {c.max_px:.3g} px, RMS {c.rms_px:.3g} '
        'px over the image'
        for c in costs
    ]
    lines.append(
        '  (a DLT-only calibration keeps the DLT skew: refine it, with a wand or a static '
        'target of >= 20 points, for a zero-skew model)'
    )
    return '\n'.join(lines)
