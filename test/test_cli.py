"""The mocap-calib command: happy paths and one-line errors with no traceback."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mocap_calib.cli import main


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-m', 'mocap_calib.cli', *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def _error_lines(stderr: str) -> list[str]:
    """stderr without the progress stage lines (``calibrate: ...``)."""
    return [ln for ln in stderr.strip().splitlines() if not ln.startswith('calibrate: ')]


@pytest.fixture(scope='module')
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp('sim')
    assert (
        main(
            [
                'simulate',
                '--out',
                str(out),
                '--seed',
                '3',
                '--wand-frames',
                '50',
                '--validation-frames',
                '20',
            ]
        )
        == 0
    )
    return out


def test_unknown_method_is_named_before_what_it_needs(sim: Path, tmp_path: Path) -> None:
    r = _run('calibrate', '--static', str(sim / 'static.csv'), '--out', str(tmp_path / 'o'),
             '--method', 'foo')  # fmt: skip
    assert r.returncode == 1 and _error_lines(r.stderr) == [
        "mocap-calib calibrate: error: --method: unknown 'foo'; choose one of ['airls', "
        "'airls-projection', 'lm', 'sba', 'reproj-wand', '3d-wand', 'dlt'] (without --wand "
        'observations: dlt only)'
    ]
    r = _run('calibrate', '--static', str(sim / 'static.csv'), '--out', str(tmp_path / 'o'),
             '--method', 'lm')  # fmt: skip
    assert r.returncode == 1 and '--method lm needs --wand observations' in r.stderr


def test_failed_gates_say_what_to_do_per_camera(sim: Path, tmp_path: Path) -> None:
    # 50 wand frames are too few for every camera (samples, and coverage where it is gated)
    r = _run('calibrate', '--static', str(sim / 'static.csv'), '--wand', str(sim / 'wand.csv'),
             '--out', str(tmp_path / 'o'), '--report', 'none')  # fmt: skip
    assert r.returncode == 3, r.stderr
    after = r.stderr.split('what to do:\n', 1)[1].splitlines()
    advice = [line for line in after if line.startswith('  ')]
    cams = [line.split(':', 1)[0].strip() for line in advice]
    assert cams == sorted(cams) and set(cams) == {'cam0', 'cam1', 'cam2', 'cam3'}, advice
    for cam in ('cam0', 'cam1', 'cam2', 'cam3'):  # each camera is told where to wave
        assert any(line.strip().startswith(f'{cam}:') and 'wave the wand' in line
                   for line in advice), advice  # fmt: skip
    # stages, one line each (not a terminal): no bar, no redraw
    assert 'calibrate: refinement: airls on ' in r.stderr and '\r' not in r.stderr
    # a line at the end of each solver pass, not one per AIRLS reweighting iteration
    ends = [ln for ln in r.stderr.splitlines() if ln.startswith('calibrate: refinement 1: ')]
    assert len(ends) == 2, ends
    assert ends[0].startswith('calibrate: refinement 1: AIRLS ') and ' iterations  [' in ends[0]
    assert ends[1].startswith('calibrate: refinement 1: maximum-likelihood LM pass: ')
    assert not any('AIRLS 1/' in ln for ln in r.stderr.splitlines())


def test_rematch_settings_reach_the_pipeline(sim: Path, tmp_path: Path) -> None:
    args = ('calibrate', '--static', str(sim / 'static.csv'), '--wand', str(sim / 'wand.csv'),
            '--out', str(tmp_path / 'o'), '--report', 'none')  # fmt: skip
    r = _run(*args, '--rematch', 'max_passes=1,first_gate_px=25')
    assert r.returncode == 3, r.stderr  # 50 frames: the gates refuse, as without --rematch
    assert 're-matched with each refined rig (at most 1 passes)' in r.stderr
    errors = json.loads((tmp_path / 'o' / 'candidate' / 'errors.json').read_text())
    assert len(errors['matching']) == 2 and 'gates 25.00 px' in errors['matching'][0]
    r = _run(*args, '--rematch', 'max_pases=2')
    assert r.returncode == 1 and _error_lines(r.stderr) == [
        "mocap-calib calibrate: error: --rematch: rematch: unknown key 'max_pases' (did you "
        "mean 'max_passes'?); known: ['max_passes', 'factor', 'min_reprojection_gate_px', "
        "'min_length_gate_mm', 'first_length_gate', 'first_gate_px', 'static_share', "
        "'static_radius_px', 'min_kept', 'frame_pair_radius']"
    ]
    r = _run(*args, '--rematch', 'max_passes=0')
    assert r.returncode == 1 and 'rematch.max_passes must be an integer in [1, 20], got 0' in (
        r.stderr
    )


def test_static_calibration_command(sim: Path, tmp_path: Path) -> None:
    assert (
        main(
            [
                'calibrate',
                '--static',
                str(sim / 'static.csv'),
                '--out',
                str(tmp_path),
                '--method',
                'dlt',
                '--report',
                'none',
            ]
        )
        == 0
    )
    data = yaml.safe_load((tmp_path / 'calibration.yaml').read_text())
    assert [c['name'] for c in data['cameras']] == ['cam0', 'cam1', 'cam2', 'cam3']
    assert data['errors']['static_3d']['mean'] < 0.5
    assert (tmp_path / 'cam3.yaml').exists() and (tmp_path / 'errors.json').exists()


@pytest.mark.parametrize(
    ('csv_text', 'match'),
    [
        ('frame,camera,u\n0,cam0,1\n', 'missing column'),
        ('frame,camera,u,v\n0,cam0,a,1\n', 'u must be a number'),
        ('frame,camera,u,v\n0,cam0,nan,1\n', 'must be finite'),
    ],
)
def test_bad_csv_one_line_no_traceback(tmp_path: Path, csv_text: str, match: str) -> None:
    p = tmp_path / 'static.csv'
    p.write_text(csv_text)
    r = _run('calibrate', '--static', str(p), '--out', str(tmp_path / 'out'))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in r.stderr
    assert str(p) in lines[0] and match in lines[0]
    assert not (tmp_path / 'out').exists()


def test_camera_that_never_sees_the_frame(sim: Path, tmp_path: Path) -> None:
    rows = (sim / 'static.csv').read_text().splitlines()
    kept = [rows[0]] + [r for r in rows[1:] if r.split(',')[1] != 'cam2'] + ['0,cam2,5,5']
    p = tmp_path / 's.csv'
    p.write_text('\n'.join(kept) + '\n')
    r = _run('calibrate', '--static', str(p), '--out', str(tmp_path / 'out'))
    assert r.returncode == 1 and len(_error_lines(r.stderr)) == 1
    assert "camera 'cam2'" in r.stderr
    assert r.stderr.startswith('calibrate: static frame: labelling')  # the stage it was in


def test_too_few_labelled_markers(sim: Path, tmp_path: Path) -> None:
    p = tmp_path / 's.csv'
    p.write_text(
        'frame,camera,u,v,label\n' + ''.join(f'0,cam0,{10 * i},{7 * i},{i}\n' for i in range(5))
    )
    r = _run('calibrate', '--static', str(p), '--out', str(tmp_path / 'out'))
    assert r.returncode == 1 and "camera 'cam0': saw 5 labelled frame markers, need 6" in r.stderr


def test_bad_frame_file(sim: Path, tmp_path: Path) -> None:
    f = tmp_path / 'frame.yaml'
    f.write_text('markers_mm: [[0, 0, 0]]\nextra: 1\n')
    r = _run(
        'calibrate', '--static', str(sim / 'static.csv'), '--out', str(tmp_path), '--frame', str(f)
    )
    assert r.returncode == 1 and 'unknown keys' in r.stderr and str(f) in r.stderr


def test_match_command(sim: Path, tmp_path: Path) -> None:
    out = tmp_path / 'matched.csv'
    rig = str(sim / 'truth' / 'calibration.yaml')
    assert (
        main(
            [
                'match',
                '--rig',
                rig,
                '--observations',
                str(sim / 'wand.csv'),
                '--out',
                str(out),
                '--wand-length',
                '250.03',
            ]
        )
        == 0
    )
    lines = out.read_text().splitlines()
    assert lines[0] == 'frame,camera,u,v,marker,filled'
    rows = [line.split(',') for line in lines[1:]]
    assert {r[4] for r in rows} == {'0', '1'}  # two wand tracks
    assert sum(r[5] == '0' for r in rows) > 0.9 * (len(lines) - 1)
    bad = tmp_path / 'bad.csv'
    bad.write_text('frame,camera,u,v\n0,cam9,1,2\n')
    r = _run('match', '--rig', rig, '--observations', str(bad), '--out', str(out))
    assert r.returncode == 1 and "unknown camera 'cam9'" in r.stderr and 'bad.csv:2' in r.stderr


def test_detect_command(tmp_path: Path) -> None:
    bag = Path(__file__).resolve().parents[1] / 'bags' / 'paper4_images'
    out = tmp_path / 'obs.csv'
    assert main(['detect', str(bag), '--out', str(out), '--topics', '/mocap/cam0/image_raw']) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == 'frame,camera,u,v' and all(r.split(',')[1] == 'cam0' for r in lines[1:])
    r = _run('detect', str(tmp_path / 'missing'), '--out', str(out))
    assert r.returncode == 1 and 'missing' in r.stderr and len(r.stderr.strip().splitlines()) == 1
    tracked = tmp_path / 'tracked.csv'
    topics = ['--topics', '/mocap/cam0/image_raw']
    assert main(['detect', str(bag), '--out', str(tracked), '--mode', 'tracked', *topics]) == 0
    assert len(tracked.read_text().splitlines()) == len(lines)


def _wait_for_report(stdout: str) -> None:
    """Wait for the background report the command started (our child: main() ran here)."""
    m = re.search(r'drawn in the background, pid (\d+)', stdout)
    assert m is not None, stdout
    try:
        os.waitpid(int(m.group(1)), 0)
    except ChildProcessError:  # already reaped by subprocess's own clean-up
        pass


def test_calibrate_session_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The default --report background: the calibration is written before the command
    returns; the detached report process draws report.html, then archives the published
    calibration with its figures; -v prints the time of every stage."""
    bags = Path(__file__).resolve().parents[1] / 'bags'
    frame = Path(__file__).resolve().parents[1] / 'config' / 'three_axis_frame.yaml'
    out = tmp_path / 'a'
    argv = ['-v', 'calibrate', str(bags / 'paper4_session'), '--out', str(out)]
    assert main([*argv, '--method', 'lm', '--frame', str(frame)]) == 0
    printed = capsys.readouterr()
    data = yaml.safe_load((out / 'calibration.yaml').read_text())
    assert data['gates_passed'] and data['provenance']['bag'].endswith('paper4_session')
    assert {v['name'] for v in data['validation']} == {'val390', 'val500'}
    assert all(v['mean_mm'] < 0.7 for v in data['validation'])
    assert re.search(
        r'stages \(s\): imports [0-9.]+, read [0-9.]+, static [0-9.]+, matching [0-9.]+, '
        r'refinement [0-9.]+, validation [0-9.]+, write [0-9.]+, report \(background\) '
        r'[0-9.]+; total [0-9.]+',
        printed.err,
    ), printed.err
    _wait_for_report(printed.out)
    log = (out / 'report.log').read_text()
    assert f'report -> {out / "report.html"}' in log and 'archived ->' in log, log
    assert (out / 'report.html').read_text().count('data:image/png;base64,') >= 2
    (entry,) = (out / 'history').iterdir()
    assert (entry / 'calibration.yaml').is_file() and (entry / 'report.html').is_file()
    # --report none: no page, the calibration archived at once
    assert main([*argv, '--method', 'lm', '--report', 'none']) == 0
    assert 'report' not in capsys.readouterr().out
    assert len(list((out / 'history').iterdir())) == 2
    # The image bag goes through the detector; its 200 wand frames cover little of each
    # image: a warning, not a refusal (coverage is judged where the volume reaches).
    r = _run(
        'calibrate',
        str(bags / 'paper4_images'),
        '--source',
        'images',
        '--method',
        'lm',
        '--out',
        str(tmp_path / 'b'),
        '--report',
        'wait',
    )
    assert r.returncode == 0 and 'min_image_coverage' in r.stdout, r.stdout
    assert (tmp_path / 'b' / 'report.html').is_file()
    assert (tmp_path / 'b' / 'calibration.yaml').exists()
    both = _run(
        'calibrate', str(bags / 'paper4_session'), '--static', 'x.csv', '--out', str(tmp_path)
    )
    assert both.returncode == 1 and 'either a session BAG or --static' in both.stderr


