"""Where a recorded take ends, from the take records of a session (pure; for the node).

A session recording says where each take is (``/mocap/session/takes``: first frame,
frame count, first stamp, frame rate; see :class:`mocap_calib.io.bags.TakeRecord`). A
calibrator fed a replay ends the wand collection when the recording says the wand take
has ended, not only at a frame count: a frame whose stamp reaches the take's last frame
(within half a frame period) ends it, whether or not every frame before it made a valid
wand frame. Records that contradict each other (a take that claims frames past the start
of the next one) are reported, and the earlier end is used.

A replay also says when it has ended (``/mocap/replay/end``, after every node it is paced
by took all of it): frames that have not come by then never will (a recording cut short,
frames lost before the recording). :func:`recording_drained` says when the matched
frames of the whole recording are in, and :meth:`TakeEnds.recording_ended` why that ends
the collection; the calibrator then optimises what it has or fails naming what was short,
instead of waiting for frames that cannot come.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ['TakeSpan', 'TakeEnds', 'recording_drained']


@dataclass(frozen=True, slots=True)
class TakeSpan:
    """One take as its record gives it.

    Attributes:
        name: take name (``static``, ``wand``, ``val390``, ...).
        first_frame: frame index of its first frame.
        frame_count: number of frames.
        first_stamp_ns: header stamp of its first frame, ns.
        rate_hz: frame rate, Hz (> 0).
    """

    name: str
    first_frame: int
    frame_count: int
    first_stamp_ns: int
    rate_hz: float

    @property
    def period_ns(self) -> float:
        """Frame period, ns."""
        return 1e9 / self.rate_hz

    @property
    def last_stamp_ns(self) -> int:
        """Stamp of its last frame by the record, ns."""
        return self.first_stamp_ns + round((self.frame_count - 1) * self.period_ns)


class TakeEnds:
    """The take records heard so far, and whether a stamp is past a take's end.

    Args:
        take: the take to watch (``wand``).
    """

    def __init__(self, take: str = 'wand') -> None:
        self.take = take
        self._spans: dict[str, TakeSpan] = {}

    @property
    def known(self) -> bool:
        """A record of the watched take has been heard."""
        return self.take in self._spans

    def add(self, span: TakeSpan) -> str:
        """Take one record; returns a warning about inconsistent records ('' if none).

        A record with a frame count below 1 or a rate that is not positive is refused
        with a warning (it cannot place an end).
        """
        if span.frame_count < 1 or not span.rate_hz > 0:
            return (
                f'take record {span.name!r}: frame_count {span.frame_count} and rate_hz '
                f'{span.rate_hz:g} place no end; ignored'
            )
        self._spans[span.name] = span
        watched = self._spans.get(self.take)
        if watched is None:
            return ''
        nxt = self._next(watched)
        if nxt is not None and nxt.first_stamp_ns <= watched.last_stamp_ns:
            return (
                f'take record {watched.name!r} claims {watched.frame_count} frames (to stamp '
                f'{watched.last_stamp_ns}) but take {nxt.name!r} starts at stamp '
                f'{nxt.first_stamp_ns}: the {watched.name} take is taken to end there'
            )
        return ''

    def _next(self, span: TakeSpan) -> TakeSpan | None:
        later = [s for s in self._spans.values() if s.first_stamp_ns > span.first_stamp_ns]
        return min(later, key=lambda s: s.first_stamp_ns) if later else None

    def end_stamp_ns(self) -> int | None:
        """Stamp of the watched take's last frame (the earlier of its record's and the
        frame before the next take), ns; None without a record."""
        span = self._spans.get(self.take)
        if span is None:
            return None
        end = span.last_stamp_ns
        nxt = self._next(span)
        if nxt is not None and nxt.first_stamp_ns <= end:
            end = nxt.first_stamp_ns - round(span.period_ns)
        return end

    def ended(self, stamp_ns: int) -> str:
        """Why a frame stamped ``stamp_ns`` ends the watched take ('' = it does not): its
        stamp reaches the take's last frame, within half a frame period."""
        end = self.end_stamp_ns()
        if end is None:
            return ''
        span = self._spans[self.take]
        if stamp_ns < end - span.period_ns / 2:
            return ''
        return (
            f'the recorded {self.take} take ended (frames {span.first_frame}..'
            f'{span.first_frame + span.frame_count - 1}, last stamp {end})'
        )

    def recording_ended(self, last_stamp_ns: int | None) -> str:
        """Why the end of the replayed recording ends the collection (never empty).

        Args:
            last_stamp_ns: stamp of the last matched frame that came, ns (None: none).
        """
        note = self.stall_note(last_stamp_ns)
        return 'the replayed recording ended and every frame of it was matched' + (
            f' ({note})' if note else ''
        )

    def stall_note(self, last_stamp_ns: int | None) -> str:
        """What the records say about a collection that stalled ('' = nothing to add).

        Args:
            last_stamp_ns: stamp of the last frame that came, ns (None: none yet).

        Returns:
            Without a record of the watched take, that none was heard (the take then ends
            only at its frame target); with one whose end is more than half a frame
            beyond the last frame, how many frames it still claims.
        """
        span = self._spans.get(self.take)
        end = self.end_stamp_ns()
        if span is None or end is None:
            return f'no {self.take} take record heard'
        if last_stamp_ns is None or last_stamp_ns >= end - span.period_ns / 2:
            return ''
        left = round((end - last_stamp_ns) / span.period_ns)
        return (
            f'the {self.take} take record claims {left} more frames after the last that came '
            f'(stamp {last_stamp_ns}; its end {end}): a recording cut short, or a record that '
            'claims more frames than it has?'
        )


def recording_drained(
    *,
    ends_heard: int,
    matched_taken: int,
    matcher_ends_taken: int | None,
    matcher_matched_sent: int | None,
) -> bool:
    """Whether every matched frame of a replayed recording has come (pure counting).

    The replay says it ended only after the matcher took every observation of it; the
    matcher then releases the frames it still held for late cameras, and counts the end
    it took only after they went out. So once the matcher's progress counts as many ends
    as this node heard, and this node took as many matched frames as that progress says
    the matcher sent, nothing of the recording is on the way. Without a matcher that
    counts the ends (``matcher_ends_taken`` None), its sent frames alone are waited for;
    without any progress of a matcher nothing says what is on the way, and the collection
    is not ended (its frame target and ``collect_timeout_s`` still end it).

    Args:
        ends_heard: replay ends this node heard.
        matched_taken: matched frames this node took since it started.
        matcher_ends_taken: replay ends the matcher's latest progress says it took (None:
            it does not count them).
        matcher_matched_sent: matched frames that progress says it sent since it started
            (None: no progress of a matcher heard: False).

    Returns:
        True when the recording's matched frames are all in (False without an end).
    """
    if ends_heard < 1 or matcher_matched_sent is None:
        return False
    if matcher_ends_taken is not None and matcher_ends_taken < ends_heard:
        return False
    return matched_taken >= matcher_matched_sent
