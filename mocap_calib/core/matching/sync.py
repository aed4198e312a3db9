"""Synchronisation of per-camera observation streams into rig frames (pure; for the node).

Each camera publishes its blobs of one exposure as one message. A rig frame is the set
of messages, one per camera, of the same exposure: same ``frame_index`` (cameras on a
common trigger counter) or stamps within ``tolerance_ns`` of each other. The
:class:`StreamSynchronizer` collects messages into pending groups and releases a group

* as soon as every camera has delivered (``complete``);
* when a *newer* group completes first: the older ones can no longer complete in order
  (each camera's stream is ordered), so they go out before it, incomplete
  (``superseded``);
* ``timeout_ns`` after its first message (``timeout``, see :meth:`~StreamSynchronizer.poll`);
* when the queue of pending groups is full: the oldest one (``overflow``).

Groups are released strictly in the order of their key, so downstream (the matcher)
sees frames in increasing order. Anomalies are counted, never raised: messages for a
group already released (``late``), a second message of a camera for one group
(``duplicate``), a message older than the previous one of its camera
(``out_of_order``; it still joins its group if that is pending) and messages of cameras
not in the rig (``unknown_camera``). Time is an argument (``now_ns``), so the logic is
deterministic and testable without a clock.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, Generic, Literal, TypeVar, get_args

import numpy as np

from mocap_calib.core.checks import Span, check_field_types, check_ranges
from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.observations import UNLABELLED, Observations

__all__ = [
    'SyncKey',
    'ReleaseReason',
    'SyncConfig',
    'SyncGroup',
    'SyncCounters',
    'StreamSynchronizer',
    'observations_from_group',
]

T = TypeVar('T')

SyncKey = Literal['stamp', 'frame_index']
ReleaseReason = Literal['complete', 'superseded', 'timeout', 'overflow', 'flush']


@dataclass(frozen=True, slots=True, kw_only=True)
class SyncConfig:
    """Parameters of the stream synchroniser (validated on construction).

    Attributes:
        camera_names: the cameras to wait for, rig order (unique, >= 1).
        key: group by ``'stamp'`` (within ``tolerance_ns``) or by equal ``'frame_index'``.
        tolerance_ns: largest stamp difference within one group, ns (``'stamp'`` key);
            keep it below half the frame period (4 ms at 120 Hz).
        timeout_ns: a group incomplete this long after its first message is released.
        max_pending: pending groups held at most (the oldest is released beyond).
    """

    camera_names: tuple[str, ...]
    key: SyncKey = 'stamp'
    tolerance_ns: int = 2_000_000
    timeout_ns: int = 50_000_000
    max_pending: int = 16

    def __post_init__(self) -> None:
        check_field_types(self, 'sync parameter')
        names = tuple(self.camera_names)
        object.__setattr__(self, 'camera_names', names)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise ConfigError(
                f"sync parameter 'camera_names': need non-empty names, got {names!r}"
            )
        if len(set(names)) != len(names):
            raise ConfigError(f"sync parameter 'camera_names': names repeat in {list(names)}")
        if self.key not in get_args(SyncKey):
            raise ConfigError(
                f"sync parameter 'key': expected one of {get_args(SyncKey)}, got {self.key!r}"
            )
        check_ranges(
            self,
            {
                'tolerance_ns': Span(low=0, integer=True),
                'timeout_ns': Span(low=1, integer=True),
                'max_pending': Span(low=1, integer=True),
            },
            'sync parameter {name!r}: must be {span}, got {value!r}',
        )

    @classmethod
    def from_mapping(cls, params: Mapping[str, Any]) -> SyncConfig:
        """Build from a mapping (a node's ``ros__parameters``); unknown keys are refused.

        Raises:
            ConfigError: unknown key, missing ``camera_names`` or an invalid value.
        """
        known = {f.name for f in fields(cls)}
        for key in params:
            if key not in known:
                raise ConfigError(
                    f'unknown sync parameter {key!r} (known: {", ".join(sorted(known))})'
                )
        if 'camera_names' not in params:
            raise ConfigError("sync parameter 'camera_names' is required")
        values = dict(params)
        names = values['camera_names']
        if isinstance(names, str) or not isinstance(names, Sequence):
            raise ConfigError(f"sync parameter 'camera_names': expected a list, got {names!r}")
        values['camera_names'] = tuple(names)
        return cls(**values)


@dataclass(frozen=True, slots=True)
class SyncGroup(Generic[T]):
    """One released rig frame.

    Attributes:
        stamp_ns: stamp of the group's first message, ns.
        frame_index: frame index of the group's first message.
        messages: per camera (config order) its message, or None if it did not arrive.
        complete: every camera delivered.
        reason: why the group was released (see the module docstring).
    """

    stamp_ns: int
    frame_index: int
    messages: tuple[T | None, ...]
    complete: bool
    reason: ReleaseReason

    def missing(self, camera_names: Sequence[str]) -> tuple[str, ...]:
        """Names of the cameras whose message is absent (``camera_names`` = config's)."""
        return tuple(n for n, m in zip(camera_names, self.messages, strict=True) if m is None)


_RESET_SPAN_NS = 1_000_000_000
"""A message more than 1 s behind the last released stamp restarts the grouping."""
_RESET_SPAN_FRAMES = 120
"""The same for the ``frame_index`` key: 120 frames."""


@dataclass(frozen=True, slots=True)
class SyncCounters:
    """Running counts of a :class:`StreamSynchronizer` (messages or groups)."""

    received: int = 0
    complete: int = 0
    incomplete: int = 0
    late: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    unknown_camera: int = 0
    overflow: int = 0
    reset: int = 0

    def as_dict(self) -> dict[str, int]:
        """Counts by name, in field order."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


@dataclass(slots=True)
class _Pending(Generic[T]):
    key: int
    stamp_ns: int
    frame_index: int
    created_ns: int
    messages: list[T | None]
    count: int = 0


class StreamSynchronizer(Generic[T]):
    """Group per-camera messages into rig frames (see the module docstring).

    Args:
        config: cameras, key, tolerance, timeout and queue bound.
    """

    __slots__ = ('_cfg', '_index', '_pending', '_last_key', '_released_key', '_counts',
                 '_per_camera')  # fmt: skip

    def __init__(self, config: SyncConfig) -> None:
        self._cfg = config
        self._index = {n: i for i, n in enumerate(config.camera_names)}
        self._pending: list[_Pending[T]] = []  # sorted by key
        self._last_key: list[int | None] = [None] * len(config.camera_names)
        self._released_key: int | None = None
        self._counts = dict.fromkeys(SyncCounters().as_dict(), 0)
        # per camera: received, late, duplicate, missing (see camera_counters)
        self._per_camera = np.zeros((len(config.camera_names), 4), dtype=np.int64)

    @property
    def config(self) -> SyncConfig:
        """The configuration."""
        return self._cfg

    @property
    def counters(self) -> SyncCounters:
        """Counts so far."""
        return SyncCounters(**self._counts)

    def camera_counters(self) -> dict[str, dict[str, int]]:
        """Per camera (config order): messages ``received``, ``late`` (after their group
        went out), ``duplicate`` (a second one for a group) and the groups released
        ``missing`` it (incomplete without this camera)."""
        keys = ('received', 'late', 'duplicate', 'missing')
        return {
            name: dict(zip(keys, (int(v) for v in row), strict=True))
            for name, row in zip(self._cfg.camera_names, self._per_camera, strict=True)
        }

    @property
    def pending(self) -> int:
        """Groups waiting (at most ``max_pending``)."""
        return len(self._pending)

    def _key(self, stamp_ns: int, frame_index: int) -> int:
        return int(stamp_ns) if self._cfg.key == 'stamp' else int(frame_index)

    def _tol(self) -> int:
        return int(self._cfg.tolerance_ns) if self._cfg.key == 'stamp' else 0

    def _reset_span(self) -> int:
        """How far behind the released key a message may be and still count as late."""
        return _RESET_SPAN_NS if self._cfg.key == 'stamp' else _RESET_SPAN_FRAMES

    def push(
        self, camera: str, stamp_ns: int, frame_index: int, message: T, now_ns: int
    ) -> list[SyncGroup[T]]:
        """Add one camera's message; return the groups this releases (in key order).

        Args:
            camera: the publishing camera's name.
            stamp_ns: the exposure stamp, ns.
            frame_index: the camera's frame counter.
            message: the payload (kept as is in the group).
            now_ns: the current time, ns (for the timeout).
        """
        self._counts['received'] += 1
        c = self._index.get(camera)
        if c is None:
            self._counts['unknown_camera'] += 1
            return []
        self._per_camera[c, 0] += 1
        key = self._key(stamp_ns, frame_index)
        tol = self._tol()
        last = self._last_key[c]
        if last is not None and key < last:
            self._counts['out_of_order'] += 1
        else:
            self._last_key[c] = key
        group = self._find(key, tol)
        if group is None:
            if self._released_key is not None and key <= self._released_key + tol:
                if self._released_key - key <= self._reset_span():
                    self._counts['late'] += 1
                    self._per_camera[c, 1] += 1
                    return []
                # Far behind what was released: the time base jumped (a camera's clock
                # glitched forward once and that group timed out, or a recording looped).
                # Start again from this message rather than drop every later one as late.
                self._counts['reset'] += 1
                self._released_key = None
            out: list[SyncGroup[T]] = []
            if len(self._pending) >= self._cfg.max_pending:
                self._counts['overflow'] += 1
                out.extend(self._release_upto(0, 'overflow'))
            group = _Pending(
                key, int(stamp_ns), int(frame_index), int(now_ns), [None] * len(self._index)
            )
            keys = [g.key for g in self._pending]
            pos = int(np.searchsorted(keys, key)) if keys else 0
            self._pending.insert(pos, group)
        else:
            out = []
        if group.messages[c] is not None:
            self._counts['duplicate'] += 1
            self._per_camera[c, 2] += 1
            return out
        group.messages[c] = message
        group.count += 1
        if group.count == len(self._index):
            pos = self._pending.index(group)
            out.extend(self._release_upto(pos, 'complete'))
        return out

    def poll(self, now_ns: int) -> list[SyncGroup[T]]:
        """Release every group waiting ``timeout_ns`` or longer (and the older ones)."""
        out: list[SyncGroup[T]] = []
        timeout = self._cfg.timeout_ns
        while True:
            expired = [i for i, g in enumerate(self._pending) if now_ns - g.created_ns >= timeout]
            if not expired:
                return out
            out.extend(self._release_upto(expired[-1], 'timeout'))

    def flush(self) -> list[SyncGroup[T]]:
        """Release every pending group (end of stream)."""
        if not self._pending:
            return []
        return self._release_upto(len(self._pending) - 1, 'flush')

    def _find(self, key: int, tol: int) -> _Pending[T] | None:
        best: _Pending[T] | None = None
        best_d = tol + 1
        for g in self._pending:
            d = abs(g.key - key)
            if d <= tol and d < best_d:
                best, best_d = g, d
        return best

    def _release_upto(self, pos: int, reason: ReleaseReason) -> list[SyncGroup[T]]:
        """Release pending groups 0..pos; the older ones count as superseded."""
        out: list[SyncGroup[T]] = []
        for i, g in enumerate(self._pending[: pos + 1]):
            complete = g.count == len(self._index)
            why: ReleaseReason
            if complete:
                why = 'complete'
            elif i == pos or reason == 'flush':
                why = reason
            else:
                why = 'superseded'
            self._counts['complete' if complete else 'incomplete'] += 1
            if not complete:
                self._per_camera[[m is None for m in g.messages], 3] += 1
            out.append(SyncGroup(g.stamp_ns, g.frame_index, tuple(g.messages), complete, why))
            self._released_key = g.key
        del self._pending[: pos + 1]
        return out


def observations_from_group(
    group: SyncGroup[Array], camera_names: Sequence[str], *, frame: int
) -> Observations:
    """The blobs of a released group as one frame of :class:`Observations`.

    Args:
        group: a group whose messages are (n_c, 2) pixel arrays (or None).
        camera_names: the synchroniser's camera names (order of ``group.messages``).
        frame: the frame number to give the rows (increasing along the stream).

    Raises:
        ObservationError: a payload is not an (n, 2) array, or has non-finite values.
    """
    uvs: list[Array] = []
    cams: list[int] = []
    for c, (name, msg) in enumerate(zip(camera_names, group.messages, strict=True)):
        if msg is None:
            continue
        uv = np.asarray(msg, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ObservationError(
                f'frame {frame}, camera {name!r}: blobs must be (n, 2), got {uv.shape}'
            )
        uvs.append(uv)
        cams.extend([c] * uv.shape[0])
    n = len(cams)
    uv_all = np.concatenate(uvs) if uvs else np.zeros((0, 2))
    return Observations(
        tuple(camera_names),
        np.full(n, frame, dtype=np.int64),
        np.array(cams, dtype=np.int64),
        uv_all,
        np.full(n, UNLABELLED, dtype=np.int64),
    )
