"""Grouping per-camera observation messages into rig frames (core.sync)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.matching.sync import (
    StreamSynchronizer,
    SyncConfig,
    SyncGroup,
    observations_from_group,
)

CAMS = ('cam0', 'cam1', 'cam2')
MS = 1_000_000
PERIOD = 8_333_333  # 120 Hz


def sync(**kw: object) -> StreamSynchronizer[str]:
    return StreamSynchronizer(SyncConfig(camera_names=CAMS, **kw))  # type: ignore[arg-type]


def stamp(frame: int, cam: int = 0) -> int:
    return frame * PERIOD + cam * 300_000  # cameras a fraction of a millisecond apart


def test_complete_groups_in_order() -> None:
    s = sync()
    out: list[SyncGroup[str]] = []
    for f in range(5):
        for c in (2, 0, 1):
            out += s.push(CAMS[c], stamp(f, c), f, f'{f}/{c}', now_ns=stamp(f, c))
    assert [g.frame_index for g in out] == [0, 1, 2, 3, 4]
    assert all(g.complete and g.reason == 'complete' for g in out)
    assert out[3].messages == ('3/0', '3/1', '3/2')
    assert out[3].stamp_ns == stamp(3, 2)  # the first message's stamp
    assert s.counters.complete == 5 and s.pending == 0


def test_late_duplicate_and_out_of_order_are_counted() -> None:
    s = sync()
    for c in range(3):
        s.push(CAMS[c], stamp(0, c), 0, 'a', now_ns=0)
    assert s.push('cam1', stamp(0, 1), 0, 'late', now_ns=1) == []  # group 0 is gone
    s.push('cam0', stamp(1), 1, 'b', now_ns=2)
    s.push('cam0', stamp(1), 1, 'dup', now_ns=3)  # second cam0 message for frame 1
    s.push('cam1', stamp(2, 1), 2, 'c', now_ns=4)
    s.push('cam1', stamp(1, 1), 1, 'back', now_ns=5)  # older than cam1's last: reordered
    s.push('nope', stamp(1), 1, 'x', now_ns=6)
    out = s.push('cam2', stamp(1, 2), 1, 'd', now_ns=7)
    n = s.counters
    assert (n.late, n.duplicate, n.out_of_order, n.unknown_camera) == (1, 1, 1, 1)
    assert n.received == 10
    # The reordered message still joined its pending group, which then completed.
    assert len(out) == 1 and out[0].messages == ('b', 'back', 'd') and out[0].complete
    per = s.camera_counters()
    assert [per[c]['received'] for c in CAMS] == [3, 4, 2]  # 'nope' counts under no camera
    assert (per['cam1']['late'], per['cam0']['duplicate'], per['cam2']['late']) == (1, 1, 0)


def test_missing_cameras_are_counted_per_camera() -> None:
    s = sync()
    s.push('cam0', stamp(0), 0, 'a', now_ns=0)  # frame 0: cam1, cam2 lost
    s.push('cam0', stamp(1), 1, 'b', now_ns=1)  # frame 1: cam2 lost
    s.push('cam1', stamp(1, 1), 1, 'b', now_ns=1)
    for c in range(3):
        s.push(CAMS[c], stamp(2, c), 2, 'c', now_ns=2)
    per = s.camera_counters()
    assert [per[c]['missing'] for c in CAMS] == [0, 1, 2]
    assert [per[c]['received'] for c in CAMS] == [3, 2, 1]


def test_newer_complete_group_supersedes_older_ones() -> None:
    s = sync()
    s.push('cam0', stamp(0), 0, 'a', now_ns=0)  # frame 0: cam1, cam2 lost
    out = []
    for c in range(3):
        out += s.push(CAMS[c], stamp(1, c), 1, 'b', now_ns=1)
    assert [(g.frame_index, g.complete, g.reason) for g in out] == [
        (0, False, 'superseded'),
        (1, True, 'complete'),
    ]
    assert out[0].missing(CAMS) == ('cam1', 'cam2')
    assert s.counters.incomplete == 1


def test_timeout_and_flush() -> None:
    s = sync(timeout_ns=20 * MS)
    s.push('cam0', stamp(0), 0, 'a', now_ns=0)
    s.push('cam1', stamp(1, 1), 1, 'b', now_ns=5 * MS)
    assert s.poll(now_ns=10 * MS) == []
    out = s.poll(now_ns=20 * MS)
    assert [(g.frame_index, g.reason) for g in out] == [(0, 'timeout')]
    out = s.flush()
    assert [(g.frame_index, g.reason) for g in out] == [(1, 'flush')]
    assert s.flush() == [] and s.pending == 0


def test_queue_is_bounded() -> None:
    s = sync(max_pending=4)
    out = []
    for f in range(10):
        out += s.push('cam0', stamp(f), f, str(f), now_ns=f)
        assert s.pending <= 4
    assert [g.frame_index for g in out] == [0, 1, 2, 3, 4, 5]
    assert all(g.reason == 'overflow' for g in out)
    assert s.counters.overflow == 6


def test_stamp_tolerance() -> None:
    s = sync(tolerance_ns=1 * MS)
    s.push('cam0', 100 * MS, 0, 'a', now_ns=0)
    s.push('cam1', 101 * MS, 7, 'b', now_ns=0)  # within 1 ms: same group
    s.push('cam2', 102 * MS + 1, 3, 'c', now_ns=0)  # 2 ms after the first: a new group
    assert s.pending == 2


def test_frame_index_key() -> None:
    s = sync(key='frame_index')
    out = []
    for c in range(3):
        out += s.push(CAMS[c], 1000 + c * 5 * MS, 42, c, now_ns=0)  # type: ignore[arg-type]
    assert len(out) == 1 and out[0].frame_index == 42 and out[0].complete


def test_config() -> None:
    cfg = SyncConfig.from_mapping({'camera_names': ['a', 'b'], 'tolerance_ns': 5})
    assert cfg.camera_names == ('a', 'b')
    with pytest.raises(ConfigError, match="unknown sync parameter 'tolerance'"):
        SyncConfig.from_mapping({'camera_names': ['a'], 'tolerance': 1})
    with pytest.raises(ConfigError, match="'camera_names' is required"):
        SyncConfig.from_mapping({})
    with pytest.raises(ConfigError, match='names repeat'):
        SyncConfig(camera_names=('a', 'a'))
    with pytest.raises(ConfigError, match="'key': expected one of"):
        SyncConfig(camera_names=('a',), key='time')  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="'timeout_ns': must be >= 1"):
        SyncConfig(camera_names=('a',), timeout_ns=0)
    with pytest.raises(ConfigError, match="'max_pending': expected an integer"):
        SyncConfig(camera_names=('a',), max_pending=2.5)  # type: ignore[arg-type]


def test_observations_from_group() -> None:
    group: SyncGroup[np.ndarray] = SyncGroup(
        0, 9, (np.array([[1.0, 2.0]]), None, np.array([[3.0, 4.0], [5.0, 6.0]])), False, 'timeout'
    )
    obs = observations_from_group(group, CAMS, frame=9)
    assert obs.camera_names == CAMS
    assert obs.cam_idx.tolist() == [0, 2, 2] and obs.frame.tolist() == [9, 9, 9]
    bad: SyncGroup[np.ndarray] = SyncGroup(0, 9, (np.zeros(3), None, None), False, 'timeout')
    with pytest.raises(ObservationError, match=r"camera 'cam0': blobs must be \(n, 2\)"):
        observations_from_group(bad, CAMS, frame=9)
    nan: SyncGroup[np.ndarray] = SyncGroup(
        0, 9, (np.array([[np.nan, 0.0]]), None, None), False, 'timeout'
    )
    with pytest.raises(ObservationError, match='non-finite'):
        observations_from_group(nan, CAMS, frame=9)
