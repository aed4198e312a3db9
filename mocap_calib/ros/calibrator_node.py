"""Calibrator node: drives a :class:`CalibrationSession` from topics and services.

Subscribes ``/mocap/<cam>/markers`` (static capture) and ``/mocap/matched`` (wand; both
taken by a thread of their own, :mod:`mocap_calib.ros.intake`, as serialized bytes,
:mod:`mocap_calib.io.cdr`), the
take records of a replayed session (``/mocap/session/takes``) and the end of a replay
(``/mocap/replay/end``: once the matcher's progress says every matched frame of it went
out and they all came, a wand collection still under way ends with what it has);
publishes ``/mocap/rig`` (RigCalibration), ``/mocap/calibration/<cam>/camera_info``
(``camera_info_topic``: not the camera driver's ``/mocap/<cam>/camera_info``) and
``/tf_static`` (all transient local) and ``/mocap/calibration/status``; serves
``~/calibrate`` (StartCalibration) and ``~/cancel`` (CancelCalibration). The previous
calibration in ``output_dir`` is published at start and stays published until a new one
passes the quality gates. Every finished calibration also gets its ``errors.json`` and
HTML report (``report.html``, ``report_files/``, ``report_data.npz``), in ``output_dir``
or, when the gates failed, in ``output_dir/candidate``, as ``mocap-calib calibrate``
writes them. ``output_dir`` is a calibration store (:mod:`mocap_calib.io.store`): the node
repairs it at start-up and publishes each calibration as one generation (calibration,
camera files, errors.json and the session file switched in one rename; the report, drawn
after the rig is out, joins that generation), under the store's lock.

The node translates: its parameters are :mod:`mocap_calib.ros.calibrator_params`, what
it does with the messages and files is :class:`~mocap_calib.io.live_session.LiveCalibration`
(the state machine itself: :class:`~mocap_calib.core.session.CalibrationSession`).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import mocap_calib_msgs.msg as mm
from mocap_calib_msgs.srv import CancelCalibration, StartCalibration
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.session import CalibrationSession
from mocap_calib.core.stall import stall_cause, stall_message
from mocap_calib.heap import keep_freed_memory
from mocap_calib.io.bags import TAKES_TOPIC
from mocap_calib.io.live_session import LiveCalibration
from mocap_calib.ros import conversions as conv
from mocap_calib.ros import progress as prog
from mocap_calib.ros.calibrator_params import CAMERA_INFO_TOPIC, CalibratorParameters
from mocap_calib.ros.intake import STREAM_DEPTH, Intake
from mocap_calib.ros.spin import run_node
from mocap_calib.ros.warn_once import WarnOnce

__all__ = ['CalibratorNode', 'main', 'CAMERA_INFO_TOPIC']

LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


class CalibratorNode(Node):
    """The calibration state machine on ROS topics and services."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('calibrator', **kwargs)
        # The camera streams and matched frames are taken by a thread of their own
        # (intake); the executor's callbacks of the default group hold its lock (serial),
        # so they stay mutually exclusive with the streams; the work timer runs beside them.
        self._streams: list[Any] = []
        self._intake = Intake(self, lambda k, msg: self._streams[k](msg), threading.Lock())
        serial = self._intake.serialised
        self._params = CalibratorParameters(self, on_change=serial(self._reconfigure))
        cfg = self._params.settings
        cams, self.out_dir, self.world = cfg.cameras, cfg.output_dir, cfg.world_frame
        self._collect_timeout_s, self._stall_s = cfg.collect_timeout_s, cfg.stall_s
        self.rig_pub = self.create_publisher(mm.RigCalibration, '/mocap/rig', LATCHED)
        self.status_pub = self.create_publisher(
            mm.CalibrationStatus, '/mocap/calibration/status', 10
        )
        self.tf_pub = self.create_publisher(TFMessage, '/tf_static', LATCHED)
        self.info_pubs = {
            c: self.create_publisher(CameraInfo, topic, LATCHED)
            for c, topic in zip(cams, cfg.camera_info_topics, strict=True)
        }
        markers = [f'/mocap/{c}/markers' for c in cams]
        # What the callbacks took, on /mocap/progress: a replay paces itself by it.
        self.progress = prog.ProgressPublisher(
            self, inputs=[*markers, '/mocap/matched', TAKES_TOPIC, prog.REPLAY_END_TOPIC],
            timer=False,  # ticked by the intake thread: an executor timer costs more
        )  # fmt: skip
        self._intake.every(prog.PROGRESS_PERIOD_S, self.progress.tick)
        self._stalled = ''  # the stall last shown (logged when it begins, its cause changes, ends)
        self._stall_began: float | None = None  # monotonic time it began
        self._matcher: tuple[float, prog.NodeProgress] | None = None  # (monotonic, progress)
        self.live = LiveCalibration(
            cams, cfg.image_size_px, cfg.frame, self._params.session_config(),
            output_dir=self.out_dir, session_file=cfg.session_file,
            purpose=f'calibrator_node {self.get_fully_qualified_name()}',
            publish=self._publish, log=self._log, warn_once=WarnOnce(self, per_cause=True),
            default_mode=cfg.mode,
        )  # fmt: skip
        self.log_path = self.live.log_path
        self.create_subscription(
            mm.StreamProgress, prog.PROGRESS_TOPIC, serial(self._on_progress),
            prog.progress_qos(),
        )  # fmt: skip
        self.create_subscription(
            String, TAKES_TOPIC, serial(self._took(TAKES_TOPIC, self._on_take)), 10
        )
        self.create_subscription(
            String, prog.REPLAY_END_TOPIC,
            serial(self._took(prog.REPLAY_END_TOPIC, self._on_replay_end)), 10,
        )  # fmt: skip
        # The camera streams (up to 4 x 240 Hz of blobs) and 240 Hz of matched frames, as
        # bytes (io/cdr.py: rclpy's message objects cost more than what is done with them).
        for t in markers:
            self._streams.append(self._took(t, lambda msg, t=t: self._on_markers(msg, t)))
            self._intake.add(mm.MarkerObservations, t, STREAM_DEPTH, raw=True)
        self._streams.append(self._took('/mocap/matched', self._on_matched))
        self._intake.add(mm.MatchedFrame, '/mocap/matched', STREAM_DEPTH, raw=True)
        self.create_service(StartCalibration, '~/calibrate', serial(self._on_calibrate))
        self.create_service(CancelCalibration, '~/cancel', serial(self._on_cancel))
        self.create_timer(1.0 / cfg.status_rate_hz, serial(self._on_tick))
        self.create_timer(0.05, self._on_work, callback_group=MutuallyExclusiveCallbackGroup())
        self.live.start_up(resume=cfg.resume)
        self._intake.start()
        self.get_logger().info(
            f'ready: cameras {list(cams)}, results in {self.out_dir.resolve()}; state '
            f'{self.session.state.name.lower()}; start a calibration with ~/calibrate '
            f'({self.get_fully_qualified_name()}/calibrate)'
        )

    def destroy_node(self) -> None:
        """Stop the stream intake, then destroy the node."""
        self._intake.stop()
        super().destroy_node()

    @property
    def session(self) -> CalibrationSession:
        """The calibration session (its state, snapshot, results)."""
        return self.live.session

    def _log(self, level: str, text: str) -> None:
        logger = self.get_logger()  # one call site per severity (rclpy requires it)
        if level == 'error':
            logger.error(text)
        elif level == 'warning':
            logger.warning(text)
        else:
            logger.info(text)

    def _reconfigure(self) -> None:
        self.live.reconfigure(self._params.session_config())

    # -- inputs --------------------------------------------------------------------

    def _took(self, topic: str, callback: Any) -> Any:
        """``callback`` that also counts the messages it takes from ``topic``."""

        def counted(msg: Any) -> None:
            self.progress.took(topic)
            callback(msg)

        return counted

    def _on_markers(self, msg: Any, topic: str = '') -> None:
        self.live.on_markers(msg, topic=topic)

    def _on_matched(self, msg: Any) -> None:
        self.live.on_matched(msg, time.monotonic())

    def _on_take(self, msg: Any) -> None:
        self.live.on_take(msg.data)

    def _on_replay_end(self, _msg: Any) -> None:
        self.live.on_recording_end()

    def _on_progress(self, msg: Any) -> None:
        if msg.node == 'matcher':
            self._matcher = (time.monotonic(), prog.progress_from_msg(msg))

    # -- services ------------------------------------------------------------------

    def _on_calibrate(self, request: Any, response: Any) -> Any:
        response.success, response.message = self.live.start(
            request.mode, wand_length_mm=float(request.wand_length_mm),
            target_wand_frames=int(request.target_wand_frames), method=request.method,
        )  # fmt: skip
        if response.success:
            response.calibration_id = self.live.calibration_id
        return response

    def _on_cancel(self, request: Any, response: Any) -> Any:
        response.success, response.message = self.live.cancel()
        return response

    # -- outputs -------------------------------------------------------------------

    def _on_work(self) -> None:
        if self.live.recording_ends:  # a replay ended: are its matched frames all in?
            matcher = self._matcher[1] if self._matcher is not None else None
            self.live.end_of_recording(
                self.progress.counts()[0].get('/mocap/matched', 0),
                None if matcher is None else matcher.received.get(prog.REPLAY_END_TOPIC),
                None if matcher is None else matcher.sent.get('/mocap/matched', 0),
            )
        self.live.work(time.monotonic(), self._collect_timeout_s)

    def _publish(self, rig: Rig, gates_passed: bool, message: str) -> None:
        now = self.get_clock().now().nanoseconds
        self.progress.rig(now)
        self.rig_pub.publish(conv.rig_msg(
            rig, stamp_ns=now, world_frame=self.world, calibration_id=self.live.calibration_id,
            method=self.session.config.pipeline.method, gates_passed=gates_passed, message=message,
        ))  # fmt: skip
        if gates_passed:
            for cam in rig.cameras:
                self.info_pubs[cam.name].publish(conv.camera_info_msg(cam, stamp_ns=now))
            self.tf_pub.publish(conv.tf_message(
                rig, stamp_ns=now, world_frame=self.world,
                unit_mm=self.session.config.pipeline.gates.unit_mm,  # metres on /tf
            ))  # fmt: skip

    def _on_tick(self) -> None:
        msg = conv.status_msg(self.session.snapshot(), stamp_ns=self.get_clock().now().nanoseconds)
        now = time.monotonic()
        matcher = self._matcher[1] if self._matcher else None
        if matcher is not None and matcher.cameras:  # its counters of our cameras, rig order
            rows = [matcher.cameras.get(c, prog.CameraCounters()) for c in msg.camera_names]
            msg.frames_received = [c.received for c in rows]
            msg.frames_dropped = [c.dropped for c in rows]
            msg.frames_late = [c.late for c in rows]
        last_wand = self.live.last_wand_s
        if self.session.collecting and last_wand is not None:
            msg.stall = stall_message(
                waited_s=now - last_wand,
                cameras=matcher.health(self.session.camera_names) if matcher else {},
                matcher_age_s=now - self._matcher[0] if self._matcher else None,
                now_wall_s=time.time(), stall_s=self._stall_s,
            )  # fmt: skip
            if msg.stall:  # what the recording's take records say about it
                msg.stall += self.live.stall_note(self._collect_timeout_s)
        if msg.stall and not self._stalled:  # a stall begins: logged, and kept
            self._stall_began = now
            self.get_logger().warning(msg.stall)
            self.live.event(f'stall: {msg.stall}')
        elif msg.stall and stall_cause(msg.stall) != stall_cause(self._stalled):
            self.get_logger().warning(msg.stall)  # the same stall, its cause now known
            self.live.event(f'stall: {msg.stall}')
        elif self._stalled and not msg.stall:  # and its end
            lasted = now - (self._stall_began or now)
            state = self.session.state.name.lower()
            over = f'the wand collection over ({state})'
            if self.session.collecting:
                over = 'wand frames again'
            self.get_logger().info(f'stall over after {lasted:.1f} s: {over}')
            self.live.event(f'stall over after {lasted:.1f} s: {over}')
        self._stalled = msg.stall
        self.status_pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    """``ros2 run mocap_calib calibrator_node`` / ``mocap-calib`` live entry point."""
    keep_freed_memory()  # the refinement's arrays reuse freed pages (mocap_calib.heap)
    run_node('calibrator_node', CalibratorNode, args, lambda: MultiThreadedExecutor(num_threads=2))


if __name__ == '__main__':
    main()
