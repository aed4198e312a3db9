"""Per-camera stamp offsets: cameras whose clocks disagree cannot be paired by stamp.

The synchroniser groups messages whose header stamps agree within ``tolerance_ns``. When
cameras stamp on host clocks that differ (camera computers not synchronised by PTP or
chrony), their frames of one exposure carry different stamps and never pair; by stamp
alone an offset is seen only modulo the frame period. What stays measurable is the
delay of each message on arrival, ``now - stamp`` on the matcher's clock: it is the
offset of the camera's clock plus network and processing delay. That delay only ever
adds: a message queued behind others (the matcher takes one camera's message after
another's, a loaded machine, a burst after a network outage) arrives late, never early.
So the smallest delay over a camera's recent messages is its offset plus the least time
on the way (alike for every camera), and that minimum, against the median of the other
cameras' minima, is its stamp offset: positive when its stamps run ahead. (The median
delay is not: one camera's messages taken behind the others' for a while, as after an
outage, looked 5-18 ms off on a veth link between hosts whose clocks are one.) The minima
are taken over the same span of stamps for every camera (up to the oldest of the
cameras' latest stamps): while a backlog drains (a replay catching up after an outage,
frames arriving faster than they were taken) the delays fall from frame to frame, and a
camera whose latest frame is one behind the others' would otherwise look a frame period
minus the arrival step off. Over half a frame period it pairs frames of different
exposures, or none.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Collection

import numpy as np

__all__ = ['WINDOW', 'StampOffsets']

#: Messages per camera the least delay is taken over: a minute at 120 Hz. A replay paced
#: by its subscribers' acknowledgements publishes a frame's cameras tens of milliseconds
#: apart while a node lags (each waits for an acknowledgement), for as long as it lags:
#: with 2 s of messages (240) hardware-synchronised cameras were called 7-19 ms off
#: during an optimisation; a minute holds the frames that came on time before it. A
#: clock that steps shows within a minute.
WINDOW = 7200


class StampOffsets:
    """Running per-camera stamp offsets and frame periods.

    Args:
        window: recent messages per camera the medians are taken over.
    """

    def __init__(self, window: int = WINDOW) -> None:
        if window < 3:
            raise ValueError(f'window must be >= 3, got {window}')
        self._window = window
        self._delay: dict[str, deque[int]] = {}
        self._stamps: dict[str, deque[int]] = {}

    def push(self, camera: str, stamp_ns: int, now_ns: int) -> None:
        """One message of ``camera`` stamped ``stamp_ns`` arrived at ``now_ns``."""
        self._delay.setdefault(camera, deque(maxlen=self._window)).append(now_ns - stamp_ns)
        self._stamps.setdefault(camera, deque(maxlen=self._window)).append(stamp_ns)

    def period_ns(self, camera: str) -> float | None:
        """Median interval between the camera's successive stamps, ns (None: too few)."""
        stamps = self._stamps.get(camera)
        if stamps is None or len(stamps) < 3:
            return None
        steps = np.diff(np.asarray(stamps, dtype=np.float64))
        steps = steps[steps > 0]
        return float(np.median(steps)) if steps.size else None

    def offsets_ns(self) -> dict[str, float]:
        """Camera -> its stamp offset against the others, ns (cameras with 3+ messages;
        empty with fewer than two such cameras): the median of the other cameras' least
        arrival delay minus its own (see the module doc)."""
        heard = [c for c, d in self._delay.items() if len(d) >= 3]
        if len(heard) < 2:
            return {}
        upto = min(self._stamps[c][-1] for c in heard)  # the span every camera covers
        least: dict[str, float] = {}
        for c in heard:
            delays = np.fromiter(self._delay[c], dtype=np.int64, count=len(self._delay[c]))
            stamps = np.fromiter(self._stamps[c], dtype=np.int64, count=len(self._stamps[c]))
            within = delays[stamps <= upto]
            if within.size:
                least[c] = float(within.min())
        if len(least) < 2:
            return {}
        out: dict[str, float] = {}
        for cam, delay in least.items():
            others = [v for c, v in least.items() if c != cam]
            out[cam] = float(np.median(others)) - delay
        return out

    def warnings(self, unpaired: Collection[str] | None = None) -> dict[str, str]:
        """Camera -> a warning, for the cameras offset by more than half a frame period.

        Args:
            unpaired: the cameras whose frames do miss their rig frames (None: any). An
                arrival delay is not a clock: a replay paced by a lagging detector delivers
                one camera's frames seconds after the others' for a whole take, and the
                synchroniser still pairs them all by stamp (the image demo at load 13:
                169 of 172 rig frames complete, every camera called 0.1-1.4 s off).
        """
        out = {}
        for cam, off in self.offsets_ns().items():
            if unpaired is not None and cam not in unpaired:
                continue
            period = self.period_ns(cam)
            if period is not None and abs(off) > period / 2:
                out[cam] = (
                    f'camera {cam!r}: its stamps are {off * 1e-6:+.1f} ms off the other '
                    f"cameras' (more than half its {period * 1e-6:.2f} ms frame period): its "
                    'frames cannot pair with theirs by stamp; synchronise the camera '
                    "computers' clocks (PTP, chrony)"
                )
        return out
