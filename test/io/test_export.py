"""Exports (OpenCV YAML, anipose TOML, DLT) and the wide-CSV import: round trips.

The OpenCV and anipose files are read back with the readers their tools use
(``cv2.FileStorage``, ``tomllib``) and must project like the rig to 1e-9 px; the DLT
coefficients must reproduce the rig's linear projection in each pixel convention.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = pytest.importorskip('tomli')

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Camera, Rig, rotation_from_rvec
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.io.csvfiles import read_observations
from mocap_calib.io.export import (
    anipose_toml_text,
    dlt_coefficients,
    export_rig,
    opencv_yaml_text,
)
from mocap_calib.io.wide_csv import (
    from_opencv_px,
    read_wide_csv,
    to_opencv_px,
    wide_csv_text,
    write_wide_csv,
)
from mocap_calib.io.yamlfiles import write_calibration
from mocap_calib.lab.simulate import make_rig

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def rig() -> Rig:
    """The paper's 4-camera rig with distortion (skew 0, as every result has it)."""
    return make_rig('paper4', np.random.default_rng(3))


@pytest.fixture(scope='module')
def points_w_mm() -> np.ndarray:
    rng = np.random.default_rng(4)
    return rng.uniform([-200, 0, 0], [900, 800, 800], size=(200, 3))


def test_opencv_yaml_loads_with_filestorage_and_projects_like_the_rig(
    rig: Rig, points_w_mm: np.ndarray, tmp_path: Path
) -> None:
    path = export_rig(rig, 'opencv', tmp_path / 'rig.yaml')
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    assert fs.getNode('units').string() == 'mm'
    assert int(fs.getNode('camera_count').real()) == len(rig)
    cams = fs.getNode('cameras')
    assert cams.size() == len(rig)
    for i, cam in enumerate(rig.cameras):
        node = cams.at(i)
        assert node.getNode('name').string() == cam.name
        assert int(node.getNode('image_width').real()) == cam.width_px
        K = node.getNode('camera_matrix').mat()
        dist = node.getNode('distortion_coefficients').mat()
        rvec, tvec = node.getNode('rvec').mat(), node.getNode('tvec').mat()
        np.testing.assert_array_equal(node.getNode('rotation_matrix').mat(), cam.R_cw)
        np.testing.assert_array_equal(K, cam.K)
        uv, _ = cv2.projectPoints(points_w_mm, rvec, tvec, K, dist)
        np.testing.assert_allclose(uv.reshape(-1, 2), cam.project(points_w_mm), rtol=0,
                                   atol=1e-9)  # fmt: skip
        P = node.getNode('projection_matrix').mat()
        np.testing.assert_allclose(P, cam.projection, rtol=1e-15, atol=1e-9)
    fs.release()


def test_anipose_toml_loads_and_projects_like_the_rig(
    rig: Rig, points_w_mm: np.ndarray, tmp_path: Path
) -> None:
    path = export_rig(rig, 'anipose', tmp_path / 'calibration.toml')
    data = tomllib.loads(path.read_text(encoding='utf-8'))
    assert data['metadata']['units'] == 'mm'
    for i, cam in enumerate(rig.cameras):
        entry = data[f'cam_{i}']
        assert entry['name'] == cam.name
        assert entry['size'] == [cam.width_px, cam.height_px]
        K = np.array(entry['matrix'])
        dist = np.array(entry['distortions'])
        rvec, tvec = np.array(entry['rotation']), np.array(entry['translation'])
        # anipose's convention is world -> camera, as ours: x_cam = R(rvec) X + t
        np.testing.assert_allclose(cv2.Rodrigues(rvec)[0], cam.R_cw, atol=1e-14)
        np.testing.assert_allclose(tvec, cam.t_cw_mm, rtol=1e-15)
        uv, _ = cv2.projectPoints(points_w_mm, rvec, tvec, K, dist)
        np.testing.assert_allclose(uv.reshape(-1, 2), cam.project(points_w_mm), rtol=0,
                                   atol=1e-9)  # fmt: skip


def test_anipose_round_trip_keeps_skew_and_every_parameter(rig: Rig) -> None:
    cam0 = rig.cameras[0]
    K = np.array(cam0.K)
    K[0, 1] = 0.7
    skewed = rig.replace_camera(cam0.replace(K=K))
    data = tomllib.loads(anipose_toml_text(skewed))
    for i, cam in enumerate(skewed.cameras):
        e = data[f'cam_{i}']
        back = Camera(cam.name, *e['size'], K=np.array(e['matrix']), dist=e['distortions'],
                      R_cw=rotation_from_rvec(np.array(e['rotation'])),
                      t_cw_mm=e['translation'])  # fmt: skip
        np.testing.assert_array_equal(back.K, cam.K)
        np.testing.assert_array_equal(back.dist, cam.dist)
        np.testing.assert_allclose(back.R_cw, cam.R_cw, atol=1e-14)


