"""Camera frames on /tf_static and in CameraInfo follow REP 103 / 105 (issue #19)."""

from __future__ import annotations

import numpy as np

from mocap_calib.core.geometry.frames import R_BODY_OPTICAL
from mocap_calib.lab.simulate import make_rig
from mocap_calib.ros import conversions as conv


def _rotation(q) -> np.ndarray:  # type: ignore[no-untyped-def]
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def test_tf_has_a_body_and_an_optical_frame_per_camera() -> None:
    rig = make_rig('paper4', np.random.default_rng(3))
    msg = conv.tf_message(rig, stamp_ns=5, world_frame='mocap_world')
    pairs = [(t.header.frame_id, t.child_frame_id) for t in msg.transforms]
    assert pairs == [p for n in rig.names for p in (('mocap_world', n), (n, f'{n}_optical_frame'))]
    for k, cam in enumerate(rig.cameras):
        body, optical = msg.transforms[2 * k], msg.transforms[2 * k + 1]
        R_wb = _rotation(body.transform.rotation)
        R_bo = _rotation(optical.transform.rotation)
        np.testing.assert_allclose(R_bo, R_BODY_OPTICAL, atol=1e-12)
        # composed: world -> optical is the OpenCV camera frame, at the centre, in metres
        np.testing.assert_allclose(R_wb @ R_bo, cam.R_cw.T, atol=1e-9)
        tr = body.transform.translation
        np.testing.assert_allclose([tr.x, tr.y, tr.z], cam.center_w_mm / 1000.0, atol=1e-12)
        o = optical.transform.translation
        assert (o.x, o.y, o.z) == (0.0, 0.0, 0.0)
        # REP 103 body axes: x along the optical axis (forward), z up-ish for a level camera
        np.testing.assert_allclose(R_wb[:, 0], cam.R_cw[2], atol=1e-9)


def test_tf_is_in_metres_whatever_the_captures_unit() -> None:
    rig = make_rig('paper4', np.random.default_rng(3))
    in_cm = type(rig)(tuple(c.replace(t_cw_mm=c.t_cw_mm * 0.1) for c in rig.cameras))
    mm = conv.tf_message(rig, stamp_ns=5, world_frame='w').transforms
    cm = conv.tf_message(in_cm, stamp_ns=5, world_frame='w', unit_mm=10.0).transforms
    for a, b in zip(mm, cm, strict=True):
        ta, tb = a.transform.translation, b.transform.translation
        np.testing.assert_allclose([tb.x, tb.y, tb.z], [ta.x, ta.y, ta.z], atol=1e-12)


def test_camera_info_is_in_the_optical_frame() -> None:
    cam = make_rig('paper4', np.random.default_rng(3)).cameras[1]
    assert conv.camera_info_msg(cam, stamp_ns=1).header.frame_id == 'cam1_optical_frame'
