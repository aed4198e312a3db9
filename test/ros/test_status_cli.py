"""``mocap-calib status``: the table and the coverage grids from a session's snapshot, and the
same numbers through the CalibrationStatus message."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import MocapCalibError
from mocap_calib.core.gates import GateConfig
from mocap_calib.core.pipeline import PipelineConfig
from mocap_calib.core.session import CalibrationSession, SessionConfig, State
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.ros.status_cli import coverage_grids, frame_counters, render_status

W, H = 1280, 1024


def _collecting() -> CalibrationSession:
    gates = GateConfig(min_samples_per_camera=30, min_coverage=0.05, coverage_cells=(8, 8))
    session = CalibrationSession(
        ('cam0', 'cam1'), ((W, H),) * 2, THREE_AXIS_FRAME,
        SessionConfig(pipeline=PipelineConfig(gates=gates), wand_frames_target=20),
    )  # fmt: skip
    session.start('full')
    session.state = State.COLLECTING_WAND  # as after the static stage
    return session


def _wave(session: CalibrationSession, frames: int, cam1_cells: list[tuple[int, int]]) -> None:
    """cam0 sees both markers in the top-left cell every frame; cam1 sees them at the
    centre of the given (row, col) cells, one cell per frame in turn."""
    seen = np.ones((2, 2), dtype=bool)
    for f in range(frames):
        r, c = cam1_cells[f % len(cam1_cells)]
        uv = np.zeros((2, 2, 2))
        uv[:, 0] = (10.0, 10.0)
        uv[:, 1] = ((c + 0.5) * W / 8, (r + 0.5) * H / 8)
        assert session.add_wand(f, uv, seen, None)


def test_snapshot_grid_is_what_the_coverage_counts() -> None:
    session = _collecting()
    _wave(session, 16, [(0, 0), (0, 7), (7, 7), (3, 4)])
    snap = session.snapshot()
    assert (snap.coverage_cols, snap.coverage_rows) == (8, 8)
    grids = np.array(snap.coverage_cells).reshape(2, 8, 8)
    assert grids.sum(axis=(1, 2)).tolist() == list(snap.wand_sample_counts) == [32, 32]
    np.testing.assert_allclose(snap.coverage_fraction, (grids > 0).mean(axis=(1, 2)))
    assert grids[0, 0, 0] == 32 and grids[1, 3, 4] == grids[1, 7, 7] == 8
    assert (snap.min_samples_per_camera, snap.min_coverage) == (30, 0.05)


def _table_rows(text: str) -> dict[str, str]:
    """The per-camera lines of the table (above the grids)."""
    table = text.split('\ncoverage (')[0]
    return {line.split()[0]: line for line in table.splitlines() if line.startswith('cam')}


def test_table_says_short_until_the_gates_are_met_and_draws_the_grids() -> None:
    session = _collecting()
    _wave(session, 10, [(0, 0), (7, 7), (3, 4), (3, 5)])  # 20 samples each: too few
    text = render_status(session.snapshot())
    rows = _table_rows(text)
    assert rows['cam0'].endswith('short: samples, coverage')  # one cell of 64 < 5 %
    assert rows['cam1'].endswith('short: samples')  # 4 cells: 6.2 % >= 5 %
    assert 'gates (>= 30 samples, >= 5 %)' in text
    _wave(session, 6, [(0, 0)])
    text = render_status(session.snapshot())
    rows = _table_rows(text)
    assert rows['cam1'].endswith('done') and 'short' in rows['cam0']
    grid = text.splitlines()
    start = next(i for i, line in enumerate(grid) if line.startswith('coverage ('))
    assert grid[start + 1].split() == ['cam0', 'cam1']
    top, row3, bottom = grid[start + 2], grid[start + 5], grid[start + 9]
    assert top == '#.......  #.......'  # 32 and 18 observations: 10 or more
    assert row3.split() == ['........', '....++..']  # 4 each: 1-9
    assert bottom.split() == ['........', '.......+']


def test_grids_wrap_and_are_left_out_without_cells() -> None:
    session = CalibrationSession(
        tuple(f'cam{i}' for i in range(10)), ((W, H),) * 10, THREE_AXIS_FRAME, SessionConfig(),
    )  # fmt: skip
    text = coverage_grids(session.snapshot(), line_width=40)
    heads = [line for line in text.splitlines() if line.startswith('cam')]
    assert heads[0].split() == ['cam0', 'cam1', 'cam2', 'cam3'] and len(heads) == 3
    assert len(text.splitlines()) == 1 + 3 * 9
    snap = session.snapshot()
    from dataclasses import replace

    assert coverage_grids(replace(snap, coverage_cells=snap.coverage_cells[:-1])) == ''


def test_status_message_carries_the_grid_and_the_gates() -> None:
    pytest.importorskip('mocap_calib_msgs.msg')
    from mocap_calib.ros.conversions import status_msg

    session = _collecting()
    _wave(session, 16, [(0, 0), (7, 7)])
    snap = session.snapshot()
    msg = status_msg(snap, stamp_ns=1)
    assert (msg.coverage_cols, msg.coverage_rows) == (8, 8)
    assert list(msg.coverage_cells) == list(snap.coverage_cells)
    assert msg.min_samples_per_camera == 30 and msg.min_coverage == pytest.approx(0.05)
    assert render_status(msg) == render_status(snap)


def test_table_shows_the_matchers_counters_and_a_stall_in_words() -> None:
    from dataclasses import asdict
    from types import SimpleNamespace

    session = _collecting()
    _wave(session, 16, [(0, 0), (7, 7)])
    snap = session.snapshot()
    plain = render_status(snap)
    assert 'received dropped late' not in plain and 'STALLED' not in plain
    stall = "no matched wand frame for 6 s: camera 'cam1' silent since 12:01:03 UTC (6 s)"
    status = SimpleNamespace(**asdict(snap), frames_received=[1200, 812], frames_dropped=[0, 3],
                             frames_late=[0, 41], stall=stall)  # fmt: skip
    text = render_status(status).splitlines()
    header = next(line for line in text if line.startswith('camera'))
    assert header.endswith('received dropped late')
    cam1 = next(line for line in text if line.startswith('cam1'))
    assert cam1.split()[-3:] == ['812', '3', '41']
    assert f'STALLED: {stall}' in text
    # read back by the benchmarks, from the last of several tables
    earlier = SimpleNamespace(**{**vars(status), 'frames_received': [5, 5]})
    shown = render_status(earlier) + '\n' + '\n'.join(text)
    assert frame_counters(shown, 2) == {'cam0': (1200, 0, 0), 'cam1': (812, 3, 41)}
    with pytest.raises(MocapCalibError, match='no status table with frame counters'):
        frame_counters(plain, 2)
    # counters that do not fit the cameras are left out rather than shown against the wrong one
    assert 'received' not in render_status(SimpleNamespace(**{**vars(status),
                                                              'frames_late': [0]}))  # fmt: skip


class _QuietNode:
    """The few calls watch_status makes of its node, with nothing on the graph."""

    def create_subscription(self, *args: object) -> None:
        return None

    def count_publishers(self, topic: str) -> int:
        return 0

    def destroy_node(self) -> None:
        return None


@pytest.mark.parametrize('raise_interrupt', [False, True])
def test_ctrl_c_ends_the_watch_or_reaches_the_demo(
    monkeypatch: pytest.MonkeyPatch, raise_interrupt: bool
) -> None:
    """A Ctrl-C ends ``status`` with 0; the demo asks for it, so that an interrupted demo
    says 'interrupted', not 'no published calibration within 600 s'."""
    rclpy = pytest.importorskip('rclpy')
    pytest.importorskip('mocap_calib_msgs.msg')
    from mocap_calib.ros.status_cli import watch_status

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(rclpy, 'init', lambda *a, **k: None)
    monkeypatch.setattr(rclpy, 'try_shutdown', lambda *a, **k: None)
    monkeypatch.setattr(rclpy, 'create_node', lambda *a, **k: _QuietNode())
    monkeypatch.setattr(rclpy, 'spin_once', interrupted)
    if raise_interrupt:
        with pytest.raises(KeyboardInterrupt, match='interrupted while waiting on'):
            watch_status(until=('published',), timeout_s=600.0, raise_interrupt=True)
    else:
        assert watch_status(until=('published',), timeout_s=600.0) == 0
