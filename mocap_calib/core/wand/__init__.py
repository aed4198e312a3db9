"""Calibration from a wand alone: the linear start, the pipeline, the world frame."""

from __future__ import annotations

from mocap_calib.core.wand.calibrate import (
    WORLD_FRAME_CAMERA,
    RigRefinement,
    WandOnlyConfig,
    WandOnlyResult,
    calibrate_wand_only,
    empty_static_samples,
    refine_from_rig,
    refine_on_wand,
    wand_matcher_config,
)
from mocap_calib.core.wand.start import (
    FocalScore,
    PairGeometry,
    WandInit,
    WandInitConfig,
    initial_rig_from_wand,
    label_wand_frames,
    pair_geometry,
    rig_for_focal,
    score_rig,
    two_blob_views,
)
from mocap_calib.core.wand.world import (
    FrameAlignment,
    align_to_static,
    camera_frame_gauge,
    keep_world_of,
    similarity_to_points,
    transform_rig,
)

__all__ = [
    'WORLD_FRAME_CAMERA',
    'WandOnlyConfig',
    'WandOnlyResult',
    'calibrate_wand_only',
    'RigRefinement',
    'refine_from_rig',
    'empty_static_samples',
    'refine_on_wand',
    'wand_matcher_config',
    'FocalScore',
    'PairGeometry',
    'WandInit',
    'WandInitConfig',
    'initial_rig_from_wand',
    'label_wand_frames',
    'pair_geometry',
    'rig_for_focal',
    'score_rig',
    'two_blob_views',
    'FrameAlignment',
    'align_to_static',
    'camera_frame_gauge',
    'keep_world_of',
    'similarity_to_points',
    'transform_rig',
]
