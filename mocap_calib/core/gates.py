"""Quality gates: a calibration is published only when every gate passes.

A failing gate names the camera, the take or the term and the figure; the calibration is
then kept as a candidate (written beside the published one), never published silently.

The wand gates read the *inlier* frames (:mod:`mocap_calib.core.inliers`): the frames the
robust rule or the last matching's consistency check leave out are counted instead, and
their share is a gate (``max_outlier_share``) listing the worst of them. Max-type gates
read a high percentile (``max_percentile``), not one frame. The SD of the wand length is
judged against the SD the centroid noise predicts (``max_wand_sd_ratio``): a 4-camera rig
on one stand measures the wand with twice the SD of a ring at the same noise. Coverage is
judged against the image region the collected volume reaches (``min_coverage``); the
share of the whole image is a warning (``min_image_coverage``). A camera that moved
during the take is named by the two-segment pose test (``max_camera_motion_d2``,
:mod:`mocap_calib.core.stability`). Validation takes, when given, are gates too
(:func:`evaluate_validation`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np

from mocap_calib.core.checks import Span, check_field_types, check_ranges
from mocap_calib.core.checks import is_int as _is_int
from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.triangulate import reprojection_px
from mocap_calib.core.inliers import (
    FrameErrors,
    OutlierFrame,
    frame_errors,
    noise_sigma_px,
    outlier_frames,
    predicted_length_sd,
    reachable_coverage,
)
from mocap_calib.core.metrics import (
    coverage_grid,
    static_frame_scale,
    wand_length_errors,
)
from mocap_calib.core.order_stats import median, percentile
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.stability import Refit, camera_motion
from mocap_calib.core.static_object import StaticObject
from mocap_calib.core.units import LENGTH_UNITS_MM

__all__ = [
    'GateConfig',
    'GateResult',
    'GateReport',
    'evaluate_gates',
    'evaluate_validation',
    'check_wand_scale',
    'LENGTH_UNITS_MM',
]


@dataclass(frozen=True, slots=True, kw_only=True)
class GateConfig:
    """Thresholds of the quality gates.

    Attributes:
        max_wand_sd_mm: SD of the calibration wand's length error after refinement (inlier
            frames), mm: a sanity bound; the noise-relative test is ``max_wand_sd_ratio``.
        max_wand_sd_ratio: that SD over the SD the centroid noise alone predicts for the
            same frames (:func:`~mocap_calib.core.inliers.predicted_length_sd`): 0.97-0.99
            on good simulated sessions of every preset and noise level.
        max_wand_bias_mm: |mean signed| length error of the calibration wand after
            refinement: a wand length inconsistent with the static frame's scale leaves
            a bias the refinement cannot remove.
        max_wand_max_mm: the ``max_percentile`` percentile of the inlier frames' |length
            error|: a check for gross errors, not for noise. A frame seen by only two
            close cameras triangulates with a few mm of error at 0.15 px noise, so the
            default leaves room for that.
        max_percentile: the percentile the max-type gate reads (100 = the worst frame).
        max_reprojection_rms_px: per camera, RMS reprojection of the inlier wand
            observations.
        outlier_factor: a frame is an outlier when its length error exceeds this many
            times the SD the noise predicts for it, or an observation reprojects worse
            than this many times the median (:mod:`mocap_calib.core.inliers`).
        max_outlier_share: the share of the wand frames that are outliers (left out by
            the robust rule, or touched by the last matching's consistency check).
        max_camera_motion_d2: per camera, the Mahalanobis distance of the poses fitted on
            two segments of the take (:mod:`mocap_calib.core.stability`; chi-square with 6
            degrees of freedom without motion: 2-15 on good simulated sessions, hundreds
            for a camera bumped 2 mm or 0.1 degree mid-take). The camera above it with
            the largest d2 is held out of the others' tests, until none left exceeds it:
            only a camera that moved is named.
        max_static_reprojection_px: per camera, RMS reprojection of the static frame's
            true markers by the refined rig (eq. 14): a camera moved (bumped) between
            the static capture and the wanding cannot fit both and is named here.
        max_wand_scale_error: before refinement, the largest relative difference between
            the given wand length and the wand's median length triangulated by the
            initial rig (whose scale is the static frame's); a wrong wand length is
            refused early (:func:`check_wand_scale`).
        max_frame_scale_error: after refinement, |s - 1| where s is the static frame's size
            in the refined rig relative to its true size (:func:`static_frame_scale`). A
            wand length a few % off is otherwise absorbed: the refinement scales the rig
            to the wand (measured on the simulated paper4 rig, seeds 3-7: a 2 % longer
            length grows the rig by 2-3 % and passes every other gate) and the frame,
            outweighed by ~1000 wand frames, gives way by only 1.5e-4 to 1e-3, against
            <= 4e-5 with the right length (LM and AIRLS; ring8: 5e-4 to 3e-3 against
            <= 1e-4). The default 1e-4 needs the frame's marker coordinates known to
            ~0.05 mm over its 0.5 m; raise it for a less precise frame.
        max_frame_offset_px: per camera, how far the static frame's markers that stay in
            view during the wand take sit from where the static capture saw them
            (:func:`~mocap_calib.core.rematch.frame_offsets_px`): the frame was moved
            between the static and the wand take. Not checked for a camera that sees no
            frame marker sit still (the frame taken away).
        frame_search_px: how far from its static-capture pixel a still blob may be to
            count as that frame marker.
        min_samples_per_camera: wand marker observations per camera.
        min_coverage: per camera, the share of the image cells the collected volume
            projects to (its reachable region) that hold a sample, on a grid 4 times finer
            than ``coverage_cells`` (32 x 32 by default).
        min_image_coverage: per camera, the share of all image cells with a sample: a
            warning (status, report), never a refusal: a ring camera sees a central
            volume in a small part of its image.
        coverage_cells: (cols, rows) of the coverage grid.
        max_validation_error_ratio: per validation take, its mean |length error| over the
            calibration wand's (inlier frames).
        max_validation_bias_ratio: per validation take, |mean signed length error| over
            the calibration wand's mean |error| scaled by the length ratio (take /
            calibration wand): a frame or wand length off by 1 % leaves 3.9 mm on a
            390 mm wand, ten times the noise's share.
        unit: the capture's length unit (the unit of the wand length, the frame's markers
            and so of the rig), one of :data:`LENGTH_UNITS_MM`. The ``*_mm`` limits stay
            millimetres; :func:`evaluate_gates` converts them into this unit, and reports
            the figures of those gates (value and limit) in it, under the same names: a
            capture in cm is judged against the same physical limits as one in mm.
    """

    max_wand_sd_mm: float = 5.0
    max_wand_sd_ratio: float = 1.5
    max_wand_max_mm: float = 10.0
    max_percentile: float = 99.0
    max_wand_bias_mm: float = 0.5
    max_reprojection_rms_px: float = 1.0
    max_static_reprojection_px: float = 1.0
    max_wand_scale_error: float = 0.03
    max_frame_scale_error: float = 1e-4
    outlier_factor: float = 6.0
    max_outlier_share: float = 0.02
    max_camera_motion_d2: float = 100.0
    max_frame_offset_px: float = 0.5
    frame_search_px: float = 40.0
    min_samples_per_camera: int = 100
    min_coverage: float = 0.5
    min_image_coverage: float = 0.15
    coverage_cells: tuple[int, int] = (8, 8)
    max_validation_error_ratio: float = 3.0
    max_validation_bias_ratio: float = 1.0
    unit: str = 'mm'

    def __post_init__(self) -> None:
        check_field_types(self, 'gates parameter')
        if not (isinstance(self.unit, str) and self.unit in LENGTH_UNITS_MM):
            raise ConfigError(
                f'gates.unit must be one of {sorted(LENGTH_UNITS_MM)}, got {self.unit!r}'
            )
        positive = Span(low=0, low_open=True)
        check_ranges(
            self,
            dict.fromkeys(
                (
                    'max_wand_sd_mm',
                    'max_wand_sd_ratio',
                    'max_wand_max_mm',
                    'max_camera_motion_d2',
                    'max_frame_offset_px',
                    'frame_search_px',
                    'max_validation_error_ratio',
                    'max_validation_bias_ratio',
                    'max_wand_bias_mm',
                    'max_reprojection_rms_px',
                    'max_static_reprojection_px',
                    'max_wand_scale_error',
                    'max_frame_scale_error',
                ),
                positive,
            ),
            'gates.{name} must be a finite number {span}, got {value!r}',
        )
        check_ranges(
            self,
            {'min_samples_per_camera': Span(low=0, integer=True)},
            'gates.{name} must be an integer {span}, got {value!r}',
        )
        check_ranges(
            self,
            {
                'min_coverage': Span(0, 1),
                'min_image_coverage': Span(0, 1),
                'max_outlier_share': Span(0, 1),
                'max_percentile': Span(50, 100),
            },
            'gates.{name} must be {span}, got {value!r}',
        )
        check_ranges(
            self,
            {'outlier_factor': Span(low=1, low_open=True, finite=False)},
            'gates.{name} must be a number {span}, got {value!r}',
        )
        cells = self.coverage_cells
        if not (
            isinstance(cells, tuple)
            and len(cells) == 2
            and all(_is_int(n) and n >= 1 for n in cells)
        ):
            raise ConfigError(
                f'gates.coverage_cells must be two positive integers (cols, rows), got {cells!r}'
            )

    @property
    def unit_mm(self) -> float:
        """The length of one capture unit, mm (1 for mm, 10 for cm)."""
        return LENGTH_UNITS_MM[self.unit]

    @classmethod
    def from_mapping(cls, data: Mapping[str, object]) -> GateConfig:
        """Build from a parameters mapping; unknown keys are refused."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'gates: unknown keys {unknown}; allowed: {sorted(known)}')
        kw = dict(data)
        if isinstance(kw.get('coverage_cells'), list):
            kw['coverage_cells'] = tuple(kw['coverage_cells'])  # type: ignore[arg-type]
        return cls(**kw)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class GateResult:
    """One gate: its name, the camera it concerns ('' = rig), value, limit, verdict, the
    validation take it concerns ('' = none), and a note said instead of the gate's usual
    hint when it failed ('' = the usual: e.g. one camera alone off the static frame)."""

    name: str
    camera: str
    value: float
    limit: float
    passed: bool
    take: str = ''
    note: str = ''

    def describe(self) -> str:
        """One line, e.g. ``camera 'cam2': reprojection_rms_px 1.40 > 1.00``."""
        where = f'camera {self.camera!r}: ' if self.camera else ''
        if self.take:
            where = f'take {self.take!r}: ' + where
        if self.name.startswith('min_'):
            op = '>=' if self.passed else '<'
        else:
            op = '<=' if self.passed else '>'
        fmt = '.3f' if self.limit >= 0.01 else '.2e'
        hint = (
            '' if self.passed else (f' ({self.note})' if self.note else _HINTS.get(self.name, ''))
        )
        return f'{where}{self.name} {self.value:{fmt}} {op} {self.limit:{fmt}}{hint}'


