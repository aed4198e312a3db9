"""Per-camera stamp offsets from arrival delays (core.matching.clock)."""

from __future__ import annotations

import pytest

from mocap_calib.core.matching.clock import StampOffsets

PERIOD = 8_333_333  # 120 Hz
DELAY = 3_000_000  # 3 ms on the way


def _feed(offsets_ms: dict[str, float], frames: int = 50) -> StampOffsets:
    """Frames stamped on each camera's clock (its offset added), arriving DELAY later
    (+- 0.5 ms of jitter) on the matcher's clock."""
    s = StampOffsets()
    for f in range(frames):
        for i, (cam, off) in enumerate(offsets_ms.items()):
            true_ns = f * PERIOD
            jitter = ((f * 7 + i * 3) % 11 - 5) * 100_000
            s.push(cam, true_ns + round(off * 1e6), true_ns + DELAY + jitter)
    return s


def test_an_offset_camera_is_found_and_named() -> None:
    s = _feed({'cam0': 0.0, 'cam1': 0.2, 'cam2': 6.0, 'cam3': -0.1})
    off = s.offsets_ns()
    assert off['cam2'] == pytest.approx(6.0e6, abs=0.6e6)
    assert abs(off['cam0']) < 0.6e6 and abs(off['cam3']) < 0.6e6
    assert s.period_ns('cam2') == pytest.approx(PERIOD, abs=1)
    warn = s.warnings()
    assert list(warn) == ['cam2']
    assert "camera 'cam2': its stamps are +6.0 ms off" in warn['cam2']
    assert 'half its 8.33 ms frame period' in warn['cam2']


def test_an_offset_of_a_whole_frame_is_seen_too() -> None:
    """By stamp alone a full period looks like no offset; the arrival delays show it."""
    s = _feed({'cam0': 0.0, 'cam1': 0.0, 'cam2': -8.333333})
    assert s.offsets_ns()['cam2'] == pytest.approx(-PERIOD, abs=0.6e6)
    assert list(s.warnings()) == ['cam2']


def test_synchronised_cameras_raise_nothing() -> None:
    assert _feed({'cam0': 0.0, 'cam1': 1.0, 'cam2': -1.0}).warnings() == {}
    lone = StampOffsets()
    lone.push('cam0', 0, 5)
    assert lone.offsets_ns() == {} and lone.period_ns('cam0') is None
    with pytest.raises(ValueError, match='window must be >= 3'):
        StampOffsets(window=2)


def test_messages_queued_behind_others_are_no_offset() -> None:
    """Synchronised cameras whose messages are taken one after another, the later ones
    queued up to 18 ms (a burst after an outage, a loaded matcher): the delays only grow,
    so no camera is called off (the median delay called them 5-18 ms off)."""
    s = StampOffsets()
    for f in range(240):
        for i, cam in enumerate(('cam0', 'cam1', 'cam2', 'cam3')):
            queued = i * 6_000_000 if 60 <= f < 200 else 0
            s.push(cam, f * PERIOD, f * PERIOD + DELAY + i * 10_000 + queued)
    assert max(abs(o) for o in s.offsets_ns().values()) < 0.1e6
    assert s.warnings() == {}
    # ... while a camera really 6 ms ahead among them is still found
    for f in range(240):
        s.push('cam4', f * PERIOD + 6_000_000, f * PERIOD + DELAY + 2_000_000 * (f % 3))
    assert list(s.warnings()) == ['cam4']


def test_a_draining_backlog_is_no_offset() -> None:
    """A replay catching up after an outage: frames arrive 1 ms apart instead of 8.3, the
    delay falling from frame to frame, and cam3's latest frame is not in yet. Compared
    over the stamps every camera covers, nobody is off (the latest frames alone made
    cam3 7 ms off)."""
    s = StampOffsets()
    for f in range(240):
        for i, cam in enumerate(('cam0', 'cam1', 'cam2', 'cam3')):
            if f == 239 and cam == 'cam3':
                continue
            s.push(cam, f * PERIOD, 3_000_000_000 + f * 1_000_000 + i * 100_000)
    assert max(abs(o) for o in s.offsets_ns().values()) < 0.5e6
    assert s.warnings() == {}


def test_a_paced_replay_lagging_for_a_while_is_no_offset() -> None:
    """10 s on time, then 30 s in which a paced replay publishes each frame's cameras
    15-20 ms apart (it waits for an acknowledgement before each): the frames that came
    on time still say the clocks agree."""
    s = StampOffsets()
    for f in range(40 * 120):
        lag = f >= 10 * 120
        for i, cam in enumerate(('cam0', 'cam1', 'cam2', 'cam3')):
            wait = (i * 19_000_000 + (f % 7) * 300_000) if lag else i * 10_000
            s.push(cam, f * PERIOD, f * PERIOD + DELAY + 200_000_000 * lag + wait)
    assert s.warnings() == {}


def test_a_camera_that_arrives_late_but_pairs_is_no_clock() -> None:
    """A replay paced by a lagging detector: cam2's frames, stamped on the same clock,
    reach the matcher 400 ms after the others' for the whole take. By the arrival delays
    it looks 400 ms off; its frames still pair by stamp (the synchroniser misses none),
    so it is not named. A camera that does miss its rig frames still is."""
    s = StampOffsets()
    for f in range(50):
        for cam, late in (('cam0', 0), ('cam1', 0), ('cam2', 400_000_000), ('cam3', 0)):
            s.push(cam, f * PERIOD, f * PERIOD + DELAY + late)
    assert list(s.warnings()) == ['cam2']  # the arrival delays alone
    assert s.warnings(unpaired=set()) == {}
    assert list(s.warnings(unpaired={'cam2'})) == ['cam2']
