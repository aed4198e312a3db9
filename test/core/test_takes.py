"""Where a recorded take ends, from its take records (core.takes)."""

from __future__ import annotations

from mocap_calib.core.takes import TakeEnds, TakeSpan

T0 = 1_720_000_000_000_000_000
PERIOD = 1e9 / 120


def span(name: str, first: int, count: int) -> TakeSpan:
    return TakeSpan(name, first, count, T0 + round(first * PERIOD), 120.0)


def stamp(frame: int) -> int:
    return T0 + round(frame * PERIOD)


def test_the_wand_take_ends_at_its_last_frame() -> None:
    ends = TakeEnds('wand')
    assert not ends.known and ends.ended(stamp(10_000)) == ''  # no record: no end
    assert ends.add(span('static', 0, 30)) == ''
    assert ends.add(span('wand', 30, 1000)) == ''
    assert ends.known and ends.end_stamp_ns() == stamp(1029)
    assert ends.ended(stamp(1028)) == ''
    assert 'wand take ended (frames 30..1029' in ends.ended(stamp(1029))
    assert ends.ended(stamp(1500)) != ''  # past it (the last frames lost)
    assert ends.ended(stamp(1029) - round(PERIOD / 2) - 1) == ''  # jitter below half a period


def test_a_record_claiming_frames_of_the_next_take_is_reported() -> None:
    ends = TakeEnds('wand')
    ends.add(span('wand', 30, 5000))  # lies: the next take starts at frame 1030
    warning = ends.add(span('val390', 1030, 1000))
    assert "'wand' claims 5000 frames" in warning and "'val390' starts" in warning
    assert ends.end_stamp_ns() == stamp(1029)
    assert ends.ended(stamp(1030)) != ''


def test_a_record_that_places_no_end_is_refused() -> None:
    ends = TakeEnds('wand')
    assert 'place no end' in ends.add(TakeSpan('wand', 0, 0, T0, 120.0))
    assert 'place no end' in ends.add(TakeSpan('wand', 0, 10, T0, 0.0))
    assert not ends.known


def test_what_the_records_say_about_a_stalled_collection() -> None:
    """A replay whose take record is missing, or claims frames the recording does not
    have: a stall says so (the collection would otherwise only wait)."""
    ends = TakeEnds('wand')
    assert ends.stall_note(stamp(500)) == 'no wand take record heard'
    ends.add(span('wand', 30, 1000))
    assert ends.stall_note(stamp(1029)) == ''  # at its end: nothing to add
    assert ends.stall_note(stamp(829)) == (
        f'the wand take record claims 200 more frames after the last that came (stamp '
        f'{stamp(829)}; its end {stamp(1029)}): a recording cut short, or a record that claims '
        'more frames than it has?'
    )


def test_the_end_of_a_recording_counts_what_the_matcher_sent() -> None:
    from mocap_calib.core.takes import recording_drained

    def drained(ends: int, taken: int, m_ends: int | None, m_sent: int | None) -> bool:
        return recording_drained(
            ends_heard=ends, matched_taken=taken, matcher_ends_taken=m_ends,
            matcher_matched_sent=m_sent,
        )  # fmt: skip

    assert not drained(0, 10, 1, 10)  # no end heard
    assert not drained(1, 10, 1, None)  # no matcher progress: nothing says what is on the way
    assert not drained(1, 10, 0, 10)  # the matcher has not taken the end: it may hold frames
    assert not drained(1, 10, 1, 11)  # it flushed one more than came so far
    assert drained(1, 11, 1, 11)
    assert drained(2, 30, 2, 30) and not drained(2, 30, 1, 30)  # a second replay's end
    assert drained(1, 11, None, 11)  # a matcher that does not count ends: its frames alone
