"""Bounded CSV reads: limits on blobs, frames, blobs per frame and cameras, refused while
reading with the limit named; duplicates found wherever they are; progress reported."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.errors import ObservationError
from mocap_calib.io import csvfiles
from mocap_calib.io.csvfiles import CsvLimits, read_observations

HDR = 'frame,camera,u,v\n'


def _csv(tmp_path: Path, rows: list[str]) -> Path:
    path = tmp_path / 'obs.csv'
    path.write_text(HDR + ''.join(r + '\n' for r in rows))
    return path


@pytest.mark.parametrize(
    ('limits', 'rows', 'match'),
    [
        (CsvLimits(max_blobs=3), [f'{f},cam0,1,{f}' for f in range(5)],
         r'obs.csv:5: more than 3 blobs \(max_blobs\); raise the limit \(--max-blobs\)'),
        (CsvLimits(max_cameras=2), ['0,a,1,1', '0,b,1,1', '0,c,1,1'],
         r'obs.csv:4: more than 2 cameras \(max_cameras\)'),
        (CsvLimits(max_blobs_per_frame=2), ['0,a,1,1', '1,a,1,1', '1,a,2,1', '1,b,1,1', '1,a,3,1'],
         r"obs.csv:6: camera 'a' has more than 2 blobs in frame 1 \(max_blobs_per_frame\)"),
        (CsvLimits(max_frames=2), ['5,a,1,1', '0,a,1,1', '5,a,2,2', '9,a,1,1', '3,a,1,1'],
         r'obs.csv:5: more than 2 frames \(max_frames\); raise the limit \(--max-frames\)'),
    ],
)  # fmt: skip
def test_a_limit_passed_is_refused_naming_line_and_limit(
    tmp_path: Path, limits: CsvLimits, rows: list[str], match: str
) -> None:
    with pytest.raises(ObservationError, match=match):
        read_observations(_csv(tmp_path, rows), limits=limits)
    read_observations(_csv(tmp_path, rows))  # within the defaults: read


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ObservationError, match='max_blobs must be an integer >= 1, got 0'):
        CsvLimits(max_blobs=0)
    with pytest.raises(ObservationError, match='max_frames must be an integer >= 1, got True'):
        CsvLimits(max_frames=True)


def test_a_repeated_block_is_refused_before_the_end_of_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(csvfiles, '_CHUNK_ROWS', 4)
    rows = ['0,a,1,1', '0,a,2,1', '0,a,1,1'] + ['1,a,1,1,'] * 3 + ['x,a,1,1']  # bad at the end
    with pytest.raises(ObservationError, match=r'obs.csv:4: duplicate of line 2'):
        read_observations(_csv(tmp_path, rows))


def test_duplicates_across_chunks_name_the_first_repeat_in_file_order(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(csvfiles, '_CHUNK_ROWS', 3)
    rows = [f'{f},a,1,1' for f in range(7)] + ['5,a,1,1', '2,a,1,1']
    with pytest.raises(ObservationError, match=r'obs.csv:9: duplicate of line 7'):
        read_observations(_csv(tmp_path, rows))


def test_chunked_reading_equals_one_chunk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(0)
    rows = [f'{f},cam{c},{rng.uniform(0, 100):.4f},{rng.uniform(0, 100):.4f}'
            for f in range(40) for c in rng.permutation(3)]  # fmt: skip
    path = _csv(tmp_path, rows)
    whole = read_observations(path)
    monkeypatch.setattr(csvfiles, '_CHUNK_ROWS', 7)
    monkeypatch.setattr(csvfiles, '_PROGRESS_ROWS', 50)
    said: list[tuple[str, int, int]] = []
    chunked = read_observations(path, progress=lambda *a: said.append(a))
    assert chunked.camera_names == whole.camera_names
    for a, b in zip(
        (chunked.frame, chunked.cam_idx, chunked.uv_px, chunked.label),
        (whole.frame, whole.cam_idx, whole.uv_px, whole.label),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    size = path.stat().st_size
    assert [t for t, _, _ in said] == [
        f'{path}: 0 blobs read',
        f'{path}: 50 blobs read (line 51)',
        f'{path}: 100 blobs read (line 101)',
        f'{path}: 120 blobs read',
    ]
    # bytes read of the file's size: from 0 to the whole file, never backwards
    done = [d for _, d, _ in said]
    assert done[0] == 0 and done[-1] == size and done == sorted(done)
    assert all(d < size for d in done[:-1])  # only the last report says all read
    assert all(total == size for _, _, total in said)


def test_a_file_far_beyond_max_blobs_is_refused_before_reading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(csvfiles, '_SAMPLE_BYTES', 100)
    rows = [f'{f},cam0,1.5,2.5' for f in range(100)] + ['x,y,z,w']  # never parsed
    path = _csv(tmp_path, rows)
    with pytest.raises(ObservationError, match=r'about 0 M rows .* more than twice max_blobs'):
        read_observations(path, limits=CsvLimits(max_blobs=40))
    with pytest.raises(ObservationError, match=r':102: frame must be an integer'):
        read_observations(path, limits=CsvLimits(max_blobs=120))  # not twice: read
