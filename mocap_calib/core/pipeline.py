"""The offline pipeline: static frame -> matching -> refinement -> gates -> validation.

One function, :func:`calibrate_offline`, runs the paper's whole procedure on recorded
observations in-process (no DDS): the CLI, the bag path and the calibrator node's
optimisation step all call the same stages, so the live and offline paths give the same
calibration from the same data.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

from mocap_calib.core.checks import check_field_types
from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.gates import (
    GateConfig,
    GateReport,
    GateResult,
    check_wand_scale,
    evaluate_gates,
    evaluate_validation,
)
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.inliers import wand_points
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.labelled import match_wand_take
from mocap_calib.core.matching.relative import RelativeGates, matcher_for_wand
from mocap_calib.core.metrics import wand_length_errors
from mocap_calib.core.observations import Observations
from mocap_calib.core.order_stats import unique
from mocap_calib.core.refine.in_mm import refine_in_unit, refit_in_unit
from mocap_calib.core.refine.optimize import (
    METHODS,
    Method,
    RefineConfig,
    RefineResult,
    finish_refine,
)
from mocap_calib.core.rematch import (
    FirstMatching,
    MatchRefine,
    RematchConfig,
    frame_marker_pairs,
    frame_offsets_px,
    match_frame_off_frame,
    match_refine,
    static_blob_rows,
)
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static.calibrate import StaticCalibration, StaticConfig, calibrate_static
from mocap_calib.core.static_object import StaticObject
from mocap_calib.core.validation import ValidationResult, validate_take

__all__ = [
    'ALL_METHODS',
    'FRAME_OFFSET_SINCE',
    'PipelineConfig',
    'PipelineResult',
    'match_wand',
    'take_matcher',
    'refine_stage',
    'WandStage',
    'wand_stage',
    'select_wand_frames',
    'select_wand_take',
    'camera_alone_moved',
    'validation_stage',
    'calibrate_offline',
]

_log = logging.getLogger(__name__)

FRAME_OFFSET_SINCE = 'max_frame_offset_since_calibration_px'
"""The warning of a ``refine`` run whose frame markers in view moved since the stored
calibration (a camera or the frame moved): :func:`wand_stage`."""

FRAME_BLOB_RADIUS_PX = 4.0
"""A frame whose first matching paired two of the static frame's markers is matched
again without the blobs this close to the frame markers' projections (the static
stage's rig reprojects them within a pixel)."""

ALL_METHODS = METHODS
"""Every ``--method``: ``dlt`` (the static frame alone) and the refinement methods."""

Progress = Callable[[str], None]


