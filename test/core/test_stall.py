"""A stalled wand collection, in words (core.stall)."""

from __future__ import annotations

import calendar

from mocap_calib.core.stall import CameraHealth, stall_cause, stall_message

NOW = calendar.timegm((2026, 12, 21, 12, 1, 10, 0, 0, 0))  # 12:01:10 UTC


def test_no_stall_under_five_seconds() -> None:
    assert stall_message(waited_s=4.9, cameras={}, matcher_age_s=None, now_wall_s=NOW) == ''


def test_a_silent_camera_is_named_with_the_time_of_its_last_frame() -> None:
    cams = {'cam0': CameraHealth(0.01), 'cam2': CameraHealth(7.0), 'cam3': CameraHealth(None)}
    text = stall_message(waited_s=7.2, cameras=cams, matcher_age_s=0.0, now_wall_s=NOW)
    assert text == (
        "no matched wand frame for 7 s: camera 'cam2' silent since 12:01:03 UTC (7 s); "
        "camera 'cam3' never heard from"
    )


def test_a_silent_matcher_and_a_wand_out_of_view() -> None:
    gone = stall_message(waited_s=9, cameras={}, matcher_age_s=8.0, now_wall_s=NOW)
    assert gone == (
        'no matched wand frame for 9 s: the matcher silent since 12:01:02 UTC (8 s; host '
        'or link down?)'
    )
    never = stall_message(waited_s=9, cameras={}, matcher_age_s=None, now_wall_s=NOW)
    assert 'nothing from the matcher on /mocap/progress' in never
    cams = {'cam0': CameraHealth(0.01), 'cam1': CameraHealth(0.02)}
    busy = stall_message(waited_s=6, cameras=cams, matcher_age_s=0.1, now_wall_s=NOW)
    assert busy.startswith('no matched wand frame for 6 s: every camera delivers frames; is the')


def test_a_camera_silent_is_judged_now_not_when_the_matcher_reported() -> None:
    """The matcher reports once a second when nothing changes: a report 0.8 s old saying a
    camera was quiet for 0.4 s means 1.2 s of silence now, over a 1 s stall threshold
    (a camera host's link cut: it was called 'every camera delivers frames')."""
    cams = {'cam0': CameraHealth(0.4), 'cam1': CameraHealth(0.45)}
    text = stall_message(waited_s=1.1, cameras=cams, matcher_age_s=0.8, now_wall_s=NOW, stall_s=1)
    assert text == (
        "no matched wand frame for 1 s: cameras 'cam0', 'cam1' silent since 12:01:08 UTC "
        '(1 s), all at once: their host, its link or its publisher down?'
    )
    fresh = {'cam0': CameraHealth(0.01), 'cam1': CameraHealth(0.02)}
    busy = stall_message(waited_s=1.1, cameras=fresh, matcher_age_s=0.8, now_wall_s=NOW, stall_s=1)
    assert 'every camera delivers frames' in busy


def test_the_matcher_counts_as_silent_only_after_three_of_its_heartbeats() -> None:
    """With its cameras silent the matcher publishes once a second: a stall threshold of
    1 s must still name the cameras, not the matcher."""
    cams = {'cam0': CameraHealth(1.5)}
    text = stall_message(waited_s=2, cameras=cams, matcher_age_s=0.9, now_wall_s=NOW, stall_s=1)
    assert "camera 'cam0' silent since" in text
    late = stall_message(waited_s=4, cameras=cams, matcher_age_s=3.2, now_wall_s=NOW, stall_s=1)
    assert 'the matcher silent since' in late


def test_cameras_silent_together_are_one_cause_their_host() -> None:
    """A camera host (or its link) gone: every camera silent since about the same time is
    said once, as a host or link problem; cameras silent at different times are not."""
    cams = {'cam0': CameraHealth(4.2), 'cam1': CameraHealth(4.0), 'cam2': CameraHealth(4.6)}
    text = stall_message(waited_s=4, cameras=cams, matcher_age_s=0.5, now_wall_s=NOW, stall_s=1)
    assert text == (
        "no matched wand frame for 4 s: cameras 'cam0', 'cam1', 'cam2' silent since "
        '12:01:05 UTC (4 s), all at once: their host, its link or its publisher down?'
    )
    apart = {'cam0': CameraHealth(4.2), 'cam1': CameraHealth(9.0)}
    text = stall_message(waited_s=4, cameras=apart, matcher_age_s=0.5, now_wall_s=NOW, stall_s=1)
    assert "camera 'cam0' silent since" in text and "camera 'cam1' silent since" in text


def test_a_stall_s_cause_changes_when_what_it_names_does_not_as_its_seconds_tick() -> None:
    """The calibrator records a stall when it begins and again when its cause changes
    (stall_cause): the seconds ticking must not count as a change, a camera found silent
    must."""
    busy = {'cam0': CameraHealth(0.01), 'cam1': CameraHealth(0.02)}
    quiet = {'cam0': CameraHealth(0.01), 'cam1': CameraHealth(6.5)}
    at = [
        stall_message(waited_s=w, cameras=c, matcher_age_s=0.1, now_wall_s=NOW + w)
        for w, c in ((6, busy), (7, busy), (7, quiet), (8, quiet))
    ]
    assert at[0] != at[1] and stall_cause(at[0]) == stall_cause(at[1])
    assert stall_cause(at[1]) != stall_cause(at[2])  # cam1 now named
    assert "camera 'cam1' silent" in at[2] and stall_cause(at[2]) == stall_cause(at[3])
    assert stall_cause('') == ''
    other = {'cam0': CameraHealth(6.5), 'cam1': CameraHealth(0.02)}
    moved = stall_message(waited_s=8, cameras=other, matcher_age_s=0.1, now_wall_s=NOW + 8)
    assert stall_cause(moved) != stall_cause(at[3])  # cam0 silent now, not cam1
