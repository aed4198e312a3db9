"""Other people's captures through the CLI: static targets, units, image sizes, foreign CSVs.

Issue #14 deliverables 3-7 as a user meets them: ``calibrate`` of a static target without
a wand length, ``--columns`` / ``--where`` / ``--origin matlab``, ``--cameras`` and
``--image-size CAM=WxH``, ``match`` / ``validate`` gates in wand lengths, and ``export``'s
skew warning; bad input exits 1 naming the file, line, camera and frame, writing nothing.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from mocap_calib.cli import main
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.io.csvfiles import read_observations, write_observations
from mocap_calib.io.yamlfiles import read_calibration, write_calibration
from mocap_calib.lab.sim_target import simulate_static_target, stepped_plate

SEED = 7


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
                str(SEED),
                '--static-frames',
                '5',
                '--wand-frames',
                '150',
                '--validation-frames',
                '60',
            ]
        )
        == 0
    )
    return out


@pytest.fixture(scope='module')
def target(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 100-point stepped plate seen by 2 cameras (50 degrees), its YAML and its CSV."""
    out = tmp_path_factory.mktemp('target')
    plate = stepped_plate(10, 10)
    s = simulate_static_target(np.random.default_rng(3), target=plate, cameras=2, fov_deg=50.0)
    (out / 'target.yaml').write_text(
        yaml.safe_dump({'name': 'plate', 'markers_mm': plate.markers_w_mm.tolist()})
    )
    write_observations(out / 'target.csv', s.observations)
    write_calibration(out / 'truth', s.truth)
    return out


def _foreign(src: Path, dst: Path, *, one_based: bool) -> None:
    """Our CSV rewritten as another tool's: other names, a status column, extra rows."""
    rows = list(csv.DictReader(src.open()))
    with dst.open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['Camera', 'Frame', 'X', 'Y', 'Status'])
        for i, r in enumerate(rows):
            off = 1.0 if one_based else 0.0
            u, v = float(r['u']) + off, float(r['v']) + off
            w.writerow([r['camera'], r['frame'], repr(u), repr(v), 'Raw'])
            if i % 7 == 0:  # an interpolated row the other tool marks
                w.writerow([r['camera'], r['frame'], '5.0', '5.0', 'Interpolated'])


