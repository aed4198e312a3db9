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


def _csv_progress(tmp_path, monkeypatch, tty: bool) -> str:
    import io

    from mocap_calib.cli.progress import FileProgress
    from mocap_calib.io import csvfiles

    path = tmp_path / 'wand.csv'
    path.write_text(
        'frame,camera,u,v\n'
        + ''.join(
            f'{f},cam{c},{f % 90 + 1.5},{c + 2.5}\n' for f in range(400) for c in range(2)
        )  # fmt: skip
    )
    # a large file in small: a report every 100 rows, and too large for the column reader
    # (which takes a small plain file in one pass, with nothing to report between)
    monkeypatch.setattr(csvfiles, '_PROGRESS_ROWS', 100)
    monkeypatch.setattr(csvfiles, '_PLAIN_MAX_BYTES', 0)
    stream = io.StringIO()
    clock = _Clock()

    def tick() -> float:  # every reading of the clock is 1 s later: no real time involved
        clock.t += 1.0
        return clock.t

    shown = FileProgress(Progress(stream, tty=tty, prefix='calibrate: ', clock=tick), min_bytes=0)
    obs = csvfiles.read_observations(path, progress=shown)
    assert len(obs.frame) == 800
    return stream.getvalue()


def test_reading_a_csv_on_a_terminal_shows_the_bytes_read_and_the_time_left(tmp_path, monkeypatch):
    out = _csv_progress(tmp_path, monkeypatch, tty=True)
    lines = out.split('\n')
    assert lines[0] == 'calibrate: reading wand.csv (0 MB) ...'
    bars = [
        seg for seg in out.split('\r') if seg.startswith('calibrate: reading wand.csv (0 MB)  [')
    ]
    assert len(bars) >= 1 and all(' left  ' in b and 'blobs read (line ' in b for b in bars)
    assert 'calibrate: reading wand.csv (0 MB) done in ' in out and out.endswith(
        '; 800 blobs read\n'
    )


def test_reading_a_csv_in_a_pipe_writes_two_stage_lines_only(tmp_path, monkeypatch):
    out = _csv_progress(tmp_path, monkeypatch, tty=False)
    assert '\r' not in out
    lines = out.splitlines()
    assert len(lines) == 2
    assert lines[0] == 'calibrate: reading wand.csv (0 MB) ...'
    assert lines[1].startswith('calibrate: reading wand.csv (0 MB) done in ')
    assert lines[1].endswith('; 800 blobs read')


def test_a_small_file_is_read_quietly():
    import io

    from mocap_calib.cli.progress import FileProgress

    stream = io.StringIO()
    shown = FileProgress(Progress(stream, tty=True), min_bytes=1000)
    for done in (0, 500, 999):
        shown('x.csv: 3 blobs read', done, 999)
    assert stream.getvalue() == ''


def _solver_run(tty: bool) -> str:
    import io

    from mocap_calib.cli.progress import SolverProgress

    stream = io.StringIO()
    clock = _Clock()
    shown = SolverProgress(Progress(stream, tty=tty, prefix='calibrate: ', clock=clock))
    for n in (1, 2):  # two refinements (re-matched), as the core reports them
        shown(f'refinement {n}: AIRLS: total error 9 before reweighting', 0, 30)
        for k in range(1, 4):
            clock.t += 1.0
            shown(f'refinement {n}: AIRLS {k}/30: total error {9 - k}', k, 30)
        shown(f'refinement {n}: AIRLS converged after 3 iterations', 3, 3)
        clock.t += 0.5
        shown(f'refinement {n}: maximum-likelihood LM pass: ftol after 4 iterations', 3, 3)
    return stream.getvalue()


def test_solver_passes_on_a_terminal_redraw_one_line_with_the_time_left():
    out = _solver_run(tty=True)
    assert '\n' not in out  # all redrawn in place
    # 2 of 30 iterations after 2 s: at most 28 s left; the time counts from the pass's start
    assert (
        '\rcalibrate: [##......................] 2/30, 2.0 s, 28.0 s left  refinement 2: ' in out
    )
    assert out.count('\r') == 2 * 6


def test_solver_passes_in_a_pipe_write_a_line_per_pass_end():
    out = _solver_run(tty=False)
    assert '\r' not in out
    assert out.splitlines() == [
        'calibrate: refinement 1: AIRLS converged after 3 iterations  [3/3, 3.0 s, 0.0 s left]',
        'calibrate: refinement 1: maximum-likelihood LM pass: ftol after 4 iterations  '
        '[3/3, 3.5 s, 0.0 s left]',
        'calibrate: refinement 2: AIRLS converged after 3 iterations  [3/3, 3.0 s, 0.0 s left]',
        'calibrate: refinement 2: maximum-likelihood LM pass: ftol after 4 iterations  '
        '[3/3, 3.5 s, 0.0 s left]',
    ]
