"""bench/bench_gates.py's reference figures (issue 15): the whole-image check, the second
reference (``lm`` under our refinement's distortion prior) and their cache.

Nothing here is timed; the bench's own sessions are not run (minutes each), small
simulated sessions stand in for them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.refine.optimize import RefineConfig, refine
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.scripts import load_script
from mocap_calib.lab.simulate import (
    SimConfig,
    dlt_rig,
    simulate_session,
    truth_static_samples,
    truth_wand_samples,
)

bg = load_script(Path(__file__).resolve().parents[2] / 'bench' / 'bench_gates.py')

NO_PRIOR = RefineConfig(distortion_prior_sd=())


@pytest.fixture(scope='module')
def session():  # type: ignore[no-untyped-def]
    return simulate_session(
        SimConfig(preset='paper4', wand_frames=300, validation_frames=20),
        np.random.default_rng(11),
    )


def _k2(rig: Rig) -> np.ndarray:
    return np.array([float(c.dist[1]) for c in rig.cameras])


def test_whole_image_scores_the_truth_zero_and_names_the_camera_off(session) -> None:  # type: ignore[no-untyped-def]
    truth = session.rig
    w = bg.session_whole_image(truth, session)
    assert w.cameras == truth.names
    assert max(w.rms_px) < 1e-6
    # cam2's principal point 2 px to the right: every grid pixel lands 2 px off in it
    cams = list(truth.cameras)
    K = np.array(cams[2].K)
    K[0, 2] += 2.0
    cams[2] = cams[2].replace(K=K)
    shifted = bg.session_whole_image(Rig(tuple(cams)), session)
    assert shifted.worst == 2 and shifted.cameras[2] == truth.names[2]
    assert shifted.rms_px[2] == pytest.approx(2.0, abs=0.02)
    assert shifted.inner_rms_px[2] == pytest.approx(2.0, abs=0.02)
    assert max(np.delete(shifted.rms_px, 2)) < 1e-6
    fig = shifted.figures('prior_')
    assert fig['prior_whole_image_camera'] == truth.names[2]
    assert fig['prior_whole_image_px'] == pytest.approx(2.0, abs=0.02)


def test_whole_image_sees_a_k2_error_at_the_edges_more_than_inside(session) -> None:  # type: ignore[no-untyped-def]
    cams = list(session.rig.cameras)
    cams[0] = cams[0].replace(dist=np.asarray(cams[0].dist) + [0, 0.5, 0, 0, 0])
    w = bg.session_whole_image(Rig(tuple(cams)), session)
    assert w.worst == 0
    # r^4: the corners (r up to 1 of the half-diagonal) against r < 0.5
    assert w.rms_px[0] > 4.0 * w.inner_rms_px[0] > 0.0
    assert bg.on_bound(Rig(tuple(cams))) == []
    cams[1] = cams[1].replace(dist=np.asarray(cams[1].dist) * 0 + [0, -1.0, 0, 0, 0])
    assert bg.on_bound(Rig(tuple(cams))) == [f'{session.rig.names[1]} k2 -1.000']


def test_whole_image_refuses_rigs_of_other_sizes(session) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match='3 cameras against 4'):
        bg.whole_image(Rig(session.rig.cameras[:3]), session.rig, np.zeros((1, 3)))


def test_prior_reference_without_a_prior_is_the_reference_lm(session) -> None:  # type: ignore[no-untyped-def]
    ss = truth_static_samples(session)
    w = truth_wand_samples(session.wand)
    w = w.take(np.flatnonzero(w.valid)[:120])
    rig0 = dlt_rig(session, ss)
    L = float(session.wand.wand_length_mm)
    lm = refine(rig0, ss, w, THREE_AXIS_FRAME, L, method='lm').rig
    same = bg.prior_reference_rig(rig0, ss, w, THREE_AXIS_FRAME, L, NO_PRIOR)
    for a, b in zip(lm.cameras, same.cameras, strict=True):
        assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist)
        assert np.array_equal(a.R_cw, b.R_cw) and np.array_equal(a.t_cw_mm, b.t_cw_mm)


def test_prior_reference_keeps_an_unobserved_k2_off_the_bound(session) -> None:  # type: ignore[no-untyped-def]
    """The samples of test_refine_prior: cam0 sees the wand within 0.17 focal lengths of
    its centre, plain ``lm`` sends a k2 to the box bound, ``lm`` with the prior does not."""
    ss = truth_static_samples(session)
    rig0 = dlt_rig(session, ss)
    w = truth_wand_samples(session.wand)
    w = w.take(w.valid)
    K = np.asarray(session.rig.cameras[0].K)
    r = np.linalg.norm((np.asarray(w.uv_px)[:, :, 0] - K[:2, 2]) / K[0, 0], axis=-1)
    w = w.take(np.flatnonzero(np.all(~np.asarray(w.mask)[:, :, 0] | (r < 0.17), axis=1)))
    L = float(session.wand.wand_length_mm)
    lm = refine(rig0, ss, w, THREE_AXIS_FRAME, L, method='lm').rig
    assert np.max(np.abs(_k2(lm))) > 0.99
    assert bg.on_bound(lm)
    prior = bg.prior_reference_rig(rig0, ss, w, THREE_AXIS_FRAME, L)
    assert np.max(np.abs(_k2(prior))) < 0.5
    assert not any(' k2 ' in b for b in bg.on_bound(prior))


def test_reference_caches_keep_their_entries_and_drop_other_shapes(tmp_path: Path) -> None:
    ratios = tmp_path / 'reference.json'
    more = tmp_path / 'reference_more.json'
    assert bg.load_cache(ratios) == {} and bg.load_figures(more) == {}
    bg.save_cache(ratios, {'a': 1.25})
    bg.save_cache(more, {'a': {'prior_ratio': 1.5, 'prior_whole_image_camera': 'cam1'}})
    assert bg.load_cache(ratios) == {'a': 1.25}
    assert bg.load_figures(more) == {'a': {'prior_ratio': 1.5, 'prior_whole_image_camera': 'cam1'}}
    # atomic writes: no temporary file left beside the two
    assert sorted(f.name for f in tmp_path.iterdir()) == ['reference.json', 'reference_more.json']
    more.write_text(json.dumps({'a': 1.0, 'b': {'x': [1]}, 'c': {'x': 2}}))
    assert bg.load_figures(more) == {'c': {'x': 2}}
    more.write_text('{not json')
    assert bg.load_figures(more) == {}


def test_chosen_figures_follow_the_options() -> None:
    figs: dict[str, float | str] = {
        'reference_ratio': 1.1,
        'reference_whole_image_px': 100.0,
        'reference_on_bound': 'cam0 k2 -1.000',
        'prior_ratio': 1.2,
        'prior_whole_image_px': 10.0,
        'prior_on_bound': '',
    }
    assert set(bg._chosen(figs, prior=True, whole=True)) == set(figs) - {'reference_ratio'}
    assert set(bg._chosen(figs, prior=False, whole=True)) == {
        'reference_whole_image_px',
        'reference_on_bound',
    }
    assert set(bg._chosen(figs, prior=True, whole=False)) == {
        'reference_on_bound',
        'prior_ratio',
        'prior_on_bound',
    }


def test_main_prints_the_columns_and_reuses_the_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """One small good paper4 session through the bench: our rig, the reference and the
    prior reference each get a ratio and a whole-image figure; a second run reads the
    reference figures from the cache (computing them again would raise here)."""
    sim = SimConfig(preset='paper4', wand_frames=300, validation_frames=60)
    case = bg.Case('good-test', True, bg.Scenario(sim=sim), 11)
    monkeypatch.setattr(bg, 'cases', lambda quick: [case])
    out_json = tmp_path / 'rows.json'
    argv = ['bench_gates.py', '--cache', str(tmp_path / 'cache'), '--json', str(out_json)]
    monkeypatch.setattr(sys, 'argv', argv)
    assert bg.main() == 0
    first = json.loads(out_json.read_text())[0]
    printed = capsys.readouterr().out
    assert first['published'], printed
    assert 'ref+prior' in printed and 'whole image, RMS px of the worst camera: ours' in printed
    assert 'median camera' in printed
    for key in ('ratio', 'reference_ratio', 'prior_ratio'):
        assert 0.9 < first[key] < 3.0, key
    for prefix in ('', 'reference_', 'prior_'):
        assert 0.0 < first[f'{prefix}whole_image_px'] < 1000.0
        assert first[f'{prefix}whole_image_camera'] in ('cam0', 'cam1', 'cam2', 'cam3')
    assert sorted(f.name for f in (tmp_path / 'cache').iterdir()) == [
        'reference.json',
        'reference_more.json',
    ]

    def recomputed(*args: object) -> None:
        raise AssertionError('the reference was computed again')

    monkeypatch.setattr(bg, 'reference_figures', recomputed)
    monkeypatch.setattr(bg, 'reference_ratio', recomputed)
    assert bg.main() == 0
    again = json.loads(out_json.read_text())[0]
    assert {k: v for k, v in again.items() if k != 'time_s'} == {
        k: v for k, v in first.items() if k != 'time_s'
    }
    # without the extra columns: the plain reference ratio alone, from its cache
    monkeypatch.setattr(sys, 'argv', [*argv, '--no-prior-reference', '--no-whole-image'])
    assert bg.main() == 0
    plain = json.loads(out_json.read_text())[0]
    assert plain['reference_ratio'] == first['reference_ratio']
    assert not any('prior' in k or 'whole_image' in k for k in plain)


def test_whole_image_leaves_out_the_corners_a_folding_true_lens_never_reaches(session) -> None:  # type: ignore[no-untyped-def]
    """A strong barrel lens (k1 -2, k2 +1 on cam1): its r(1 + k1 r^2 + k2 r^4) folds back
    before the image corners, no ray reaches them; they are unscored, not a 10^4 px error
    of the truth's own."""
    cams = list(session.rig.cameras)
    cams[1] = cams[1].replace(dist=np.array([-2.0, 1.0, 0.0, 0.0, 0.0]))
    truth = Rig(tuple(cams))
    points = session.wand.points_w_mm.reshape(-1, 3)
    w = bg.whole_image(truth, truth, points)
    assert max(w.rms_px) < 1e-6
    assert w.kept[0] == 1.0 and 0.2 < w.kept[1] < 1.0
    assert bg.whole_image(truth, truth, points).figures('')['whole_image_kept'] == w.kept[1]
