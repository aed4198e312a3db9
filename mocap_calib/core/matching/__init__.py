"""Matching: synchronisation, epipolar + Hungarian cross-camera matching and tracking."""

from __future__ import annotations

from mocap_calib.core.matching.config import (
    BLOB_GHOST,
    BLOB_MERGED,
    BLOB_REASONS,
    BLOB_UNMATCHED,
    BLOB_USED,
    MatcherConfig,
)
from mocap_calib.core.matching.results import (
    FrameStats,
    FrameStatsTable,
    MatchedFrameResult,
    MatchedMarker,
    MatchResult,
)
from mocap_calib.core.matching.streaming import (
    Matcher,
    match_take,
)
from mocap_calib.core.matching.sync import (
    ReleaseReason,
    StreamSynchronizer,
    SyncConfig,
    SyncCounters,
    SyncGroup,
    SyncKey,
    observations_from_group,
)
from mocap_calib.core.matching.tracking import (
    Tracker,
    TrackStep,
    constant_velocity_predict,
)

__all__ = [
    'BLOB_USED',
    'BLOB_GHOST',
    'BLOB_MERGED',
    'BLOB_UNMATCHED',
    'BLOB_REASONS',
    'MatcherConfig',
    'FrameStats',
    'FrameStatsTable',
    'MatchedMarker',
    'MatchedFrameResult',
    'MatchResult',
    'Matcher',
    'match_take',
    'SyncKey',
    'ReleaseReason',
    'SyncConfig',
    'SyncGroup',
    'SyncCounters',
    'StreamSynchronizer',
    'observations_from_group',
    'TrackStep',
    'Tracker',
    'constant_velocity_predict',
]
