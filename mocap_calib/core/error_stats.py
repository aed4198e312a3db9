"""The one summary of an error population: :class:`ErrorStats` (mean, SD, min, max, count).

Every figure the paper tabulates (Tables 1, 3 and S2) is such a summary, and so is every
error statistic mocap_calib writes (errors.json, the status message, the report): the
static-stage errors (:func:`mocap_calib.core.metrics.static_errors`), the per-term
errors before and after refinement (:func:`mocap_calib.core.refine.cost_stats.
term_statistics`) and the validation wand lengths all use this type and its
:meth:`ErrorStats.as_dict` shape.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ['ErrorStats', 'error_stats', 'with_length_unit']


@dataclass(frozen=True, slots=True)
class ErrorStats:
    """Summary of one error population (the paper's tables: mean, SD, min, max).

    Attributes:
        name: what the errors are, e.g. ``static_3d`` or ``wand_length_mm``.
        unit: ``mm``, ``deg`` or ``px``.
        mean, sd, min, max: in ``unit`` (NaN when count == 0); SD is the population SD.
        count: number of finite errors summarised.
    """

    name: str
    unit: str
    mean: float
    sd: float
    min: float
    max: float
    count: int

    def as_dict(self) -> dict[str, object]:
        """Plain mapping for JSON / YAML output: name, unit, mean, sd, min, max, count."""
        return {
            'name': self.name,
            'unit': self.unit,
            'mean': self.mean,
            'sd': self.sd,
            'min': self.min,
            'max': self.max,
            'count': self.count,
        }


def error_stats(name: str, unit: str, values: npt.ArrayLike) -> ErrorStats:
    """Mean, SD (population, ddof=0), min and max of the finite ``values`` (any shape)."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        nan = float('nan')
        return ErrorStats(name, unit, nan, nan, nan, nan, 0)
    return ErrorStats(
        name, unit, float(v.mean()), float(v.std()), float(v.min()), float(v.max()), int(v.size)
    )


def with_length_unit(
    stats: Mapping[str, Mapping[str, object]], unit: str
) -> dict[str, dict[str, object]]:
    """:meth:`ErrorStats.as_dict` mappings with the lengths labelled in the capture's unit.

    The core measures lengths in the unit of its input (the capture's: the wand length,
    the frame's markers) and labels them ``mm``; a capture in cm has its length errors
    in cm. The names (``static_mm``, ``wand_length_mm``) stay, as the gates' do.

    Args:
        stats: name -> ``as_dict()`` mapping.
        unit: the capture's length unit, e.g. ``'cm'``.

    Returns:
        The same mappings (copies), ``unit: mm`` replaced by ``unit``.
    """
    return {k: {**v, 'unit': unit} if v.get('unit') == 'mm' else dict(v) for k, v in stats.items()}
