"""Calibration history: camera motion between calibrations, archive and listing, CLI.

A bumped camera must be named whether or not the world frame moved between the two
calibrations (the frame put down elsewhere); a pure world-frame change must name none.
"""

from __future__ import annotations

import json
import math
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError, InputError
from mocap_calib.core.geometry.camera import Rig, rotation_from_rvec
from mocap_calib.core.history import compare_rigs, rig_in_mm, rigid_fit, rotation_angle_deg
from mocap_calib.io.atomic import atomic_write_text
from mocap_calib.io.export import archive_calibration, list_history
from mocap_calib.io.yamlfiles import write_calibration
from mocap_calib.lab.simulate import make_rig


@pytest.fixture(scope='module')
def ring() -> Rig:
    return make_rig('ring8', np.random.default_rng(1))


def _move_world(rig: Rig, R: np.ndarray, t: np.ndarray) -> Rig:
    """The same physical rig described in a world frame moved by X_new = R X_old + t."""
    cams = []
    for c in rig.cameras:
        R_cw = c.R_cw @ R.T
        cams.append(c.replace(R_cw=R_cw, t_cw_mm=c.t_cw_mm - R_cw @ t))
    return Rig(tuple(cams))


def _bump(rig: Rig, name: str, shift_mm: float, rot_deg: float) -> Rig:
    cam = rig.cameras[rig.index(name)]
    dR = rotation_from_rvec(np.radians(rot_deg) * np.array([0.0, 0.6, 0.8]))
    R_cw = dR @ cam.R_cw
    centre = cam.center_w_mm + np.array([shift_mm, 0.0, 0.0])
    return rig.replace_camera(cam.replace(R_cw=R_cw, t_cw_mm=-R_cw @ centre))


def test_same_rig_nothing_moved(ring: Rig) -> None:
    cmp = compare_rigs(ring, ring)
    assert cmp.moved == ()
    assert all(c.shift_mm < 1e-9 and c.rotation_deg < 1e-9 for c in cmp.cameras)
    assert cmp.aligned_on == ring.names and cmp.common_rotation_deg < 1e-9


def test_bumped_camera_is_named_with_its_motion(ring: Rig) -> None:
    cmp = compare_rigs(ring, _bump(ring, 'cam5', 4.0, 0.5))
    assert cmp.moved == ('cam5',)
    cam5 = cmp.cameras[5]
    assert cam5.shift_mm == pytest.approx(4.0, abs=1e-6)
    assert cam5.rotation_deg == pytest.approx(0.5, abs=1e-6)
    assert cam5.relative_shift_mm == pytest.approx(4.0, abs=1e-6)
    assert 'cam5' not in cmp.aligned_on and len(cmp.aligned_on) == 7


def test_world_frame_change_alone_moves_no_camera(ring: Rig) -> None:
    R = rotation_from_rvec(np.radians(7.0) * np.array([0.0, 0.0, 1.0]))
    moved = _move_world(ring, R, np.array([300.0, -120.0, 0.0]))
    cmp = compare_rigs(ring, moved)
    assert all(c.shift_mm > 100 for c in cmp.cameras)  # absolute: everything differs
    assert cmp.moved == ()  # relative: nothing moved
    assert cmp.common_rotation_deg == pytest.approx(7.0, abs=1e-6)
    assert max(c.relative_shift_mm for c in cmp.cameras) < 1e-6


def test_bump_is_found_through_a_world_frame_change(ring: Rig) -> None:
    R = rotation_from_rvec(np.radians(3.0) * np.array([0.3, 0.0, 0.95]))
    later = _bump(_move_world(ring, R, np.array([50.0, 400.0, 5.0])), 'cam2', 0.0, 0.3)
    cmp = compare_rigs(ring, later, tol_mm=1.0, tol_deg=0.1)
    assert cmp.moved == ('cam2',)
    assert cmp.cameras[2].relative_rotation_deg == pytest.approx(0.3, abs=1e-3)


def test_two_cameras_fall_back_to_absolute_motion(ring: Rig) -> None:
    two = Rig(ring.cameras[:2])
    cmp = compare_rigs(two, _bump(two, 'cam1', 2.0, 0.0))
    assert cmp.moved == ('cam1',)
    assert math.isnan(cmp.cameras[1].relative_shift_mm) and math.isnan(cmp.common_shift_mm)


