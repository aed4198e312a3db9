"""Calibration from the wand alone: linear start, AIRLS on the wand terms, re-match, gauge.

:func:`calibrate_wand_only` is the pipeline of ``mocap-calib calibrate --wand W.csv
--wand-length L`` without a static object: the start of
:mod:`mocap_calib.core.wand.start`, then the project's refinement
(:func:`mocap_calib.core.refine.optimize.refine`, AIRLS and the maximum-likelihood step) on the
wand terms of the comprehensive cost (eq. 15 and the wand reprojection), twice:

1. on the labelled two-blob frames of the start (at most ``first_frames``, evenly spaced:
   the start ignores distortion and the refined rig is needed to match the rest);
2. on the whole take matched by the matcher through that rig (frames with ghosts or a
   dropout included), from the rig of step 1.

Without a static object the wand terms fix the scale (the wand length) but not the
world frame: the result is expressed in the first camera's optical frame
(:data:`WORLD_FRAME_CAMERA`), recorded in ``calibration.yaml`` as ``world_frame``. A
static frame seen later can set the world frame by a similarity
(:func:`mocap_calib.core.wand.world.align_to_static`) without changing the rig's shape.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from mocap_calib.core.checks import check_field_types
from mocap_calib.core.errors import CalibrationError, ConfigError, ObservationError
from mocap_calib.core.gates import GateConfig, GateReport, evaluate_gates
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.geometry.frames import WORLD_FRAME_CAMERA
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.labelled import match_wand_take
from mocap_calib.core.matching.relative import matcher_for_wand
from mocap_calib.core.observations import Observations
from mocap_calib.core.refine.fixing import PARAMETER_GROUPS, FixSpec
from mocap_calib.core.refine.in_mm import refine_in_unit, refit_in_unit
from mocap_calib.core.refine.optimize import CameraBounds, RefineConfig, RefineResult
from mocap_calib.core.refine.parameters import CameraModel, CostTerms
from mocap_calib.core.rematch import RematchConfig, static_blob_rows
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.core.wand.start import WandInit, WandInitConfig, initial_rig_from_wand
from mocap_calib.core.wand.world import camera_frame_gauge, keep_world_of, transform_rig

__all__ = [
    'WORLD_FRAME_CAMERA',
    'WandOnlyConfig',
    'WandOnlyResult',
    'empty_static_samples',
    'wand_matcher_config',
    'refine_on_wand',
    'calibrate_wand_only',
    'RigRefinement',
    'refine_from_rig',
]

_log = logging.getLogger(__name__)

_REMATCH = RematchConfig()


@dataclass(frozen=True, slots=True, kw_only=True)
class WandOnlyConfig:
    """Settings of :func:`calibrate_wand_only`.

    Attributes:
        init: the linear start.
        refine: the refinement (its ``terms`` are replaced by the wand terms).
        gates: the quality gates of the result.
        first_frames: labelled frames of the first refinement.
        rematch: match the whole take through the first refined rig and refine again.
        epipolar_gate_px: the re-match's epipolar and reprojection gates, px (the
            first refined rig is good to about the noise).
        static_share, static_radius_px: blobs within ``static_radius_px`` of a pixel that
            holds a blob in at least ``static_share`` of the frames (a static reflection,
            a lamp) are left out before the start
            (:func:`~mocap_calib.core.rematch.static_blob_rows`, as the re-matching
            does): one reflection in a camera would otherwise make every one of its views
            three blobs, and the start uses the views with exactly two. 0 = keep them.
    """

    init: WandInitConfig = field(default_factory=WandInitConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    gates: GateConfig = field(default_factory=GateConfig)
    first_frames: int = 500
    rematch: bool = True
    epipolar_gate_px: float = 3.0
    static_share: float = _REMATCH.static_share
    static_radius_px: float = _REMATCH.static_radius_px

    def __post_init__(self) -> None:
        check_field_types(self, 'wand parameter')
        if not (math.isfinite(self.static_share) and 0 <= self.static_share <= 1):
            raise ConfigError(f'static_share must be in [0, 1], got {self.static_share}')
        if not (math.isfinite(self.static_radius_px) and self.static_radius_px > 0):
            raise ConfigError(f'static_radius_px must be > 0, got {self.static_radius_px}')
        if not (isinstance(self.first_frames, int) and self.first_frames >= 20):
            raise ConfigError(f'first_frames must be an integer >= 20, got {self.first_frames}')
        if not (math.isfinite(self.epipolar_gate_px) and self.epipolar_gate_px > 0):
            raise ConfigError(f'epipolar_gate_px must be > 0, got {self.epipolar_gate_px}')


@dataclass(frozen=True, slots=True)
class WandOnlyResult:
    """A wand-only calibration.

    Attributes:
        rig: the refined rig, in the frame of camera ``world_camera``.
        world_camera: the camera whose optical frame is the world.
        init: the linear start (None when started from a given rig).
        wand: the wand samples of the last refinement.
        refined: the last refinement.
        gates: the quality gates on ``wand``.
        timings_s: wall time per stage.
    """

    rig: Rig
    world_camera: str
    init: WandInit | None
    wand: WandSamples
    refined: RefineResult
    gates: GateReport
    timings_s: dict[str, float]

    @property
    def published(self) -> bool:
        """True when every quality gate passed."""
        return self.gates.passed

    @property
    def world_frame(self) -> dict[str, str]:
        """The ``world_frame`` entry of ``calibration.yaml``."""
        return {
            'kind': WORLD_FRAME_CAMERA,
            'camera': self.world_camera,
            'description': f'optical frame of camera {self.world_camera!r} (x right, y down, '
            f'z forward, origin at its centre), {self.gates.unit}',
        }


def empty_static_samples(names: tuple[str, ...]) -> StaticSamples:
    """Static samples that see nothing (the refinement then has only wand terms)."""
    m = THREE_AXIS_FRAME.n_markers
    c = len(names)
    return StaticSamples(
        names,
        np.zeros((c, m, 2)),
        np.zeros((c, m), bool),
        np.zeros((c, m)),
        np.zeros(c, np.int64),
    )


def wand_matcher_config(
    wand_length_mm: float, gate_px: float, *, unit_mm: float = 1.0
) -> MatcherConfig:
    """Matcher settings for a good rig and a wand of ``wand_length_mm``.

    The 3D gates scale with the wand (length tolerance 10 %, duplicate radius 12 %, track
    gate 40 %, growth 4 % per frame: 25, 30, 100 and 10 mm for the paper's 250 mm
    wand), the pixel gates are ``gate_px``; the minimum depth is 40 % of the wand, at
    most 100 mm (lengths in the capture's unit, ``unit_mm`` mm long).
    """
    L = float(wand_length_mm)
    return MatcherConfig(
        wand_length_mm=L,
        wand_length_tol_mm=0.1 * L,
        epipolar_gate_px=gate_px,
        reprojection_gate_px=gate_px,
        fallback_gate_px=2.0 * gate_px,
        duplicate_radius_mm=0.12 * L,
        track_gate_mm=0.4 * L,
        track_gate_growth_mm=0.04 * L,
        min_depth_mm=min(100.0 / unit_mm, 0.4 * L),
        min_views_birth=2,
    )


def _bounds_for(rig: Rig, base: CameraBounds, unit_mm: float = 1.0) -> CameraBounds:
    """The camera box (mm), its translation part at least a quarter of the rig's size
    (the rig in a unit ``unit_mm`` mm long)."""
    size_mm = max(float(np.linalg.norm(c.t_cw_mm)) for c in rig.cameras) * unit_mm
    return replace(base, translation_mm=max(base.translation_mm, 0.25 * size_mm))


def _wand_refit(
    start: Rig, wand_length_mm: float, config: RefineConfig, unit_mm: float
) -> Callable[[WandSamples], Rig]:
    """:func:`refine_on_wand` from ``start`` as a function of the wand samples: the gates'
    refit (:func:`~mocap_calib.core.stability.camera_motion`)."""

    def refit(wand: WandSamples) -> Rig:
        return refine_on_wand(start, wand, wand_length_mm, config, unit_mm=unit_mm).rig

    return refit


def refine_on_wand(
    initial: Rig,
    wand: WandSamples,
    wand_length_mm: float,
    config: RefineConfig,
    *,
    unit_mm: float = 1.0,
) -> RefineResult:
    """AIRLS (or ``config``'s method settings) on the wand terms alone from ``initial``.

    The terms are eq. 15 and the wand reprojection; the Tikhonov rows toward ``initial``
    (``config.ridge``) pin the rigid gauge those terms leave free. ``unit_mm``: the
    length of the capture's unit (rig, wand), mm: solved in mm
    (:func:`~mocap_calib.core.refine.in_mm.refine_in_unit`).
    """
    # the Tikhonov scale of a translation is the camera's distance from the origin
    # (ridge_scales): the origin goes to the wand points' centroid, the result back
    f_count = len(wand)
    X, ok = triangulate(
        initial.cameras,
        wand.uv_px.reshape(f_count * 2, len(initial), 2),
        wand.mask.reshape(f_count * 2, len(initial)),
    )
    if not np.any(ok):
        raise CalibrationError('wand: no wand point is seen by >= 2 cameras')
    centre = np.mean(X[ok], axis=0)
    start = transform_rig(initial, 1.0, np.eye(3), -centre)
    bounds = _bounds_for(start, config.bounds, unit_mm)
    cfg = replace(config, terms=CostTerms.DYNAMIC, bounds=bounds)
    out = refine_in_unit(
        start,
        empty_static_samples(initial.names),
        wand,
        THREE_AXIS_FRAME,
        wand_length_mm,
        unit_mm=unit_mm,
        method='airls',
        config=cfg,
    )
    return replace(out, rig=transform_rig(out.rig, 1.0, np.eye(3), centre))


def _even(samples: WandSamples, limit: int) -> WandSamples:
    if len(samples) <= limit:
        return samples
    rows = np.unique(np.linspace(0, len(samples) - 1, limit).round().astype(np.int64))
    return samples.take(rows)


def calibrate_wand_only(
    obs: Observations,
    image_sizes_px: list[tuple[int, int]],
    wand_length_mm: float,
    rng: np.random.Generator,
    *,
    config: WandOnlyConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> WandOnlyResult:
    """Calibrate a rig from an unlabelled wand take alone (module docstring).

    Args:
        obs: the wand take's blobs (unlabelled; a ``label`` column is not needed).
        image_sizes_px: (width, height) per camera of ``obs``.
        wand_length_mm: the wand's centre distance, > 0.
        rng: the start's RANSAC samples.
        config: settings.
        progress: called with a short line per stage.

    Raises:
        ObservationError, ConfigError, CalibrationError: as
            :func:`~mocap_calib.core.wand.start.initial_rig_from_wand` (one camera, a
            disconnected camera, a wand length <= 0), or a refinement that fails.
    """
    cfg = config if config is not None else WandOnlyConfig()
    say = progress or (lambda _msg: None)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    still = static_blob_rows(obs, share=cfg.static_share, radius_px=cfg.static_radius_px)
    if np.any(still):
        per_cam = np.bincount(obs.cam_idx[still], minlength=len(obs.camera_names))
        say(
            f'{int(still.sum())} static blobs left out (reflections: '
            + ', '.join(f'{n} {k}' for n, k in zip(obs.camera_names, per_cam, strict=True) if k)
            + ')'
        )
        obs = obs.take(~still)
    init = initial_rig_from_wand(
        obs, image_sizes_px, wand_length_mm, rng, config=cfg.init, progress=say
    )
    timings['start'] = time.perf_counter() - t0
    t = time.perf_counter()
    first = _even(init.samples, cfg.first_frames)
    say(f'refinement 1: airls on {len(first)} labelled frames')
    unit_mm = cfg.gates.unit_mm
    refined = refine_on_wand(init.rig, first, wand_length_mm, cfg.refine, unit_mm=unit_mm)
    wand = first
    timings['refinement_1'] = time.perf_counter() - t
    if cfg.rematch:
        t = time.perf_counter()
        say(f'matching {int(np.unique(obs.frame).size)} frames through the refined rig')
        matched = match_wand_take(
            refined.rig,
            obs,
            wand_matcher_config(wand_length_mm, cfg.epipolar_gate_px, unit_mm=unit_mm),
        )
        if matched.wand is None:  # pragma: no cover - expected_markers is 2
            raise CalibrationError('wand: the matcher returned no wand samples')
        wand = matched.wand.take(matched.wand.valid)
        timings['matching'] = time.perf_counter() - t
        t = time.perf_counter()
        say(f'refinement 2: airls on {len(wand)} matched frames')
        refined = refine_on_wand(refined.rig, wand, wand_length_mm, cfg.refine, unit_mm=unit_mm)
        timings['refinement_2'] = time.perf_counter() - t
    rig = camera_frame_gauge(refined.rig, 0)
    refit = _wand_refit(refined.rig, wand_length_mm, cfg.refine, unit_mm)
    gates = evaluate_gates(rig, wand, wand_length_mm, cfg.gates, refit=refit)
    timings['total'] = time.perf_counter() - t0
    _log.info('wand-only: %s', gates.summary())
    return WandOnlyResult(
        rig=rig,
        world_camera=rig.names[0],
        init=init,
        wand=wand,
        refined=refined,
        gates=gates,
        timings_s=timings,
    )


@dataclass(frozen=True, slots=True)
class RigRefinement:
    """A given rig refined on a wand take (``calibrate --initial RIG.yaml --wand ...``).

    Attributes:
        rig: the refined rig.
        wand: the matched wand samples it was refined on.
        refined: the refinement.
        gates: the quality gates.
        world: how the world frame was kept: ``static`` (the rig's stored static samples
            are in the cost), ``fixed`` (a fixed camera pose holds it) or ``initial``
            (rigid fit of the camera poses onto the initial rig's).
    """

    rig: Rig
    wand: WandSamples
    refined: RefineResult
    gates: GateReport
    world: str

    @property
    def published(self) -> bool:
        """True when every quality gate passed."""
        return self.gates.passed


def refine_from_rig(
    initial: Rig,
    obs: Observations,
    wand_length_mm: float,
    *,
    fix: FixSpec | None = None,
    static: tuple[StaticSamples, StaticObject] | None = None,
    config: RefineConfig | None = None,
    gates: GateConfig | None = None,
    matcher: MatcherConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> RigRefinement:
    """Refine a given rig on a wand take: the offline twin of the calibrator's refine mode.

    The take is matched through ``initial`` (``matcher``, default: the matcher's defaults
    with the wand-length gate, its 3D gates relative to the wand as everywhere), then
    AIRLS runs from ``initial`` as it is (no conditioning of the start) with the
    parameters of ``fix`` held: with ``static`` (the static samples a calibration stored
    and their object) on the comprehensive cost, as the calibrator node's refine mode
    does; without, on the wand terms, the world frame kept by a fixed camera pose or else
    by :func:`~mocap_calib.core.wand.world.keep_world_of`.

    Raises:
        ConfigError: a wand length <= 0, a fix naming a camera not in the rig.
        ObservationError: observation cameras that differ from the rig's.
        CalibrationError: no usable wand frame, or the refinement failed.
    """
    say = progress or (lambda _msg: None)
    if not (math.isfinite(wand_length_mm) and wand_length_mm > 0):
        raise ConfigError(f'wand length must be > 0, got {wand_length_mm:g}')
    if obs.camera_names != initial.names:
        raise ObservationError(
            f'wand cameras {list(obs.camera_names)} differ from the initial rig '
            f'{list(initial.names)}'
        )
    spec = fix if fix is not None else FixSpec()
    unknown = sorted({c for c, _ in spec.per_camera} - set(initial.names))
    if unknown:
        raise ConfigError(f'fix: cameras {unknown} are not in the rig {list(initial.names)}')
    base = config if config is not None else RefineConfig()
    cfg = replace(
        base,
        condition_start=False,
        camera_model=CameraModel(fixed=base.camera_model.fixed | spec.everywhere),
        fixed_per_camera=base.fixed_per_camera | spec.per_camera,
    )
    gate_cfg = gates if gates is not None else GateConfig()
    m_cfg = (
        matcher
        if matcher is not None
        else matcher_for_wand(wand_length_mm, base=MatcherConfig(wand_length_mm=wand_length_mm))
    )
    say(f'matching {int(np.unique(obs.frame).size)} wand frames through the initial rig')
    matched = match_wand_take(initial, obs, m_cfg)
    if matched.wand is None:  # pragma: no cover - expected_markers is 2 by default
        raise ConfigError('wand: the matcher must expect 2 markers for a wand take')
    wand = matched.wand.take(matched.wand.valid)
    if len(wand) == 0:
        raise CalibrationError('wand: no frame has both markers seen by >= 2 cameras')
    say(f'refinement: airls on {len(wand)} wand frames, fixed: {spec.describe()}')
    if static is not None:
        samples, obj = static
        refined = refine_in_unit(
            initial, samples, wand, obj, wand_length_mm,
            unit_mm=gate_cfg.unit_mm, method='airls', config=cfg,
        )  # fmt: skip
        rig = refined.rig
        world = 'static'
        refit = refit_in_unit(
            initial, samples, obj, wand_length_mm,
            unit_mm=gate_cfg.unit_mm, method='airls', config=cfg,
        )  # fmt: skip
        report = evaluate_gates(
            rig, wand, wand_length_mm, gate_cfg, static=samples, obj=obj, refit=refit
        )
    else:
        refined = refine_on_wand(initial, wand, wand_length_mm, cfg, unit_mm=gate_cfg.unit_mm)
        pose = set(PARAMETER_GROUPS['pose'])
        pinned = pose <= spec.everywhere or any(
            pose <= {p for c, p in spec.per_camera if c == name} for name in initial.names
        )
        rig = refined.rig if pinned else keep_world_of(refined.rig, initial)
        world = 'fixed' if pinned else 'initial'
        refit = _wand_refit(initial, wand_length_mm, cfg, gate_cfg.unit_mm)
        report = evaluate_gates(rig, wand, wand_length_mm, gate_cfg, refit=refit)
    return RigRefinement(rig=rig, wand=wand, refined=refined, gates=report, world=world)
