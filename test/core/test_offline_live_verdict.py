"""Offline and live give the same verdict on the same session: published, or refused by
the same gates on the same cameras (the live graph has no validation takes, so the
offline verdict is read without them)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.pipeline import (
    PipelineConfig,
    calibrate_offline,
    match_wand,
    take_matcher,
)
from mocap_calib.core.session import CalibrationSession, SessionConfig, State
from mocap_calib.lab.scenarios import Scenario, simulate_scenario
from mocap_calib.lab.simulate import SimConfig

SIM = SimConfig(preset='paper4', wand_frames=240, wand_stride=8, static_frames=10,
                validation_frames=150, noise_px=0.2, dropout=0.02, ghost_rate=0.01)  # fmt: skip


def _live(session, config: PipelineConfig):  # type: ignore[no-untyped-def]
    """The calibrator's session fed as the nodes feed it: the static frame's blobs, then
    per wand frame the raw blobs of every camera and the matcher's matched frame."""
    names = session.rig.names
    sizes = tuple((c.width_px, c.height_px) for c in session.rig.cameras)
    obj = session.config.static_object
    st, obs = session.static.observations, session.wand.observations
    n_static = int(np.unique(st.frame).size)
    n_wand = int(np.unique(obs.frame).size)
    live = CalibrationSession(
        names,
        sizes,
        obj,
        SessionConfig(static_frames=n_static, wand_frames_target=n_wand, pipeline=config),
    )
    live.start('full')
    for f in np.unique(st.frame):
        for c in range(len(names)):
            live.add_static(c, int(f), st.uv_px[(st.frame == f) & (st.cam_idx == c)])
    rig0 = live.finish_static()
    length = config.resolved_wand_length(obj)
    matched = match_wand(rig0, obs, take_matcher(config, config.matcher, length), take='wand')
    valid = {int(matched.frame[i]): i for i in np.flatnonzero(matched.valid)}
    for f in np.unique(obs.frame).tolist():  # the matcher sends every frame, wand or none
        for c in range(len(names)):
            live.add_wand_blobs(c, f, obs.uv_px[(obs.frame == f) & (obs.cam_idx == c)])
        if f in valid:
            live.add_wand(f, matched.uv_px[valid[f]], matched.mask[valid[f]], None)
        else:
            live.add_unmatched(f)
    live.optimise()  # every frame the matcher delivered is in (the target is the take's)
    return live


def _verdicts(scenario: Scenario, seed: int):  # type: ignore[no-untyped-def]
    s = simulate_scenario(scenario, np.random.default_rng(seed))
    config = PipelineConfig()
    sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
    val = {t.name: (t.observations, float(t.wand_length_mm or 0.0)) for t in s.validation}
    off = calibrate_offline(
        s.static.observations, s.wand.observations, s.config.static_object, sizes, config,
        validation=val,
    )  # fmt: skip
    assert off.gates is not None
    live = _live(s, config)
    assert live.gates is not None
    off_fail = {(r.name, r.camera) for r in off.gates.failures if not r.take}
    live_fail = {(r.name, r.camera) for r in live.gates.failures}
    return off, off_fail, live, live_fail


@pytest.mark.parametrize(
    ('fault', 'amount', 'published', 'gate'),
    [
        ('', 0.0, True, ''),
        ('bump_mm', 2.0, False, 'max_camera_motion_d2'),
        ('frame_moved_mm', 10.0, False, 'max_frame_offset_px'),
        # two cameras' blobs swapped in 5 % of the frames leave no wand in them: counted
        # as outliers offline and live alike (bench_gates' swap 5 % on paper4)
        ('swap_share', 0.05, False, 'max_outlier_share'),
    ],
)
def test_offline_and_live_give_the_same_verdict(
    fault: str, amount: float, published: bool, gate: str
) -> None:
    scenario = Scenario(sim=SIM, trajectory='sweep', fault=fault, amount=amount, camera=1)
    off, off_fail, live, live_fail = _verdicts(scenario, 61)
    assert off_fail == live_fail
    assert (live.state == State.VALIDATED) == (not live_fail) == published
    assert off.published == published  # the validation takes agree on these
    if gate:
        assert gate in {name for name, _ in off_fail}
    if fault.startswith('bump'):  # the camera that moved, and only it (#15)
        assert {cam for name, cam in off_fail if name == 'max_camera_motion_d2'} == {'cam1'}
    # the same stage on the same blobs: the same rig
    assert live.refined is not None
    for a, b in zip(off.rig.cameras, live.refined.rig.cameras, strict=True):
        np.testing.assert_allclose(a.t_cw_mm, b.t_cw_mm, rtol=0, atol=1e-6)