_HINTS = {
    'max_wand_frames': (
        ' (the refinement used every k-th wand frame to bound its memory; raise '
        'refine.max_wand_frames to use more)'
    ),
    'max_frame_scale_error': (
        " (the refined rig does not keep the static frame's size: check wand_length_mm)"
    ),
    'max_outlier_share': ' (see the outlier frames in errors.json)',
    'max_camera_motion_d2': ' (the camera moved during the wand take: fix it and recalibrate)',
    'max_frame_offset_px': (
        ' (the static frame was moved between the static and the wand take: capture the '
        'frame again)'
    ),
    'max_frame_offset_since_calibration_px': (
        ' (a camera or the frame moved since the calibration this run refines: if the '
        'camera moved, run a full calibration)'
    ),
    'max_validation_bias_ratio': (
        ' (the calibration scale is off: check wand_length_mm, the frame definition and '
        "the validation wand's length)"
    ),
}


@dataclass(frozen=True, slots=True)
class GateReport:
    """All gates of a calibration, per-camera coverage and samples, the outlier frames
    (worst first) and the warnings (advisory checks that failed: never a refusal).
    ``unit``: the capture's length unit, that of the ``*_mm`` gates' values and limits."""

    results: tuple[GateResult, ...]
    coverage: tuple[float, ...]
    samples: tuple[int, ...]
    outliers: tuple[OutlierFrame, ...] = ()
    warnings: tuple[GateResult, ...] = ()
    image_coverage: tuple[float, ...] = ()
    unit: str = 'mm'

    def extended(self, results: tuple[GateResult, ...]) -> GateReport:
        """The same report with more gate results (the same order, then ``results``)."""
        return GateReport(
            (*self.results, *results),
            self.coverage,
            self.samples,
            self.outliers,
            self.warnings,
            self.image_coverage,
            self.unit,
        )

    @property
    def passed(self) -> bool:
        """True when every gate passed."""
        return all(r.passed for r in self.results)

    @property
    def failures(self) -> tuple[GateResult, ...]:
        """The gates that failed."""
        return tuple(r for r in self.results if not r.passed)

    def summary(self) -> str:
        """'all gates passed' or the failing gates, '; '-separated."""
        warn = ''
        if self.warnings:
            warn = '; warnings: ' + '; '.join(r.describe() for r in self.warnings)
        if self.passed:
            return f'all {len(self.results)} quality gates passed{warn}'
        return 'quality gates failed: ' + '; '.join(r.describe() for r in self.failures) + warn


