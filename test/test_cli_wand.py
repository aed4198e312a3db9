"""mocap-calib calibrate without a static object (--wand alone) and from a rig (--initial)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from mocap_calib.cli import main
from mocap_calib.core.geometry.camera import Rig, rotation_from_rvec
from mocap_calib.core.observations import Observations
from mocap_calib.io.csvfiles import write_observations
from mocap_calib.io.yamlfiles import read_calibration, write_calibration
from mocap_calib.lab.simulate import SimConfig, SimSession, simulate_session

L_MM = 250.03


@pytest.fixture(scope='module')
def session() -> SimSession:
    cfg = SimConfig(
        preset='paper4',
        static_frames=5,
        wand_frames=250,
        wand_stride=8,
        validation_frames=150,
        validation_lengths_mm=(390.0,),
    )
    return simulate_session(cfg, np.random.default_rng(21))


@pytest.fixture(scope='module')
def files(session: SimSession, tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp('wandcli')
    write_observations(d / 'wand.csv', session.wand.observations)
    write_observations(d / 'static.csv', session.static.observations)
    write_observations(d / 'val390.csv', session.validation[0].observations)
    write_calibration(d / 'truth', session.rig)
    return d


def _fails(args: list[str], capsys: pytest.CaptureFixture[str], out: Path) -> str:
    assert main(args) == 1
    assert not out.exists(), 'a refused run writes nothing'
    return capsys.readouterr().err


def test_wand_only_from_nothing(
    files: Path, session: SimSession, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / 'cal'
    code = main(
        [
            'calibrate',
            '--wand',
            str(files / 'wand.csv'),
            '--wand-length',
            str(L_MM),
            '--validate',
            f'{files / "val390.csv"}:390',
            '--out',
            str(out),
            '--report',
            'wait',
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    # the same report as every calibration; what needs a static frame says so
    page = (out / 'report.html').read_text()
    assert 'Quality gates' in page and 'Validation (paper Table 3)' in page
    assert 'World frame: optical frame of camera &#x27;cam0&#x27;' in page
    assert 'No static object in this calibration' in page
    assert (out / 'report_files' / 'residual_coverage.png').is_file()
    assert (out / 'report_data.npz').is_file()
    assert f'report: {out / "report.html"}' in text
    assert 'wand score (easyWand' in text and "optical frame of camera 'cam0'" in text
    data = yaml.safe_load((out / 'calibration.yaml').read_text())
    assert data['world_frame']['kind'] == 'camera' and data['world_frame']['camera'] == 'cam0'
    assert data['method'] == 'wand-only' and data['gates_passed'] is True
    rig = read_calibration(out / 'calibration.yaml')
    assert np.allclose(rig.cameras[0].R_cw, np.eye(3)) and np.allclose(rig.cameras[0].t_cw_mm, 0)
    assert data['validation'][0]['mean_mm'] < 1.0
    assert (out / 'history').is_dir() and (out / 'errors.json').is_file()
    # a static frame seen later sets the world: the rig lands on the truth
    moved = tmp_path / 'world'
    code = main(
        [
            'calibrate',
            '--initial',
            str(out / 'calibration.yaml'),
            '--static',
            str(files / 'static.csv'),
            '--out',
            str(moved),
            '--report',
            'none',
        ]
    )
    assert code == 0
    data = yaml.safe_load((moved / 'calibration.yaml').read_text())
    assert data['world_frame']['kind'] == 'static_object'
    assert abs(data['world_frame']['scale'] - 1.0) < 2e-3
    aligned = read_calibration(moved / 'calibration.yaml')
    for a, b in zip(aligned.cameras, session.rig.cameras, strict=True):
        assert np.linalg.norm(a.center_w_mm - b.center_w_mm) < 5.0
        assert np.allclose(a.K, rig.cameras[rig.index(a.name)].K)  # shape unchanged


def test_initial_rig_with_fixed_groups(files: Path, session: SimSession, tmp_path: Path) -> None:
    # a perturbed truth: the intrinsics and distortion are right, the poses a little off
    rng = np.random.default_rng(1)
    cams = [
        c.replace(
            R_cw=c.R_cw @ rotation_from_rvec(rng.normal(0, 2e-3, 3)),
            t_cw_mm=c.t_cw_mm + rng.normal(0, 3.0, 3),
        )
        for c in session.rig.cameras
    ]
    start = Rig(tuple(cams))
    write_calibration(tmp_path / 'start', start)
    out = tmp_path / 'cal'
    code = main(
        [
            'calibrate',
            '--initial',
            str(tmp_path / 'start' / 'calibration.yaml'),
            '--wand',
            str(files / 'wand.csv'),
            '--wand-length',
            str(L_MM),
            '--fix',
            'intrinsics,distortion,cam0:pose',
            '--out',
            str(out),
            '--report',
            'none',
        ]
    )
    assert code == 0
    assert not (out / 'report.html').exists() and not (out / 'report_data.npz').exists()
    rig = read_calibration(out / 'calibration.yaml')
    for a, b in zip(rig.cameras, start.cameras, strict=True):
        assert np.allclose(a.K, b.K, rtol=0, atol=1e-9) and np.allclose(a.dist, b.dist, atol=1e-12)
    assert np.allclose(rig.cameras[0].R_cw, start.cameras[0].R_cw, atol=1e-9)
    assert np.allclose(rig.cameras[0].t_cw_mm, start.cameras[0].t_cw_mm, atol=1e-6)

    # the other cameras moved toward the truth relative to cam0 (whose pose is held)
    def rel(r: Rig, c: int) -> np.ndarray:
        cams = r.cameras
        return cams[0].R_cw @ (cams[c].center_w_mm - cams[0].center_w_mm)

    for c in (1, 2, 3):
        before = np.linalg.norm(rel(start, c) - rel(session.rig, c))
        after = np.linalg.norm(rel(rig, c) - rel(session.rig, c))
        assert after < 0.5 * before
    data = yaml.safe_load((out / 'calibration.yaml').read_text())
    assert data['method'] == 'refine' and 'cam0: rx ry rz tx ty tz' in data['fixed']


@pytest.mark.parametrize(
    ('extra', 'message'),
    [
        (['--fix', 'intrinsic'], "unknown parameter group 'intrinsic'"),
        (['--fix', 'cam9:pose'], r"camera 'cam9' in 'cam9:pose' is not in the rig"),
    ],
)
def test_fix_errors_name_the_group_or_camera(
    files: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    message: str,
) -> None:
    out = tmp_path / 'cal'
    err = _fails(
        [
            'calibrate',
            '--initial',
            str(files / 'truth' / 'calibration.yaml'),
            '--wand',
            str(files / 'wand.csv'),
            '--wand-length',
            str(L_MM),
            *extra,
            '--out',
            str(out),
        ],
        capsys,
        out,
    )
    assert message.replace('\\', '') in err.replace('\\', '')


def test_bad_wand_only_input_is_refused_and_nothing_written(
    files: Path, session: SimSession, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    obs = session.wand.observations
    out = tmp_path / 'cal'
    base = ['calibrate', '--out', str(out), '--wand']
    err = _fails([*base, str(files / 'wand.csv'), '--wand-length', '0'], capsys, out)
    assert '--wand-length must be > 0 mm, got 0' in err
    err = _fails([*base, str(files / 'wand.csv')], capsys, out)
    assert 'needs --wand-length' in err
    keep = obs.cam_idx == 0
    one = Observations(
        ('cam0',), obs.frame[keep], obs.cam_idx[keep], obs.uv_px[keep], obs.label[keep]
    )
    write_observations(tmp_path / 'one.csv', one)
    err = _fails([*base, str(tmp_path / 'one.csv'), '--wand-length', '250'], capsys, out)
    assert "needs >= 2 cameras; the observations have 1 (['cam0'])" in err
    frame = np.where(obs.cam_idx == 1, obs.frame + 10_000, obs.frame)
    apart = Observations(obs.camera_names, frame, obs.cam_idx, obs.uv_px, obs.label)
    write_observations(tmp_path / 'apart.csv', apart)
    err = _fails([*base, str(tmp_path / 'apart.csv'), '--wand-length', '250'], capsys, out)
    assert "camera(s) ['cam1'] share no wand frame" in err
    err = _fails(
        ['calibrate', '--out', str(out), '--static', str(files / 'static.csv'), '--fix', 'pose'],
        capsys,
        out,
    )
    assert '--fix needs --initial' in err


def test_wand_only_validation_uses_the_runs_settings(
    files: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """--rematch's still-blob rule, --gates and --rate reach the wand-only start and the
    validation takes, as they do in calibrate --static --wand (#15: the validation took
    the defaults)."""
    import mocap_calib.core.pipeline as pipeline
    import mocap_calib.core.wand.calibrate as wand_calibrate

    seen: dict[str, object] = {}
    stage, start = pipeline.validation_stage, wand_calibrate.calibrate_wand_only

    def validation_stage(*args: object, **kw: object) -> object:
        seen['validation'] = args[2]
        return stage(*args, **kw)  # type: ignore[arg-type]

    def calibrate_wand_only(*args: object, **kw: object) -> object:
        seen['start'] = kw['config']
        return start(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(pipeline, 'validation_stage', validation_stage)
    monkeypatch.setattr(wand_calibrate, 'calibrate_wand_only', calibrate_wand_only)
    out = tmp_path / 'cal'
    code = main(
        [
            'calibrate', '--wand', str(files / 'wand.csv'), '--wand-length', str(L_MM),
            '--validate', f'{files / "val390.csv"}:390', '--out', str(out), '--report', 'none',
            '--rematch', 'static_share=0.5,static_radius_px=2', '--gates', 'length_tol=0.3',
            '--rate', '100',
        ]
    )  # fmt: skip
    assert code == 0
    config = seen['validation']
    assert isinstance(config, pipeline.PipelineConfig)
    assert (config.rematch.static_share, config.rematch.static_radius_px) == (0.5, 2.0)
    assert config.match_gates is not None and config.match_gates.length_tol == 0.3
    assert config.rate_hz == 100.0
    first = seen['start']
    assert isinstance(first, wand_calibrate.WandOnlyConfig)
    assert (first.static_share, first.static_radius_px) == (0.5, 2.0)
    data = yaml.safe_load((out / 'calibration.yaml').read_text())
    assert data['validation'][0]['mean_mm'] < 1.0
