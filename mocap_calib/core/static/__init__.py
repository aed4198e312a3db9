"""Static-frame calibration: labelling the 7-marker frame and per-camera DLT (paper eq. 1-2)."""

from __future__ import annotations

from mocap_calib.core.static.calibrate import (
    StaticCalibration,
    StaticConfig,
    average_static_blobs,
    calibrate_static,
)
from mocap_calib.core.static.labelling import (
    Labeling,
    LabelingConfig,
    batched_dlt_rms,
    label_static_blobs,
)

__all__ = [
    'StaticConfig',
    'StaticCalibration',
    'average_static_blobs',
    'calibrate_static',
    'LabelingConfig',
    'Labeling',
    'label_static_blobs',
    'batched_dlt_rms',
]
