"""Acknowledgements along the graph: what each node took and sent (``/mocap/progress``).

A reliable topic with a keep-last queue still loses messages on a loaded machine: when
a subscriber's callbacks fall behind, its queue (100 messages) overflows and the oldest
unread ones are overwritten, although DDS acknowledged them (the issue that found it:
the calibrator got 735 of 900 wand frames of a replay). So every node of the chain
counts, per topic, the messages its callbacks took and the messages it published, and
says so on ``/mocap/progress`` (:class:`ProgressPublisher`; ``StreamProgress``,
transient local, every 50 ms while the counts move, every second otherwise). A replay
paced by those counts (:class:`AckWindow`) keeps at most ``window`` messages on the way
to each subscriber of each topic, its own topics and the ones between nodes
(``/mocap/matched`` from the matcher to the calibrator): no queue can overflow, however
slow a node is; the replay waits for it instead.

The counts are the same numbers the operator sees: the matcher adds its per-camera
counters (frames received, dropped, late, missing) to its progress, the calibrator shows
them in its status.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mocap_calib.core.stall import CameraHealth

__all__ = [
    'PROGRESS_TOPIC',
    'REPLAY_END_TOPIC',
    'progress_qos',
    'CameraCounters',
    'ProgressPublisher',
    'NodeProgress',
    'progress_from_msg',
    'AckWindow',
]

PROGRESS_TOPIC = '/mocap/progress'
#: A replay says on it that it ended (``std_msgs/String``, reliable; published once every
#: node it is paced by took all of it): the matcher releases the frames it holds for late
#: cameras, the calibrator ends a wand collection whose frames are then all in.
REPLAY_END_TOPIC = '/mocap/replay/end'
#: Publication period while counts change, s (the replay's acknowledgement latency).
PROGRESS_PERIOD_S = 0.05
#: Publication period while nothing changes, s.
HEARTBEAT_S = 1.0


def progress_qos() -> Any:
    """Reliable, transient local (a late replay gets each node's latest), keep last 20."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=20,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


@dataclass(frozen=True, slots=True)
class CameraCounters:
    """Per-camera counters of a node that synchronises camera streams (the matcher).

    Attributes:
        received: frames of the camera taken.
        dropped: frames refused (malformed, before a rig, not in the rig, a repeat), and
            frames that never came (gaps in the camera's frame_index: lost on the way).
        late: frames that came after their rig frame had gone out without them.
        missing: rig frames that went out without this camera.
        last_received_ns: node time of the camera's last frame, ns (0 = none yet).
    """

    received: int = 0
    dropped: int = 0
    late: int = 0
    missing: int = 0
    last_received_ns: int = 0


@dataclass(frozen=True, slots=True)
class NodeProgress:
    """One ``StreamProgress`` message as plain values.

    Attributes:
        node: the node's name.
        stamp_ns: node time of the message, ns.
        received: input topic -> messages taken.
        sent: output topic -> messages published.
        rig_stamp_ns: header stamp of the rig in use, ns (0 = none).
        cameras: camera name -> counters (rig order; empty for a node without them).
    """

    node: str
    stamp_ns: int = 0
    received: Mapping[str, int] = field(default_factory=dict)
    sent: Mapping[str, int] = field(default_factory=dict)
    rig_stamp_ns: int = 0
    cameras: Mapping[str, CameraCounters] = field(default_factory=dict)

    def health(self, names: Collection[str]) -> dict[str, CameraHealth]:
        """The cameras of ``names`` as :func:`~mocap_calib.core.stall.stall_message`
        reads them: seconds silent at this message's time, frames dropped and late."""
        return {
            name: CameraHealth(
                (self.stamp_ns - c.last_received_ns) * 1e-9 if c.last_received_ns else None,
                c.dropped,
                c.late,
            )
            for name, c in self.cameras.items()
            if name in names
        }


def progress_from_msg(msg: Any) -> NodeProgress:
    """A ``StreamProgress`` message -> :class:`NodeProgress` (arrays of unequal length are
    cut to the shortest: a malformed message cannot raise in a callback)."""
    cams = {
        str(name): CameraCounters(int(r), int(d), int(la), int(m), int(t))
        for name, r, d, la, m, t in zip(
            msg.camera_names, msg.frames_received, msg.frames_dropped, msg.frames_late,
            msg.frames_missing, msg.last_received_ns, strict=False,
        )
    }  # fmt: skip
    return NodeProgress(
        node=str(msg.node),
        stamp_ns=int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec),
        received=dict(zip(map(str, msg.input_topics), map(int, msg.input_received), strict=False)),
        sent=dict(zip(map(str, msg.output_topics), map(int, msg.output_sent), strict=False)),
        rig_stamp_ns=int(msg.rig_stamp_ns),
        cameras=cams,
    )


