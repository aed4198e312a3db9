"""The cost of an unrepresentable skew (core.skew)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.geometry.skew import rig_skew_costs, skew_cost, skew_warning
from mocap_calib.lab.simulate import make_rig


def test_the_cost_is_what_a_skew_free_projection_loses() -> None:
    rig = make_rig('paper4', np.random.default_rng(0))
    cam = rig.cameras[0]
    K = np.array(cam.K)
    K[0, 1] = 25.0
    skewed = cam.replace(K=K)
    c = skew_cost(skewed)
    # against projecting with and without the skew on points spread over the image rows
    v = np.linspace(0, cam.height_px - 1, 9)
    uv = np.column_stack([np.full(9, cam.width_px / 2), v])
    rays = skewed.undistort_to_normalized(uv)
    X = np.column_stack([rays * 3000.0, np.full(9, 3000.0)])
    X_w = (X - skewed.t_cw_mm) @ skewed.R_cw  # camera -> world
    d = np.abs(
        skewed.project(X_w)[:, 0]
        - cam.replace(K=K * [[1, 0, 1], [1, 1, 1], [1, 1, 1]]).project(X_w)[:, 0]
    )
    assert c.max_px == pytest.approx(d.max(), rel=1e-9)
    assert c.skew_px == 25.0 and 0 < c.rms_px < c.max_px
    assert rig_skew_costs(rig) == ()
    assert skew_warning(rig, target='OpenCV') == ''
    text = skew_warning(Rig((skewed, *rig.cameras[1:])), target='OpenCV')
    assert text.startswith('warning: 1 camera(s) have a skew, which OpenCV ignores')
    assert f'cam0: skew +25 px -> up to {c.max_px:.3g} px' in text
