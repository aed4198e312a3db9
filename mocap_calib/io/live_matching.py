"""A live matching of camera streams: what the matcher node does, without ROS.

:class:`LiveMatching` takes each camera's ``MarkerObservations`` (its serialized bytes or
a message object, :func:`mocap_calib.io.cdr.read_observation`), counts what the operator
must see per camera (frames malformed, dropped before the rig, never arrived: gaps in
the camera's ``frame_index``), groups the streams into rig frames
(:class:`~mocap_calib.core.matching.sync.StreamSynchronizer`) and matches each released
group (:class:`~mocap_calib.core.matching.streaming.Matcher`); it keeps the per-camera
stamp offsets (:class:`~mocap_calib.core.matching.clock.StampOffsets`). The node
(:mod:`mocap_calib.ros.matcher_node`) translates: it hands over messages and node times,
publishes what comes back and logs through the ``warn_once(key, text)`` callback.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mocap_calib.core.errors import MocapCalibError
from mocap_calib.core.matching.clock import StampOffsets
from mocap_calib.core.matching.results import MatchedFrameResult
from mocap_calib.core.matching.streaming import Matcher
from mocap_calib.core.matching.sync import (
    StreamSynchronizer,
    SyncConfig,
    SyncGroup,
    observations_from_group,
)
from mocap_calib.io import cdr

__all__ = ['LIVE_COUNTS', 'CameraCounts', 'LiveMatching', 'Matched']

#: What :attr:`LiveMatching.counts` counts, each from 0: observations dropped before the
#: rig, frames lost (gaps in a camera's ``frame_index``), malformed observations, released
#: frames the matcher refused, frames published and, of those, frames with a valid wand.
LIVE_COUNTS = ('before_rig', 'lost', 'malformed', 'match_errors', 'published', 'wand_valid')

#: Share of the released rig frames a camera must be missing from before its stamp offset
#: is called a clock (frames that do not pair), not an arrival delay.
UNPAIRED_SHARE = 0.1


@dataclass(frozen=True, slots=True)
class Matched:
    """One released rig frame matched: the result and the group's (first) stamp, ns."""

    result: MatchedFrameResult
    stamp_ns: int


@dataclass(frozen=True, slots=True)
class CameraCounts:
    """What became of one camera's frames (the node adds what its topic received)."""

    dropped: int  # malformed, before the rig, duplicates, never arrived
    late: int
    missing: int
    last_received_ns: int  # node time of its last frame (0 = none yet)


