"""Geometry: the camera model, normalized DLT, triangulation and epipolar geometry."""

from __future__ import annotations

from mocap_calib.core.geometry import camera as _camera
from mocap_calib.core.geometry import dlt as _dlt
from mocap_calib.core.geometry import epipolar as _epipolar
from mocap_calib.core.geometry import frames as _frames
from mocap_calib.core.geometry import skew as _skew
from mocap_calib.core.geometry import triangulate as _triangulate
from mocap_calib.core.geometry.camera import *  # noqa: F403
from mocap_calib.core.geometry.dlt import *  # noqa: F403
from mocap_calib.core.geometry.epipolar import *  # noqa: F403
from mocap_calib.core.geometry.frames import *  # noqa: F403
from mocap_calib.core.geometry.skew import *  # noqa: F403
from mocap_calib.core.geometry.triangulate import *  # noqa: F403

# the public names of every module, once each (a module may re-export another's)
__all__ = list(
    dict.fromkeys(
        [
            *_camera.__all__,
            *_dlt.__all__,
            *_epipolar.__all__,
            *_frames.__all__,
            *_skew.__all__,
            *_triangulate.__all__,
        ]
    )
)
