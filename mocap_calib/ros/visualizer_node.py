"""Visualizer node ``visualizer``: RViz markers and per-camera diagnostics of the rig.

A node of its own, so that the calibrator stays thin and a slow display never delays it.

Subscribes ``/mocap/rig`` (RigCalibration, transient local), ``/mocap/calibration/status``,
``/mocap/matched`` and ``/mocap/<cam>/markers`` for every camera of ``cameras``.
Publishes, at ``marker_rate_hz``, ``/mocap/markers_viz`` (``visualization_msgs/MarkerArray``,
metres, in the rig's world frame): namespace ``frustums`` (one LINE_LIST per camera:
the image corners back-projected, distortion included, to ``frustum_depth_mm``; green
for a calibration that passed its gates, yellow for the initial one, red for a camera in
ERROR), ``camera_names`` (text), ``frame`` (the static object's markers and axes), and
``wand`` (the latest matched markers and the wand between them, drawn for 0.5 s after
the frame came; green within ``wand_length_tol_mm`` of the nominal length, orange
otherwise), and ``volume`` (the covered volume: one translucent cube of
``volume_cell_mm`` per cell the triangulated wand markers have visited while the
calibrator collects the wand, kept until the next calibration starts). The rig, the
matched markers, the frame and the nominal wand length (``wand_length_mm`` or the
frame's) are in ``unit``, the capture's (the calibrator's ``gates.unit``), as the
calibrator's ``wand_length_mm`` is; ``wand_length_tol_mm``, ``frustum_depth_mm`` and
``volume_cell_mm`` are millimetres whatever it is, converted into it, and the markers
are converted from it to metres. At
``diagnostics_rate_hz`` it publishes ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``),
one status per camera (``mocap_calib: <cam>``, hardware id = camera name):

* ERROR: no observations on ``/mocap/<cam>/markers`` for ``stale_after_s``;
  WARN while none has come yet;
* WARN: too few markers: while the calibrator captures the static frame (or collects
  the wand), the median blob count of the last ``window_frames`` frames is below the
  static object's marker count (or 2);
* WARN: high residual: the RMS distance, over the last ``window_frames`` matched frames,
  between the camera's measured blobs and the projection of their triangulated markers
  exceeds ``max_residual_px`` (ERROR beyond three times that): a camera bumped since
  its calibration shows here first.

The camera streams and the matched frames (5 x 240 Hz with 4 cameras) are taken as
serialized bytes (:mod:`mocap_calib.io.cdr`) by a thread of their own outside the
executor (:mod:`mocap_calib.ros.intake`, as the matcher and the calibrator take them; the
executor's callbacks hold its lock): through the executor, with rclpy's message objects,
each cost about a millisecond of CPU, more than the node's share of two cores at 240 Hz.

The geometry (frustum corners, residuals, covered volume) and the health bookkeeping are
in :mod:`mocap_calib.core.monitoring`; the node only converts and publishes.
"""

from __future__ import annotations

import math
import threading
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mocap_calib_msgs.msg import (
    CalibrationStatus,
    MarkerObservations,
    MatchedFrame,
    RigCalibration,
)
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import MarkerArray

from mocap_calib.core.errors import ConfigError, MocapCalibError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.monitoring import (
    ERROR,
    OK,
    CameraHealth,
    HealthConfig,
    VolumeCoverage,
    camera_residuals_px,
    expected_markers,
    frustum_segments_w_mm,
    object_segments_w_mm,
    starts_new_run,
    wand_within,
)
from mocap_calib.core.session import State
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.core.units import LENGTH_UNITS_MM
from mocap_calib.io import cdr, messages
from mocap_calib.ros.intake import STREAM_DEPTH, Intake
from mocap_calib.ros.node_parameters import parameters_elsewhere
from mocap_calib.ros.params import declare_node_parameter, strict_parameters
from mocap_calib.ros.rviz_markers import marker_msg
from mocap_calib.ros.spin import run_node
from mocap_calib.ros.warn_once import WarnOnce

__all__ = ['VisualizerNode', 'main']

RIG_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)

_WAND_SHOWN_S = 0.5  # the live wand is drawn this long after its matched frame, s

# -- node ----------------------------------------------------------------------------