def test_missing_cameras_and_errors(ring: Rig) -> None:
    cmp = compare_rigs(ring, Rig(ring.cameras[:6]))
    assert cmp.only_in_a == ('cam6', 'cam7') and cmp.only_in_b == ()
    other = Rig((ring.cameras[0].replace(name='zz'),))
    with pytest.raises(ConfigError, match="no camera in common: .*'zz'"):
        compare_rigs(ring, other)
    with pytest.raises(ConfigError, match='tolerances must be > 0'):
        compare_rigs(ring, ring, tol_mm=0.0)


def test_rigid_fit_recovers_a_transform_and_angle() -> None:
    rng = np.random.default_rng(2)
    src = rng.normal(size=(10, 3)) * 100
    R = rotation_from_rvec(np.array([0.1, -0.2, 0.3]))
    Rf, tf = rigid_fit(src, src @ R.T + np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(Rf, R, atol=1e-12)
    np.testing.assert_allclose(tf, [1.0, 2.0, 3.0], atol=1e-9)
    assert rotation_angle_deg(R) == pytest.approx(np.degrees(np.linalg.norm([0.1, -0.2, 0.3])))
    assert rotation_angle_deg(rotation_from_rvec(np.array([0.0, 1e-9, 0.0]))) == pytest.approx(
        np.degrees(1e-9), rel=1e-6
    )


def _publish(out: Path, rig: Rig, method: str, now_s: float, unit: str = 'mm') -> Path:
    write_calibration(
        out,
        rig,
        unit=unit,
        extra={
            'method': method,
            'gates': 'all 14 quality gates passed',
            'errors': {'wand_length_mm': {'mean': 0.25}},
        },
    )
    atomic_write_text(out / 'errors.json', '{}\n')
    atomic_write_text(out / 'coverage.png', 'not really a png')
    return archive_calibration(out, now_s=now_s)


def test_archive_keeps_every_published_calibration(ring: Rig, tmp_path: Path) -> None:
    t = 1_760_000_000.0
    first = _publish(tmp_path, ring, 'airls', t)
    assert first == tmp_path / 'history' / '20251009T085320Z'
    assert sorted(p.name for p in first.iterdir()) == sorted(
        ['calibration.yaml', 'errors.json', 'coverage.png', *(f'{n}.yaml' for n in ring.names)]
    )
    second = _publish(tmp_path, _bump(ring, 'cam3', 5.0, 0.0), 'lm', t)  # same second
    assert second.name == '20251009T085320Z-2'
    third = _publish(tmp_path, ring, 'airls', t + 60)
    entries = list_history(tmp_path)
    assert [e.id for e in entries] == [first.name, second.name, third.name]
    assert [e.method for e in entries] == ['airls', 'lm', 'airls']
    assert entries[1].wand_error_mm == 0.25 and 'gates passed' in entries[1].summary
    assert list_history(tmp_path / 'history')[0].id == first.name
    assert not [p for p in (tmp_path / 'history').iterdir() if p.name.startswith('.')]


def test_a_simulators_truth_is_not_a_history_entry(ring: Rig, tmp_path: Path) -> None:
    # mocap-calib simulate --out sim/ writes sim/truth/calibration.yaml (issue #19)
    write_calibration(tmp_path / 'truth', ring, extra={'provenance': {'simulated': True}})
    assert list_history(tmp_path) == []
    first = _publish(tmp_path / 'cal', ring, 'airls', 1_760_000_000.0)
    (tmp_path / 'cal' / 'history' / 'truth').symlink_to(tmp_path / 'truth')
    assert [e.id for e in list_history(tmp_path / 'cal')] == [first.name]
    # an entry is as readable as the directory mkdir makes (mkdtemp's would be 0o700)
    (tmp_path / 'plain').mkdir()
    assert stat.S_IMODE(first.stat().st_mode) == stat.S_IMODE((tmp_path / 'plain').stat().st_mode)


def test_history_figures_come_from_errors_json_where_the_yaml_lacks_them(
    ring: Rig, tmp_path: Path
) -> None:
    """``mocap-calib calibrate`` keeps the gates summary in errors.json only, the calibrator
    node its wand error: the listing shows both for either."""
    offline, live = tmp_path / 'offline', tmp_path / 'live'
    write_calibration(offline, ring, extra={
        'method': 'airls', 'created': '2025-10-09T08:53:20Z', 'gates_passed': True,
        'provenance': {'version': '0.1.0', 'frame': 'three_axis_frame',
                       'bag': 'bags/paper4_session', 'source': 'auto'},
        'errors': {'wand_length_mm': {'mean': 0.5}}})  # fmt: skip
    atomic_write_text(offline / 'errors.json', json.dumps(
        {'gates': {'passed': True, 'summary': 'all 21 quality gates passed'}}))  # fmt: skip
    (o,) = list_history(archive_calibration(offline).parent)
    assert o.summary == 'all 21 quality gates passed' and o.wand_error_mm == 0.5
    assert o.inputs == 'bag=bags/paper4_session source=auto'
    assert o.created == '2025-10-09T08:53:20Z'
    listed = _cli('history', str(offline)).stdout.splitlines()
    assert '0.500 mm  all 21 quality gates passed' in listed[1]
    assert listed[2].split() == ['inputs:', 'bag=bags/paper4_session', 'source=auto']
    write_calibration(live, ring, extra={'method': 'airls',
                                         'gates': 'all 21 quality gates passed'})  # fmt: skip
    atomic_write_text(live / 'errors.json', json.dumps(
        {'after': {'wand_length_mm': {'mean': 0.125, 'sd': 0.3}}}))  # fmt: skip
    (e,) = list_history(archive_calibration(live).parent)
    assert e.wand_error_mm == 0.125 and e.summary == 'all 21 quality gates passed'
    assert e.inputs == '' and e.created == ''
    atomic_write_text(e.path / 'errors.json', '{not json')
    with pytest.raises(InputError, match=r'errors.json: not a readable errors.json'):
        list_history(live)


def test_archive_leaves_out_an_earlier_runs_figures(ring: Rig, tmp_path: Path) -> None:
    """A run that wrote no errors.json or report (static-only) must not be archived with
    the previous run's."""
    atomic_write_text(tmp_path / 'errors.json', '{}\n')
    atomic_write_text(tmp_path / 'report.html', '<html></html>\n')
    hour_ago = time.time() - 3600
    for name in ('errors.json', 'report.html'):
        os.utime(tmp_path / name, (hour_ago, hour_ago))
    write_calibration(tmp_path, ring, extra={'method': 'dlt', 'gates': 'static only'})
    entry = archive_calibration(tmp_path)
    assert sorted(p.name for p in entry.iterdir()) == sorted(
        ['calibration.yaml', *(f'{n}.yaml' for n in ring.names)])  # fmt: skip
    atomic_write_text(tmp_path / 'errors.json', '{}\n')  # this run's: kept
    assert 'errors.json' in {p.name for p in archive_calibration(tmp_path).iterdir()}
    atomic_write_text(tmp_path / 'session.log', '# mocap_calib/session/1 {}\n')
    kept = archive_calibration(tmp_path, inputs=('session.log',))  # what it was made from
    assert (kept / 'session.log').read_text() == '# mocap_calib/session/1 {}\n'
    with pytest.raises(InputError, match='session.gone: no input file to archive'):
        archive_calibration(tmp_path, inputs=('session.gone',))


def test_archive_without_a_calibration_fails(tmp_path: Path) -> None:
    with pytest.raises(InputError, match='calibration.yaml: no calibration to archive'):
        archive_calibration(tmp_path)
    with pytest.raises(InputError, match='no such directory'):
        list_history(tmp_path / 'missing')


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'mocap_calib.cli', *args],
                          capture_output=True, text=True, timeout=60)  # fmt: skip


