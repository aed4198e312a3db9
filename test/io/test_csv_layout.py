"""Other tools' long-form CSVs: --columns, --where, --origin matlab (io.csv_layout)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.io.csv_layout import CsvLayout, parse_columns, parse_where
from mocap_calib.io.csvfiles import read_observations

FOREIGN = """Frame,Camera,X,Y,Status,Marker
1,A,11.5,21.0,Raw,0
1,B,101.0,201.0,Raw,1
1,B,5.0,5.0,Interpolated,1
2,A,12.5,22.0,Raw,0
"""


def _layout(origin: str = 'opencv') -> CsvLayout:
    return CsvLayout(
        columns=parse_columns('frame=Frame,camera=Camera,u=X,v=Y,label=Marker'),
        where=parse_where(['Status=Raw']),
        origin=origin,
    )


def test_a_foreign_csv_reads_as_ours_without_a_script(tmp_path: Path) -> None:
    p = tmp_path / 'other.csv'
    p.write_text(FOREIGN)
    obs = read_observations(p, layout=_layout())
    assert obs.camera_names == ('A', 'B')
    assert obs.frame.tolist() == [1, 1, 2]  # the interpolated row is left out
    assert obs.uv_px.tolist() == [[11.5, 21.0], [101.0, 201.0], [12.5, 22.0]]
    assert obs.label.tolist() == [0, 1, 0]
    # 1-based pixels (MATLAB): the top-left pixel centre (1, 1) becomes (0, 0)
    m = read_observations(p, layout=_layout('matlab'))
    assert np.array_equal(m.uv_px, obs.uv_px - 1.0)
    # negated filter
    drop = CsvLayout(columns=_layout().columns, where=parse_where(['Status!=Interpolated']))
    assert len(read_observations(p, layout=drop)) == 3


def test_foreign_csv_errors_name_file_and_line(tmp_path: Path) -> None:
    p = tmp_path / 'other.csv'
    p.write_text(FOREIGN)
    with pytest.raises(
        ObservationError, match=r"other.csv:1: missing column\(s\) \['frame', 'camera', 'u'"
    ):
        read_observations(p)  # read as ours: says how to map the names
    with pytest.raises(ObservationError, match='map other names with --columns'):
        read_observations(p)
    bad_map = CsvLayout(columns={'u': 'Xpx', 'v': 'Y', 'frame': 'Frame', 'camera': 'Camera'})
    with pytest.raises(ObservationError, match=r":1: missing column\(s\) \['Xpx'\].*--columns"):
        read_observations(p, layout=bad_map)
    no_col = CsvLayout(columns=_layout().columns, where=parse_where(['State=Raw']))
    with pytest.raises(ObservationError, match=r":1: --where column\(s\) \['State'\] not in"):
        read_observations(p, layout=no_col)
    none = CsvLayout(columns=_layout().columns, where=parse_where(['Status=Filtered']))
    with pytest.raises(ObservationError, match='none of its 4 rows is kept by --where Status='):
        read_observations(p, layout=none)
    q = tmp_path / 'zero.csv'
    q.write_text('Frame,Camera,X,Y,Status,Marker\n1,A,0.0,3,Raw,0\n')
    with pytest.raises(
        ObservationError,
        match=r"zero.csv:2: pixel \(0, 3\) outside any image \(camera 'A', frame 1; read with "
        r'--origin matlab',
    ):
        read_observations(q, layout=_layout('matlab'))
    r = tmp_path / 'big.csv'
    r.write_text('Frame,Camera,X,Y,Status,Marker\n7,A,5,801,Raw,0\n')
    with pytest.raises(
        ObservationError,
        match=r'big.csv:2: pixel \(4, 800\) outside the 1280x800 image of '
        r"camera 'A' \(frame 7\)",
    ):
        read_observations(
            r, layout=_layout('matlab'), camera_names=['A'], image_sizes_px=[(1280, 800)]
        )


@pytest.mark.parametrize(
    ('call', 'match'),
    [
        (lambda: parse_columns('frame=Frame,u'), r"--columns: expected OURS=THEIRS .*got 'u'"),
        (lambda: parse_columns('u=X,u=Y'), "--columns: 'u' given twice"),
        (lambda: CsvLayout(columns={'x': 'X'}), r"--columns: unknown columns \['x'\]"),
        (lambda: CsvLayout(columns={'u': 'X', 'v': 'X'}), r"file column\(s\) \['X'\] are given"),
        (lambda: parse_where(['Status']), "--where: expected COLUMN=VALUE .*got 'Status'"),
        (lambda: parse_where(['=Raw']), '--where: expected'),
        (lambda: CsvLayout(origin='argus'), r"--origin must be one of \['opencv', 'matlab'\]"),
    ],
)
def test_layout_option_errors(call, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match=match):
        call()
