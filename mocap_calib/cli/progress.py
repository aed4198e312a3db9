"""Progress of long command-line work: stage lines, and a bar on a terminal.

The core reports progress through a callback (``progress(text, done, total)``, the counts
when known); the command shows it with a :class:`Progress`, as stages (:meth:`stage`,
:meth:`update`, :meth:`end`) or as a run of steps (:meth:`step`):

- on a terminal, the current stage or step redrawn in place on one line: a bar when the
  total is known, the count, the elapsed time and an estimate of the time left (linear in
  the work done), and a final line per stage with its duration;
- in a pipe or a CI log, only stage lines: one when a stage starts, one when it ends
  (with its duration), one per step (with the counts and the time left in brackets),
  never a redrawn line, so a log stays readable.

Whether the stream is a terminal is asked once (``isatty``); ``MOCAP_CALIB_PROGRESS``
set to ``tty`` or ``lines`` overrides it. The clock is an argument, so the output is
testable without waiting.
"""

from __future__ import annotations

import os
import sys
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

__all__ = [
    'FileProgress',
    'Progress',
    'SolverProgress',
    'ProgressCallback',
    'clear_lines',
    'format_duration',
]

ProgressCallback = Callable[..., None]
"""``progress(text, done=None, total=None)``: a step of the work, ``done`` of ``total``
steps when known (as the core reports it)."""

_REDRAW_S = 0.1
_BAR = 24
#: Every Progress that may have a redrawn line on screen (cleared before an error).
_LIVE: weakref.WeakSet[Progress] = weakref.WeakSet()


def clear_lines() -> None:
    """Clear any bar left on a terminal (a read or a solve stopped by an error), so that
    the error message starts a line of its own."""
    for p in list(_LIVE):
        p._clear()


def format_duration(seconds: float) -> str:
    """``4.2 s``, ``1 min 05 s``, ``1 h 02 min``."""
    if seconds != seconds or seconds < 0:  # NaN
        return '?'
    if seconds < 60:
        return f'{seconds:.1f} s'
    m, s = divmod(int(round(seconds)), 60)
    if m < 60:
        return f'{m} min {s:02d} s'
    h, m = divmod(m, 60)
    return f'{h} h {m:02d} min'


