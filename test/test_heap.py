"""mocap_calib.heap: the heap thresholds set for a calibrating process, or left alone."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mocap_calib import heap

ROOT = Path(__file__).resolve().parents[1]
GLIBC = (os.confstr('CS_GNU_LIBC_VERSION') or '').startswith('glibc')


@pytest.mark.parametrize(
    'env',
    [
        {'MOCAP_CALIB_MALLOC': '0'},
        {'MALLOC_MMAP_THRESHOLD_': '131072'},
        {'MALLOC_TRIM_THRESHOLD_': '0'},
        {'MALLOC_TOP_PAD_': '0'},
    ],
)
def test_left_alone_when_disabled_or_the_users_own(env: dict[str, str]) -> None:
    assert heap.keep_freed_memory(env) is False


def _in_child(code: str, **extra: str) -> str:
    env = {k: v for k, v in os.environ.items() if not k.startswith('MALLOC_')}
    env.pop('MOCAP_CALIB_MALLOC', None)
    env.update(extra)
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    out = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, env=env, check=True
    )
    return out.stdout.strip()


@pytest.mark.skipif(not GLIBC, reason='glibc only')
def test_set_on_glibc_and_a_freed_block_is_reused() -> None:
    # a 3 MB block freed and allocated again: with the thresholds set it comes from the
    # heap (the same address, below the mmap region); glibc's default maps it afresh
    code = (
        'import ctypes\n'
        'from mocap_calib.heap import keep_freed_memory\n'
        'print(keep_freed_memory())\n'
        'libc = ctypes.CDLL(None)\n'
        'libc.malloc.restype = ctypes.c_void_p\n'
        'libc.malloc.argtypes = (ctypes.c_size_t,)\n'
        'libc.free.argtypes = (ctypes.c_void_p,)\n'
        'libc.sbrk.restype = ctypes.c_void_p\n'
        'libc.sbrk.argtypes = (ctypes.c_long,)\n'
        'p = libc.malloc(3 << 20)\n'
        'print(p < libc.sbrk(0))\n'
        'libc.free(p)\n'
    )
    assert _in_child(code).split() == ['True', 'True']
    assert _in_child(code, MOCAP_CALIB_MALLOC='0').split() == ['False', 'False']
