"""Frame-to-frame identities: prediction, 3D association, births, gap filling, 2D fallback
(core.tracking)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.geometry.epipolar import RigGeometry
from mocap_calib.core.matching.tracking import Tracker, TrackStep, constant_velocity_predict
from mocap_calib.lab.simulate import make_rig

WAND = 250.0


@pytest.fixture(scope='module')
def geo() -> RigGeometry:
    return RigGeometry.from_rig(make_rig('paper4', np.random.default_rng(0), distortion=False))


def tracker(geo: RigGeometry, **kw: object) -> Tracker:
    args: dict[str, object] = dict(
        n_slots=2,
        gate_mm=100.0,
        gate_growth_mm=10.0,
        max_gap_frames=10,
        min_views_birth=3,
        birth_separation_mm=100.0,
        wand_length_mm=WAND,
        wand_length_tol_mm=50.0,
        fallback_gate_px=20.0,
        reprojection_gate_px=20.0,
    )
    args.update(kw)
    return Tracker(geo, **args)  # type: ignore[arg-type]


def wand(t: float) -> np.ndarray:
    """(2, 3) wand moving at ~10 mm/frame and turning slowly."""
    c = np.array([250.0 + 10.0 * t, 350.0 + 3.0 * t, 400.0])
    d = np.array([np.cos(0.01 * t), np.sin(0.01 * t), 0.2])
    d /= np.linalg.norm(d)
    return np.stack([c - 0.5 * WAND * d, c + 0.5 * WAND * d])


def step(
    tr: Tracker, frame: int, pts: np.ndarray, views: int = 4, order: list[int] | None = None
) -> TrackStep:
    k = pts.shape[0]
    order = list(range(k)) if order is None else order
    pts = pts[order]
    rows = np.full((k, 4), -1, dtype=np.int64)
    rows[:, :views] = np.arange(k * views).reshape(k, views)
    return tr.step(
        frame,
        pts,
        np.ones(k, dtype=bool),
        rows,
        np.ones(k),
        np.zeros(0, np.int64),
        np.zeros((0, 2)),
        np.zeros(0, dtype=bool),
    )


def test_constant_velocity_prediction() -> None:
    X = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    v = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(
        constant_velocity_predict(X, v, np.array([2, 5])), [[2.0, 4.0, 6.0], [10.0, 0.0, -5.0]]
    )


def test_identities_kept_whatever_the_candidate_order(geo: RigGeometry) -> None:
    tr = tracker(geo)
    first = step(tr, 0, wand(0))
    ids = first.track_id.copy()
    assert sorted(ids.tolist()) == [0, 1] and first.born.all()
    slot_of = {
        i: int(np.flatnonzero(np.all(first.points_w_mm == wand(0)[i], axis=1))[0])
        for i in range(2)
    }
    rng = np.random.default_rng(1)
    for f in range(1, 60):
        out = step(tr, f, wand(f), order=rng.permutation(2).tolist())
        np.testing.assert_array_equal(out.track_id, ids)
        for i in range(2):
            np.testing.assert_allclose(out.points_w_mm[slot_of[i]], wand(f)[i])
        assert out.point_measured.all() and not out.point_filled.any()


def test_gap_is_filled_then_the_track_ends(geo: RigGeometry) -> None:
    tr = tracker(geo, max_gap_frames=5)
    for f in range(20):
        out = step(tr, f, wand(f))
    ids = out.track_id.copy()
    slot1 = int(np.argmin(np.linalg.norm(out.points_w_mm - wand(19)[1], axis=1)))
    for f in range(20, 25):  # marker 1 hidden for 5 frames: filled by its prediction
        out = step(tr, f, wand(f)[:1])
        assert out.point_filled[slot1] and not out.point_measured[slot1]
        assert np.linalg.norm(out.points_w_mm[slot1] - wand(f)[1]) < 5.0
        np.testing.assert_array_equal(out.track_id, ids)
    out = step(tr, 25, wand(25))
    np.testing.assert_array_equal(out.track_id, ids)  # back within the gap: same id
    for f in range(26, 32):
        out = step(tr, f, wand(f)[:1])
    assert out.track_id[slot1] == -1  # sixth missing frame: the track ended
    out = step(tr, 32, wand(32))
    assert out.born[slot1] and out.track_id[slot1] == 2


def test_birth_needs_views_and_wand_length(geo: RigGeometry) -> None:
    tr = tracker(geo)
    out = step(tr, 0, wand(0), views=2)
    assert (out.track_id == -1).all()  # two views are not enough to start a track
    pts = wand(1)
    wrong = np.stack([pts[0], pts[0] + np.array([0.0, 0.0, 120.0])])  # 120 mm apart
    out = step(tr, 1, wrong)
    assert np.count_nonzero(out.track_id >= 0) == 1  # one start, no implausible pair
    out = step(tr, 2, wand(2))
    assert np.count_nonzero(out.track_id >= 0) == 2


def test_ghost_candidate_is_not_associated(geo: RigGeometry) -> None:
    tr = tracker(geo)
    for f in range(10):
        step(tr, f, wand(f))
    ghost = wand(10)[1] + np.array([0.0, 400.0, 0.0])
    out = step(tr, 10, np.stack([wand(10)[0], ghost]))
    assert out.point_measured.sum() == 1 and out.point_filled.sum() == 1
    assert not np.any(np.all(np.isclose(out.points_w_mm, ghost), axis=1))


def test_wand_faster_than_the_gate_is_tracked_in_full_view(geo: RigGeometry) -> None:
    """A wand moving 300 mm a frame (a 100 mm gate: a fast wand, or one frame in 8 kept)
    seen in 4 cameras is measured in every frame: its tracks start again at the wand's
    length instead of coasting with the slots taken for ``max_gap_frames``."""
    tr = tracker(geo)
    for f in range(12):
        out = step(tr, f, wand(30.0 * f))
        assert out.point_measured.all(), f'frame {f}'
        got = np.sort(np.linalg.norm(out.points_w_mm, axis=1))
        np.testing.assert_allclose(got, np.sort(np.linalg.norm(wand(30.0 * f), axis=1)))
    # negative control: one marker beyond its gate and the candidate off the wand's
    # length (a ghost) does not take the slot; the track coasts on its prediction
    tr = tracker(geo)
    for f in range(10):
        step(tr, f, wand(f))
    ghost = wand(10)[0] + np.array([0.0, 0.0, 400.0])
    out = step(tr, 10, np.stack([ghost, wand(10)[1]]))
    assert out.point_measured.sum() == 1 and out.point_filled.sum() == 1
    assert not out.born.any()
    # two views only: an epipolar ghost agrees with both, so no restart on two views
    tr = tracker(geo, min_views_birth=2)
    for f in range(10):
        step(tr, f, wand(f))
    out = step(tr, 10, wand(40.0), views=2)
    assert not out.born.any()


def test_frames_must_increase(geo: RigGeometry) -> None:
    tr = tracker(geo)
    step(tr, 3, wand(3))
    with pytest.raises(ObservationError, match='frame 3 arrived after frame 3'):
        step(tr, 3, wand(3))
    tr.reset()
    step(tr, 0, wand(0))


def test_two_dimensional_fallback(geo: RigGeometry) -> None:
    """A marker seen by one camera is matched to its projected prediction."""
    tr = tracker(geo)
    for f in range(10):
        step(tr, f, wand(f))
    X = wand(10)
    pc = geo.to_cameras(X[1])  # (C, 3)
    xy = pc[:, :2] / pc[:, 2:3]
    blob_cam = np.array([2, 3], dtype=np.int64)
    blob_xy = np.stack([xy[2], xy[3] + 0.2])  # the second is 0.2 normalised off: >> gate
    rows = np.full((1, 4), -1, dtype=np.int64)
    out = tr.step(
        10,
        X[:1],
        np.ones(1, dtype=bool),
        rows,
        np.ones(1),
        blob_cam,
        blob_xy,
        np.ones(2, dtype=bool),
    )
    lost = int(np.flatnonzero(out.rows.max(axis=1) == 0)[0])
    assert out.rows[lost].tolist() == [-1, -1, 0, -1]
    assert out.point_filled[lost]
    # Two consistent views triangulate: the marker is measured again.
    blob_xy = np.stack([xy[2], xy[3]])
    out = tr.step(
        11,
        wand(11)[:1],
        np.ones(1, dtype=bool),
        rows,
        np.ones(1),
        blob_cam,
        np.stack(
            [
                geo.to_cameras(wand(11)[1])[c, :2] / geo.to_cameras(wand(11)[1])[c, 2]
                for c in (2, 3)
            ]
        ),
        np.ones(2, dtype=bool),
    )
    assert out.point_measured.sum() == 2
    assert np.linalg.norm(out.points_w_mm[lost] - wand(11)[1]) < 1e-6
    del blob_xy


def test_tracker_rejects_bad_parameters(geo: RigGeometry) -> None:
    with pytest.raises(ConfigError, match='n_slots must be >= 1'):
        tracker(geo, n_slots=0)
    with pytest.raises(ConfigError, match=r'beta must be in \(0, 1\]'):
        tracker(geo, beta=0.0)


def test_tracked_frames_shortcut_equals_the_general_step(
    geo: RigGeometry, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The shortcut for a frame in which every live track gets its candidate
    (``_step_tracked``) gives what the general path gives, bit for bit, over a take with
    ghosts, a hidden marker, a gap and a jump; and it is taken on the plain frames."""
    rng = np.random.default_rng(3)
    frames: list[np.ndarray] = []
    for f in range(80):
        pts = wand(f) + rng.normal(0.0, 0.3, (2, 3))
        if f % 7 == 3:
            pts = np.vstack([pts, pts[1] + np.array([0.0, 400.0, 0.0])])  # a ghost
        if 20 <= f < 24:
            pts = pts[:1]  # marker 1 hidden: filled
        if f == 50:
            pts = pts + np.array([300.0, 0.0, 0.0])  # the wand jumps beyond the gate
        frames.append(pts if not 60 <= f < 63 else pts[:0])  # a gap: nothing seen
    shortcut = Tracker._step_tracked
    taken = [0]

    def counted(self: Tracker, *args: object) -> TrackStep | None:
        out = shortcut(self, *args)  # type: ignore[arg-type]
        taken[0] += out is not None
        return out

    def run() -> list[TrackStep]:
        tr = tracker(geo)
        return [step(tr, f, pts) for f, pts in enumerate(frames)]

    monkeypatch.setattr(Tracker, '_step_tracked', counted)
    fast = run()
    monkeypatch.setattr(Tracker, '_step_tracked', lambda *args: None)
    general = run()
    assert taken[0] >= 60
    for a, b in zip(fast, general, strict=True):
        for name in TrackStep.__slots__:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
