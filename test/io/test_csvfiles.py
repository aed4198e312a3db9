"""CSV observations: round trip and every bad-input message names file and line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.errors import ObservationError
from mocap_calib.io.csvfiles import read_observations, write_observations
from mocap_calib.lab.simulate import SimConfig, simulate_session


def test_round_trip(tmp_path: Path) -> None:
    s = simulate_session(SimConfig(wand_frames=20, validation_frames=2), np.random.default_rng(0))
    obs = s.wand.observations
    write_observations(tmp_path / 'w.csv', obs)
    back = read_observations(tmp_path / 'w.csv', camera_names=obs.camera_names)
    assert back.camera_names == obs.camera_names
    assert np.array_equal(back.frame, obs.frame) and np.array_equal(back.cam_idx, obs.cam_idx)
    assert np.array_equal(back.uv_px, obs.uv_px)  # repr() floats round-trip exactly
    labelled = obs.with_labels(np.clip(s.wand.truth_marker, -1, None))
    write_observations(tmp_path / 'l.csv', labelled)
    assert np.array_equal(read_observations(tmp_path / 'l.csv').label, labelled.label)


def test_integer_camera_indices(tmp_path: Path) -> None:
    p = tmp_path / 'o.csv'
    p.write_text('frame,camera,u,v\n0,1,10,20\n0,0,5,6\n')
    obs = read_observations(p)
    assert obs.camera_names == ('cam1', 'cam0')  # order of appearance, never sorted
    obs = read_observations(p, camera_names=('a', 'b'))
    assert obs.camera_names == ('a', 'b') and obs.cam_idx.tolist() == [1, 0]


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        ('frame,camera,u\n0,cam0,1\n', r':1: missing column\(s\) \[.v.\]'),
        ('frame,camera,u,v\n0,cam0,1,x\n', r':2: v must be a number, got .x.'),
        ('frame,camera,u,v\n0,cam0,1,2\n0,cam0,nan,2\n', r':3: u must be finite'),
        ('frame,camera,u,v\n0,cam0,1,inf\n', r':2: v must be finite'),
        ('frame,camera,u,v\n-1,cam0,1,2\n', r':2: frame must be >= 0'),
        ('frame,camera,u,v\n0.5,cam0,1,2\n', r':2: frame must be an integer'),
        ('frame,camera,u,v\n0,cam7,1,2\n', r":2: unknown camera 'cam7'"),
        ('frame,camera,u,v\n0,5,1,2\n', r':2: camera index 5 outside'),
        ('frame,camera,u,v\n0,cam0,1,2\n0,cam0,1,2\n', r':3: duplicate of line 2'),
        (
            'frame,camera,u,v\n0,cam0,2000,2\n',
            r":2: pixel \(2000, 2\) outside the 1280x1024 image of camera 'cam0'",
        ),
        ('frame,camera,u,v\n0,cam0,-3,2\n', r':2: pixel \(-3, 2\) outside'),
        ('frame,camera,u,v\n0,cam0\n', r':2: 2 fields, header has 4'),
        ('frame,camera,u,v\n', r'no observation rows'),
        ('', r'empty file'),
    ],
)
def test_bad_input(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / 'bad.csv'
    p.write_text(text)
    with pytest.raises(ObservationError, match=match):
        read_observations(p, camera_names=('cam0', 'cam1'), image_sizes_px=[(1280, 1024)] * 2)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ObservationError, match='nope.csv: cannot read'):
        read_observations(tmp_path / 'nope.csv')