class LiveMatching:
    """The matcher node's state between messages (see the module docstring).

    Args:
        cameras: the subscribed cameras.
        warn_once: ``warn_once(key, text)``: a warning logged once per key.
    """

    def __init__(self, cameras: list[str], warn_once: Callable[[str, str], None]) -> None:
        self.cameras = list(cameras)
        self._once = warn_once
        self.matcher: Matcher | None = None
        self.sync: StreamSynchronizer[Any] | None = None
        self.frame = 0  # rig frames released so far (the next one's frame_index)
        self.counts: Counter[str] = Counter(dict.fromkeys(LIVE_COUNTS, 0))
        self._dropped: Counter[str] = Counter()  # per camera
        self._last_ns: dict[str, int] = {}  # per camera, node time of its last frame
        self._last_index: dict[str, int] = {}  # per camera, frame_index of its last frame
        self._lost: Counter[str] = Counter()  # per camera, frames that never came (gaps)
        self.offsets = StampOffsets()  # per-camera stamp offsets (host clocks)

    def use(self, matcher: Matcher, sync_config: SyncConfig) -> list[Matched]:
        """Match with ``matcher`` from now on (a new rig: its tracks start afresh); a new
        synchroniser configuration releases the frames held, matched by the old matcher."""
        out: list[Matched] = []
        if self.sync is None or self.sync.config != sync_config:
            out = self.flush()
            self.sync = StreamSynchronizer(sync_config)
        self.matcher = matcher
        return out

    def observe(self, msg: Any, topic: str, now_ns: int) -> list[Matched]:
        """One ``MarkerObservations`` (bytes or a message) of ``/mocap/<cam>/markers``
        taken at node time ``now_ns``; returns the rig frames it (or a timeout) released,
        matched. A malformed one is counted, warned about once per camera and dropped."""
        cam = cdr.topic_camera(topic)  # the topic's camera (a message may name another)
        self._last_ns[cam] = now_ns
        try:
            obs = cdr.read_observation(msg, topic=topic)
        except MocapCalibError as err:
            self.counts['malformed'] += 1
            self._dropped[cam] += 1
            self._once(f'malformed {cam}', f'observation refused: {err}')
            return []
        last = self._last_index.get(cam)
        if last is not None and obs.frame_index > last + 1:
            # Frames the camera numbered but that never reached this node (a queue that
            # overflowed, a network that lost them): counted as dropped, as the operator
            # must see them.
            self._lost[cam] += obs.frame_index - last - 1
            self.counts['lost'] += obs.frame_index - last - 1
        self._last_index[cam] = obs.frame_index  # (a counter that restarts is no loss)
        if self.sync is None:
            self._dropped[cam] += 1
            self.counts['before_rig'] += 1
            self._once(
                'no rig',
                'no rig yet (waiting on /mocap/rig): observations are '
                'counted and dropped until it arrives',
            )
            return []
        sync = self.sync
        out = self._match(sync.push(obs.camera_name, obs.stamp_ns, obs.frame_index, obs.uv_px,
                                    now_ns))  # fmt: skip
        if sync.pending:  # the groups timed out meanwhile (no timer wake-up)
            out += self._match(sync.poll(now_ns))
        self.offsets.push(cam, obs.stamp_ns, now_ns)
        return out

    def poll(self, now_ns: int) -> list[Matched]:
        """The groups timed out by node time ``now_ns``, matched."""
        return self._match(self.sync.poll(now_ns)) if self.sync is not None else []

    def flush(self) -> list[Matched]:
        """Every group held, released now and matched (a replay ended, a new synchroniser)."""
        return self._match(self.sync.flush()) if self.sync is not None else []

    def camera_counts(self) -> dict[str, CameraCounts]:
        """Per subscribed camera: frames dropped, late, missing, its last frame's time."""
        sync = self.sync.camera_counters() if self.sync else {}
        return {
            cam: CameraCounts(
                dropped=self._dropped[cam]
                + sync.get(cam, {}).get('duplicate', 0)
                + self._lost[cam],
                late=sync.get(cam, {}).get('late', 0),
                missing=sync.get(cam, {}).get('missing', 0),
                last_received_ns=self._last_ns.get(cam, 0),
            )
            for cam in self.cameras
        }

    def unpaired(self) -> set[str]:
        """Cameras missing from at least :data:`UNPAIRED_SHARE` of the rig frames released
        (their frames do not pair by stamp; a camera that only arrives late is not one)."""
        released = self.counts['published'] + self.counts['match_errors']
        return {
            cam for cam, c in self.camera_counts().items()
            if released and c.missing >= UNPAIRED_SHARE * released
        }  # fmt: skip

    def _match(self, groups: list[SyncGroup[Any]]) -> list[Matched]:
        sync, matcher = self.sync, self.matcher
        if sync is None or matcher is None or not groups:  # groups come from a synchroniser
            return []
        out: list[Matched] = []
        for group in groups:
            obs = observations_from_group(group, sync.config.camera_names, frame=self.frame)
            try:
                result = matcher.push(obs, frame=self.frame)
            except MocapCalibError as err:
                self.counts['match_errors'] += 1
                self._once(f'match {type(err).__name__}', f'frame {self.frame} refused: {err}')
                continue
            except Exception as err:  # a bug must not stop the matching of later frames
                self.counts['match_errors'] += 1
                what = f'frame {self.frame} not matched (internal error): {err!r}'
                self._once(f'match internal {type(err).__name__}', what)
                continue
            finally:
                self.frame += 1
            self.counts['published'] += 1
            self.counts['wand_valid'] += int(result.stats.wand_valid)
            out.append(Matched(result, group.stamp_ns))
        return out
