"""Marker detection: blob centroids in grey images (paper section 2.2)."""

from __future__ import annotations

from mocap_calib.core.detection.config import (
    ENCODINGS,
    DetectorConfig,
)
from mocap_calib.core.detection.detector import (
    detect_image,
    detect_markers,
    learn_reflection_mask,
)
from mocap_calib.core.detection.images import (
    image_from_buffer,
    to_gray,
)
from mocap_calib.core.detection.results import (
    Detections,
    RejectCounts,
)
from mocap_calib.core.detection.tracked import (
    TrackState,
    track_markers,
)

__all__ = [
    'ENCODINGS',
    'DetectorConfig',
    'detect_image',
    'detect_markers',
    'learn_reflection_mask',
    'image_from_buffer',
    'to_gray',
    'Detections',
    'RejectCounts',
    'TrackState',
    'track_markers',
]