@dataclass(frozen=True, slots=True, kw_only=True)
class PipelineConfig:
    """Every stage's settings.

    Attributes:
        method: ``dlt`` (static frame only) or a refinement method (default ``airls``).
        wand_length_mm: the calibration wand, mm; None (0 as a parameter) = the static
            object's detachable wand.
        static, matcher, refine, gates: the stages' configs (``matcher``: the first
            matching's gates, wide for the static stage's rig).
        rematch: match, refine, re-match (:mod:`mocap_calib.core.rematch`).
        validation_matcher: matching of validation takes with the refined rig (tight
            gates: the rig is good by then).
        match_gates: the matchers' 3D gates in wand lengths: every take is matched with
            gates scaled to its wand (:func:`take_matcher`), so a capture in any unit
            matches alike; None = the millimetre gates of ``matcher`` as they are.
        rate_hz: the capture's frame rate, for the gates that bound the motion between
            frames (None: 120 Hz, the paper's).
    """

    method: Method = 'airls'
    wand_length_mm: float | None = None
    static: StaticConfig = field(default_factory=StaticConfig)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    gates: GateConfig = field(default_factory=GateConfig)
    validation_matcher: MatcherConfig | None = None
    match_gates: RelativeGates | None = field(default_factory=RelativeGates)
    rate_hz: float | None = None
    rematch: RematchConfig = field(default_factory=RematchConfig)

    def __post_init__(self) -> None:
        if self.method not in ALL_METHODS:  # before the type check: its message lists them
            raise ConfigError(
                f'method: unknown {self.method!r}; choose one of {list(ALL_METHODS)}'
            )
        check_field_types(self, 'pipeline parameter')
        if self.wand_length_mm is not None and not 0 < self.wand_length_mm < 10_000:
            raise ConfigError(
                f'wand_length_mm must be in (0, 10000) mm, got {self.wand_length_mm}'
            )

    @classmethod
    def from_mapping(cls, data: Mapping[str, object]) -> PipelineConfig:
        """From parameters (a node's): ``wand_length_mm <= 0`` means None (ROS parameters
        cannot hold None); unknown keys are refused."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'pipeline: unknown keys {unknown}; allowed: {sorted(known)}')
        values = dict(data)
        length = values.get('wand_length_mm')
        if isinstance(length, int | float) and not isinstance(length, bool) and length <= 0:
            values['wand_length_mm'] = None
        return cls(**values)  # type: ignore[arg-type]

    def resolved_wand_length(self, obj: StaticObject) -> float:
        """The wand length to use, mm; ConfigError when neither is known."""
        if self.wand_length_mm is not None:
            return self.wand_length_mm
        if obj.wand_length_mm is None:
            raise ConfigError(
                f'static object {obj.name!r} has no wand_length_mm; give the wand length'
            )
        return obj.wand_length_mm


@dataclass(frozen=True, slots=True)
class PipelineResult:
    """Everything a calibration run produced.

    Attributes:
        rig: the final rig (the refined one, or the static one for ``dlt``).
        method: method run.
        static: the static stage.
        wand: matched calibration wand samples (None for ``dlt``).
        refined: the refinement (None for ``dlt``).
        gates: quality gates of the final rig (None for ``dlt``).
        validation: one result per validation take.
        timings_s: wall time per stage.
        matching: one line per matching of the wand take (match, refine, re-match).
        unit: the capture's length unit (``config.gates.unit``): that of the rig, the
            wand lengths and the length errors, which the statistics label ``mm``.
    """

    rig: Rig
    method: str
    static: StaticCalibration
    wand: WandSamples | None
    refined: RefineResult | None
    gates: GateReport | None
    validation: tuple[ValidationResult, ...]
    timings_s: dict[str, float]
    matching: tuple[str, ...] = ()
    unit: str = 'mm'

    @property
    def length_unit(self) -> str:
        """The capture's length unit: the gates' (they say it in the live session too),
        else :attr:`unit`."""
        return self.gates.unit if self.gates is not None else self.unit

    @property
    def published(self) -> bool:
        """True when the result may be published (``dlt`` has no gates to pass)."""
        return self.gates is None or self.gates.passed


def take_matcher(
    config: PipelineConfig,
    base: MatcherConfig,
    wand_length: float,
    *,
    length_gate: bool | None = None,
) -> MatcherConfig:
    """The matcher of one take: ``base`` with its 3D gates scaled to the take's wand.

    See :mod:`mocap_calib.core.matching.relative`; ``config.match_gates`` None keeps
    ``base``'s 3D gates as they are. ``length_gate`` True: the matcher knows the wand's
    length (tracks start at it, matched wands are gated on it).
    """
    if config.match_gates is None:
        if length_gate and base.expected_markers == 2:
            return replace(base, wand_length_mm=float(wand_length))
        return base
    return matcher_for_wand(
        wand_length,
        base=base,
        gates=config.match_gates,
        rate_hz=config.rate_hz,
        length_gate=length_gate,
    )


def match_wand(rig: Rig, obs: Observations, config: MatcherConfig, *, take: str) -> WandSamples:
    """Match a wand take into wand samples (measured observations only).

    A take whose every blob is labelled 0 or 1 (the two ends of a wand whose balls
    differ), or whose blob sizes tell the ends apart, is matched end by end
    (:func:`~mocap_calib.core.matching.labelled.match_wand_take`).
    """
    if obs.camera_names != rig.names:
        raise ConfigError(
            f'{take}: observation cameras {list(obs.camera_names)} differ from the rig '
            f'{list(rig.names)}'
        )
    result = match_wand_take(rig, obs, config)
    if result.wand is None:
        raise ConfigError(f'{take}: the matcher must expect 2 markers for a wand take')
    return result.wand


def refine_stage(
    initial: Rig,
    static_samples: StaticSamples,
    wand: WandSamples,
    obj: StaticObject,
    wand_length_mm: float,
    config: PipelineConfig,
) -> tuple[RefineResult, GateReport]:
    """Check the wand's scale, refine once on matched samples, evaluate the quality gates
    (no re-matching: :func:`wand_stage` matches, refines and re-matches).

    Raises:
        CalibrationError: the wand length does not fit the initial rig's scale (see
            :func:`~mocap_calib.core.gates.check_wand_scale`), or the refinement failed.
    """
    scale = check_wand_scale(initial, wand, wand_length_mm, config.gates)
    result = refine_in_unit(
        initial,
        static_samples,
        wand,
        obj,
        wand_length_mm,
        unit_mm=config.gates.unit_mm,
        method=config.method,
        config=config.refine,
    )
    report = evaluate_gates(
        result.rig, wand, wand_length_mm, config.gates, static=static_samples, obj=obj,
        refit=refit_in_unit(
            initial, static_samples, obj, wand_length_mm, unit_mm=config.gates.unit_mm,
            method=config.method, config=config.refine,
        ),
    )  # fmt: skip
    return result, _with_first(scale, report)


def _with_first(first: GateResult, report: GateReport) -> GateReport:
    return GateReport(
        (first, *report.results),
        report.coverage,
        report.samples,
        report.outliers,
        report.warnings,
        report.image_coverage,
        report.unit,
    )


@dataclass(frozen=True, slots=True)
class WandStage:
    """Outcome of :func:`wand_stage`: the last refinement, its gates, the samples it was
    refined on, and what the matchings did."""

    refined: RefineResult
    gates: GateReport
    wand: WandSamples
    rematch: MatchRefine[RefineResult]


def select_wand_frames(
    rig: Rig,
    obs: Observations,
    config: PipelineConfig,
    *,
    wand_length_mm: float,
    take: str = 'wand',
    obj: StaticObject | None = None,
) -> Observations:
    """The blobs of the frames a first matching with ``rig`` finds valid (both markers
    in >= 2 cameras) and, given the static object ``obj``, whose wand is not two of its
    markers lying in view (:func:`~mocap_calib.core.rematch.frame_marker_pairs`): the
    frames the live calibrator collects from the matcher node, so offline and live
    refine on the same frames (:func:`select_wand_take` without the rest).

    Raises:
        CalibrationError: no frame is valid.
    """
    return select_wand_take(rig, obs, config, wand_length_mm=wand_length_mm, take=take, obj=obj)[0]


def select_wand_take(
    rig: Rig,
    obs: Observations,
    config: PipelineConfig,
    *,
    wand_length_mm: float,
    take: str = 'wand',
    obj: StaticObject | None = None,
) -> tuple[Observations, Observations]:
    """The blobs of the frames :func:`select_wand_frames` keeps, and those of the rest:
    the frames in which the first matching found no valid wand, or only two markers of
    the frame lying in view (``wand_stage``'s ``unmatched``; live the frames the matcher
    node sent without a wand and those the calibrator refused as the frame).

    Raises:
        CalibrationError: no frame is valid.
    """
    kept, rest, _ = _select_wand_take(
        rig, obs, config, wand_length_mm=wand_length_mm, take=take, obj=obj
    )
    return kept, rest


def _select_wand_take(
    rig: Rig,
    obs: Observations,
    config: PipelineConfig,
    *,
    wand_length_mm: float,
    take: str,
    obj: StaticObject | None,
) -> tuple[Observations, Observations, FirstMatching]:
    """:func:`select_wand_take`, and its matching of ``obs`` (:func:`wand_stage` takes it
    as its first pass's when every blob was kept: a paper4 take's four matchings are three)."""
    matcher = take_matcher(config, config.matcher, wand_length_mm)
    first = match_wand(rig, obs, matcher, take=take)
    keep = first.valid.copy()
    points = None
    if obj is not None:
        radius = config.rematch.frame_pair_radius * wand_length_mm
        points = wand_points(rig, first)  # the first pass's check takes them too
        pairs = keep & frame_marker_pairs(
            rig, first, obj.markers_w_mm, radius_mm=radius, points_w_mm=points
        )
        if np.any(pairs):
            order = np.argsort(obs.frame, kind='stable')
            fo = obs.frame[order]
            for i in np.flatnonzero(pairs):
                f = first.frame[i]
                rows = order[np.searchsorted(fo, f) : np.searchsorted(fo, f, 'right')]
                keep[i] = (
                    match_frame_off_frame(
                        rig,
                        obs.take(np.isin(np.arange(len(obs)), rows)),
                        matcher,
                        obj.markers_w_mm,
                        radius_px=FRAME_BLOB_RADIUS_PX,
                        pair_radius_mm=radius,
                    )
                    is not None
                )
    frames = first.frame[keep]
    if frames.size == 0:
        raise CalibrationError(f'{take}: no frame has both markers seen by >= 2 cameras')
    kept = np.isin(obs.frame, frames)
    selected = obs.take(kept)
    return selected, obs.take(~kept), FirstMatching(rig, obs, matcher, first, points)


def _prefixed(
    report: Callable[[str, int, int], None], prefix: str
) -> Callable[[str, int, int], None]:
    """``report`` with ``prefix`` before every text."""

    def said(text: str, done: int, total: int) -> None:
        report(prefix + text, done, total)

    return said


def wand_stage(
    initial: Rig,
    static_samples: StaticSamples,
    wand_obs: Observations,
    obj: StaticObject,
    wand_length_mm: float,
    config: PipelineConfig,
    *,
    static_this_run: bool = True,
    progress: Callable[[str, int, int], None] | None = None,
    unmatched: Observations | None = None,
    first_matching: FirstMatching | None = None,
) -> WandStage:
    """Match, check the wand's scale, refine, re-match with the refined rig until the
    matches stop changing (:func:`~mocap_calib.core.rematch.match_refine`), then the
    quality gates on the last samples. The live calibrator and :func:`calibrate_offline`
    both call it on the raw blobs of the collected frames.

    ``progress``: ``progress(text, done, total)`` per pass of the solver of each
    refinement (:func:`~mocap_calib.core.refine.optimize.refine`), the text after
    ``refinement <n>: ``.

    ``static_this_run`` False (the live ``refine`` mode: ``static_samples`` are the stored
    ones of an earlier calibration): the frame's markers in view are compared with where
    that calibration saw them, and an offset is a warning (a camera or the frame moved
    since), not the ``max_frame_offset_px`` gate, which asks whether the frame moved
    between this run's static and wand takes.

    ``unmatched``: the raw blobs of the take's frames in which the first matching found
    no wand but the frame's markers or none (offline :func:`select_wand_take`, live the
    frames the matcher node sent without one and those refused as the frame); a frame of
    them that >= 3 cameras saw with >= 2 blobs and that gives no wand with the refined
    rig either is an outlier of ``max_outlier_share``
    (:func:`~mocap_calib.core.rematch.lost_frames`).

    ``first_matching``: the frame selection's matching (offline :func:`select_wand_take`), the
    first pass's when it matched these very blobs with ``initial`` and the same gates
    (:meth:`~mocap_calib.core.rematch.FirstMatching.answers`), so not matched again.

    Raises:
        ConfigError: the observations' cameras differ from the rig's.
        CalibrationError: the wand length does not fit the initial rig's scale, no frame
            is valid, or the refinement failed.
    """
    if wand_obs.camera_names != initial.names:
        raise ConfigError(
            f'wand: observation cameras {list(wand_obs.camera_names)} differ from the rig '
            f'{list(initial.names)}'
        )
    wand_obs, subsampled = limit_frames(wand_obs, config.refine.max_wand_frames)
    scale: list[GateResult] = []

    def first(w: WandSamples) -> None:
        points = _first_points(first_matching, initial, w)
        scale.append(
            check_wand_scale(initial, w, wand_length_mm, config.gates, points_w_mm=points)
        )

    done: list[RefineResult] = []

    def fit(w: WandSamples, ml_step: bool = True) -> RefineResult:
        said = None if progress is None else _prefixed(progress, f'refinement {len(done) + 1}: ')

        # Every refinement is of the static stage's rig: its ridge, bounds and prior are
        # centred there, so the result is a function of its samples. A later pass started
        # from the last refined rig as its initial rig drifted (the cost centred on it):
        # good-16 of bench_gates (ring8, 0.25 px) came out at 1.108x its floor where a
        # refinement from the start on the same samples gives 1.040x (the reference BA
        # 1.097x). A later pass's AIRLS starts warm where the last one's reweighting ended
        # (its samples differ in a few views): same cost, fewer reweightings. A pass whose
        # rig only re-matches the take leaves out the maximum-likelihood step (draft);
        # the pass whose samples stand is finished from its AIRLS state.
        out = refine_in_unit(
            initial, static_samples, w, obj, wand_length_mm, unit_mm=config.gates.unit_mm,
            method=config.method, config=config.refine, progress=said,
            warm_start=done[-1].warm if done else None, ml_step=ml_step,
        )  # fmt: skip
        done.append(out)
        return out

    mr = match_refine(
        initial,
        wand_obs,
        wand_length_mm,
        take_matcher(config, config.matcher, wand_length_mm),
        config.rematch,
        fit,
        lambda r: r.rig,
        before_first=first,
        unit=config.gates.unit,
        unmatched=unmatched,
        first=first_matching,
        draft_fn=lambda w: fit(w, ml_step=False),
        finish_fn=finish_refine,
    )
    for line in mr.history:
        _log.info('%s', line)
    report = evaluate_gates(
        mr.refined.rig,
        mr.wand,
        wand_length_mm,
        config.gates,
        static=static_samples,
        obj=obj,
        flagged=mr.flagged,
        frames=mr.frames,
        errors=mr.errors,
        refit=refit_in_unit(
            initial,
            static_samples,
            obj,
            wand_length_mm,
            unit_mm=config.gates.unit_mm,
            method=config.method,
            config=config.refine,
        ),
    )
    offsets = frame_offsets_px(
        mr.static_obs,
        static_samples.uv_px,
        static_samples.mask,
        search_px=config.gates.frame_search_px,
    )
    moved = tuple(
        GateResult(
            'max_frame_offset_px',
            name,
            float(off),
            config.gates.max_frame_offset_px,
            bool(off <= config.gates.max_frame_offset_px),
        )
        for name, off in zip(initial.names, offsets, strict=True)
        if np.isfinite(off)
    )
    moved = camera_alone_moved(moved)
    report = _with_first(scale[0], report)
    if static_this_run:
        report = report.extended(moved)
    else:
        since = tuple(replace(r, name=FRAME_OFFSET_SINCE) for r in moved if not r.passed)
        report = replace(report, warnings=(*report.warnings, *since))
    if subsampled is not None:
        report = replace(report, warnings=(*report.warnings, subsampled))
    return WandStage(mr.refined, report, mr.wand, mr)


def _first_points(first: FirstMatching | None, rig: Rig, wand: WandSamples) -> Array | None:
    """(F, 2, 3) the markers of ``wand`` (the first pass's valid samples) as the frame
    selection triangulated them under ``rig`` (:attr:`FirstMatching.points_w_mm`), when
    ``wand`` is that matching's valid frames, pixel for pixel; else None."""
    if first is None or first.points_w_mm is None or first.rig is not rig:
        return None
    rows = np.flatnonzero(first.wand.valid)
    same = (
        rows.size == len(wand)
        and np.array_equal(first.wand.frame[rows], wand.frame)
        and np.array_equal(first.wand.mask[rows], wand.mask)
        and np.array_equal(first.wand.uv_px[rows], wand.uv_px)
    )
    return first.points_w_mm[rows] if same else None


def camera_alone_moved(offsets: tuple[GateResult, ...]) -> tuple[GateResult, ...]:
    """``max_frame_offset_px`` results, the one failure noted as the camera's when a single
    camera sees the frame's markers off and >= 2 others see them where the static take
    did: the frame stayed, that camera moved (a bump between the takes moves every
    frame marker in its image alike; paper4 cam0 bumped 2 mm mid-take: 0.508 px)."""
    failed = [r for r in offsets if not r.passed]
    if len(failed) != 1 or len(offsets) - 1 < 2:
        return offsets
    cam = failed[0].camera
    note = (
        f"only {cam} sees the static frame's markers moved, the other {len(offsets) - 1} "
        f'cameras see them where the static take did: {cam} itself moved (bumped), not '
        f'the frame; fix {cam} and calibrate again from the static take'
    )
    return tuple(replace(r, note=note) if r is failed[0] else r for r in offsets)


def limit_frames(obs: Observations, max_frames: int) -> tuple[Observations, GateResult | None]:
    """At most ``max_frames`` frames of ``obs``: every k-th frame (k = ceil(n / max),
    from the first) when there are more, with a warning saying how many of how many.

    Deterministic: the same take gives the same frames. Returns ``(obs, None)`` when the
    take fits.
    """
    frames = unique(obs.frame)
    if frames.size <= max_frames:
        return obs, None
    step = -(-frames.size // max_frames)
    kept = frames[::step]
    _log.warning(
        'wand take: %d frames, more than refine.max_wand_frames %d: refining on every %d-th '
        'frame (%d frames, from frame %d)',
        frames.size, max_frames, step, kept.size, int(kept[0]),
    )  # fmt: skip
    warning = GateResult('max_wand_frames', '', float(frames.size), float(max_frames), False)
    return obs.take(np.isin(obs.frame, kept)), warning


def inlier_length_errors(
    rig: Rig, wand: WandSamples, gates: GateReport, length_mm: float
) -> Array:
    """Signed length errors (mm) of the wand frames that are not outliers of ``gates``."""
    out = np.array([o.frame for o in gates.outliers], dtype=np.int64)
    keep = ~np.isin(wand.frame, out)
    err, _ = wand_length_errors(rig, wand.take(keep), length_mm)
    return err


def validation_stage(
    rig: Rig,
    validation: Mapping[str, tuple[Observations, float]],
    config: PipelineConfig,
    *,
    wand: WandSamples | None = None,
    gates: GateReport | None = None,
    wand_length_mm: float | None = None,
    progress: Progress | None = None,
) -> tuple[tuple[ValidationResult, ...], GateReport | None]:
    """Validate ``rig`` on each validation take and gate the results (paper Table 3).

    Every take is matched with the take's matcher (:func:`take_matcher`: the 3D gates
    scaled to the take's wand, in the capture's unit) after its still blobs are left
    out, as the calibration wand is. With ``gates``, ``wand`` (the calibration wand's
    samples) and ``wand_length_mm``, the validation gates of every take
    (:func:`~mocap_calib.core.gates.evaluate_validation`) are added to ``gates``: the
    calibrations of ``calibrate_offline`` and the wand-only and refine-from-rig ones of
    the CLI are judged alike.

    Args:
        rig: the calibrated rig (lengths in the capture's unit).
        validation: take name -> (observations, the take's true wand length).
        config: the matchers, the still-blob rule and the gate limits.
        wand: the calibration wand's samples (the inliers of ``gates`` are read).
        gates: the calibration's gate report.
        wand_length_mm: the calibration wand's length, the capture's unit.
        progress: called with one line per take.

    Returns:
        (one result per take, ``gates`` with the validation gates; ``gates`` as given
        when it, ``wand`` or ``wand_length_mm`` is None).
    """
    say = progress or (lambda _msg: None)
    vm = config.validation_matcher or config.matcher
    rm = config.rematch
    vals = []
    for name, (obs, length_mm) in validation.items():
        say(f'validation: {name} ({length_mm:g} {config.gates.unit})')
        vm_take = take_matcher(config, vm, length_mm)
        still = static_blob_rows(obs, share=rm.static_share, radius_px=rm.static_radius_px)
        take = obs.take(~still)
        vals.append(validate_take(rig, take, length_mm, name=name, matcher=vm_take).result)
    if gates is not None and wand is not None and wand_length_mm is not None:
        calib = inlier_length_errors(rig, wand, gates, wand_length_mm)
        takes = [(v.name, v.wand_length_mm, v.errors_mm) for v in vals]
        gates = gates.extended(evaluate_validation(takes, calib, wand_length_mm, config.gates))
    return tuple(vals), gates


def calibrate_offline(
    static_obs: Observations,
    wand_obs: Observations | None,
    obj: StaticObject,
    image_sizes_px: Sequence[tuple[int, int]],
    config: PipelineConfig,
    *,
    validation: Mapping[str, tuple[Observations, float]] | None = None,
    progress: Progress | None = None,
    solver_progress: Callable[[str, int, int], None] | None = None,
) -> PipelineResult:
    """Run the whole calibration on recorded observations.

    Args:
        static_obs: capture of the still static object.
        wand_obs: the wand take (None only for ``method='dlt'``).
        obj: the static object.
        image_sizes_px: (width, height) per camera of ``static_obs``.
        config: stage settings.
        validation: take name -> (observations, true wand length mm).
        progress: called with a short line as each stage starts.
        solver_progress: ``progress(text, done, total)`` per pass of the refinement's
            solver (each AIRLS reweighting iteration, the LM polish), see
            :func:`wand_stage`.

    Raises:
        ConfigError, ObservationError, LabelingError, CalibrationError: from the stages,
            naming the camera / take.
    """
    say = progress or (lambda _msg: None)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    say('static frame: labelling and normalized DLT')
    static = calibrate_static(static_obs, obj, image_sizes_px, config=config.static)
    timings['static'] = time.perf_counter() - t0
    rig = static.rig
    wand = None
    refined = None
    gates = None
    matching: tuple[str, ...] = ()
    if config.method != 'dlt':
        if wand_obs is None:
            raise ConfigError(f'method {config.method!r} needs wand observations')
        if wand_obs.camera_names != static_obs.camera_names:
            raise ConfigError(
                f"wand cameras {list(wand_obs.camera_names)} differ from the static capture's "
                f'{list(static_obs.camera_names)}'
            )
        length = config.resolved_wand_length(obj)
        t = time.perf_counter()
        say(f'wand: matching {int(unique(wand_obs.frame).size)} frames')
        selected, unmatched, matched = _select_wand_take(
            rig, wand_obs, config, wand_length_mm=length, take='wand', obj=obj
        )
        timings['matching'] = time.perf_counter() - t
        t = time.perf_counter()
        say(
            f'refinement: {config.method} on {int(unique(selected.frame).size)} wand frames, '
            f're-matched with each refined rig (at most {config.rematch.max_passes} passes)'
        )
        stage = wand_stage(
            rig, static.samples, selected, obj, length, config,
            progress=solver_progress, unmatched=unmatched, first_matching=matched,
        )  # fmt: skip
        refined, gates, wand = stage.refined, stage.gates, stage.wand
        matching = stage.rematch.history
        timings['refinement'] = time.perf_counter() - t
        rig = refined.rig
        _log.info('%s: %s', config.method, gates.summary())
    vals: tuple[ValidationResult, ...] = ()
    if validation:
        t = time.perf_counter()
        val_length = config.resolved_wand_length(obj) if wand is not None else None
        vals, gates = validation_stage(
            rig, validation, config, wand=wand, gates=gates, wand_length_mm=val_length,
            progress=say,
        )  # fmt: skip
        timings['validation'] = time.perf_counter() - t
    timings['total'] = time.perf_counter() - t0
    return PipelineResult(
        rig=rig,
        method=config.method,
        static=static,
        wand=wand,
        refined=refined,
        gates=gates,
        validation=vals,
        timings_s=timings,
        matching=matching,
        unit=config.gates.unit,
    )
