"""The calibration store: one output directory, one writer at a time, one generation.

Every calibration the CLI (``mocap-calib calibrate``, ``demo --offline``) or the
calibrator node publishes goes through :class:`CalibrationStore`. Its directory looks
like this (``DIR`` is ``--out`` / the ``output_dir`` parameter)::

    DIR/calibration.yaml   -> current/calibration.yaml   (symbolic links, where the
    DIR/cam0.yaml          -> current/cam0.yaml           README and camera drivers'
    DIR/errors.json, report.html, report_data.npz, report_files  ... camera_info_url expect)
    DIR/current            -> history/20261221T190000Z   (the published generation)
    DIR/history/<id>/       every published generation, complete: calibration.yaml, the
                            camera_info files, errors.json, the report, the node's session
                            file, and ``.generation`` (its manifest: sequence number,
                            cameras, the SHA-256 of every file)
    DIR/candidate          -> .candidates/<id>            (the last run that failed its gates)
    DIR/aside/<id>/         files that were in the way (never deleted): camera files of
                            cameras no longer in the rig, files of an older layout
    DIR/.lock               the writers' lock (``flock``); holds the holder's pid

**One writer.** Every change happens under an exclusive ``flock`` of ``DIR/.lock``. A
second writer waits, saying who holds it (pid, command, since when), and is refused with
:class:`StoreBusyError` naming that pid after ``wait_s`` (default :data:`LOCK_WAIT_S`).
The lock is held for one publication (seconds), not for a whole run: two ``calibrate``
runs on one ``--out`` both end in the history, the later one current.

**One generation.** A publication is written completely into a staging folder
``history/.<id>.<random>.tmp``, renamed to ``history/<id>`` (the commit), and then made
current by replacing the ``current`` link in one ``rename``. A reader going through
``current`` (or this module) sees the old set or the new set, never a mix; a crash leaves
a staging folder (removed) or a committed generation that is not current yet (made
current: rolled forward, since it is complete).

**Repair.** :meth:`CalibrationStore.repair` runs before every publication and whenever
the CLI or the node opens a store (``open_store``): it removes staging leftovers and the
``.*.tmp`` files of interrupted writes, rolls a committed generation forward, turns a
directory of the older layout (regular files) into a store without losing a file, and
brings the links in ``DIR`` in line with the current generation (links of cameras no
longer in the rig are removed; a regular file in the way goes to ``aside/``).

**Names.** Camera files are ``<camera>.yaml`` beside ``calibration.yaml``: a camera may
not be named after a file of the store (``calibration``), see :func:`check_camera_names`.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mocap_calib.core.errors import ConfigError, InputError, MocapCalibError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.samples import StaticSamples
from mocap_calib.io.atomic import (
    fsync_dir,
    fsync_tree,
    new_directory,
    replace_link,
    temporary_name,
)
from mocap_calib.io.yamlfiles import load_yaml, read_calibration, read_static_samples

__all__ = [
    'LOCK_WAIT_S',
    'RESERVED_CAMERA_NAMES',
    'StoreBusyError',
    'Generation',
    'CurrentCalibration',
    'CalibrationStore',
    'check_camera_names',
    'is_store',
    'current_generation',
    'generation_of',
    'open_store',
    'store_of',
]

#: How long a writer waits for another one to finish before it is refused, s.
LOCK_WAIT_S = 120.0
#: Camera names whose ``<name>.yaml`` would be a file of the store itself (compared
#: case-insensitively, for case-insensitive file systems).
RESERVED_CAMERA_NAMES = ('calibration',)
#: Files of a generation that get a link in the store's directory (besides the cameras').
LINKED_FILES = (
    'calibration.yaml',
    'errors.json',
    'report.html',
    'report_data.npz',
    'report_files',
    'report.log',
)
MANIFEST = '.generation'
MANIFEST_FORMAT = 'mocap_calib/store/1'
LOCK_FILE = '.lock'
REPORT_LOG = 'report.log'
CURRENT = 'current'
HISTORY = 'history'
CANDIDATE = 'candidate'
CANDIDATES = '.candidates'
ASIDE = 'aside'
_STAMP = '%Y%m%dT%H%M%SZ'


class StoreBusyError(InputError):
    """Another process holds the store's lock and did not release it in time."""


