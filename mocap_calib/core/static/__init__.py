"""Static-frame calibration: labelling the 7-marker frame and per-camera DLT (paper eq. 1-2)."""

from __future__ import annotations

from mocap_calib.core.static import calibrate as _calibrate
from mocap_calib.core.static import labelling as _labelling
from mocap_calib.core.static import resection as _resection
from mocap_calib.core.static.calibrate import *  # noqa: F403
from mocap_calib.core.static.labelling import *  # noqa: F403
from mocap_calib.core.static.resection import *  # noqa: F403

# the public names of every module, once each (a module may re-export another's)
__all__ = list(
    dict.fromkeys(
        [
            *_calibrate.__all__,
            *_labelling.__all__,
            *_resection.__all__,
        ]
    )
)
