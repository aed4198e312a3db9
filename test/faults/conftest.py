"""Shared fixtures of the fault-injection suite (simulated sessions as tables and CSV).

Every fault is simulated from :mod:`mocap_calib.lab.simulate`; the session is made once
per test session so that the cases stay cheap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.io.csvfiles import write_observations
from mocap_calib.lab.simulate import SimConfig, SimSession, simulate_session


@pytest.fixture(scope='session')
def sim() -> SimSession:
    """paper4, seed 3: 30 static frames, 800 wand frames, no validation takes."""
    return simulate_session(
        SimConfig(wand_frames=800, validation_frames=0, validation_lengths_mm=()),
        np.random.default_rng(3),
    )


@pytest.fixture(scope='session')
def sim_csv(sim: SimSession, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session as ``static.csv`` and ``wand.csv`` (its first 60 wand frames)."""
    out = tmp_path_factory.mktemp('sim_csv')
    write_observations(out / 'static.csv', sim.static.observations)
    wand = sim.wand.observations
    write_observations(out / 'wand.csv', wand.take(wand.frame < 60))
    return out
