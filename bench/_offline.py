"""Shared by the benchmarks that time the offline calibration of a simulated session.

``offline_args`` builds what :func:`mocap_calib.core.pipeline.calibrate_offline` takes for
the session ``bench/profile_calibrate.py`` simulates (0.15 px noise, 3 % dropout, 1 %
ghosts, distortion; room16 at 2048x1536); ``run_json_child`` runs a benchmark's
``--child`` mode with another source tree first on ``sys.path`` (an A/B baseline) and
returns the JSON line it printed last. mocap_calib is imported inside the functions, so
the tree the child chose is the one used.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any


def offline_args(preset: str, frames: int, seed: int) -> tuple[Any, ...]:
    """``(static_obs, wand_obs, THREE_AXIS_FRAME, sizes, PipelineConfig('airls'))`` of the
    seeded simulated session of ``preset`` with ``frames`` wand frames."""
    import numpy as np

    from mocap_calib.core.pipeline import PipelineConfig
    from mocap_calib.core.static_object import THREE_AXIS_FRAME
    from mocap_calib.lab.simulate import SimConfig, simulate_session

    cfg = SimConfig(preset=preset, wand_frames=frames, validation_frames=0)
    session = simulate_session(cfg, np.random.default_rng(seed))
    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
    return (
        session.static.observations,
        session.wand.observations,
        THREE_AXIS_FRAME,
        sizes,
        PipelineConfig(method='airls'),
    )


def run_json_child(script: str, src: Path, args: list[str]) -> dict[str, Any]:
    """Run ``python script --child ARGS`` in ``src`` with ``src`` first on ``sys.path``;
    the last line it printed, parsed as JSON."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(src), *filter(None, [env.get('PYTHONPATH')])])
    cmd = [sys.executable, str(Path(script).resolve()), '--child', *args]
    out = subprocess.run(cmd, env=env, cwd=src, check=True, capture_output=True, text=True)
    data: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return data
