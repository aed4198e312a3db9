"""Validation of a calibration with a validation wand (paper Table 3): per take and summary."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.error_stats import ErrorStats
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.labelled import match_wand_take
from mocap_calib.core.matching.relative import RelativeGates, matcher_for_wand
from mocap_calib.core.metrics import summarize_lengths, wand_length_errors, wand_reprojection_px
from mocap_calib.core.observations import IntArray, Observations
from mocap_calib.core.units import length_decimals

__all__ = [
    'REJECT_REASONS',
    'ValidationResult',
    'TakeValidation',
    'ValidationSummary',
    'validate_take',
    'summarize_validation',
    'format_validation',
]


# --------------------------------------------------------------------------------------
# validation (paper section 2.4)

REJECT_REASONS: dict[str, str] = {
    'no_blobs': 'no blob in any camera',
    'unmatched': 'a wand marker not matched in >= 2 cameras',
    'length_gate': "triangulated length outside the matcher's gate",
    'not_triangulated': 'a marker could not be triangulated',
}
"""Why a validation frame yields no wand length, in the order they are tested."""


@dataclass(frozen=True, slots=True)
class ValidationResult:
    """Wand-length errors of one validation take (paper Table 3).

    Attributes:
        name: take name.
        wand_length_mm: the validation wand's true length.
        errors_mm: (V,) signed length error of every accepted frame.
        stats: |error| mean, SD, min, max.
        frames: frames in the take; rejected_frames: frames without a valid wand.
    """

    name: str
    wand_length_mm: float
    errors_mm: Array
    stats: ErrorStats
    frames: int
    rejected_frames: int

    def as_dict(self) -> dict[str, object]:
        """JSON form (keys of ``mocap-calib validate --json``)."""
        return {
            'name': self.name,
            'wand_length_mm': self.wand_length_mm,
            'mean_mm': self.stats.mean,
            'sd_mm': self.stats.sd,
            'min_mm': self.stats.min,
            'max_mm': self.stats.max,
            'frames': self.frames,
            'rejected_frames': self.rejected_frames,
        }


@dataclass(frozen=True, slots=True)
class TakeValidation:
    """One validation take scored: Table 3 statistics, reprojection and rejections.

    Attributes:
        result: the wand-length errors and their statistics (what the pipeline keeps
            in :attr:`~mocap_calib.core.pipeline.PipelineResult.validation`).
        error_frames: (V,) frame of each accepted error in ``result.errors_mm``.
        camera_names: C names, rig order.
        reprojection_rms_px: (C,) RMS reprojection error of the take's matched wand
            observations per camera, px (NaN for a camera without any).
        reprojection_count: (C,) observations behind each RMS.
        rejected: reason (:data:`REJECT_REASONS` key) -> rejected frames.
    """

    result: ValidationResult
    error_frames: IntArray
    camera_names: tuple[str, ...]
    reprojection_rms_px: tuple[float, ...]
    reprojection_count: tuple[int, ...]
    rejected: Mapping[str, int]

    def as_dict(self) -> dict[str, object]:
        """JSON form: the ``validate --json`` keys of one take."""
        out = self.result.as_dict()
        out['rejected_reasons'] = dict(self.rejected)
        out['reprojection_rms_px'] = {
            n: (None if math.isnan(v) else v)
            for n, v in zip(self.camera_names, self.reprojection_rms_px, strict=True)
        }
        return out


# Long: match, filter, measure and summarise one validation take in order; 25 lines are the
# docstring.
def validate_take(
    rig: Rig,
    obs: Observations,
    wand_length_mm: float,
    *,
    name: str,
    matcher: MatcherConfig | None = None,
    frame_count: int | None = None,
    gates: RelativeGates | None = None,
    rate_hz: float | None = None,
) -> TakeValidation:
    """Match, triangulate and score one validation take (paper section 2.4, Table 3).

    The one validation of mocap_calib: the offline pipeline, the live demo, the
    ``validate`` command and the experiments all score a take here, from one matching
    pass: the wand-length errors and their statistics (``result``), the reprojection RMS
    per camera and the reason of every rejected frame (:data:`REJECT_REASONS`).

    Args:
        rig: the calibration to score.
        obs: the take's unlabelled blobs, cameras in rig order.
        wand_length_mm: the validation wand's true centre distance.
        name: take name (messages, tables).
        matcher: matching settings (default :class:`MatcherConfig`, as the pipeline); its
            3D gates at their defaults are scaled to the take's wand as the pipeline does
            (:func:`~mocap_calib.core.matching.relative.matcher_for_wand`).
        gates: those gates in wand lengths (default :class:`RelativeGates`).
        rate_hz: the take's frame rate for the motion gates (default 120 Hz).
        frame_count: frames in the take (``0 .. frame_count - 1``) when known (a bag's
            take record), so that frames without any blob count as rejected; default:
            the frames that have blobs.

    Raises:
        ConfigError: cameras differ from the rig, a bad wand length, or a matcher that
            does not expect 2 markers.
    """
    if obs.camera_names != rig.names:
        raise ConfigError(
            f'{name}: observation cameras {list(obs.camera_names)} differ from the rig '
            f'{list(rig.names)}'
        )
    if not (math.isfinite(wand_length_mm) and wand_length_mm > 0):
        raise ConfigError(f'{name}: wand length must be > 0 mm, got {wand_length_mm}')
    cfg = matcher_for_wand(
        wand_length_mm,
        base=matcher if matcher is not None else MatcherConfig(),
        gates=gates,
        rate_hz=rate_hz,
    )
    matched = match_wand_take(rig, obs, cfg)  # ends labelled 0 / 1, or by blob size
    if matched.wand is None:
        raise ConfigError(f'{name}: the matcher must expect 2 markers for a wand take')
    wand = matched.wand
    errors, err_frames = wand_length_errors(rig, wand, wand_length_mm)
    obs_frames = np.unique(obs.frame)
    if frame_count is not None:
        if frame_count < 0:
            raise ConfigError(f'{name}: frame_count must be >= 0, got {frame_count}')
        universe = np.union1d(np.arange(frame_count, dtype=np.int64), obs_frames)
    else:
        universe = obs_frames
    rejected_frames = np.setdiff1d(universe, err_frames)
    pos = {int(f): i for i, f in enumerate(matched.frame)}
    counts = dict.fromkeys(REJECT_REASONS, 0)
    for f in rejected_frames:
        i = pos.get(int(f))
        if i is None:
            counts['no_blobs'] += 1
        elif not bool(np.all(matched.point_measured[i])):
            counts['unmatched'] += 1
        elif not bool(matched.stats.wand_valid[i]):
            counts['length_gate'] += 1
        else:
            counts['not_triangulated'] += 1
    rep = wand_reprojection_px(rig, wand)
    rms: list[float] = []
    cnt: list[int] = []
    for c in range(len(rig)):
        e = rep[:, :, c]
        e = e[np.isfinite(e)]
        cnt.append(int(e.size))
        rms.append(float(np.sqrt(np.mean(e * e))) if e.size else math.nan)
    result = ValidationResult(
        name=name,
        wand_length_mm=float(wand_length_mm),
        errors_mm=errors,
        stats=summarize_lengths(f'validation/{name}', errors),
        frames=int(universe.size),
        rejected_frames=int(rejected_frames.size),
    )
    return TakeValidation(
        result=result,
        error_frames=np.asarray(err_frames, dtype=np.int64),
        camera_names=rig.names,
        reprojection_rms_px=tuple(rms),
        reprojection_count=tuple(cnt),
        rejected={k: v for k, v in counts.items() if v},
    )


@dataclass(frozen=True, slots=True)
class ValidationSummary:
    """Several validation takes and their pooled figures (Table 3 "over takes").

    Attributes:
        takes: per take.
        pooled: |length error| statistics of every accepted frame of every take, mm.
        frames, rejected_frames: totals over the takes.
        rejected: reason -> frames, over the takes.
        reprojection_rms_px: (C,) per camera over the takes (NaN: no observation).
    """

    takes: tuple[TakeValidation, ...]
    pooled: ErrorStats
    frames: int
    rejected_frames: int
    rejected: Mapping[str, int]
    reprojection_rms_px: tuple[float, ...]

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Camera names, rig order."""
        return self.takes[0].camera_names

    def as_dict(self) -> dict[str, object]:
        """The ``mocap-calib validate --json`` document."""
        return {
            'mean_mm': self.pooled.mean,
            'sd_mm': self.pooled.sd,
            'min_mm': self.pooled.min,
            'max_mm': self.pooled.max,
            'frames': self.frames,
            'rejected_frames': self.rejected_frames,
            'rejected_reasons': dict(self.rejected),
            'reprojection_rms_px': {
                n: (None if math.isnan(v) else v)
                for n, v in zip(self.camera_names, self.reprojection_rms_px, strict=True)
            },
            'takes': [t.as_dict() for t in self.takes],
        }


