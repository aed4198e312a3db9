"""Per-camera image sizes: given, for all, from the recording, or inferred (core.image_size)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.image_size import (
    check_inside,
    infer_image_size,
    parse_image_size_option,
    parse_size,
    resolve_image_sizes,
)
from mocap_calib.core.observations import Observations

NAMES = ('cam0', 'cam1', 'cam2')


def _obs(max_uv: list[tuple[float, float]]) -> Observations:
    uv = np.array([[1.0, 1.0]] * len(max_uv) + [list(m) for m in max_uv])
    cam = np.array(list(range(len(max_uv))) * 2)
    return Observations(NAMES, np.zeros(cam.size, np.int64), cam, uv, np.full(cam.size, -1))


def test_precedence_given_then_all_then_recording_then_inferred() -> None:
    obs = _obs([(1000, 700), (1270, 790), (900, 500)])
    r = resolve_image_sizes(
        NAMES,
        per_camera={'cam0': (640, 480)},
        observations=[obs],
        recording={'cam1': (1280, 1024)},
    )
    assert r.sizes_px == ((640, 480), (1280, 1024), (1024, 768))
    assert r.source == ('given', 'recording', 'inferred')
    assert 'image size of cam2 not given: 1024x768 inferred' in r.warning
    r = resolve_image_sizes(NAMES, per_camera={'cam0': (640, 480)}, every_camera=(1280, 800))
    assert r.sizes_px == ((640, 480), (1280, 800), (1280, 800)) and r.warning == ''


def test_inference_takes_the_smallest_common_size_holding_the_blobs() -> None:
    assert infer_image_size([_obs([(1270, 790)] * 3)], [0, 1, 2]) == (1280, 800)
    assert infer_image_size([_obs([(1270, 1000)] * 3)], [0, 1, 2]) == (1280, 1024)
    assert infer_image_size([_obs([(1983, 1522)] * 3)], [0, 1]) == (2048, 1536)
    with pytest.raises(ObservationError, match='beyond every common sensor size'):
        infer_image_size([_obs([(9000, 10)] * 3)], [0])
    with pytest.raises(ObservationError, match='the cameras have no observation'):
        infer_image_size([], [0])


def test_option_parsing_and_errors() -> None:
    assert parse_image_size_option('1280x800') == ((1280, 800), {})
    assert parse_image_size_option('cam0=1280x800, cam1=640X480') == (
        None,
        {'cam0': (1280, 800), 'cam1': (640, 480)},
    )
    with pytest.raises(ConfigError, match="--image-size: expected CAMERA=WIDTHxHEIGHT, got 'x'"):
        parse_image_size_option('cam0=1x1,x')
    with pytest.raises(ConfigError, match="--image-size: camera 'cam0' given twice"):
        parse_image_size_option('cam0=1x1,cam0=2x2')
    with pytest.raises(ConfigError, match="--image-size cam0: expected WIDTHxHEIGHT.*'12'"):
        parse_image_size_option('cam0=12')
    with pytest.raises(ConfigError, match='the size must be positive'):
        parse_size('0x10')
    with pytest.raises(ConfigError, match=r"image sizes given for \['cam9'\], which are not"):
        resolve_image_sizes(NAMES, per_camera={'cam9': (1, 1)})


def test_a_blob_outside_its_camera_is_refused_naming_camera_and_frame() -> None:
    obs = _obs([(1000, 700), (1270, 790), (900, 500)])
    check_inside(obs, [(1280, 1024)] * 3, source='bag: take wand')
    with pytest.raises(
        ObservationError,
        match=r"bag: take wand: camera 'cam1', frame 0: pixel \(1270, 790\) outside its "
        r'1280x720 image \(1 such blobs\)',
    ):
        check_inside(obs, [(1280, 1024), (1280, 720), (1280, 1024)], source='bag: take wand')
