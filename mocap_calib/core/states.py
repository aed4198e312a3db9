"""The calibrator's states (:class:`State`), apart so that a launcher can name them cheaply.

The live supervisor (:mod:`mocap_calib.ros.live`) and the status tools watch these
states without loading the calibration core; :mod:`mocap_calib.core.session` runs them.
"""

from __future__ import annotations

import enum

__all__ = ['State']


class State(enum.IntEnum):
    """Session states; values equal the CalibrationStatus message constants."""

    IDLE = 0
    CAPTURING_STATIC = 1
    STATIC_CALIBRATED = 2
    COLLECTING_WAND = 3
    OPTIMISING = 4
    VALIDATED = 5
    PUBLISHED = 6
    FAILED = 7
