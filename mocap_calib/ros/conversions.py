"""The one conversion module between ROS messages and core types.

Readers use attribute access only, so they accept rclpy messages from live topics and the
message objects ``rosbags`` deserialises from a bag alike (offline replay goes bag ->
deserialise -> these functions -> core, never through fake ROS messages). Writers build
rclpy messages; their message packages are imported lazily so that importing this module
needs no ROS installation.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mocap_calib.core.camera import Array, Camera, Rig
from mocap_calib.core.detect import image_from_buffer, to_gray
from mocap_calib.core.errors import MocapCalibError, ObservationError
from mocap_calib.core.matching import FrameStats, MatchedFrameResult, MatchedMarker
from mocap_calib.core.metrics import ErrorStats
from mocap_calib.core.session import StatusSnapshot

__all__ = [
    'FrameObservation',
    'stamp_to_ns',
    'ns_to_stamp_fields',
    'observation_from_msg',
    'markers_msg',
    'camera_info_msg',
    'rig_msg',
    'rig_from_msg',
    'error_statistic_msgs',
    'tf_message',
    'quaternion_from_rotation',
    'wand_sample_from_matched',
    'status_msg',
    'image_from_msg',
    'image_msg',
    'matched_frame_msg',
    'MatchedFrameObservation',
    'matched_frame_from_msg',
]


@dataclass(frozen=True, slots=True)
class FrameObservation:
    """One camera's blobs in one exposure (MarkerObservations in core form).

    Attributes:
        camera_name: camera.
        frame_index: exposure counter.
        stamp_ns: exposure time, ns.
        uv_px: (N, 2) centroids.
        size_px: (N,) blob diameters (NaN where not given).
        width_px, height_px: image size (0 = unknown).
    """

    camera_name: str
    frame_index: int
    stamp_ns: int
    uv_px: Array
    size_px: Array
    width_px: int
    height_px: int


def stamp_to_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` (``sec``, ``nanosec``) -> integer ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp_fields(stamp_ns: int) -> tuple[int, int]:
    """Integer ns -> (sec, nanosec)."""
    return int(stamp_ns // 1_000_000_000), int(stamp_ns % 1_000_000_000)


_MARKER_FIELDS = (
    'header', 'camera_name', 'frame_index', 'u_px', 'v_px', 'size_px', 'image_width',
    'image_height',
)


def observation_from_msg(msg: Any, *, topic: str = '') -> FrameObservation:
    """MarkerObservations (rclpy or rosbags object) -> :class:`FrameObservation`.

    Raises:
        ObservationError: not a MarkerObservations (e.g. another type recorded on a markers
            topic), u/v of different lengths, non-finite or negative pixels, an empty
            camera name; the message names the topic, camera and frame.
    """
    missing = [f for f in _MARKER_FIELDS if not hasattr(msg, f)]
    if missing:
        kind = getattr(msg, '__msgtype__', type(msg).__name__)
        raise ObservationError(
            f'{topic or "markers"}: a {kind} message is not a MarkerObservations '
            f'(no {", ".join(missing)})'
        )
    where = f'{topic or "markers"}: camera {msg.camera_name!r} frame {int(msg.frame_index)}'
    if not msg.camera_name:
        raise ObservationError(f'{topic or "markers"}: message without camera_name')
    u = np.asarray(msg.u_px, dtype=np.float64)
    v = np.asarray(msg.v_px, dtype=np.float64)
    if u.shape != v.shape:
        raise ObservationError(f'{where}: {u.size} u_px but {v.size} v_px values')
    uv = np.column_stack([u, v]) if u.size else np.zeros((0, 2))
    if not np.all(np.isfinite(uv)):
        raise ObservationError(f'{where}: non-finite centroid')
    w = int(msg.image_width)
    h = int(msg.image_height)
    if uv.size and (
        uv.min() < -0.5 or (w and uv[:, 0].max() > w - 0.5) or (h and uv[:, 1].max() > h - 0.5)
    ):
        raise ObservationError(f'{where}: centroid outside the {w}x{h} image')
    size = np.asarray(msg.size_px, dtype=np.float64)
    if size.size != u.size:
        size = np.full(u.size, np.nan)
    return FrameObservation(
        camera_name=str(msg.camera_name),
        frame_index=int(msg.frame_index),
        stamp_ns=stamp_to_ns(msg.header.stamp),
        uv_px=uv,
        size_px=size,
        width_px=w,
        height_px=h,
    )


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
    msg.u_px = [float(x) for x in obs.uv_px[:, 0]]
    msg.v_px = [float(x) for x in obs.uv_px[:, 1]]
    if np.all(np.isfinite(obs.size_px)):
        msg.size_px = [float(x) for x in obs.size_px]
    msg.intensity = [float(x) for x in intensity]
    msg.image_width = int(obs.width_px)
    msg.image_height = int(obs.height_px)
    return msg


def camera_info_msg(cam: Camera, *, stamp_ns: int) -> Any:
    """Camera -> ``sensor_msgs/CameraInfo`` (monocular: R = I, P = [K | 0]; frame_id = name)."""
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo()
    _header(msg.header, stamp_ns, cam.name)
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


def rig_from_msg(msg: Any) -> Rig:
    """``RigCalibration`` (rclpy or rosbags) -> Rig; ObservationError on malformed content."""
    cams = []
    try:
        for c in msg.cameras:
            cams.append(
                Camera(
                    name=str(c.name),
                    width_px=int(c.image_width),
                    height_px=int(c.image_height),
                    K=np.asarray(c.camera_matrix, dtype=np.float64).reshape(3, 3),
                    dist=(list(c.distortion_coefficients) + [0.0] * 5)[:5],  # type: ignore[arg-type]
                    R_cw=np.asarray(c.rotation_cw, dtype=np.float64).reshape(3, 3),
                    t_cw_mm=np.asarray(c.translation_cw_mm, dtype=np.float64),
                )
            )
        return Rig(tuple(cams))
    except (ValueError, TypeError) as err:
        raise ObservationError(f'rig message {msg.calibration_id!r}: {err}') from err
    except MocapCalibError as err:
        raise ObservationError(f'rig message {msg.calibration_id!r}: {err}') from err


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


def tf_message(rig: Rig, *, stamp_ns: int, world_frame: str) -> Any:
    """Camera poses as ``tf2_msgs/TFMessage``: parent ``world_frame``, child = camera name.

    TF is in metres (REP 103): the camera's optical frame (z forward, x right, y down) at
    its centre, rotation ``R_wc = R_cw^T``.
    """
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    msg = TFMessage()
    for cam in rig.cameras:
        t = TransformStamped()
        _header(t.header, stamp_ns, world_frame)
        t.child_frame_id = cam.name
        c = cam.center_w_mm / 1000.0
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (
            float(c[0]),
            float(c[1]),
            float(c[2]),
        )
        qx, qy, qz, qw = quaternion_from_rotation(cam.R_cw.T)
        t.transform.rotation.x, t.transform.rotation.y = qx, qy
        t.transform.rotation.z, t.transform.rotation.w = qz, qw
        msg.transforms.append(t)
    return msg


def wand_sample_from_matched(
    msg: Any, camera_names: Sequence[str]
) -> tuple[Array, npt.NDArray[np.bool_], float | None]:
    """A MatchedFrame with a valid wand -> ((2, C, 2) px, (2, C) measured mask, length mm).

    Gap-filled observations are left out of the mask (never calibration observations).
    Cameras are mapped by name onto ``camera_names``.

    Raises:
        ObservationError: not two markers, parallel arrays of different lengths, a camera
            index outside the message's cameras, a camera unknown to the rig, a camera
            twice in one marker, or a non-finite measured centroid; the message names the
            frame and track.
    """
    index = {name: i for i, name in enumerate(camera_names)}
    frame = int(msg.frame_index)
    markers = [m for m in msg.markers if m.position_valid][:2]
    if len(markers) != 2:
        raise ObservationError(
            f'/mocap/matched frame {frame}: {len(markers)} valid markers, a wand has 2'
        )
    names = [str(n) for n in msg.camera_names]
    c_count = len(camera_names)
    uv = np.zeros((2, c_count, 2))
    mask = np.zeros((2, c_count), dtype=bool)
    for k, m in enumerate(markers):
        where = f'/mocap/matched frame {frame} track {int(m.track_id)}'
        cams = [int(ci) for ci in m.camera_indices]
        filled = [bool(f) for f in m.filled] or [False] * len(cams)
        if not len(cams) == len(m.u_px) == len(m.v_px) == len(filled):
            raise ObservationError(
                f'{where}: {len(cams)} camera_indices, {len(m.u_px)} u_px, {len(m.v_px)} v_px, '
                f'{len(filled)} filled'
            )
        for j, ci in enumerate(cams):
            if not 0 <= ci < len(names):
                raise ObservationError(
                    f'{where}: camera index {ci} outside the {len(names)} cameras {names}'
                )
            name = names[ci]
            if name not in index:
                raise ObservationError(f'{where}: camera {name!r} is not in the rig')
            if filled[j]:
                continue
            c = index[name]
            if mask[k, c]:
                raise ObservationError(f'{where}: camera {name!r} appears twice')
            u, v = float(m.u_px[j]), float(m.v_px[j])
            if not (np.isfinite(u) and np.isfinite(v)):
                raise ObservationError(f'{where}: camera {name!r}: non-finite centroid')
            uv[k, c] = (u, v)
            mask[k, c] = True
    p = [np.array([m.position_mm.x, m.position_mm.y, m.position_mm.z]) for m in markers]
    return uv, mask, float(np.linalg.norm(p[0] - p[1]))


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


def image_from_msg(msg: Any) -> npt.NDArray[Any]:
    """``sensor_msgs/Image`` (rclpy or rosbags) -> ``(H, W)`` or ``(H, W, 3)`` array.

    A view of the message's buffer where possible (a copy only for padded rows or
    byte-swapped mono16).

    Raises:
        ObservationError: an encoding other than mono8, mono16, bgr8, rgb8, or a buffer
            that does not fit the declared geometry; the message names both.
    """
    return image_from_buffer(
        msg.data,
        encoding=str(msg.encoding),
        width=int(msg.width),
        height=int(msg.height),
        step=int(msg.step) or None,
        is_bigendian=bool(msg.is_bigendian),
    )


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
        mm.camera_indices = [int(c) for c in m.camera_indices]
        mm.u_px = [float(x) for x in m.uv_px[:, 0]]
        mm.v_px = [float(x) for x in m.uv_px[:, 1]]
        mm.filled = [bool(f) for f in m.filled]
        mm.position_valid = bool(m.position_valid)
        if m.position_valid:
            p = m.position_w_mm
            mm.position_mm.x, mm.position_mm.y, mm.position_mm.z = (float(p[0]), float(p[1]),
                                                                    float(p[2]))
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


@dataclass(frozen=True, slots=True)
class MatchedFrameObservation:
    """A MatchedFrame in core form.

    Attributes:
        frame_index: rig frame counter.
        stamp_ns: exposure time, ns.
        camera_names: cameras in rig order (``markers[i].camera_indices`` index them).
        markers: in message order; ``slot`` is that order, ``position_filled`` is False
            (the message carries no predictions), ``reference_camera`` the first camera
            with a measured (not filled) sample, -1 if none.
        stats: blob bookkeeping and ``wand_valid``.
    """

    frame_index: int
    stamp_ns: int
    camera_names: tuple[str, ...]
    markers: tuple[MatchedMarker, ...]
    stats: FrameStats


def matched_frame_from_msg(msg: Any, *, topic: str = '') -> MatchedFrameObservation:
    """``MatchedFrame`` (rclpy or rosbags) -> :class:`MatchedFrameObservation`.

    Raises:
        ObservationError: parallel arrays of different lengths, or a camera index outside
            ``camera_names``; the message names the topic, frame and track.
    """
    frame = int(msg.frame_index)
    names = tuple(str(n) for n in msg.camera_names)
    markers = []
    for slot, m in enumerate(msg.markers):
        where = f'{topic or "matched"}: frame {frame} track {int(m.track_id)}'
        cams = np.asarray(m.camera_indices, dtype=np.int64)
        u = np.asarray(m.u_px, dtype=np.float64)
        v = np.asarray(m.v_px, dtype=np.float64)
        filled = np.asarray(m.filled, dtype=bool)
        if not (cams.size == u.size == v.size == filled.size):
            raise ObservationError(f'{where}: {cams.size} camera_indices, {u.size} u_px, '
                                   f'{v.size} v_px, {filled.size} filled')
        if cams.size and (cams.min() < 0 or cams.max() >= len(names)):
            raise ObservationError(f'{where}: camera index {int(cams.max())} outside the '
                                   f'{len(names)} cameras {list(names)}')
        measured = np.flatnonzero(~filled)
        p = m.position_mm
        markers.append(MatchedMarker(
            track_id=int(m.track_id),
            slot=slot,
            camera_indices=cams,
            uv_px=np.column_stack([u, v]) if u.size else np.zeros((0, 2)),
            filled=filled,
            position_w_mm=np.array([float(p.x), float(p.y), float(p.z)]),
            position_valid=bool(m.position_valid),
            position_filled=False,
            reprojection_rms_px=float(m.reprojection_rms_px),
            reference_camera=int(cams[measured[0]]) if measured.size else -1,
        ))
    stats = FrameStats(
        frame=frame,
        blobs_total=int(msg.blobs_total),
        blobs_used=int(msg.blobs_used),
        blobs_dropped_ghost=int(msg.blobs_dropped_ghost),
        blobs_dropped_merged=int(msg.blobs_dropped_merged),
        blobs_dropped_unmatched=int(msg.blobs_dropped_unmatched),
        wand_valid=bool(msg.wand_valid),
    )
    return MatchedFrameObservation(frame, stamp_to_ns(msg.header.stamp), names,
                                   tuple(markers), stats)