def test_opencv_text_names_the_format(rig: Rig) -> None:
    text = opencv_yaml_text(rig)
    assert text.startswith('%YAML') and 'mocap_calib/opencv/1' in text


@pytest.mark.parametrize('origin', ['opencv', 'dltdv8', 'argus'])
def test_dlt_coefficients_reproduce_the_linear_projection(
    rig: Rig, points_w_mm: np.ndarray, origin: str
) -> None:
    L = dlt_coefficients(rig, origin=origin)
    assert L.shape == (len(rig), 11)
    X = points_w_mm
    for i, cam in enumerate(rig.cameras):
        den = L[i, 8] * X[:, 0] + L[i, 9] * X[:, 1] + L[i, 10] * X[:, 2] + 1.0
        u = (L[i, 0] * X[:, 0] + L[i, 1] * X[:, 1] + L[i, 2] * X[:, 2] + L[i, 3]) / den
        v = (L[i, 4] * X[:, 0] + L[i, 5] * X[:, 1] + L[i, 6] * X[:, 2] + L[i, 7]) / den
        ideal = cam.replace(dist=np.zeros(5)).project(X)  # DLT is linear: no distortion
        expected = from_opencv_px(ideal, origin, cam.height_px)
        np.testing.assert_allclose(np.column_stack([u, v]), expected, rtol=0, atol=1e-9)


def test_dlt_csv_has_11_rows_and_a_column_per_camera(rig: Rig, tmp_path: Path) -> None:
    path = export_rig(rig, 'dlt', tmp_path / 'dltCoefs.csv', origin='dltdv8')
    table = np.loadtxt(path, delimiter=',')
    assert table.shape == (11, len(rig))
    np.testing.assert_array_equal(table.T, dlt_coefficients(rig, origin='dltdv8'))


def test_export_refuses_unknown_format_and_origin_outside_dlt(rig: Rig, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="export format must be one of .* got 'csv'"):
        export_rig(rig, 'csv', tmp_path / 'x')
    with pytest.raises(ConfigError, match="origin 'argus' applies to the dlt format only"):
        export_rig(rig, 'anipose', tmp_path / 'x', origin='argus')
    with pytest.raises(ConfigError, match='pixel origin must be one of'):
        export_rig(rig, 'dlt', tmp_path / 'x', origin='matlab')
    # DLTdv, easyWand and argus do not count pixels as OpenCV does: never guessed
    with pytest.raises(ConfigError, match=r'dlt: name the pixel convention .* origin dltdv8'):
        export_rig(rig, 'dlt', tmp_path / 'x')
    assert not (tmp_path / 'x').exists()


def test_pixel_conventions_put_the_first_pixel_where_the_tools_do() -> None:
    top_left, bottom_left = np.array([[0.0, 0.0]]), np.array([[0.0, 1023.0]])
    np.testing.assert_array_equal(from_opencv_px(top_left, 'dltdv8'), [[1.0, 1.0]])
    np.testing.assert_array_equal(from_opencv_px(bottom_left, 'argus', 1024), [[1.0, 1.0]])
    np.testing.assert_array_equal(from_opencv_px(top_left, 'argus', 1024), [[1.0, 1024.0]])
    uv = np.array([[12.25, 700.5]])
    for origin in ('opencv', 'dltdv8', 'argus'):
        np.testing.assert_allclose(to_opencv_px(from_opencv_px(uv, origin, 1024), origin, 1024),
                                   uv, atol=1e-12)  # fmt: skip
    with pytest.raises(ConfigError, match='argus pixel convention .* needs the image height'):
        from_opencv_px(uv, 'argus')


def _labelled(rng: np.random.Generator, names: tuple[str, ...]) -> Observations:
    rows = []
    for f in range(5, 25):
        for c in range(len(names)):
            for p in range(2):
                if rng.random() < 0.2:
                    continue  # not seen
                rows.append((f, c, *rng.uniform([0, 0], [1279, 1023]), p))
    a = np.array(rows)
    return Observations(names, a[:, 0], a[:, 1], a[:, 2:4], a[:, 4])


@pytest.mark.parametrize('origin', ['opencv', 'dltdv8', 'argus'])
def test_wide_csv_round_trip(origin: str, tmp_path: Path) -> None:
    names = ('cam0', 'cam1', 'cam2')
    obs = _labelled(np.random.default_rng(5), names)
    path = tmp_path / 'wide.csv'
    write_wide_csv(path, obs, origin=origin, image_heights_px=[1024] * 3)
    header = path.read_text().splitlines()[0].split(',')
    assert header[:4] == ['pt1_cam1_X', 'pt1_cam1_Y', 'pt1_cam2_X', 'pt1_cam2_Y']
    back = read_wide_csv(path, camera_names=names, origin=origin, image_heights_px=[1024] * 3,
                         first_frame=5, labels=True)  # fmt: skip

    def key(o: Observations) -> list[tuple[int, int, int]]:
        return sorted(zip(o.frame.tolist(), o.cam_idx.tolist(), o.label.tolist(), strict=True))

    assert key(back) == key(obs)
    order_a = np.lexsort((obs.label, obs.cam_idx, obs.frame))
    order_b = np.lexsort((back.label, back.cam_idx, back.frame))
    np.testing.assert_allclose(back.uv_px[order_b], obs.uv_px[order_a], atol=1e-9)
    plain = read_wide_csv(path, camera_names=names, origin=origin, image_heights_px=[1024] * 3)
    assert np.all(plain.label == UNLABELLED) and plain.frame.min() == 0


