"""Matcher node ``matcher``: per-camera blobs + rig -> matched, triangulated markers.

Topics:

* subscribes ``/mocap/<cam>/markers`` (``mocap_calib_msgs/MarkerObservations``, reliable,
  depth 1000: :data:`~mocap_calib.ros.intake.STREAM_DEPTH`) for every camera of the
  ``cameras`` parameter, taken as serialized bytes
  (:mod:`mocap_calib.io.cdr`) by a thread of their own outside the executor
  (:mod:`mocap_calib.ros.intake`; the executor's callbacks hold its lock);
* subscribes ``/mocap/rig`` (``RigCalibration``, reliable, transient local, depth 1); a
  new rig replaces the matcher's (its tracks restart);
* subscribes ``/mocap/replay/end`` (``std_msgs/String``): a replay ended, the frames held
  for late cameras go out at once;
* publishes ``/mocap/matched`` (``MatchedFrame``, reliable, depth 1000; serialized by
  :func:`mocap_calib.io.cdr.matched_frame_cdr`): camera order of
  the rig, positions in mm in the rig's world frame, ``filled`` flags, blob counters.

What the node does with the streams between messages (no ROS) is
:class:`~mocap_calib.io.live_matching.LiveMatching`. The streams are grouped into rig frames by
:class:`~mocap_calib.core.matching.sync.StreamSynchronizer`
(parameters ``sync.*``, read-only); incomplete groups are released after
``sync.timeout_ns``, checked at every message and every half timeout (10 ms to 1 s: the
streams stopped) by the intake thread, which also ticks ``/mocap/progress``. Each group
goes through the incremental
:class:`~mocap_calib.core.matching.streaming.Matcher` (parameters = the fields of
:class:`~mocap_calib.core.matching.config.MatcherConfig`; ``wand_length_mm`` <= 0 = no length
gate). ``MatchedFrame.frame_index`` counts the rig frames this node released (0 = first),
its stamp is the group's first stamp. Until a rig arrives, observations are counted and
dropped (logged once, and the count again when the rig arrives).

The 3D gates are relative to the wand, as offline: the parameters and how they scale are
:mod:`mocap_calib.ros.matcher_params`.

Status: once a second on ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``), one
``mocap_calib: matcher`` entry (hardware id ``matcher``): WARN ``waiting for a rig on
/mocap/rig`` until the first rig, then OK with the rig in use, or WARN naming a camera
whose stamps are more than half a frame period off the others' (its host clock: frames
cannot pair by stamp; :mod:`mocap_calib.core.matching.clock`) and which is missing from at
least 10 % of the rig frames released (a camera whose frames only arrive late, as in a
replay paced by a lagging detector, still pairs); its values are
:attr:`MatcherNode.counts` (observations dropped before the rig, malformed, frames
published, wand-valid frames, the synchroniser's counters).
"""

from __future__ import annotations

import threading
from dataclasses import replace
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mocap_calib_msgs.msg import MarkerObservations, MatchedFrame, RigCalibration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from mocap_calib.core.errors import MocapCalibError
from mocap_calib.core.geometry import epipolar
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.matching import assignment
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.matching.relative import matcher_for_rig
from mocap_calib.core.matching.streaming import Matcher
from mocap_calib.core.matching.sync import SyncCounters
from mocap_calib.io import cdr, messages
from mocap_calib.io.live_matching import LiveMatching, Matched
from mocap_calib.ros.intake import STREAM_DEPTH, Intake
from mocap_calib.ros.matcher_params import MatcherParameters
from mocap_calib.ros.progress import (
    PROGRESS_PERIOD_S,
    REPLAY_END_TOPIC,
    CameraCounters,
    ProgressPublisher,
)
from mocap_calib.ros.spin import run_node
from mocap_calib.ros.warn_once import WarnOnce

__all__ = ['MatcherNode', 'main']

RIG_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
#: Bounds of the timer that releases timed-out groups when no message comes, s (its period
#: is half ``sync.timeout_ns``; while messages come, each one checks the timeouts).
_POLL_PERIOD_S = (0.01, 1.0)
_STATUS_PERIOD_S = 1.0
OK, WARN = 0, 1  # diagnostic_msgs/DiagnosticStatus levels