def summarize_validation(takes: Sequence[TakeValidation]) -> ValidationSummary:
    """Pool validation takes (errors, frames, rejections, per-camera reprojection).

    Raises:
        ConfigError: no take, or takes of different rigs.
    """
    if not takes:
        raise ConfigError('validation: no take to summarise')
    names = takes[0].camera_names
    for t in takes[1:]:
        if t.camera_names != names:
            raise ConfigError(
                f'validation: take {t.result.name!r} has cameras {list(t.camera_names)}, '
                f'the first take {list(names)}'
            )
    errors = np.concatenate([t.result.errors_mm for t in takes])
    rejected: dict[str, int] = {}
    for t in takes:
        for k, v in t.rejected.items():
            rejected[k] = rejected.get(k, 0) + v
    rms = []
    for c in range(len(names)):
        n = sum(t.reprojection_count[c] for t in takes)
        ss = sum(
            t.reprojection_count[c] * t.reprojection_rms_px[c] ** 2
            for t in takes
            if t.reprojection_count[c]
        )
        rms.append(math.sqrt(ss / n) if n else math.nan)
    return ValidationSummary(
        takes=tuple(takes),
        pooled=summarize_lengths('validation/all', errors),
        frames=sum(t.result.frames for t in takes),
        rejected_frames=sum(t.result.rejected_frames for t in takes),
        rejected=rejected,
        reprojection_rms_px=tuple(rms),
    )


