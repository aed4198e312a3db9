"""lab.scripts.load_script: a repository script as a module."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.lab.scripts import load_script


def test_a_script_with_a_dataclass_loads(tmp_path: Path) -> None:
    path = tmp_path / 'a_bench_script.py'
    path.write_text(
        'import dataclasses\n\n@dataclasses.dataclass(frozen=True)\nclass Row:\n    x: int\n'
    )
    module = load_script(path)
    assert module.Row(3).x == 3
    assert sys.modules['a_bench_script'] is module


def test_a_missing_script_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='nope.py: no such script'):
        load_script(tmp_path / 'nope.py')
