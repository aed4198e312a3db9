"""Message writers: core types -> rclpy messages (readers: :mod:`mocap_calib.io.messages`).

The readers need no ROS and serve live nodes and offline bag replay alike (bag ->
deserialise -> :mod:`mocap_calib.io.messages` -> core, never through fake ROS messages).
The writers build rclpy messages; their message packages are imported lazily so that
importing this module needs no ROS installation.
"""

from __future__ import annotations

import array
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from mocap_calib.core.detection.images import to_gray
from mocap_calib.core.error_stats import ErrorStats
from mocap_calib.core.geometry.camera import Array, Camera, Rig
from mocap_calib.core.geometry.frames import R_BODY_OPTICAL, body_frame_id, optical_frame_id
from mocap_calib.core.matching.results import MatchedFrameResult
from mocap_calib.core.session import StatusSnapshot
from mocap_calib.io.messages import FrameObservation, ns_to_stamp_fields

__all__ = [
    'markers_msg',
    'camera_info_msg',
    'rig_msg',
    'error_statistic_msgs',
    'tf_message',
    'quaternion_from_rotation',
    'status_msg',
    'image_msg',
    'matched_frame_msg',
]


def _typed(values: Sequence[float] | Array, typecode: str) -> array.array[Any]:
    """``values`` as an ``array.array`` of ``typecode`` (``'d'`` float64, ``'f'`` float32,
    ``'H'`` uint16), built from the numpy buffer in one copy: a message's array field takes
    it as is (a list is checked element by element in Python, 30-100 us per message)."""
    dtype = {'d': '=f8', 'f': '=f4', 'H': '=u2'}[typecode]
    out = array.array(typecode)
    out.frombytes(np.ascontiguousarray(values, dtype=dtype).tobytes())
    return out


def _header(msg_header: Any, stamp_ns: int, frame_id: str) -> None:
    sec, nsec = ns_to_stamp_fields(stamp_ns)
    msg_header.stamp.sec = sec
    msg_header.stamp.nanosec = nsec
    msg_header.frame_id = frame_id


def markers_msg(
    obs: FrameObservation, *, intensity: Sequence[float] | Array = (), frame_id: str = ''
) -> Any:
    """:class:`FrameObservation` -> ``mocap_calib_msgs/MarkerObservations``.

    ``header.frame_id`` is ``frame_id`` (e.g. the image's optical frame), else the camera
    name.
    """
    from mocap_calib_msgs.msg import MarkerObservations

    msg = MarkerObservations()
    _header(msg.header, obs.stamp_ns, frame_id or obs.camera_name)
    msg.camera_name = obs.camera_name
    msg.frame_index = int(obs.frame_index)
    msg.u_px = _typed(obs.uv_px[:, 0], 'd')
    msg.v_px = _typed(obs.uv_px[:, 1], 'd')
    if np.all(np.isfinite(obs.size_px)):
        msg.size_px = _typed(obs.size_px, 'f')
    msg.intensity = _typed(intensity, 'f')
    msg.image_width = int(obs.width_px)
    msg.image_height = int(obs.height_px)
    return msg


def camera_info_msg(cam: Camera, *, stamp_ns: int) -> Any:
    """Camera -> ``sensor_msgs/CameraInfo`` (monocular: R = I, P = [K | 0]; frame_id = the
    camera's optical frame, ``cam0_optical_frame``, REP 105)."""
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo()
    _header(msg.header, stamp_ns, optical_frame_id(cam.name))
    msg.width = int(cam.width_px)
    msg.height = int(cam.height_px)
    msg.distortion_model = 'plumb_bob'
    msg.d = [float(x) for x in cam.dist]
    msg.k = [float(x) for x in cam.K.ravel()]
    msg.r = [float(x) for x in np.eye(3).ravel()]
    msg.p = [float(x) for x in np.hstack([cam.K, np.zeros((3, 1))]).ravel()]
    return msg


def error_statistic_msgs(stats: Iterable[ErrorStats]) -> list[Any]:
    """ErrorStats -> ``mocap_calib_msgs/ErrorStatistic`` list."""
    from mocap_calib_msgs.msg import ErrorStatistic

    out = []
    for s in stats:
        m = ErrorStatistic()
        m.name = s.name
        m.unit = s.unit
        m.mean, m.sd, m.min, m.max = (float(v) for v in (s.mean, s.sd, s.min, s.max))
        m.count = int(s.count)
        out.append(m)
    return out


