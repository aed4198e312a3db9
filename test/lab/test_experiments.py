"""The paper's experiments on small simulated sessions (validation: test/core)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.samples import StaticSamples
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.experiment_config import ExperimentConfig
from mocap_calib.lab.experiment_results import ExperimentResults, sensitivity_combinations
from mocap_calib.lab.experiments import run_experiments
from mocap_calib.lab.experiments_text import format_experiments
from mocap_calib.lab.paper_tables import PAPER_TABLE1, PAPER_TABLE3
from mocap_calib.lab.simulate import SimConfig, SimSession, simulate_session, truth_wand_samples
from mocap_calib.lab.truth import align_rig_to_frame, calibration_errors

SEED = 7  # named seed of this module's simulated session


@pytest.fixture(scope='module')
def session() -> SimSession:
    cfg = SimConfig(preset='paper4', static_frames=3, wand_frames=40, validation_frames=80)
    return simulate_session(cfg, np.random.default_rng(SEED))


def _true_static_samples(rig: Rig) -> StaticSamples:
    uv = np.stack([cam.project(THREE_AXIS_FRAME.markers_w_mm) for cam in rig.cameras])
    c, m = uv.shape[:2]
    return StaticSamples(
        rig.names, uv, np.ones((c, m), bool), np.zeros((c, m)), np.ones(c, dtype=np.int64)
    )


def test_align_rig_to_frame_undoes_a_gauge_change(session: SimSession) -> None:
    rig = session.rig
    samples = _true_static_samples(rig)
    # move the world by X' = s R X + T: cameras R' = R_c R^T, t' = s t_c - R' T
    ang = 0.3
    R = np.array(
        [[np.cos(ang), -np.sin(ang), 0.0], [np.sin(ang), np.cos(ang), 0.0], [0.0, 0.0, 1.0]]
    )
    T = np.array([120.0, -40.0, 30.0])
    s = 1.07
    moved = Rig(
        tuple(
            cam.replace(R_cw=cam.R_cw @ R.T, t_cw_mm=s * cam.t_cw_mm - (cam.R_cw @ R.T) @ T)
            for cam in rig.cameras
        )
    )
    assert np.linalg.norm(moved.cameras[0].center_w_mm - rig.cameras[0].center_w_mm) > 50
    back = align_rig_to_frame(moved, samples, THREE_AXIS_FRAME, with_scale=True)
    for a, b in zip(back.cameras, rig.cameras, strict=True):
        np.testing.assert_allclose(a.center_w_mm, b.center_w_mm, atol=1e-6)
        np.testing.assert_allclose(a.R_cw, b.R_cw, atol=1e-9)
    # rigid only: the rotation and translation are undone, the scale stays
    rigid = align_rig_to_frame(moved, samples, THREE_AXIS_FRAME, with_scale=False)
    wand = truth_wand_samples(session.wand)
    e_truth = calibration_errors(rig, samples, wand, THREE_AXIS_FRAME, 250.03)
    e_rigid = calibration_errors(rigid, samples, wand, THREE_AXIS_FRAME, 250.03)
    assert e_rigid.dynamic.mean > 10 * e_truth.dynamic.mean  # 7 % scale on a 250 mm wand
    with pytest.raises(ConfigError, match='frame markers triangulate'):
        none = dataclasses.replace(samples, mask=np.zeros_like(samples.mask))
        align_rig_to_frame(rig, none, THREE_AXIS_FRAME, with_scale=False)


def test_sensitivity_combinations() -> None:
    every = sensitivity_combinations('all')
    assert len(every) == 30 and len(set(every)) == 30
    assert sum(1 for _, dyn in every if dyn) == 15
    assert (('3d', 'distance', 'angle', 'reprojection'), True) in every
    assert len(sensitivity_combinations('reduced')) == 10
    assert sensitivity_combinations('none') == ()
    with pytest.raises(ConfigError, match='kind must be'):
        sensitivity_combinations('some')


@pytest.mark.parametrize(
    ('changes', 'match'),
    [
        ({'trials': 1}, 'trials must be >= 2'),
        ({'sensitivity': 'most'}, 'sensitivity must be'),
        ({'alpha': 0.0}, 'alpha'),
        ({'wand_frames': 5}, 'min_wand_frames'),
        ({'preset': 'ring3'}, 'unknown'),
        ({'validation_lengths_mm': ()}, 'validation wand'),
    ],
)
def test_experiment_config_is_validated(changes: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        dataclasses.replace(ExperimentConfig.quick_config(), **changes)


@pytest.fixture(scope='module')
def quick() -> ExperimentResults:
    cfg = dataclasses.replace(
        ExperimentConfig.quick_config(seed=SEED), wand_frames=40, validation_frames=40
    )
    return run_experiments(cfg)


def test_quick_experiments_have_every_table(quick: ExperimentResults) -> None:
    assert [r.method for r in quick.table1] == ['initial', 'sba', 'lm', 'airls']
    assert all(set(PAPER_TABLE1[r.method]) == {'static', 'dynamic', 'total'} for r in quick.table1)
    # refinement brings the calibration wand down from the DLT rig's
    init, airls = quick.table1[0].errors, quick.table1[-1].errors
    assert airls.dynamic.mean < init.dynamic.mean
    assert len(quick.table2) == 4
    assert quick.table2[0].truth['fx'] > 1000
    assert [w.wand_length_mm for w in quick.table3] == sorted(PAPER_TABLE3)
    for w in quick.table3:
        assert [r.stat for r in w.rows] == ['mean', 'sd', 'min', 'max']
        for r in w.rows:
            assert [c.method for c in r.cells] == ['dlt', 'reproj-wand', '3d-wand', 'airls']
            assert all(len(c.values) == 2 for c in r.cells)
            assert r.anova.df_between == 3 and r.anova.df_within == 4
            assert len(r.tukey.pairs) == 6
            assert r.order.count('(') == 4
            assert r.floor.n == 2
    assert len(quick.sensitivity) == 10
    for row in quick.sensitivity:
        assert math.isfinite(row.errors.static.mean) and math.isfinite(row.errors.dynamic.mean)
        assert math.isfinite(row.static_aligned.mean)
        if '3d' in row.static_terms:
            assert row.static_aligned == row.errors.static
    # the static-only costs ran (the camera-only AIRLS path) and fit the frame
    s3d = next(r for r in quick.sensitivity if r.static_terms == ('3d',) and not r.dynamic)
    assert s3d.errors.static.mean < 1.0
    # both halves of the sensitivity analysis have paper figures beside them
    assert any(r.paper() for r in quick.sensitivity if r.dynamic)
    assert any(r.paper() for r in quick.sensitivity if not r.dynamic)


def test_quick_experiments_text_and_json(quick: ExperimentResults) -> None:
    text = format_experiments(quick)
    for heading in (
        '## Table 1',
        '### Table S2',
        '## Table 2',
        '## Table 3',
        '### 390 mm',
        '### 500 mm',
        '## Figure 4',
        'QUICK',
    ):
        assert heading in text
    assert text.count('| paper') >= 8 + 8
    assert 'F = 31.98, p < 0.005' in text and '(1) > (2) > (3) > (4)' in text  # paper: 0.00
    assert ', p = 0.00 ' not in text  # no F cell says p = 0.00, ours or the paper's
    assert 'F = 2.67, p = 0.08' in text  # the paper's other p-values as printed
    doc = quick.as_dict()
    assert set(doc) >= {'config', 'table1', 'table_s2', 'table2', 'table3', 'sensitivity'}
    assert doc['config']['seeds'] == [SEED, SEED + 1]  # type: ignore[index]


def test_experiments_are_deterministic(quick: ExperimentResults) -> None:
    cfg = dataclasses.replace(quick.config, sensitivity='none')
    again = run_experiments(cfg)
    assert [r.errors for r in again.table1] == [r.errors for r in quick.table1]
    assert [w.as_dict() for w in again.table3] == [w.as_dict() for w in quick.table3]
