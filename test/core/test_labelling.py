"""Static-frame labelling: any mounting, ghosts, missing markers, negative control."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, LabelingError
from mocap_calib.core.geometry.camera import Camera, rotation_from_rvec
from mocap_calib.core.static.labelling import LabelingConfig, batched_dlt_rms, label_static_blobs
from mocap_calib.core.static_object import THREE_AXIS_FRAME, StaticObject
from mocap_calib.lab.simulate import make_rig

FRAME = THREE_AXIS_FRAME


def _rolled(cam: Camera, quarter_turns: int) -> Camera:
    Rr = rotation_from_rvec(np.array([0.0, 0.0, quarter_turns * np.pi / 2]))
    K = np.array(
        [[cam.K[0, 0], 0, cam.width_px / 2], [0, cam.K[1, 1], cam.height_px / 2], [0, 0, 1]]
    )
    return cam.replace(R_cw=Rr @ cam.R_cw, t_cw_mm=Rr @ cam.t_cw_mm, K=K)


@pytest.mark.parametrize('quarter_turns', [0, 1, 2, 3])
@pytest.mark.parametrize('n_ghosts', [0, 1, 3])
def test_labelling_any_roll_with_ghosts(quarter_turns: int, n_ghosts: int) -> None:
    rng = np.random.default_rng(10 * quarter_turns + n_ghosts)
    for cam in make_rig('paper4', rng).cameras:
        c = _rolled(cam, quarter_turns)
        uv = c.project(FRAME.markers_w_mm) + rng.normal(0.0, 0.15, (7, 2))
        blobs = np.vstack([uv, rng.uniform([0, 0], [1280, 1024], (n_ghosts, 2))])
        perm = rng.permutation(blobs.shape[0])
        lab = label_static_blobs(blobs[perm], FRAME, camera=c.name)
        assert np.array_equal(lab.blob_of_marker, np.argsort(perm)[:7])
        assert lab.runner_up_rms_px > 2.0 * lab.rms_px


def test_labelling_mirrored_view() -> None:
    """Seen from the other side of the frame the layout is mirrored; no handedness is assumed."""
    rng = np.random.default_rng(7)
    for cam in make_rig('ring8', rng).cameras:
        uv = cam.project(FRAME.markers_w_mm)
        uv[:, 0] = cam.width_px - 1 - uv[:, 0]  # mirror image of the view
        mirrored = StaticObject(
            'mirror', FRAME.markers_w_mm * np.array([-1.0, 1.0, 1.0]), FRAME.axes, FRAME.axis_names
        )
        lab = label_static_blobs(uv, mirrored, camera=cam.name)
        assert np.array_equal(lab.blob_of_marker, np.arange(7))


@pytest.mark.parametrize('quarter_turns', [0, 1, 2, 3])
@pytest.mark.parametrize('n_ghosts', [0, 1, 3])
def test_labelling_mirrored_image_any_roll_with_ghosts(quarter_turns: int, n_ghosts: int) -> None:
    """The real frame in a left-right flipped image (a mirror in the optical path, or the
    layout as seen from the other side): no image handedness is assumed, at any roll."""
    rng = np.random.default_rng(100 + 10 * quarter_turns + n_ghosts)
    for cam in make_rig('ring8', rng).cameras:  # views from every side of the frame
        c = _rolled(cam, quarter_turns)
        uv = c.project(FRAME.markers_w_mm) + rng.normal(0.0, 0.15, (7, 2))
        uv[:, 0] = c.width_px - 1 - uv[:, 0]
        blobs = np.vstack([uv, rng.uniform([0, 0], [1280, 1024], (n_ghosts, 2))])
        perm = rng.permutation(blobs.shape[0])
        lab = label_static_blobs(blobs[perm], FRAME, camera=c.name)
        assert np.array_equal(lab.blob_of_marker, np.argsort(perm)[:7])
        assert lab.runner_up_rms_px > 2.0 * lab.rms_px


def test_wrong_labelling_rejected_by_margin() -> None:
    """Negative control: the true labelling fits at the noise level, a wrong one does not."""
    rng = np.random.default_rng(0)
    cam = make_rig('paper4', rng, distortion=False).cameras[1]
    uv = cam.project(FRAME.markers_w_mm) + rng.normal(0.0, 0.1, (7, 2))
    swaps = [
        [1, 0, 2, 3, 4, 5, 6],
        [0, 1, 4, 3, 2, 5, 6],
        [0, 1, 2, 3, 4, 6, 5],
        [5, 6, 2, 3, 4, 0, 1],
    ]
    hyps = np.array([list(range(7)), *swaps])
    _, rms = batched_dlt_rms(uv[hyps], FRAME.markers_w_mm)
    assert rms[0] < 0.2
    assert np.all(rms[1:] > 5.0 * rms[0])


def test_missing_marker_is_reported() -> None:
    cam = make_rig('paper4', np.random.default_rng(1)).cameras[2]
    uv = cam.project(FRAME.markers_w_mm)[:6]
    with pytest.raises(LabelingError, match=r"camera 'cam2': saw 6 blobs .* need 7 \(1 marker"):
        label_static_blobs(uv, FRAME, camera='cam2')


def test_no_fit_is_reported() -> None:
    rng = np.random.default_rng(2)
    with pytest.raises(LabelingError, match="camera 'cam9': no"):
        label_static_blobs(rng.uniform(0, 1000, (7, 2)), FRAME, camera='cam9')


def test_object_without_axes_needs_labels() -> None:
    obj = StaticObject(
        'cube',
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1.0]]) * 300,
    )
    with pytest.raises(LabelingError, match='label column'):
        label_static_blobs(np.zeros((6, 2)), obj, camera='c')


def test_labelling_config_validation() -> None:
    with pytest.raises(ConfigError, match='min_margin'):
        LabelingConfig(min_margin=0.5)
    with pytest.raises(ConfigError, match='max_rms_px'):
        LabelingConfig(max_rms_px=0)


def test_collinear_prefilter_rejects_only_what_the_subset_test_rejects() -> None:
    """``_maybe_collinear`` (every subset at once) drops a subset only when the test of
    one subset at a time would: ends closer than 1e-9 px or a blob off their line by more
    than the tolerance; whatever it keeps is decided subset by subset."""
    from itertools import combinations

    from mocap_calib.core.static.labelling import _maybe_collinear

    cfg = LabelingConfig()
    rng = np.random.default_rng(5)
    kept = dropped = 0
    for trial in range(300):
        uv = rng.uniform(0, 1000, (7, 2))
        start, direction = rng.uniform(0, 1000, 2), rng.normal(size=2)
        noise = (0.01, 0.5, 3.0)[trial % 3]
        uv[:4] = start + direction * rng.uniform(0, 300, (4, 1)) + rng.normal(0, noise, (4, 2))
        if trial % 10 == 0:
            uv[5] = uv[4]  # a pair of blobs on one pixel
        for size in (3, 4):
            subsets = list(combinations(range(7), size))
            maybe = _maybe_collinear(uv, subsets, cfg)
            for subset, m in zip(subsets, maybe.tolist(), strict=True):
                pts = uv[list(subset)]
                d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
                i, j = np.unravel_index(int(np.argmax(d)), d.shape)
                length = float(d[i, j])
                if length < 1e-9:
                    assert not m
                    continue
                unit = (pts[j] - pts[i]) / length
                rel = pts - pts[i]
                across = np.abs(rel[:, 0] * unit[1] - rel[:, 1] * unit[0])
                tol = max(cfg.collinear_min_px, cfg.collinear_tol * length)
                assert m == (not np.any(across > tol))
                kept += m
                dropped += not m
    assert kept > 100 and dropped > 1000  # both outcomes exercised
    nan = uv.copy()
    nan[0] = np.nan
    assert _maybe_collinear(nan, [(0, 1, 2)], cfg)[0]  # NaN pixels: decided one by one
    assert _maybe_collinear(uv, [], cfg).shape == (0,)


def test_collinear_search_in_batches_finds_what_one_batch_finds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The collinear search takes the blob subsets ``_SUBSET_BATCH`` at a time (its arrays
    bounded whatever the blob count): batches of 7 subsets, so that batch edges fall
    inside every run of candidates, give the same tuples in the same order as one batch
    of all, on points with collinear triples and quadruples among random ones."""
    import mocap_calib.core.static.labelling as lab

    rng = np.random.default_rng(7)
    line = np.array([100.0, 200.0]) + np.outer(np.linspace(0, 1, 5), [400.0, 150.0])
    uv = np.concatenate([line, rng.uniform(0, 1280, (9, 2))])
    cfg = LabelingConfig()
    for size in (3, 4):
        monkeypatch.setattr(lab, '_SUBSET_BATCH', 10**6)
        whole = lab._collinear_ordered(uv, size, cfg)
        monkeypatch.setattr(lab, '_SUBSET_BATCH', 7)
        assert lab._collinear_ordered(uv, size, cfg) == whole
        assert len(whole) >= 2 * (10 if size == 3 else 5)  # the line's own subsets, both ways
