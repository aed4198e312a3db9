"""The calibration report renders from a small run; every plot file exists and is non-empty."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, InputError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.pipeline import PipelineConfig, PipelineResult, calibrate_offline
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.io.report import (
    REPORT_DATA,
    REPORT_FILES,
    read_report_data,
    write_json,
    write_report,
)
from mocap_calib.io.results import write_result
from mocap_calib.lab.simulate import SimConfig, simulate_session

SEED = 11  # named seed of the report's simulated run
PLOTS = (
    'camera_layout.png',
    'residual_coverage.png',
    'wand_length_hist.png',
    'wand_length_time.png',
    'reprojection.png',
)


@pytest.fixture(scope='module')
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, PipelineResult]:
    cfg = SimConfig(preset='paper4', static_frames=5, wand_frames=150, validation_frames=60)
    s = simulate_session(cfg, np.random.default_rng(SEED))
    sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
    # a short wave covers little of the volume, and the validation wands go where it did
    # not: relax those gates so the run is published
    gates = GateConfig(
        min_coverage=0.01, max_validation_error_ratio=100.0, max_validation_bias_ratio=100.0
    )
    config = PipelineConfig(method='airls', gates=gates)
    result = calibrate_offline(
        s.static.observations,
        s.wand.observations,
        THREE_AXIS_FRAME,
        sizes,
        config,
        validation={t.name: (t.observations, float(t.wand_length_mm or 0)) for t in s.validation},
    )
    assert result.published
    out = tmp_path_factory.mktemp('cal')
    write_result(out, result, inputs={'simulated': SEED}, frame=THREE_AXIS_FRAME)
    return out, result


def _check_page(path: Path, n_images: int) -> str:
    page = path.read_text(encoding='utf-8')
    assert page.startswith('<!DOCTYPE html>') and page.rstrip().endswith('</html>')
    assert page.count('src="data:image/png;base64,') == n_images
    for heading in ('Quality gates', 'Errors on the calibration data', 'Validation', 'Cameras'):
        assert heading in page
    return page


@pytest.fixture(scope='module')
def report(run: tuple[Path, PipelineResult]) -> Path:
    out, result = run
    return write_report(out, result)


def test_report_from_a_result(run: tuple[Path, PipelineResult], report: Path) -> None:
    out, _ = run
    path = report
    assert path == out / 'report.html'
    for name in PLOTS:
        f = out / REPORT_FILES / name
        assert f.is_file() and f.stat().st_size > 1000, name
        assert f.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    page = _check_page(path, len(PLOTS))
    assert 'val390' in page and 'val500' in page and 'passed' in page
    assert (out / REPORT_DATA).stat().st_size > 0


def test_report_from_the_directory_alone(
    run: tuple[Path, PipelineResult], report: Path, tmp_path: Path
) -> None:
    out, result = run
    data = read_report_data(out)
    assert data.rig.names == result.rig.names
    assert data.wand is not None and len(data.wand) == len(result.wand or ())
    assert [t.name for t in data.validation] == ['val390', 'val500']
    np.testing.assert_array_equal(data.validation[0].errors_mm, result.validation[0].errors_mm)
    copy = tmp_path / 'copy'
    shutil.copytree(out, copy)
    shutil.rmtree(copy / REPORT_FILES)
    (copy / 'report.html').unlink()
    _check_page(write_report(copy), len(PLOTS))
    assert all((copy / REPORT_FILES / n).stat().st_size > 1000 for n in PLOTS)
    # without the stored samples: layout and reprojection (from the gates) still render
    (copy / REPORT_DATA).unlink()
    page = _check_page(write_report(copy), 2)
    assert 'not stored' in page


def test_failed_gates_go_to_candidate(run: tuple[Path, PipelineResult], tmp_path: Path) -> None:
    out, result = run
    failed = PipelineResult(**{f: getattr(result, f) for f in result.__dataclass_fields__})
    gates = result.gates
    assert gates is not None
    bad = type(gates)(
        tuple(type(g)(g.name, g.camera, g.value, g.limit, False) for g in gates.results),
        gates.coverage,
        gates.samples,
    )
    object.__setattr__(failed, 'gates', bad)
    write_result(tmp_path, failed, inputs={}, frame=THREE_AXIS_FRAME)
    path = write_report(tmp_path, failed)
    assert path == tmp_path / 'candidate' / 'report.html'
    assert 'FAILED' in path.read_text(encoding='utf-8')
    with pytest.raises(InputError, match='failed its gates is in'):
        write_report(tmp_path)


def test_bad_directories(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=f'{tmp_path}: no calibration.yaml'):
        write_report(tmp_path)
    (tmp_path / 'calibration.yaml').write_text('format: mocap_calib/rig/1\ncameras: []\n')
    with pytest.raises(ConfigError, match='cameras must be a non-empty list'):
        write_report(tmp_path)


def test_bad_errors_json(run: tuple[Path, PipelineResult], tmp_path: Path) -> None:
    out, _ = run
    shutil.copy(out / 'calibration.yaml', tmp_path / 'calibration.yaml')
    (tmp_path / 'errors.json').write_text('{"method": ')
    with pytest.raises(InputError, match=r'errors\.json:1: not valid JSON'):
        write_report(tmp_path)


def test_write_json_nan_is_null(tmp_path: Path) -> None:
    p = write_json(tmp_path / 'x.json', {'a': math.nan, 'b': [np.float64(1.5), np.int64(2)]})
    assert json.loads(p.read_text()) == {'a': None, 'b': [1.5, 2]}
