"""``./run`` never deletes what it did not make without saying so: a venv it cannot use or
did not make is kept (it stops and says why), and of /dev/shm only the Fast DDS files of
participants that are gone are removed.

The script is copied beside a fake ``.venv`` in a temporary folder, so the real one is
never at risk; ``step_venv`` stops before any installing.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tree(tmp_path: Path, python: str) -> Path:
    shutil.copy2(ROOT / 'run', tmp_path / 'run')
    bin_dir = tmp_path / '.venv' / 'bin'
    bin_dir.mkdir(parents=True)
    (bin_dir / 'python').write_text(python)
    (bin_dir / 'python').chmod(0o755)
    (tmp_path / '.venv' / 'keep.txt').write_text('mine')
    return tmp_path


def _setup(tree: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith('MOCAP_CALIB')}
    return subprocess.run(
        ['bash', str(tree / 'run'), 'setup'],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tree,
    )


def test_a_venv_not_made_by_run_is_kept_and_named(tmp_path: Path) -> None:
    tree = _tree(tmp_path, '#!/bin/sh\nexit 1\n')  # a python that does not run
    done = _setup(tree)
    assert done.returncode == 1
    assert 'was not made by ./run' in done.stderr and 'nothing was changed' in done.stderr
    assert (tree / '.venv' / 'keep.txt').read_text() == 'mine'


def test_a_venv_whose_python_is_not_executable_is_kept(tmp_path: Path) -> None:
    tree = _tree(tmp_path, '#!/bin/sh\nexit 0\n')
    (tree / '.venv' / 'bin' / 'python').chmod(0o644)
    if os.geteuid() == 0:
        os.chown(tree / '.venv', 65534, -1)  # nobody's, as for another user's clone
    done = _setup(tree)
    assert done.returncode == 1
    assert 'not usable by' in done.stderr or 'was not made by ./run' in done.stderr
    assert (tree / '.venv' / 'keep.txt').read_text() == 'mine'
    if os.geteuid() == 0:
        assert 'belongs to nobody' in done.stderr


def _stamped(tree: Path, stamp: str) -> None:
    state = tree / '.venv' / '.mocap_calib'
    state.mkdir()
    (state / 'venv.stamp').write_text(stamp + '\n')


def test_a_venv_made_by_run_for_another_python_is_kept_and_the_fix_named(tmp_path: Path) -> None:
    tree = _tree(tmp_path, '#!/bin/sh\necho 3.9\n')  # runs, but is a Python 3.9
    _stamped(tree, f'python 3.9 at {tree}')
    done = _setup(tree)
    assert done.returncode == 1, done.stderr
    assert 'cannot be used with Python' in done.stderr and 'its python: Python 3.9' in done.stderr
    assert f'rm -rf {tree / ".venv"}' in done.stderr and 'nothing was changed' in done.stderr
    assert 'Traceback' not in done.stderr and 'recreating' not in done.stderr
    assert (tree / '.venv' / 'keep.txt').read_text() == 'mine'
    assert (tree / '.venv' / 'bin' / 'python').exists()


def test_a_venv_whose_python_is_a_broken_link_is_kept_and_named(tmp_path: Path) -> None:
    tree = _tree(tmp_path, '')
    py = tree / '.venv' / 'bin' / 'python'
    py.unlink()
    py.symlink_to('/nonexistent/python3.11')  # its Python was uninstalled
    _stamped(tree, f'python 3.11 at {tree}')
    done = _setup(tree)
    assert done.returncode == 1, done.stderr
    assert 'a broken link to /nonexistent/python3.11' in done.stderr
    assert 'rm -rf' in done.stderr and 'nothing was changed' in done.stderr
    assert (tree / '.venv' / 'keep.txt').read_text() == 'mine'
    assert py.is_symlink()


def _shm(tmp_path: Path) -> Path:
    """A /dev/shm of Fast DDS files: a dead participant's segment and port, a live one's
    (its lock held below), a new one's (just made), a file without a lock, and others."""
    shm = tmp_path / 'shm'
    shm.mkdir()
    names = [
        'fastrtps_dead0000000000aa', 'fastrtps_dead0000000000aa_el',
        'fastrtps_port7411', 'fastrtps_port7411_el', 'sem.fastrtps_port7411_mutex',
        'fastdds_dead0000000000bb', 'fastdds_dead0000000000bb_el',
        'fastrtps_live0000000000cc', 'fastrtps_live0000000000cc_el',
        'fastrtps_new00000000000dd', 'fastrtps_new00000000000dd_el',
        'fastrtps_port7413', 'sem.fastrtps_port7415_mutex', 'lttng-ust-wait-6',
    ]  # fmt: skip
    old = 1_000_000_000.0  # 2001: long before any participant now running
    for name in names:
        (shm / name).write_bytes(b'')
        if 'new' not in name:
            os.utime(shm / name, (old, old))
    return shm


def test_shm_files_are_removed_only_when_no_process_holds_their_lock(tmp_path: Path) -> None:
    import fcntl

    shm = _shm(tmp_path)
    with open(shm / 'fastrtps_live0000000000cc_el', 'rb') as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as its live participant does
        done = subprocess.run(
            [sys.executable, str(ROOT / 'run_clean_shm.py'), '--dir', str(shm)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert done.returncode == 0, done.stderr
    left = sorted(p.name for p in shm.iterdir())
    assert left == [
        'fastrtps_live0000000000cc', 'fastrtps_live0000000000cc_el',  # its lock is held
        'fastrtps_new00000000000dd', 'fastrtps_new00000000000dd_el',  # younger than a minute
        'fastrtps_port7413',  # no lock file: cannot be judged
        'lttng-ust-wait-6',  # not Fast DDS's
        'sem.fastrtps_port7415_mutex',  # no lock file of its port
    ]  # fmt: skip
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith('run: removed 7 Fast DDS file(s) ')
    for name in ('fastrtps_dead0000000000aa', 'sem.fastrtps_port7411_mutex', 'fastdds_dead'):
        assert name in lines[0]


def test_shm_cleaning_says_nothing_when_nothing_is_stale(tmp_path: Path) -> None:
    shm = tmp_path / 'shm'
    shm.mkdir()
    done = subprocess.run(
        [sys.executable, str(ROOT / 'run_clean_shm.py'), '--dir', str(shm)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0 and done.stderr == ''


def test_run_cleans_shm_only_with_the_lock_test() -> None:
    run = (ROOT / 'run').read_text()
    body = run[run.index('clean_stale_shm() {') :]
    body = body[: body.index('\n}\n')]
    assert 'run_clean_shm.py' in body and 'rm ' not in body and 'unlink' not in body
