"""Matching: synchronisation, epipolar + Hungarian cross-camera matching and tracking."""

from __future__ import annotations

from mocap_calib.core.matching import assignment as _assignment
from mocap_calib.core.matching import clock as _clock
from mocap_calib.core.matching import config as _config
from mocap_calib.core.matching import labelled as _labelled
from mocap_calib.core.matching import relative as _relative
from mocap_calib.core.matching import results as _results
from mocap_calib.core.matching import streaming as _streaming
from mocap_calib.core.matching import sync as _sync
from mocap_calib.core.matching import tracking as _tracking
from mocap_calib.core.matching.assignment import *  # noqa: F403
from mocap_calib.core.matching.clock import *  # noqa: F403
from mocap_calib.core.matching.config import *  # noqa: F403
from mocap_calib.core.matching.labelled import *  # noqa: F403
from mocap_calib.core.matching.relative import *  # noqa: F403
from mocap_calib.core.matching.results import *  # noqa: F403
from mocap_calib.core.matching.streaming import *  # noqa: F403
from mocap_calib.core.matching.sync import *  # noqa: F403
from mocap_calib.core.matching.tracking import *  # noqa: F403

# the public names of every module, once each (a module may re-export another's)
__all__ = list(
    dict.fromkeys(
        [
            *_assignment.__all__,
            *_clock.__all__,
            *_config.__all__,
            *_labelled.__all__,
            *_relative.__all__,
            *_results.__all__,
            *_streaming.__all__,
            *_sync.__all__,
            *_tracking.__all__,
        ]
    )
)