def rig_msg(
    rig: Rig,
    *,
    stamp_ns: int,
    world_frame: str,
    calibration_id: str,
    method: str,
    errors: Iterable[ErrorStats] = (),
    gates_passed: bool,
    message: str,
    reprojection_rms_px: Sequence[float] | None = None,
    sample_counts: Sequence[int] | None = None,
    coverage: Sequence[float] | None = None,
) -> Any:
    """Rig -> ``mocap_calib_msgs/RigCalibration``."""
    from mocap_calib_msgs.msg import CameraCalibration, RigCalibration

    msg = RigCalibration()
    _header(msg.header, stamp_ns, world_frame)
    msg.calibration_id = calibration_id
    msg.method = method
    for i, cam in enumerate(rig.cameras):
        c = CameraCalibration()
        c.name = cam.name
        c.image_width = int(cam.width_px)
        c.image_height = int(cam.height_px)
        c.camera_matrix = [float(x) for x in cam.K.ravel()]
        c.distortion_model = 'plumb_bob'
        c.distortion_coefficients = [float(x) for x in cam.dist]
        c.rotation_cw = [float(x) for x in cam.R_cw.ravel()]
        c.translation_cw_mm = [float(x) for x in cam.t_cw_mm]
        c.reprojection_rms_px = float(reprojection_rms_px[i]) if reprojection_rms_px else 0.0
        c.sample_count = int(sample_counts[i]) if sample_counts else 0
        c.coverage_fraction = float(coverage[i]) if coverage else 0.0
        msg.cameras.append(c)
    msg.errors = error_statistic_msgs(errors)
    msg.gates_passed = bool(gates_passed)
    msg.message = message
    return msg


def quaternion_from_rotation(R: Array) -> tuple[float, float, float, float]:
    """Rotation matrix (3, 3) -> unit quaternion (x, y, z, w), w >= 0."""
    m = R
    tr = float(np.trace(m))
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        w, x, y, z = (
            0.25 * s,
            (m[2, 1] - m[1, 2]) / s,
            (m[0, 2] - m[2, 0]) / s,
            (m[1, 0] - m[0, 1]) / s,
        )
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.zeros(3)
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        w = (m[k, j] - m[j, k]) / s
        x, y, z = q
    quat = np.array([x, y, z, w], dtype=np.float64)
    quat /= np.linalg.norm(quat)
    if quat[3] < 0:
        quat = -quat
    return float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])


def tf_message(rig: Rig, *, stamp_ns: int, world_frame: str, unit_mm: float = 1.0) -> Any:
    """Camera poses as ``tf2_msgs/TFMessage``, two transforms per camera (REP 103 / 105).

    ``world_frame`` -> ``<cam>`` (the body frame: x forward, y left, z up) at the camera
    centre, in metres, rotation ``R_wc R_bo^T``; ``<cam>`` -> ``<cam>_optical_frame`` (z
    forward, x right, y down: the OpenCV camera frame), no translation, rotation ``R_bo``
    (:data:`~mocap_calib.core.geometry.frames.R_BODY_OPTICAL`). World -> optical is thus
    ``R_wc = R_cw^T``. ``unit_mm``: the length of the rig's unit (the capture's), mm: 10
    for a capture in cm (``GateConfig.unit_mm``).
    """
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    def transform(parent: str, child: str, R: Array, c_m: Array) -> Any:
        t = TransformStamped()
        _header(t.header, stamp_ns, parent)
        t.child_frame_id = child
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (
            float(c_m[0]),
            float(c_m[1]),
            float(c_m[2]),
        )
        qx, qy, qz, qw = quaternion_from_rotation(R)
        t.transform.rotation.x, t.transform.rotation.y = qx, qy
        t.transform.rotation.z, t.transform.rotation.w = qz, qw
        return t

    msg = TFMessage()
    for cam in rig.cameras:
        body = body_frame_id(cam.name)
        R_wb = cam.R_cw.T @ R_BODY_OPTICAL.T
        centre_m = cam.center_w_mm * (unit_mm / 1000.0)
        msg.transforms.append(transform(world_frame, body, R_wb, centre_m))
        msg.transforms.append(
            transform(body, optical_frame_id(cam.name), R_BODY_OPTICAL, np.zeros(3))
        )
    return msg


