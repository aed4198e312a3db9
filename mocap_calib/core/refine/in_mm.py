"""The refinement of a capture in any length unit, solved in millimetres.

The comprehensive cost (paper eq. 16) adds pixels and lengths, and the refinement's
settings are in mm and px: the AIRLS floor ``weight_tol`` of eq. 20-21 (0.2 mm / px /
deg), the camera box ``bounds.translation_mm``, the LM tolerances on that mixed cost.
A capture in m solved in m weighs its length errors 1000x less against the pixels and
floors them at 0.2 m: the same pixels of a ring calibrated to a 2.0 mm wand error in m
against 0.39 mm in mm (issue 15). :func:`refine_in_unit` scales the lengths of the
rig, the frame and the wand to mm on the way in and the rig and the length statistics
back on the way out, so mm, cm and m give the same calibration up to the unit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from mocap_calib.core.error_stats import ErrorStats
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.refine.config import RefineConfig
from mocap_calib.core.refine.cost_stats import TermStatistics
from mocap_calib.core.refine.optimize import RefineResult, WarmStart, refine
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import StaticObject

__all__ = ['refine_in_unit', 'refit_in_unit', 'scale_rig', 'scale_term_statistics']

# the length terms of TermStatistics (the others are px or deg)
_LENGTH_TERMS = ('three_d_mm', 'distance_mm', 'wand_length_mm', 'static_mm', 'total_mm')


def scale_rig(rig: Rig, factor: float) -> Rig:
    """The rig with its translations ``t_cw_mm`` times ``factor`` (a change of length
    unit: the same images of the scaled world, eq. 1)."""
    return Rig(tuple(c.replace(t_cw_mm=np.asarray(c.t_cw_mm) * factor) for c in rig.cameras))


def _scaled(stats: ErrorStats, factor: float) -> ErrorStats:
    return replace(
        stats,
        mean=stats.mean * factor,
        sd=stats.sd * factor,
        min=stats.min * factor,
        max=stats.max * factor,
    )


def scale_term_statistics(stats: TermStatistics, factor: float) -> TermStatistics:
    """``stats`` with its length terms (eq. 10, 11, 15 and the pooled static / total
    errors) times ``factor``; the angle (deg) and reprojection (px) terms as they are."""
    return replace(stats, **{k: _scaled(getattr(stats, k), factor) for k in _LENGTH_TERMS})


def refine_in_unit(
    initial_rig: Rig,
    static_samples: StaticSamples,
    wand_samples: WandSamples,
    static_object: StaticObject,
    wand_length_mm: float,
    *,
    unit_mm: float,
    method: str = 'airls',
    config: RefineConfig | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    warm_start: WarmStart | None = None,
    ml_step: bool = True,
) -> RefineResult:
    """:func:`~mocap_calib.core.refine.optimize.refine` of a capture whose lengths are
    in a unit ``unit_mm`` mm long, solved in mm (module docstring).

    Args:
        initial_rig, static_object, wand_length_mm: in the capture's unit (the rig's
            translations, the frame's markers, the wand's centre distance of eq. 15).
        static_samples, wand_samples: pixels, as they are.
        unit_mm: the length of the capture's unit, mm (``GateConfig.unit_mm``: 10 in cm).
        method, config, progress: as ``refine``; ``config``'s lengths are mm.
        warm_start: as ``refine``: the :attr:`RefineResult.warm` of an earlier call with
            the same unit (its ``x`` is of the mm problem).
        ml_step: as ``refine``: False leaves ``airls``'s maximum-likelihood step to the
            result's ``ml_step()`` (whose result is in the capture's unit as well).

    Returns:
        ``refine``'s result with the rig and the length statistics in the capture's
        unit; ``x``, ``cost`` and ``history`` stay those of the mm problem.

    Raises:
        ConfigError: ``unit_mm`` not a positive finite number; else as ``refine``.
    """
    if not (np.isfinite(unit_mm) and unit_mm > 0):
        raise ConfigError(f'refine: the capture unit must be a positive length, got {unit_mm!r}')
    if unit_mm == 1.0:
        return refine(
            initial_rig, static_samples, wand_samples, static_object, wand_length_mm,
            method=method, config=config, progress=progress, warm_start=warm_start,
            ml_step=ml_step,
        )  # fmt: skip
    obj_mm = replace(
        static_object,
        markers_w_mm=np.asarray(static_object.markers_w_mm) * unit_mm,
        wand_length_mm=(
            None
            if static_object.wand_length_mm is None
            else static_object.wand_length_mm * unit_mm
        ),
    )
    out = refine(
        scale_rig(initial_rig, unit_mm), static_samples, wand_samples, obj_mm,
        wand_length_mm * unit_mm, method=method, config=config, progress=progress,
        warm_start=warm_start, ml_step=ml_step,
    )  # fmt: skip
    return _in_unit(out, 1.0 / unit_mm)


def _in_unit(out: RefineResult, back: float) -> RefineResult:
    """``out`` of the mm problem with its rig and length statistics times ``back`` (and
    so its pending maximum-likelihood step's result)."""
    step = out.ml_step
    return replace(
        out,
        rig=scale_rig(out.rig, back),
        statistics=out.statistics.mapped(lambda stats: scale_term_statistics(stats, back)),
        ml_step=None if step is None else lambda: _in_unit(step(), back),
    )


def refit_in_unit(
    initial_rig: Rig,
    static_samples: StaticSamples,
    static_object: StaticObject,
    wand_length_mm: float,
    *,
    unit_mm: float,
    method: str = 'airls',
    config: RefineConfig | None = None,
) -> Callable[[WandSamples], Rig]:
    """:func:`refine_in_unit` from ``initial_rig`` as a function of the wand samples
    alone: the gates' refit (:func:`~mocap_calib.core.stability.camera_motion` solves
    the calibration again without a moved camera's later samples)."""

    def refit(wand_samples: WandSamples) -> Rig:
        return refine_in_unit(
            initial_rig, static_samples, wand_samples, static_object, wand_length_mm,
            unit_mm=unit_mm, method=method, config=config,
        ).rig  # fmt: skip

    return refit