def test_internal_error_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from mocap_calib.cli import app

    def broken(args: object) -> int:
        raise ValueError('boom')

    monkeypatch.setitem(app.COMMANDS, 'simulate', broken)
    assert main(['simulate', '--out', 'x']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'internal error: ValueError: boom' in err[0] and '-v' in err[0]
    with pytest.raises(ValueError, match='boom'):
        main(['-v', 'simulate', '--out', 'x'])


def test_make_bag_refuses_image_options_without_images(tmp_path: Path) -> None:
    out = _run('make-bag', str(tmp_path / 'bag'), '--saturated', '0.1', '--image-noise', '3')
    assert out.returncode == 1
    assert out.stderr.strip() == (
        'mocap-calib make-bag: error: --image-noise and --saturated shape the rendered '
        'images: add --images'
    )
    assert not (tmp_path / 'bag').exists()


def test_calibrate_with_refine_settings(sim: Path, tmp_path: Path) -> None:
    """--refine YAML reaches the optimiser (polish: false = the paper's AIRLS as it
    converged, so no maximum-likelihood step in the message); bad settings name the file."""
    common = ['calibrate', '--static', str(sim / 'static.csv'), '--wand', str(sim / 'wand.csv')]
    common += ['--report', 'none']
    plain = tmp_path / 'plain.yaml'
    plain.write_text('polish: false\n')
    # 50 wand frames: too few for the coverage gates, so the result is a candidate (exit 3)
    assert main([*common, '--out', str(tmp_path / 'a'), '--refine', str(plain)]) == 3
    assert main([*common, '--out', str(tmp_path / 'b')]) == 3
    a, b = (json.loads((tmp_path / d / 'candidate' / 'errors.json').read_text()) for d in 'ab')
    assert 'maximum-likelihood step' not in a['optimizer']['message']
    assert 'maximum-likelihood step' in b['optimizer']['message']
    bad = tmp_path / 'bad.yaml'
    bad.write_text('polish: maybe\n')
    r = _run(*common, '--out', str(tmp_path / 'c'), '--refine', str(bad))
    assert r.returncode == 1
    assert r.stderr.strip() == (
        f"mocap-calib calibrate: error: {bad}: refine.polish must be true or false, got 'maybe'"
    )
