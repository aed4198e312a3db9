"""The cost's parameter vector: camera blocks (``CAMERA_PARAMS``), terms, :class:`CostProblem`."""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
import numpy.typing as npt

from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.geometry.camera import (
    Array,
    Camera,
    Rig,
    rotation_from_rvec,
    rvec_from_rotation,
)

__all__ = [
    'CAMERA_PARAMS',
    'INTRINSICS',
    'DISTORTION',
    'ROTATION',
    'TRANSLATION',
    'LENS',
    'TERM_ORDER',
    'CostTerms',
    'CameraModel',
    'fixed_names',
    'CostProblem',
    'camera_params_from_rig',
    'rig_from_params',
    'full_camera_params',
    'initial_vector',
]


IntArray: TypeAlias = npt.NDArray[np.int64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]

CAMERA_PARAMS: tuple[str, ...] = (
    'fx',
    'fy',
    'cx',
    'cy',
    'skew',
    'k1',
    'k2',
    'p1',
    'p2',
    'k3',
    'rx',
    'ry',
    'rz',
    'tx',
    'ty',
    'tz',
)
"""The 16 per-camera model parameters, in parameter-vector order."""
_N_CAM = len(CAMERA_PARAMS)


def _block(first: str, last: str) -> slice:
    return slice(CAMERA_PARAMS.index(first), CAMERA_PARAMS.index(last) + 1)


INTRINSICS = _block('fx', 'skew')
"""Slice of a camera's parameters: fx, fy, cx, cy, skew (px), the entries of K."""
DISTORTION = _block('k1', 'k3')
"""Slice of a camera's parameters: k1, k2, p1, p2, k3 (OpenCV order, dimensionless)."""
ROTATION = _block('rx', 'rz')
"""Slice of a camera's parameters: the rotation vector of R_cw (Rodrigues, rad)."""
TRANSLATION = _block('tx', 'tz')
"""Slice of a camera's parameters: t_cw_mm, world origin in camera coordinates."""
LENS = slice(INTRINSICS.start, DISTORTION.stop)
"""Slice of a camera's parameters: intrinsics and distortion (everything but the pose)."""


class CostTerms(enum.Flag):
    """Which terms form the cost (eq. 16). Combine with ``|``."""

    THREE_D = enum.auto()
    DISTANCE = enum.auto()
    ANGLE = enum.auto()
    STATIC_REPROJECTION = enum.auto()
    WAND_LENGTH = enum.auto()
    WAND_REPROJECTION = enum.auto()

    STATIC = THREE_D | DISTANCE | ANGLE | STATIC_REPROJECTION
    """Every static term (eq. 10-14)."""
    DYNAMIC = WAND_LENGTH | WAND_REPROJECTION
    """The wand terms (eq. 15 and the wand-point measurement model)."""
    COMPREHENSIVE = STATIC | DYNAMIC
    """The paper's proposed cost (eq. 16) plus the wand measurement model."""
    REPROJECTION_WAND = STATIC_REPROJECTION | WAND_LENGTH | WAND_REPROJECTION
    """Sensitivity analysis: static reprojection + wand length (refs. 11-12)."""
    THREE_D_WAND = THREE_D | WAND_LENGTH | WAND_REPROJECTION
    """Sensitivity analysis: 3D coordinate + wand length (ref. 3)."""
    BUNDLE = STATIC_REPROJECTION | WAND_REPROJECTION
    """Reprojection only (sparse bundle adjustment)."""

    @classmethod
    def from_names(cls, names: Iterable[str]) -> CostTerms:
        """Terms from names such as ``['three_d', 'wand_length']`` (case-insensitive).

        Raises:
            ConfigError: an unknown name, or no name at all.
        """
        out = cls(0)
        valid = [m.name.lower() for m in cls if m.name is not None]
        for name in names:
            key = str(name).upper()
            if key not in cls.__members__:
                raise ConfigError(f'cost term {name!r} is unknown; choose from {valid}')
            out |= cls[key]
        if not out:
            raise ConfigError('cost terms: at least one term is needed')
        return out


