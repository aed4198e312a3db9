"""Quality gates in the capture's unit: the ``*_mm`` limits are millimetres, converted."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.gates import LENGTH_UNITS_MM, GateConfig, GateReport, evaluate_gates
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM
from mocap_calib.lab.simulate import SimConfig, simulate_session, truth_wand_samples

WAND = PAPER_WAND_LENGTH_MM
MM_GATES = ('max_wand_sd_mm', 'max_wand_max_mm', 'max_wand_bias_mm')


@pytest.fixture(scope='module')
def take():  # type: ignore[no-untyped-def]
    """The true paper4 rig (mm) and a 300-frame wand take labelled by the truth."""
    sess = simulate_session(
        SimConfig(preset='paper4', static_frames=10, wand_frames=300, validation_frames=0),
        np.random.default_rng(5),
    )
    return sess.rig, truth_wand_samples(sess.wand)


def _scaled(rig: Rig, s: float) -> Rig:
    return Rig(tuple(c.replace(t_cw_mm=c.t_cw_mm * s) for c in rig.cameras))


def _gates(report: GateReport) -> dict[tuple[str, str], tuple[float, float, bool]]:
    return {(r.name, r.camera): (r.value, r.limit, r.passed) for r in report.results}


def _assert_same_in_cm(mm: GateReport, cm: GateReport) -> None:
    """The same verdicts; the mm gates' figures x0.1, every other figure unchanged (the
    camera-motion test's d2 to 1e-3: its pose fit is not exactly scale-free, 8e-5 here)."""
    a, b = _gates(mm), _gates(cm)
    assert a.keys() == b.keys()
    for key, (value, limit, passed) in a.items():
        s = 0.1 if key[0] in MM_GATES else 1.0
        rel = 1e-3 if key[0] == 'max_camera_motion_d2' else 1e-6
        assert b[key][2] == passed, key
        assert b[key][0] == pytest.approx(value * s, rel=rel, abs=1e-9), key
        assert b[key][1] == pytest.approx(limit * s, rel=1e-12), key


def test_the_same_capture_in_cm_gets_the_same_verdicts_and_figures(take) -> None:  # type: ignore[no-untyped-def]
    rig, wand = take
    mm = evaluate_gates(rig, wand, WAND, GateConfig())
    assert all(r.passed for r in mm.results if r.name in MM_GATES)
    cm = evaluate_gates(_scaled(rig, 0.1), wand, WAND * 0.1, GateConfig(unit='cm'))
    _assert_same_in_cm(mm, cm)
    assert _gates(cm)[('max_wand_sd_mm', '')][1] == pytest.approx(0.5)  # 5 mm = 0.5 cm


def test_a_millimetre_gate_failing_in_mm_fails_in_cm(take) -> None:  # type: ignore[no-untyped-def]
    rig, wand = take
    # a wand length 0.4 % off leaves a ~1 mm bias: over max_wand_bias_mm 0.5
    wrong = WAND * 1.004
    mm = evaluate_gates(rig, wand, wrong, GateConfig())
    assert not _gates(mm)[('max_wand_bias_mm', '')][2]
    cm = evaluate_gates(_scaled(rig, 0.1), wand, wrong * 0.1, GateConfig(unit='cm'))
    assert not _gates(cm)[('max_wand_bias_mm', '')][2]
    _assert_same_in_cm(mm, cm)
    # negative control: the millimetre limits read as centimetres (the former behaviour)
    # are 10x too loose and pass the same capture
    loose = evaluate_gates(_scaled(rig, 0.1), wand, wrong * 0.1, GateConfig())
    assert _gates(loose)[('max_wand_bias_mm', '')][2]


@pytest.mark.parametrize('unit', ['m', 'in'])
def test_other_units_scale_the_limits(take, unit: str) -> None:  # type: ignore[no-untyped-def]
    rig, wand = take
    s = 1.0 / LENGTH_UNITS_MM[unit]
    mm = _gates(evaluate_gates(rig, wand, WAND, GateConfig()))
    other = _gates(evaluate_gates(_scaled(rig, s), wand, WAND * s, GateConfig(unit=unit)))
    for name in MM_GATES:
        value, limit, passed = mm[(name, '')]
        assert other[(name, '')][2] == passed
        assert other[(name, '')][1] == pytest.approx(limit * s, rel=1e-12)
        assert other[(name, '')][0] == pytest.approx(value * s, rel=1e-6)


def test_an_unknown_unit_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"gates.unit must be one of .*'furlong'"):
        GateConfig(unit='furlong')
    assert GateConfig.from_mapping({'unit': 'cm'}).unit_mm == 10.0


def test_the_frame_scale_error_is_a_ratio_in_no_unit() -> None:
    """``max_frame_scale_error`` is |s - 1|, the frame's reconstructed size over its
    definition: the same figure and limit (1e-4) in mm, cm and m (README, Quality gates
    in the capture's unit)."""
    from dataclasses import replace

    from mocap_calib.core.metrics import static_frame_scale
    from mocap_calib.lab.simulate import truth_static_samples

    sess = simulate_session(
        SimConfig(preset='paper4', static_frames=10, wand_frames=60, validation_frames=0),
        np.random.default_rng(5),
    )
    static = truth_static_samples(sess)
    obj = sess.config.static_object
    # a rig 0.1 % too large: its frame is about 1e-3 over, refused in every unit
    rig = _scaled(sess.rig, 1.001)
    wand = truth_wand_samples(sess.wand)
    figures = []
    for unit, unit_mm in LENGTH_UNITS_MM.items():
        s = 1.0 / unit_mm
        obj_u = replace(obj, markers_w_mm=np.asarray(obj.markers_w_mm) * s)
        assert static_frame_scale(_scaled(rig, s), static, obj_u) == pytest.approx(
            static_frame_scale(rig, static, obj), rel=1e-9
        )
        cfg = GateConfig(unit=unit)
        report = evaluate_gates(_scaled(rig, s), wand, WAND * s, cfg, static=static, obj=obj_u)
        (gate,) = (r for r in report.results if r.name == 'max_frame_scale_error')
        figures.append((round(gate.value, 8), gate.limit, gate.passed))
    assert len(set(figures)) == 1
    value, limit, passed = figures[0]
    expected = abs(static_frame_scale(rig, static, obj) - 1.0)
    assert limit == 1e-4 and value == pytest.approx(expected, abs=1e-8) and not passed
    assert 5e-4 < value < 2e-3
