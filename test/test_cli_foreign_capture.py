"""A capture our simulator did not make, through the whole user path of issue 14.

An independent generator (nothing of ``mocap_calib.lab``): cameras placed by position and
look-at point in a Z-up room in centimetres (lens focal length in mm over the pixel
pitch, principal point off centre, two-term radial distortion applied by its own code),
a wand of 25.003 cm swept on a Lissajous path while its direction tumbles on other
periods, 2 % dropout, 1 % ghosts, a static reflection in one camera, and written as
another tool writes it: a long-form CSV ``Frame,Camera,X,Y,Status`` with 1-based pixels,
camera names ``CamA``..., frames from 1 and ``Interpolated`` rows (filled by that tool,
wrong by a few pixels) beside the ``Raw`` ones. ``mocap-calib calibrate --wand`` reads it
with ``--columns``, ``--where Status=Raw`` and ``--origin matlab`` and calibrates from
the wand alone; the result is compared with the generator's cameras.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from mocap_calib.cli import main
from mocap_calib.core.geometry.camera import Camera, Rig
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.wand.world import similarity_to_points
from mocap_calib.io.yamlfiles import read_calibration

W, H = 1280, 800
WAND_CM = 25.003
VAL_CM = 40.0


class _Cam:
    """The generator's camera: centre C (cm), rotation world -> camera built from a
    look-at point in a Z-up world, focal from the lens (mm) and the pixel pitch (um)."""

    def __init__(
        self,
        name: str,
        centre: list[float],
        target: list[float],
        lens_mm: float,
        pitch_um: float,
        pp: tuple[float, float],
        k: tuple[float, float],
    ) -> None:
        self.name = name
        self.C = np.array(centre, dtype=float)
        fwd = np.array(target, dtype=float) - self.C
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        self.R = np.stack([right, down, fwd])
        self.f = lens_mm / (pitch_um * 1e-3)
        self.pp = pp
        self.k = k

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) cm -> (N, 2) px (0-based), (N,) visible."""
        Xc = (X - self.C) @ self.R.T
        z = Xc[:, 2]
        x, y = Xc[:, 0] / z, Xc[:, 1] / z
        r2 = x * x + y * y
        g = 1.0 + self.k[0] * r2 + self.k[1] * r2 * r2
        u = self.f * x * g + self.pp[0]
        v = self.f * y * g + self.pp[1]
        ok = (z > 10.0) & (u > 3) & (u < W - 4) & (v > 3) & (v < H - 4)
        return np.column_stack([u, v]), ok

    def as_camera(self) -> Camera:
        """The same camera in mocap_calib's model (for the comparison only)."""
        K = np.array([[self.f, 0.0, self.pp[0]], [0.0, self.f, self.pp[1]], [0.0, 0.0, 1.0]])
        return Camera(self.name, W, H, K, np.array([self.k[0], self.k[1], 0.0, 0.0, 0.0]),
                      self.R, -self.R @ self.C)  # fmt: skip


def _cameras() -> list[_Cam]:
    return [
        _Cam('CamA', [260, -210, 240], [0, 0, 100], 8.0, 4.8, (641.3, 398.2), (-0.11, 0.02)),
        _Cam('CamB', [-250, -200, 230], [10, 0, 90], 8.0, 4.8, (636.0, 404.5), (-0.09, 0.01)),
        _Cam('CamC', [-240, 220, 250], [0, 10, 100], 6.0, 4.8, (645.7, 396.1), (-0.14, 0.03)),
        _Cam('CamD', [250, 230, 245], [0, 0, 110], 8.0, 4.8, (638.9, 401.0), (-0.10, 0.02)),
    ]


