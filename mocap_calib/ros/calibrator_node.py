"""Calibrator node: drives a :class:`CalibrationSession` from topics and services.

Subscribes ``/mocap/<cam>/markers`` (static capture) and ``/mocap/matched`` (wand);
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
"""

from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from mocap_calib import __version__
from mocap_calib.core.errors import ConfigError, MocapCalibError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.pipeline import PipelineConfig
from mocap_calib.core.refine.optimize import RefineConfig
from mocap_calib.core.session import MODES, CalibrationSession, SessionConfig, State
from mocap_calib.core.stall import STALL_S, CameraHealth, stall_message
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.core.takes import TakeEnds, TakeSpan
from mocap_calib.io import messages
from mocap_calib.io.bags import TAKES_TOPIC, TakeRecord
from mocap_calib.io.report import write_report
from mocap_calib.io.results import write_summary
from mocap_calib.io.session_log import SessionLog, read_session_log
from mocap_calib.io.store import CalibrationStore, check_camera_names
from mocap_calib.io.yamlfiles import (
    load_static_object,
    load_yaml,
    read_calibration,
    write_calibration,
)
from mocap_calib.ros import conversions as conv
from mocap_calib.ros.progress import (
    PROGRESS_TOPIC,
    CameraCounters,
    NodeProgress,
    ProgressPublisher,
    progress_from_msg,
    progress_qos,
)
from mocap_calib.ros.spin import spin_until_shutdown

__all__ = ['CalibratorNode', 'main', 'CAMERA_INFO_TOPIC']

CAMERA_INFO_TOPIC = '/mocap/calibration/{camera}/camera_info'
"""Where the calibrated CameraInfo goes (``camera_info_topic``): beside the driver's
``/mocap/<cam>/camera_info`` a second publisher on that topic would interleave two
calibrations; a driver takes ours from its ``camera_info_url`` (``<output_dir>/<cam>.yaml``)."""

LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


def _int(lo: int, hi: int, text: str) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=text, integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)]
    )


def _float(lo: float, hi: float, text: str) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=text,
        floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)],
    )


