"""Atomic file writes: a reader (or a crash) sees the old file or the new one, whole."""

from __future__ import annotations

import os
import secrets
import shutil
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from mocap_calib.core.errors import ConfigError, InputError

T = TypeVar('T')

__all__ = [
    'atomic_write_bytes',
    'atomic_write_text',
    'backup_path',
    'check_writable',
    'fsync_dir',
    'fsync_tree',
    'new_directory',
    'path_inside',
    'remove_stale_temporaries',
    'replace_link',
    'temporary_name',
]


def backup_path(path: Path) -> Path:
    """Where the previous version of ``path`` is kept: ``<name>.prev``."""
    return path.with_name(path.name + '.prev')


def _temporary(path: Path) -> tuple[str, str]:
    """(prefix, suffix) of the temporary files that stand in for ``path`` while written."""
    return f'.{path.name}.', '.tmp'


def _unique(parent: Path, prefix: str, suffix: str, create: Callable[[Path], T]) -> T:
    """``create(path)`` for the first random ``parent/<prefix><token><suffix>`` that does
    not exist yet (``create`` raises FileExistsError for one that does)."""
    while True:
        try:
            return create(parent / f'{prefix}{secrets.token_hex(6)}{suffix}')
        except FileExistsError:
            continue


def new_directory(parent: Path, prefix: str, suffix: str) -> Path:
    """A new, uniquely named directory in ``parent`` with the permissions ``mkdir`` gives
    (``0o777`` less the umask; ``tempfile.mkdtemp`` makes it private, ``0o700``)."""

    def make(path: Path) -> Path:
        path.mkdir()
        return path

    return _unique(parent, prefix, suffix, make)


def _create_temporary(path: Path, mode: int | None) -> tuple[int, str]:
    """Open a new temporary file beside ``path``: (fd, name).

    Permissions are those a plain ``open(path, 'w')`` would give: ``mode`` (the file being
    replaced keeps its own) or else ``0o666`` less the umask, which the kernel applies. A
    ``tempfile.mkstemp`` file is private (``0o600``), so a result written through it could
    not be read by another user (a camera driver's ``camera_info_url``, a web server).
    """
    prefix, suffix = _temporary(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, 'O_CLOEXEC', 0)

    def open_new(candidate: Path) -> tuple[int, str]:
        return os.open(candidate, flags, 0o666 if mode is None else mode), str(candidate)

    fd, tmp = _unique(path.parent, prefix, suffix, open_new)
    if mode is not None:
        try:
            os.fchmod(fd, mode)  # exactly the replaced file's bits, whatever the umask
        except BaseException:
            os.close(fd)
            Path(tmp).unlink(missing_ok=True)
            raise
    return fd, tmp


def _mode_of(path: Path) -> int | None:
    """Permission bits of an existing file, or None."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        return None


def remove_stale_temporaries(directory: Path) -> list[str]:
    """Delete the temporary files a killed writer left in ``directory``.

    A ``kill -9`` between the temporary file's creation and its rename leaves a
    ``.<name>.<random>.tmp`` behind (never in place of ``<name>``). Call it where one
    process owns the directory (the calibrator at start-up), not while another writes.

    Returns:
        The names removed (sorted).
    """
    removed = []
    try:
        entries = sorted(Path(directory).iterdir())
    except OSError:
        return []
    for entry in entries:
        if entry.name.startswith('.') and entry.name.endswith('.tmp') and entry.is_file():
            entry.unlink(missing_ok=True)
            removed.append(entry.name)
    return removed


def fsync_dir(directory: Path) -> None:
    """fsync ``directory`` (makes the renames in it durable); one that cannot be opened
    is skipped."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(folder: Path) -> None:
    """fsync every file and directory under ``folder`` (links are not followed)."""
    for p in folder.rglob('*'):
        if p.is_file() and not p.is_symlink():
            with open(p, 'rb') as fh:
                os.fsync(fh.fileno())
    for d in [folder, *(p for p in folder.rglob('*') if p.is_dir())]:
        fsync_dir(d)


def temporary_name(directory: Path, name: str) -> Path:
    """A hidden ``.<name>.<pid>.<ns>.tmp`` path in ``directory`` (removed by a repair)."""
    return directory / f'.{name}.{os.getpid()}.{time.monotonic_ns()}.tmp'


def replace_link(link: Path, target: str) -> None:
    """Make ``link`` a symbolic link to ``target`` in one rename (atomic for readers)."""
    tmp = temporary_name(link.parent, link.name)
    os.symlink(target, tmp)
    try:
        os.replace(tmp, link)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def check_writable(directory: Path, what: str) -> None:
    """``directory`` exists (created) and can be written.

    Raises:
        ConfigError: it cannot be created or written; the message starts with ``what``
            (e.g. ``parameter output_dir``).
    """
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f'{what}: cannot create {directory}: {err.strerror or err}') from err
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ConfigError(f'{what}: {directory} is not writable')


def path_inside(root: Path, name: str, what: str) -> Path:
    """``name`` (relative to ``root``) as a resolved path that stays inside ``root``.

    Raises:
        ConfigError: the name escapes ``root`` (``..``, an absolute path elsewhere, a
            symlink out) or is ``root`` itself; the message names ``what`` and both paths.
    """
    top = Path(root).resolve()
    path = (Path(root) / name).resolve()
    if path == top or not path.is_relative_to(top):
        raise ConfigError(
            f'{what}: {name!r} resolves to {path}, outside output_dir {top}; give '
            'a file name inside output_dir'
        )
    return path


def atomic_write_text(path: Path, text: str, *, keep_previous: bool = True) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically; see :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode('utf-8'), keep_previous=keep_previous)


def atomic_write_bytes(path: Path, data: bytes, *, keep_previous: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename).

    When ``path`` exists and ``keep_previous`` is set, its current content is first
    copied (atomically too) to :func:`backup_path`, so the previous result survives; at
    no moment is ``path`` missing or partly written. A new file gets ``0o666`` less the
    umask, as with ``open()``; a replaced file (and its backup) keeps its permissions.

    Raises:
        InputError: the directory cannot be written; the message names the path.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path('.')
    try:
        directory.mkdir(parents=True, exist_ok=True)
        mode = _mode_of(path)
        if keep_previous and mode is not None:
            _copy_atomic(path, backup_path(path), mode)
        fd, tmp = _create_temporary(directory / path.name, mode)
        try:
            with os.fdopen(fd, 'wb') as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        fsync_dir(directory)
    except OSError as err:
        raise InputError(f'{path}: cannot write: {err.strerror or err}') from err


def _copy_atomic(src: Path, dst: Path, mode: int) -> None:
    fd, tmp = _create_temporary(dst, mode)
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        with open(tmp, 'rb+') as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
