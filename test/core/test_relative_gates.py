"""Unit-free matching: gates relative to the wand length and the frame rate."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.matching import MatcherConfig, MatchResult, match_take
from mocap_calib.core.matching.relative import (
    RelativeGates,
    matcher_for_wand,
    rig_reference_length,
)
from mocap_calib.core.static.calibrate import calibrate_static
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM, THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, simulate_session

WAND = PAPER_WAND_LENGTH_MM


@pytest.fixture(scope='module')
def take():  # type: ignore[no-untyped-def]
    """The paper4 DLT rig (as the matcher meets it) and a 300-frame wand take."""
    sess = simulate_session(
        SimConfig(preset='paper4', static_frames=10, wand_frames=300, validation_frames=0),
        np.random.default_rng(5),
    )
    sizes = [(c.width_px, c.height_px) for c in sess.rig.cameras]
    rig = calibrate_static(sess.static.observations, THREE_AXIS_FRAME, sizes).rig
    return rig, sess.wand.observations


def _scaled(rig: Rig, s: float) -> Rig:
    return Rig(tuple(c.replace(t_cw_mm=c.t_cw_mm * s) for c in rig.cameras))


def _matches(r: MatchResult) -> tuple[object, ...]:
    return (
        r.row_reason.tolist(),
        r.row_slot.tolist(),
        r.track_id.tolist(),
        r.measured.tolist(),
        r.stats.wand_valid.tolist(),
    )


def test_the_same_capture_in_any_unit_gives_identical_matches(take) -> None:  # type: ignore[no-untyped-def]
    rig, obs = take
    base = MatcherConfig(wand_length_mm=WAND)
    ref = _matches(match_take(rig, obs, matcher_for_wand(WAND, base=base)))
    assert sum(ref[4]) > 250  # the take matches well at all
    for s in (0.01, 100.0):
        cfg = matcher_for_wand(WAND * s, base=base)
        assert _matches(match_take(_scaled(rig, s), obs, cfg)) == ref
    # negative control: the fixed millimetre gates read as centimetres lose the take
    cm = match_take(_scaled(rig, 0.1), obs, MatcherConfig(wand_length_mm=WAND * 0.1))
    assert _matches(cm) != ref


def test_defaults_reproduce_the_millimetre_gates_of_the_paper_wand() -> None:
    cfg = matcher_for_wand(WAND, base=MatcherConfig(wand_length_mm=WAND))
    mm = MatcherConfig()
    for name in (
        'wand_length_tol_mm',
        'duplicate_radius_mm',
        'min_depth_mm',
        'track_gate_mm',
        'track_gate_growth_mm',
    ):
        assert getattr(cfg, name) == pytest.approx(getattr(mm, name), rel=1e-12)
    assert cfg.wand_length_mm == WAND
    assert matcher_for_wand(WAND).wand_length_mm is None  # no length gate unless asked
    assert matcher_for_wand(WAND, length_gate=True).wand_length_mm == WAND
    # a gate the user set stays as given (in the capture's unit); the others scale
    own = matcher_for_wand(10 * WAND, base=MatcherConfig(wand_length_tol_mm=20.0))
    assert own.wand_length_tol_mm == 20.0 and own.duplicate_radius_mm == pytest.approx(300.0)


def test_the_motion_gates_follow_the_frame_rate() -> None:
    at120 = matcher_for_wand(500.0)
    at240 = matcher_for_wand(500.0, rate_hz=240.0)
    assert at240.track_gate_mm == pytest.approx(at120.track_gate_mm / 2)
    assert at240.track_gate_growth_mm == pytest.approx(at120.track_gate_growth_mm / 2)
    assert (
        at240.duplicate_radius_mm
        == at120.duplicate_radius_mm
        == pytest.approx(30.0 * 500.0 / WAND)
    )


def test_rig_reference_length_scales_with_the_rig(take) -> None:  # type: ignore[no-untyped-def]
    rig, _ = take
    L = rig_reference_length(rig)
    assert 0.5 * WAND < L < 2 * WAND  # a tenth of the cameras' distance to the volume
    assert rig_reference_length(_scaled(rig, 0.01)) == pytest.approx(0.01 * L)


def test_gates_from_a_mapping_and_bad_values() -> None:
    g = RelativeGates.from_mapping({'length_tol': '0.1', 'track_speed': 30})
    assert g.length_tol == 0.1 and g.track_speed == 30.0
    with pytest.raises(ConfigError, match=r"--gates: unknown gates \['track'\]; known: "):
        RelativeGates.from_mapping({'track': 1}, source='--gates')
    with pytest.raises(ConfigError, match="gate 'min_depth' must be a number, got 'x'"):
        RelativeGates.from_mapping({'min_depth': 'x'})
    with pytest.raises(ConfigError, match="matcher gate 'duplicate_radius': must be a number > 0"):
        RelativeGates(duplicate_radius=0.0)
    with pytest.raises(ConfigError, match='wand length must be > 0, got -1'):
        matcher_for_wand(-1.0)
    with pytest.raises(ConfigError, match='frame rate must be > 0 Hz, got 0'):
        matcher_for_wand(1.0, rate_hz=0.0)
