"""The garbage collector paused for the command's start-up (``mocap_calib.cli.startup``).

Each case in a fresh interpreter (a freeze would stay in pytest's): the collector is
paused by :func:`~mocap_calib.cli.startup.pause` as the entry point does, a command runs
through :func:`~mocap_calib.cli.app.main`, and the driver prints whether the collector
runs again and how many objects were frozen. No timing here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from mocap_calib.cli import main

_DRIVER = r"""
import gc, json, sys
from mocap_calib.cli import startup
from mocap_calib.cli.app import main
seen = []
if sys.argv[1] == 'watch':  # the collector's state at each of the pipeline's stages
    from mocap_calib.cli import progress
    step = progress.Progress.step
    def watched(self, text, *a, **k):
        seen.append(gc.isenabled())
        return step(self, text, *a, **k)
    progress.Progress.step = watched
startup.pause()
assert not gc.isenabled()
status = main(sys.argv[2:])
print(json.dumps({'status': status, 'enabled': gc.isenabled(), 'frozen': gc.get_freeze_count(),
                  'stages': seen}))
"""


def _drive(*args: str) -> dict[str, object]:
    proc = subprocess.run(
        [sys.executable, '-c', _DRIVER, *args], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def test_start_up_done_without_pause_does_nothing() -> None:
    proc = subprocess.run(
        [sys.executable, '-c', 'import gc; from mocap_calib.cli import startup; '
         'startup.start_up_done(); print(gc.isenabled(), gc.get_freeze_count())'],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    assert proc.stdout.split() == ['True', '0']


def test_calibrate_resumes_the_collector_after_the_static_stage(tmp_path: Path) -> None:
    sim = tmp_path / 'sim'
    assert main(['simulate', '--out', str(sim), '--seed', '2', '--wand-frames', '60',
                 '--validation-frames', '0']) == 0  # fmt: skip
    got = _drive('watch', 'calibrate', '--static', str(sim / 'static.csv'), '--wand',
                 str(sim / 'wand.csv'), '--image-size', '1280x1024', '--report', 'none',
                 '--out', str(tmp_path / 'out'))  # fmt: skip
    assert got['status'] in (0, 3)
    assert got['enabled'] is True
    stages = got['stages']
    assert isinstance(stages, list) and len(stages) >= 2
    # paused through the static frame's stage, running from the next one on
    assert stages[0] is False and all(stages[1:]), stages
    assert isinstance(got['frozen'], int) and got['frozen'] > 10_000


def test_other_commands_resume_it_after_parsing(tmp_path: Path) -> None:
    got = _drive('plain', 'simulate', '--out', str(tmp_path / 'sim'), '--seed', '2',
                 '--wand-frames', '20', '--validation-frames', '0')  # fmt: skip
    assert got['status'] == 0
    assert got['enabled'] is True
    assert isinstance(got['frozen'], int) and got['frozen'] > 1_000


def test_a_failed_calibrate_resumes_it(tmp_path: Path) -> None:
    """A missing input ends the command before its pipeline: the collector runs again."""
    got = _drive('plain', 'calibrate', '--static', str(tmp_path / 'none.csv'), '--out',
                 str(tmp_path / 'out'))  # fmt: skip
    assert got['status'] == 1
    assert got['enabled'] is True
