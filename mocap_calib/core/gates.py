"""Quality gates: a calibration is published only when every gate passes.

A failing gate names the camera and the figure; the calibration is then kept as a
candidate (written beside the published one), never published silently.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from mocap_calib.core.checks import is_int as _is_int
from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.geometry.triangulate import reprojection_px
from mocap_calib.core.metrics import (
    coverage_grid,
    static_frame_scale,
    wand_length_errors,
    wand_reprojection_px,
)
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import StaticObject

__all__ = ['GateConfig', 'GateResult', 'GateReport', 'evaluate_gates', 'check_wand_scale']


@dataclass(frozen=True, slots=True, kw_only=True)
class GateConfig:
    """Thresholds of the quality gates.

    Attributes:
        max_wand_sd_mm: SD of the calibration wand's length error after refinement.
        max_wand_bias_mm: |mean signed| length error of the calibration wand after
            refinement: a wand length inconsistent with the static frame's scale leaves
            a bias the refinement cannot remove.
        max_wand_max_mm: largest |length error| of any calibration wand frame: a check
            for gross errors (a mismatched frame), not for noise. A frame seen by only two
            close cameras triangulates with a few mm of error at 0.15 px noise, so the
            default leaves room for that.
        max_reprojection_rms_px: per camera, RMS reprojection of the wand observations.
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
        min_samples_per_camera: wand marker observations per camera.
        min_coverage: per camera, fraction of image cells with at least one sample.
        coverage_cells: (cols, rows) of the coverage grid.
    """

    max_wand_sd_mm: float = 1.0
    max_wand_max_mm: float = 10.0
    max_wand_bias_mm: float = 0.5
    max_reprojection_rms_px: float = 1.0
    max_static_reprojection_px: float = 1.0
    max_wand_scale_error: float = 0.03
    max_frame_scale_error: float = 1e-4
    min_samples_per_camera: int = 100
    min_coverage: float = 0.15
    coverage_cells: tuple[int, int] = (8, 8)

    def __post_init__(self) -> None:
        for name in (
            'max_wand_sd_mm',
            'max_wand_max_mm',
            'max_wand_bias_mm',
            'max_reprojection_rms_px',
            'max_static_reprojection_px',
            'max_wand_scale_error',
            'max_frame_scale_error',
        ):
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and value > 0):
                raise ConfigError(f'gates.{name} must be a finite number > 0, got {value!r}')
        if not (_is_int(self.min_samples_per_camera) and self.min_samples_per_camera >= 0):
            raise ConfigError(
                'gates.min_samples_per_camera must be an integer >= 0, got '
                f'{self.min_samples_per_camera!r}'
            )
        if not (_is_number(self.min_coverage) and 0 <= self.min_coverage <= 1):
            raise ConfigError(f'gates.min_coverage must be in [0, 1], got {self.min_coverage!r}')
        cells = self.coverage_cells
        if not (
            isinstance(cells, tuple)
            and len(cells) == 2
            and all(_is_int(n) and n >= 1 for n in cells)
        ):
            raise ConfigError(
                f'gates.coverage_cells must be two positive integers (cols, rows), got {cells!r}'
            )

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


def _is_number(value: object) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool
    )


@dataclass(frozen=True, slots=True)
class GateResult:
    """One gate: its name, the camera it concerns ('' = rig), value, limit, verdict."""

    name: str
    camera: str
    value: float
    limit: float
    passed: bool

    def describe(self) -> str:
        """One line, e.g. ``camera 'cam2': reprojection_rms_px 1.40 > 1.00``."""
        where = f'camera {self.camera!r}: ' if self.camera else ''
        if self.name.startswith('min_'):
            op = '>=' if self.passed else '<'
        else:
            op = '<=' if self.passed else '>'
        fmt = '.3f' if self.limit >= 0.01 else '.2e'
        hint = '' if self.passed else _HINTS.get(self.name, '')
        return f'{where}{self.name} {self.value:{fmt}} {op} {self.limit:{fmt}}{hint}'


_HINTS = {
    'max_frame_scale_error': (
        " (the refined rig does not keep the static frame's size: check wand_length_mm)"
    ),
}


@dataclass(frozen=True, slots=True)
class GateReport:
    """All gates of a calibration and per-camera coverage."""

    results: tuple[GateResult, ...]
    coverage: tuple[float, ...]
    samples: tuple[int, ...]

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
        if self.passed:
            return f'all {len(self.results)} quality gates passed'
        return 'quality gates failed: ' + '; '.join(r.describe() for r in self.failures)


def check_wand_scale(
    rig: Rig, wand: WandSamples, wand_length_mm: float, config: GateConfig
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

    Returns:
        The passed ``max_wand_scale_error`` gate (value = relative difference).

    Raises:
        CalibrationError: the wand length does not fit; the message gives both lengths.
    """
    err, _ = wand_length_errors(rig, wand, wand_length_mm)
    if err.size == 0:
        raise CalibrationError('wand: no frame has both markers triangulated by the initial rig')
    measured = wand_length_mm + float(np.median(err))
    rel = abs(measured - wand_length_mm) / wand_length_mm
    limit = config.max_wand_scale_error
    if not rel <= limit:
        raise CalibrationError(
            f'wand: the given wand length {wand_length_mm:g} mm does not fit the static '
            f"frame's scale: the wand measures {measured:.1f} mm in the initial rig (median of "
            f'{err.size} frames; relative difference {rel:.3f} > gates.max_wand_scale_error '
            f'{limit:g}); check wand_length_mm'
        )
    return GateResult('max_wand_scale_error', '', rel, limit, True)