def test_a_static_target_calibrates_without_a_wand_length(
    target: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / 'cal'
    code = main(
        [
            'calibrate',
            '--static',
            str(target / 'target.csv'),
            '--frame',
            str(target / 'target.yaml'),
            '--image-size',
            '1280x1024',
            '--out',
            str(out),
            '--report',
            'none',
        ]
    )
    text = capsys.readouterr().out
    assert code == 0, text
    assert 'nonlinear resection' in text and 'cross-validated' in text
    rig = read_calibration(out / 'calibration.yaml')
    truth = read_calibration(target / 'truth' / 'calibration.yaml')
    for cam, true in zip(rig.cameras, truth.cameras, strict=True):
        assert cam.K[0, 1] == 0.0
        assert abs(cam.K[0, 0] - true.K[0, 0]) < 0.01 * true.K[0, 0]
        assert np.linalg.norm(cam.center_w_mm - true.center_w_mm) < 5.0
    # the DLT alone: the same target, --static-refine-points 0, keeps the skew and says so
    dlt = tmp_path / 'dlt'
    assert (
        main(
            [
                'calibrate',
                '--static',
                str(target / 'target.csv'),
                '--frame',
                str(target / 'target.yaml'),
                '--image-size',
                '1280x1024',
                '--out',
                str(dlt),
                '--static-refine-points',
                '0',
                '--report',
                'none',
            ]
        )
        == 0
    )
    assert 'nonlinear resection' not in capsys.readouterr().out
    assert read_calibration(dlt / 'calibration.yaml').cameras[0].K[0, 1] != 0.0
    # export of the DLT rig warns with the cost of the skew; of the refined one, it does not
    assert (
        main(
            [
                'export',
                '--rig',
                str(dlt / 'calibration.yaml'),
                '--format',
                'opencv',
                '--out',
                str(tmp_path / 'cv.yaml'),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert 'have a skew, which OpenCV ignores' in err and 'px over the image' in err
    assert (
        main(
            [
                'export',
                '--rig',
                str(out / 'calibration.yaml'),
                '--format',
                'anipose',
                '--out',
                str(tmp_path / 'a.toml'),
            ]
        )
        == 0
    )
    assert 'skew' not in capsys.readouterr().err


def test_too_few_or_coplanar_target_points_are_refused_and_nothing_written(
    target: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    obs = read_observations(target / 'target.csv')
    plate = stepped_plate(10, 10)
    flat = (plate.markers_w_mm[obs.label][:, 2] == 0.0) | (obs.cam_idx == 0)
    write_observations(tmp_path / 'flat.csv', obs.take(flat))
    out = tmp_path / 'out'
    code = main(
        [
            'calibrate',
            '--static',
            str(tmp_path / 'flat.csv'),
            '--frame',
            str(target / 'target.yaml'),
            '--image-size',
            '1280x1024',
            '--out',
            str(out),
        ]
    )
    assert code == 1
    assert (
        "camera 'cam1': the 30 static-object points it saw are coplanar" in capsys.readouterr().err
    )
    few = (obs.cam_idx == 0) | (obs.label < 5)
    write_observations(tmp_path / 'few.csv', obs.take(few))
    code = main(
        [
            'calibrate',
            '--static',
            str(tmp_path / 'few.csv'),
            '--frame',
            str(target / 'target.yaml'),
            '--image-size',
            '1280x1024',
            '--out',
            str(out),
        ]
    )
    assert code == 1
    assert "camera 'cam1': saw 5 labelled frame markers, need 6" in capsys.readouterr().err
    assert not out.exists()


def _rig_of(out: Path) -> Rig:
    """The published rig, or the candidate of a run whose gates failed (few frames here)."""
    path = out / 'calibration.yaml'
    return read_calibration(path if path.exists() else out / 'candidate' / 'calibration.yaml')


def test_a_foreign_csv_calibrates_like_ours(
    sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for name in ('static', 'wand'):
        _foreign(sim / f'{name}.csv', tmp_path / f'{name}.csv', one_based=True)
    common = ['--cameras', str(sim / 'cameras.yaml'), '--method', 'lm', '--report', 'none']
    assert main(
        [
            'calibrate',
            '--static',
            str(sim / 'static.csv'),
            '--wand',
            str(sim / 'wand.csv'),
            '--out',
            str(tmp_path / 'ours'),
            *common,
        ]
    ) in (0, 3)
    assert main(
        [
            'calibrate',
            '--static',
            str(tmp_path / 'static.csv'),
            '--wand',
            str(tmp_path / 'wand.csv'),
            '--out',
            str(tmp_path / 'theirs'),
            *common,
            '--columns',
            'frame=Frame,camera=Camera,u=X,v=Y',
            '--where',
            'Status=Raw',
            '--origin',
            'matlab',
        ]
    ) in (0, 3)
    ours, theirs = (_rig_of(tmp_path / name) for name in ('ours', 'theirs'))
    for a, b in zip(ours.cameras, theirs.cameras, strict=True):
        np.testing.assert_allclose(a.K, b.K, rtol=1e-6)  # u + 1 - 1 rounds in the last bit
        np.testing.assert_allclose(a.t_cw_mm, b.t_cw_mm, rtol=1e-6, atol=1e-6)
    # read as ours, the foreign file names what is missing and how to map it
    capsys.readouterr()
    assert (
        main(['calibrate', '--static', str(tmp_path / 'static.csv'), '--out', str(tmp_path / 'x')])
        == 1
    )
    assert 'map other names with --columns' in capsys.readouterr().err


def test_image_sizes_per_camera_and_out_of_image_blobs(
    sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / 'o'
    code = main(
        [
            'calibrate',
            '--static',
            str(sim / 'static.csv'),
            '--wand',
            str(sim / 'wand.csv'),
            '--image-size',
            'cam1=1280x640',
            '--out',
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert code == 1 and not out.exists()
    assert re.search(
        r"static.csv:\d+: pixel \(.*\) outside the 1280x640 image of camera 'cam1' "
        r'\(frame \d+\)',
        err,
    )
    assert (
        main(
            [
                'calibrate',
                '--static',
                str(sim / 'static.csv'),
                '--image-size',
                'cam9=1x1',
                '--out',
                str(out),
            ]
        )
        == 1
    )
    assert "--image-size names ['cam9'], which are not cameras" in capsys.readouterr().err
    # without any size: inferred from the blobs, with a warning naming the cameras
    assert (
        main(
            [
                'calibrate',
                '--static',
                str(sim / 'static.csv'),
                '--wand',
                str(sim / 'wand.csv'),
                '--out',
                str(out),
                '--method',
                'dlt',
                '--report',
                'none',
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert 'image size of cam0, cam1, cam2, cam3 not given' in err and 'inferred' in err
    # a cameras file sizes every camera, and calibration.yaml / camera_info carry them
    cams = tmp_path / 'cams.yaml'
    cams.write_text(
        'cameras:\n'
        + ''.join(
            f'  - {{name: cam{i}, width: 1280, height: {1024 if i else 1088}}}\n' for i in range(4)
        )
    )
    assert (
        main(
            [
                'calibrate',
                '--static',
                str(sim / 'static.csv'),
                '--out',
                str(tmp_path / 'c'),
                '--cameras',
                str(cams),
                '--report',
                'none',
            ]
        )
        == 0
    )
    assert 'inferred' not in capsys.readouterr().err
    rig = read_calibration(tmp_path / 'c' / 'calibration.yaml')
    assert [c.height_px for c in rig.cameras] == [1088, 1024, 1024, 1024]


def _scaled_rig(path: Path, s: float, out: Path) -> Path:
    rig = read_calibration(path)
    write_calibration(out, Rig(tuple(c.replace(t_cw_mm=c.t_cw_mm * s) for c in rig.cameras)))
    return out / 'calibration.yaml'


def test_match_in_any_unit_gives_the_same_matches(
    sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    texts = []
    for s in (0.01, 1.0, 100.0):
        rig = _scaled_rig(sim / 'truth' / 'calibration.yaml', s, tmp_path / f'rig{s}')
        out = tmp_path / f'm{s}.csv'
        assert (
            main(
                [
                    'match',
                    '--rig',
                    str(rig),
                    '--observations',
                    str(sim / 'wand.csv'),
                    '--wand-length',
                    repr(250.03 * s),
                    '--out',
                    str(out),
                ]
            )
            == 0
        )
        texts.append(list(csv.reader(out.open())))
    # the same rows: frame, camera, marker, filled equal; u, v equal (measured) or, for
    # gap-filled predictions projected through the scaled rigs, equal to rounding
    assert len(texts[0]) == len(texts[1]) == len(texts[2]) > 200
    for rows in (texts[0], texts[2]):
        for a, b in zip(rows[1:], texts[1][1:], strict=True):
            assert (a[0], a[1], a[4], a[5]) == (b[0], b[1], b[4], b[5])
            assert np.allclose([float(a[2]), float(a[3])], [float(b[2]), float(b[3])], atol=1e-6)
    assert (
        main(
            [
                'match',
                '--rig',
                str(sim / 'truth' / 'calibration.yaml'),
                '--observations',
                str(sim / 'wand.csv'),
                '--gates',
                'track=3',
                '--out',
                str(tmp_path / 'x.csv'),
            ]
        )
        == 1
    )
    assert "--gates: unknown gates ['track']" in capsys.readouterr().err
    assert (
        main(
            [
                'validate',
                '--rig',
                str(sim / 'truth' / 'calibration.yaml'),
                '--observations',
                str(sim / 'val390.csv'),
                '--wand-length',
                '390',
                '--gates',
                'length_tol=0.05',
                '--rate',
                '120',
            ]
        )
        == 0
    )
    assert (
        main(
            [
                'validate',
                '--rig',
                str(sim / 'truth' / 'calibration.yaml'),
                '--observations',
                str(sim / 'val390.csv'),
                '--wand-length',
                '390',
                '--rate',
                '0',
            ]
        )
        == 1
    )
    assert '--rate must be > 0 Hz, got 0.0' in capsys.readouterr().err