def _pct(part: int, whole: int) -> str:
    return f'{100.0 * part / whole:.1f} %' if whole else 'n/a'


def format_validation(summary: ValidationSummary, *, unit: str = 'mm') -> str:
    """The validation as text: Table 3 per take and over takes, reprojection per camera,
    rejected frames and why. ``unit``: the capture's length unit, the lengths' label."""
    d = length_decimals(unit)
    w = max(7, d + 4)
    lines = [
        f'wand-length error, {unit} (paper Table 3):',
        f'  {"take":<12} {"wand " + unit:>8} {"mean":>{w}} {"SD":>{w}} {"min":>{w}}'
        f' {"max":>{w}} {"frames":>7} {"rejected":>9}',
    ]

    def row(label: str, length: str, s: ErrorStats, frames: int, rej: int) -> str:
        return (
            f'  {label:<12} {length:>8} {s.mean:{w}.{d}f} {s.sd:{w}.{d}f} {s.min:{w}.{d}f}'
            f' {s.max:{w}.{d}f} {frames:7d} {rej:9d}'
        )

    for t in summary.takes:
        r = t.result
        lines.append(row(r.name, f'{r.wand_length_mm:g}', r.stats, r.frames, r.rejected_frames))
    if len(summary.takes) > 1:
        lines.append(row('all takes', '', summary.pooled, summary.frames, summary.rejected_frames))
    lines.append('reprojection RMS per camera, px (matched validation wand observations):')
    lines.append(
        '  '
        + '  '.join(
            f'{n} {v:.3f}' if not math.isnan(v) else f'{n} n/a'
            for n, v in zip(summary.camera_names, summary.reprojection_rms_px, strict=True)
        )
    )
    lines.append(
        f'rejected frames: {summary.rejected_frames} of {summary.frames} '
        f'({_pct(summary.rejected_frames, summary.frames)})'
    )
    for key, n in summary.rejected.items():
        lines.append(f'  {n:6d}  {REJECT_REASONS[key]}')
    return '\n'.join(lines)
