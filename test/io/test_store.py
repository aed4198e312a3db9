"""The calibration store: one writer, one generation, repair by whoever opens it next.

The fault tests run real processes: two writers at once (nothing lost), and a writer
killed with SIGKILL at seeded points of its publication (every call that renames,
links or syncs is a point; the kill is made by the writer itself at the N-th such call,
so the outcome does not depend on timing).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from mocap_calib.core.errors import ConfigError, InputError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.io.export import archive_calibration, history_entry, list_history
from mocap_calib.io.store import (
    CalibrationStore,
    StoreBusyError,
    check_camera_names,
    current_generation,
    open_store,
)
from mocap_calib.io.yamlfiles import read_calibration, write_calibration
from mocap_calib.lab.simulate import make_rig


def _quiet(_msg: str) -> None:
    pass


def _rig(n: int = 4, seed: int = 1) -> Rig:
    rig = make_rig('ring8' if n > 4 else 'paper4', np.random.default_rng(seed))
    return Rig(rig.cameras[:n])


def _publish(store: CalibrationStore, rig: Rig, tag: str) -> str:
    with store.stage() as stage:
        write_calibration(stage.dir, rig, extra={'tag': tag})
        (stage.dir / 'errors.json').write_text(json.dumps({'tag': tag}))
    assert stage.generation is not None
    return stage.generation.id


def test_a_publication_is_one_generation_with_links_where_users_expect_them(
    tmp_path: Path,
) -> None:
    store = CalibrationStore(tmp_path / 'cal', log=_quiet)
    rig = _rig()
    gen_id = _publish(store, rig, 'A')
    out = store.root
    assert (out / 'calibration.yaml').is_symlink()
    assert read_calibration(out / 'calibration.yaml').names == rig.names
    for cam in rig.names:  # camera_info files beside calibration.yaml, as before
        assert yaml.safe_load((out / f'{cam}.yaml').read_text())['camera_name'] == cam
    assert json.loads((out / 'errors.json').read_text()) == {'tag': 'A'}
    gen = store.current()
    assert gen is not None and gen.id == gen_id and gen.seq == 1
    assert store.verify(gen) == []  # every file as its manifest says
    (entry,) = list_history(out)
    assert entry.id == gen_id and '.generation' not in entry.files
    assert history_entry(out).id == gen_id  # 'current'
    assert archive_calibration(out) == gen.path  # already archived: no copy


def test_a_camera_named_like_the_rig_file_is_refused(tmp_path: Path) -> None:
    rig = _rig()
    bad = Rig((rig.cameras[0].replace(name='calibration'), *rig.cameras[1:]))
    with pytest.raises(ConfigError, match=r"camera 'calibration': its camera_info file"):
        write_calibration(tmp_path / 'plain', bad)
    store = CalibrationStore(tmp_path / 'cal', log=_quiet)
    with pytest.raises(ConfigError, match=r"camera 'Calibration'"):
        check_camera_names(['cam0', 'Calibration'], store.root)
    _publish(store, rig, 'A')
    with pytest.raises(ConfigError, match='calibration'):
        _publish(store, bad, 'B')
    assert read_calibration(store.root / 'calibration.yaml').names == rig.names  # intact
    assert not [p for p in (store.root / 'history').iterdir() if p.name.startswith('.')]


def test_cameras_no_longer_in_the_rig_lose_their_links_and_stay_in_history(
    tmp_path: Path,
) -> None:
    store = CalibrationStore(tmp_path / 'cal', log=_quiet)
    big = _rig(8)
    first = _publish(store, big, 'eight')
    _publish(store, Rig(big.cameras[:4]), 'four')
    names = {p.name for p in store.root.iterdir()}
    assert {f'{c}.yaml' for c in big.names[:4]} <= names
    assert not {f'{c}.yaml' for c in big.names[4:]} & names
    assert (store.root / 'history' / first / f'{big.names[7]}.yaml').is_file()


def test_an_older_directory_becomes_a_store_without_losing_a_file(tmp_path: Path) -> None:
    out = tmp_path / 'cal'
    rig = _rig()
    write_calibration(out, rig, extra={'tag': 'old'})  # the layout before the store
    archive_calibration(out)  # ... with its history entry
    write_calibration(out, rig, extra={'tag': 'older-layout'})
    stray = _rig(8).cameras[6]
    write_calibration(tmp_path / 'x', Rig((stray,)))
    (out / f'{stray.name}.yaml').write_bytes((tmp_path / 'x' / f'{stray.name}.yaml').read_bytes())
    (out / 'notes.txt').write_text('mine')
    logged: list[str] = []
    store = open_store(out, log=logged.append)
    assert any('older layout' in m for m in logged), logged
    assert (out / 'calibration.yaml').is_symlink()
    assert yaml.safe_load((out / 'calibration.yaml').read_text())['tag'] == 'older-layout'
    aside = list((out / 'aside').rglob(f'{stray.name}.yaml'))  # moved aside, not deleted
    assert len(aside) == 1 and (out / 'notes.txt').read_text() == 'mine'
    assert (out / 'calibration.yaml.prev').is_file()  # the older layout's backup, untouched
    assert [e.id for e in list_history(out)][0] != store.current().id  # type: ignore[union-attr]
    assert len(list_history(out)) == 2
    again: list[str] = []
    open_store(out, log=again.append)
    assert again == []  # nothing left to repair


def test_a_directory_whose_newest_entry_equals_it_adopts_that_entry(tmp_path: Path) -> None:
    out = tmp_path / 'cal'
    write_calibration(out, _rig(), extra={'tag': 'old'})
    entry = archive_calibration(out)
    store = open_store(out, log=_quiet)
    assert store.current() is not None and store.current().path == entry  # type: ignore[union-attr]
    assert len(list_history(out)) == 1


def test_report_drawn_again_goes_into_the_current_generation(tmp_path: Path) -> None:
    store = CalibrationStore(tmp_path / 'cal', log=_quiet)
    _publish(store, _rig(), 'A')
    with store.amend_current() as folder:
        assert folder is not None
        (folder / 'report.html').write_text('<html></html>')
    assert (store.root / 'report.html').is_symlink()
    gen = store.current()
    assert gen is not None and 'report.html' in gen.files and store.verify(gen) == []


def test_an_empty_generation_is_not_published(tmp_path: Path) -> None:
    store = CalibrationStore(tmp_path / 'cal', log=_quiet)
    with pytest.raises(InputError, match='without calibration.yaml is not published'):
        with store.stage():
            pass
    assert store.current() is None
    assert list((store.root / 'history').iterdir()) == []


# -- the lock -------------------------------------------------------------------------

HOLDER = """
import sys
from mocap_calib.io.store import CalibrationStore
store = CalibrationStore(sys.argv[1], purpose='test holder')
with store.lock():
    print('held', flush=True)
    sys.stdin.readline()