class ProgressPublisher:
    """Count a node's messages in and out and publish them on ``/mocap/progress``.

    Args:
        node: the node (its name goes in the messages).
        inputs: input topics (listed from the start, with 0).
        outputs: output topics.
        cameras: returns the per-camera counters to publish (called on the timer).
        timer: publish from a timer of ``node`` every :data:`PROGRESS_PERIOD_S`; False:
            the node calls :meth:`tick` as often (its stream intake does:
            :meth:`mocap_calib.ros.intake.Intake.every`).
    """

    def __init__(
        self,
        node: Any,
        *,
        inputs: Iterable[str] = (),
        outputs: Iterable[str] = (),
        cameras: Callable[[], Mapping[str, CameraCounters]] | None = None,
        timer: bool = True,
    ) -> None:
        from mocap_calib_msgs.msg import StreamProgress

        self._node = node
        self._msg = StreamProgress
        self._lock = threading.Lock()
        self._received = dict.fromkeys(inputs, 0)
        self._sent = dict.fromkeys(outputs, 0)
        self._cameras = cameras
        self._rig_stamp_ns = 0
        self._changed = True
        self._last_wall = 0.0
        self._pub = node.create_publisher(StreamProgress, PROGRESS_TOPIC, progress_qos())
        if timer:
            node.create_timer(PROGRESS_PERIOD_S, self.tick)

    def took(self, topic: str, n: int = 1) -> None:
        """``n`` messages of ``topic`` were taken by a callback."""
        with self._lock:
            self._received[topic] = self._received.get(topic, 0) + n
            self._changed = True

    def sent(self, topic: str, n: int = 1) -> None:
        """``n`` messages were published on ``topic``."""
        with self._lock:
            self._sent[topic] = self._sent.get(topic, 0) + n
            self._changed = True

    def rig(self, stamp_ns: int) -> None:
        """The rig in use now has header stamp ``stamp_ns``."""
        with self._lock:
            self._rig_stamp_ns = int(stamp_ns)
            self._changed = True

    def counts(self) -> tuple[dict[str, int], dict[str, int]]:
        """(received per input topic, sent per output topic) so far."""
        with self._lock:
            return dict(self._received), dict(self._sent)

    def tick(self) -> None:
        """Publish the counts if they changed (or a heartbeat is due)."""
        now = time.monotonic()
        with self._lock:
            if not self._changed and now - self._last_wall < HEARTBEAT_S:
                return
            self._changed = False
            self._last_wall = now
            received, sent, rig = dict(self._received), dict(self._sent), self._rig_stamp_ns
        self.publish(received, sent, rig)

    def publish(self, received: Mapping[str, int], sent: Mapping[str, int], rig: int) -> None:
        """Publish one ``StreamProgress`` now."""
        m = self._msg()
        m.header.stamp = self._node.get_clock().now().to_msg()
        m.node = self._node.get_name()
        m.input_topics, m.input_received = list(received), list(received.values())
        m.output_topics, m.output_sent = list(sent), list(sent.values())
        m.rig_stamp_ns = int(rig)
        cams = self._cameras() if self._cameras is not None else {}
        m.camera_names = list(cams)
        m.frames_received = [c.received for c in cams.values()]
        m.frames_dropped = [c.dropped for c in cams.values()]
        m.frames_late = [c.late for c in cams.values()]
        m.frames_missing = [c.missing for c in cams.values()]
        m.last_received_ns = [c.last_received_ns for c in cams.values()]
        self._pub.publish(m)