def test_import_wide_cli_writes_the_long_form(tmp_path: Path) -> None:
    wide = tmp_path / 'wand_xypts.csv'
    wide.write_text(
        'pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y,pt2_cam1_X,pt2_cam1_Y,pt2_cam2_X,pt2_cam2_Y\n'
        '101,201,NaN,NaN,111,211,121,221\n'
        ',,31,41,1,1,1280,1024\n'
    )
    out = tmp_path / 'wand.csv'
    r = subprocess.run(
        [sys.executable, '-m', 'mocap_calib.cli', 'import-wide', str(wide), '--out', str(out),
         '--cameras', 'left', 'right', '--origin', 'argus', '--image-size', '1280x1024'],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert '6 blobs in 2 frames of 2 cameras (argus pixels -> OpenCV)' in r.stdout
    obs = read_observations(out, camera_names=['left', 'right'], image_sizes_px=[(1280, 1024)] * 2)
    assert obs.camera_names == ('left', 'right')
    first = obs.uv_px[(obs.frame == 0) & (obs.cam_idx == 0)]
    # argus: first pixel 1, v up from the bottom -> OpenCV (u - 1, H - v)
    np.testing.assert_array_equal(first, [[100.0, 823.0], [110.0, 813.0]])
    corners = obs.uv_px[(obs.frame == 1) & (obs.cam_idx == 1)]
    np.testing.assert_array_equal(sorted(map(tuple, corners)), [(30.0, 983.0), (1279.0, 0.0)])


def test_wide_csv_without_header_is_point_major(tmp_path: Path) -> None:
    path = tmp_path / 'paired.csv'
    path.write_text('1,2,3,4,5,6,7,8\n')
    obs = read_wide_csv(path, camera_names=['a', 'b'], origin='opencv', labels=True)
    got = sorted(zip(obs.label.tolist(), obs.cam_idx.tolist(), map(tuple, obs.uv_px.tolist()),
                     strict=True))  # fmt: skip
    assert got == [(0, 0, (1.0, 2.0)), (0, 1, (3.0, 4.0)), (1, 0, (5.0, 6.0)), (1, 1, (7.0, 8.0))]


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        ('pt1_cam1_X,pt1_cam1_Y\n1,\n', r'wide.csv:2: point 1 camera 1 .* only one of x and y'),
        ('pt1_cam1_X,pt1_cam1_Y\n1,abc\n', r'wide.csv:2: point 1 camera 1 y: expected a number'),
        ('pt1_cam3_X,pt1_cam3_Y\n1,2\n', r"column 'pt1_cam3_X' is camera 3, but only 2 camera"),
        ('pt1_cam1_X,frame\n1,2\n', r"wide.csv:1: header columns \['frame'\] are not ptN_camM"),
        ('1,2,3\n', r'wide.csv:1: 3 columns without a header; expected 2 x 2 cameras'),
        ('pt1_cam1_X,pt1_cam1_Y\n,\n', r'wide.csv: no points in any row'),
        ('pt1_cam1_X,pt1_cam1_Y\n1,2,3\n', r'wide.csv:2: 3 fields, expected 2'),
    ],
)
def test_wide_csv_errors_name_file_line_and_column(text: str, match: str, tmp_path: Path) -> None:
    path = tmp_path / 'wide.csv'
    path.write_text(text)
    with pytest.raises(ObservationError, match=match):
        read_wide_csv(path, camera_names=['a', 'b'], origin='dltdv8')


def test_wide_csv_text_needs_labels() -> None:
    obs = Observations(('a',), [0], [0], [[1.0, 2.0]], [UNLABELLED])
    with pytest.raises(ObservationError, match='needs every blob labelled'):
        wide_csv_text(obs, origin='opencv')


def test_export_cli_prints_the_units_and_the_dlt_caveat(rig: Rig, tmp_path: Path) -> None:
    rig_path = write_calibration(tmp_path / 'cal', rig)
    r = subprocess.run(
        [sys.executable, '-m', 'mocap_calib.cli', 'export', '--rig', str(rig_path), '--format',
         'dlt', '--out', str(tmp_path / 'dlt.csv'), '--origin', 'dltdv8'],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert '(units: mm)' in r.stdout and '11 rows x 4 columns' in r.stdout
    assert 'DLT is linear' in r.stderr
