"""The live session without a static frame: wand-only from nothing, refine of such a rig."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.session import MODES, CalibrationSession, SessionConfig, State
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, SimSession, simulate_session, truth_wand_samples

PERIOD_NS = 8_333_333
T0_NS = 1_700_000_000 * 10**9


@pytest.fixture(scope='module')
def sim() -> SimSession:
    cfg = SimConfig(
        preset='paper4', static_frames=5, wand_frames=400, wand_stride=8,
        validation_frames=300, validation_lengths_mm=(390.0,),
    )  # fmt: skip
    return simulate_session(cfg, np.random.default_rng(11))


def _session(sim: SimSession, target: int, current: object = None) -> CalibrationSession:
    sizes = tuple((c.width_px, c.height_px) for c in sim.rig.cameras)
    return CalibrationSession(
        sim.rig.names, sizes, THREE_AXIS_FRAME,
        SessionConfig(wand_frames_target=target), current=current,  # type: ignore[arg-type]
    )  # fmt: skip


def _feed_blobs(session: CalibrationSession, sim: SimSession) -> None:
    """Every camera's raw blobs of every wand frame, in stamp order (an empty message
    where a camera saw nothing, as a detector publishes)."""
    obs = sim.wand.observations
    for f in np.unique(obs.frame).tolist():
        for c in range(len(sim.rig)):
            rows = (obs.frame == f) & (obs.cam_idx == c)
            session.add_wand_blobs(c, f, obs.uv_px[rows], stamp_ns=T0_NS + f * PERIOD_NS)


def _val_error(rig: Rig, sim: SimSession) -> float:
    w = truth_wand_samples(sim.validation[0])
    w = w.take(w.valid)
    X, ok = triangulate(
        rig.cameras, w.uv_px.reshape(-1, len(rig), 2), w.mask.reshape(-1, len(rig))
    )
    good = ok.reshape(-1, 2).all(axis=1)
    X = X.reshape(-1, 2, 3)[good]
    return float(np.mean(np.abs(np.linalg.norm(X[:, 1] - X[:, 0], axis=1) - 390.0)))


def test_wand_only_then_refine_without_a_static_frame(sim: SimSession) -> None:
    """Issue 14: no static take and no previous calibration: the session collects raw
    blobs (no rig, so no matcher) and calibrates from the wand alone; a later wand take
    refines that rig (it has no static samples) with its world kept."""
    assert 'wand-only' in MODES
    session = _session(sim, 350)
    session.start('wand-only', wand_length_mm=250.03)
    assert session.state == State.COLLECTING_WAND and session.initial_rig is None
    assert not session.add_static(0, 0, np.zeros((7, 2)))  # no static capture
    _feed_blobs(session, sim)
    assert session.wand_ready
    snap = session.snapshot()
    assert snap.wand_frames == 350 and min(snap.wand_sample_counts) > 300
    assert min(snap.coverage_fraction) > 0.1
    result, gates = session.optimise()
    assert session.state == State.VALIDATED, gates.summary()
    rig = result.rig
    assert session.world_frame is not None and session.world_frame['camera'] == 'cam0'
    assert np.allclose(rig.cameras[0].R_cw, np.eye(3)) and np.allclose(rig.cameras[0].t_cw_mm, 0)
    floor = _val_error(sim.rig, sim)
    assert _val_error(rig, sim) < 1.15 * floor
    packaged = session.result()  # what errors.json and the report are written from
    assert packaged.rig is rig and packaged.wand is not None and not packaged.static.errors

    # refine that rig on a new take: matched frames (the matcher's) and their raw blobs
    again = _session(sim, 300, current=(rig, None))
    again.start('refine', wand_length_mm=250.03)
    assert again.state == State.COLLECTING_WAND and again.initial_rig is rig
    w = truth_wand_samples(sim.wand)
    obs = sim.wand.observations
    for i in np.flatnonzero(w.valid).tolist():
        f = int(w.frame[i])
        stamp = T0_NS + f * PERIOD_NS
        for c in range(len(sim.rig)):
            rows = (obs.frame == f) & (obs.cam_idx == c)
            again.add_wand_blobs(c, f, obs.uv_px[rows], stamp_ns=stamp)
        again.add_wand(f, w.uv_px[i], w.mask[i], None, stamp_ns=stamp)
    assert again.wand_ready
    refined, gates = again.optimise()
    assert again.state == State.VALIDATED, gates.summary()
    assert again.world_frame is not None and again.world_frame['kind'] == 'initial_rig'
    for a, b in zip(refined.rig.cameras, rig.cameras, strict=True):  # the world is kept
        assert np.linalg.norm(a.center_w_mm - b.center_w_mm) < 5.0
    assert _val_error(refined.rig, sim) < 1.15 * floor
    assert again.result().static.errors == {}


def test_wand_only_counts_frames_with_the_wand_in_two_cameras(sim: SimSession) -> None:
    """A frame counts (and is kept) when >= 2 cameras saw exactly two blobs; the stride
    spreads them; what comes after the target is not kept."""
    sizes = tuple((c.width_px, c.height_px) for c in sim.rig.cameras)
    session = CalibrationSession(
        sim.rig.names, sizes, THREE_AXIS_FRAME,
        SessionConfig(wand_frames_target=20, wand_frame_stride=3),
    )  # fmt: skip
    session.start('wand-only')
    pair = np.array([[100.0, 100.0], [200.0, 200.0]])
    for f in range(100):
        for c in range(4):
            uv = pair if (c < 2 or f % 2) else np.zeros((0, 2))
            session.add_wand_blobs(c, f, uv if f != 7 else pair[:1], stamp_ns=f * PERIOD_NS)
    assert session.wand_ready and session.snapshot().wand_frames == 20
    frames = np.unique(session.wand_observations().frame)
    assert frames.tolist() == list(range(20))
