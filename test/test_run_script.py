"""``./run`` never deletes a venv it cannot use or did not make: it stops and says why.

The script is copied beside a fake ``.venv`` in a temporary folder, so the real one is
never at risk; ``step_venv`` stops before any installing.
"""

from __future__ import annotations

import os
import shutil
import subprocess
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
