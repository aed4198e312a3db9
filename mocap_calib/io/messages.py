"""ROS-free readers of messages: observations, images, rigs and matched frames to core types.

Readers use attribute access only, so they accept rclpy messages from live topics and the
message objects ``rosbags`` deserialises from a bag alike. No rclpy and no message package
is imported here; the writers are in :mod:`mocap_calib.ros.conversions`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mocap_calib.core.detection.images import image_from_buffer
from mocap_calib.core.errors import BagError, MocapCalibError, ObservationError
from mocap_calib.core.geometry.camera import Array, Camera, Rig
from mocap_calib.core.matching.results import FrameStats, MatchedMarker

__all__ = [
    'FrameObservation',
    'stamp_to_ns',
    'ns_to_stamp_fields',
    'camera_of_topic',
    'camera_info_topic_of',
    'SensorGeometry',
    'sensor_geometry_from_camera_info',
    'check_image_geometry',
    'observation_from_msg',
    'frame_observation',
    'rig_from_msg',
    'wand_sample_from_matched',
    'image_from_msg',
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
    'header',
    'camera_name',
    'frame_index',
    'u_px',
    'v_px',
    'size_px',
    'image_width',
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
    return frame_observation(
        str(msg.camera_name), int(msg.frame_index), stamp_to_ns(msg.header.stamp),
        np.asarray(msg.u_px, dtype=np.float64), np.asarray(msg.v_px, dtype=np.float64),
        np.asarray(msg.size_px, dtype=np.float64), int(msg.image_width), int(msg.image_height),
        topic=topic,
    )  # fmt: skip


def frame_observation(
    camera_name: str,
    frame_index: int,
    stamp_ns: int,
    u_px: Array,
    v_px: Array,
    size_px: Array,
    width_px: int,
    height_px: int,
    *,
    topic: str = '',
) -> FrameObservation:
    """The fields of one MarkerObservations -> :class:`FrameObservation`, checked as
    :func:`observation_from_msg` says (the typed and the serialized readers share it).

    Raises:
        ObservationError: u/v of different lengths, non-finite or negative pixels, pixels
            outside the image, an empty camera name.
    """
    if not camera_name:
        raise ObservationError(f'{topic or "markers"}: message without camera_name')
    u = np.asarray(u_px, dtype=np.float64)
    v = np.asarray(v_px, dtype=np.float64)
    n = u.size
    w, h = width_px, height_px
    if u.shape != v.shape or u.ndim != 1:
        where = f'{topic or "markers"}: camera {camera_name!r} frame {frame_index}'
        raise ObservationError(f'{where}: {u.size} u_px but {v.size} v_px values')
    uv = np.empty((n, 2))
    uv[:, 0] = u
    uv[:, 1] = v
    # One pass for the usual case: every centroid finite and inside the image (a NaN
    # fails both comparisons; an unknown size bounds only by the largest float).
    if n and not ((uv >= -0.5) & (uv <= _upper_px(w, h))).all():
        where = f'{topic or "markers"}: camera {camera_name!r} frame {frame_index}'
        if not np.all(np.isfinite(uv)):
            raise ObservationError(f'{where}: non-finite centroid')
        raise ObservationError(f'{where}: centroid outside the {w}x{h} image')
    size = np.array(size_px, dtype=np.float64)
    if size.size != n:
        size = np.full(n, np.nan)
    elif n and not ((size >= 0) & (size < np.inf)).all():
        size[~(np.isfinite(size) & (size >= 0))] = np.nan  # a bogus diameter is an unknown one
    return FrameObservation(
        camera_name=camera_name,
        frame_index=frame_index,
        stamp_ns=stamp_ns,
        uv_px=uv,
        size_px=size,
        width_px=w,
        height_px=h,
    )


def _upper_px(width_px: int, height_px: int) -> Array:
    """(2,) the largest centroid (u, v) inside a ``width_px`` x ``height_px`` image (0 =
    unknown: the largest finite float)."""
    return np.array(
        [width_px - 0.5 if width_px else _BIG_PX, height_px - 0.5 if height_px else _BIG_PX]
    )


_BIG_PX = float(np.finfo(np.float64).max)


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
            raise ObservationError(
                f'{where}: {cams.size} camera_indices, {u.size} u_px, '
                f'{v.size} v_px, {filled.size} filled'
            )
        if cams.size and (cams.min() < 0 or cams.max() >= len(names)):
            raise ObservationError(
                f'{where}: camera index {int(cams.max())} outside the '
                f'{len(names)} cameras {list(names)}'
            )
        measured = np.flatnonzero(~filled)
        p = m.position_mm
        markers.append(
            MatchedMarker(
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
            )
        )
    stats = FrameStats(
        frame=frame,
        blobs_total=int(msg.blobs_total),
        blobs_used=int(msg.blobs_used),
        blobs_dropped_ghost=int(msg.blobs_dropped_ghost),
        blobs_dropped_merged=int(msg.blobs_dropped_merged),
        blobs_dropped_unmatched=int(msg.blobs_dropped_unmatched),
        wand_valid=bool(msg.wand_valid),
    )
    return MatchedFrameObservation(
        frame, stamp_to_ns(msg.header.stamp), names, tuple(markers), stats
    )


def camera_of_topic(topic: str) -> str:
    """Camera name of an image topic: the namespace segment before the last name.

    ``/cam0/image_raw`` -> ``cam0``; ``/mocap/cam0/image_raw`` -> ``cam0``.
    """
    parts = [p for p in topic.split('/') if p]
    if len(parts) < 2:
        raise BagError(f'topic {topic!r}: no namespace to take a camera name from')
    return parts[-2]


def camera_info_topic_of(image_topic: str) -> str:
    """The ``camera_info`` topic beside an image topic, as image_transport pairs them.

    ``/mocap/cam0/image_raw`` -> ``/mocap/cam0/camera_info``.
    """
    head, _, _ = image_topic.rstrip('/').rpartition('/')
    return f'{head}/camera_info'


@dataclass(frozen=True, slots=True)
class SensorGeometry:
    """Where an image's pixels lie on the sensor a camera driver's CameraInfo describes.

    ``sensor_msgs/CameraInfo`` (REP 104) gives the size the camera is calibrated at
    (``width``, ``height``) and how an image is taken from it: a region of interest
    (``roi``, all zero = the whole sensor) read out with ``binning_x`` x ``binning_y``
    pixels summed into one (0 or 1 = none). Image pixel (u, v) is sensor pixel
    ``(u * binning_x + x_offset, v * binning_y + y_offset)``, the convention of
    image_geometry's ``PinholeCameraModel``.

    Attributes:
        width_px, height_px: the calibrated (full) sensor size, px.
        binning_x, binning_y: >= 1.
        x_offset_px, y_offset_px: the region of interest's top-left corner, sensor px.
        roi_width_px, roi_height_px: the region's size, sensor px (the whole sensor
            when the message's roi is zero).
    """

    width_px: int
    height_px: int
    binning_x: int = 1
    binning_y: int = 1
    x_offset_px: int = 0
    y_offset_px: int = 0
    roi_width_px: int = 0
    roi_height_px: int = 0

    @property
    def image_size_px(self) -> tuple[int, int]:
        """(width, height) the camera's images have, px."""
        w = self.roi_width_px or self.width_px
        h = self.roi_height_px or self.height_px
        return w // self.binning_x, h // self.binning_y

    @property
    def is_identity(self) -> bool:
        """True when image pixels are sensor pixels (no binning, no region)."""
        return (self.binning_x, self.binning_y, self.x_offset_px, self.y_offset_px) == (1, 1, 0, 0)

    def to_sensor_px(self, uv_px: npt.ArrayLike) -> Array:
        """(N, 2) image px -> (N, 2) sensor px."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        if self.is_identity:
            return uv
        scale = np.array([self.binning_x, self.binning_y], dtype=np.float64)
        offset = np.array([self.x_offset_px, self.y_offset_px], dtype=np.float64)
        return uv * scale + offset

    def size_to_sensor_px(self, size_px: npt.ArrayLike) -> Array:
        """(N,) blob diameters, image px -> sensor px (the mean of the two binnings)."""
        size = np.asarray(size_px, dtype=np.float64)
        return size * (0.5 * (self.binning_x + self.binning_y))


def sensor_geometry_from_camera_info(msg: Any, *, where: str) -> SensorGeometry | None:
    """A driver's ``sensor_msgs/CameraInfo`` (rclpy or rosbags) -> its :class:`SensorGeometry`.

    None when the message gives no size (``width`` or ``height`` 0: the driver does not
    know it); the images then stand for themselves.

    Raises:
        ObservationError: a region of interest outside the sensor, naming ``where``.
    """
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        return None
    roi = msg.roi
    geo = SensorGeometry(
        width_px=width,
        height_px=height,
        binning_x=max(int(msg.binning_x), 1),
        binning_y=max(int(msg.binning_y), 1),
        x_offset_px=int(roi.x_offset),
        y_offset_px=int(roi.y_offset),
        roi_width_px=int(roi.width),
        roi_height_px=int(roi.height),
    )
    right = geo.x_offset_px + (geo.roi_width_px or width)
    bottom = geo.y_offset_px + (geo.roi_height_px or height)
    if right > width or bottom > height:
        raise ObservationError(
            f'{where}: CameraInfo roi (x_offset {geo.x_offset_px}, y_offset '
            f'{geo.y_offset_px}, width {geo.roi_width_px}, height {geo.roi_height_px}) '
            f'reaches outside its {width}x{height} sensor'
        )
    return geo


def check_image_geometry(
    geometry: SensorGeometry, width_px: int, height_px: int, *, where: str
) -> None:
    """Refuse an image whose size is not the one its CameraInfo announces.

    Raises:
        ObservationError: naming ``where``, both sizes and the CameraInfo's binning / roi.
    """
    if (width_px, height_px) != geometry.image_size_px:
        w, h = geometry.image_size_px
        raise ObservationError(
            f'{where}: image {width_px}x{height_px} px, its camera_info announces {w}x{h} '
            f'(sensor {geometry.width_px}x{geometry.height_px}, binning '
            f'{geometry.binning_x}x{geometry.binning_y}, roi {geometry.roi_width_px}x'
            f'{geometry.roi_height_px} at ({geometry.x_offset_px}, {geometry.y_offset_px}))'
        )
