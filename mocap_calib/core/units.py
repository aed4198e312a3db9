"""The length units a capture may be in, apart so that every layer can name them.

A capture's unit is the unit of its wand length, of its static frame's markers and so of
the rig it calibrates to (:attr:`mocap_calib.core.gates.GateConfig.unit`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

__all__ = ['LENGTH_UNITS_MM', 'length_decimals']

LENGTH_UNITS_MM: Mapping[str, float] = {'mm': 1.0, 'cm': 10.0, 'm': 1000.0, 'in': 25.4}
"""The capture units mocap_calib knows, each as its length in mm."""


def length_decimals(unit: str) -> int:
    """Decimals that show a length in ``unit`` to a micrometre or so: 3 in mm, 4 in cm and
    in, 6 in m (a 0.04 mm error is 0.000040 m, not 0.000); 3 for any other unit (px)."""
    mm = LENGTH_UNITS_MM.get(unit)
    return 3 if mm is None else 3 + round(math.log10(mm))
