"""Tests of --fix (mocap_calib.core.refine.fixing) and per-camera fixes in refine."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.refine.fixing import FixSpec, parse_fix

NAMES = ('cam0', 'cam1', 'left:1')


def test_groups_parameters_and_cameras() -> None:
    spec = parse_fix('intrinsics, k1 ,cam0:pose,cam1:k3', NAMES)
    assert spec.everywhere == {'fx', 'fy', 'cx', 'cy', 'skew', 'k1'}
    assert spec.per_camera == {('cam0', p) for p in ('rx', 'ry', 'rz', 'tx', 'ty', 'tz')} | {
        ('cam1', 'k3')
    }
    assert spec.describe().startswith('fx fy cx cy skew k1 (every camera); cam0: rx')


def test_a_camera_name_with_a_colon_and_an_empty_list() -> None:
    assert parse_fix('left:1:distortion', NAMES).per_camera == {
        ('left:1', p) for p in ('k1', 'k2', 'p1', 'p2', 'k3')
    }
    assert parse_fix('', NAMES) == FixSpec()
    assert parse_fix(' , ', NAMES).is_empty()


def test_a_per_camera_entry_inside_an_everywhere_group_is_not_repeated() -> None:
    spec = parse_fix('pose,cam0:pose', NAMES)
    assert spec.per_camera == frozenset()


@pytest.mark.parametrize(
    ('text', 'message'),
    [
        ('intrinsic', r"--fix 'intrinsic': unknown parameter group 'intrinsic'"),
        ('cam0:poses', r"--fix 'cam0:poses': unknown parameter group 'poses'"),
        ('cam9:pose', r"--fix: camera 'cam9' in 'cam9:pose' is not in the rig \['cam0'"),
    ],
)
def test_unknown_groups_and_cameras_are_named(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_fix(text, NAMES)


@pytest.fixture(scope='module')
def small_problem():  # type: ignore[no-untyped-def]
    from mocap_calib.lab.simulate import (
        SimConfig,
        dlt_rig,
        simulate_session,
        truth_static_samples,
        truth_wand_samples,
    )

    cfg = SimConfig(
        preset='paper4', static_frames=5, wand_frames=150, wand_stride=8, validation_frames=0
    )
    s = simulate_session(cfg, np.random.default_rng(4))
    ss = truth_static_samples(s)
    return dlt_rig(s, ss), ss, truth_wand_samples(s.wand)


@pytest.mark.parametrize('method', ['airls', 'lm'])
def test_a_per_camera_fix_holds_exactly_that_camera(small_problem, method: str) -> None:  # type: ignore[no-untyped-def]
    from mocap_calib.core.refine.optimize import RefineConfig, refine
    from mocap_calib.core.refine.parameters import camera_params_from_rig
    from mocap_calib.core.static_object import THREE_AXIS_FRAME

    rig0, ss, ws = small_problem
    spec = parse_fix('cam1:pose,cam2:fx', rig0.names)
    cfg = RefineConfig(fixed_per_camera=spec.per_camera, condition_start=False)
    out = refine(rig0, ss, ws, THREE_AXIS_FRAME, 250.03, method=method, config=cfg)
    p0 = camera_params_from_rig(rig0)
    p1 = camera_params_from_rig(out.rig)
    # held: the translation to the bit, the rotation to the rvec -> R -> rvec round trip
    # of the Rig (a few ulp, which differ between CPUs' libm)
    assert np.array_equal(p1[1, 13:16], p0[1, 13:16])
    np.testing.assert_allclose(p1[1, 10:13], p0[1, 10:13], rtol=0, atol=1e-12)
    assert p1[2, 0] == p0[2, 0]
    # everything else moved, the other cameras' poses included
    assert not np.allclose(p1[0, 10:16], p0[0, 10:16])
    assert not np.isclose(p1[2, 1], p0[2, 1])
    assert out.after.wand_length_mm.mean < out.before.wand_length_mm.mean


def test_per_camera_fix_errors_name_the_camera_and_parameter(small_problem) -> None:  # type: ignore[no-untyped-def]
    from mocap_calib.core.refine.optimize import RefineConfig, refine
    from mocap_calib.core.static_object import THREE_AXIS_FRAME

    rig0, ss, ws = small_problem
    with pytest.raises(ConfigError, match=r"unknown parameters \['focal'\]"):
        RefineConfig(fixed_per_camera=frozenset({('cam0', 'focal')}))
    cfg = RefineConfig(fixed_per_camera=frozenset({('cam7', 'rx')}))
    with pytest.raises(ConfigError, match=r"camera 'cam7' is not in the rig"):
        refine(rig0, ss, ws, THREE_AXIS_FRAME, 250.03, config=cfg)
    assert RefineConfig.from_mapping({'fixed_per_camera': {'cam0': ['rx', 'tz']}}) == (
        RefineConfig(fixed_per_camera=frozenset({('cam0', 'rx'), ('cam0', 'tz')}))
    )
    with pytest.raises(ConfigError, match='must map camera names to lists'):
        RefineConfig.from_mapping({'fixed_per_camera': ['cam0:rx']})