@dataclass(frozen=True, slots=True)
class Generation:
    """One published calibration set (a folder of ``history/``).

    Attributes:
        id: the folder name (``YYYYmmddTHHMMSSZ``, maybe ``-N``).
        path: the folder.
        seq: its sequence number in the store (1, 2, ...; 0 for a folder of the older
            layout that has no manifest).
        cameras: the camera names of its ``calibration.yaml``, in rig order.
        files: SHA-256 (hex) of every file, by path relative to the folder.
    """

    id: str
    path: Path
    seq: int
    cameras: tuple[str, ...]
    files: Mapping[str, str]

    def links(self) -> list[str]:
        """The names this generation puts in the store's directory, as links."""
        present = {p.split('/')[0] for p in self.files}
        names = [n for n in LINKED_FILES if n in present]
        return names + [f'{c}.yaml' for c in self.cameras if f'{c}.yaml' in present]


def check_camera_names(names: Sequence[str], where: Path | str) -> None:
    """Refuse camera names whose file would be one of the store's own.

    Raises:
        ConfigError: a camera named ``calibration`` (any case), naming it and ``where``.
    """
    for name in names:
        if name.casefold() in RESERVED_CAMERA_NAMES:
            raise ConfigError(
                f'camera {name!r}: its camera_info file {name}.yaml would replace the '
                f"store's own file in {where}; rename the camera (reserved: "
                f'{list(RESERVED_CAMERA_NAMES)}, in any case)'
            )


def is_store(directory: Path) -> bool:
    """True when ``directory`` has a ``current`` link (a store, maybe empty otherwise)."""
    return (Path(directory) / CURRENT).is_symlink()


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, 'rb') as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b''):
            h.update(chunk)
    return h.hexdigest()


def _hash_tree(folder: Path) -> dict[str, str]:
    out = {}
    for p in sorted(folder.rglob('*')):
        rel = p.relative_to(folder).as_posix()
        if p.is_file() and not p.is_symlink() and not rel.startswith('.'):
            # a background report's log is still being written: listed, not hashed
            out[rel] = '' if rel == REPORT_LOG else _sha256(p)
    return out


def generation_of(folder: Path) -> Generation | None:
    """The generation of a history folder, or None when it has no readable manifest."""
    try:
        data = json.loads((Path(folder) / MANIFEST).read_text(encoding='utf-8'))
        if not isinstance(data, dict) or data.get('format') != MANIFEST_FORMAT:
            return None
        return Generation(
            id=Path(folder).name,
            path=Path(folder),
            seq=int(data['seq']),
            cameras=tuple(str(c) for c in data['cameras']),
            files={str(k): str(v) for k, v in dict(data['files']).items()},
        )
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        return None


def current_generation(directory: Path) -> Generation | None:
    """The generation ``directory/current`` points to (resolved once), or None."""
    link = Path(directory) / CURRENT
    try:
        target = os.readlink(link)
    except OSError:
        return None
    return generation_of(Path(directory) / target)


@dataclass(frozen=True, slots=True)
class CurrentCalibration:
    """The published calibration, as a process starting on the store finds it.

    Attributes:
        rig: the published rig.
        static_samples: the static samples stored with it (what a ``refine`` starts
            from), or None: none stored (a wand-only rig, refined on the wand alone) or
            unreadable (``note`` says why).
        note: why the stored static samples are not usable ('' when they are, or when
            there are none).
        path: its ``calibration.yaml``.
        world_frame: its ``world_frame`` entry (None: the static object's).
        unit: its rig's length unit (``units``; mm when it has none).
    """

    rig: Rig
    static_samples: StaticSamples | None
    note: str
    path: Path
    world_frame: dict[str, Any] | None = None
    unit: str = 'mm'


class Stage:
    """A generation being written: its files go into :attr:`dir`
    (:meth:`CalibrationStore.stage`)."""

    def __init__(self, directory: Path) -> None:
        self.dir = directory
        self.generation: Generation | None = None

    def add_file(self, source: Path, name: str | None = None) -> Path:
        """Copy ``source`` into the generation (as ``name``, default its own name)."""
        name = name or Path(source).name
        if Path(name).name != name or name.startswith('.'):
            raise InputError(f'{name!r}: not a plain file name for the store')
        target = self.dir / name
        try:
            shutil.copy2(source, target)
        except OSError as err:
            raise InputError(
                f'{source}: cannot copy into the store: {err.strerror or err}'
            ) from err
        return target


