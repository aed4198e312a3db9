"""Calibration from a wand alone: the linear start, the pipeline, the world frame."""

from __future__ import annotations

from mocap_calib.core.wand import calibrate as _calibrate
from mocap_calib.core.wand import pairs as _pairs
from mocap_calib.core.wand import start as _start
from mocap_calib.core.wand import world as _world
from mocap_calib.core.wand.calibrate import *  # noqa: F403
from mocap_calib.core.wand.pairs import *  # noqa: F403
from mocap_calib.core.wand.start import *  # noqa: F403
from mocap_calib.core.wand.world import *  # noqa: F403

# the public names of every module, once each (a module may re-export another's)
__all__ = list(
    dict.fromkeys(
        [
            *_calibrate.__all__,
            *_start.__all__,
            *_world.__all__,
            *_pairs.__all__,
        ]
    )
)