def status_msg(snap: StatusSnapshot, *, stamp_ns: int) -> Any:
    """Session snapshot -> ``mocap_calib_msgs/CalibrationStatus``."""
    from mocap_calib_msgs.msg import CalibrationStatus

    msg = CalibrationStatus()
    _header(msg.header, stamp_ns, '')
    msg.state = int(snap.state)
    msg.state_name = snap.state.name.lower()
    msg.mode = snap.mode
    msg.camera_names = list(snap.camera_names)
    msg.static_marker_counts = [int(x) for x in snap.static_marker_counts]
    msg.wand_sample_counts = [int(x) for x in snap.wand_sample_counts]
    msg.coverage_fraction = [float(x) for x in snap.coverage_fraction]
    msg.coverage_cols = int(snap.coverage_cols)
    msg.coverage_rows = int(snap.coverage_rows)
    msg.coverage_cells = [int(x) for x in snap.coverage_cells]
    msg.min_samples_per_camera = int(snap.min_samples_per_camera)
    msg.min_coverage = float(snap.min_coverage)
    msg.wand_frames = int(snap.wand_frames)
    msg.wand_frames_target = int(snap.wand_frames_target)
    msg.progress = float(snap.progress)
    msg.live_wand_length_error_mm = float(snap.live_wand_length_error_mm)
    msg.message = snap.message
    return msg


def image_msg(image: npt.NDArray[Any], *, encoding: str, stamp_ns: int, frame_id: str) -> Any:
    """``(H, W)`` uint8/uint16 or ``(H, W, 3)`` uint8 array -> ``sensor_msgs/Image`` (packed rows).

    Raises:
        ObservationError: an encoding other than mono8, mono16, bgr8, rgb8, or an array
            that does not match it.
    """
    from sensor_msgs.msg import Image

    to_gray(image, encoding)  # validates the array against the encoding
    data = np.ascontiguousarray(image)
    msg = Image()
    _header(msg.header, stamp_ns, frame_id)
    msg.height, msg.width = int(data.shape[0]), int(data.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = int(data.dtype.byteorder == '>')
    msg.step = int(data.strides[0])
    msg.data = data.tobytes()
    return msg


def matched_frame_msg(result: MatchedFrameResult, *, stamp_ns: int, world_frame: str) -> Any:
    """Matcher result of one frame -> ``mocap_calib_msgs/MatchedFrame``.

    One MatchedMarker per live slot (slot order); ``camera_indices`` index
    ``result.camera_names`` (rig order); ``position_mm`` is written only where it was
    triangulated this frame (``position_valid``), zero otherwise (a gap-filled prediction
    is not a measurement).
    """
    from mocap_calib_msgs.msg import MatchedFrame
    from mocap_calib_msgs.msg import MatchedMarker as MarkerMsg

    msg = MatchedFrame()
    _header(msg.header, stamp_ns, world_frame)
    msg.frame_index = int(result.frame)
    msg.camera_names = list(result.camera_names)
    for m in result.markers:
        mm = MarkerMsg()
        mm.track_id = int(m.track_id)
        mm.camera_indices = _typed(m.camera_indices, 'H')
        mm.u_px = _typed(m.uv_px[:, 0], 'd')
        mm.v_px = _typed(m.uv_px[:, 1], 'd')
        mm.filled = np.asarray(m.filled, dtype=bool).tolist()
        mm.position_valid = bool(m.position_valid)
        if m.position_valid:
            p = m.position_w_mm
            mm.position_mm.x, mm.position_mm.y, mm.position_mm.z = (
                float(p[0]),
                float(p[1]),
                float(p[2]),
            )
            mm.reprojection_rms_px = float(m.reprojection_rms_px)
        msg.markers.append(mm)
    st = result.stats
    msg.blobs_total = int(st.blobs_total)
    msg.blobs_used = int(st.blobs_used)
    msg.blobs_dropped_ghost = int(st.blobs_dropped_ghost)
    msg.blobs_dropped_merged = int(st.blobs_dropped_merged)
    msg.blobs_dropped_unmatched = int(st.blobs_dropped_unmatched)
    msg.wand_valid = bool(st.wand_valid)
    return msg
