"""Validation scoring (paper section 2.4, Table 3) on a small simulated session."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.matching.config import MatcherConfig
from mocap_calib.core.validation import (
    REJECT_REASONS,
    format_validation,
    summarize_validation,
    validate_take,
)
from mocap_calib.lab.simulate import SimConfig, SimSession, simulate_session

SEED = 7  # named seed of this module's simulated session


@pytest.fixture(scope='module')
def session() -> SimSession:
    cfg = SimConfig(preset='paper4', static_frames=3, wand_frames=40, validation_frames=80)
    return simulate_session(cfg, np.random.default_rng(SEED))


def _perturbed(rig: Rig, focal_factor: float) -> Rig:
    cams = []
    for cam in rig.cameras:
        K = cam.K.copy()
        K[0, 0] *= focal_factor
        K[1, 1] *= focal_factor
        cams.append(cam.replace(K=K))
    return Rig(tuple(cams))


def test_validation_default_matcher_and_rejections(session: SimSession) -> None:
    take = session.validation[0]
    assert take.wand_length_mm == 390.0
    v = validate_take(session.rig, take.observations, 390.0, name=take.name)
    ref = validate_take(
        session.rig, take.observations, 390.0, name=take.name, matcher=MatcherConfig()
    )
    assert v.result.stats == ref.result.stats  # the default matcher is MatcherConfig()
    assert (v.result.frames, v.result.rejected_frames) == (
        ref.result.frames,
        ref.result.rejected_frames,
    )
    assert sum(v.rejected.values()) == v.result.rejected_frames
    assert set(v.rejected) <= set(REJECT_REASONS)
    assert v.error_frames.size == v.result.errors_mm.size
    # the true rig: errors at the noise floor, reprojection at the centroid noise
    assert v.result.stats.mean < 1.5
    assert all(0.05 < r < 0.5 for r in v.reprojection_rms_px)
    assert all(n > 50 for n in v.reprojection_count)
    # frames without any blob count as rejected when the take's length is known
    more = validate_take(
        session.rig, take.observations, 390.0, name=take.name, frame_count=v.result.frames + 5
    )
    assert more.result.frames == v.result.frames + 5
    assert more.rejected.get('no_blobs', 0) == 5 + v.rejected.get('no_blobs', 0)
    assert more.result.stats == v.result.stats


def test_validation_negative_control_wrong_focal_length(session: SimSession) -> None:
    take = session.validation[1]
    good = validate_take(session.rig, take.observations, 500.0, name=take.name)
    bad = validate_take(_perturbed(session.rig, 1.03), take.observations, 500.0, name=take.name)
    assert bad.result.stats.mean > 5 * good.result.stats.mean
    assert max(bad.reprojection_rms_px) > 2 * max(good.reprojection_rms_px)


def test_validation_errors(session: SimSession) -> None:
    take = session.validation[0]
    obs = take.observations
    renamed = dataclasses.replace(obs, camera_names=('a', 'b', 'c', 'd'))
    with pytest.raises(ConfigError, match=r"val390: observation cameras \['a', 'b'"):
        validate_take(session.rig, renamed, 390.0, name='val390')
    with pytest.raises(ConfigError, match='wand length must be > 0'):
        validate_take(session.rig, obs, -1.0, name='val390')
    with pytest.raises(ConfigError, match='expect 2 markers'):
        validate_take(
            session.rig, obs, 390.0, name='val390', matcher=MatcherConfig(expected_markers=3)
        )
    with pytest.raises(ConfigError, match='no take'):
        summarize_validation([])


def test_summary_pools_takes(session: SimSession) -> None:
    takes = [
        validate_take(session.rig, t.observations, float(t.wand_length_mm or 0), name=t.name)
        for t in session.validation
    ]
    s = summarize_validation(takes)
    n = sum(t.result.errors_mm.size for t in takes)
    assert s.pooled.count == n
    assert s.frames == sum(t.result.frames for t in takes)
    allv = np.abs(np.concatenate([t.result.errors_mm for t in takes]))
    assert s.pooled.mean == pytest.approx(allv.mean())
    assert s.pooled.max == pytest.approx(allv.max())
    doc = s.as_dict()
    for key in ('mean_mm', 'sd_mm', 'min_mm', 'max_mm', 'frames', 'rejected_frames'):
        assert key in doc
    assert [t['name'] for t in doc['takes']] == ['val390', 'val500']  # type: ignore[index]
    text = format_validation(s)
    assert 'val390' in text and 'val500' in text and 'all takes' in text
    assert 'cam3' in text and 'rejected frames' in text
