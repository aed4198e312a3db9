"""Failed gates become advice per camera: why, and what to do."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.advice import (
    describe_regions,
    format_number,
    gate_advice,
    image_regions,
    wand_length_hint,
)
from mocap_calib.core.gates import GateResult
from mocap_calib.core.geometry.camera import Camera, Rig
from mocap_calib.core.pipeline import camera_alone_moved
from mocap_calib.core.samples import WandSamples


@pytest.mark.parametrize(
    ('value', 'text'),
    [
        (1e-4, '0.0001'),  # max_frame_scale_error's limit: was printed 0.000
        (9.41937860732267e-06, '9.42e-06'),
        (0.171875, '0.1719'),
        (1914.0, '1914'),
        (3.786346, '3.786'),
        (0.0066606, '0.00666'),
        (float('nan'), '-'),
        ('n/a', 'n/a'),
    ],
)
def test_format_number_keeps_the_digits_a_gate_needs(value, text):
    assert format_number(value) == text


def _rig() -> Rig:
    K = np.array([[1000.0, 0, 640], [0, 1000.0, 512], [0, 0, 1]])
    return Rig(
        tuple(
            Camera(f'cam{i}', 1280, 1024, K, np.zeros(5), np.eye(3), np.array([0.0, 0, 3000]))
            for i in range(2)
        )
    )


def _wand(uv_cam1: np.ndarray) -> WandSamples:
    f = len(uv_cam1)
    uv = np.zeros((f, 2, 2, 2))
    uv[:, :, 0] = [640.0, 512.0]
    uv[:, 0, 1] = uv_cam1
    uv[:, 1, 1] = uv_cam1
    return WandSamples(('cam0', 'cam1'), np.arange(f), uv, np.ones((f, 2, 2), dtype=bool))


def test_image_regions_names_the_parts_the_wand_missed():
    rng = np.random.default_rng(0)
    # only the left half of the image, top to bottom
    uv = np.column_stack([rng.uniform(0, 400, 500), rng.uniform(0, 1024, 500)])
    parts = dict(image_regions(uv, 1280, 1024))
    assert set(parts) == {'top-right', 'right', 'bottom-right', 'top', 'centre', 'bottom'}
    assert all(n == 0 for n in parts.values())
    assert (
        describe_regions(list(parts)) == 'top, top-right, centre, right, bottom and bottom-right'
    )
    assert describe_regions(['bottom-right', 'left', 'top-left', 'top-right', 'bottom-left']) == (
        'corners and left'
    )


def test_gate_advice_orders_rig_first_and_says_where_to_wave():
    rig = _rig()
    rng = np.random.default_rng(1)
    wand = _wand(np.column_stack([rng.uniform(500, 800, 300), rng.uniform(400, 600, 300)]))
    results = [
        {'name': 'min_coverage', 'camera': 'cam1', 'value': 0.05, 'limit': 0.15, 'passed': False},
        {
            'name': 'max_reprojection_rms_px',
            'camera': 'cam0',
            'value': 0.2,
            'limit': 1.0,
            'passed': True,
        },
        {
            'name': 'max_frame_scale_error',
            'camera': '',
            'value': 3e-4,
            'limit': 1e-4,
            'passed': False,
        },
        {
            'name': 'min_samples_per_camera',
            'camera': 'cam0',
            'value': 0,
            'limit': 100,
            'passed': False,
        },
    ]
    advice = gate_advice(results, rig=rig, wand=wand)
    assert [(a.camera, a.gate) for a in advice] == [
        ('', 'max_frame_scale_error'),
        ('cam0', 'min_samples_per_camera'),
        ('cam1', 'min_coverage'),
    ]
    scale, samples, cover = advice
    assert (
        scale.why
        == 'the refined rig sizes the static frame 0.0003 off its true size (limit 0.0001)'
    )
    assert 'wand length' in scale.todo
    assert samples.why == 'no wand observation at all' and '/mocap/cam0/markers' in samples.todo
    assert cover.why == 'the wand reached 5 % of its image cells, need 15 %'
    assert cover.todo == (
        "wave the wand all over cam1's image, not only the centre, then calibrate again"
    )


def test_gate_advice_without_samples_and_for_an_unknown_gate():
    results = [
        {'name': 'min_coverage', 'camera': 'cam3', 'value': 0.1, 'limit': 0.15, 'passed': False},
        {
            'name': 'min_inlier_fraction',
            'camera': 'cam3',
            'value': 0.5,
            'limit': 0.8,
            'passed': False,
        },
    ]
    cover, other = gate_advice(results)
    assert 'corners included' in cover.todo
    assert other.why == 'min_inlier_fraction of cam3: 0.5 against the limit 0.8'
    assert gate_advice([{**results[0], 'passed': True}]) == ()


def test_wand_length_hint_names_the_length_that_fits():
    rng = np.random.default_rng(2)
    err = 500.0 - 390.0 + rng.normal(0, 0.5, 1000)  # a 500 mm wand validated as 390
    hint = wand_length_hint(390.0, err, take='val500')
    assert hint is not None and hint.startswith(
        'val500: the wand measures 500.0 mm (median of 1000 frames), 28 % more than the 390 mm '
        'given: the length is probably wrong; --wand-length 500.0 fits'
    )
    assert wand_length_hint(390.0, rng.normal(0, 0.5, 1000)) is None  # a right length
    assert 'less than' in (wand_length_hint(500.0, np.full(10, -110.0)) or '')
    assert wand_length_hint(390.0, np.zeros(0)) is None


def test_gate_advice_names_the_missed_parts_of_the_image():
    rng = np.random.default_rng(3)
    left_half = np.column_stack([rng.uniform(0, 400, 400), rng.uniform(0, 1024, 400)])
    (cover,) = gate_advice(
        [{'name': 'min_coverage', 'camera': 'cam1', 'value': 0.1, 'limit': 0.15}],
        rig=_rig(),
        wand=_wand(left_half),
    )
    assert cover.todo == (
        'wave the wand in the top, top-right, centre, right, bottom and bottom-right of '
        "cam1's image, then calibrate again"
    )


def test_one_camera_alone_off_the_static_frame_is_said_to_have_moved():
    def offset(cam: str, value: float) -> GateResult:
        return GateResult('max_frame_offset_px', cam, value, 0.5, value <= 0.5)

    alone = camera_alone_moved((offset('cam0', 0.51), offset('cam1', 0.05), offset('cam2', 0.07)))
    assert alone[1:] == (offset('cam1', 0.05), offset('cam2', 0.07))
    text = alone[0].describe()
    assert 'only cam0 sees' in text and 'cam0 itself moved' in text
    assert 'static frame was moved' not in text
    (advice,) = gate_advice(alone)
    assert advice.camera == 'cam0' and 'in cam0 only' in advice.why
    assert 'fix cam0' in advice.todo
    # every camera off: the frame moved, as the usual hint says
    every = camera_alone_moved(tuple(offset(f'cam{i}', 4.0 + i) for i in range(3)))
    assert all(not r.note for r in every)
    assert 'static frame was moved' in every[0].describe()
    assert all('frame was moved' in a.todo for a in gate_advice(every))
    # two cameras: one alone off is not told from the frame moving
    assert not camera_alone_moved((offset('cam0', 0.9), offset('cam1', 0.1)))[0].note
