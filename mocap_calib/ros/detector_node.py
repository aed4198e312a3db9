"""Detector node ``detector``: camera images -> marker blobs, for one or several cameras.

Per camera ``<cam>`` of the ``cameras`` parameter:

* subscribes ``image_topics[i]`` (default ``/mocap/<cam>/image_raw``), ``sensor_msgs/Image``
  with the sensor-data QoS (best effort, depth 5);
* subscribes the ``camera_info`` beside each image topic (``/mocap/<cam>/camera_info``, as
  image_transport pairs them), the camera driver's, sensor-data QoS: with one, the blobs
  are published in sensor pixels and with the sensor's size (binning and region of
  interest undone, :class:`~mocap_calib.io.messages.SensorGeometry`); an image of
  another size than it announces is detected as it is and logged once; without one
  (cameras that publish no camera_info) the image stands for the sensor;
* publishes ``/mocap/<cam>/markers``, ``mocap_calib_msgs/MarkerObservations`` (reliable,
  depth 100; the matcher and calibrator subscribe reliable, depth 1000), with the image's
  header stamp and frame id;
* publishes what it took and sent on ``/mocap/progress`` (per image topic, per markers
  topic; :mod:`mocap_calib.ros.progress`): a replay of images is paced by it, so that no
  image waits in a queue it could be lost from, and ends only when every image was taken.

``frame_index`` is a per-camera counter of the images received on the camera's topic
(0 = the first), so a gap in it shows a refused image. It is *not* shared across
cameras: the matcher pairs the cameras' observations by header stamp.

The detector parameters are the fields of
:class:`~mocap_calib.core.detection.config.DetectorConfig`
(declared with ranges; an update is refused unless the whole config stays valid).
``mode: tracked`` keeps each camera's blobs from frame to frame
(:func:`~mocap_calib.core.detection.tracked.track_markers`: ROIs predicted from the last
frames, a full scan when a blob is lost or appears); a change of image size restarts it.
Encodings other than mono8, mono16, bgr8, rgb8 and malformed images are counted and
logged once per cause; a change of image size or encoding is logged once and restarts
the reflection-mask learning (``reflection_mask_frames`` > 0: the first N frames of each
camera, which must show the empty volume, are detected unmasked and then learn the mask).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from mocap_calib_msgs.msg import MarkerObservations
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from mocap_calib.core.detection import kernels, measure
from mocap_calib.core.detection.config import ENCODINGS, DetectorConfig
from mocap_calib.core.detection.detector import detect_image, learn_reflection_mask
from mocap_calib.core.detection.results import RejectCounts
from mocap_calib.core.detection.tracked import TrackState, track_markers
from mocap_calib.core.errors import ConfigError, MocapCalibError
from mocap_calib.io import messages
from mocap_calib.ros import conversions as conv
from mocap_calib.ros.node_parameters import parameters_elsewhere
from mocap_calib.ros.params import ConfigParameters, declare_node_parameter, strict_parameters
from mocap_calib.ros.progress import ProgressPublisher
from mocap_calib.ros.spin import run_node
from mocap_calib.ros.warn_once import WarnOnce

__all__ = ['DetectorNode', 'main']

_BIG = 1e6
_BOUNDS: dict[str, tuple[float, float]] = {
    'min_area_px': (0.0, _BIG),
    'max_area_px': (0.0, _BIG),
    'min_circularity': (0.0, 1.0),
    'max_aspect': (1.0, 100.0),
    'border_margin_px': (0, 1000),
    'blur_sigma_px': (0.0, 100.0),
    'blur_kernel_px': (0, 99),
    'close_kernel_px': (1, 99),
    'stride': (1, 64),
    'threshold_dn': (0.0, 65535.0),
    'threshold_k_sigma': (0.0, 1000.0),
    'min_contrast_dn': (0.0, 65535.0),
    'roi_half_size_px': (4, 256),
    'weight_k_sigma': (0.0, 100.0),
    'subpix_win_px': (1, 64),
    'subpix_max_iter': (1, 1000),
    'subpix_eps_px': (0.0, 10.0),
    'saturation_level_dn': (-1.0, 65535.0),
    'min_plateau_px': (1, 100000),
    'max_foreground_fraction': (0.0, 1.0),
    'max_candidates': (1, 100000),
    'mask_min_fraction': (0.0, 1.0),
    'mask_dilation_px': (0, 100),
    'track_max_shift_px': (0.0, 1000.0),
    'track_rescan_frames': (1, 1000000),
}


@dataclass
class _Camera:
    """Bookkeeping of one camera stream (touched only by that camera's callback)."""

    name: str
    publisher: Any
    topic: str = ''
    received: int = 0
    published: int = 0
    refused: Counter[str] = field(default_factory=Counter)
    rejected: RejectCounts = field(default_factory=RejectCounts)
    geometry: tuple[int, int, str] | None = None
    mask: Any = None
    learning: list[Any] = field(default_factory=list)
    sensor: messages.SensorGeometry | None = None  # from the driver's camera_info
    track: TrackState | None = None
    full_scans: int = 0


class DetectorNode(Node):
    """Node ``detector``; keyword arguments go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('detector', **kwargs)
        cameras = declare_node_parameter(
            self, 'cameras', ['cam0', 'cam1', 'cam2', 'cam3'], 'Camera names served.'
        )
        topics = declare_node_parameter(
            self,
            'image_topics',
            Parameter.Type.STRING_ARRAY,
            'Image topic per camera (same order); unset = /mocap/<cam>/image_raw.',
        )
        self._mask_frames = declare_node_parameter(
            self,
            'reflection_mask_frames',
            0,
            'Frames of the empty volume per camera that learn the reflection mask; 0 = no mask.',
            bounds=(0, 10000),
        )
        reliable = declare_node_parameter(
            self,
            'image_reliable',
            False,
            'Subscribe the images reliably, keeping all (a slow detector queues them '
            'instead of losing the oldest), instead of with the sensor-data profile: for '
            'replaying a recording, where every frame must arrive; live cameras use the '
            'sensor-data profile.',
        )
        image_qos = (
            QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
            if reliable
            else qos_profile_sensor_data
        )
        topics = list(topics or (f'/mocap/{c}/image_raw' for c in cameras))
        if not cameras or len(topics) != len(cameras) or len(set(cameras)) != len(cameras):
            raise ConfigError(
                f'detector: cameras {list(cameras)} must be unique and non-empty, '
                f'with one image topic each (got {topics})'
            )
        self._params = ConfigParameters(
            self, DetectorConfig, bounds=_BOUNDS, none_values={'saturation_level_dn': -1.0}
        )
        strict_parameters(self, parameters_elsewhere('detector'))
        self._once = WarnOnce(self)
        if measure.COMPILED:  # compiled (or loaded from the cache) before the first image
            kernels.warm()
        self._cameras: dict[str, _Camera] = {}
        # What the callbacks took and published, on /mocap/progress: a replay paces by it.
        self._progress = ProgressPublisher(
            self, inputs=topics, outputs=[f'/mocap/{c}/markers' for c in cameras]
        )
        for name, topic in zip(cameras, topics, strict=True):
            pub = self.create_publisher(MarkerObservations, f'/mocap/{name}/markers', 100)
            cam = self._cameras[name] = _Camera(name, pub, topic)
            group = MutuallyExclusiveCallbackGroup()
            self.create_subscription(
                Image, topic, partial(self._on_image, cam), image_qos, callback_group=group
            )
            self.create_subscription(
                CameraInfo,
                messages.camera_info_topic_of(topic),
                partial(self._on_camera_info, cam),
                qos_profile_sensor_data,
                callback_group=group,
            )
            self.get_logger().info(f'{name}: {topic} -> /mocap/{name}/markers')

    @property
    def config(self) -> DetectorConfig:
        """The current detector configuration."""
        return self._params.config

    @property
    def counts(self) -> dict[str, dict[str, Any]]:
        """Per camera: images received, observations published, refusals by cause, the
        sensor geometry of its camera_info (None without one), and (``mode: tracked``) the
        frames that needed a full scan."""
        return {
            c.name: {
                'received': c.received,
                'published': c.published,
                'refused': dict(c.refused),
                'rejected': c.rejected.as_dict(),
                'masked': c.mask is not None,
                'sensor': c.sensor,
                'full_scans': c.full_scans,
            }
            for c in self._cameras.values()
        }

    def _on_camera_info(self, cam: _Camera, msg: Any) -> None:
        try:
            sensor = messages.sensor_geometry_from_camera_info(msg, where=cam.name)
        except MocapCalibError as err:
            self._once(f'{cam.name} camera_info', f'{cam.name}: camera_info ignored: {err}')
            return
        if sensor != cam.sensor and sensor is not None and not sensor.is_identity:
            self.get_logger().info(f'{cam.name}: images read on the sensor of its camera_info '
                                   f'({sensor})')  # fmt: skip
        cam.sensor = sensor

    def _on_image(self, cam: _Camera, msg: Any) -> None:
        try:
            self._detect(cam, msg)
        finally:  # taken, whatever became of it (the acknowledgement a replay waits for)
            self._progress.took(cam.topic)

    def _detect(self, cam: _Camera, msg: Any) -> None:
        index = cam.received
        cam.received += 1
        if msg.encoding not in ENCODINGS:
            cam.refused[f'encoding {msg.encoding}'] += 1
            self._once(
                f'{cam.name} encoding {msg.encoding}',
                f'{cam.name}: images in encoding '
                f'{msg.encoding!r} are refused (supported: {", ".join(ENCODINGS)})',
            )
            return
        geometry = (int(msg.width), int(msg.height), str(msg.encoding))
        if geometry != cam.geometry:
            if cam.geometry is not None:
                self.get_logger().warning(
                    f'{cam.name}: image changed from {cam.geometry} to '
                    f'{geometry} (width, height, encoding)'
                )
            cam.geometry, cam.mask, cam.learning, cam.track = geometry, None, [], None
        config = self._params.config
        try:
            image = messages.image_from_msg(msg)
            if self._mask_frames and cam.mask is None:
                self._learn(cam, image, msg.encoding, config)
            if config.mode == 'tracked':
                det, cam.track = track_markers(
                    image, config, cam.track, encoding=msg.encoding, mask=cam.mask
                )
                cam.full_scans += cam.track.scanned
            else:
                det = detect_image(image, msg.encoding, config, mask=cam.mask)
        except MocapCalibError as err:
            cam.refused[f'malformed {geometry}'] += 1
            self._once(f'{cam.name} malformed {geometry}', f'{cam.name}: image refused: {err}')
            return
        cam.rejected = cam.rejected + det.rejected
        uv, size, (width, height) = det.uv_px, det.size_px, geometry[:2]
        sensor = cam.sensor
        if sensor is not None and sensor.image_size_px != (width, height):
            self._once(f'{cam.name} size {geometry}', f'{cam.name}: images of {width}x{height}'
                       f' px, its camera_info announces {sensor.image_size_px}: blobs '
                       'published in image pixels')  # fmt: skip
        elif sensor is not None:
            uv, size = sensor.to_sensor_px(uv), sensor.size_to_sensor_px(size)
            width, height = sensor.width_px, sensor.height_px
        obs = messages.FrameObservation(
            camera_name=cam.name,
            frame_index=index,
            stamp_ns=messages.stamp_to_ns(msg.header.stamp),
            uv_px=uv,
            size_px=size,
            width_px=width,
            height_px=height,
        )
        cam.publisher.publish(
            conv.markers_msg(obs, intensity=det.intensity, frame_id=msg.header.frame_id)
        )
        cam.published += 1
        self._progress.sent(f'/mocap/{cam.name}/markers')

    def _learn(self, cam: _Camera, image: Any, encoding: str, config: DetectorConfig) -> None:
        cam.learning.append(image)
        if len(cam.learning) >= self._mask_frames:
            cam.mask = learn_reflection_mask(cam.learning, config, encoding=encoding)
            cam.learning = []
            self.get_logger().info(
                f'{cam.name}: reflection mask learned from '
                f'{self._mask_frames} frames, {int(cam.mask.sum())} px masked'
            )


def main(args: list[str] | None = None) -> None:
    """``ros2 run mocap_calib detector_node``."""
    run_node('detector_node', DetectorNode, args)
