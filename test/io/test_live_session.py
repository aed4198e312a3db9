"""LiveCalibration (the calibrator node without ROS): a refine reads the previous
calibration in the capture's unit (``gates.unit``) or not at all."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocap_calib.core.gates import GateConfig
from mocap_calib.core.pipeline import PipelineConfig
from mocap_calib.core.session import SessionConfig, State
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.io.live_session import LiveCalibration
from mocap_calib.io.yamlfiles import write_calibration
from mocap_calib.lab.simulate import make_rig


def _config(unit: str) -> SessionConfig:
    return SessionConfig(pipeline=PipelineConfig(gates=GateConfig(unit=unit)))


def _live(out: Path, unit: str, logs: list[tuple[str, str]], mode: str) -> LiveCalibration:
    rig = make_rig('paper4', np.random.default_rng(3))
    return LiveCalibration(
        rig.names, (1280, 1024), THREE_AXIS_FRAME, _config(unit),
        output_dir=out, session_file=out / 'session.jsonl', purpose='test',
        publish=lambda *a: None, log=lambda level, text: logs.append((level, text)),
        warn_once=lambda key, text: None, default_mode=mode,
    )  # fmt: skip


def test_refine_of_a_rig_in_another_unit_is_refused_naming_both_and_gates_unit(
    tmp_path: Path,
) -> None:
    # a wand-only rig (no static samples: refined on the wand alone) written in cm
    write_calibration(tmp_path, make_rig('paper4', np.random.default_rng(3)), unit='cm')
    logs: list[tuple[str, str]] = []
    live = _live(tmp_path, 'mm', logs, mode='refine')
    # said at start-up, before anyone asks for a refine
    said = [text for level, text in logs if level == 'warning' and 'gates.unit' in text]
    assert len(said) == 1 and 'in cm' in said[0] and 'in mm' in said[0], logs
    for mode in ('refine', ''):  # asked for, and the node's default mode
        ok, message = live.start(mode, wand_length_mm=0.0, target_wand_frames=0, method='')
        assert not ok
        assert 'calibration.yaml' in message and 'gates.unit' in message, message
        assert 'in cm' in message and 'in mm' in message and 'not started' in message
        assert live.session.state == State.IDLE and not live.running
    assert not (tmp_path / 'session.jsonl').exists()  # nothing begun
    # a full calibration does not read the previous rig: it may start
    ok, message = live.start('full', wand_length_mm=0.0, target_wand_frames=0, method='')
    assert ok, message
    live.cancel()
    # gates.unit set to the rig's unit (a parameter change): refine starts
    live.reconfigure(_config('cm'))
    ok, message = live.start('refine', wand_length_mm=0.0, target_wand_frames=0, method='')
    assert ok, message
    assert live.session.state == State.COLLECTING_WAND


def test_refine_of_a_rig_in_the_capture_unit_starts_without_a_warning(tmp_path: Path) -> None:
    write_calibration(tmp_path, make_rig('paper4', np.random.default_rng(3)), unit='cm')
    logs: list[tuple[str, str]] = []
    live = _live(tmp_path, 'cm', logs, mode='full')
    assert not [text for level, text in logs if 'gates.unit' in text], logs
    ok, message = live.start('refine', wand_length_mm=0.0, target_wand_frames=0, method='')
    assert ok, message
