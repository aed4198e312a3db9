"""The distortion prior of the maximum-likelihood step (RefineConfig.distortion_prior_sd).

A wand that stays near the image centres leaves k2 (the r^4 term) unobserved: without the
prior it runs to its box bound, with it it stays near its prior (the initial rig's). Where
the samples reach out and the noise is low the data decide k2: a prior centred 0.2 away
(2 sd) moves it by less than 0.01.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.refine.optimize import RefineConfig, refine
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import (
    SimConfig,
    dlt_rig,
    simulate_session,
    truth_static_samples,
    truth_wand_samples,
)

NO_PRIOR = RefineConfig(distortion_prior_sd=())


def _k2(rig: Rig) -> np.ndarray:
    return np.array([float(c.dist[1]) for c in rig.cameras])


def test_unobserved_k2_stays_near_its_prior_instead_of_the_bound() -> None:
    s = simulate_session(
        SimConfig(preset='paper4', wand_frames=300, validation_frames=20),
        np.random.default_rng(11),
    )
    ss = truth_static_samples(s)
    rig0 = dlt_rig(s, ss)
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    # only the frames whose markers cam0 sees within 0.17 focal lengths of its centre
    K = np.asarray(s.rig.cameras[0].K)
    r = np.linalg.norm((np.asarray(w.uv_px)[:, :, 0] - K[:2, 2]) / K[0, 0], axis=-1)
    near = np.all(~np.asarray(w.mask)[:, :, 0] | (r < 0.17), axis=1)
    w = w.take(np.flatnonzero(near))
    assert 40 <= len(w) <= 100
    L = float(s.wand.wand_length_mm)
    truth = _k2(s.rig)
    free = _k2(refine(rig0, ss, w, THREE_AXIS_FRAME, L, config=NO_PRIOR).rig)
    assert np.max(np.abs(free)) > 0.99  # at the box bound (CameraBounds.radial, 1)
    res = refine(rig0, ss, w, THREE_AXIS_FRAME, L)
    assert np.max(np.abs(_k2(res.rig))) < 0.05  # its prior: the DLT rig's 0
    assert np.max(np.abs(_k2(res.rig) - truth)) < 0.1
    assert RefineConfig().distortion_prior_sd == (('k2', 0.1),)
    assert 'prior k2 sd 0.1' in res.message


def test_observed_k2_is_not_pulled_to_a_prior_2_sd_away() -> None:
    s = simulate_session(
        SimConfig(preset='paper4', wand_frames=200, validation_frames=20, noise_px=0.02),
        np.random.default_rng(11),
    )
    ss = truth_static_samples(s)
    dlt = dlt_rig(s, ss)
    # the initial rig (the prior's centre) 0.2 off in k2 on every camera
    rig0 = Rig(tuple(c.replace(dist=np.asarray(c.dist) + [0, 0.2, 0, 0, 0]) for c in dlt.cameras))
    w = truth_wand_samples(s.wand)
    w = w.take(w.valid)
    L = float(s.wand.wand_length_mm)
    free = _k2(refine(rig0, ss, w, THREE_AXIS_FRAME, L, config=NO_PRIOR).rig)
    prior = _k2(refine(rig0, ss, w, THREE_AXIS_FRAME, L).rig)
    assert np.max(np.abs(free - _k2(s.rig))) < 0.03
    assert np.max(np.abs(prior - free)) < 0.01
    # a prior 20x tighter does pull: the rows are there and centred on the initial rig
    tight = RefineConfig(distortion_prior_sd=(('k2', 0.005),))
    pulled = _k2(refine(rig0, ss, w, THREE_AXIS_FRAME, L, config=tight).rig)
    assert np.all(pulled - free > 0.05)


def test_prior_settings_from_mapping_and_errors() -> None:
    cfg = RefineConfig.from_mapping({'distortion_prior_sd': {'k2': 0.2, 'k1': 1}})
    assert cfg.distortion_prior_sd == (('k1', 1.0), ('k2', 0.2))
    assert RefineConfig.from_mapping({'distortion_prior_sd': None}).distortion_prior_sd == ()
    assert RefineConfig.from_mapping({'distortion_prior_sd': {}}).distortion_prior_sd == ()
    with pytest.raises(ConfigError, match=r"unknown coefficients \['k4'\]; choose from"):
        RefineConfig.from_mapping({'distortion_prior_sd': {'k4': 0.1}})
    with pytest.raises(ConfigError, match=r'distortion_prior_sd.k2 must be a finite number > 0'):
        RefineConfig.from_mapping({'distortion_prior_sd': {'k2': 0}})
    with pytest.raises(ConfigError, match=r'must map coefficients to standard deviations'):
        RefineConfig.from_mapping({'distortion_prior_sd': [0.1]})
    with pytest.raises(ConfigError, match=r"\['k2'\] given more than once"):
        RefineConfig(distortion_prior_sd=(('k2', 0.1), ('k2', 0.2)))
