"""The kernels built ahead of time (core.compiled) against numba's JIT.

One process per path (the choice is made once, at a kernel module's import): a
calibration through the extension and one through the JIT give the same rig to the last
bit; a call whose types fit no built entry goes to the JIT and is recorded; an extension
built from other sources, for another CPU or not built at all is not loaded, and says
why. Under ``./run test`` (its venv) the extension must be there: ``./run setup`` builds
it, and a build that failed only warns.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core import compiled
from mocap_calib.core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]

_CALIBRATE = """
import json, sys
import numpy as np
from mocap_calib.core import compiled
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, simulate_session

session = simulate_session(
    SimConfig(preset='ring8', wand_frames=150, validation_frames=0, validation_lengths_mm=()),
    np.random.default_rng(23),
)
sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
result = calibrate_offline(
    session.static.observations, session.wand.observations, THREE_AXIS_FRAME, sizes,
    PipelineConfig(method='airls'),
)
rig = result.refined.rig
np.savez(sys.argv[1], K=np.stack([c.K for c in rig.cameras]),
         dist=np.stack([c.dist for c in rig.cameras]),
         R=np.stack([c.R_cw for c in rig.cameras]), t=np.stack([c.t_cw_mm for c in rig.cameras]))
print(json.dumps({**compiled.status().as_dict(), 'numba': 'numba' in sys.modules}))
"""


def _aot_here() -> bool:
    return compiled.status().path == 'aot'


needs_aot = pytest.mark.skipif(
    not _aot_here(), reason=f'no current extension: {compiled.status().reason}'
)


def _run(code: str, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    full = {k: v for k, v in os.environ.items() if k not in ('MOCAP_CALIB_AOT',)}
    full.update(env)
    return subprocess.run(
        [sys.executable, '-c', code, *args], env=full, capture_output=True, text=True,
        check=False, timeout=600,
    )  # fmt: skip


def test_setup_built_the_kernels() -> None:
    """``./run setup`` builds the extension; under its venv a test run without it fails
    (the build's failure is only a warning there, so that a user can still calibrate)."""
    if Path(sys.prefix).resolve() != (ROOT / '.venv').resolve():
        pytest.skip('not the ./run venv')
    if os.environ.get('MOCAP_CALIB_AOT') == '0' or os.environ.get('MOCAP_CALIB_NUMBA') == '0':
        pytest.skip('the JIT or the numpy paths asked for')
    failed = ROOT / '.venv' / '.mocap_calib' / 'aot.failed'
    log = ROOT / '.venv' / '.mocap_calib' / 'logs' / 'aot.log'
    why = log.read_text(errors='replace')[-2000:] if failed.exists() and log.exists() else ''
    assert _aot_here(), f'{compiled.status().reason}\n{why}'


@needs_aot
def test_a_calibration_is_equal_to_the_bit_on_both_paths(tmp_path: Path) -> None:
    runs = {}
    for path, env in (('aot', {}), ('jit', {'MOCAP_CALIB_AOT': '0'})):
        out = tmp_path / f'{path}.npz'
        proc = _run(_CALIBRATE, str(out), **env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        state = json.loads(proc.stdout.strip().splitlines()[-1])
        assert state['path'] == path and not state['fallbacks'], state
        assert state['numba'] is (path == 'jit'), 'the extension path imported numba'
        runs[path] = np.load(out)
    for key in ('K', 'dist', 'R', 't'):
        np.testing.assert_array_equal(runs['aot'][key], runs['jit'][key], err_msg=key)


@needs_aot
def test_a_call_no_entry_fits_goes_to_the_jit() -> None:
    """A strided view and another dtype are what numba's unboxing would misread (it
    checks only the item size): they go to the JIT, with the same numbers."""
    from mocap_calib.core.geometry import kernels

    rng = np.random.default_rng(3)
    xy = rng.normal(scale=0.3, size=(40, 2))
    dist = np.tile([0.1, -0.05, 0.001, -0.002, 0.01], (40, 1))
    want = np.empty_like(xy)
    kernels.undistort_rows(xy, dist, 20, 1e-12, want)
    assert not compiled.status().fallbacks
    wide = np.zeros((40, 4))
    wide[:, ::2] = xy  # a (40, 2) view with a stride of 2 columns
    got = np.empty_like(xy)
    kernels.undistort_rows(wide[:, ::2], dist, 20, 1e-12, got)
    np.testing.assert_array_equal(got, want)
    fallbacks = compiled.status().fallbacks
    assert fallbacks and 'undistort_rows(float64[2d,A]' in fallbacks[0], fallbacks
    got32 = np.empty_like(xy)
    kernels.undistort_rows(xy, dist.astype(np.float32).astype(np.float64), 20, 1e-12, got32)
    kernels.undistort_rows(xy, dist.astype(np.float32), 20, 1e-12, got)
    np.testing.assert_allclose(got, got32, rtol=1e-12, atol=0)  # the JIT's float32 signature
    assert any('float32[2d,C]' in f for f in compiled.status().fallbacks)


@needs_aot
def test_strict_names_the_kernel_and_its_types() -> None:
    code = (
        'import numpy as np\n'
        'from mocap_calib.core.geometry import kernels\n'
        'xy = np.zeros((4, 4))[:, ::2]\n'
        'kernels.undistort_rows(xy, np.zeros((4, 5)), 20, 1e-12, np.empty((4, 2)))\n'
    )
    proc = _run(code, MOCAP_CALIB_AOT='strict')
    assert proc.returncode != 0
    assert 'kernel mocap_calib.core.geometry.kernels.undistort_rows' in proc.stderr
    assert '(float64[2d,A], float64[2d,C], int, float, float64[2d,C])' in proc.stderr


@needs_aot
@pytest.mark.parametrize(
    ('change', 'reason'),
    [
        ('source', 'sources changed since the build: core/geometry/kernels.py'),
        ('cpu', 'built for another cpu'),
        ('numpy', 'built for another numpy'),
        ('missing', 'not built'),
        ('garbled', 'unreadable'),
    ],
)
def test_an_extension_not_current_is_not_loaded(tmp_path: Path, change: str, reason: str) -> None:
    """Copied into another directory and changed there: the check says why, exits 1,
    and the kernels take the JIT."""
    manifest = json.loads((compiled.AOT_DIR / 'manifest.json').read_text())
    shutil.copy(compiled.AOT_DIR / manifest['extension'], tmp_path / manifest['extension'])
    if change == 'source':
        manifest['sources']['core/geometry/kernels.py'] = '0' * 64
    elif change in ('cpu', 'numpy'):
        manifest[change] = 'another'
    text = json.dumps(manifest) if change != 'garbled' else json.dumps(manifest)[:-9]
    if change != 'missing':
        (tmp_path / 'manifest.json').write_text(text)
    proc = subprocess.run(
        [sys.executable, '-m', 'mocap_calib.core.compiled', 'check'],
        env={**os.environ, 'MOCAP_CALIB_AOT_DIR': str(tmp_path)},
        capture_output=True, text=True, check=False, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert proc.stdout.startswith('jit: ') and reason in proc.stdout, proc.stdout


@needs_aot
def test_the_same_extension_elsewhere_is_loaded(tmp_path: Path) -> None:
    manifest = json.loads((compiled.AOT_DIR / 'manifest.json').read_text())
    for name in ('manifest.json', manifest['extension']):
        shutil.copy(compiled.AOT_DIR / name, tmp_path / name)
    proc = subprocess.run(
        [sys.executable, '-m', 'mocap_calib.cli', 'kernels'],
        env={**os.environ, 'MOCAP_CALIB_AOT_DIR': str(tmp_path)},
        capture_output=True, text=True, check=False, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.splitlines() == ['kernels: aot', f'extension directory: {tmp_path}']


def test_build_refuses_the_extension_path() -> None:
    """A build needs the kernels as numba's: in a process that loaded the extension it
    refuses, naming the switch (``python -m mocap_calib.core.compiled build`` sets it)."""
    if not _aot_here():
        pytest.skip('the JIT path: a build would run (40 s)')
    with pytest.raises(ConfigError, match='MOCAP_CALIB_AOT=0'):
        compiled.build(Path('/nonexistent'))


@needs_aot
@pytest.mark.parametrize(('env', 'path'), [('', 'jit'), ('1', 'aot')])
def test_a_node_process_prefers_the_jit(env: str, path: str) -> None:
    """run_node's prefer_jit: the JIT's kernels release the GIL for a node's other
    threads; MOCAP_CALIB_AOT=1 keeps the extension. The same numbers either way."""
    code = (
        'import json, sys\n'
        'import numpy as np\n'
        'from mocap_calib.core import compiled\n'
        'from mocap_calib.core.geometry import kernels\n'
        'xy = np.full((3, 2), 0.2); d = np.tile([0.1, 0.0, 0.0, 0.0, 0.0], (3, 1))\n'
        'out = np.empty((3, 2))\n'
        'kernels.undistort_rows(xy, d, 20, 1e-12, out)\n'
        "compiled.prefer_jit('a test node')\n"
        'again = np.empty((3, 2))\n'
        'kernels.undistort_rows(xy, d, 20, 1e-12, again)\n'
        'print(json.dumps({**compiled.status().as_dict(), "numba": "numba" in sys.modules,\n'
        '                  "same": bool((out == again).all())}))\n'
    )
    proc = _run(code, **({'MOCAP_CALIB_AOT': env} if env else {}))
    assert proc.returncode == 0, proc.stderr[-2000:]
    state = json.loads(proc.stdout.strip().splitlines()[-1])
    assert state['path'] == path and state['numba'] is (path == 'jit') and state['same'], state
    assert state['reason'] == ('a test node' if path == 'jit' else '')
