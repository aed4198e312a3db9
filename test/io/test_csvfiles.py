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


_PLAIN_CASES = {
    'plain': 'frame,camera,u,v\n0,c0,1.5,2\n0,c1,3e2,4.25\n1,c0,.5,-0.25\n',
    'no final newline': 'frame,camera,u,v\n0,c0,1.5,2\n1,c1,3,4',
    'labels': 'frame,camera,u,v,label\n0,c0,1,2,\n0,c0,3,4,1\n1,c1,5,6,0\n',
    'bom and extra column': '\ufeffframe,camera,u,v,note\n0,c0,1,2,x\n1,c1,3,4,y\n',
    'crlf': 'frame,camera,u,v\r\n0,c0,1,2\r\n1,c1,3,4\r\n',
    'quoted': 'frame,camera,u,v\n0,"c0",1,2\n1,c1,3,4\n',
    'blank rows': 'frame,camera,u,v\n0,c0,1,2\n\n,,,\n1,c1,3,4\n',
    'spaces': 'frame,camera,u,v\n 0, c0 , 1 ,2\n1,c1,3,4\n',
    'integer cameras': 'frame,camera,u,v\n0,0,1,2\n1,1,3,4\n',
    'unknown camera': 'frame,camera,u,v\n0,c0,1,2\n1,c9,3,4\n',
    'outside the image': 'frame,camera,u,v\n0,c0,1,2\n1,c1,3000,4\n',
    'negative pixel': 'frame,camera,u,v\n0,c0,-1,2\n',
    'overflow': 'frame,camera,u,v\n0,c0,1e999,2\n',
    'nan': 'frame,camera,u,v\n0,c0,nan,2\n',
    'negative frame': 'frame,camera,u,v\n-1,c0,1,2\n',
    'huge frame': 'frame,camera,u,v\n99999999999999999999,c0,1,2\n',
    'text frame': 'frame,camera,u,v\nx,c0,1,2\n',
    'short row': 'frame,camera,u,v\n0,c0,1\n',
    'duplicate': 'frame,camera,u,v\n0,c0,1,2\n0,c0,1,2\n',
    'missing column': 'frame,camera,u\n0,c0,1\n',
    'header only': 'frame,camera,u,v\n',
    'sizes': 'frame,camera,u,v,size\n0,c0,1,2,3.5\n1,c1,3,4,\n',
}


_PLAIN_TAKEN = {'plain', 'no final newline', 'labels', 'bom and extra column', 'duplicate'}
_PLAIN_TAKEN_FREE = {'outside the image', 'unknown camera'}


@pytest.mark.parametrize('case', sorted(_PLAIN_CASES))
@pytest.mark.parametrize('fixed', [False, True])
def test_plain_file_reader_equals_the_row_reader(tmp_path: Path, case: str, fixed: bool) -> None:
    """read_observations takes a plain file column by column (csvfiles._read_plain) and
    every other file row by row (_read): the same table, or the same error naming the same
    line, whichever reader a file gets."""
    import io as _io

    from mocap_calib.io import csvfiles

    path = tmp_path / f'{case.replace(" ", "_")}.csv'
    path.write_bytes(_PLAIN_CASES[case].encode('utf-8'))
    names = ('c0', 'c1') if fixed else None
    sizes = [(640, 480), (640, 480)] if fixed else None

    def outcome(read):  # type: ignore[no-untyped-def]
        try:
            return read()
        except ObservationError as err:
            return str(err)

    fast = outcome(lambda: read_observations(path, camera_names=names, image_sizes_px=sizes))

    def by_rows():  # type: ignore[no-untyped-def]
        with open(path, encoding='utf-8-sig', newline='') as fh:
            assert isinstance(fh, _io.TextIOBase)
            return csvfiles._read(fh, path, names, sizes, None, csvfiles.CsvLimits(), None)

    slow = outcome(by_rows)

    def by_columns():  # type: ignore[no-untyped-def]
        with open(path, encoding='utf-8-sig', newline='') as fh:
            assert isinstance(fh, _io.TextIOBase)
            return csvfiles._read_plain(fh, path, names, sizes, None, csvfiles.CsvLimits(), None)

    # the files the column reader takes (else this test compares _read with itself): a
    # duplicate it refuses itself, by _read's own check; without the rig's cameras and
    # sizes a new camera or a large pixel is no error
    taken = case in _PLAIN_TAKEN or (not fixed and case in _PLAIN_TAKEN_FREE)
    assert (outcome(by_columns) is not None) == taken, case
    if isinstance(slow, str):
        assert fast == slow
        return
    assert not isinstance(fast, str), fast
    assert fast.camera_names == slow.camera_names
    for name in ('frame', 'cam_idx', 'uv_px', 'label'):
        a, b = getattr(fast, name), getattr(slow, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert (fast.size_px is None) == (slow.size_px is None)
