"""Geometry: the camera model, normalized DLT, triangulation and epipolar geometry."""

from __future__ import annotations

from mocap_calib.core.geometry.camera import (
    Array,
    Camera,
    Rig,
    distort_normalized,
    rotation_from_rvec,
    rvec_from_rotation,
    undistort_normalized,
)
from mocap_calib.core.geometry.dlt import (
    camera_from_projection,
    decompose_projection,
    dlt_resection,
    dlt_residual_px,
    estimate_distortion,
    hartley_normalization_2d,
    hartley_normalization_3d,
)
from mocap_calib.core.geometry.epipolar import (
    IMAGE_TERMS,
    ImageTerm,
    RigGeometry,
    assign_gated,
    epipolar_distance_px,
    fundamental_from_projections,
    fundamental_matrices,
    image_distance_px,
    match_pair,
    pair_cost_px,
)
from mocap_calib.core.geometry.triangulate import (
    reprojection_px,
    triangulate,
    triangulate_normalized,
    undistort_views,
)

__all__ = [
    'Array',
    'Camera',
    'Rig',
    'distort_normalized',
    'undistort_normalized',
    'rotation_from_rvec',
    'rvec_from_rotation',
    'hartley_normalization_2d',
    'hartley_normalization_3d',
    'dlt_resection',
    'dlt_residual_px',
    'decompose_projection',
    'estimate_distortion',
    'camera_from_projection',
    'ImageTerm',
    'IMAGE_TERMS',
    'RigGeometry',
    'fundamental_from_projections',
    'fundamental_matrices',
    'epipolar_distance_px',
    'image_distance_px',
    'pair_cost_px',
    'assign_gated',
    'match_pair',
    'undistort_views',
    'triangulate',
    'triangulate_normalized',
    'reprojection_px',
]
