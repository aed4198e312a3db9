"""The ``mocap-calib`` command: thin verbs over ``mocap_calib.core`` and ``mocap_calib.io``.

Every verb parses its options, reads files through ``io``, calls the core, writes
results through ``io`` and prints a short summary. A :class:`MocapCalibError` ends the
command with one line on stderr and exit status 1; no traceback. The verbs live in one
module per group of commands (``calibrate``, ``live``, ``bags``, ``formats``, ``history``,
``validate``, ``lab``), each with its own arguments, as ros2cli's verbs are.
"""

from __future__ import annotations

import argparse
import atexit
import logging
import os
import sys
import threading
from collections.abc import Sequence
from typing import NoReturn

from mocap_calib import __version__
from mocap_calib.cli import bags, calibrate, formats, history, kernels, lab, live, validate
from mocap_calib.cli.common import Handler, Verb
from mocap_calib.cli.progress import clear_lines
from mocap_calib.cli.startup import pause, start_up_done
from mocap_calib.core.errors import MocapCalibError
from mocap_calib.heap import keep_freed_memory

__all__ = ['COMMANDS', 'build_parser', 'end_process', 'main', 'run']

ORDER: tuple[str, ...] = (
    'simulate',
    'calibrate',
    'match',
    'detect',
    'demo',
    'replay',
    'record',
    'make-bag',
    'live',
    'status',
    'trigger',
    'cancel',
    'export',
    'import-wide',
    'history',
    'validate',
    'experiments',
    'report',
    'kernels',
)
"""The commands in the order ``mocap-calib --help`` lists them."""

_VERBS: dict[str, Verb] = {
    **lab.VERBS,
    **calibrate.VERBS,
    **bags.VERBS,
    **live.VERBS,
    **formats.VERBS,
    **history.VERBS,
    **validate.VERBS,
    **kernels.VERBS,
}

COMMANDS: dict[str, Handler] = {name: _VERBS[name][1] for name in ORDER}
"""Command name -> the function that runs it (returns the exit status)."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    parser = argparse.ArgumentParser(
        prog='mocap-calib',
        description='Calibrate a multi-camera motion-capture rig (3-axis frame + wand, AIRLS).',
    )
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    parser.add_argument('-v', '--verbose', action='store_true', help='log progress details')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name in ORDER:
        _VERBS[name][0](sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the process exit status."""
    keep_freed_memory()  # freed arrays' pages reused, not faulted in again (mocap_calib.heap)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command != 'calibrate':
        start_up_done()  # calibrate ends its start-up in the pipeline (cli.startup)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format='%(levelname)s %(name)s: %(message)s',
    )
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return COMMANDS[args.command](args)
    except MocapCalibError as err:
        clear_lines()
        print(f'mocap-calib {args.command}: error: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        clear_lines()
        print(f'mocap-calib {args.command}: interrupted', file=sys.stderr)
        return 130
    except Exception as err:  # a bug, not bad input: one line, the traceback on request
        clear_lines()
        if args.verbose:
            raise
        print(
            f'mocap-calib {args.command}: internal error: {type(err).__name__}: {err} '
            '(run again with -v for the traceback, and please report it)',
            file=sys.stderr,
        )
        return 2
    finally:
        start_up_done()  # whichever way the command ended


def run(argv: Sequence[str] | None = None) -> NoReturn:
    """The process's entry point (``mocap-calib``, ``python -m mocap_calib.cli``).

    :func:`main` with the garbage collector paused for the command's start-up
    (:mod:`mocap_calib.cli.startup`), then :func:`end_process` with its status. An
    exception or a ``SystemExit`` out of :func:`main` (``--help``, a usage error, ``-v``'s
    traceback) ends the process as usual. In-process callers (the tests) call :func:`main`.
    """
    pause()
    end_process(main(argv))


def end_process(status: int) -> NoReturn:
    """End this process with exit ``status``, without the interpreter's teardown when safe.

    Python's teardown (every module cleared, each object freed, a last garbage
    collection) cost a ``calibrate --static --wand`` process ~0.3 s of CPU once numba's
    kernels were loaded (numba's typing and target registries, ~120,000 objects), about
    15 % of the paper4 command, and it releases nothing the operating system does not.
    So, when no other non-daemon thread is alive and rclpy was not imported (its nodes'
    and DDS participants' resources are released by their destructors), the standard
    streams are flushed, the ``atexit`` handlers run (logging's shutdown flushes and
    closes its files) and the process ends by ``os._exit``. Otherwise, or when a flush
    fails (a closed pipe), the usual ``SystemExit``: the teardown as before.
    """
    others = [t for t in threading.enumerate() if t is not threading.main_thread()]
    if 'rclpy' in sys.modules or any(not t.daemon for t in others):
        raise SystemExit(status)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed pipe or stream: the usual exit reports it
        raise SystemExit(status) from None
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(status)