def evaluate_gates(
    rig: Rig,
    wand: WandSamples,
    wand_length_mm: float,
    config: GateConfig,
    *,
    static: StaticSamples | None = None,
    obj: StaticObject | None = None,
) -> GateReport:
    """Check a refined rig against the gates on its own calibration wand samples.

    With ``static`` and ``obj``, the per-camera static-frame reprojection gate
    (``max_static_reprojection_px``) and the frame-scale gate (``max_frame_scale_error``)
    are evaluated too.
    """
    results: list[GateResult] = []
    err, _ = wand_length_errors(rig, wand, wand_length_mm)
    sd = float(np.std(err)) if err.size else float('inf')
    worst = float(np.max(np.abs(err))) if err.size else float('inf')
    bias = float(abs(np.mean(err))) if err.size else float('inf')
    results.append(
        GateResult('max_wand_sd_mm', '', sd, config.max_wand_sd_mm, sd <= config.max_wand_sd_mm)
    )
    results.append(
        GateResult(
            'max_wand_max_mm', '', worst, config.max_wand_max_mm, worst <= config.max_wand_max_mm
        )
    )
    results.append(
        GateResult(
            'max_wand_bias_mm', '', bias, config.max_wand_bias_mm, bias <= config.max_wand_bias_mm
        )
    )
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
        limit = config.max_frame_scale_error
        results.append(
            GateResult('max_frame_scale_error', '', scale_error, limit, scale_error <= limit)
        )
    rep = wand_reprojection_px(rig, wand)
    coverage = []
    samples = []
    for c, cam in enumerate(rig.cameras):
        e = rep[:, :, c]
        e = e[np.isfinite(e)]
        rms = float(np.sqrt(np.mean(e**2))) if e.size else float('inf')
        results.append(
            GateResult(
                'max_reprojection_rms_px',
                cam.name,
                rms,
                config.max_reprojection_rms_px,
                rms <= config.max_reprojection_rms_px,
            )
        )
        if static_rms is not None:
            results.append(
                GateResult(
                    'max_static_reprojection_px',
                    cam.name,
                    static_rms[c],
                    config.max_static_reprojection_px,
                    static_rms[c] <= config.max_static_reprojection_px,
                )
            )
        m = wand.mask[:, :, c]
        n = int(m.sum())
        samples.append(n)
        results.append(
            GateResult(
                'min_samples_per_camera',
                cam.name,
                float(n),
                float(config.min_samples_per_camera),
                n >= config.min_samples_per_camera,
            )
        )
        grid = coverage_grid(
            wand.uv_px[:, :, c][m], cam.width_px, cam.height_px, config.coverage_cells
        )
        frac = float(np.mean(grid > 0))
        coverage.append(frac)
        results.append(
            GateResult(
                'min_coverage', cam.name, frac, config.min_coverage, frac >= config.min_coverage
            )
        )
    return GateReport(tuple(results), tuple(coverage), tuple(samples))