class Progress:
    """Stage lines and, on a terminal, a bar with elapsed and remaining time.

    Args:
        stream: where to write (default stderr, so that stdout stays the result).
        tty: draw the bar; default: whether ``stream`` is a terminal
            (``MOCAP_CALIB_PROGRESS=tty|lines`` overrides).
        prefix: put before every line (e.g. the command's name).
        clock: seconds, monotonic.
    """

    def __init__(
        self,
        stream: TextIO | None = None,
        *,
        tty: bool | None = None,
        prefix: str = '',
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        if tty is None:
            env = os.environ.get('MOCAP_CALIB_PROGRESS', '')
            if env in ('tty', 'lines'):
                tty = env == 'tty'
            else:
                isatty = getattr(self.stream, 'isatty', None)
                tty = bool(isatty()) if callable(isatty) else False
        self.tty = tty
        self.prefix = prefix
        self.clock = clock
        self._stage: str | None = None
        self._t0 = 0.0
        self._drawn = 0.0
        self._width = 0
        self._run_t0: float | None = None
        _LIVE.add(self)

    # -- stages ------------------------------------------------------------------------

    def stage(self, name: str, detail: str = '') -> None:
        """Start a stage (ending the current one): one line in either mode."""
        self.end()
        self._stage = name
        self._t0 = self.clock()
        self._drawn = -1e9
        self._line(f'{name}{": " + detail if detail else ""} ...')

    def update(self, done: float, total: float | None = None, detail: str = '') -> None:
        """Progress within the stage: redraws the bar on a terminal (at most 10 times a
        second), nothing in a pipe."""
        if self._stage is None or not self.tty:
            return
        now = self.clock()
        if now - self._drawn < _REDRAW_S and not (total and done >= total):
            return
        self._drawn = now
        elapsed = now - self._t0
        parts = [self._stage]
        if total:
            frac = min(max(done / total, 0.0), 1.0)
            fill = int(round(frac * _BAR))
            parts.append(f'[{"#" * fill}{"." * (_BAR - fill)}] {_count(done)}/{_count(total)}')
            left = elapsed * (1.0 - frac) / frac if frac > 0 else float('nan')
            parts.append(f'{format_duration(elapsed)}, {format_duration(left)} left')
        else:
            parts.append(f'{_count(done)}')
            parts.append(format_duration(elapsed))
        if detail:
            parts.append(detail)
        self._redraw('  '.join(parts))

    def end(self, detail: str = '') -> None:
        """End the current stage (if any) with a line giving its duration."""
        if self._stage is None:
            return
        took = format_duration(self.clock() - self._t0)
        name, self._stage = self._stage, None
        self._clear()
        self._line(f'{name} done in {took}{"; " + detail if detail else ""}')

    def message(self, text: str) -> None:
        """A line of its own (the bar, if drawn, is redrawn on the next update)."""
        self._clear()
        self._line(text)
        self._drawn = -1e9

    def step(
        self,
        text: str,
        done: float | None = None,
        total: float | None = None,
        *,
        t0: float | None = None,
    ) -> None:
        """One step of a run of steps, ``done`` of ``total`` (overall counts, if known).

        On a terminal the step replaces the previous one on the same line, after a bar of
        the run with the time since the first step and the time left; in a pipe each step
        is a line of its own, the counts and times in brackets after it. ``t0`` (a time of
        ``clock``): where the counts started, if not at the first step.
        """
        now = self.clock()
        if self._run_t0 is None:
            self._run_t0 = now
        elapsed = now - (self._run_t0 if t0 is None else t0)
        times = format_duration(elapsed)
        if done is not None and total:
            frac = min(max(done / total, 0.0), 1.0)
            left = elapsed * (1.0 - frac) / frac if frac > 0 else float('nan')
            times = f'{_count(done)}/{_count(total)}, {times}, {format_duration(left)} left'
        if not self.tty:
            self._line(f'{text}  [{times}]')
            return
        bar = ''
        if done is not None and total:
            fill = int(round(min(max(done / total, 0.0), 1.0) * _BAR))
            bar = f'[{"#" * fill}{"." * (_BAR - fill)}] '
        self._redraw(f'{bar}{times}  {text}')

    def finish(self, text: str = '') -> None:
        """End a run of steps: on a terminal the last step's line is cleared, and ``text``
        (e.g. ``done in 52.1 s``), if any, printed as a line."""
        self._clear()
        if text:
            self._line(text)
        self._run_t0 = None

    def elapsed(self) -> float:
        """Seconds since the first step (0 before it)."""
        return 0.0 if self._run_t0 is None else self.clock() - self._run_t0

    def callback(self) -> ProgressCallback:
        """``progress(text, done, total)`` for the core: each call is a :meth:`step`."""

        def progress(text: str, done: float | None = None, total: float | None = None) -> None:
            self.step(text, done, total)

        return progress

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.end()
        else:
            self._clear()
            self._stage = None

    # -- output ------------------------------------------------------------------------

    def _line(self, text: str) -> None:
        self.stream.write(f'{self.prefix}{text}\n')
        self.stream.flush()

    def _redraw(self, text: str) -> None:
        text = self.prefix + text
        pad = max(0, self._width - len(text))
        self.stream.write('\r' + text + ' ' * pad)
        self.stream.flush()
        self._width = len(text)

    def _clear(self) -> None:
        if self.tty and self._width:
            self.stream.write('\r' + ' ' * self._width + '\r')
            self.stream.flush()
        self._width = 0


def _count(x: float) -> str:
    return f'{x:.0f}' if float(x).is_integer() else f'{x:.1f}'


#: Files smaller than this are read without a word (a second or less).
FILE_PROGRESS_MIN_BYTES = 8 << 20


class FileProgress:
    """``progress(text, done_bytes, total_bytes)`` of a file reader (e.g.
    :func:`mocap_calib.io.csvfiles.read_observations`) shown by a :class:`Progress`: a
    stage per file (``reading <file> (<MB>) ...`` and ``... done in <s>; <n> blobs
    read``), and on a terminal a bar of the bytes read with the elapsed and remaining
    time. Files under ``min_bytes`` are read quietly.
    """

    def __init__(self, progress: Progress, *, min_bytes: int = FILE_PROGRESS_MIN_BYTES) -> None:
        self.progress = progress
        self.min_bytes = min_bytes
        self._open = False

    def __call__(self, text: str, done: int, total: int) -> None:
        if total < self.min_bytes:
            return
        name, _, detail = text.rpartition(': ')
        if done == 0 or not self._open:
            self.progress.stage(f'reading {Path(name).name} ({total / 2**20:.0f} MB)')
            self._open = True
            if done == 0:
                return
        if done >= total:
            self.progress.end(detail)
            self._open = False
            return
        self.progress.update(done / 2**20, total / 2**20, detail)


class SolverProgress:
    """``progress(text, done, total)`` of the refinement's solver (a pass ``done`` of at
    most ``total``, 0 at its start, ``done == total`` at its end) shown as steps of a
    :class:`Progress`: on a terminal each AIRLS reweighting iteration redraws the line
    (the pass's bar, its elapsed time and the time left at most); in a pipe only the end
    of each pass is a line, so a log gets a few lines per refinement, not one per
    iteration.
    """

    def __init__(self, progress: Progress) -> None:
        self.progress = progress
        self._t0: float | None = None

    def __call__(self, text: str, done: int, total: int) -> None:
        if done == 0 or self._t0 is None:
            self._t0 = self.progress.clock()
        if self.progress.tty or done >= total:
            self.progress.step(text, done, total, t0=self._t0)