class VisualizerNode(Node):
    """Node ``visualizer``; keyword arguments go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('visualizer', **kwargs)
        p = partial(declare_node_parameter, self)
        cameras = p('cameras', ['cam0', 'cam1', 'cam2', 'cam3'], 'Cameras whose '
                    '/mocap/<cam>/markers are watched.')  # fmt: skip
        frame_file = p('frame_file', '', "Static object YAML ('' = the paper's frame).")
        depth_mm = p('frustum_depth_mm', 300.0, 'Frustum length, mm whatever the unit.',
                     bounds=(1.0, 1e5))  # fmt: skip
        marker_rate = p('marker_rate_hz', 10.0, 'MarkerArray rate, Hz.', bounds=(0.1, 100.0))
        diag_rate = p('diagnostics_rate_hz', 1.0, 'Diagnostics rate, Hz.', bounds=(0.1, 10.0))
        unit = p('unit', 'mm', "The rig's length unit, the capture's (the calibrator's "
                 f"gates.unit): one of {', '.join(LENGTH_UNITS_MM)}.")  # fmt: skip
        if unit not in LENGTH_UNITS_MM:
            raise ConfigError(
                f'visualizer: parameter unit: {unit!r} is not one of {list(LENGTH_UNITS_MM)}'
            )
        self.unit = str(unit)
        self.wand_length = p('wand_length_mm', 0.0, "Nominal wand length, in unit (0 = the "
                             "frame's).", bounds=(0.0, 1e4))  # fmt: skip
        wand_tol_mm = p('wand_length_tol_mm', 5.0, 'Wand drawn green within this, mm whatever '
                        'the unit.', bounds=(0.0, 1e4))  # fmt: skip
        # the *_mm parameters are millimetres; the rig, the matched markers and the frame
        # are in the rig's unit: each length is converted into it, and the markers from it
        # into RViz's metres
        self.unit_mm = LENGTH_UNITS_MM[self.unit]
        self.wand_tol = wand_tol_mm / self.unit_mm
        self.depth = depth_mm / self.unit_mm
        cell_mm = p('volume_cell_mm', 100.0, 'Edge of a covered-volume cell, mm whatever the '
                    'unit.', bounds=(1.0, 1e4))  # fmt: skip
        self.volume = VolumeCoverage(cell_mm / self.unit_mm)
        self._marker = partial(marker_msg, unit_mm=self.unit_mm)
        self.health_config = HealthConfig(
            stale_after_s=p('stale_after_s', 2.0, 'No observations for this long: ERROR, s.',
                            bounds=(0.01, 3600.0)),
            max_residual_px=p('max_residual_px', 2.0, 'Residual RMS above this: WARN, px.',
                              bounds=(0.001, 1000.0)),
            window_frames=p('window_frames', 120, 'Frames of the residual and count windows.',
                            bounds=(1, 100_000)),
        )  # fmt: skip
        strict_parameters(self, parameters_elsewhere('visualizer'))
        if not cameras or len(set(cameras)) != len(cameras):
            raise ConfigError(f'visualizer: cameras must be unique and non-empty, got {cameras}')
        if frame_file:
            from mocap_calib.io.yamlfiles import load_static_object

            self.obj = load_static_object(Path(frame_file))
        else:
            self.obj = THREE_AXIS_FRAME
        if not self.wand_length:
            self.wand_length = self.obj.wand_length_mm or 0.0
        self.cameras = list(cameras)
        self.health = {c: CameraHealth(self.health_config) for c in self.cameras}
        self.rig: Rig | None = None
        self.rig_ok = False
        self.world = 'mocap_world'
        self.state = State.IDLE
        self.matched: messages.MatchedFrameObservation | None = None
        self.matched_s = -math.inf  # when it came (node clock, s)
        self._once = WarnOnce(self)
        self.viz_pub = self.create_publisher(MarkerArray, '/mocap/markers_viz', 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # The streams are taken by a thread of their own (intake), as bytes; the executor's
        # callbacks, which read and reset what they write, hold its lock (serial).
        streams = [partial(self._on_markers, cam) for cam in self.cameras] + [self._on_matched]
        self._intake = Intake(self, lambda k, msg: streams[k](msg), threading.Lock())
        serial = self._intake.serialised
        self.create_subscription(RigCalibration, '/mocap/rig', serial(self._on_rig), RIG_QOS)
        self.create_subscription(CalibrationStatus, '/mocap/calibration/status',
                                 serial(self._on_status), 10)  # fmt: skip
        for cam in self.cameras:
            self._intake.add(MarkerObservations, f'/mocap/{cam}/markers', STREAM_DEPTH, raw=True)
        self._intake.add(MatchedFrame, '/mocap/matched', STREAM_DEPTH, raw=True)
        self.create_timer(1.0 / marker_rate, serial(self._publish_markers))
        self.create_timer(1.0 / diag_rate, serial(self._publish_diagnostics))
        self._intake.start()

    def destroy_node(self) -> None:
        """Stop the stream intake, then destroy the node."""
        self._intake.stop()
        super().destroy_node()

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # -- inputs --------------------------------------------------------------------

    def _on_rig(self, msg: Any) -> None:
        try:
            self.rig = messages.rig_from_msg(msg)
        except MocapCalibError as err:
            self.get_logger().error(f'/mocap/rig refused: {err}')
            return
        self.rig_ok = bool(msg.gates_passed)
        self.world = msg.header.frame_id or self.world
        for h in self.health.values():
            h.reset_residuals()

    def _on_status(self, msg: Any) -> None:
        try:
            state = State(int(msg.state))
        except ValueError:
            self._once('state', f'unknown calibrator state {int(msg.state)}')
            return
        if starts_new_run(self.state, state):
            self.volume.clear()  # a new calibration: its own covered volume
        self.state = state

    def _on_markers(self, cam: str, msg: Any) -> None:
        topic = f'/mocap/{cam}/markers'
        try:  # serialized (the intake's) or a message object: io/cdr.read_observation
            n_blobs = len(cdr.read_observation(msg, topic=topic).uv_px)
        except MocapCalibError as err:  # it came: the stream is alive, its blobs unusable
            self._once(f'markers {cam}', f'observation refused: {err}')
            n_blobs = 0
        self.health[cam].observe(self._now_s(), n_blobs)

    def _on_matched(self, msg: Any) -> None:
        try:
            view = cdr.read_matched_frame(msg, topic='/mocap/matched')
            frame = messages.matched_frame_from_msg(view, topic='/mocap/matched')
        except MocapCalibError as err:
            self._once('matched', f'matched frame refused: {err}')
            return
        self.matched, self.matched_s = frame, self._now_s()
        if self.state == State.COLLECTING_WAND and frame.stats.wand_valid:
            self.volume.add(np.array([m.position_w_mm for m in frame.markers
                                      if m.position_valid]))  # fmt: skip
        if self.rig is None:
            return
        for c, errs in camera_residuals_px(self.rig, frame).items():
            name = self.rig.names[c]
            if name in self.health:
                self.health[name].add_residuals(errs)

    # -- outputs -------------------------------------------------------------------

    def _levels(self) -> dict[str, tuple[int, str, dict[str, str]]]:
        now, expected = self._now_s(), expected_markers(self.state, self.obj)
        return {c: h.status(now, expected) for c, h in self.health.items()}

    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        for cam, (level, message, values) in self._levels().items():
            st = DiagnosticStatus()
            st.level = bytes([level])
            st.name = f'mocap_calib: {cam}'
            st.hardware_id = cam
            st.message = message
            st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
            arr.status.append(st)
        self.diag_pub.publish(arr)

    def _publish_markers(self) -> None:
        arr = MarkerArray()
        mark = self._marker  # marker_msg from the rig's unit
        stamp = self.get_clock().now().to_msg()
        if self.rig is not None:
            levels = self._levels()
            base = (0.1, 0.9, 0.2) if self.rig_ok else (1.0, 0.85, 0.1)
            for i, cam in enumerate(self.rig.cameras):
                red = levels.get(cam.name, (OK,))[0] >= ERROR
                color = (1.0, 0.15, 0.1) if red else base
                segs = frustum_segments_w_mm(cam, self.depth)
                arr.markers.append(mark(stamp, self.world, 'frustums', i, 'LINE_LIST', color,
                                        scale=0.005, segments=segs))  # fmt: skip
                text = mark(stamp, self.world, 'camera_names', i, 'TEXT_VIEW_FACING', color,
                            scale=0.06, points=cam.center_w_mm[None, :])  # fmt: skip
                text.text = cam.name
                arr.markers.append(text)
            arr.markers.append(
                mark(
                    stamp,
                    self.world,
                    'frame',
                    0,
                    'SPHERE_LIST',
                    (0.2, 0.6, 1.0),
                    scale=0.02,
                    points=self.obj.markers_w_mm,
                )
            )
            arr.markers.append(
                mark(
                    stamp,
                    self.world,
                    'frame',
                    1,
                    'LINE_LIST',
                    (0.2, 0.6, 1.0),
                    scale=0.004,
                    segments=object_segments_w_mm(self.obj),
                )
            )
        if len(self.volume):
            cube = self.volume.cell_mm
            arr.markers.append(
                mark(
                    stamp,
                    self.world,
                    'volume',
                    0,
                    'CUBE_LIST',
                    (0.3, 0.7, 1.0),
                    scale=cube * self.unit_mm / 1000.0,
                    alpha=0.25,
                    points=self.volume.centers_w_mm(),
                )
            )
        frame = self.matched
        if frame is not None and self._now_s() - self.matched_s <= _WAND_SHOWN_S:
            pts = np.array([m.position_w_mm for m in frame.markers if m.position_valid])
            pts = pts.reshape(-1, 3)
            good = frame.stats.wand_valid and wand_within(pts, self.wand_length, self.wand_tol)
            color = (0.1, 0.9, 0.2) if good else (1.0, 0.5, 0.0)
            if len(pts):
                arr.markers.append(mark(stamp, self.world, 'wand', 0, 'SPHERE_LIST', color,
                                        scale=0.025, points=pts,
                                        lifetime_s=_WAND_SHOWN_S))  # fmt: skip
            if frame.stats.wand_valid and len(pts) >= 2:
                arr.markers.append(mark(stamp, self.world, 'wand', 1, 'LINE_LIST', color,
                                        scale=0.006, segments=pts[None, :2],
                                        lifetime_s=_WAND_SHOWN_S))  # fmt: skip
        if arr.markers:
            self.viz_pub.publish(arr)


def main(args: list[str] | None = None) -> None:
    """``ros2 run mocap_calib visualizer_node``."""
    run_node('visualizer_node', VisualizerNode, args)


if __name__ == '__main__':
    main()
