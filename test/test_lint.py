"""Lint as tests: ruff check and ruff format over the repository, ``mypy --strict`` over core.

Configuration lives in ruff.toml and mypy.ini at the repository root. A tool that is not
installed is skipped (as on a colcon build without them), never silently passed.
"""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool(name: str) -> list[str]:
    """Command prefix that runs ``name`` with this interpreter, or skip the test."""
    if importlib.util.find_spec(name) is not None:
        return [sys.executable, '-m', name]
    exe = shutil.which(name)
    if exe is None:
        pytest.skip(f'{name} is not installed (./run test installs it)')
    return [exe]


def _run(cmd: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=280)


def test_ruff_check() -> None:
    result = _run([*_tool('ruff'), 'check', '--no-fix', '--output-format=concise', '.'])
    assert result.returncode == 0, f'ruff check found problems:\n{result.stdout}{result.stderr}'


def test_ruff_format() -> None:
    """Every file is as ``ruff format`` writes it (ruff.toml: single quotes, line 99)."""
    result = _run([*_tool('ruff'), 'format', '--check', '.'])
    assert result.returncode == 0, (
        'ruff format would reformat these files (run ./run ruff format):\n'
        f'{result.stdout}{result.stderr}'
    )


@pytest.mark.skipif(
    not (ROOT / 'mocap_calib' / 'core').is_dir(), reason='mocap_calib/core does not exist yet'
)
def test_mypy_strict_core() -> None:
    result = _run([*_tool('mypy'), '--config-file', 'mypy.ini', '--strict', 'mocap_calib/core'])
    assert result.returncode == 0, (
        f'mypy --strict mocap_calib/core found problems:\n{result.stdout}{result.stderr}'
    )
