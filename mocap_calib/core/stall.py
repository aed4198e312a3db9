"""A stalled wand collection, in words (pure; the calibrator's status shows it).

While the wand is collected, the operator must see why nothing comes in rather than a
progress bar that stops: the calibrator knows when it last took a wand frame, and the
matcher's progress (``/mocap/progress``) says, per camera, how long ago that camera's
last frame arrived (measured on the matcher's own clock, so hosts whose clocks differ
do not matter) and how many frames it has dropped or delivered late.
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = [
    'STALL_S',
    'MATCHER_SILENT_S',
    'TOGETHER_S',
    'CameraHealth',
    'stall_message',
    'stall_cause',
]

#: Seconds without a wand frame before the status calls the collection stalled.
STALL_S = 5.0
#: Cameras that went silent within this many seconds of each other went silent together
#: (one host, one link, one replay): named as one cause.
TOGETHER_S = 1.0
#: Seconds without the matcher's progress before it counts as silent: three of the once
#: a second it publishes when nothing changes (its cameras silent, say).
MATCHER_SILENT_S = 3.0


@dataclass(frozen=True, slots=True)
class CameraHealth:
    """One camera as the matcher last reported it.

    Attributes:
        silent_s: seconds since the camera's last frame reached the matcher (matcher
            clock) when the matcher sent the report, or None when none ever did;
            :func:`stall_message` adds the report's age.
        dropped: frames refused so far.
        late: frames that came after their rig frame had gone out.
    """

    silent_s: float | None
    dropped: int = 0
    late: int = 0


def _clock(wall_s: float) -> str:
    return time.strftime('%H:%M:%S', time.gmtime(wall_s)) + ' UTC'


def stall_message(
    *,
    waited_s: float,
    cameras: Mapping[str, CameraHealth],
    matcher_age_s: float | None,
    now_wall_s: float,
    stall_s: float = STALL_S,
) -> str:
    """Why no wand frame has come for ``waited_s`` ('' while that is under ``stall_s``).

    Args:
        waited_s: seconds since the last wand frame was taken (or the collection began).
        cameras: per camera, from the matcher's latest progress (empty: none heard).
        matcher_age_s: seconds since the matcher's latest progress arrived (calibrator
            clock), None when it never did.
        now_wall_s: the current wall-clock time, s since the epoch (for ``since ...``).
        stall_s: the silence that counts as a stall, s.

    Returns:
        e.g. ``no matched wand frame for 7 s: camera 'cam2' silent since 12:01:03 UTC
        (7 s)``; every camera silent since about the same time (within
        :data:`TOGETHER_S`) as one cause: ``cameras 'cam0', 'cam1' silent since ... (7 s),
        all at once: their host, its link or its publisher down?``; '' when not stalled.
    """
    if waited_s < stall_s:
        return ''
    head = f'no matched wand frame for {waited_s:.0f} s: '
    if matcher_age_s is None:
        return (
            head
            + 'nothing from the matcher on /mocap/progress (is it running, on this ROS_DOMAIN_ID?)'
        )
    if matcher_age_s >= max(stall_s, MATCHER_SILENT_S):
        return head + (
            f'the matcher silent since {_clock(now_wall_s - matcher_age_s)} '
            f'({matcher_age_s:.0f} s; host or link down?)'
        )
    # silent now = silent when the matcher reported + the report's age: a report up to a
    # heartbeat old must not call a camera that went quiet with the wand delivering
    quiet = {n: c.silent_s + matcher_age_s for n, c in cameras.items() if c.silent_s is not None}
    if len(cameras) > 1 and len(quiet) == len(cameras) and min(quiet.values()) >= stall_s:
        if max(quiet.values()) - min(quiet.values()) <= TOGETHER_S:  # one cause, all at once
            waited = min(quiet.values())
            since = _clock(now_wall_s - waited)
            names = ', '.join(repr(n) for n in cameras)
            return head + (
                f'cameras {names} silent since {since} ({waited:.0f} s), all at once: their '
                'host, its link or its publisher down?'
            )
    silent = []
    for name, cam in cameras.items():
        if cam.silent_s is None:
            silent.append(f'camera {name!r} never heard from')
        elif quiet[name] >= stall_s:
            since = _clock(now_wall_s - quiet[name])
            silent.append(f'camera {name!r} silent since {since} ({quiet[name]:.0f} s)')
    if silent:
        return head + '; '.join(silent)
    return head + (
        'every camera delivers frames; is the wand in view of two cameras or more, and '
        'does the rig on /mocap/rig fit them?'
    )


def stall_cause(text: str) -> str:
    """The cause a :func:`stall_message` names, without its figures (seconds, clock
    times, frame counts): two messages of one stall with the same cause give the same
    string, so a stall is recorded again only when what it names changes (e.g. from
    ``every camera delivers frames`` to ``camera 'cam2' silent since ...`` once the
    camera's silence outlasts the stall threshold). A number that is part of a name
    (``'cam2'``, ``'ring_3'``, ``'2'``) stays: a stall that moves from one camera to
    another is a change of cause. '' for ''."""
    return _FIGURE.sub('#', text)


#: a figure of a stall message: seconds, clock fields, counts; not a digit of a name
_FIGURE = re.compile(r"(?<![\w.'])\d+(?:\.\d+)?(?![\w'])")