def _wand(n: int, length: float, rng: np.random.Generator, phase: float) -> np.ndarray:
    """(n, 2, 3) cm: the ends of a wand swept on a Lissajous path, tumbling."""
    t = np.arange(n) / 30.0
    centre = np.column_stack([
        110 * np.sin(2 * np.pi * t / 23.0 + phase),
        85 * np.sin(2 * np.pi * t / 17.0 + 2 * phase),
        100 + 55 * np.sin(2 * np.pi * t / 11.0),
    ])  # fmt: skip
    theta = np.pi / 2 + 1.2 * np.sin(2 * np.pi * t / 7.3 + phase)  # polar angle
    psi = 2 * np.pi * t / 5.1 + rng.normal(0, 0.02, n).cumsum()  # azimuth, jittered
    d = np.column_stack([np.sin(theta) * np.cos(psi), np.sin(theta) * np.sin(psi),
                         np.cos(theta)])  # fmt: skip
    return np.stack([centre - 0.5 * length * d, centre + 0.5 * length * d], axis=1)


def _write_foreign(path: Path, cams: list[_Cam], ends: np.ndarray,
                   rng: np.random.Generator) -> None:  # fmt: skip
    """The other tool's CSV: 1-based pixels and frames, Raw and Interpolated rows."""
    reflection = np.array([900.0, 150.0])
    with path.open('w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['Frame', 'Camera', 'X', 'Y', 'Status'])
        for f in range(ends.shape[0]):
            for cam in cams:
                uv, ok = cam.project(ends[f])
                rows = [uv[k] + rng.normal(0, 0.1, 2) for k in range(2)
                        if ok[k] and rng.random() > 0.02]  # fmt: skip
                if rng.random() < 0.01:
                    rows.append(rng.uniform([0, 0], [W - 1, H - 1]))
                if cam.name == 'CamB':
                    rows.append(reflection + rng.normal(0, 0.05, 2))
                for p in rows:
                    w.writerow([f + 1, cam.name, f'{p[0] + 1:.4f}', f'{p[1] + 1:.4f}', 'Raw'])
                if rng.random() < 0.05 and rows:  # the tool's gap filling: not observations
                    p = rows[0] + rng.normal(0, 3.0, 2)
                    w.writerow([f + 1, cam.name, f'{p[0] + 1:.4f}', f'{p[1] + 1:.4f}',
                                'Interpolated'])  # fmt: skip


def _length_error(rig: Rig, cams: list[_Cam], ends: np.ndarray, length: float) -> float:
    """Mean |length error| of the generator's wand triangulated by ``rig`` (noise-free
    pixels of the ends both seen by >= 2 cameras), in the rig's unit (cm)."""
    uv = np.zeros((ends.shape[0] * 2, len(cams), 2))
    mask = np.zeros((ends.shape[0] * 2, len(cams)), dtype=bool)
    for c, cam in enumerate(cams):
        p, ok = cam.project(ends.reshape(-1, 3))
        uv[:, c], mask[:, c] = p, ok
    X, good = triangulate(rig.cameras, uv, mask)
    both = good.reshape(-1, 2).all(axis=1)
    X = X.reshape(-1, 2, 3)[both]
    return float(np.mean(np.abs(np.linalg.norm(X[:, 1] - X[:, 0], axis=1) - length)))


def test_a_foreign_capture_in_cm_calibrates_from_the_wand_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(2024)
    cams = _cameras()
    ends = _wand(1200, WAND_CM, rng, 0.0)
    val = _wand(400, VAL_CM, rng, 1.3)
    _write_foreign(tmp_path / 'foreign.csv', cams, ends, rng)
    _write_foreign(tmp_path / 'val40.csv', cams, val, rng)
    text = (tmp_path / 'foreign.csv').read_text()
    assert 'Interpolated' in text and text.startswith('Frame,Camera,X,Y,Status')
    out = tmp_path / 'cal'
    code = main([
        'calibrate', '--wand', str(tmp_path / 'foreign.csv'),
        '--columns', 'frame=Frame,camera=Camera,u=X,v=Y', '--where', 'Status=Raw',
        '--origin', 'matlab', '--wand-length', str(WAND_CM), '--image-size', f'{W}x{H}',
        '--validate', f'{tmp_path / "val40.csv"}:{VAL_CM}', '--out', str(out),
        '--report', 'none', '--unit', 'cm',
    ])  # fmt: skip
    printed = capsys.readouterr()
    assert code == 0, printed.err
    rig = read_calibration(out / 'calibration.yaml')
    assert rig.names == ('CamA', 'CamB', 'CamC', 'CamD')
    assert all((c.width_px, c.height_px) == (W, H) for c in rig.cameras)
    cal = yaml.safe_load((out / 'calibration.yaml').read_text())
    assert cal['world_frame']['camera'] == 'CamA' and cal['gates_passed'] is True
    # the millimetre gates judged in cm (5 mm = 0.5 cm), the figures labelled cm
    gates = json.loads((out / 'errors.json').read_text())['gates']
    limits = {g['name']: g['limit'] for g in gates['results']}
    assert gates['unit'] == 'cm'
    assert limits['max_wand_sd_mm'] == pytest.approx(0.5)
    assert limits['max_wand_bias_mm'] == pytest.approx(0.05)
    assert re.search(r'val40 +40\.0 cm ', printed.out), printed.out
    # the summary's error statistics too (the core labels its lengths mm), and errors.json's
    assert re.search(r'wand_length_mm +mean \S+ cm ', printed.out), printed.out
    assert not [line for line in printed.out.splitlines() if ' mean ' in line and ' mm ' in line]
    after = json.loads((out / 'errors.json').read_text())['after']
    assert after['wand_length_mm']['unit'] == 'cm'
    # calibration.yaml says its unit; a tool taking the rig in another unit is refused
    assert cal['units'] == 'cm'
    val_args = ['validate', '--rig', str(out / 'calibration.yaml'), '--observations',
                str(tmp_path / 'val40.csv'), '--columns', 'frame=Frame,camera=Camera,u=X,v=Y',
                '--where', 'Status=Raw', '--origin', 'matlab',
                '--wand-length', str(VAL_CM)]  # fmt: skip
    assert main(val_args) == 1
    refused = capsys.readouterr().err
    assert 'the rig is in cm (its units), the capture in mm (--unit): give --unit cm' in refused
    assert main([*val_args, '--unit', 'cm']) == 0, capsys.readouterr().err
    assert main(['export', '--rig', str(out / 'calibration.yaml'), '--format', 'opencv',
                 '--out', str(tmp_path / 'cv.yaml')]) == 0  # fmt: skip
    assert '(units: cm)' in capsys.readouterr().out
    assert 'units: cm' in (tmp_path / 'cv.yaml').read_text()
    truth = Rig(tuple(c.as_camera() for c in cams))
    # the rig against the generator's cameras, after the similarity of the camera centres
    src = np.array([c.center_w_mm for c in rig.cameras])
    dst = np.array([c.center_w_mm for c in truth.cameras])
    s, R, T = similarity_to_points(src, dst)
    centre_cm = np.linalg.norm((s * src @ R.T + T) - dst, axis=1)
    pairs = list(zip(rig.cameras, truth.cameras, strict=True))
    f_rel = np.array([c.K[0, 0] / t.K[0, 0] - 1 for c, t in pairs])
    pp_px = np.array([np.hypot(*(c.K[:2, 2] - t.K[:2, 2])) for c, t in pairs])
    err = _length_error(rig, cams, val, VAL_CM)
    floor_wand = _length_error(truth, cams, val, VAL_CM)
    score = float(re.search(r'wand score \(easyWand: 100 SD / mean length\) ([0-9.]+)',
                            printed.out).group(1))  # type: ignore[union-attr]  # fmt: skip
    val_line = next(line for line in printed.out.splitlines() if 'val40' in line)
    print(
        f'\nforeign capture (cm): scale {s:.5f}, camera centres within {centre_cm.max():.3f} '
        f'cm, |f/f_true - 1| <= {np.abs(f_rel).max():.4f}, principal point within '
        f'{pp_px.max():.2f} px; noise-free 40 cm wand: mean |error| {err:.4f} cm '
        f'(true cameras {floor_wand:.2e}); wand score {score:.4f}; {val_line.strip()}'
    )
    assert abs(s - 1.0) < 5e-3
    assert centre_cm.max() < 2.0
    assert np.abs(f_rel).max() < 0.01
    assert err < 0.05  # 0.5 mm on a 40 cm wand, never seen by the calibration
    assert score < 0.2


def test_a_wrong_wand_length_is_refused_by_the_validation_take(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """#15: the validation takes are gates in a wand-only calibration too. The wand said
    1 % too long scales the whole rig 1 %: every gate of the wand passes (it is
    self-consistent), only the 40 cm validation wand, 0.4 cm off, shows it."""
    rng = np.random.default_rng(2025)
    cams = _cameras()
    _write_foreign(tmp_path / 'wand.csv', cams, _wand(600, WAND_CM, rng, 0.0), rng)
    _write_foreign(tmp_path / 'val40.csv', cams, _wand(300, VAL_CM, rng, 1.3), rng)
    common = ['calibrate', '--wand', str(tmp_path / 'wand.csv'),
              '--columns', 'frame=Frame,camera=Camera,u=X,v=Y', '--where', 'Status=Raw',
              '--origin', 'matlab', '--image-size', f'{W}x{H}', '--report', 'none',
              '--unit', 'cm', '--validate', f'{tmp_path / "val40.csv"}:{VAL_CM}']  # fmt: skip
    assert (
        main([*common, '--wand-length', str(WAND_CM * 1.01), '--out', str(tmp_path / 'bad')]) == 3
    )
    printed = capsys.readouterr()
    assert "take 'val40': max_validation_bias_ratio" in printed.out, printed.out
    assert 'not published' in printed.err
    assert not (tmp_path / 'bad' / 'calibration.yaml').exists()
    gates = json.loads((tmp_path / 'bad' / 'candidate' / 'errors.json').read_text())['gates']
    failed = {(g['name'], g['take']) for g in gates['results'] if not g['passed']}
    assert failed == {
        ('max_validation_error_ratio', 'val40'),
        ('max_validation_bias_ratio', 'val40'),
    }
    assert gates['outlier_count'] >= 0 and 'outlier_frames' in gates  # as a static run's
    # the right length: the same take passes its gates and the rig is published
    assert main([*common, '--wand-length', str(WAND_CM), '--out', str(tmp_path / 'good')]) == 0
    gates = json.loads((tmp_path / 'good' / 'errors.json').read_text())['gates']
    takes = {g['name']: g['value'] for g in gates['results'] if g.get('take') == 'val40'}
    assert takes['max_validation_error_ratio'] < 3.0 and takes['max_validation_bias_ratio'] < 1.0


def test_a_capture_in_metres_shows_its_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A capture in metres (the same pixels, the lengths told in m): the printed errors
    were '0.000 m' everywhere (three decimals of a metre), and the world frame said mm."""
    rng = np.random.default_rng(2026)
    cams = _cameras()
    _write_foreign(tmp_path / 'wand.csv', cams, _wand(500, WAND_CM, rng, 0.0), rng)
    _write_foreign(tmp_path / 'val40.csv', cams, _wand(200, VAL_CM, rng, 1.3), rng)
    layout = ['--columns', 'frame=Frame,camera=Camera,u=X,v=Y', '--where', 'Status=Raw',
              '--origin', 'matlab', '--unit', 'm']  # fmt: skip
    code = main(['calibrate', '--wand', str(tmp_path / 'wand.csv'), *layout,
                 '--image-size', f'{W}x{H}', '--report', 'none', '--wand-length',
                 str(WAND_CM / 100), '--validate', f'{tmp_path / "val40.csv"}:{VAL_CM / 100}',
                 '--out', str(tmp_path / 'cal')])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    assert re.search(r'world frame: .*origin at its centre\), m$', out, re.M), out
    mean = re.search(r'wand_length_mm +mean (\S+) m ', out)
    assert mean is not None and float(mean.group(1)) > 0, out  # 0.0000xx m, not 0.000
    val = re.search(r'val40 +0\.400 m +(\S+) ', out)
    assert val is not None and 1e-5 < float(val.group(1)) < 5e-3, out
    code = main(['validate', '--rig', str(tmp_path / 'cal' / 'calibration.yaml'),
                 '--observations', str(tmp_path / 'val40.csv'), *layout,
                 '--wand-length', str(VAL_CM / 100)])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    row = re.search(r'^ +val40 +0\.4 +(\S+) ', out, re.M)
    assert row is not None and float(row.group(1)) > 0, out