#: The single terms, in the order in which selected ones appear in the residual vector.
TERM_ORDER: tuple[CostTerms, ...] = (
    CostTerms.THREE_D,
    CostTerms.DISTANCE,
    CostTerms.ANGLE,
    CostTerms.STATIC_REPROJECTION,
    CostTerms.WAND_LENGTH,
    CostTerms.WAND_REPROJECTION,
)


def fixed_names(names: Iterable[object], allowed: Sequence[str], what: str) -> frozenset[str]:
    """``names`` (parameters held at their initial value) as a set, each one of ``allowed``.

    Raises:
        ConfigError: ``<what>: unknown fixed parameters [...]; choose from [...]``.
    """
    fixed = frozenset(str(n) for n in names)
    unknown = sorted(fixed - set(allowed))
    if unknown:
        raise ConfigError(
            f'{what}: unknown fixed parameters {unknown}; choose from {list(allowed)}'
        )
    return fixed


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraModel:
    """Which camera parameters the optimiser may change (the others stay at the initial value).

    Attributes:
        fixed: names from :data:`CAMERA_PARAMS` held fixed for every camera. The default
            fixes the skew (a CMOS sensor has none; the DLT's skew is noise) and k3 (the
            sixth-order term is not observable from ~1000 wand frames of a normal lens).
    """

    fixed: frozenset[str] = frozenset({'skew', 'k3'})

    def __post_init__(self) -> None:
        object.__setattr__(self, 'fixed', fixed_names(self.fixed, CAMERA_PARAMS, 'camera model'))

    @property
    def free_index(self) -> IntArray:
        """(n_free,) indices into :data:`CAMERA_PARAMS` of the free parameters."""
        return np.array(
            [i for i, n in enumerate(CAMERA_PARAMS) if n not in self.fixed], dtype=np.int64
        )

    @classmethod
    def from_mapping(cls, data: Mapping[str, object]) -> CameraModel:
        """From ``{'fixed': [names]}``; unknown keys are refused (ConfigError)."""
        unknown = sorted(set(data) - {'fixed'})
        if unknown:
            raise ConfigError(f'camera model: unknown keys {unknown}; allowed: fixed')
        raw = data.get('fixed', ['skew', 'k3'])
        if isinstance(raw, str) or not isinstance(raw, Iterable):
            raise ConfigError(f'camera model: fixed must be a list of names, got {raw!r}')
        return cls(fixed=frozenset(str(n) for n in raw))