class CalibrationStore:
    """The output directory a calibration is published to (see the module docstring).

    Args:
        root: the directory (created on the first write).
        wait_s: how long a writer waits for the lock before :class:`StoreBusyError`, s.
        on_wait: called once with a message when the lock is held by another process
            (default: printed on stderr).
        purpose: what this process is, written into the lock for others to read.
        log: called with a message for each repair made (default: printed on stderr).
    """

    def __init__(
        self,
        root: Path,
        *,
        wait_s: float = LOCK_WAIT_S,
        on_wait: Callable[[str], None] | None = None,
        purpose: str = '',
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.root = Path(root)
        self.wait_s = float(wait_s)
        self._on_wait = on_wait or _stderr
        self._log = log or _stderr
        self.purpose = purpose or ' '.join(
            Path(a).name if i == 0 else a for i, a in enumerate(sys.argv[:3])
        )
        self._fd: int | None = None
        self._depth = 0

    # -- the lock ------------------------------------------------------------------

    @contextlib.contextmanager
    def lock(self, wait_s: float | None = None) -> Iterator[None]:
        """Hold the store's exclusive lock (re-entrant within this object).

        Raises:
            StoreBusyError: another process held it for longer than ``wait_s``; the
                message names its pid and command.
            InputError: the directory or its lock file cannot be created.
        """
        if self._depth:
            self._depth += 1
            try:
                yield
            finally:
                self._depth -= 1
            return
        fd = self._acquire(self.wait_s if wait_s is None else wait_s)
        self._fd, self._depth = fd, 1
        try:
            yield
        finally:
            self._depth = 0
            self._fd = None
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            os.close(fd)  # releases the flock

    def _acquire(self, wait_s: float) -> int:
        path = self.root / LOCK_FILE
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, 'O_CLOEXEC', 0), 0o666)
        except OSError as err:
            raise InputError(f'{path}: cannot open the lock: {err.strerror or err}') from err
        deadline = time.monotonic() + max(0.0, wait_s)
        told = False
        try:
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except OSError as err:
                    if err.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                        raise InputError(f'{path}: cannot lock: {err.strerror or err}') from err
                holder = self._holder(fd)
                if time.monotonic() >= deadline:
                    raise StoreBusyError(
                        f'{self.root}: another writer holds the store ({holder}) and did not '
                        f'finish within {wait_s:g} s; nothing was written. Wait for it, or '
                        'publish to another directory'
                    )
                if not told:
                    self._on_wait(
                        f'{self.root}: waiting (up to {wait_s:g} s) for the other '
                        f'writer to finish ({holder})'
                    )
                    told = True
                time.sleep(0.05)
            os.ftruncate(fd, 0)
            info = {
                'pid': os.getpid(),
                'purpose': self.purpose,
                'since': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
            }
            os.pwrite(fd, (json.dumps(info) + '\n').encode('utf-8'), 0)
            return fd
        except BaseException:
            os.close(fd)
            raise

    @staticmethod
    def _holder(fd: int) -> str:
        try:
            info = json.loads(os.pread(fd, 4096, 0).decode('utf-8'))
            return f'pid {info["pid"]}, {info.get("purpose") or "?"}, since {info.get("since")}'
        except (OSError, ValueError, KeyError, TypeError):
            return 'pid unknown'

    def try_lock(self) -> contextlib.AbstractContextManager[bool]:
        """The lock if free now: a context manager yielding True, else False (no wait)."""

        @contextlib.contextmanager
        def attempt() -> Iterator[bool]:
            try:
                cm = self.lock(wait_s=0.0)
                cm.__enter__()
            except StoreBusyError:
                yield False
                return
            try:
                yield True
            finally:
                cm.__exit__(None, None, None)

        return attempt()

    # -- reading -------------------------------------------------------------------

    def current(self) -> Generation | None:
        """The published generation (resolved once), or None."""
        return current_generation(self.root)

    def generations(self) -> list[Generation]:
        """The committed generations, by sequence number."""
        history = self.root / HISTORY
        if not history.is_dir():
            return []
        gens = [
            g
            for p in history.iterdir()
            if not p.name.startswith('.') and p.is_dir()
            if (g := generation_of(p)) is not None
        ]
        return sorted(gens, key=lambda g: g.seq)

    def load_current(self, cameras: Sequence[str]) -> CurrentCalibration | None:
        """The published calibration for a process whose cameras are ``cameras`` (rig
        order), or None when the store has none.

        Raises:
            InputError, ConfigError: it cannot be read, or its cameras differ from
                ``cameras``; the message names the file.
        """
        gen = self.current()
        path = (gen.path if gen is not None else self.root) / 'calibration.yaml'
        if not path.exists():
            return None
        rig = read_calibration(path)
        if list(rig.names) != list(cameras):
            raise ConfigError(
                f'{path}: cameras {list(rig.names)} differ from the cameras parameter'
            )
        try:
            samples, note = read_static_samples(path, rig.names), ''
        except MocapCalibError as err:
            samples, note = None, str(err)
        meta = load_yaml(path)
        world = meta.get('world_frame') if isinstance(meta, dict) else None
        unit = str(meta.get('units', 'mm')) if isinstance(meta, dict) else 'mm'
        return CurrentCalibration(
            rig, samples, note, path, world if isinstance(world, dict) else None, unit
        )

    def verify(self, gen: Generation) -> list[str]:
        """The files of ``gen`` that are missing or differ from its manifest."""
        bad = []
        for rel, digest in gen.files.items():
            p = gen.path / rel
            if not p.is_file() or (digest and _sha256(p) != digest):
                bad.append(rel)
        return bad

    # -- writing -------------------------------------------------------------------

    @contextlib.contextmanager
    def stage(self, *, wait_s: float | None = None) -> Iterator[Stage]:
        """Write a new generation and publish it on leaving the block.

        Under the lock: repairs the store, yields a :class:`Stage` whose folder the caller
        fills (``calibration.yaml``, camera files, report, inputs), then commits it and
        makes it current. The cameras are those of the staged ``calibration.yaml``. An
        exception in the block leaves nothing (the stage is removed) and the published set
        unchanged.

        Raises:
            ConfigError: a reserved camera name (:func:`check_camera_names`).
            InputError: no ``calibration.yaml`` was staged.
            StoreBusyError: another writer kept the lock.
            InputError: the directory cannot be written.
        """
        with self.lock(wait_s):
            self.repair()
            history = self.root / HISTORY
            stamp, tmp = _new_stage(history, '.', '.tmp')
            stage = Stage(tmp)
            try:
                yield stage
                cams = self._staged_cameras(tmp)
                seq = max((g.seq for g in self.generations()), default=0) + 1
                target = self._commit(tmp, history, stamp, seq, cams)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            gen = generation_of(target)
            assert gen is not None  # written just above
            self._switch(gen)
            stage.generation = gen

    def _staged_cameras(self, folder: Path) -> list[str]:
        """The cameras of the staged ``calibration.yaml`` (checked against the store's names)."""
        cal = folder / 'calibration.yaml'
        if not cal.is_file():
            raise InputError(
                f'{self.root}: a generation without calibration.yaml is not published'
            )
        cams = _camera_names(load_yaml(cal))
        check_camera_names(cams, self.root)
        return cams

    @contextlib.contextmanager
    def stage_candidate(self, *, wait_s: float | None = None) -> Iterator[Stage]:
        """Write a run that failed its gates as ``DIR/candidate`` (replacing the last one
        in one rename; the published set is not touched)."""
        with self.lock(wait_s):
            self.repair()
            store = self.root / CANDIDATES
            _, tmp = _new_stage(store, '', '')
            stage = Stage(tmp)
            try:
                yield stage
                fsync_tree(tmp)
                link = self.root / CANDIDATE
                if link.exists() and not link.is_symlink():
                    self._aside(link, 'older layout')
                replace_link(link, f'{CANDIDATES}/{tmp.name}')
                fsync_dir(self.root)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            for old in store.iterdir():
                if old != tmp:
                    shutil.rmtree(old, ignore_errors=True)

    def amend_current(
        self, *, wait_s: float | None = None
    ) -> contextlib.AbstractContextManager[Path | None]:
        """:meth:`amend` of the current generation."""
        return self.amend(None, wait_s=wait_s)

    @contextlib.contextmanager
    def amend(self, folder: Path | None, *, wait_s: float | None = None) -> Iterator[Path | None]:
        """Add files to a committed generation (``folder``, default the current one): its
        report, drawn after it was published. Yields its folder (None without one); the
        manifest (and, for the current one, the links) is rewritten on leaving."""
        with self.lock(wait_s):
            self.repair()
            gen = self.current() if folder is None else generation_of(Path(folder))
            yield None if gen is None else gen.path
            if gen is not None:
                self._write_manifest(gen.path, gen.seq, gen.cameras)
                amended = generation_of(gen.path)
                current = self.current()
                if amended is not None and current is not None and current.path == gen.path:
                    self._links(amended)

    def _write_manifest(self, folder: Path, seq: int, cameras: Sequence[str]) -> None:
        data = {
            'format': MANIFEST_FORMAT,
            'seq': seq,
            'created': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
            'writer': {'pid': os.getpid(), 'purpose': self.purpose},
            'cameras': list(cameras),
            'files': _hash_tree(folder),
        }
        tmp = temporary_name(folder, MANIFEST)
        tmp.write_text(json.dumps(data, indent=1) + '\n', encoding='utf-8')
        os.replace(tmp, folder / MANIFEST)

    def _commit(
        self, tmp: Path, history: Path, stamp: str, seq: int, cameras: Sequence[str]
    ) -> Path:
        """Write the stage's manifest, fsync it, rename it to ``history/<stamp>`` (``-2``,
        ``-3`` ... when taken)."""
        self._write_manifest(tmp, seq, cameras)
        fsync_tree(tmp)
        target, n = history / stamp, 1
        while True:
            try:
                os.rename(tmp, target)  # fails when target exists (a non-empty folder)
                fsync_dir(history)
                return target
            except OSError:
                if not target.exists():
                    raise
                n += 1
                target = history / f'{stamp}-{n}'

    def _switch(self, gen: Generation) -> None:
        """Make ``gen`` current (one rename), then its links in the directory."""
        replace_link(self.root / CURRENT, f'{HISTORY}/{gen.id}')
        fsync_dir(self.root)
        self._links(gen)

    def _aside(self, path: Path, why: str) -> Path:
        """Move ``path`` (a file or folder in the way) to ``aside/<stamp>/``; logged."""
        folder = self.root / ASIDE / time.strftime(_STAMP, time.gmtime())
        folder.mkdir(parents=True, exist_ok=True)
        target, n = folder / path.name, 1
        while target.exists() or target.is_symlink():
            n += 1
            target = folder / f'{path.name}.{n}'
        os.rename(path, target)
        self._log(f'{self.root}: moved {path.name} aside to {target} ({why})')
        return target

    def _links(self, gen: Generation) -> None:
        """Links in the directory for the files of ``gen`` (through ``current``); a
        store link of something ``gen`` lacks is removed, a regular camera_info file of
        a camera not in the rig is moved aside."""
        want = set(gen.links())
        for name in sorted(want):
            path = self.root / name
            target = f'{CURRENT}/{name}'
            if path.is_symlink() and os.readlink(path) == target:
                continue
            if path.exists() and not path.is_symlink():
                same = path.is_file() and name in gen.files and _sha256(path) == gen.files[name]
                if not same:
                    self._aside(path, 'in the way of the published calibration')
            replace_link(path, target)
        for path in sorted(self.root.iterdir()):
            if path.name in want:
                continue
            if path.is_symlink():
                if os.readlink(path).startswith(f'{CURRENT}/'):
                    path.unlink()  # what it showed is in its history entry
            elif path.suffix == '.yaml' and path.is_file() and _is_camera_info(path):
                self._aside(path, 'a camera that is not in the published rig')
        fsync_dir(self.root)

    # -- repair --------------------------------------------------------------------

    def repair(self) -> list[str]:
        """Bring the directory back to one consistent generation (under the lock).

        Removes staging folders and ``.*.tmp`` files of interrupted writes, converts a
        directory of the older layout, rolls a committed generation forward and fixes the
        links. Returns what was done (also logged). Nothing is done without the lock.
        """
        done: list[str] = []
        if not self.root.is_dir():
            return done
        with self.lock():
            for folder in (
                self.root,
                self.root / HISTORY,
                self.root / CANDIDATE,
                self.root / CANDIDATES,
            ):
                done += self._remove_temporaries(folder)
            if (self.root / 'calibration.yaml').is_file() and not (
                self.root / 'calibration.yaml'
            ).is_symlink():
                done.append(self._migrate())
            gens = self.generations()
            cur = self.current()
            if gens and (cur is None or gens[-1].seq > cur.seq):
                why = (
                    'committed by an interrupted writer'
                    if (self.root / CURRENT).is_symlink()
                    else 'the first generation'
                )
                self._switch(gens[-1])
                done.append(f'made {gens[-1].id} current ({why})')
            elif cur is not None:
                self._links(cur)
        for line in done:
            self._log(f'{self.root}: {line}')
        return done

    @staticmethod
    def _remove_temporaries(folder: Path) -> list[str]:
        removed = []
        try:
            entries = sorted(folder.iterdir())
        except OSError:
            return removed
        for p in entries:
            if not (p.name.startswith('.') and p.name.endswith('.tmp')):
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            removed.append(f'removed {p.relative_to(folder.parent)} (an interrupted write)')
        return removed

    def _migrate(self) -> str:
        """Turn a directory of the older layout (regular files) into a store: its set
        becomes a generation (an identical history entry is adopted, else a copy is
        made) and the regular files give way to links (identical ones replaced, others
        moved aside). Nothing is deleted."""
        cal = self.root / 'calibration.yaml'
        data = load_yaml(cal)
        cams = _camera_names(data)
        check_camera_names(cams, self.root)
        digest = _sha256(cal)
        history = self.root / HISTORY
        gens = self.generations()
        if gens and gens[-1].files.get('calibration.yaml') == digest:
            return f'replaced the regular files of {gens[-1].id} by links'
        seq = max((g.seq for g in gens), default=0) + 1
        legacy = (
            sorted(
                (
                    p
                    for p in history.iterdir()
                    if p.is_dir()
                    and not p.name.startswith('.')
                    and generation_of(p) is None
                    and (p / 'calibration.yaml').is_file()
                ),
                key=lambda p: p.name,
            )
            if history.is_dir()
            else []
        )
        adopt = next(
            (p for p in reversed(legacy) if _sha256(p / 'calibration.yaml') == digest), None
        )
        if adopt is not None:
            self._write_manifest(adopt, seq, cams)
            return f'adopted history entry {adopt.name} as the current generation'
        stamp, tmp = _new_stage(history, '.', '.tmp')
        try:
            names = ['calibration.yaml', *(f'{c}.yaml' for c in cams), *LINKED_FILES[1:]]
            for name in dict.fromkeys(names):
                src = self.root / name
                if src.is_symlink() or not src.exists():
                    continue
                if src.is_dir():
                    shutil.copytree(src, tmp / name)
                else:
                    shutil.copy2(src, tmp / name)
            target = self._commit(tmp, history, stamp, seq, cams)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return f'kept the calibration of the older layout as history entry {target.name}'


