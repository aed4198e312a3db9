"""The command's process ends without the interpreter's teardown, its output complete.

:func:`mocap_calib.cli.app.end_process` flushes the standard streams, runs the ``atexit``
handlers and ends by ``os._exit`` when nothing needs the teardown; with another
non-daemon thread alive or rclpy imported it exits as usual. Each case in a fresh
interpreter (``os._exit`` would end pytest). No timing here.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

# An object whose destructor only the interpreter's teardown runs (a module global),
# an atexit handler, 200 kB on stdout (more than a pipe's buffer) and one line on stderr.
_CHILD = r"""
import atexit, os, sys, threading, time

class Torn:
    def __init__(self):
        self.write = os.write  # held: the teardown clears the modules' globals first

    def __del__(self):
        self.write(1, b'teardown ran\n')

KEEP = Torn()
atexit.register(lambda: print('atexit ran'))
if 'thread' in sys.argv:
    def late():
        time.sleep(0.3)
        print('thread done')
    threading.Thread(target=late).start()
if 'rclpy' in sys.argv:
    sys.modules['rclpy'] = type(sys)('rclpy')  # only its presence is looked at
sys.stdout.write('x' * 200_000 + '\n')
print('to stderr', file=sys.stderr)
from mocap_calib.cli.app import end_process
end_process(3)
"""


def _child(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-c', _CHILD, *args], capture_output=True, text=True, timeout=120
    )


def test_end_process_skips_teardown_keeps_output_and_atexit() -> None:
    proc = _child()
    assert proc.returncode == 3, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == 'x' * 200_000
    assert 'atexit ran' in lines
    assert 'teardown ran' not in lines
    assert proc.stderr.strip() == 'to stderr'


def test_end_process_with_a_live_thread_waits_for_it_and_tears_down() -> None:
    proc = _child('thread')
    assert proc.returncode == 3, proc.stderr
    lines = proc.stdout.splitlines()
    assert {'thread done', 'atexit ran', 'teardown ran'} <= set(lines)


def test_end_process_with_rclpy_imported_tears_down() -> None:
    proc = _child('rclpy')
    assert proc.returncode == 3, proc.stderr
    assert {'atexit ran', 'teardown ran'} <= set(proc.stdout.splitlines())


def test_python_m_cli_ends_with_the_commands_status(tmp_path: Path) -> None:
    """``python -m mocap_calib.cli``: a usage error's status 2, a missing file's 1."""
    bad = subprocess.run(
        [sys.executable, '-m', 'mocap_calib.cli', 'calibrate', '--out', str(tmp_path / 'o'),
         '--no-such-option'],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert bad.returncode == 2
    assert 'unrecognized arguments' in bad.stderr
    missing = subprocess.run(
        [sys.executable, '-m', 'mocap_calib.cli', 'calibrate', '--static',
         str(tmp_path / 'none.csv'), '--out', str(tmp_path / 'out')],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert missing.returncode == 1, (missing.stdout, missing.stderr)
    assert missing.stderr.startswith('mocap-calib calibrate: error:')