def check_wand_scale(
    rig: Rig,
    wand: WandSamples,
    wand_length_mm: float,
    config: GateConfig,
    *,
    points_w_mm: Array | None = None,
) -> GateResult:
    """Is the given wand length consistent with the scale of ``rig`` (before refinement)?

    The initial rig is metric: its scale is the static frame's (markers in mm). The
    median wand length it triangulates is within ~1.5 % of the true length in simulated
    sessions (the DLT ignores distortion; the errors mostly average out), so a relative
    difference above ``config.max_wand_scale_error`` (3 %) means the wand length given is
    not the wand waved. Checking before the refinement saves a long optimisation that
    cannot succeed. Smaller errors are absorbed by the refinement, which scales the rig
    to the wand; the static frame's size in the refined rig tells them
    (``max_frame_scale_error`` in :func:`evaluate_gates`).

    ``points_w_mm``: (F, 2, 3) the markers of ``wand`` triangulated under ``rig`` already
    (:func:`~mocap_calib.core.inliers.wand_points`, the frame selection's): read when
    every one is finite (every marker triangulated: the lengths
    :func:`~mocap_calib.core.metrics.wand_length_errors` would triangulate); else, or
    None, triangulated there.

    Returns:
        The passed ``max_wand_scale_error`` gate (value = relative difference).

    Raises:
        CalibrationError: the wand length does not fit; the message gives both lengths.
    """
    given = points_w_mm if points_w_mm is not None and np.all(np.isfinite(points_w_mm)) else None
    err, _ = wand_length_errors(rig, wand, wand_length_mm, points_w_mm=given)
    if err.size == 0:
        raise CalibrationError('wand: no frame has both markers triangulated by the initial rig')
    measured = wand_length_mm + median(err)
    rel = abs(measured - wand_length_mm) / wand_length_mm
    limit = config.max_wand_scale_error
    if not rel <= limit:
        raise CalibrationError(
            f'wand: the given wand length {wand_length_mm:g} {config.unit} does not fit the '
            f"static frame's scale: the wand measures {measured:.1f} {config.unit} in the "
            f'initial rig (median of '
            f'{err.size} frames; relative difference {rel:.3f} > gates.max_wand_scale_error '
            f'{limit:g}); check wand_length_mm'
        )
    return GateResult('max_wand_scale_error', '', rel, limit, True)