def _new_stage(folder: Path, prefix: str, suffix: str) -> tuple[str, Path]:
    """(the time stamp, a new empty folder ``<prefix><stamp>.<random><suffix>`` in ``folder``).

    Raises:
        InputError: ``folder`` cannot be written, naming it.
    """
    stamp = time.strftime(_STAMP, time.gmtime())
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return stamp, new_directory(folder, f'{prefix}{stamp}.', suffix)
    except OSError as err:
        raise InputError(f'{folder}: cannot write: {err.strerror or err}') from err


def store_of(path: Path) -> tuple[CalibrationStore, Path | None] | None:
    """(the store, None) for a store's directory, (the store, the folder) for one of its
    committed generations (``DIR/history/<id>``), else None."""
    path = Path(path)
    if is_store(path):
        return CalibrationStore(path), None
    root = path.parent.parent
    if path.parent.name == HISTORY and is_store(root) and generation_of(path) is not None:
        return CalibrationStore(root), path
    return None


def open_store(root: Path, *, log: Callable[[str], None] | None = None) -> CalibrationStore:
    """A store for reading, repaired first when no other process is writing to it.

    A reader needs no lock (it sees one generation through ``current``); the repair
    (see :meth:`CalibrationStore.repair`) is left to the writer when one is at work.
    """
    store = CalibrationStore(root, log=log)
    if store.root.is_dir() and os.access(store.root, os.W_OK):
        with store.try_lock() as mine:
            if mine:
                store.repair()
    return store


def _camera_names(data: Any) -> list[str]:
    cams = data.get('cameras') if isinstance(data, dict) else None
    return [str(c.get('name')) for c in cams or [] if isinstance(c, dict) and c.get('name')]


def _is_camera_info(path: Path) -> bool:
    """A camera_info YAML (``camera_name`` and ``camera_matrix`` at the top)."""
    try:
        data = load_yaml(path)
    except InputError:
        return False
    return isinstance(data, dict) and 'camera_name' in data and 'camera_matrix' in data


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)
