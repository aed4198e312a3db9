"""Session file events: a stall and an early end of the take, in words, read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.errors import InputError
from mocap_calib.io.session_log import SessionLog, read_session_log


def test_events_are_kept_in_order_with_their_time(tmp_path: Path) -> None:
    path = tmp_path / 'session.log'
    log = SessionLog(path, {'mode': 'full'})
    log.wand(3, np.full((2, 2, 2), 5.0), np.ones((2, 2), dtype=bool), 250.0)
    log.event("stall: no matched wand frame for 5 s: camera 'cam1' silent\nsince 12:00",
              wall_s=1_720_000_000.25)  # fmt: skip
    log.wand(4, np.full((2, 2, 2), 6.0), np.ones((2, 2), dtype=bool), None)
    log.event('wand collection ended early: collect_timeout_s (60 s) passed: 4 of 9')
    log.close()
    records = read_session_log(path, 2)
    assert [w[0] for w in records.wand] == [3, 4]
    assert records.events[0] == (
        '2024-07-03T09:46:40.250Z',
        "stall: no matched wand frame for 5 s: camera 'cam1' silent since 12:00",
    )
    assert records.events[1][1].startswith('wand collection ended early: collect_timeout_s')
    assert records.events[1][0].endswith('Z')


def test_an_event_without_text_is_refused_naming_the_line(tmp_path: Path) -> None:
    path = tmp_path / 'session.log'
    path.write_text('# mocap_calib/session/1 {}\nE 2024-07-03T09:46:40.250Z\nS 0 0\n')
    with pytest.raises(InputError, match=r'session.log:2: corrupt session record: event'):
        read_session_log(path, 2)


def test_wand_stamps_round_trip_and_files_without_them_still_read(tmp_path: Path) -> None:
    """The stamp identifies a wand frame on resume (a restarted replay numbers frames
    again); a file written before stamps were recorded reads with None."""
    path = tmp_path / 'session.log'
    log = SessionLog(path, {'mode': 'full'})
    log.wand(3, np.full((2, 2, 2), 5.0), np.ones((2, 2), dtype=bool), 250.0, 100_008_333_333)
    log.wand(4, np.full((2, 2, 2), 6.0), np.ones((2, 2), dtype=bool), None)
    log.close()
    assert path.read_text().splitlines()[1].startswith('W 3:100008333333 250.0 1111 ')
    records = read_session_log(path, 2)
    assert [(w[0], w[4]) for w in records.wand] == [(3, 100_008_333_333), (4, None)]


def test_a_bad_wand_stamp_is_refused_naming_the_line(tmp_path: Path) -> None:
    path = tmp_path / 'session.log'
    path.write_text('# mocap_calib/session/1 {}\nW 3:x nan 1111 1 2 3 4 5 6 7 8\nS 0 0\n')
    with pytest.raises(InputError, match=r'session.log:2: corrupt session record'):
        read_session_log(path, 2)