@dataclass(frozen=True, slots=True)
class CostProblem:
    """Everything a cost term needs besides ``x``: index arrays and constants (read-only).

    Attributes:
        terms: the selected terms.
        camera_names: C names, rig order.
        image_size_px: (C, 2) width, height.
        cam_params0: (C, 16) initial camera parameters (fixed ones are taken from here).
        free: (n_free,) indices into :data:`CAMERA_PARAMS` of the free parameters.
        markers_true_w_mm: (M, 3) the static object's known markers.
        marker_used: (M,) markers seen by >= 2 cameras (the others enter no term).
        s_cam_idx, s_pt_idx: (S,) camera and marker of each static observation.
        s_uv_px: (S, 2) observed mean centroid.
        pair_idx: (P, 2) marker pairs of eq. 11 (both markers used).
        pair_true_mm: (P,) true pair distances.
        angle_idx: (A, 4) ``(a0, a1, b0, b1)``: axis vectors ``X_a1 - X_a0``, ``X_b1 - X_b0``.
        angle_true_rad: (A,) true angles (eq. 13).
        wand_length_mm: the wand's true centre distance ``d_real`` (eq. 15).
        frame: (F,) frame numbers of the wand frames in use.
        w_cam_idx, w_pt_idx: (W,) camera and wand point (``2 f + k``) of each observation,
            sorted by frame.
        w_uv_px: (W, 2) observed wand-marker centroids.
    """

    terms: CostTerms
    camera_names: tuple[str, ...]
    image_size_px: IntArray
    cam_params0: Array
    free: IntArray
    markers_true_w_mm: Array
    marker_used: BoolArray
    s_cam_idx: IntArray
    s_pt_idx: IntArray
    s_uv_px: Array
    pair_idx: IntArray
    pair_true_mm: Array
    angle_idx: IntArray
    angle_true_rad: Array
    wand_length_mm: float
    frame: IntArray
    w_cam_idx: IntArray
    w_pt_idx: IntArray
    w_uv_px: Array

    def __post_init__(self) -> None:
        for name in (
            'image_size_px',
            'cam_params0',
            'free',
            'markers_true_w_mm',
            'marker_used',
            's_cam_idx',
            's_pt_idx',
            's_uv_px',
            'pair_idx',
            'pair_true_mm',
            'angle_idx',
            'angle_true_rad',
            'frame',
            'w_cam_idx',
            'w_pt_idx',
            'w_uv_px',
        ):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_cameras(self) -> int:
        """C."""
        return len(self.camera_names)

    @property
    def n_free(self) -> int:
        """Free parameters per camera."""
        return int(self.free.size)

    @property
    def n_camera_params(self) -> int:
        """``C * n_free``: the camera part of ``x``."""
        return self.n_cameras * self.n_free

    @property
    def n_frames(self) -> int:
        """F, wand frames in use."""
        return int(self.frame.size)

    @property
    def n_params(self) -> int:
        """Length of ``x``: cameras then ``2 F`` wand points."""
        return self.n_camera_params + 6 * self.n_frames

    @property
    def has_static(self) -> bool:
        """True when a static term is selected."""
        return bool(self.terms & CostTerms.STATIC)

    def with_terms(self, terms: CostTerms) -> CostProblem:
        """The same data with another selection of terms."""
        if not terms:
            raise ConfigError('cost terms: at least one term is needed')
        values = {name: getattr(self, name) for name in self.__dataclass_fields__}
        values['terms'] = terms
        return CostProblem(**values)


# ---------------------------------------------------------------------------------------
# camera parameters <-> rig


def camera_params_from_rig(rig: Rig) -> Array:
    """(C, 16) parameters of every camera in :data:`CAMERA_PARAMS` order."""
    out = np.zeros((len(rig), _N_CAM))
    for c, cam in enumerate(rig.cameras):
        K = cam.K
        out[c, INTRINSICS] = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]]
        out[c, DISTORTION] = cam.dist
        out[c, ROTATION] = rvec_from_rotation(cam.R_cw)
        out[c, TRANSLATION] = cam.t_cw_mm
    return out


def rig_from_params(cam_params: Array, template: Rig) -> Rig:
    """A rig with the names and image sizes of ``template`` and the given (C, 16) parameters.

    Raises:
        CalibrationError: the parameters do not form a valid camera (e.g. fx <= 0).
    """
    cams = []
    for c, tmpl in enumerate(template.cameras):
        p = cam_params[c]
        K = np.array([[p[0], p[4], p[2]], [0.0, p[1], p[3]], [0.0, 0.0, 1.0]])
        try:
            cams.append(
                Camera(
                    tmpl.name,
                    tmpl.width_px,
                    tmpl.height_px,
                    K,
                    p[DISTORTION],
                    rotation_from_rvec(p[ROTATION]),
                    p[TRANSLATION],
                )
            )
        except ConfigError as err:
            raise CalibrationError(
                f'camera {tmpl.name!r}: refined model is invalid: {err}'
            ) from err
    return Rig(tuple(cams))


def full_camera_params(x: Array, problem: CostProblem) -> Array:
    """(C, 16) camera parameters: the free ones from ``x``, the fixed ones from the start."""
    cp = np.array(problem.cam_params0, dtype=np.float64)
    cp[:, problem.free] = x[: problem.n_camera_params].reshape(problem.n_cameras, problem.n_free)
    return cp


def initial_vector(problem: CostProblem, wand_points_w_mm: Array) -> Array:
    """``x`` from the initial cameras and (2F, 3) initial wand points."""
    cams = problem.cam_params0[:, problem.free].reshape(-1)
    return np.concatenate([cams, np.asarray(wand_points_w_mm, dtype=np.float64).reshape(-1)])