_REACH_REFINE = 4
"""The reachable-coverage grid is this many times finer than ``coverage_cells``: the
volume projects to a few cells of the 8 x 8 grid of a ring camera."""


# Long: every gate in one place, in the order of the report, so that none is forgotten; each figure
# comes from a helper.
def evaluate_gates(
    rig: Rig,
    wand: WandSamples,
    wand_length_mm: float,
    config: GateConfig,
    *,
    static: StaticSamples | None = None,
    obj: StaticObject | None = None,
    flagged: Mapping[int, str] | None = None,
    frames: int | None = None,
    refit: Refit | None = None,
    errors: FrameErrors | None = None,
) -> GateReport:
    """Check a refined rig against the gates on its own calibration wand samples.

    With ``static`` and ``obj``, the per-camera static-frame reprojection gate
    (``max_static_reprojection_px``) and the frame-scale gate (``max_frame_scale_error``)
    are evaluated too.

    Args:
        rig: the refined rig.
        wand: the samples it was refined on.
        wand_length_mm: the calibration wand's length, in the capture's unit
            (``config.unit``; mm by default), as are the rig and the errors.
        config: the limits.
        static, obj: the static frame's samples and definition.
        flagged: frame number -> reason, frames the matching stage left out or touched
            (outliers; they need not be in ``wand``).
        frames: the wand frames the matching saw (the outlier share's denominator;
            default: those of ``wand`` and ``flagged``).
        refit: refines the rig again as the calibration did, on given samples: once a
            camera is found moved, the others' motion test runs on the rig refined without
            its later samples (:func:`~mocap_calib.core.stability.camera_motion`; None:
            on ``rig``, which the moved camera's two poses pulled).
        errors: ``frame_errors(rig, wand, wand_length_mm)`` computed already (the
            match-refine loop's, :attr:`~mocap_calib.core.rematch.MatchRefine.errors`);
            None = computed here.
    """
    results: list[GateResult] = []
    warnings: list[GateResult] = []
    fe = errors if errors is not None else frame_errors(rig, wand, wand_length_mm)
    sigma = noise_sigma_px(fe, wand.mask)
    sd_pred = (
        predicted_length_sd(rig, wand, sigma, points_w_mm=fe.points_w_mm)
        if math.isfinite(sigma)
        else None
    )
    inlier, outliers = outlier_frames(
        fe,
        wand.frame,
        factor=config.outlier_factor,
        length_sd_mm=sd_pred,
        flagged=dict(flagged or {}),
        unit=config.unit,
    )
    n_frames = frames if frames is not None else len(set(wand.frame.tolist()) | set(flagged or {}))
    inl = wand.take(inlier)
    err = fe.length_mm[inlier]
    ok = np.isfinite(err)
    err = err[ok]
    sd = float(np.std(err)) if err.size else float('inf')
    worst = percentile(np.abs(err), config.max_percentile) if err.size else float('inf')
    bias = float(abs(np.mean(err))) if err.size else float('inf')
    if sd_pred is not None and err.size:
        pred = sd_pred[inlier][ok]
        pred = pred[np.isfinite(pred)]
        sd_ratio = sd / float(np.sqrt(np.mean(pred**2))) if pred.size else float('inf')
    else:
        sd_ratio = float('inf')
    share = len(outliers) / n_frames if n_frames else 1.0

    def gate(name: str, value: float, limit: float, camera: str = '', low: bool = False) -> None:
        passed = value >= limit if low else value <= limit
        results.append(GateResult(name, camera, value, limit, bool(passed)))

    # the *_mm limits are millimetres; the errors are in the capture's unit
    per_mm = 1.0 / config.unit_mm
    gate('max_wand_sd_mm', sd, config.max_wand_sd_mm * per_mm)
    gate('max_wand_sd_ratio', sd_ratio, config.max_wand_sd_ratio)
    gate('max_wand_max_mm', worst, config.max_wand_max_mm * per_mm)
    gate('max_wand_bias_mm', bias, config.max_wand_bias_mm * per_mm)
    gate('max_outlier_share', share, config.max_outlier_share)
    static_rms: list[float] | None = None
    if static is not None and obj is not None:
        uv = np.swapaxes(static.uv_px, 0, 1)  # (M, C, 2)
        mask = np.swapaxes(static.mask, 0, 1)  # (M, C)
        rep_static = reprojection_px(rig.cameras, obj.markers_w_mm, uv, mask)  # (M, C)
        static_rms = []
        for c in range(len(rig)):
            e = rep_static[:, c][mask[:, c]]
            e = e[np.isfinite(e)]
            static_rms.append(float(np.sqrt(np.mean(e**2))) if e.size else float('inf'))
        scale_error = abs(static_frame_scale(rig, static, obj) - 1.0)
        if not math.isfinite(scale_error):
            scale_error = float('inf')
        gate('max_frame_scale_error', scale_error, config.max_frame_scale_error)
    rep = fe.reprojection_px[inlier]
    cols, rows = config.coverage_cells
    fine = (cols * _REACH_REFINE, rows * _REACH_REFINE)
    reach, _ = reachable_coverage(rig, inl, fe.points_w_mm[inlier], fine)
    motion = camera_motion(
        rig,
        inl,
        limit=config.max_camera_motion_d2,
        refit=refit,
        views_xy=None if fe.views_xy is None else fe.views_xy[inlier],
    )
    coverage = []
    image_coverage = []
    samples = []
    for c, cam in enumerate(rig.cameras):
        e = rep[:, :, c]
        e = e[np.isfinite(e)]
        rms = float(np.sqrt(np.mean(e**2))) if e.size else float('inf')
        gate('max_reprojection_rms_px', rms, config.max_reprojection_rms_px, cam.name)
        if static_rms is not None:
            gate(
                'max_static_reprojection_px',
                static_rms[c],
                config.max_static_reprojection_px,
                cam.name,
            )
        m = wand.mask[:, :, c]
        n = int(m.sum())
        samples.append(n)
        gate(
            'min_samples_per_camera',
            float(n),
            float(config.min_samples_per_camera),
            cam.name,
            low=True,
        )
        coverage.append(reach[c])
        gate('min_coverage', reach[c], config.min_coverage, cam.name, low=True)
        d2 = motion[c].d2
        if math.isfinite(d2):
            gate('max_camera_motion_d2', d2, config.max_camera_motion_d2, cam.name)
        grid = coverage_grid(
            wand.uv_px[:, :, c][m], cam.width_px, cam.height_px, config.coverage_cells
        )
        frac = float(np.mean(grid > 0))
        image_coverage.append(frac)
        if frac < config.min_image_coverage:
            warnings.append(
                GateResult('min_image_coverage', cam.name, frac, config.min_image_coverage, False)
            )
    return GateReport(
        tuple(results),
        tuple(coverage),
        tuple(samples),
        outliers,
        tuple(warnings),
        tuple(image_coverage),
        config.unit,
    )


