"""kill -9 of the calibrator at seeded random points of one session (issue 16).

One kill in the static capture and two in the wand collection (a few, to keep the suite
short: ``bench/bench_kill_resume.py`` runs 20 sessions with one kill each); after each
kill the node is started again with ``resume:=true`` and the stream is played again from
its start (a restarted replay). The calibration it ends with equals an uninterrupted
run's to the last digit. Every wait is on a status, progress or discovery condition.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('mocap_calib_msgs.msg')

from rclpy.context import Context  # noqa: E402

from mocap_calib.lab.scripts import load_script  # noqa: E402

# test/ros/resume_harness.py, shared with the bench (importlib mode puts no test folder
# on sys.path)
h = load_script(Path(__file__).with_name('resume_harness.py'))


@pytest.mark.timeout(1200)
def test_kills_then_resume_give_the_uninterrupted_calibration(
    ros_context: Any, tmp_path: Path, spin_until: Callable[..., bool]
) -> None:
    if shutil.which('calibrator_node') is None:
        pytest.skip('calibrator_node is not installed')
    items = h.stream(h.simulated_session())
    reference = h.uninterrupted(ros_context, items, tmp_path / 'reference')
    kills = h.kill_points(np.random.default_rng(16), items, 3, n_static_kills=1)
    assert sum(k < h.n_static(items) for k in kills) == 1
    ctx = Context()
    rclpy.init(context=ctx, domain_id=h.domain())
    try:
        logs = tmp_path / 'logs'
        logs.mkdir()
        outcome = h.run_session(ctx, spin_until, items, tmp_path / 'killed', kills, logs)
    finally:
        ctx.try_shutdown()
    assert not outcome.error, outcome.error
    assert [k for k, _ in outcome.kills] == kills and outcome.lives == len(kills) + 1
    assert outcome.cameras == reference  # to the last digit
    assert (tmp_path / 'killed' / 'session.done').exists()
    # the restarted replay's wand frames were dropped as taken already, said once a life
    said = [(logs / f'life{n}.log').read_text() for n in range(1, outcome.lives)]
    assert any('was taken already' in text for text in said)