class CalibratorNode(Node):
    """The calibration state machine on ROS topics and services."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('calibrator', **kwargs)
        p = self.declare_parameter
        cams = p(
            'cameras', ['cam0', 'cam1', 'cam2', 'cam3'], ParameterDescriptor(read_only=True)
        ).value
        width = p('image_width', 1280, _int(1, 100_000, 'image width of every camera, px')).value
        height = p(
            'image_height', 1024, _int(1, 100_000, 'image height of every camera, px')
        ).value
        frame_file = p(
            'frame_file',
            '',
            ParameterDescriptor(description="static object YAML ('' = paper frame)"),
        ).value
        self.out_dir = Path(
            p(
                'output_dir',
                'calibration',
                ParameterDescriptor(
                    description="results folder; a relative path resolves against the node's "
                    'working directory',
                    read_only=True,
                ),
            ).value
        )
        self.world = p('world_frame', 'mocap_world', ParameterDescriptor(read_only=True)).value
        info_topic = p('camera_info_topic', CAMERA_INFO_TOPIC, ParameterDescriptor(
            description="the calibrated CameraInfo per camera, '{camera}' = its name; "
                        "not the camera driver's /mocap/<cam>/camera_info", read_only=True,
        )).value  # fmt: skip
        method = p('method', 'airls', ParameterDescriptor(description='refinement method')).value
        self._default_mode = p(
            'mode',
            'full',
            ParameterDescriptor(
                description="mode of a ~/calibrate request that gives none ('' mode): full, "
                'refine, static-only, or wand-only (no static frame: the rig from the wand '
                "alone, world = the first camera's optical frame; wand_length_mm needed "
                "unless the frame's wand is used)",
                additional_constraints='one of: ' + ', '.join(MODES),
            ),
        ).value
        if self._default_mode not in MODES:
            raise ConfigError(
                f'parameter mode: {self._default_mode!r} is not one of {list(MODES)}'
            )
        wand = p(
            'wand_length_mm', 0.0, _float(0.0, 10_000.0, "wand length, mm (0 = the frame's)")
        ).value
        static_frames = p('static_frames', 30, _int(1, 100_000, 'static frames per camera')).value
        target = p(
            'wand_frames_target', 1000, _int(20, 1_000_000, 'valid wand frames to collect')
        ).value
        stride = p(
            'wand_frame_stride',
            1,
            _int(1, 10_000, 'keep one wand frame in this many (1 = all): spreads the target'),
        ).value
        rate = p('status_rate_hz', 2.0, _float(0.5, 50.0, 'status publication rate')).value
        self._collect_timeout_s = p(
            'collect_timeout_s', 0.0, _float(0.0, 1e6, 'end the wand collection this long after '
                                       'it started and optimise what it has, if the gates on '
                                       'the samples allow it, else fail naming what was short, '
                                       's (0 = wait for the target)')).value  # fmt: skip
        self._stall_s = p(
            'stall_s', STALL_S, _float(0.1, 3600.0, 'the status reports a stalled wand '
                                       'collection after this long without a wand frame, s')
        ).value  # fmt: skip
        log_name = p(
            'session_file',
            '',
            ParameterDescriptor(description="'' = <output_dir>/session.log", read_only=True),
        ).value
        resume = p(
            'resume',
            False,
            ParameterDescriptor(description='resume the session file', read_only=True),
        ).value
        _check_names(list(cams))
        _check_writable(self.out_dir)
        self.store = CalibrationStore(
            self.out_dir,
            purpose=f'calibrator_node {self.get_fully_qualified_name()}',
            on_wait=self.get_logger().warning,
            log=self.get_logger().warning,
        )
        self.log_path = _inside(self.out_dir, log_name or 'session.log', 'session_file')
        self.log: SessionLog | None = None
        g0 = GateConfig()  # the node's defaults are the offline pipeline's
        gates = GateConfig(
            min_coverage=p(
                'gates.min_coverage',
                g0.min_coverage,
                _float(0.0, 1.0, 'share of the image cells the collected volume reaches'),
            ).value,
            min_image_coverage=p(
                'gates.min_image_coverage',
                g0.min_image_coverage,
                _float(0.0, 1.0, 'share of all image cells visited: a warning, not a gate'),
            ).value,
            min_samples_per_camera=p(
                'gates.min_samples_per_camera',
                g0.min_samples_per_camera,
                _int(0, 10_000_000, 'wand observations'),
            ).value,
            max_wand_sd_mm=p(
                'gates.max_wand_sd_mm', g0.max_wand_sd_mm, _float(1e-3, 1e3, 'wand SD, mm')
            ).value,
            max_wand_sd_ratio=p(
                'gates.max_wand_sd_ratio',
                g0.max_wand_sd_ratio,
                _float(1e-3, 1e3, 'wand SD over the SD the noise predicts'),
            ).value,
            max_wand_max_mm=p(
                'gates.max_wand_max_mm',
                g0.max_wand_max_mm,
                _float(1e-3, 1e4, 'high percentile of the wand error, mm'),
            ).value,
            max_percentile=p(
                'gates.max_percentile',
                g0.max_percentile,
                _float(50.0, 100.0, 'the percentile max_wand_max_mm reads'),
            ).value,
            max_reprojection_rms_px=p(
                'gates.max_reprojection_rms_px',
                g0.max_reprojection_rms_px,
                _float(1e-3, 1e3, 'reprojection RMS, px'),
            ).value,
            max_wand_bias_mm=p(
                'gates.max_wand_bias_mm',
                g0.max_wand_bias_mm,
                _float(1e-3, 1e3, 'mean wand error, mm'),
            ).value,
            max_static_reprojection_px=p(
                'gates.max_static_reprojection_px',
                g0.max_static_reprojection_px,
                _float(1e-3, 1e3, 'static-frame reprojection RMS per camera, px'),
            ).value,
            max_wand_scale_error=p(
                'gates.max_wand_scale_error',
                g0.max_wand_scale_error,
                _float(1e-4, 1.0, 'wand length vs the static frame scale, relative'),
            ).value,
            max_frame_scale_error=p(
                'gates.max_frame_scale_error',
                g0.max_frame_scale_error,
                _float(1e-6, 1.0, "static frame's size in the refined rig, relative"),
            ).value,
            max_outlier_share=p(
                'gates.max_outlier_share',
                g0.max_outlier_share,
                _float(0.0, 1.0, 'share of the wand frames left out as outliers'),
            ).value,
            max_camera_motion_d2=p(
                'gates.max_camera_motion_d2',
                g0.max_camera_motion_d2,
                _float(1e-3, 1e9, 'two-segment pose test of a camera (chi-square, 6 dof)'),
            ).value,
            max_frame_offset_px=p(
                'gates.max_frame_offset_px',
                g0.max_frame_offset_px,
                _float(1e-3, 1e4, 'static frame markers in the wand take vs the capture, px'),
            ).value,
        )
        refine = RefineConfig(
            ridge=p('refine.ridge', 1.0, _float(0.0, 1e6, 'AIRLS Tikhonov weight toward the '
                                                 'initial rig (0 = none)')).value,
            polish=p('refine.polish', True, ParameterDescriptor(
                description='airls ends with the maximum-likelihood step (false = the '
                            "paper's AIRLS as it converged)")).value,
            outlier_factor=p('refine.outlier_factor', 6.0, _float(
                1.0, 1e3, 'that step leaves out errors above this many times their '
                          "term's median")).value,
        )  # fmt: skip
        obj = load_static_object(Path(frame_file)) if frame_file else THREE_AXIS_FRAME
        config = SessionConfig(
            static_frames=static_frames,
            wand_frames_target=target,
            wand_frame_stride=stride,
            pipeline=PipelineConfig(
                method=method, wand_length_mm=wand or None, gates=gates, refine=refine
            ),
        )
        current, previous = self._load_current()
        self._fresh_session = lambda: CalibrationSession(
            tuple(cams), tuple((width, height) for _ in cams), obj, config, current=current
        )
        self.session = self._fresh_session()
        self._index = {name: i for i, name in enumerate(cams)}
        self._logged: set[str] = set()
        self._work = MutuallyExclusiveCallbackGroup()
        self.rig_pub = self.create_publisher(_msg('RigCalibration'), '/mocap/rig', LATCHED)
        self.status_pub = self.create_publisher(
            _msg('CalibrationStatus'), '/mocap/calibration/status', 10
        )
        self.tf_pub = self.create_publisher(_tf(), '/tf_static', LATCHED)
        self.info_pubs = {
            c: self.create_publisher(_camera_info(), _info_topic(info_topic, c), LATCHED)
            for c in cams
        }
        marker_topics = [f'/mocap/{c}/markers' for c in cams]
        # What the callbacks took, on /mocap/progress: a replay paces itself by it.
        self.progress = ProgressPublisher(
            self, inputs=[*marker_topics, '/mocap/matched', TAKES_TOPIC]
        )
        self._takes = TakeEnds('wand')
        self._last_stamp_ns: int | None = None  # stamp of the last matched frame
        self._collect_since: float | None = None
        self._last_wand: float | None = None  # monotonic time of the last wand frame taken
        self._stalled = ''  # the stall last shown (logged when it begins and ends)
        self._stall_began: float | None = None  # monotonic time it began
        self._matcher: tuple[float, NodeProgress] | None = None  # (monotonic, its progress)
        self.create_subscription(
            _progress_msg(), PROGRESS_TOPIC, self._on_progress, progress_qos()
        )
        self.create_subscription(
            _string(), TAKES_TOPIC, self._took(TAKES_TOPIC, self._on_take), 10
        )
        for topic in marker_topics:
            self.create_subscription(
                _msg('MarkerObservations'), topic, self._took(topic, self._on_markers), 100
            )
        self.create_subscription(
            _msg('MatchedFrame'),
            '/mocap/matched',
            self._took('/mocap/matched', self._on_matched),
            100,
        )
        self.create_service(_srv('StartCalibration'), '~/calibrate', self._on_calibrate)
        self.create_service(_srv('CancelCalibration'), '~/cancel', self._on_cancel)
        self.create_timer(1.0 / rate, self._on_tick)
        self.create_timer(0.05, self._on_work, callback_group=self._work)
        self._previous = previous  # the published calibration, kept until a new one passes
        self._running = False  # a run is under way: restore the previous one if it fails
        if previous is not None:
            self._publish(previous, gates_passed=True, message='previous calibration')
        if resume:
            self._resume()
        self.get_logger().info(
            f'ready: cameras {list(cams)}, results in {self.out_dir.resolve()}; state '
            f'{self.session.state.name.lower()}; start a calibration with ~/calibrate '
            f'({self.get_fully_qualified_name()}/calibrate)'
        )

    def _resume(self) -> None:
        if not self.log_path.exists():
            self.get_logger().info(f'resume: no session file {self.log_path}; starting idle')
            return
        try:
            records = read_session_log(self.log_path, len(self.session.camera_names))
            self.session.resume(records.header, records.static, records.wand)
        except MocapCalibError as err:
            kept = _aside(self.log_path, '.unresumable')
            self.session = self._fresh_session()
            self.get_logger().error(f'resume: {err}; the file is kept as {kept}; starting idle')
            return
        self.log = SessionLog(self.log_path, None)
        self._running = True
        self.get_logger().info(
            f'resumed {self.log_path}: {len(records.static)} static and {len(records.wand)} wand '
            f'records ({records.torn_lines} torn line dropped); {self.session.message}'
        )
        static = self.session.static_result
        if self.session.state == State.COLLECTING_WAND and static is not None:
            # The matcher matches with the rig on /mocap/rig: the session's static rig, as
            # the interrupted process had published it (without it every wand frame is
            # dropped for want of a rig, and the session never ends).
            self._publish(
                static.rig, gates_passed=False, message='static (initial) calibration, resumed'
            )

    # -- inputs --------------------------------------------------------------------

    def _load_current(self) -> tuple[Any, Any]:
        """(rig and static samples for ``refine`` or None, the rig to publish or None)."""
        try:  # what an interrupted write left (each repair is logged by the store)
            self.store.repair()
        except MocapCalibError as err:
            self.get_logger().error(f'{self.out_dir}: not repaired: {err}')
        gen = self.store.current()
        path = (gen.path if gen is not None else self.out_dir) / 'calibration.yaml'
        if not path.exists():
            return None, None
        try:
            rig = read_calibration(path)
        except MocapCalibError as err:
            self.get_logger().error(f'previous calibration not usable: {err}')
            return None, None
        if list(rig.names) != list(self.get_parameter('cameras').value):
            self.get_logger().warning(
                f'{path}: cameras {list(rig.names)} differ from the cameras parameter; '
                'not published'
            )
            return None, None
        meta = load_yaml(path)
        world = meta.get('world_frame')
        self._current_world = world if isinstance(world, dict) else None
        raw = meta.get('static_samples')
        if raw is None:  # a wand-only rig: refined on the wand alone, its world kept
            return (rig, None), rig
        try:
            from mocap_calib.core.samples import StaticSamples

            uv = np.asarray(raw['uv_px'], dtype=np.float64)
            mask = np.asarray(raw['mask'], dtype=bool)
            samples = StaticSamples(
                rig.names, uv, mask, np.zeros(mask.shape), np.zeros(len(rig), dtype=np.int64)
            )
            return (rig, samples), rig
        except (MocapCalibError, KeyError, TypeError, ValueError) as err:
            self.get_logger().warning(f'{path}: previous calibration not usable for refine: {err}')
            return None, rig

    def _once(self, key: str, text: str) -> None:
        """Warn once per cause: ``key`` plus ``text`` with its numbers masked."""
        cause = f'{key}:{_NUMBER.sub("#", text)}'
        if cause not in self._logged:
            self._logged.add(cause)
            self.get_logger().warning(text + ' (logged once per cause)')

    def _took(self, topic: str, callback: Any) -> Any:
        """``callback`` that also counts the messages it takes from ``topic``."""

        def counted(msg: Any) -> None:
            self.progress.took(topic)
            callback(msg)

        return counted

    def _on_markers(self, msg: Any) -> None:
        if self.session.state not in (State.CAPTURING_STATIC, State.COLLECTING_WAND):
            return
        try:
            obs = messages.observation_from_msg(msg, topic=f'/mocap/{msg.camera_name}/markers')
        except MocapCalibError as err:
            self._once(f'markers:{msg.camera_name}', f'dropped observations: {err}')
            return
        if obs.camera_name not in self._index:
            self._once(
                f'markers:{obs.camera_name}',
                f'dropped observations of camera {obs.camera_name!r}: not in the cameras '
                f'parameter {list(self._index)}',
            )
            return
        c = self._index[obs.camera_name]
        if self.session.state == State.COLLECTING_WAND:
            try:  # the raw blobs the optimisation re-matches with each refined rig
                self.session.add_wand_blobs(
                    c, obs.frame_index, obs.uv_px, stamp_ns=int(obs.stamp_ns)
                )
            except MocapCalibError as err:
                self._once(f'markers:{obs.camera_name}', f'dropped observations: {err}')
            return
        try:
            taken = self.session.add_static(c, obs.frame_index, obs.uv_px)
        except MocapCalibError as err:
            self._once(f'markers:{obs.camera_name}', f'dropped observations: {err}')
            return
        if taken and self.log:
            self.log.static(c, obs.frame_index, obs.uv_px)
        elif (
            not taken
            and self.session.state == State.CAPTURING_STATIC
            and self.session.static_frame_count(c) < self.session.config.static_frames
        ):  # a camera with all its frames skips the rest silently
            self._once(
                f'markers:repeat:{obs.camera_name}',
                f'camera {obs.camera_name!r}: frame {obs.frame_index} again, dropped (a frame '
                'counts once in the static capture)',
            )

    def _on_progress(self, msg: Any) -> None:
        if msg.node == 'matcher':
            self._matcher = (time.monotonic(), progress_from_msg(msg))

    def _on_take(self, msg: Any) -> None:
        try:
            record = TakeRecord.from_yaml(msg.data, source=TAKES_TOPIC)
        except MocapCalibError as err:
            self._once('takes', f'{err}; the wand take ends at its frame target')
            return
        warning = self._takes.add(
            TakeSpan(record.name, record.first_frame, record.frame_count,
                     record.first_stamp_ns, record.rate_hz)
        )  # fmt: skip
        if warning:
            self._once('takes', f'{TAKES_TOPIC}: {warning}')
        elif record.name == 'wand':
            self.get_logger().info(
                f'{TAKES_TOPIC}: the wand take is frames {record.first_frame}..'
                f'{record.first_frame + record.frame_count - 1}; the collection ends with it '
                'or at the frame target'
            )

    def _on_matched(self, msg: Any) -> None:
        if self.session.state != State.COLLECTING_WAND:
            return
        try:
            self._on_wand(msg)
        finally:  # the frame that reaches the recorded end of the wand take ends it
            self._last_stamp_ns = messages.stamp_to_ns(msg.header.stamp)
            ended = self._takes.ended(self._last_stamp_ns)
            if ended and self.session.end_collection(ended):
                self._ended_early(self.session.message)

    def _ended_early(self, text: str) -> None:
        """The wand collection ended before its target: said in the log and the session
        file (``text`` gives the cause and the frames collected)."""
        self.get_logger().warning(f'wand collection ended early: {text}')
        if self.log:
            self.log.event(f'wand collection ended early: {text}')

    def _on_wand(self, msg: Any) -> None:
        if not msg.wand_valid:
            return
        try:
            uv, mask, length = messages.wand_sample_from_matched(msg, self.session.camera_names)
        except MocapCalibError as err:
            self._once('matched', f'dropped matched frame: {err}')
            return
        try:
            stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            taken = self.session.add_wand(
                int(msg.frame_index), uv, mask, length, stamp_ns=stamp_ns
            )
        except MocapCalibError as err:
            self._once('matched', f'dropped matched frame: {err}')
            return
        if taken:
            self._last_wand = time.monotonic()
        if taken and self.log:
            self.log.wand(int(msg.frame_index), uv, mask, length)

    # -- services ------------------------------------------------------------------

    def _on_calibrate(self, request: Any, response: Any) -> Any:
        before = self.session.state
        try:
            self.session.start(
                request.mode or self._default_mode,
                wand_length_mm=float(request.wand_length_mm),
                target_wand_frames=int(request.target_wand_frames),
                method=request.method,
            )
        except MocapCalibError as err:
            response.success, response.message = (
                False,
                f'{err} (state {self.session.state.name.lower()})',
            )
            return response
        self._calibration_id = time.strftime('%Y%m%dT%H%M%S')
        self._takes = TakeEnds('wand')  # the records of this calibration's recording only
        self._last_stamp_ns = None
        if self.log:
            self.log.close()
            self.log = None
        if self.log_path.exists():  # a failed session, or an earlier process's not resumed
            kept = _aside(self.log_path, '.failed' if before == State.FAILED else '.abandoned')
            self.get_logger().warning(f'{self.log_path}: earlier session kept as {kept}')
        try:
            self.log = SessionLog(self.log_path, self.session.start_parameters())
        except MocapCalibError as err:  # nothing could be kept: do not start
            self.log = None
            self.session.cancel()
            response.success, response.message = False, f'{err} (not started)'
            self.get_logger().error(response.message)
            return response
        self._running = True
        response.success = True
        response.message = f'started {self.session.mode}: {self.session.message}'
        response.calibration_id = self._calibration_id
        self.get_logger().info(response.message)
        return response

    def _on_cancel(self, request: Any, response: Any) -> Any:
        try:
            self.session.cancel()
            response.success, response.message = True, 'cancelled'
            if self.log:  # a cancelled session is not resumed
                self.log.close()
                self.log = None
                self.log_path.replace(self.log_path.with_suffix('.cancelled'))
        except MocapCalibError as err:
            response.success, response.message = False, str(err)
        if response.success:
            self._restore_previous('cancelled')
        return response

    def _restore_previous(self, why: str) -> None:
        """Put the previous calibration back on /mocap/rig (the initial rig replaced it)."""
        if self._previous is not None:
            self._publish(
                self._previous, gates_passed=True, message=f'previous calibration ({why})'
            )

    # -- work ----------------------------------------------------------------------

    def _on_work(self) -> None:
        s = self.session
        if s.state != State.COLLECTING_WAND:
            self._collect_since = None
        elif self._collect_since is None:
            self._collect_since = self._last_wand = time.monotonic()
        elif self._collect_timeout_s and not s.wand_ready:
            waited = time.monotonic() - self._collect_since
            if waited >= self._collect_timeout_s and s.end_collection(
                f'collect_timeout_s ({self._collect_timeout_s:g} s) passed'
            ):
                self._ended_early(s.message)
        try:
            if s.state == State.CAPTURING_STATIC and s.static_ready:
                rig = s.finish_static()
                self.get_logger().info(s.message)  # 'static frame calibrated: ...'
                if s.state == State.VALIDATED:
                    self._finish(rig, 'dlt')
                else:
                    self._publish(rig, gates_passed=False, message='static (initial) calibration')
            elif s.state == State.COLLECTING_WAND and s.wand_ready:
                result, gates = s.optimise()
                self.get_logger().info(f'{result.method}: {gates.summary()}')
                if s.state == State.VALIDATED:
                    self._finish(result.rig, result.method)
                else:
                    report = self._session_result()
                    with self.store.stage_candidate() as stage:
                        write_calibration(stage.dir, result.rig, extra={'gates': gates.summary()})
                        self._write_report(report, stage.dir)
        except MocapCalibError as err:
            self.get_logger().error(f'calibration failed: {err}')
        except Exception as err:  # a bug must not kill the node and its latched results
            if s.state != State.FAILED:
                s._fail(f'internal error: {type(err).__name__}: {err}')
            self.get_logger().error(f'calibration failed (internal error): {err!r}')
        if s.state == State.FAILED and self._running:
            if self.log:  # why, beside what was collected
                self.log.event(f'calibration failed: {s.message}')
            self._running = False
            self._restore_previous('the new one failed: ' + s.message)

    def _finish(self, rig: Any, method: str) -> None:
        s = self.session
        static = (
            s.static_result.samples
            if s.static_result
            else s.current[1]
            if s.current is not None and s.mode != 'wand-only'
            else None
        )  # None: no static object (wand-only, or a refined wand-only rig)
        extra = {
            'method': method,
            'calibration_id': getattr(self, '_calibration_id', ''),
            'created': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
            'gates_passed': True,
            # What it was made from (the session file itself goes into the history entry).
            'provenance': {
                'version': __version__,
                'frame': s.obj.name,
                'source': 'live',
                'mode': s.mode,
                'wand_frames': s.snapshot().wand_frames,
                'session': str(self.log_path.relative_to(self.out_dir.resolve())),
            },  # fmt: skip
            'gates': s.gates.summary() if s.gates else 'static only',
        }
        if static is not None:
            extra['static_samples'] = {
                'uv_px': static.uv_px.tolist(),
                'mask': static.mask.tolist(),
            }
        world = self._world_frame()
        if world is not None:
            extra['world_frame'] = world
        result = self._session_result()
        # One generation: the calibration, its camera files, errors.json and the session
        # file (every observation it used) become current together, and are the history
        # entry.
        with self.store.stage() as stage:
            write_calibration(stage.dir, rig, extra=extra)
            if result is not None:
                write_summary(stage.dir, result)
            if self.log_path.is_file():
                stage.add_file(self.log_path)
        path = self.out_dir / 'calibration.yaml'
        self.session.current = (rig, static)
        self._previous = rig
        self._running = False
        self._publish(rig, gates_passed=True, message=f'{method} calibration, written to {path}')
        # The report (seconds of plotting) after the rig is out, before the 'published'
        # status (which ends a demo); it joins the generation just published.
        try:
            with self.store.amend_current() as folder:
                if folder is not None:
                    self._write_report(result, folder)
        except MocapCalibError as err:
            self.get_logger().warning(f'calibration report not written: {err}')
        self.session.mark_published()
        if self.log:
            self.log.close()
            self.log = None
            self.log_path.replace(self.log_path.with_suffix('.done'))
        self.get_logger().info(f'published {method} calibration -> {path}')

    def _world_frame(self) -> dict[str, Any] | None:
        """The ``world_frame`` entry of this calibration: the wand-only rig's, or a refined
        rig's previous entry with how the refinement kept it (None: the static object's)."""
        s = self.session
        previous = getattr(self, '_current_world', None)
        if s.world_frame is None:
            return previous if s.mode == 'refine' else None
        if s.mode == 'refine' and previous is not None:
            return {**previous, 'refined': s.world_frame['description']}
        return dict(s.world_frame)

    def _session_result(self) -> Any:
        """The session's PipelineResult, or None (logged) when it has none."""
        try:
            return self.session.result()
        except MocapCalibError as err:
            self.get_logger().warning(f'calibration report not written: {err}')
            return None

    def _write_report(self, result: Any, folder: Path) -> None:
        """``errors.json`` and the HTML report of ``result`` (a PipelineResult, or None)
        into ``folder`` (the generation just published, or the candidate being staged). A
        failure is logged: it never costs the calibration."""
        if result is None:
            return
        try:
            write_summary(folder, result)
            world = self._world_frame()
            report = write_report(
                folder,
                result,
                into=folder,
                wand_length_mm=self.session.wand_length_mm,
                frame=self.session.obj if world is None or world.get('kind') != 'camera' else None,
                world_frame=world,
            )
        except Exception as err:  # a report is no reason to lose the calibration
            self.get_logger().warning(f'calibration report not written: {err}')
            return
        self.get_logger().info(f'report -> {report}')

    def _publish(self, rig: Any, *, gates_passed: bool, message: str) -> None:
        now = self.get_clock().now().nanoseconds
        self.progress.rig(now)
        self.rig_pub.publish(
            conv.rig_msg(
                rig,
                stamp_ns=now,
                world_frame=self.world,
                calibration_id=getattr(self, '_calibration_id', ''),
                method=self.session.config.pipeline.method,
                gates_passed=gates_passed,
                message=message,
            )
        )
        if gates_passed:
            for cam in rig.cameras:
                self.info_pubs[cam.name].publish(conv.camera_info_msg(cam, stamp_ns=now))
            self.tf_pub.publish(conv.tf_message(rig, stamp_ns=now, world_frame=self.world))

    def _on_tick(self) -> None:
        msg = conv.status_msg(self.session.snapshot(), stamp_ns=self.get_clock().now().nanoseconds)
        now = time.monotonic()
        cams = self._matcher[1].cameras if self._matcher else {}
        if cams:  # the matcher's counters of the calibrator's cameras, rig order
            zero = CameraCounters()
            rows = [cams.get(c, zero) for c in msg.camera_names]
            msg.frames_received = [c.received for c in rows]
            msg.frames_dropped = [c.dropped for c in rows]
            msg.frames_late = [c.late for c in rows]
        if self.session.state == State.COLLECTING_WAND and self._last_wand is not None:
            health = {}
            if self._matcher is not None:
                stamp = self._matcher[1].stamp_ns
                health = {
                    name: CameraHealth(
                        (stamp - c.last_received_ns) * 1e-9 if c.last_received_ns else None,
                        c.dropped, c.late)
                    for name, c in cams.items() if name in self._index
                }  # fmt: skip
            msg.stall = stall_message(
                waited_s=now - self._last_wand, cameras=health,
                matcher_age_s=now - self._matcher[0] if self._matcher else None,
                now_wall_s=time.time(), stall_s=self._stall_s,
            )  # fmt: skip
            note = self._takes.stall_note(self._last_stamp_ns) if msg.stall else ''
            if note:  # what the recording's take records say about it
                snap = self.session.snapshot()
                msg.stall += f'; {TAKES_TOPIC}: {note}' + (
                    f': the collection ends at the frame target ({snap.wand_frames} of '
                    f'{snap.wand_frames_target}) or after collect_timeout_s '
                    f'({self._collect_timeout_s:g} s; 0 = never)'
                    if not self._takes.known else ''
                )  # fmt: skip
        if msg.stall and not self._stalled:  # a stall begins: logged, and kept
            self._stall_began = now
            self.get_logger().warning(msg.stall)
            if self.log:
                self.log.event(f'stall: {msg.stall}')
        elif self._stalled and not msg.stall:  # and its end
            lasted = now - (self._stall_began or now)
            state = self.session.state
            over = ('wand frames again' if state == State.COLLECTING_WAND
                    else f'the wand collection over ({state.name.lower()})')  # fmt: skip
            text = f'stall over after {lasted:.1f} s: {over}'
            self.get_logger().info(text)
            if self.log:
                self.log.event(text)
        self._stalled = msg.stall
        self.status_pub.publish(msg)


