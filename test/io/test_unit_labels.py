"""A capture in cm is labelled cm wherever its lengths are shown (issue 14): the advice of
its failed gates, the outlier reasons, errors.json's statistics, the report's tables and
its figures' text, the re-matching's history; none of them says mm."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.advice import gate_advice, wand_length_hint
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.pipeline import PipelineConfig, PipelineResult, calibrate_offline
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.io.report import write_report
from mocap_calib.io.results import write_result
from mocap_calib.lab.simulate import SimConfig, simulate_session

SEED = 11
CM = 0.1  # capture units per mm


@pytest.fixture(scope='module')
def cm_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, PipelineResult]:
    """The simulated paper4 session as a capture in cm (the frame and the wand lengths in
    cm, the same pixels), with wand gates too tight to pass: the run fails them."""
    cfg = SimConfig(preset='paper4', static_frames=5, wand_frames=150, validation_frames=60)
    s = simulate_session(cfg, np.random.default_rng(SEED))
    sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
    assert THREE_AXIS_FRAME.wand_length_mm is not None
    frame = replace(
        THREE_AXIS_FRAME,
        markers_w_mm=THREE_AXIS_FRAME.markers_w_mm * CM,
        wand_length_mm=THREE_AXIS_FRAME.wand_length_mm * CM,
    )
    gates = GateConfig(
        unit='cm',
        max_wand_sd_mm=1e-4,  # limits in mm, converted: 1e-05 cm
        max_wand_bias_mm=1e-5,
        min_coverage=0.01,
        max_validation_error_ratio=100.0,
        max_validation_bias_ratio=100.0,
    )
    result = calibrate_offline(
        s.static.observations,
        s.wand.observations,
        frame,
        sizes,
        PipelineConfig(method='airls', gates=gates),
        validation={
            t.name: (t.observations, float(t.wand_length_mm or 0) * CM) for t in s.validation
        },
    )
    assert result.unit == 'cm' and not result.published
    out = tmp_path_factory.mktemp('cm')
    write_result(out, result, inputs={'simulated': SEED}, frame=frame)
    write_report(out, result)
    return out, result


def test_the_advice_of_failed_gates_says_the_captures_unit(
    cm_run: tuple[Path, PipelineResult],
) -> None:
    _, result = cm_run
    assert result.gates is not None and result.gates.unit == 'cm'
    advice = {a.gate: a.why for a in gate_advice(result.gates.results, unit=result.gates.unit)}
    assert re.fullmatch(r'wand length SD \S+ cm, limit 1e-05 cm', advice['max_wand_sd_mm'])
    assert re.fullmatch(
        r'the wand length is off by \S+ cm on average \(limit 1e-06 cm\)',
        advice['max_wand_bias_mm'],
    )
    hint = wand_length_hint(39.0, np.full(50, 11.0), take='val390', unit='cm')
    assert hint is not None and '50.0 cm' in hint and '39 cm given' in hint and 'mm' not in hint


def test_errors_json_and_the_history_say_cm(cm_run: tuple[Path, PipelineResult]) -> None:
    out, result = cm_run
    errors = json.loads((out / 'candidate' / 'errors.json').read_text())
    assert errors['unit'] == 'cm' and errors['gates']['unit'] == 'cm'
    units = {k: v['unit'] for k, v in errors['after'].items()}
    assert units['wand_length_mm'] == 'cm' and units['static_mm'] == 'cm'
    assert 'mm' not in set(units.values()) | {v['unit'] for v in errors['before'].values()}
    assert {v['unit'] for v in errors['static_stage'].values()} <= {'cm', 'px', 'deg'}
    # the later passes' length gate: min_length_gate_mm 0.5 mm = 0.05 cm
    assert any(' / 0.05 cm, ' in line for line in result.matching[1:]), result.matching
    assert not any(' mm' in line for line in result.matching)
    for o in errors['gates']['outlier_frames']:
        assert ' mm' not in o['reason'], o


def test_the_report_labels_lengths_in_cm(cm_run: tuple[Path, PipelineResult]) -> None:
    out, _ = cm_run
    page = (out / 'candidate' / 'report.html').read_text(encoding='utf-8')
    for label in ('centre (cm)', 'wand (cm)', 'mean (cm)', 'cm on average (limit 1e-06 cm)'):
        assert label in page, label
    text = re.sub(r'<[^>]+>|data:image/png;base64,[^"]+', ' ', page)
    assert not re.search(r'\bmm\b', text.replace('_mm', '')), re.findall(r'.{40}\bmm\b.{20}', text)
