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