def _warm_kernels() -> None:
    """Compile (or load from numba's cache) the matcher's kernels before the first frame,
    not on it (10-80 s when the cache is cold: an install that skipped ``./run setup``)."""
    if assignment.COMPILED:
        from mocap_calib.core.matching import kernels

        kernels.warm()
    if epipolar.COMPILED:
        from mocap_calib.core.geometry import kernels as geometry_kernels

        geometry_kernels.warm()


class MatcherNode(Node):
    """Node ``matcher``; keyword arguments go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('matcher', **kwargs)
        # The camera streams are taken by a thread of their own (intake); the executor's
        # callbacks that share their state hold its lock (serial).
        self._intake = Intake(self, lambda k, m: self._on_markers(m, self._topics[k]),
                              threading.Lock())  # fmt: skip
        self._once = WarnOnce(self)
        serial = self._intake.serialised
        params = MatcherParameters(self, on_change=serial(self._on_config))
        self._cameras, self._rate_hz = list(params.cameras), params.rate_hz
        self._topics = [f'/mocap/{cam}/markers' for cam in self._cameras]
        self._params, self._gate_params = params.matcher, params.gates
        self._sync_params, self._length_gate = params.sync, params.length_gate
        self._live = LiveMatching(self._cameras, self._once)  # io/live_matching.py
        self._offsets = self._live.offsets  # per-camera stamp offsets (host clocks)
        self._world_frame = ''
        self._rig_text = ''
        _warm_kernels()
        self._pub = self.create_publisher(MatchedFrame, '/mocap/matched', STREAM_DEPTH)
        self._progress = ProgressPublisher(
            self,
            inputs=[
                *(f'/mocap/{c}/markers' for c in self._cameras),
                '/mocap/rig',
                REPLAY_END_TOPIC,
            ],
            outputs=['/mocap/matched'],
            cameras=serial(self.camera_counters),
            timer=False,  # ticked by the intake thread (below)
        )
        self.create_subscription(RigCalibration, '/mocap/rig', serial(self._on_rig), RIG_QOS)
        self.create_subscription(String, REPLAY_END_TOPIC, serial(self._on_replay_end), 10)
        for topic in self._topics:
            self._intake.add(MarkerObservations, topic, STREAM_DEPTH, raw=True)  # bytes: io/cdr.py
        low, high = _POLL_PERIOD_S
        poll_s = min(max(0.5e-9 * self._sync_params.config.timeout_ns, low), high)
        # The frequent periodic work runs on the intake thread, not as executor timers
        # (each executor wake-up costs more than the work: ros/intake.py).
        self._intake.every(poll_s, serial(self._poll))
        self._intake.every(PROGRESS_PERIOD_S, self._progress.tick)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(_STATUS_PERIOD_S, serial(self._publish_status))
        self._intake.start()
        self.get_logger().info(
            f'matching {self._cameras} -> /mocap/matched; waiting for a rig on /mocap/rig'
        )

    def destroy_node(self) -> None:
        """Stop the camera intake, then destroy the node."""
        self._intake.stop()
        super().destroy_node()

    @property
    def waiting_for_rig(self) -> bool:
        """No rig has arrived yet."""
        return self._live.matcher is None

    @property
    def rig(self) -> Rig | None:
        """The rig matched against (None before the first)."""
        return self._live.matcher.rig if self._live.matcher else None

    @property
    def config(self) -> MatcherConfig:
        """The matcher parameters as given (3D gates at their defaults not yet scaled)."""
        return self._params.config

    def matcher_config(self, rig: Rig) -> MatcherConfig:
        """What the matcher runs with ``rig``: :attr:`config` with its 3D gates relative
        to the wand (module docstring)."""
        return matcher_for_rig(
            rig,
            self._params.config,
            gates=self._gate_params.config,
            rate_hz=self._rate_hz,
            length_gate=self._length_gate,
        )

    @property
    def counts(self) -> dict[str, int]:
        """Observations before the rig, malformed ones, frames published, synchroniser counts."""
        sync = (self._live.sync.counters if self._live.sync else SyncCounters()).as_dict()
        return {**self._live.counts, **{f'sync_{k}': v for k, v in sync.items()}}

    def camera_counters(self) -> dict[str, CameraCounters]:
        """Per subscribed camera: frames received, dropped, late, missing, last seen."""
        received = self._progress.counts()[0]
        return {
            cam: CameraCounters(
                received=received.get(f'/mocap/{cam}/markers', 0),
                dropped=c.dropped,
                late=c.late,
                missing=c.missing,
                last_received_ns=c.last_received_ns,
            )  # fmt: skip
            for cam, c in self._live.camera_counts().items()
        }

    @property
    def status(self) -> tuple[int, str]:
        """(diagnostic level, message) of the ``mocap_calib: matcher`` status."""
        if self._live.matcher is None:
            dropped = self._live.counts['before_rig']
            return WARN, f'waiting for a rig on /mocap/rig ({dropped} observations dropped)'
        return OK, f'matching with {self._rig_text}'

    def _publish_status(self) -> None:
        level, message = self.status
        offset = self._offsets.warnings(self._live.unpaired())
        for cam, text in offset.items():  # logged once per camera; the status says it on
            self._once(f'stamp offset {cam}', text)
        if offset and level == OK:
            level, message = WARN, '; '.join(offset.values())
        values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counts.items())]
        status = DiagnosticStatus(
            level=bytes([level]), name='mocap_calib: matcher', hardware_id='matcher',
            message=message, values=values,
        )  # fmt: skip
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)

    def _on_rig(self, msg: Any) -> None:
        self._progress.took('/mocap/rig')
        try:
            rig = messages.rig_from_msg(msg)
            matcher = Matcher(rig, self.matcher_config(rig))
            sync_cfg = replace(
                self._sync_params.config,
                camera_names=tuple(n for n in rig.names if n in self._cameras),
            )
        except MocapCalibError as err:
            self.get_logger().error(
                f'/mocap/rig {msg.calibration_id!r} refused (subscribed '
                f'cameras {self._cameras}), keeping the previous rig: {err}'
            )
            return
        first = self._live.matcher is None
        self._publish(self._live.use(matcher, sync_cfg))  # frames held by another sync
        self._progress.rig(messages.stamp_to_ns(msg.header.stamp))
        self._world_frame = msg.header.frame_id
        self._rig_text = f'rig {msg.calibration_id!r} ({msg.method}, {len(rig)} cameras)'
        self.get_logger().info(
            f'rig {msg.calibration_id!r} ({msg.method}, cameras {list(rig.names)}) in use'
            + (
                f'; {self._live.counts["before_rig"]} observations were dropped while waiting '
                'for it'
                if first
                else ', replacing the previous rig (tracks restart)'
            )
        )
        for x in sorted(set(rig.names) - set(self._cameras)):
            self._once(f'unsubscribed {x}', f'rig camera {x!r} is not in the cameras parameter: '
                       'its blobs are not matched')  # fmt: skip
        for x in sorted(set(self._cameras) - set(rig.names)):
            self._once(f'not in rig {x}', f'camera {x!r} is not in the rig: its observations '
                       'are counted (sync_unknown_camera) and ignored')  # fmt: skip

    def _on_config(self, _config: object) -> None:
        live = self._live
        if live.matcher is not None and live.sync is not None:
            rig = live.matcher.rig
            live.use(Matcher(rig, self.matcher_config(rig)), live.sync.config)

    def _on_markers(self, msg: Any, topic: str) -> None:
        try:  # serialized (the intake's) or a message object: io/cdr.read_observation
            self._publish(self._live.observe(msg, topic, self.get_clock().now().nanoseconds))
        finally:  # taken, whatever became of it (the acknowledgement a replay waits for)
            self._progress.took(topic)

    def _on_replay_end(self, _msg: Any) -> None:
        # Nothing more comes: the frames held for late cameras go out now, before the end
        # is counted (the calibrator waits for the frames sent up to the counted end).
        try:
            self._flush()
        finally:
            self._progress.took(REPLAY_END_TOPIC)

    def _poll(self) -> None:
        self._publish(self._live.poll(self.get_clock().now().nanoseconds))

    def _flush(self) -> None:
        self._publish(self._live.flush())

    def _publish(self, frames: list[Matched]) -> None:
        for m in frames:
            self._pub.publish(  # serialized here (io/cdr.py): the typed writer is conv's
                cdr.matched_frame_cdr(m.result, stamp_ns=m.stamp_ns, world_frame=self._world_frame)
            )
            self._progress.sent('/mocap/matched')


def main(args: list[str] | None = None) -> None:
    """``ros2 run mocap_calib matcher_node``."""
    run_node('matcher_node', MatcherNode, args)
