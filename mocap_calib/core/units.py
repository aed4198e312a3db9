"""The length units a capture may be in, apart so that every layer can name them.

A capture's unit is the unit of its wand length, of its static frame's markers and so of
the rig it calibrates to (:attr:`mocap_calib.core.gates.GateConfig.unit`).
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ['LENGTH_UNITS_MM']

LENGTH_UNITS_MM: Mapping[str, float] = {'mm': 1.0, 'cm': 10.0, 'm': 1000.0, 'in': 25.4}
"""The capture units mocap_calib knows, each as its length in mm."""
