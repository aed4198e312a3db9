"""``./run`` leaves the caller's working directory alone: relative paths mean what they
mean in the user's shell (issue #19), and the suite runs from any directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / 'run'


def _run(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    return subprocess.run(
        [str(RUN), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=240
    )


def test_cli_paths_resolve_against_the_callers_directory(tmp_path: Path) -> None:
    work = tmp_path / 'my work'  # a space too
    work.mkdir()
    sim, cal = f'sim_{tmp_path.name}', f'cal_{tmp_path.name}'  # names the clone cannot have
    done = _run(work, 'mocap-calib', 'simulate', '--preset', 'paper4', '--seed', '0',
                '--static-frames', '5', '--wand-frames', '20', '--validation-frames', '0',
                '--out', f'{sim}/')  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (work / sim / 'static.csv').is_file()
    done = _run(work, 'mocap-calib', 'calibrate', '--static', f'{sim}/static.csv', '--out',
                f'{cal}/', '--method', 'dlt')  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (work / cal / 'calibration.yaml').is_file()
    assert f'{cal}/calibration.yaml' in done.stdout  # reported as the user typed it
    assert not (ROOT / sim).exists() and not (ROOT / cal).exists()
    # an input that is not there is named as given, relative to the caller
    done = _run(work, 'mocap-calib', 'calibrate', '--static', 'nothing.csv', '--out', 'x/')
    assert done.returncode != 0 and 'nothing.csv' in done.stderr
    assert not (work / 'x' / 'calibration.yaml').exists()


def test_run_test_works_from_another_directory(tmp_path: Path) -> None:
    # the repository's pytest configuration and the test's own data are found from /tmp
    done = _run(tmp_path, 'test', '-q', '-p', 'no:cacheprovider',
                str(ROOT / 'test' / 'core' / 'test_advice.py'))  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert ' passed' in done.stdout
    assert not list(tmp_path.glob('.pytest_cache'))


def test_one_blas_thread_by_default_and_the_callers_choice_kept(tmp_path: Path) -> None:
    """./run sets one BLAS / OpenMP thread (bench/bench_blas_threads.py) unless set."""
    show = "import os; print([os.environ.get(k) for k in ('OPENBLAS_NUM_THREADS', " \
           "'OMP_NUM_THREADS', 'MKL_NUM_THREADS')])"  # fmt: skip
    env = {k: v for k, v in os.environ.items() if not k.endswith('_NUM_THREADS')}
    env.pop('PYTHONPATH', None)
    done = subprocess.run([str(RUN), 'python', '-c', show], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=240)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "['1', '1', '1']"
    env['OPENBLAS_NUM_THREADS'] = '2'
    done = subprocess.run([str(RUN), 'python', '-c', show], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=240)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "['2', '1', '1']"


@pytest.mark.skipif(not Path('/proc/self/task').is_dir(), reason='counts threads in /proc')
def test_the_package_sets_one_blas_thread_outside_run(tmp_path: Path) -> None:
    """Outside ./run (a colcon install, ``ros2 launch``, the venv's ``mocap-calib``) the
    BLAS pool started a thread per core: importing mocap_calib before numpy now sets one
    thread (OpenBLAS then starts no worker thread), and the caller's own setting stands."""
    show = ('import os, mocap_calib, numpy; numpy.ones((64, 64)) @ numpy.ones((64, 64)); '
            "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'], "
            "len(os.listdir('/proc/self/task')))")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if not k.endswith('_NUM_THREADS')}
    env['PYTHONPATH'] = str(ROOT)
    done = subprocess.run([sys.executable, '-c', show], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=240)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ['1', '1', '1']  # one thread in the process
    env['OPENBLAS_NUM_THREADS'] = '2'
    done = subprocess.run([sys.executable, '-c', show], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=240)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[:2] == ['2', '1']
