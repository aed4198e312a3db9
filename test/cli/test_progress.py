"""The progress helper on a real pseudo-terminal and on a real pipe."""

from __future__ import annotations

import os
import pty

import pytest

from mocap_calib.cli.progress import Progress, format_duration


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _run(progress: Progress, clock: _Clock) -> None:
    progress.stage('matching wand frames')
    for done in range(0, 101, 10):
        clock.t += 0.5
        progress.update(done, 100, detail='cam0 ok')
    progress.end('1000 frames')
    report = progress.callback()  # as the core calls it
    for k in range(4):
        clock.t += 2.0
        report(f'trial {k + 1}/4: airls', k, 4)
    clock.t += 2.0
    progress.finish(f'done in {progress.elapsed():.1f} s')


def _read_all(fd: int) -> str:
    chunks = []
    while True:
        try:
            data = os.read(fd, 65536)
        except OSError:  # a pty's master reads EIO once the slave is closed
            break
        if not data:
            break
        chunks.append(data)
    return b''.join(chunks).decode()


def test_progress_on_a_terminal_draws_a_bar_with_elapsed_and_remaining_time(monkeypatch):
    monkeypatch.delenv('MOCAP_CALIB_PROGRESS', raising=False)
    master, slave = pty.openpty()
    stream = os.fdopen(slave, 'w')
    clock = _Clock()
    progress = Progress(stream, clock=clock)
    assert progress.tty  # found out from the stream itself
    _run(progress, clock)
    stream.close()
    out = _read_all(master).replace('\r\n', '\n')
    os.close(master)
    # 30 of 100 after 2.0 s: 4.7 s left (linear estimate)
    assert '[#######.................] 30/100  2.0 s, 4.7 s left  cam0 ok' in out
    assert '[########################] 100/100  5.5 s, 0.0 s left' in out
    assert 'matching wand frames done in 5.5 s; 1000 frames\n' in out
    # steps replace each other on one line: the run's bar, time since the first, time left
    assert '\r[######..................] 1/4, 2.0 s, 6.0 s left  trial 2/4: airls' in out
    assert '\r[############............] 2/4, 4.0 s, 4.0 s left  trial 3/4: airls' in out
    assert out.endswith('\rdone in 8.0 s\n')
    assert out.startswith('matching wand frames ...\n')


def test_progress_in_a_pipe_writes_only_stage_lines(monkeypatch):
    monkeypatch.delenv('MOCAP_CALIB_PROGRESS', raising=False)
    r, w = os.pipe()
    stream = os.fdopen(w, 'w')
    clock = _Clock()
    progress = Progress(stream, clock=clock, prefix='calibrate: ')
    assert not progress.tty
    _run(progress, clock)
    stream.close()
    out = _read_all(r)
    os.close(r)
    assert '\r' not in out and '#' not in out  # never a redrawn line, never a bar
    assert out.splitlines() == [
        'calibrate: matching wand frames ...',
        'calibrate: matching wand frames done in 5.5 s; 1000 frames',
        'calibrate: trial 1/4: airls  [0/4, 0.0 s, ? left]',
        'calibrate: trial 2/4: airls  [1/4, 2.0 s, 6.0 s left]',
        'calibrate: trial 3/4: airls  [2/4, 4.0 s, 4.0 s left]',
        'calibrate: trial 4/4: airls  [3/4, 6.0 s, 2.0 s left]',
        'calibrate: done in 8.0 s',
    ]


def test_progress_environment_overrides_the_terminal_check(monkeypatch):
    r, w = os.pipe()
    with os.fdopen(w, 'w') as stream:
        monkeypatch.setenv('MOCAP_CALIB_PROGRESS', 'tty')
        assert Progress(stream).tty
        monkeypatch.setenv('MOCAP_CALIB_PROGRESS', 'lines')
        assert not Progress(stream).tty
    os.close(r)


@pytest.mark.parametrize(
    ('seconds', 'text'),
    [(4.24, '4.2 s'), (65.0, '1 min 05 s'), (3725.0, '1 h 02 min'), (float('nan'), '?')],
)
def test_format_duration(seconds, text):
    assert format_duration(seconds) == text


def test_the_live_demo_says_a_state_once_in_its_stage_line():
    """The image demo printed 'live: published: published: all 27 quality gates passed':
    the session's message of the published state begins with the state's name."""
    import io
    from types import SimpleNamespace

    from mocap_calib.cli.calibrate import _LiveProgress

    live = _LiveProgress()
    out = io.StringIO()
    live.progress = Progress(out, tty=False, prefix='live: ')
    for state, message in [('validated', 'all 27 quality gates passed'),
                           ('published', 'published: all 27 quality gates passed')]:  # fmt: skip
        live.status(SimpleNamespace(state_name=state, message=message, wand_frames_target=0))
    lines = out.getvalue().splitlines()
    assert lines[-1] == 'live: published: all 27 quality gates passed ...', lines