"""


def test_a_second_writer_waits_then_is_refused_naming_the_holder(tmp_path: Path) -> None:
    out = tmp_path / 'cal'
    holder = subprocess.Popen(
        [sys.executable, '-c', HOLDER, str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == 'held'
        told: list[str] = []
        store = CalibrationStore(out, wait_s=0.3, on_wait=told.append, log=_quiet)
        with pytest.raises(StoreBusyError, match=rf'pid {holder.pid}, test holder.*nothing was'):
            _publish(store, _rig(), 'A')
        assert len(told) == 1 and f'pid {holder.pid}' in told[0] and 'waiting' in told[0]
        assert store.current() is None
    finally:
        assert holder.stdin is not None
        holder.stdin.write('\n')
        holder.stdin.close()
        holder.wait(timeout=30)
    _publish(store, _rig(), 'A')  # released: the next writer goes ahead
    assert store.current() is not None


WRITER = """
import json, sys
from pathlib import Path
from mocap_calib.io.store import CalibrationStore
out, tag, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
cams = [f'cam{i}' for i in range(4)]
store = CalibrationStore(out, purpose=f'writer {tag}', on_wait=lambda m: None,
                         log=lambda m: None)
for i in range(n):
    version = f'{tag}{i}'
    with store.stage() as stage:
        for c in cams:
            (stage.dir / f'{c}.yaml').write_text(
                f'camera_name: {c}\\ncamera_matrix: {{}}\\nversion: {version}\\n')
        (stage.dir / 'errors.json').write_text(json.dumps({'version': version}))
        (stage.dir / 'calibration.yaml').write_text(
            'version: ' + version + '\\ncameras:\\n' + ''.join(f'- name: {c}\\n' for c in cams))
