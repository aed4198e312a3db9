"""lab.netns: a process stopped by SIGTERM leaves no namespace and no process behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mocap_calib.lab.netns import why_not

WHY_NOT = why_not()

# A user of Network as the tests and benchmarks are: up, a process on host a, a finally.
CHILD = textwrap.dedent("""
    import os, signal, sys, time
    from pathlib import Path
    from mocap_calib.lab.netns import Network

    # as a shell in a terminal starts it: under nohup SIGHUP is inherited ignored, and
    # netns rightly leaves an ignored signal alone (the child would sleep on)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)

    folder = Path(sys.argv[2])
    net = Network(sys.argv[1])
    try:
        net.up(folder)
        proc = net.run(net.a, ['sleep', '600'], dict(os.environ), folder / 'sleep.log',
                       cwd=folder)
        (folder / 'sleep.pid').write_text(str(proc.pid))
        print('up', flush=True)
        time.sleep(600)
    except KeyboardInterrupt:
        sys.exit(143)
    finally:
        net.down()
""")


def _namespaces() -> set[str]:
    out = subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True, check=True)
    return {line.split()[0] for line in out.stdout.splitlines() if line.strip()}


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.skipif(bool(WHY_NOT), reason=WHY_NOT or 'runs')
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_removes_the_namespaces_and_their_processes(
    tmp_path: Path, sig: signal.Signals
) -> None:
    """What bench/under_load.sh does to its command on Ctrl-C or SIGTERM (SIGTERM): before,
    Python died at once and the namespaces and the process in them stayed."""
    tag = f't{os.getpid() % 100000}'
    names = {f'mca{tag}', f'mcb{tag}'}
    child = subprocess.Popen([sys.executable, '-c', CHILD, tag, str(tmp_path)],
                             stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == 'up', 'the child did not bring the network up'
        assert names <= _namespaces()
        pid = int((tmp_path / 'sleep.pid').read_text())
        child.send_signal(sig)
        assert child.wait(timeout=120) == 143  # it ran its finally
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert not names & _namespaces(), sorted(names & _namespaces())
    assert _gone(pid)