class AckWindow:
    """Whether a replay may publish more: at most ``window`` messages unacknowledged.

    Pure bookkeeping (no ROS): feed it the replay's own publication counts and the
    latest :class:`NodeProgress` of every node it is paced by. For each paced node and
    each of its input topics, the messages on the way are those produced (by the replay
    itself for its own topics, else by the paced nodes that list the topic as an output)
    minus those the node took, both counted from the first progress seen of each node
    (so that earlier traffic does not count).

    Args:
        nodes: names of the nodes to be paced by.
        window: messages allowed on the way per (node, topic); below the subscribers'
            queue depth (100 for the calibration topics).
    """

    def __init__(self, nodes: Sequence[str], *, window: int = 50) -> None:
        if window < 1:
            raise ValueError(f'window must be >= 1, got {window}')
        self.nodes = tuple(nodes)
        self.window = int(window)
        self._base: dict[str, NodeProgress] = {}
        self._latest: dict[str, NodeProgress] = {}
        self._lost: dict[tuple[str, str], int] = {}

    def update(self, progress: NodeProgress) -> None:
        """The latest progress of a node (others are ignored)."""
        if progress.node not in self.nodes:
            return
        self._base.setdefault(progress.node, progress)
        self._latest[progress.node] = progress

    @property
    def missing(self) -> tuple[str, ...]:
        """Paced nodes not heard from yet."""
        return tuple(n for n in self.nodes if n not in self._latest)

    def first(self, node: str) -> NodeProgress | None:
        """The first progress heard of ``node`` (the baseline), or None."""
        return self._base.get(node)

    def latest(self, node: str) -> NodeProgress | None:
        """The latest progress of ``node``, or None."""
        return self._latest.get(node)

    def give_up(self, node: str, topic: str, count: int) -> None:
        """Count ``count`` messages on the way to ``node`` on ``topic`` as lost: they no
        longer hold the window (a paced replay that waited its ``paced_timeout_s``)."""
        key = (node, topic)
        self._lost[key] = self._lost.get(key, 0) + int(count)

    @property
    def lost(self) -> dict[tuple[str, str], int]:
        """(node, topic) -> messages given up as lost (:meth:`give_up`)."""
        return dict(self._lost)

    def backlog(self, published: Mapping[str, int]) -> dict[tuple[str, str], int]:
        """(node, topic) -> messages on the way to that node on that topic.

        Args:
            published: messages the replay published per topic since it started.
        """
        out: dict[tuple[str, str], int] = {}
        for name, p in self._latest.items():
            base = self._base[name]
            for topic, taken in p.received.items():
                if topic in published:
                    produced = published[topic]
                else:
                    producers = [
                        (q.sent[topic] - self._base[other].sent.get(topic, 0))
                        for other, q in self._latest.items()
                        if other != name and topic in q.sent
                    ]
                    if not producers:
                        continue
                    produced = sum(producers)
                lost = self._lost.get((name, topic), 0)
                out[(name, topic)] = produced - (taken - base.received.get(topic, 0)) - lost
        return out

    def undrained(self, published: Mapping[str, int]) -> dict[tuple[str, str], int]:
        """The (node, topic) backlogs still above zero (empty: every paced node took all
        that was produced for it; the end of a replay waits for it)."""
        return {k: v for k, v in self.backlog(published).items() if v > 0}

    def blocked(self, published: Mapping[str, int]) -> dict[tuple[str, str], int]:
        """The (node, topic) backlogs at or above the window (empty: go on)."""
        return {k: v for k, v in self.backlog(published).items() if v >= self.window}
