"""``mocap-calib kernels``: which path the compiled kernels take, and building them ahead
of time (:mod:`mocap_calib.core.compiled`)."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from mocap_calib.cli.common import Subparsers, Verb
from mocap_calib.core.errors import ConfigError

__all__ = ['VERBS']


def add_kernels(sub: Subparsers) -> None:
    p = sub.add_parser(
        'kernels', help="the compiled kernels' path (ahead of time or JIT); --build them"
    )
    p.add_argument(
        '--build',
        action='store_true',
        help='build the kernels ahead of time for this machine (numba and a C compiler; '
        '~40 s); ./run setup does it',
    )
    p.add_argument(
        '--out',
        type=Path,
        metavar='DIR',
        help="where to build (default: the package's _aot/, or MOCAP_CALIB_AOT_DIR; a "
        'process loads only from there)',
    )


def run_kernels(args: argparse.Namespace) -> int:
    from mocap_calib.core import compiled

    if not args.build:
        if args.out is not None:
            raise ConfigError('--out DIR is where --build writes; add --build')
        s = compiled.status()
        print(f'kernels: {s.path}' + (f' ({s.reason})' if s.reason else ''))
        print(f'extension directory: {compiled.AOT_DIR}')
        return 0 if s.path == 'aot' else 1
    out = (args.out or compiled.AOT_DIR).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f'--out {out}: cannot be created ({exc.strerror})') from None
    if not os.access(out, os.W_OK):
        raise ConfigError(
            f'{out}: not writable (build elsewhere with --out DIR and set MOCAP_CALIB_AOT_DIR=DIR)'
        )
    # A process of its own: the build needs the kernels as numba's (the JIT path), and
    # this one may have loaded the extension already.
    env = dict(os.environ, MOCAP_CALIB_AOT='0')
    command = [sys.executable, '-m', 'mocap_calib.core.compiled', 'build', str(out)]
    done = subprocess.run(command, env=env, check=False)
    if done.returncode != 0:
        raise ConfigError(
            f'building the kernels into {out} failed (exit {done.returncode}; the messages '
            'are above): the JIT stays in use'
        )
    return 0


VERBS: dict[str, Verb] = {'kernels': (add_kernels, run_kernels)}
