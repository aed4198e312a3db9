"""The calibration report drawn after the result is published, in a process of its own.

Drawing ``report.html`` (matplotlib: layout, coverage heatmaps, histograms) takes longer
than the calibration itself (measured with ``bench/bench_cli.py``). So ``calibrate``
writes the calibration (published, or kept as a candidate), the numbers behind the
report (``report_data.npz``, via :func:`mocap_calib.io.report.write_report_data`) and
``errors.json``, then starts ``mocap-calib report DIR`` as a detached process and returns:
the report is never between the user and the calibration. The child draws the page from
the files alone (the same page as in-process), then archives a published calibration
into the history (:func:`mocap_calib.io.export.archive_calibration`, which copies the
report's figures with it). Its output goes to ``DIR/report.log``.

``--report wait`` draws it before returning, as a script that opens the page right after
the command needs; ``--report none`` draws none.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from mocap_calib.core.errors import InputError

__all__ = ['REPORT_LOG', 'start_report_process']

#: The background report's stdout and stderr, beside the report.
REPORT_LOG = 'report.log'


def start_report_process(target: Path, *, archive: bool, frame: Path | None = None) -> int:
    """Start ``mocap-calib report TARGET [--archive] [--frame FILE]`` detached; its pid.

    Args:
        target: the directory the calibration was written to (``out`` or
            ``out/candidate``), with ``report_data.npz`` and ``errors.json`` in it.
        archive: then archive TARGET's calibration into ``TARGET/history``.
        frame: the static object YAML the calibration used (None: the paper's frame).

    Raises:
        InputError: the log cannot be created or the process not started (named).
    """
    cmd = [sys.executable, '-m', 'mocap_calib.cli', 'report', str(target)]
    if archive:
        cmd.append('--archive')
    if frame is not None:
        cmd += ['--frame', str(Path(frame).resolve())]
    log = target / REPORT_LOG
    try:
        with open(log, 'wb') as out:
            proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # survives the terminal; never the caller's child
                close_fds=True,
            )
    except OSError as err:
        raise InputError(f'{log}: cannot start the background report: {err}') from err
    return int(proc.pid)
