"""The two-segment pose test (core/stability.py) names a camera bumped mid-take."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.stability import camera_motion
from mocap_calib.lab.scenarios import Scenario, simulate_scenario
from mocap_calib.lab.simulate import SimConfig, truth_wand_samples

SIM = SimConfig(
    preset='ring8',
    noise_px=0.15,
    dropout=0.0,
    ghost_rate=0.0,
    wand_frames=300,
    wand_stride=4,
    validation_frames=0,
    validation_lengths_mm=(),
)


@pytest.mark.parametrize(('fault', 'amount'), [('bump_deg', 0.1), ('bump_mm', 2.0)])
def test_a_camera_bumped_mid_take_stands_out(fault: str, amount: float) -> None:
    sc = Scenario(sim=SIM, fault=fault, amount=amount, camera=3, frame_in_wand_take=False)
    s = simulate_scenario(sc, np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    motion = camera_motion(s.rig, w.take(w.valid))
    d2 = np.array([m.d2 for m in motion])
    assert int(np.argmax(d2)) == 3
    assert d2[3] > 100.0
    assert motion[3].frame > 0


def test_without_a_bump_no_camera_stands_out() -> None:
    s = simulate_scenario(Scenario(sim=SIM, frame_in_wand_take=False), np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    motion = camera_motion(s.rig, w.take(w.valid))
    assert max(m.d2 for m in motion) < 40.0
    assert all(m.rotation_deg < 0.05 for m in motion)


@pytest.mark.parametrize(('fault', 'amount'), [('bump_deg', 0.1), ('bump_mm', 2.0)])
def test_only_the_bumped_camera_is_named(fault: str, amount: float) -> None:
    """The others are tested again with the moved camera held out of their points'
    triangulation: its error no longer spreads to them (#15)."""
    sc = Scenario(sim=SIM, fault=fault, amount=amount, camera=3, frame_in_wand_take=False)
    s = simulate_scenario(sc, np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    once = camera_motion(s.rig, w)
    held = camera_motion(s.rig, w, limit=100.0)
    assert held[3].d2 == once[3].d2 > 100.0
    assert held[3].held == ()
    innocent = [m for c, m in enumerate(held) if c != 3]
    assert all(m.held == ('cam3',) for m in innocent)
    # one pass: 54-755 (0.1 degree), 21-119 (2 mm); held out: 3-8
    assert max(m.d2 for m in innocent) < 40.0


def test_without_a_bump_the_limit_changes_nothing() -> None:
    s = simulate_scenario(Scenario(sim=SIM, frame_in_wand_take=False), np.random.default_rng(44))
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    assert camera_motion(s.rig, w, limit=100.0) == camera_motion(s.rig, w)
