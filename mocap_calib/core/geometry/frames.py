"""Coordinate frame names and the body / optical rotation of a camera (REP 103 / 105).

A ROS camera has two frames: its body frame ``<cam>`` (x forward, y left, z up, REP 103)
and its optical frame ``<cam>_optical_frame`` (z forward, x right, y down: the OpenCV
camera coordinates of ``x_cam = R_cw X + t_cw``), a child of the body frame at the same
origin. Images, marker observations and ``CameraInfo`` carry the optical frame in their
``header.frame_id``; ``/tf_static`` has world -> body and body -> optical per camera.
"""

from __future__ import annotations

import numpy as np

from mocap_calib.core.geometry.camera import Array

__all__ = [
    'OPTICAL_SUFFIX',
    'R_BODY_OPTICAL',
    'WORLD_FRAME_CAMERA',
    'body_frame_id',
    'optical_frame_id',
]

OPTICAL_SUFFIX = '_optical_frame'

WORLD_FRAME_CAMERA = 'camera'
"""``world_frame`` kind of a wand-only rig (``calibration.yaml``): a camera's optical
frame (x right, y down, z forward, origin at its centre; mm). Here, not with the wand-only
calibration (:mod:`mocap_calib.core.wand.calibrate`, which exports it too), so a reader of
the kind (the report) does not import that package."""

R_BODY_OPTICAL: Array = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""(3, 3) optical -> body rotation: its columns are the optical x (right), y (down) and
z (forward) axes in the body frame (x forward, y left, z up)."""
R_BODY_OPTICAL.setflags(write=False)


def body_frame_id(camera_name: str) -> str:
    """The camera's body frame: its name (``cam0``)."""
    return camera_name


def optical_frame_id(camera_name: str) -> str:
    """The camera's optical frame (``cam0_optical_frame``)."""
    return camera_name + OPTICAL_SUFFIX
