"""Remove the Fast DDS shared-memory files of participants that are gone (used by ./run).

Fast DDS keeps, per segment or port, a lock file ``<name>_el`` that its owner holds with
``flock`` for as long as it lives (the same test as ``fastdds shm clean``). A segment is
stale when no process holds its lock: then the segment, its ``_el`` (and ``_sl``) lock
files and, for a port, its ``sem.<port>_mutex`` are removed. Nothing else is touched: a
file without a lock file (liveness cannot be judged), a file of another user, one whose
lock is held, one younger than ``--min-age-s`` (a participant starting right now creates
its segment a moment before it locks it). One line says what was removed.

    python3 run_clean_shm.py [--dir /dev/shm] [--min-age-s 60]

Needs only the standard library (./run calls it with the Python it builds the venv with).
"""

from __future__ import annotations

import argparse
import errno
import fcntl
import os
import sys
import time
from pathlib import Path

PREFIXES = ('fastrtps_', 'fastdds_')


def _take_lock(lock: Path) -> int | None:
    """A descriptor of ``lock`` locked by us when no process held it, else None."""
    try:
        fd = os.open(lock, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        os.close(fd)
        if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return None
        raise
    return fd


def remove_stale(shm: Path, *, min_age_s: float, now_s: float, uid: int) -> list[str]:
    """Remove the files of every stale segment under ``shm``; returns their names.

    The segment's lock is held while its files are removed, so that a participant opening
    the same port at that moment waits or picks another, never gets a removed file.
    """
    removed: list[str] = []
    for lock in sorted(shm.iterdir()):
        name = lock.name
        if not name.startswith(PREFIXES) or not name.endswith('_el'):
            continue
        try:
            st = lock.lstat()
        except OSError:
            continue
        if st.st_uid != uid or now_s - st.st_mtime < min_age_s or not lock.is_file():
            continue
        fd = _take_lock(lock)
        if fd is None:
            continue
        segment = name[: -len('_el')]
        try:
            for path in (shm / segment, shm / f'{segment}_sl', shm / f'sem.{segment}_mutex', lock):
                try:
                    if path.lstat().st_uid != uid:
                        continue
                    path.unlink()
                except FileNotFoundError:
                    continue  # none, or another cleaner was first
                except OSError as err:
                    print(f'run: could not remove {path}: {err.strerror}', file=sys.stderr)
                    continue
                removed.append(path.name)
        finally:
            os.close(fd)
    return removed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--dir', type=Path, default=Path('/dev/shm'))
    ap.add_argument('--min-age-s', type=float, default=60.0)
    args = ap.parse_args(argv)
    if not args.dir.is_dir():
        return 0
    removed = remove_stale(args.dir, min_age_s=args.min_age_s, now_s=time.time(), uid=os.getuid())
    if removed:
        more = f' and {len(removed) - 8} more' if len(removed) > 8 else ''
        print(
            f'run: removed {len(removed)} Fast DDS file(s) of participants that are gone from '
            f'{args.dir} (no process holds their lock): {" ".join(removed[:8])}{more}',
            file=sys.stderr,
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
