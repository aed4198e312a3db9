"""Validation takes of a session bag: their wand lengths (take record, else name)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocap_calib.io.bags.session import (
    TakeRecord,
    read_session_bag,
    take_wand_length_mm,
    validation_takes,
)
from mocap_calib.lab.session_bag import write_session_bag
from mocap_calib.lab.simulate import SimConfig, simulate_session


def _record(name: str, length: float | None) -> TakeRecord:
    return TakeRecord(
        name=name,
        first_frame=0,
        frame_count=10,
        first_stamp_ns=0,
        rate_hz=120.0,
        camera_names=('cam0', 'cam1'),
        wand_length_mm=length,
    )


def test_wand_length_from_the_record_else_the_name() -> None:
    assert take_wand_length_mm('val390', None) == 390.0
    assert take_wand_length_mm('val500.5', None) == 500.5
    assert take_wand_length_mm('val390', _record('val390', 389.7)) == 389.7
    assert take_wand_length_mm('val390', _record('val390', None)) == 390.0
    assert take_wand_length_mm('valx', None) is None
    assert take_wand_length_mm('val', None) is None


def test_validation_takes_of_a_session_bag(tmp_path: Path) -> None:
    cfg = SimConfig(preset='paper4', static_frames=3, wand_frames=10, validation_frames=8)
    session = simulate_session(cfg, np.random.default_rng(3))
    write_session_bag(tmp_path / 'bag', session)
    takes = read_session_bag(tmp_path / 'bag')
    found = validation_takes(tmp_path / 'bag', takes)
    expected = {t.name: t.wand_length_mm for t in session.validation}
    assert {v.name: v.wand_length_mm for v in found} == expected
    assert all(v.frame_count == 8 for v in found)
    assert all(v.observations is takes[v.name] for v in found)
