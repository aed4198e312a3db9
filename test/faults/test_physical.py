"""Physical faults on simulated sessions, each with its exact outcome.

A calibration either comes out right (gates pass, the validation wand measures as well as
in the fault-free control) or is refused with a message naming the camera / the cause;
never a wrong rig with passing gates. The faults are injected into the simulator's
observations (``observe`` with a changed rig or extra markers, rows removed or moved).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap_calib.core.errors import CalibrationError, LabelingError, ObservationError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.observations import Observations
from mocap_calib.core.pipeline import PipelineConfig, PipelineResult, calibrate_offline
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.core.validation import validate_take
from mocap_calib.lab.simulate import (
    SimConfig,
    SimSession,
    capture_volume,
    observe,
    simulate_session,
    wand_trajectory,
)

SIZES = [(1280, 1024)] * 4
GATES = GateConfig(min_coverage=0.05)  # 800 frames of the paper4 volume cover ~10 %
NOISE = dict(noise_px=0.15, dropout=0.03, ghost_rate=0.01)


def _run(static: Observations, wand: Observations, **kw: Any) -> PipelineResult:
    kw.setdefault('gates', GATES)
    return calibrate_offline(
        static, wand, THREE_AXIS_FRAME, SIZES, PipelineConfig(method='lm', **kw)
    )


def _failures(result: PipelineResult) -> set[tuple[str, str]]:
    assert result.gates is not None
    return {(g.name, g.camera) for g in result.gates.failures}


def _wand_take(rig: Rig, points: np.ndarray, seed: int) -> Observations:
    return observe(rig, points, np.random.default_rng(seed), name='wand', **NOISE).observations


@pytest.fixture(scope='module')
def val390(sim: SimSession) -> Observations:
    """A clean 390 mm validation take of the true rig (scores a calibration)."""
    center, half = capture_volume('paper4')
    pts = wand_trajectory(400, 390.0, center, half, np.random.default_rng(20))
    return observe(sim.rig, pts, np.random.default_rng(21), name='val390', **NOISE).observations


def _val_mean_mm(result: PipelineResult, val390: Observations) -> float:
    v = validate_take(result.rig, val390, 390.0, name='val390', matcher=MatcherConfig())
    return v.result.stats.mean


@pytest.fixture(scope='module')
def control(sim: SimSession, val390: Observations) -> tuple[PipelineResult, float]:
    result = _run(sim.static.observations, sim.wand.observations)
    return result, _val_mean_mm(result, val390)


def test_control_passes(control: tuple[PipelineResult, float]) -> None:
    result, val = control
    assert result.published and _failures(result) == set()
    assert val < 1.0


# ----------------------------------------------------------- a camera goes silent


def test_camera_stops_publishing_mid_wanding(sim: SimSession) -> None:
    w = sim.wand.observations
    result = _run(sim.static.observations, w.take(~((w.cam_idx == 3) & (w.frame >= 300))))
    assert result.published, result.gates.summary() if result.gates else ''
    samples = result.gates.samples if result.gates else ()
    assert samples[3] < 0.5 * min(samples[:3])  # cam3's 300 frames are enough


def test_camera_stops_publishing_early_is_named(sim: SimSession) -> None:
    w = sim.wand.observations
    result = _run(sim.static.observations, w.take(~((w.cam_idx == 3) & (w.frame >= 30))))
    assert _failures(result) == {('min_samples_per_camera', 'cam3')}
    assert result.gates is not None and (
        "camera 'cam3': min_samples_per_camera 60.000 < 100.000" in result.gates.summary()
    )


# ------------------------------------------------------------ a camera is bumped


def test_camera_bumped_after_the_static_capture_is_named(sim: SimSession) -> None:
    cams = list(sim.rig.cameras)
    dR = Rotation.from_euler('y', 0.2, degrees=True).as_matrix()  # about its own centre
    cams[2] = cams[2].replace(R_cw=dR @ cams[2].R_cw, t_cw_mm=dR @ cams[2].t_cw_mm)
    wand = _wand_take(Rig(tuple(cams)), sim.wand.points_w_mm, 7)
    result = _run(sim.static.observations, wand)
    # Without the static-frame gate this rig passed every gate (0.1-0.2 deg bumps). Its
    # compromise intrinsics also fit the two halves of the take with different poses.
    failed = _failures(result)
    assert ('max_static_reprojection_px', 'cam2') in failed
    assert failed <= {('max_static_reprojection_px', 'cam2'), ('max_camera_motion_d2', 'cam2')}


# ------------------------------------------------------- the static frame moves


MOVED = [
    # (frame it moved at, by mm, what the static stage says)
    pytest.param(15, 2.0, None, id='2mm-averaged'),  # 0.3 px: below the spread limit
    pytest.param(
        15, 5.0, r"camera 'cam0': static-frame marker \d moved 1\.\d\d px RMS during the "
        r'capture \(limit 1\.0 px\); keep the frame still', id='5mm-spread'),
    pytest.param(
        25, 20.0, r"camera 'cam0': static-frame marker 1 was seen in 25 of 30 frames "
        r'\(min_marker_presence 0\.9\): the frame moved or was hidden during the capture',
        id='20mm-at-the-end'),
    pytest.param(
        15, 20.0, r"camera 'cam0': 14 of 14 stable blobs were seen in only 15 of 30 frames: "
        r'the frame moved or was hidden during the capture', id='20mm-half-way'),
]  # fmt: skip


@pytest.mark.parametrize(('at', 'by_mm', 'match'), MOVED)
def test_static_frame_moved_during_its_capture(
    sim: SimSession, at: int, by_mm: float, match: str | None
) -> None:
    from mocap_calib.core.static.calibrate import calibrate_static

    pts = np.repeat(THREE_AXIS_FRAME.markers_w_mm[None], 30, axis=0)
    pts[at:] += np.array([by_mm, 0.0, 0.0])  # knocked part-way through the capture
    static = observe(sim.rig, pts, np.random.default_rng(5), name='static', noise_px=0.15,
                     dropout=0.0, ghost_rate=0.0).observations  # fmt: skip
    if match is None:
        result = calibrate_static(static, THREE_AXIS_FRAME, SIZES)
        assert result.errors['static_3d'].mean < 0.2  # the world moved by ~1 mm
        return
    with pytest.raises(ObservationError, match=match):
        calibrate_static(static, THREE_AXIS_FRAME, SIZES)


# ------------------------------------------------------------ wrong wand length


@pytest.mark.parametrize('length_mm', [260.0, 390.0, 125.0], ids=['260mm', 'val390', 'half'])
def test_wrong_wand_length_is_refused_before_refinement(sim: SimSession, length_mm: float) -> None:
    with pytest.raises(
        CalibrationError,
        match=rf'wand: the given wand length {length_mm:g} mm does not fit the static '
        r"frame's scale: the wand measures 25\d\.\d mm in the initial rig \(median of \d+ "
        r'frames; .*check wand_length_mm',
    ):
        _run(sim.static.observations, sim.wand.observations, wand_length_mm=length_mm)


@pytest.mark.parametrize('length_mm', [252.5, 255.0], ids=['1pc', '2pc'])
def test_wand_length_a_few_percent_off_is_detected(sim: SimSession, length_mm: float) -> None:
    result = _run(sim.static.observations, sim.wand.observations, wand_length_mm=length_mm)
    # The rig grew to fit the wand; the frame's size tells it (and the frames the
    # compromise fits worst are outliers).
    assert ('max_frame_scale_error', '') in _failures(result)
    assert _failures(result) <= {('max_frame_scale_error', ''), ('max_outlier_share', '')}
    assert result.gates is not None and 'check wand_length_mm' in result.gates.summary()


# --------------------------------------------------------------- too little coverage


def test_a_small_volume_warns_per_camera_but_is_judged_on_what_it_reaches(
    sim: SimSession,
) -> None:
    center, half = capture_volume('paper4')
    pts = wand_trajectory(300, 250.03, center, half * [0.15, 0.15, 0.3], np.random.default_rng(5))
    result = _run(sim.static.observations, _wand_take(sim.rig, pts, 6), gates=GateConfig())
    assert result.gates is not None
    assert not any(g.name == 'min_coverage' for g in result.gates.failures)
    assert {(w.name, w.camera) for w in result.gates.warnings} == {
        ('min_image_coverage', f'cam{i}') for i in range(4)
    }
    assert 'warnings: ' in result.gates.summary()


def test_a_camera_that_missed_most_of_the_volume_is_named(sim: SimSession) -> None:
    obs = sim.wand.observations
    cam0 = obs.cam_idx == 0
    cut = np.percentile(obs.uv_px[cam0, 0], 75)
    blocked = cam0 & (obs.uv_px[:, 0] < cut)  # its view of 3/4 of the volume is blocked
    result = _run(sim.static.observations, obs.take(~blocked), gates=GateConfig())
    assert ('min_coverage', 'cam0') in _failures(result)
    assert all(c == 'cam0' for n, c in _failures(result) if n == 'min_coverage')


# ------------------------------------------------ two wands / reflective objects


def test_a_second_longer_wand_in_view(
    sim: SimSession, val390: Observations, control: tuple[PipelineResult, float]
) -> None:
    center, half = capture_volume('paper4')
    other = wand_trajectory(800, 500.0, center, half, np.random.default_rng(8))
    both = np.concatenate([sim.wand.points_w_mm, other], axis=1)  # (F, 4, 3)
    result = _run(sim.static.observations, _wand_take(sim.rig, both, 9))
    assert result.published
    assert _val_mean_mm(result, val390) < 1.2 * control[1]


def test_two_equal_wands_refused_without_a_length_gate_correct_with_one(
    sim: SimSession, val390: Observations, control: tuple[PipelineResult, float]
) -> None:
    center, half = capture_volume('paper4')
    other = wand_trajectory(800, 250.03, center, half, np.random.default_rng(10))
    wand = _wand_take(sim.rig, np.concatenate([sim.wand.points_w_mm, other], axis=1), 9)
    # Cross-wand pairs are mismatched frames: left out as outliers (refused when too
    # many), never fitted into a published rig.
    plain = _run(sim.static.observations, wand)
    assert plain.published == (not _failures(plain))
    if plain.published:
        assert _val_mean_mm(plain, val390) < 1.2 * control[1]
    else:
        assert ('max_outlier_share', '') in _failures(plain)
    # The matcher's wand-length gate (as config/matcher.yaml offers) separates them.
    gated = MatcherConfig(wand_length_mm=250.03, wand_length_tol_mm=20.0)
    result = _run(sim.static.observations, wand, matcher=gated)
    assert result.published
    assert _val_mean_mm(result, val390) < 1.2 * control[1]


def test_reflections_and_ghost_blobs(
    val390: Observations, control: tuple[PipelineResult, float]
) -> None:
    s = simulate_session(
        SimConfig(
            wand_frames=800,
            validation_frames=0,
            validation_lengths_mm=(),
            reflections=3,  # 3 static reflections per camera, in every frame
            ghost_rate=1.0,  # and one random ghost blob per camera-frame
        ),
        np.random.default_rng(3),
    )
    result = _run(s.static.observations, s.wand.observations)
    assert result.published
    assert _val_mean_mm(result, val390) < 1.2 * control[1]


# ----------------------------------------------------- the frame is not (fully) seen


def test_camera_that_sees_nothing_of_the_frame(sim: SimSession) -> None:
    st = sim.static.observations
    with pytest.raises(ObservationError, match=r"camera 'cam1': no blobs in the static capture"):
        _run(st.take(st.cam_idx != 1), sim.wand.observations)


def test_camera_that_sees_part_of_the_frame(sim: SimSession) -> None:
    st = sim.static.observations
    hidden = (st.cam_idx == 1) & np.isin(sim.static.truth_marker, [4, 6])
    with pytest.raises(LabelingError, match=r"camera 'cam1'"):
        _run(st.take(~hidden), sim.wand.observations)
