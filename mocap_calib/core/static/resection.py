"""Nonlinear resection: one camera's full model from many known 3D points (static target).

The normalized DLT (paper eq. 1-3) is linear: it has no lens distortion and it leaves a
skew in K (25 px on one camera of a real 437-point target). When a static target shows a
camera enough points (>= 20 by default, :data:`MIN_REFINE_POINTS`), this stage refines
that camera's full model on the target alone: Levenberg-Marquardt on the reprojection
error (paper eq. 14 for one camera; Hartley & Zisserman 7.2, the gold-standard
resection) over the focal lengths, principal point, plumb_bob distortion and pose, with
zero skew (OpenCV, anipose and ROS CameraInfo cannot represent one) and k3 held at 0 by
default (as :class:`~mocap_calib.core.cost.CameraModel`).

Start: the DLT's K with the skew removed, no distortion, the pose re-solved by PnP on the
target with that K; measured on a simulated 400-point target with distortion
(``bench/bench_static_target.py``) it reaches the optimum that LM started from the true
camera reaches. :func:`cross_validated_rms_px` scores a fitting method on points it did
not see (K-fold over the target's points): the figure to compare a DLT and a refinement
with, as the in-sample RMS always favours the model with more parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from mocap_calib.core.checks import check_field_types
from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.geometry.camera import (
    Array,
    Camera,
    distort_normalized,
    rotation_from_rvec,
    rvec_from_rotation,
)
from mocap_calib.core.geometry.dlt import camera_from_projection, dlt_resection
from mocap_calib.core.refine.parameters import CAMERA_PARAMS, fixed_names

__all__ = [
    'MIN_REFINE_POINTS',
    'RESECTION_PARAMS',
    'ResectionConfig',
    'ResectionResult',
    'check_resection_points',
    'dlt_camera',
    'refine_resection',
    'resect_camera',
    'cross_validated_rms_px',
    'CameraCrossValidation',
    'cross_validate_cameras',
]

MIN_REFINE_POINTS = 20
"""Points a camera must see for the nonlinear stage (15 parameters; 2 rows a point)."""

RESECTION_PARAMS: tuple[str, ...] = tuple(p for p in CAMERA_PARAMS if p != 'skew')
"""Parameters of the resection, in vector order (skew is always 0)."""

_COPLANAR_RATIO = 1e-3


@dataclass(frozen=True, slots=True, kw_only=True)
class ResectionConfig:
    """Options of :func:`refine_resection`.

    Attributes:
        fixed: names of :data:`RESECTION_PARAMS` held at their start value (k3 = 0 by
            default: the sixth-order term is not observable from a target of a normal lens).
        max_evaluations: residual evaluations of the LM solver.
    """

    fixed: frozenset[str] = frozenset({'k3'})
    max_evaluations: int = 2000

    def __post_init__(self) -> None:
        check_field_types(self, 'resection parameter')
        object.__setattr__(self, 'fixed', fixed_names(self.fixed, RESECTION_PARAMS, 'resection'))
        if self.max_evaluations < 1:
            raise ConfigError(
                f'resection: max_evaluations must be >= 1, got {self.max_evaluations}'
            )


@dataclass(frozen=True, slots=True)
class ResectionResult:
    """One camera refined on a static target.

    Attributes:
        camera: the refined camera (zero skew).
        rms_px: in-sample reprojection RMS of the refined camera, px.
        start_rms_px: the same of the start (the DLT camera, with its skew), px.
        points: correspondences used.
        evaluations: residual evaluations of the solver.
    """

    camera: Camera
    rms_px: float
    start_rms_px: float
    points: int
    evaluations: int


def check_resection_points(points_w_mm: Array, *, camera: str) -> None:
    """Refuse what the DLT cannot resect: < 6 points, or coplanar / collinear points.

    The smallest singular value of the centred points against the largest tells a flat
    (or linear) set from a 3D one (the test :class:`~mocap_calib.core.static_object.
    StaticObject` applies to a whole object, here to the points one camera saw).

    Args:
        points_w_mm: (N, 3) world points a camera saw.
        camera: its name, for the message.

    Raises:
        CalibrationError: naming the camera, the count or the singular values.
    """
    n = int(points_w_mm.shape[0])
    if n < 6:
        raise CalibrationError(
            f'camera {camera!r}: saw {n} static-object points, the DLT needs >= 6 '
            'non-coplanar ones'
        )
    sv = np.linalg.svd(points_w_mm - points_w_mm.mean(axis=0), compute_uv=False)
    if not sv[2] > _COPLANAR_RATIO * sv[0]:
        raise CalibrationError(
            f'camera {camera!r}: the {n} static-object points it saw are coplanar (singular '
            f'values {np.round(sv, 3).tolist()} mm): the DLT needs points off one plane'
        )


def dlt_camera(
    uv_px: Array, points_w_mm: Array, *, name: str, width_px: int, height_px: int
) -> Camera:
    """Normalized DLT camera (paper eq. 1-3) after :func:`check_resection_points`."""
    check_resection_points(points_w_mm, camera=name)
    P = dlt_resection(uv_px, points_w_mm, camera=name)
    return camera_from_projection(P, name=name, width_px=width_px, height_px=height_px)


def _params(cam: Camera) -> Array:
    K = cam.K
    return np.concatenate(
        [[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], cam.dist, rvec_from_rotation(cam.R_cw), cam.t_cw_mm]
    )


def _project(p: Array, points_w_mm: Array) -> Array:
    R = rotation_from_rvec(p[9:12])
    pc = points_w_mm @ R.T + p[12:15]
    xy = distort_normalized(pc[:, :2] / pc[:, 2:3], p[4:9])
    return np.column_stack([p[0] * xy[:, 0] + p[2], p[1] * xy[:, 1] + p[3]])


def _camera(p: Array, like: Camera) -> Camera:
    K = np.array([[p[0], 0.0, p[2]], [0.0, p[1], p[3]], [0.0, 0.0, 1.0]])
    return like.replace(K=K, dist=p[4:9], R_cw=rotation_from_rvec(p[9:12]), t_cw_mm=p[12:15])


def _rms(cam: Camera, uv_px: Array, points_w_mm: Array) -> float:
    d = cam.project(points_w_mm) - uv_px
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def _zero_skew_start(cam: Camera, uv_px: Array, points_w_mm: Array) -> Camera:
    """The DLT camera without skew or distortion, its pose re-solved by PnP with that K."""
    K = np.array(cam.K)
    K[0, 1] = 0.0
    ok, rvec, tvec = cv2.solvePnP(
        np.ascontiguousarray(points_w_mm),
        np.ascontiguousarray(uv_px),
        K,
        np.zeros(5),
        rvec=rvec_from_rotation(cam.R_cw).reshape(3, 1).copy(),
        tvec=np.array(cam.t_cw_mm, dtype=np.float64).reshape(3, 1),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise CalibrationError(f'camera {cam.name!r}: PnP on the static target failed')
    return cam.replace(
        K=K,
        dist=np.zeros(5),
        R_cw=rotation_from_rvec(np.asarray(rvec, dtype=np.float64).ravel()),
        t_cw_mm=np.asarray(tvec, dtype=np.float64).ravel(),
    )


def refine_resection(
    start: Camera,
    uv_px: Array,
    points_w_mm: Array,
    *,
    config: ResectionConfig | None = None,
    from_dlt: bool = True,
) -> ResectionResult:
    """Refine one camera's full model on a static target (gold-standard resection).

    Minimises ``sum ||project(X_i) - uv_i||^2`` (paper eq. 14 for one camera) by
    Levenberg-Marquardt over the free :data:`RESECTION_PARAMS`, skew 0.

    Args:
        start: the start camera (the DLT's; its skew and distortion are dropped and its
            pose re-solved when ``from_dlt``), or any camera to start from as it is.
        uv_px: (N, 2) observed pixels.
        points_w_mm: (N, 3) the target's points, mm.
        config: parameters held fixed, solver budget.
        from_dlt: condition ``start`` as a DLT camera (see the module docstring).

    Raises:
        CalibrationError: fewer than :data:`MIN_REFINE_POINTS` points, points behind the
            camera, or a solution that is no camera.
    """
    cfg = config or ResectionConfig()
    n = int(uv_px.shape[0])
    if n < MIN_REFINE_POINTS:
        raise CalibrationError(
            f'camera {start.name!r}: {n} static-object points, the nonlinear resection needs '
            f'>= {MIN_REFINE_POINTS}'
        )
    cam0 = _zero_skew_start(start, uv_px, points_w_mm) if from_dlt else start
    if np.any(cam0.depth_mm(points_w_mm) <= 0):
        raise CalibrationError(
            f'camera {start.name!r}: static-object points behind the start camera'
        )
    p0 = _params(cam0)
    free = np.array([name not in cfg.fixed for name in RESECTION_PARAMS])

    def residual(q: Array) -> Array:
        p = p0.copy()
        p[free] = q
        return (_project(p, points_w_mm) - uv_px).ravel()

    # Imported here: a 7-marker frame never gets this far, and the command need not pay
    # scipy.optimize's import (~0.2 s of CPU).
    import scipy.optimize

    sol = scipy.optimize.least_squares(
        residual, p0[free], method='lm', x_scale='jac', max_nfev=cfg.max_evaluations
    )
    p = p0.copy()
    p[free] = sol.x
    if not (np.all(np.isfinite(p)) and p[0] > 0 and p[1] > 0):
        raise CalibrationError(f'camera {start.name!r}: the resection diverged ({sol.message})')
    cam = _camera(p, start)
    if np.any(cam.depth_mm(points_w_mm) <= 0):
        raise CalibrationError(
            f'camera {start.name!r}: the refined camera has static-object points behind it'
        )
    return ResectionResult(
        camera=cam,
        rms_px=_rms(cam, uv_px, points_w_mm),
        start_rms_px=_rms(start, uv_px, points_w_mm),
        points=n,
        evaluations=int(sol.nfev),
    )


def resect_camera(
    uv_px: Array,
    points_w_mm: Array,
    *,
    name: str,
    width_px: int,
    height_px: int,
    refine_min_points: int = MIN_REFINE_POINTS,
    config: ResectionConfig | None = None,
) -> tuple[Camera, ResectionResult | None]:
    """One camera of the static stage: DLT, then the nonlinear resection when it can run.

    Args:
        uv_px: (N, 2) observed pixels of the target's points.
        points_w_mm: (N, 3) those points, mm.
        name, width_px, height_px: the camera.
        refine_min_points: refine when ``N >=`` this (0 = never: the DLT camera).
        config: the resection's options.

    Returns:
        The camera (refined, zero skew; or the DLT's) and the refinement (None for DLT).

    Raises:
        CalibrationError: < 6 or coplanar points, or a failed refinement.
    """
    cam = dlt_camera(uv_px, points_w_mm, name=name, width_px=width_px, height_px=height_px)
    n = int(uv_px.shape[0])
    if refine_min_points <= 0 or n < max(refine_min_points, MIN_REFINE_POINTS):
        return cam, None
    res = refine_resection(cam, uv_px, points_w_mm, config=config)
    return res.camera, res


Fitter = Callable[[Array, Array], Camera]
"""Fits a camera to (uv_px (N, 2), points_w_mm (N, 3))."""


def cross_validated_rms_px(
    fit: Fitter, uv_px: Array, points_w_mm: Array, *, folds: int = 5
) -> float:
    """K-fold cross-validated reprojection RMS, px, of a fitting method on one camera.

    Point ``i`` is in fold ``i mod folds`` (deterministic; interleaves a target's rows);
    every fold is fitted on the other points and scored on its own.

    Args:
        fit: the method, e.g. DLT alone or DLT + :func:`refine_resection`.
        uv_px: (N, 2) observed pixels.
        points_w_mm: (N, 3) target points.
        folds: K >= 2.

    Raises:
        ConfigError: ``folds < 2`` or more folds than points.
        CalibrationError: from ``fit`` on a training set.
    """
    n = int(uv_px.shape[0])
    if folds < 2 or folds > n:
        raise ConfigError(f'cross-validation: folds must be in 2..{n}, got {folds}')
    fold = np.arange(n) % folds
    sq = np.empty(n)
    for k in range(folds):
        test = fold == k
        cam = fit(uv_px[~test], points_w_mm[~test])
        d = cam.project(points_w_mm[test]) - uv_px[test]
        sq[test] = np.sum(d * d, axis=1)
    return float(math.sqrt(float(np.mean(sq))))


@dataclass(frozen=True, slots=True)
class CameraCrossValidation:
    """Cross-validated reprojection RMS of one camera's static-target fit.

    Attributes:
        camera: its name.
        points: the target's points it saw.
        dlt_px: of the DLT alone, px.
        refined_px: of the DLT + nonlinear resection, px.
    """

    camera: str
    points: int
    dlt_px: float
    refined_px: float


def cross_validate_cameras(
    cameras: Sequence[Camera],
    uv_px: Array,
    mask: npt.NDArray[np.bool_],
    points_w_mm: Array,
    *,
    config: ResectionConfig | None = None,
    folds: int = 5,
) -> tuple[CameraCrossValidation, ...]:
    """:func:`cross_validated_rms_px` of the DLT and of the refinement, per camera.

    Args:
        cameras: the cameras (name and image size are used).
        uv_px: (C, M, 2) mean pixel of each target point per camera.
        mask: (C, M) seen.
        points_w_mm: (M, 3) the target.
        config: the resection's options.
        folds: K.

    Returns:
        One entry per camera that saw at least :data:`MIN_REFINE_POINTS` points.
    """
    out = []
    for c, cam in enumerate(cameras):
        seen = mask[c]
        if int(seen.sum()) < max(MIN_REFINE_POINTS, folds):
            continue

        def dlt(u: Array, p: Array, cam: Camera = cam) -> Camera:
            return dlt_camera(u, p, name=cam.name, width_px=cam.width_px, height_px=cam.height_px)

        def refined(u: Array, p: Array, cam: Camera = cam) -> Camera:
            return resect_camera(
                u,
                p,
                name=cam.name,
                width_px=cam.width_px,
                height_px=cam.height_px,
                refine_min_points=MIN_REFINE_POINTS,
                config=config,
            )[0]

        uv, X = uv_px[c][seen], points_w_mm[seen]
        out.append(
            CameraCrossValidation(
                cam.name,
                int(seen.sum()),
                cross_validated_rms_px(dlt, uv, X, folds=folds),
                cross_validated_rms_px(refined, uv, X, folds=folds),
            )
        )
    return tuple(out)
