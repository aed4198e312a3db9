"""``calibrate`` imports only what the calibration needs (issue #18: the whole command).

The report (matplotlib) is drawn by a background process after the calibration is
published, and a CSV calibration needs no ROS: the command's own process must never load
matplotlib, rclpy, a bag reader or cv2's GUI, nor the wand-only calibration, whatever a
refactoring imports at module level. No timing here: the modules the process holds once
``main`` returned.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from mocap_calib.cli import main

#: Top-level packages the calibrate command's process must not import.
NOT_IMPORTED = ('matplotlib', 'rclpy', 'rosbags', 'rosbag2_py', 'mcap', 'PIL', 'pandas')

#: scipy's subpackages the command does not need (its solver is its own): ~8 ms of CPU for
#: scipy.sparse, ~0.2 s for scipy.optimize, whatever a module imports at its top. With the
#: ahead-of-time kernels (numba not imported) no scipy module at all: the DLT's RQ and the
#: LM's Cholesky are numpy's (scipy.linalg cost ~0.2 s, with numpy.f2py and numpy.testing
#: through scipy._lib); numba's JIT imports scipy.linalg itself.
NOT_IMPORTED_SUBPACKAGES = ('scipy.sparse', 'scipy.optimize', 'scipy.spatial', 'scipy.stats')

#: Our packages the static frame and wand command does not need: the wand-only calibration
#: (its four modules, ~6 ms of a cold process; the report reads its world-frame kind from
#: core.geometry.frames).
NOT_IMPORTED_OURS = ('mocap_calib.core.wand',)

_DRIVER = r"""
import json, sys
from mocap_calib.cli import main
status = main(sys.argv[1:])
from mocap_calib.core import compiled
print(json.dumps({'status': status, 'kernels': compiled.status().path,
                  'modules': sorted({m.split('.')[0] for m in sys.modules}),
                  'scipy': sorted({'.'.join(m.split('.')[:2]) for m in sys.modules
                                   if m.startswith('scipy.')}),
                  'ours': sorted(m for m in sys.modules if m.startswith('mocap_calib.'))}))
"""


def _wait_gone(pid: int, timeout_s: float = 600.0) -> None:
    """Wait until the detached report process ``pid`` ended (not our child)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)


def test_calibrate_imports_no_report_or_ros_package(tmp_path: Path) -> None:
    sim = tmp_path / 'sim'
    assert main(['simulate', '--out', str(sim), '--seed', '2', '--wand-frames', '60',
                 '--validation-frames', '20']) == 0  # fmt: skip
    out = tmp_path / 'out'
    proc = subprocess.run(
        [sys.executable, '-c', _DRIVER, 'calibrate', '--static', str(sim / 'static.csv'),
         '--wand', str(sim / 'wand.csv'), '--validate', f'{sim / "val390.csv"}:390',
         '--image-size', '1280x1024', '--out', str(out)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    m = re.search(r'in the background, pid (\d+)', proc.stdout)
    assert m is not None, proc.stdout
    _wait_gone(int(m.group(1)))
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got['status'] in (0, 3), proc.stdout
    assert (out / 'calibration.yaml').exists() or (out / 'candidate' / 'calibration.yaml').exists()
    loaded = sorted(set(NOT_IMPORTED) & set(got['modules']))
    assert not loaded, f'calibrate imported {loaded} in its own process'
    loaded = sorted(set(NOT_IMPORTED_SUBPACKAGES) & set(got['scipy']))
    assert not loaded, f'calibrate imported {loaded} in its own process'
    if got['kernels'] == 'aot':
        loaded = sorted({'numba', 'scipy'} & set(got['modules']))
        assert not loaded, f'calibrate imported {loaded} in its own process: {got["scipy"]}'
    loaded = sorted(
        {p for p in NOT_IMPORTED_OURS for m in got['ours'] if m == p or m.startswith(p + '.')}
    )
    assert not loaded, f'calibrate imported {loaded} in its own process'