def test_history_cli_lists_and_names_the_bumped_camera(ring: Rig, tmp_path: Path) -> None:
    t = 1_760_000_000.0
    a = _publish(tmp_path, ring, 'airls', t)
    b = _publish(tmp_path, _bump(ring, 'cam3', 5.0, 0.2), 'airls', t + 3600)
    r = _cli('history', str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert a.name in r.stdout and b.name in r.stdout and '0.250 mm' in r.stdout
    r = _cli('history', str(tmp_path), '--compare', a.name, b.name[:11], '--check')
    assert r.returncode == 4, r.stdout + r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith('cam3'))
    assert '5.000 mm' in line and '0.2000 deg' in line and 'MOVED' in line
    assert 'moved: cam3' in r.stdout
    r = _cli('history', str(tmp_path), '--compare', a.name, 'current')
    assert r.returncode == 0 and 'MOVED' in r.stdout  # current = the bumped one
    r = _cli('history', str(tmp_path), '--compare', a.name, '2025')
    assert r.returncode == 1 and 'several history entries match' in r.stderr


def test_history_cli_says_when_no_camera_agrees(ring: Rig, tmp_path: Path) -> None:
    moved = ring
    for i, name in enumerate(ring.names):  # every camera bumped its own way
        moved = _bump(moved, name, 10.0 * (i + 1) * (-1) ** i, 0.5 * (i + 1))
    assert compare_rigs(ring, moved).aligned_on == ()
    t = 1_760_000_000.0
    a = _publish(tmp_path, ring, 'airls', t)
    b = _publish(tmp_path, moved, 'airls', t + 3600)
    r = _cli('history', str(tmp_path), '--compare', a.name, b.name)
    assert r.returncode == 0, r.stderr
    assert 'fitted on the best 3 cameras (no camera agrees within the tolerances)' in r.stdout
    assert f'moved: {", ".join(ring.names)}' in r.stdout


