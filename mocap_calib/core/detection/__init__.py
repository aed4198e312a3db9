"""Marker detection: blob centroids in grey images (paper section 2.2)."""

from __future__ import annotations

from mocap_calib.core.detection import config as _config
from mocap_calib.core.detection import detector as _detector
from mocap_calib.core.detection import images as _images
from mocap_calib.core.detection import kernels as _kernels
from mocap_calib.core.detection import measure as _measure
from mocap_calib.core.detection import results as _results
from mocap_calib.core.detection import threshold as _threshold
from mocap_calib.core.detection import tracked as _tracked
from mocap_calib.core.detection.config import *  # noqa: F403
from mocap_calib.core.detection.detector import *  # noqa: F403
from mocap_calib.core.detection.images import *  # noqa: F403
from mocap_calib.core.detection.kernels import *  # noqa: F403
from mocap_calib.core.detection.measure import *  # noqa: F403
from mocap_calib.core.detection.results import *  # noqa: F403
from mocap_calib.core.detection.threshold import *  # noqa: F403
from mocap_calib.core.detection.tracked import *  # noqa: F403

# the public names of every module, once each (a module may re-export another's)
__all__ = list(
    dict.fromkeys(
        [
            *_config.__all__,
            *_detector.__all__,
            *_images.__all__,
            *_results.__all__,
            *_tracked.__all__,
            *_kernels.__all__,
            *_measure.__all__,
            *_threshold.__all__,
        ]
    )
)