"""


def _versions(folder: Path) -> set[str]:
    """The version every file of a set says it is (one element when consistent)."""
    seen = {str(yaml.safe_load((folder / 'calibration.yaml').read_text())['version'])}
    seen.add(json.loads((folder / 'errors.json').read_text())['version'])
    for c in range(4):
        seen.add(str(yaml.safe_load((folder / f'cam{c}.yaml').read_text())['version']))
    return seen


def test_two_concurrent_writers_lose_nothing(tmp_path: Path) -> None:
    out = tmp_path / 'cal'
    n = 4
    writers = [
        subprocess.Popen([sys.executable, '-c', WRITER, str(out), tag, str(n)])
        for tag in ('a', 'b')
    ]
    for w in writers:
        assert w.wait(timeout=120) == 0
    store = open_store(out, log=_quiet)
    gens = store.generations()
    published = sorted(v for g in gens for v in _versions(g.path))
    assert published == sorted(f'{t}{i}' for t in 'ab' for i in range(n))  # all 8, once each
    assert [g.seq for g in gens] == list(range(1, 2 * n + 1))
    cur = store.current()
    assert cur is not None and cur.seq == 2 * n
    assert _versions(out) == _versions(cur.path)  # the links show the current set
    assert all(store.verify(g) == [] for g in gens)


CRASHER = WRITER.replace(
    'out, tag, n = sys.argv[1], sys.argv[2], int(sys.argv[3])',
    textwrap.dedent("""
    import os, shutil, signal, time
    out, tag, n, kill_at = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    # a fixed clock per writer: the two publications never share a second (a shared one
    # adds a rename attempt), so every run has the same calls
    real_gmtime = time.gmtime
    time.gmtime = lambda *a: real_gmtime(1_800_000_000 + 100 * ord(tag))
    calls = [0]
    def counted(fn):
        def wrapper(*a, **k):
            calls[0] += 1
            if calls[0] == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            return fn(*a, **k)
        return wrapper
    for name in ('replace', 'rename', 'symlink', 'fsync', 'unlink', 'mkdir'):
        setattr(os, name, counted(getattr(os, name)))
    atexit_calls = lambda: print(calls[0], flush=True)
    import atexit; atexit.register(atexit_calls)
    """),
)


def _run_crasher(out: Path, tag: str, kill_at: int) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-c', CRASHER, str(out), tag, '1', str(kill_at)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_kill_9_anywhere_in_a_publication_leaves_the_old_set_or_the_new(tmp_path: Path) -> None:
    # How many kill points one publication over an existing store has.
    probe = tmp_path / 'probe'
    assert _run_crasher(probe, 'o', 0).returncode == 0
    done = _run_crasher(probe, 'n', 0)
    assert done.returncode == 0, done.stderr
    points = int(done.stdout.split()[-1])
    assert points > 10
    rng = np.random.default_rng(16)
    chosen = sorted({1, points, *rng.choice(np.arange(2, points), size=10, replace=False)})
    outcomes = {'old': 0, 'new': 0}
    for k in chosen:
        out = tmp_path / f'kill{k}'
        assert _run_crasher(out, 'o', 0).returncode == 0  # the published set before
        crashed = _run_crasher(out, 'n', int(k))
        assert crashed.returncode == -signal.SIGKILL, (k, crashed.stderr)
        # A reader before any repair: the set behind 'current' is one version, whole.
        before = current_generation(out)
        assert before is not None and len(_versions(before.path)) == 1, k
        # The next one to open the store repairs it: old or new, never a mix.
        store = open_store(out, log=_quiet)
        cur = store.current()
        assert cur is not None and store.verify(cur) == [], k
        (version,) = _versions(out)
        assert version in ('o0', 'n0'), k
        assert _versions(cur.path) == {version}
        outcomes['old' if version == 'o0' else 'new'] += 1
        leftovers = [p for p in out.rglob('*.tmp')]
        assert leftovers == [], (k, leftovers)
        assert all(store.verify(g) == [] for g in store.generations())
        assert {p.name for p in (out / 'history').iterdir()} == {g.id for g in store.generations()}
    assert outcomes['old'] and outcomes['new']  # both sides of the commit were hit
    print(f'kill -9 at {len(chosen)} of {points} points: {outcomes}')


def test_a_store_moved_elsewhere_still_reads(tmp_path: Path) -> None:
    """The links are relative: the store can be moved or copied whole."""
    store = CalibrationStore(tmp_path / 'cal', log=_quiet)
    _publish(store, _rig(), 'A')
    os.rename(tmp_path / 'cal', tmp_path / 'moved')
    assert read_calibration(tmp_path / 'moved' / 'calibration.yaml').names == _rig().names
    assert open_store(tmp_path / 'moved', log=_quiet).current() is not None