def _in_unit(rig: Rig, unit_mm: float) -> Rig:
    """The same rig with its lengths in a unit ``unit_mm`` mm long."""
    return Rig(tuple(c.replace(t_cw_mm=c.t_cw_mm / unit_mm) for c in rig.cameras))


@pytest.mark.parametrize(('unit', 'unit_mm'), [('m', 1000.0), ('cm', 10.0), ('in', 25.4)])
def test_the_tolerance_is_mm_whatever_the_rigs_unit(ring: Rig, unit: str, unit_mm: float) -> None:
    """A rig in m moved 2 mm is a rig whose translations changed by 0.002: with the
    tolerance read in the rig's unit nothing moved (#15)."""
    bumped = _bump(ring, 'cam3', 2.0, 0.0)
    cmp = compare_rigs(
        _in_unit(ring, unit_mm), _in_unit(bumped, unit_mm), tol_mm=1.0, unit_a=unit, unit_b=unit
    )
    assert cmp.moved == ('cam3',)
    cam3 = cmp.cameras[ring.index('cam3')]
    assert cam3.shift_mm == pytest.approx(2.0, abs=1e-6)
    assert cam3.relative_shift_mm == pytest.approx(2.0, abs=0.1)
    # a rig in m against the same rig in mm: nothing moved
    same = compare_rigs(_in_unit(ring, unit_mm), ring, unit_a=unit, unit_b='mm')
    assert same.moved == () and max(c.shift_mm for c in same.cameras) < 1e-6
    assert rig_in_mm(ring, 'mm') is ring
    with pytest.raises(ConfigError, match="calibration B: unknown length unit 'furlong'"):
        compare_rigs(ring, ring, unit_b='furlong')


def test_history_cli_compares_rigs_in_m_in_mm(ring: Rig, tmp_path: Path) -> None:
    t = 1_760_000_000.0
    a = _publish(tmp_path, _in_unit(ring, 1000.0), 'airls', t, unit='m')
    b = _publish(tmp_path, _in_unit(_bump(ring, 'cam3', 2.0, 0.0), 1000.0), 'airls', t + 60, 'm')
    r = _cli('history', str(tmp_path), '--compare', a.name, b.name, '--check')
    assert r.returncode == 4, r.stdout + r.stderr
    assert 'tolerance 1 mm, 0.1 deg; rigs in m and m, shown in mm' in r.stdout
    line = next(x for x in r.stdout.splitlines() if x.startswith('cam3'))
    assert '2.000 mm' in line and 'MOVED' in line
    assert 'moved: cam3' in r.stdout
