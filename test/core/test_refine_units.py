"""A calibration does not depend on the capture's unit (issue 15): the same pixels with
lengths in mm and in m give the same rig up to the unit and the same verdicts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.gates import GateConfig, GateReport
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.pipeline import PipelineConfig, PipelineResult, calibrate_offline
from mocap_calib.core.refine.in_mm import refine_in_unit, scale_rig
from mocap_calib.core.refine.optimize import RefineResult, finish_refine, refine
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.core.wand import WandOnlyConfig, calibrate_wand_only
from mocap_calib.core.wand.start import WandInitConfig
from mocap_calib.lab.simulate import (
    SimConfig,
    SimSession,
    dlt_rig,
    simulate_session,
    truth_static_samples,
    truth_wand_samples,
)

L_MM = 250.03
M = 1e-3  # one mm in m


@pytest.fixture(scope='module')
def data() -> tuple[SimSession, StaticSamples, WandSamples, Rig]:
    cfg = SimConfig(preset='paper4', static_frames=10, wand_frames=300, validation_frames=0)
    session = simulate_session(cfg, np.random.default_rng(7))
    ss = truth_static_samples(session)
    return session, ss, truth_wand_samples(session.wand), dlt_rig(session, ss)


def _in_m(obj: StaticObject) -> StaticObject:
    return replace(obj, markers_w_mm=obj.markers_w_mm * M, wand_length_mm=None)


def _assert_same_rig(mm: Rig, m: Rig, *, rtol: float) -> None:
    """``m`` is ``mm`` in metres: translations x1e-3, intrinsics, distortion and rotations
    the same."""
    assert m.names == mm.names
    size = max(float(np.linalg.norm(c.t_cw_mm)) for c in mm.cameras)
    for a, b in zip(mm.cameras, m.cameras, strict=True):
        assert np.allclose(b.t_cw_mm / M, a.t_cw_mm, rtol=0, atol=rtol * size), a.name
        assert np.allclose(b.K, a.K, rtol=rtol, atol=rtol), a.name
        assert np.allclose(b.R_cw, a.R_cw, rtol=0, atol=rtol), a.name
        assert np.allclose(b.dist, a.dist, rtol=0, atol=rtol), a.name


def _length_after(res: RefineResult) -> float:
    return res.after.wand_length_mm.mean


def test_the_refinement_of_a_capture_in_m_is_the_mm_one_scaled(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    _, ss, ws, rig0 = data
    mm = refine(rig0, ss, ws, THREE_AXIS_FRAME, L_MM)
    m = refine_in_unit(
        scale_rig(rig0, M), ss, ws, _in_m(THREE_AXIS_FRAME), L_MM * M, unit_mm=1000.0
    )
    _assert_same_rig(mm.rig, m.rig, rtol=1e-6)
    for term in ('wand_length_mm', 'three_d_mm', 'distance_mm', 'total_mm'):
        a, b = getattr(mm.after, term), getattr(m.after, term)
        assert b.count == a.count and b.mean == pytest.approx(a.mean * M, rel=1e-5), term
    assert m.after.wand_reprojection_px.mean == pytest.approx(
        mm.after.wand_reprojection_px.mean, rel=1e-6
    )
    assert m.after.angle_deg.mean == pytest.approx(mm.after.angle_deg.mean, rel=1e-5)
    # negative control: the same capture solved in m (the former behaviour) is another
    # rig, AIRLS's mm / px floor and the mixed cost taken as metres
    raw = refine(scale_rig(rig0, M), ss, ws, _in_m(THREE_AXIS_FRAME), L_MM * M)
    apart = max(
        float(np.max(np.abs(b.t_cw_mm / M - a.t_cw_mm)))
        for a, b in zip(mm.rig.cameras, raw.rig.cameras, strict=True)
    )
    assert apart > 1e-2  # mm


def test_the_ml_step_left_out_is_run_later_in_the_capture_unit(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    """``refine_in_unit(..., ml_step=False)`` of a capture in m: the draft's rig in m, and
    its step's result the refinement with the step, in m, bit for bit."""
    _, ss, ws, rig0 = data
    args = (scale_rig(rig0, M), ss, ws, _in_m(THREE_AXIS_FRAME), L_MM * M)
    full = refine_in_unit(*args, unit_mm=1000.0)
    draft = refine_in_unit(*args, unit_mm=1000.0, ml_step=False)
    assert draft.ml_step is not None and full.ml_step is None
    done = finish_refine(draft)
    for a, b in zip(done.rig.cameras, full.rig.cameras, strict=True):
        np.testing.assert_array_equal(a.t_cw_mm, b.t_cw_mm)
        np.testing.assert_array_equal(a.K, b.K)
    assert done.after == full.after and done.message == full.message
    # the draft is AIRLS's rig, in m too (its translations 8.7 mm from the step's on this
    # take; in mm they would be ~2000 apart)
    apart = max(
        float(np.max(np.abs(a.t_cw_mm - b.t_cw_mm)))
        for a, b in zip(draft.rig.cameras, full.rig.cameras, strict=True)
    )
    assert 0 < apart < 0.05  # m


def test_a_unit_that_is_no_length_is_refused(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    _, ss, ws, rig0 = data
    for bad in (0.0, -1.0, float('nan')):
        with pytest.raises(ConfigError, match='capture unit'):
            refine_in_unit(rig0, ss, ws, THREE_AXIS_FRAME, L_MM, unit_mm=bad)


def _verdicts(report: GateReport) -> dict[tuple[str, str], bool]:
    return {(r.name, r.camera): r.passed for r in report.results}


def test_a_wand_only_calibration_in_m_is_the_mm_one_scaled(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    session = data[0]
    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
    obs = session.wand.observations
    init = WandInitConfig(max_frames=150)

    def run(length: float, unit: str):  # type: ignore[no-untyped-def]
        cfg = WandOnlyConfig(init=init, gates=GateConfig(unit=unit))
        return calibrate_wand_only(obs, sizes, length, np.random.default_rng(0), config=cfg)

    mm, m = run(L_MM, 'mm'), run(L_MM * M, 'm')
    assert m.published == mm.published
    assert _verdicts(m.gates) == _verdicts(mm.gates)
    _assert_same_rig(mm.rig, m.rig, rtol=1e-5)
    assert _length_after(m.refined) == pytest.approx(_length_after(mm.refined) * M, rel=1e-4)


def test_a_static_and_wand_calibration_in_m_is_the_mm_one_scaled(
    data: tuple[SimSession, StaticSamples, WandSamples, Rig],
) -> None:
    # before the fix the capture in m was refused here (max_frame_scale_error 3.7e-04 >
    # 1e-04) where the same pixels in mm passed
    session = data[0]
    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]

    def run(k: float, unit: str) -> PipelineResult:
        obj = replace(
            THREE_AXIS_FRAME,
            markers_w_mm=THREE_AXIS_FRAME.markers_w_mm * k,
            wand_length_mm=L_MM * k,
        )
        cfg = PipelineConfig(gates=GateConfig(unit=unit))
        return calibrate_offline(
            session.static.observations, session.wand.observations, obj, sizes, cfg
        )

    mm, m = run(1.0, 'mm'), run(M, 'm')
    assert mm.gates is not None and m.gates is not None
    assert mm.gates.passed and m.gates.passed, m.gates.summary()
    assert _verdicts(m.gates) == _verdicts(mm.gates)
    _assert_same_rig(mm.rig, m.rig, rtol=1e-6)
