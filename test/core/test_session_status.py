"""The session's status (``snapshot``) counts each collected sample once: its coverage is
that of every sample so far, and a status costs what came since the last one, not what
was collected (it is given twice a second, under the calibrator node's lock)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mocap_calib.core import session_collect
from mocap_calib.core.session import CalibrationSession, SessionConfig, State
from mocap_calib.core.session_collect import camera_coverage
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, simulate_session

PERIOD_NS = 4_166_666
T0_NS = 1_700_000_000 * 10**9


def _counting(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The sample rows each call of camera_coverage reads (the status's only pass)."""
    seen: list[int] = []
    real = session_collect.camera_coverage

    def counted(uv_by_camera: list[Any], *args: Any) -> Any:
        seen.append(sum(int(uv.shape[0]) for uv in uv_by_camera))
        return real(uv_by_camera, *args)

    monkeypatch.setattr(session_collect, 'camera_coverage', counted)
    return seen


def _same(session: CalibrationSession, uv_by_camera: list[Any]) -> None:
    snap = session.snapshot()
    cells = session.config.pipeline.gates.coverage_cells
    counts, coverage, grids = camera_coverage(uv_by_camera, session.image_sizes_px, cells)
    assert snap.wand_sample_counts == counts
    assert snap.coverage_fraction == coverage
    assert snap.coverage_cells == tuple(int(n) for n in grids.ravel())


def test_wand_only_status_reads_each_raw_blob_once(monkeypatch: pytest.MonkeyPatch) -> None:
    sim = simulate_session(
        SimConfig(preset='paper4', static_frames=1, wand_frames=300, validation_frames=1),
        np.random.default_rng(4),
    )
    sizes = tuple((c.width_px, c.height_px) for c in sim.rig.cameras)
    session = CalibrationSession(sim.rig.names, sizes, THREE_AXIS_FRAME,
                                 SessionConfig(wand_frames_target=10_000))  # fmt: skip
    session.start('wand-only')
    seen = _counting(monkeypatch)
    obs = sim.wand.observations
    for f in np.unique(obs.frame).tolist():
        for c in range(len(sim.rig)):
            rows = (obs.frame == f) & (obs.cam_idx == c)
            session.add_wand_blobs(c, f, obs.uv_px[rows], stamp_ns=T0_NS + f * PERIOD_NS)
        session.snapshot()  # a status per frame: each reads only the new blobs
    kept = session.wand_observations()
    assert session.snapshot().wand_frames > 100 and len(kept) > 400
    assert sum(seen) == len(kept)  # every blob read once, over 300 statuses
    _same(session, [kept.uv_px[kept.cam_idx == i] for i in range(len(sim.rig))])


def test_full_mode_status_reads_each_wand_frame_once(monkeypatch: pytest.MonkeyPatch) -> None:
    session = CalibrationSession(('cam0', 'cam1', 'cam2'), ((1280, 1024),) * 3,
                                 THREE_AXIS_FRAME, SessionConfig())  # fmt: skip
    session.start('full')
    session.state = State.COLLECTING_WAND  # as after the static stage
    seen = _counting(monkeypatch)
    rng = np.random.default_rng(2)
    for f in range(200):
        mask = rng.random((2, 3)) < 0.8
        mask[:, :2] = True  # both markers in two cameras at least
        uv = rng.uniform([0.0, 0.0], [1279.0, 1023.0], (2, 3, 2))
        assert session.add_wand(f, uv, mask, 250.0)
        if f % 3 == 0:
            session.snapshot()
    w = session.wand_samples()
    _same(session, [w.uv_px[:, :, i][w.mask[:, :, i]] for i in range(3)])
    assert sum(seen) == int(w.mask.sum())  # each measured pixel read once, over 68 statuses