def evaluate_validation(
    takes: Sequence[tuple[str, float, Array]],
    calibration_errors_mm: Array,
    wand_length_mm: float,
    config: GateConfig,
) -> tuple[GateResult, ...]:
    """The validation gates of every take (paper section 2.4, Table 3, as gates).

    Args:
        takes: (name, the take's true wand length mm, (V,) signed length errors mm).
        calibration_errors_mm: (N,) signed length errors of the calibration wand's inlier
            frames under the same rig.
        wand_length_mm: the calibration wand's length.
        config: the limits.

    Returns:
        Per take ``max_validation_error_ratio`` (mean |error| over the calibration
        wand's) and ``max_validation_bias_ratio`` (|mean signed error| over the
        calibration wand's mean |error| times the length ratio); a take without a
        triangulated frame fails both (value inf).
    """
    e = np.abs(np.asarray(calibration_errors_mm, dtype=np.float64))
    e = e[np.isfinite(e)]
    ref = float(np.mean(e)) if e.size else float('nan')
    out: list[GateResult] = []
    for name, length, errors in takes:
        v = np.asarray(errors, dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0 or not ref > 0:
            err_ratio = bias_ratio = float('inf')
        else:
            err_ratio = float(np.mean(np.abs(v))) / ref
            bias_ratio = abs(float(np.mean(v))) / (ref * length / wand_length_mm)
        for gname, value, limit in (
            ('max_validation_error_ratio', err_ratio, config.max_validation_error_ratio),
            ('max_validation_bias_ratio', bias_ratio, config.max_validation_bias_ratio),
        ):
            out.append(GateResult(gname, '', value, limit, bool(value <= limit), take=name))
    return tuple(out)
