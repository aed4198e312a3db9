"""Simulated sessions of other kinds (core/scenarios.py): trajectories and faults."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.lab.scenarios import TRAJECTORIES, Scenario, simulate_scenario, trajectory
from mocap_calib.lab.simulate import SimConfig, capture_volume

SIM = SimConfig(
    preset='paper4',
    noise_px=0.1,
    dropout=0.0,
    ghost_rate=0.0,
    wand_frames=200,
    validation_frames=50,
)


@pytest.mark.parametrize('kind', TRAJECTORIES)
def test_every_trajectory_keeps_the_wand_length_inside_the_box(kind: str) -> None:
    c, h = capture_volume('paper4')
    pts = trajectory(kind, 500, 250.0, c, h, np.random.default_rng(1))
    assert pts.shape == (500, 2, 3)
    assert np.allclose(np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1), 250.0)
    centre = pts.mean(axis=1)
    assert np.all(np.abs(centre - c) <= h + 1e-9)


def test_trajectories_cover_the_volume_differently() -> None:
    c, h = capture_volume('paper4')
    spread = {
        k: float(np.std(trajectory(k, 2000, 250.0, c, h, np.random.default_rng(2)).mean(axis=1)))
        for k in TRAJECTORIES
    }
    assert spread['center'] < 0.8 * spread['tumble']
    assert spread['slab'] < spread['sweep']


def test_faults_do_what_they_say() -> None:
    good = simulate_scenario(Scenario(sim=SIM, frame_in_wand_take=False), np.random.default_rng(3))
    starve = simulate_scenario(
        Scenario(sim=SIM, fault='starve', amount=20, camera=1, frame_in_wand_take=False),
        np.random.default_rng(3),
    )
    wand_rows = (starve.wand.truth_marker >= 0) & (starve.wand.observations.cam_idx == 1)
    assert 0 < np.count_nonzero(wand_rows) <= 20
    longer = simulate_scenario(
        Scenario(sim=SIM, fault='wand_error', amount=0.01, frame_in_wand_take=False),
        np.random.default_rng(3),
    )
    p = longer.wand.points_w_mm
    assert np.allclose(np.linalg.norm(p[:, 1] - p[:, 0], axis=1), 250.03 * 1.01)
    assert longer.wand.wand_length_mm == good.wand.wand_length_mm == 250.03
    rest = simulate_scenario(Scenario(sim=SIM), np.random.default_rng(3))
    assert rest.wand.points_w_mm.shape[1] == 2 + 5  # the frame's X and Y axes stay in view
    swap = simulate_scenario(
        Scenario(sim=SIM, fault='swap_share', amount=0.05, camera=0, frame_in_wand_take=False),
        np.random.default_rng(3),
    )
    o, g = swap.wand.observations, good.wand.observations
    assert len(o) == len(g)
    changed = np.unique(o.frame[o.cam_idx != g.cam_idx])
    assert changed.size == pytest.approx(0.05 * 200, abs=1)


def test_unknown_kinds_are_refused() -> None:
    with pytest.raises(ConfigError, match='trajectory: unknown'):
        Scenario(sim=SIM, trajectory='zigzag')
    with pytest.raises(ConfigError, match='fault: unknown'):
        Scenario(sim=SIM, fault='earthquake')
    with pytest.raises(ConfigError, match='trajectory: unknown'):
        trajectory('zigzag', 10, 250.0, np.zeros(3), np.ones(3), np.random.default_rng(0))
