"""Settings of the refinement: the methods, the camera-model bounds, :class:`RefineConfig`.

Apart from the solvers (:mod:`mocap_calib.core.refine.optimize`, whose module docstring
tables the methods) so that a config file, a node's parameters and the CLI name them
without loading the optimiser.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Literal, get_args

from mocap_calib.core.checks import Span, check_field_types, check_ranges, is_real
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.refine.airls import AIRLSConfig
from mocap_calib.core.refine.lm import LMConfig
from mocap_calib.core.refine.parameters import CAMERA_PARAMS, DISTORTION, CameraModel, CostTerms

__all__ = ['METHODS', 'Method', 'CameraBounds', 'RefineConfig', 'DISTORTION_COEFFICIENTS']

Method = Literal['airls', 'airls-projection', 'lm', 'sba', 'reproj-wand', '3d-wand', 'dlt']
"""A refinement method (the table in the module docstring)."""
METHODS: tuple[Method, ...] = get_args(Method)
"""Every :data:`Method`, in the order of the module docstring's table."""
DISTORTION_COEFFICIENTS: tuple[str, ...] = CAMERA_PARAMS[DISTORTION]
"""The plumb_bob coefficients a distortion prior may name: k1, k2, p1, p2, k3."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraBounds:
    """Box bounds of the camera model around the initial estimate.

    Attributes:
        focal_factor: fx, fy within ``[f0 / k, f0 * k]``.
        principal_fraction: cx (cy) within ``+- fraction * width (height)`` of the initial.
        skew_fraction: skew within ``+- fraction * f0``.
        radial: k1, k2, k3 within ``+- radial``.
        tangential: p1, p2 within ``+- tangential``.
        rotation_rad: each rotation-vector component within ``+-`` of the initial.
        translation_mm: each translation component within ``+-`` of the initial.
    """

    focal_factor: float = 2.0
    principal_fraction: float = 0.25
    skew_fraction: float = 0.05
    radial: float = 1.0
    tangential: float = 0.05
    rotation_rad: float = 0.5
    translation_mm: float = 500.0

    def __post_init__(self) -> None:
        if not self.focal_factor > 1.0:
            raise ConfigError(f'bounds.focal_factor must be > 1, got {self.focal_factor}')
        check_ranges(
            self,
            {f.name: Span(low=0, low_open=True) for f in fields(self)},
            'bounds.{name} must be finite and {span}, got {value}',
        )


def _section(data: Mapping[str, object], key: str) -> Mapping[str, object]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigError(f'refine.{key} must be a mapping, got {value!r}')
    return value


def _from_section(cls: type, data: Mapping[str, object], prefix: str) -> object:
    allowed = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f'{prefix}: unknown keys {unknown}; allowed: {sorted(allowed)}')
    try:
        return cls(**data)
    except TypeError as err:
        raise ConfigError(f'{prefix}: {err}') from err
    except ConfigError as err:
        raise ConfigError(f'{prefix}: {err}') from None


@dataclass(frozen=True, slots=True, kw_only=True)
class RefineConfig:
    """Settings of :func:`refine`, validated once.

    Attributes:
        terms: cost terms; None = the method's own (see the module table).
        camera_model: which camera parameters are free.
        bounds: the camera model's box.
        ridge: Tikhonov weight toward the initial estimate, on the relative change of each
            camera parameter (:func:`ridge_scales`); 0 disables it. AIRLS methods only.
        airls: the reweighting loop (paper: tol 1e-6 on the total error).
        lm: Levenberg-Marquardt of the non-reweighted methods.
        projection_bound: +- bound on the P entries of ``airls-projection`` (paper: 10).
        min_wand_frames: fewer usable wand frames are refused (CalibrationError).
        condition_start: start the camera-model methods from
            :func:`condition_initial_rig` (principal point at the image centre, zero
            skew if fixed, PnP pose) instead of the raw DLT rig.
        polish: ``airls`` ends with the maximum-likelihood step of the module docstring
            (False = the paper's AIRLS result as it converged).
        outlier_factor: in that step, an error above this many times its term's median
            is left out (6: a Gaussian 1D error beyond ~4 sigma, a 2D one beyond ~5).
        polish_handover_tol: with ``polish``, AIRLS stops once the total error changes by
            at most this fraction (instead of ``airls.tol``): by then the weights have
            settled, and the maximum-likelihood step re-solves from there (measured with
            ``bench/bench_optimize.py``: the validation errors equal to 1e-4 relative,
            about half the reweightings). 3e-4 rather than 1e-4: one reweighting fewer on
            every rig (paper4 seed 1: 6 instead of 7, the seventh moved the total error
            by 4e-5) with the validation errors of seeds 1-5 equal to four digits.
        max_wand_frames: the wand frames a refinement may use at most: its memory grows
            linearly with them (issue 16: a 520 k-frame take grew AIRLS to 5.9 GB, ~11 kB
            a frame). The pipeline subsamples a larger take evenly (every k-th frame, the
            same frames every run) and says so in the gates' warnings and the log; the
            paper uses ~1000.
        fixed_per_camera: ``(camera, parameter)`` pairs held at their initial value for
            one camera only (``camera_model.fixed`` holds a parameter for every camera);
            e.g. a camera's pose, which also fixes a wand-only cost's gauge. ``airls`` and
            ``lm`` only (:mod:`mocap_calib.core.refine.fixing` parses ``--fix``).
        distortion_prior_sd: ``(coefficient, sd)`` pairs: a Gaussian prior on each named
            plumb_bob coefficient (:data:`DISTORTION_COEFFICIENTS`, dimensionless) of every
            camera, centred on the initial rig's value (the static stage's DLT rig: 0;
            a given ``--initial`` rig's own), in ``airls``'s maximum-likelihood step: one
            row ``(k - k_initial) / sd`` per camera beside the noise-whitened residuals,
            so the step minimises the negative log-posterior instead of the likelihood of
            the comprehensive cost (eq. 10-16 and the wand reprojection, each term over
            its noise). Empty: no prior (the pure maximum likelihood). Default ``k2``
            0.1: a wand that stays near a camera's image centre (ring8 good-16: within
            0.16 focal lengths of cam1's) leaves the r^4 term almost unobserved and k2
            ran to its box bound (-1, truth 0.09), 1.22x the noise floor at 1000 frames
            against the reference BA's 1.05; with the prior 1.03 (README, Quality gates).
            Where the samples reach out, the data outweigh it: an image point at
            normalised radius r tells ``(f r^5 / sigma)^2`` about k2 against the prior's
            ``1 / sd^2`` = 100; at f 1000 px and 0.1 px noise that is ~600 at r 0.3 (a
            few such points decide k2) and ~1 at r 0.16 (hundreds leave it near its
            prior). Not in AIRLS itself (the ridge is its prior) nor in the other
            methods (``lm``, the reference BA, has none).
        frame_tolerance_mm: the static frame's markers are where its definition says to
            within this SD per coordinate (mm; a frame's build or survey tolerance): in
            ``airls``'s maximum-likelihood step the static 3D-coordinate, distance and
            angle errors (eq. 10-13) are whitened by ``sqrt(sigma^2 + var_i)`` instead of
            their noise ``sigma`` alone, ``var_i`` the first-order variance a marker error
            of this SD gives error i: ``tol^2`` per coordinate of eq. 10, ``2 tol^2`` per
            distance of eq. 11, ``tol^2 sum_m |d theta_i / d X_m|^2`` per angle of eq. 13
            (in deg^2). 0 (the default): the frame is exact, weighted by its noise only.
            The static reprojection (eq. 14) and the wand terms do not depend on it.
    """

    terms: CostTerms | None = None
    camera_model: CameraModel = field(default_factory=CameraModel)
    bounds: CameraBounds = field(default_factory=CameraBounds)
    ridge: float = 1.0
    airls: AIRLSConfig = field(default_factory=AIRLSConfig)
    lm: LMConfig = field(default_factory=lambda: LMConfig(max_iterations=100, ftol=1e-8))
    projection_bound: float = 10.0
    min_wand_frames: int = 20
    condition_start: bool = True
    polish: bool = True
    outlier_factor: float = 6.0
    polish_handover_tol: float = 3e-4
    max_wand_frames: int = 50_000
    fixed_per_camera: frozenset[tuple[str, str]] = frozenset()
    distortion_prior_sd: tuple[tuple[str, float], ...] = (('k2', 0.1),)
    frame_tolerance_mm: float = 0.0

    def __post_init__(self) -> None:
        check_field_types(self, 'refine parameter')
        self._check_prior()
        object.__setattr__(self, 'fixed_per_camera', frozenset(self.fixed_per_camera))
        bad = sorted(p for _, p in self.fixed_per_camera if p not in CAMERA_PARAMS)
        if bad:
            raise ConfigError(
                f'refine.fixed_per_camera: unknown parameters {bad}; choose from '
                f'{list(CAMERA_PARAMS)}'
            )
        check_ranges(
            self,
            {'ridge': Span(low=0), 'frame_tolerance_mm': Span(low=0)},
            'refine.{name} must be finite and {span}, got {value}',
        )
        check_ranges(
            self,
            {'projection_bound': Span(low=0, low_open=True)},
            'refine.{name} must be {span}, got {value}',
        )
        check_ranges(
            self,
            {
                'outlier_factor': Span(low=1, low_open=True),
                'polish_handover_tol': Span(0, 1, high_open=True),
            },
            'refine.{name} must be a number {span}, got {value!r}',
        )
        if self.max_wand_frames < self.min_wand_frames:
            raise ConfigError(
                f'refine.max_wand_frames must be >= min_wand_frames {self.min_wand_frames}, '
                f'got {self.max_wand_frames}'
            )
        if self.min_wand_frames < 1:
            raise ConfigError(f'refine.min_wand_frames must be >= 1, got {self.min_wand_frames}')
        if self.terms is not None and not self.terms:
            raise ConfigError('refine.terms: at least one term is needed')

    def _check_prior(self) -> None:
        names = [k for k, _ in self.distortion_prior_sd]
        bad = sorted(set(names) - set(DISTORTION_COEFFICIENTS))
        if bad:
            raise ConfigError(
                f'refine.distortion_prior_sd: unknown coefficients {bad}; choose from '
                f'{list(DISTORTION_COEFFICIENTS)}'
            )
        twice = sorted({k for k in names if names.count(k) > 1})
        if twice:
            raise ConfigError(f'refine.distortion_prior_sd: {twice} given more than once')
        for k, sd in self.distortion_prior_sd:
            if not (math.isfinite(sd) and sd > 0):
                raise ConfigError(
                    f'refine.distortion_prior_sd.{k} must be a finite number > 0, got {sd!r}'
                )
        object.__setattr__(
            self,
            'distortion_prior_sd',
            tuple((k, float(sd)) for k, sd in sorted(self.distortion_prior_sd)),
        )

    @classmethod
    def from_mapping(cls, data: Mapping[str, object]) -> RefineConfig:
        """From a parsed YAML mapping; unknown keys at any level raise ConfigError.

        Keys: ``terms`` (list of names, e.g. ``[three_d, wand_length, wand_reprojection]``),
        ``camera_model`` (``fixed: [...]``), ``bounds``, ``ridge``, ``airls``
        (``max_iterations, tol, weight_tol, balance, inner_max_iterations`` and ``lm``),
        ``lm``, ``projection_bound``, ``min_wand_frames``, ``condition_start``,
        ``polish``, ``outlier_factor``, ``polish_handover_tol``, ``fixed_per_camera``
        (``{cam0: [rx, ry, ...]}``), ``distortion_prior_sd`` (``{k2: 0.1}``; ``{}`` or
        null: none), ``frame_tolerance_mm`` (mm per coordinate, >= 0).
        """
        allowed = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ConfigError(f'refine: unknown keys {unknown}; allowed: {sorted(allowed)}')
        kwargs: dict[str, object] = {}
        if 'terms' in data and data['terms'] is not None:
            raw = data['terms']
            if isinstance(raw, str) or not isinstance(raw, (list, tuple)):
                raise ConfigError(f'refine.terms must be a list of term names, got {raw!r}')
            kwargs['terms'] = CostTerms.from_names(str(t) for t in raw)
        if 'camera_model' in data:
            kwargs['camera_model'] = CameraModel.from_mapping(_section(data, 'camera_model'))
        if 'bounds' in data:
            kwargs['bounds'] = _from_section(
                CameraBounds, _section(data, 'bounds'), 'refine.bounds'
            )
        if 'lm' in data:
            kwargs['lm'] = _from_section(LMConfig, _section(data, 'lm'), 'refine.lm')
        if 'airls' in data:
            sec = dict(_section(data, 'airls'))
            if 'lm' in sec:
                inner = sec['lm']
                if not isinstance(inner, Mapping):
                    raise ConfigError(f'refine.airls.lm must be a mapping, got {inner!r}')
                sec['lm'] = _from_section(LMConfig, inner, 'refine.airls.lm')
            kwargs['airls'] = _from_section(AIRLSConfig, sec, 'refine.airls')
        for key in (
            'ridge',
            'projection_bound',
            'outlier_factor',
            'polish_handover_tol',
            'frame_tolerance_mm',
        ):
            if key in data:
                if not is_real(data[key]):
                    raise ConfigError(f'refine.{key} must be a number, got {data[key]!r}')
                kwargs[key] = float(data[key])  # type: ignore[arg-type]
        for key in ('condition_start', 'polish'):
            if key in data:
                v = data[key]
                if not isinstance(v, bool):
                    raise ConfigError(f'refine.{key} must be true or false, got {v!r}')
                kwargs[key] = v
        if 'fixed_per_camera' in data:
            raw = data['fixed_per_camera']
            if not isinstance(raw, Mapping) or not all(
                isinstance(v, (list, tuple)) for v in raw.values()
            ):
                raise ConfigError(
                    'refine.fixed_per_camera must map camera names to lists of parameters, '
                    f'got {raw!r}'
                )
            kwargs['fixed_per_camera'] = frozenset(
                (str(cam), str(p)) for cam, params in raw.items() for p in params
            )
        if 'distortion_prior_sd' in data:
            raw = data['distortion_prior_sd']
            raw = {} if raw is None else raw
            if not isinstance(raw, Mapping) or not all(is_real(v) for v in raw.values()):
                raise ConfigError(
                    'refine.distortion_prior_sd must map coefficients to standard deviations '
                    f'(e.g. {{k2: 0.1}}), got {raw!r}'
                )
            kwargs['distortion_prior_sd'] = tuple((str(k), float(v)) for k, v in raw.items())
        for key in ('min_wand_frames', 'max_wand_frames'):
            if key in data:
                v = data[key]
                if not isinstance(v, int) or isinstance(v, bool):
                    raise ConfigError(f'refine.{key} must be an integer, got {v!r}')
                kwargs[key] = v
        return cls(**kwargs)  # type: ignore[arg-type]
