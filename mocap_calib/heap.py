"""The C heap of a calibrating process: freed large arrays kept for the next ones.

glibc serves an allocation above its mmap threshold (128 KiB at start, raised up to
32 MiB as such blocks are freed) with fresh pages from the kernel, and hands the top of
its heap back once more than twice that is free. A calibration allocates and frees
arrays of 0.1-30 MB in every linearisation and solve (the Schur system's point-camera
blocks of paper4 are 2.9 MB per solve): each one's pages were faulted in again, zeroed by
the kernel, on every call. On the 2-core test machine under load that was half of an LM
step's CPU: ``lm.SchurSystem.solve`` of paper4 12.6 ms -> 4.8 ms a step with the settings
below; a whole paper4 calibration 1.37 s -> 1.19 s CPU, room16 4.6 s -> 3.9-4.1 s, the
peak resident memory the same (250 MiB).

:func:`keep_freed_memory` sets them (``mallopt``) for the process: blocks up to
:data:`MMAP_THRESHOLD_BYTES` come from the heap, and up to :data:`TRIM_THRESHOLD_BYTES`
of free memory at its top stays mapped. The CLI and the calibrator node call it at
start-up. It does nothing where the C library is not glibc, when the user set any of
glibc's ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` / ``MALLOC_TOP_PAD_``
(theirs stand), or with ``MOCAP_CALIB_MALLOC=0``. The numbers computed do not depend on
it: only where the memory comes from.
"""

from __future__ import annotations

import ctypes
import os

__all__ = [
    'MMAP_THRESHOLD_BYTES',
    'TRIM_THRESHOLD_BYTES',
    'TOP_PAD_BYTES',
    'keep_freed_memory',
]

MMAP_THRESHOLD_BYTES = 32 << 20
"""Allocations up to this come from the heap (glibc's own dynamic ceiling, fixed)."""

TRIM_THRESHOLD_BYTES = 64 << 20
"""Free memory at the heap's top kept mapped, at most."""

TOP_PAD_BYTES = 16 << 20
"""Extra memory taken from the kernel each time the heap grows."""

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3

_USER_SETTINGS = ('MALLOC_MMAP_THRESHOLD_', 'MALLOC_TRIM_THRESHOLD_', 'MALLOC_TOP_PAD_')


def _glibc() -> bool:
    """The C library is glibc (``confstr``; no scan of the executable)."""
    try:
        return (os.confstr('CS_GNU_LIBC_VERSION') or '').startswith('glibc')
    except (ValueError, OSError, AttributeError):
        return False


def keep_freed_memory(environ: dict[str, str] | None = None) -> bool:
    """Set the heap's thresholds for this process (module docstring).

    Args:
        environ: the environment to read (None: ``os.environ``).

    Returns:
        True if they were set; False where left as they were (not glibc, the user's own
        settings, ``MOCAP_CALIB_MALLOC=0``, or ``mallopt`` refused one).
    """
    env = os.environ if environ is None else environ
    if env.get('MOCAP_CALIB_MALLOC', '1') == '0' or any(k in env for k in _USER_SETTINGS):
        return False
    if not _glibc():
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    ok = True
    for param, value in (
        (_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
        (_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES),
        (_M_TOP_PAD, TOP_PAD_BYTES),
    ):
        ok = bool(mallopt(param, value)) and ok
    return ok
