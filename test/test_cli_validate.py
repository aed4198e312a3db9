"""mocap-calib validate / experiments / report: happy paths and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mocap_calib.cli import main

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / 'bags' / 'paper4_session'
IMAGE_BAG = ROOT / 'bags' / 'paper4_images'
SEED = 5  # named seed of the simulated CSV session


@pytest.fixture(scope='module')
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp('sim')
    args = [
        'simulate',
        '--out',
        str(out),
        '--seed',
        str(SEED),
        '--static-frames',
        '5',
        '--wand-frames',
        '120',
        '--validation-frames',
        '60',
    ]
    assert main(args) == 0
    return out


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


def test_validate_csv_happy_path(
    sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / 'v.json'
    rig = sim / 'truth' / 'calibration.yaml'
    argv = [
        'validate',
        '--rig',
        str(rig),
        '--observations',
        str(sim / 'val390.csv'),
        '--wand-length',
        '390',
        '--json',
        str(out),
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert 'val390' in text and 'reprojection RMS per camera' in text
    assert 'rejected frames:' in text and 'cam0' in text
    doc = json.loads(out.read_text())
    for key in ('mean_mm', 'sd_mm', 'min_mm', 'max_mm', 'frames', 'rejected_frames'):
        assert key in doc
    assert doc['frames'] == 60 and 0 <= doc['rejected_frames'] < 10
    assert doc['mean_mm'] < 1.5  # the true rig: the noise floor
    assert doc['min_mm'] <= doc['mean_mm'] <= doc['max_mm']
    assert doc['takes'][0]['wand_length_mm'] == 390.0


def test_validate_bag_takes_lengths_from_the_records(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / 'v.json'
    argv = [
        'validate',
        '--rig',
        str(BAG / 'truth' / 'calibration.yaml'),
        '--bag',
        str(BAG),
        '--json',
        str(out),
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert 'val390' in text and 'val500' in text and 'all takes' in text
    doc = json.loads(out.read_text())
    assert [t['wand_length_mm'] for t in doc['takes']] == [390.0, 500.0]
    assert doc['frames'] == 2000
    assert doc['mean_mm'] < 1.5
    # BAG as a positional argument, as `calibrate BAG`: the same figures
    positional = tmp_path / 'p.json'
    assert (
        main(
            [
                'validate',
                '--rig',
                str(BAG / 'truth' / 'calibration.yaml'),
                str(BAG),
                '--json',
                str(positional),
            ]
        )
        == 0
    )
    assert {k: v for k, v in json.loads(positional.read_text()).items() if k != 'source'} == {
        k: v for k, v in doc.items() if k != 'source'
    }


@pytest.mark.parametrize(
    ('extra', 'needles'),
    [
        (['--wand-length', '0'], ('--wand-length must be in (0, 10000) mm',)),
        ([], ('--observations needs --wand-length',)),
    ],
)
def test_validate_bad_options(
    sim: Path, capsys: pytest.CaptureFixture[str], extra: list[str], needles: tuple[str, ...]
) -> None:
    argv = [
        'validate',
        '--rig',
        str(sim / 'truth' / 'calibration.yaml'),
        '--observations',
        str(sim / 'val390.csv'),
        *extra,
    ]
    _one_line_error(capsys, argv, 'mocap-calib validate: error:', *needles)


def test_validate_missing_rig_and_csv(
    sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / 'nope.yaml'
    _one_line_error(
        capsys,
        [
            'validate',
            '--rig',
            str(missing),
            '--observations',
            str(sim / 'val390.csv'),
            '--wand-length',
            '390',
        ],
        str(missing),
        'cannot read',
    )
    missing_csv = tmp_path / 'nope.csv'
    _one_line_error(
        capsys,
        [
            'validate',
            '--rig',
            str(sim / 'truth' / 'calibration.yaml'),
            '--observations',
            str(missing_csv),
            '--wand-length',
            '390',
        ],
        str(missing_csv),
    )


def test_validate_camera_not_in_the_rig(
    sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = yaml.safe_load((sim / 'truth' / 'calibration.yaml').read_text())
    data['cameras'][3]['name'] = 'side'
    rig = tmp_path / 'calibration.yaml'
    rig.write_text(yaml.safe_dump(data))
    line = _one_line_error(
        capsys,
        [
            'validate',
            '--rig',
            str(rig),
            '--observations',
            str(sim / 'val390.csv'),
            '--wand-length',
            '390',
        ],
        str(sim / 'val390.csv'),
        'cam3',
    )
    assert 'Traceback' not in line
    # a bag whose cameras are not the rig's: names the bag and the take
    _one_line_error(
        capsys,
        ['validate', '--rig', str(rig), '--bag', str(BAG)],
        str(BAG),
        "take 'val390'",
        "'side'",
    )


def test_validate_bag_without_validation_takes(capsys: pytest.CaptureFixture[str]) -> None:
    _one_line_error(
        capsys,
        [
            'validate',
            '--rig',
            str(IMAGE_BAG / 'truth' / 'calibration.yaml'),
            '--bag',
            str(IMAGE_BAG),
        ],
        str(IMAGE_BAG),
        'no validation take',
        "'static'",
    )


def test_validate_error_is_one_line_without_traceback(sim: Path, tmp_path: Path) -> None:
    bad = tmp_path / 'val.csv'
    bad.write_text('frame,camera,u\n0,cam0,1\n')
    r = subprocess.run(
        [
            sys.executable,
            '-m',
            'mocap_calib.cli',
            'validate',
            '--rig',
            str(sim / 'truth' / 'calibration.yaml'),
            '--observations',
            str(bad),
            '--wand-length',
            '390',
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in r.stderr
    assert str(bad) in lines[0] and 'missing column' in lines[0]


def test_report_command(sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'cal'
    code = main(
        [
            'calibrate',
            '--static',
            str(sim / 'static.csv'),
            '--wand',
            str(sim / 'wand.csv'),
            '--validate',
            f'{sim / "val390.csv"}:390',
            '--out',
            str(out),
            '--report',
            'none',
        ]
    )
    assert code in (0, 3)  # a short wave may fail the coverage gate: then candidate/
    target = out if code == 0 else out / 'candidate'
    capsys.readouterr()
    assert main(['report', str(target)]) == 0
    assert str(target / 'report.html') in capsys.readouterr().out
    page = (target / 'report.html').read_text()
    assert page.count('data:image/png;base64,') >= 2
    assert (target / 'report_files' / 'camera_layout.png').stat().st_size > 1000
    _one_line_error(capsys, ['report', str(tmp_path / 'empty')], 'no calibration.yaml')


def test_experiments_quick(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'exp'
    assert main(['experiments', '--quick', '--out', str(out), '--seed', '3']) == 0
    text = capsys.readouterr().out
    for heading in (
        '## Table 1',
        '## Table 2',
        '## Table 3',
        '## Figure 4',
        'ANOVA',
        'post-hoc',
        'paper',
    ):
        assert heading in text
    assert 'seeds 3, 4' in text
    for name in ('experiments.md', 'experiments.json', 'sensitivity.png'):
        assert (out / name).stat().st_size > 0, name
    doc = json.loads((out / 'experiments.json').read_text())
    assert doc['config']['quick'] is True and doc['config']['trials'] == 2
    assert len(doc['table3']) == 2 and len(doc['sensitivity']) == 10