_NUMBER = re.compile(r'[-+]?(\d+\.?\d*(e[-+]?\d+)?|nan|inf)')


_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*')


def _check_names(cameras: list[str]) -> None:
    """Camera names become topic tokens and file names: letters, digits, '_', unique."""
    bad = [c for c in cameras if not _NAME.fullmatch(c)]
    if bad or not cameras or len(set(cameras)) != len(cameras):
        raise ConfigError(
            f'parameter cameras: {cameras} must be unique names of letters, digits and _ '
            f'starting with a letter (refused: {bad or "repeats or empty"})'
        )
    check_camera_names(cameras, 'parameter cameras')


def _check_writable(out_dir: Path) -> None:
    """``out_dir`` exists (created) and can be written, or ConfigError naming it."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(
            f'parameter output_dir: cannot create {out_dir}: {err.strerror or err}'
        ) from err
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise ConfigError(f'parameter output_dir: {out_dir} is not writable')


def _inside(out_dir: Path, name: str, what: str) -> Path:
    """``name`` (relative to ``out_dir``) as a path that stays inside ``out_dir``.

    Raises:
        ConfigError: the name escapes ``out_dir`` (``..``, an absolute path elsewhere, a
            symlink out); the message names the parameter and both paths.
    """
    root = out_dir.resolve()
    path = (out_dir / name).resolve()
    if path == root or not path.is_relative_to(root):
        raise ConfigError(
            f'parameter {what}: {name!r} resolves to {path}, outside output_dir {root}; give '
            'a file name inside output_dir'
        )
    return path


def _aside(path: Path, suffix: str) -> Path:
    """Rename ``path`` to ``path + suffix`` (``.1``, ``.2``, ... when taken); the new path."""
    target = path.with_name(path.name + suffix)
    n = 0
    while target.exists():
        n += 1
        target = path.with_name(f'{path.name}{suffix}.{n}')
    path.replace(target)
    return target


def _msg(name: str) -> Any:
    import mocap_calib_msgs.msg as m

    return getattr(m, name)


def _srv(name: str) -> Any:
    import mocap_calib_msgs.srv as s

    return getattr(s, name)


def _tf() -> Any:
    from tf2_msgs.msg import TFMessage

    return TFMessage


def _progress_msg() -> Any:
    from mocap_calib_msgs.msg import StreamProgress

    return StreamProgress


def _string() -> Any:
    from std_msgs.msg import String

    return String


def _info_topic(template: str, camera: str) -> str:
    """``camera_info_topic`` for ``camera``; ConfigError when it does not name the camera."""
    if '{camera}' not in template:
        raise ConfigError(
            f"calibrator: camera_info_topic {template!r} must contain '{{camera}}' (one topic "
            'per camera)'
        )
    return template.replace('{camera}', camera)


def _camera_info() -> Any:
    from sensor_msgs.msg import CameraInfo

    return CameraInfo


def main(args: list[str] | None = None) -> None:
    """``ros2 run mocap_calib calibrator_node`` / ``mocap-calib`` live entry point."""
    rclpy.init(args=args)
    try:
        node = CalibratorNode()
    except (MocapCalibError, ParameterException) as err:
        print(f'calibrator_node: error: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        raise SystemExit(1) from None
    spin_until_shutdown(node, MultiThreadedExecutor(num_threads=2))


if __name__ == '__main__':
    main()
