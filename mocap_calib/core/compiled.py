"""The compiled kernels: numba's JIT, or the same kernels built ahead of time at setup.

Every kernel module (``core/{detection,geometry,matching,refine}/kernels.py``,
``core/refine/static_kernels.py``) decorates its functions with :func:`njit`, which takes
``numba.njit``'s options. Two paths, chosen once per process:

- **ahead of time** (``aot``): ``./run setup`` (or ``mocap-calib kernels --build``) builds
  every kernel, with the signatures its module's ``warm()`` compiles, into one CPython
  extension (``numba.pycc``, for this machine's CPU) in :data:`AOT_DIR`, beside a manifest
  of what it was built from. A process whose sources, CPU, Python and numpy match that
  manifest loads the extension (about 1 ms) and never imports numba: a cold
  ``calibrate`` on 4 cameras spent ~0.5 s in numba (its import, the ``scipy.linalg`` it
  pulls in, its typing registries, relinking each cached kernel). Each call is checked
  against the built signatures (dtype, dimensions, C order, writeable where the kernel
  writes, scalar types); a call that fits none goes to the JIT (numba imported then), is
  recorded in :func:`status` and gives what the JIT gives.
- **JIT** (``jit``): ``numba.njit`` with numba's on-disk cache, as the decorators say.
  Taken when there is no extension, when it was built from other sources or on another
  CPU, or with ``MOCAP_CALIB_AOT=0``; and in a ROS node's process (:func:`prefer_jit`:
  the JIT's kernels release the GIL; ``MOCAP_CALIB_AOT=1`` keeps the extension there).

Both compile the same numba IR with the same options (the extension's entries call the
kernels' own dispatchers, so ``error_model`` and ``inline`` hold) and results are equal to
the last bit on the same machine (``test/core/test_compiled.py``). Which path ran is in
a calibration's provenance (``kernels``). ``MOCAP_CALIB_NUMBA=0`` (the numpy reference
paths) is a separate switch: those paths call no kernel at all.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.machinery
import importlib.util
import json
import os
import re
import sys
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FunctionType, ModuleType
from typing import Any, Final, cast

import numpy as np

from mocap_calib.core.errors import ConfigError

__all__ = [
    'AOT_DIR',
    'KERNEL_MODULES',
    'KernelStatus',
    'build',
    'njit',
    'prefer_jit',
    'status',
    'warm_all',
]

#: The kernel modules, in the order ``./run setup`` warms them (each has a ``warm()``
#: that calls every kernel a command calls, with the types it calls them with).
KERNEL_MODULES: Final = (
    'mocap_calib.core.detection.kernels',
    'mocap_calib.core.matching.kernels',
    'mocap_calib.core.geometry.kernels',
    'mocap_calib.core.refine.kernels',
    'mocap_calib.core.refine.static_kernels',
)

_PACKAGE_ROOT: Final = Path(__file__).resolve().parents[1]
#: Where the extension and its manifest live (``MOCAP_CALIB_AOT_DIR`` overrides).
AOT_DIR: Final = Path(os.environ.get('MOCAP_CALIB_AOT_DIR') or _PACKAGE_ROOT / '_aot')
_EXTENSION: Final = 'mocap_calib_kernels'
_MANIFEST: Final = 'manifest.json'
_FORMAT: Final = 2  # 2: an entry takes its arguments as one tuple


@dataclass(frozen=True)
class KernelStatus:
    """Which path this process's kernels take: ``path`` ``'aot'``, ``'jit'`` or
    ``'numpy'`` (no kernel called); ``reason`` why not ahead of time (empty when it is);
    ``fallbacks`` the calls sent to the JIT although the extension was loaded
    (``module.name(argument types)``)."""

    path: str
    reason: str
    fallbacks: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {'path': self.path, 'reason': self.reason, 'fallbacks': list(self.fallbacks)}


# --------------------------------------------------------------------------- signatures
# A built signature as the manifest stores it, one item per argument:
# ['array', dtype, ndim, writeable] or ['scalar', 'float64' | 'int64' | 'bool'].

_SCALAR_TYPES: Final = {
    'float64': (float, np.float64),
    'int64': (int, np.int64),
    'bool': (bool, np.bool_),
}

#: Kernel name -> its built entries, each (the extension's function, its argument check).
_Entries = dict[str, list[tuple[Callable[..., Any], Callable[..., bool]]]]


def _checker(signature: list[list[Any]]) -> Callable[..., bool]:
    """A check of a call's arguments: whether they have exactly the types the entry was
    built for (numba's unboxing checks only an array's item size: a wrong dtype or a
    strided view would be misread). ~0.1 us an argument."""
    count = len(signature)
    scalars = tuple((i, _SCALAR_TYPES[t[1]]) for i, t in enumerate(signature) if t[0] == 'scalar')
    arrays = tuple(
        (i, np.dtype(t[1]), int(t[2]), bool(t[3]))
        for i, t in enumerate(signature)
        if t[0] == 'array'
    )
    ndarray = np.ndarray

    def fits(args: tuple[Any, ...]) -> bool:
        if len(args) != count:
            return False
        for i, kinds in scalars:
            if type(args[i]) not in kinds:
                return False
        for i, dtype, ndim, writeable in arrays:
            a = args[i]
            if type(a) is not ndarray or a.ndim != ndim or a.dtype != dtype:
                return False
            flags = a.flags
            if not (flags.c_contiguous and flags.aligned) or (writeable and not flags.writeable):
                return False
        return True

    return fits


def _describe(args: tuple[Any, ...]) -> str:
    """The argument types of a call, for :func:`status` (``float64[2d,C,ro]``, ``int``)."""
    out = []
    for a in args:
        if isinstance(a, np.ndarray):
            order = 'C' if a.flags.c_contiguous else 'F' if a.flags.f_contiguous else 'A'
            ro = '' if a.flags.writeable else ',ro'
            out.append(f'{a.dtype}[{a.ndim}d,{order}{ro}]')
        else:
            out.append(type(a).__name__)
    return ', '.join(out)


# --------------------------------------------------------------------------- the state
class _State:
    """The process's choice, made at the first :func:`njit` (a kernel module's import)."""

    def __init__(self) -> None:
        self.entries: _Entries | None
        self.entries, self.reason = _load()
        self.fallbacks: dict[str, None] = {}
        self.kernels: list[Kernel] = []


_STATE: _State | None = None
_JIT_LOCK = threading.Lock()
#: Why this process's kernel calls go to the JIT although the extension is loaded
#: (:func:`prefer_jit`); '' when they do not.
_PREFER_JIT = ''


def _state() -> _State:
    global _STATE
    if _STATE is None:
        _STATE = _State()
    return _STATE


def prefer_jit(reason: str) -> None:
    """Send this process's kernel calls from now on to numba's JIT, whose kernels release
    the GIL while they run (``nogil``; the extension's entries hold it): a node's other
    threads (its intake, the executor's second thread) go on meanwhile, where a calibrator
    re-matching a take in one long call would have stalled them. Not with
    ``MOCAP_CALIB_AOT=1`` or ``strict`` (the extension asked for). ``reason`` goes to
    :func:`status`."""
    global _PREFER_JIT
    if os.environ.get('MOCAP_CALIB_AOT') not in ('1', 'strict'):
        _PREFER_JIT = reason


def status() -> KernelStatus:
    """Which path the kernels take in this process (see the module docstring);
    ``numpy`` with ``MOCAP_CALIB_NUMBA=0``, where no kernel is called."""
    if os.environ.get('MOCAP_CALIB_NUMBA', '1') == '0':
        return KernelStatus('numpy', 'MOCAP_CALIB_NUMBA=0', ())
    s = _state()
    if s.entries is None:
        return KernelStatus('jit', s.reason, ())
    if _PREFER_JIT:
        return KernelStatus('jit', _PREFER_JIT, ())
    return KernelStatus('aot', '', tuple(s.fallbacks))


# --------------------------------------------------------------------------- decorator
class Kernel:
    """A kernel of the ahead-of-time path: calls the extension's entry its arguments fit,
    else the JIT (:meth:`dispatcher`). ``py_func`` is the Python function."""

    def __init__(self, py_func: Callable[..., Any], options: dict[str, Any], name: str) -> None:
        self.py_func = py_func
        self.options = options
        self.name = name
        self.__name__ = py_func.__name__
        self.__doc__ = py_func.__doc__
        self.__wrapped__ = py_func
        self.entries = tuple(_state().entries.get(name, ()))  # type: ignore[union-attr]
        self._dispatcher: Any = None

    def __call__(self, *args: Any) -> Any:
        if _PREFER_JIT:
            return self.dispatcher()(*args)
        for entry, fits in self.entries:
            if fits(args):
                return entry(args)
        if os.environ.get('MOCAP_CALIB_AOT') == 'strict':
            raise ConfigError(
                f'kernel {self.name}: no ahead-of-time entry for ({_describe(args)}) '
                f'(MOCAP_CALIB_AOT=strict; the extension in {AOT_DIR} has '
                f'{len(self.entries)} for it: add the call to its module warm() and rebuild)'
            )
        _state().fallbacks.setdefault(f'{self.name}({_describe(args)})')
        return self.dispatcher()(*args)

    def dispatcher(self) -> Any:
        """The numba dispatcher of this kernel (numba imported and the JIT used)."""
        if self._dispatcher is None:
            with _JIT_LOCK:  # a node's threads may both get here first
                _jit_all()
        return self._dispatcher

    def __repr__(self) -> str:
        return f'<ahead-of-time kernel {self.name}: {len(self.entries)} entries>'


def _jit_all() -> None:
    """Give every :class:`Kernel` without one its numba dispatcher. Each function is
    compiled against a copy of its module's globals in which the other kernels are their
    dispatchers (numba types globals), so the modules themselves keep the entries."""
    import numba

    pending = [k for k in _state().kernels if k._dispatcher is None]
    shadows: dict[int, dict[str, Any]] = {}
    for k in pending:
        f = cast(FunctionType, k.py_func)
        g = shadows.setdefault(id(f.__globals__), dict(f.__globals__))
        copy = FunctionType(f.__code__, g, f.__name__, f.__defaults__, f.__closure__)
        copy.__qualname__ = f.__qualname__
        copy.__kwdefaults__ = f.__kwdefaults__
        k._dispatcher = numba.njit(**k.options)(copy)
    for g in shadows.values():
        for name, value in g.items():
            if isinstance(value, Kernel):
                g[name] = value._dispatcher


def njit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(**options)`` (the JIT path), or a :class:`Kernel` (ahead of time)."""
    state = _state()
    if state.entries is None:
        import numba

        return cast(Callable[[Callable[..., Any]], Any], numba.njit(**options))

    def decorate(fn: Callable[..., Any]) -> Kernel:
        kernel = Kernel(fn, options, f'{fn.__module__}.{fn.__qualname__}')
        state.kernels.append(kernel)
        return kernel

    return decorate


# --------------------------------------------------------------------------- loading
def _cpu_key() -> str:
    """A digest of this CPU's model and instruction-set flags (``/proc/cpuinfo``), or ''
    where there is none (the extension is then never loaded: it is built for one CPU)."""
    try:
        # utf-8, not ascii: a codec already loaded (ascii's import fell in the calibration)
        text = Path('/proc/cpuinfo').read_text(encoding='utf-8', errors='replace')
    except OSError:
        return ''
    keep = []
    for line in text.splitlines():
        key = line.split(':', 1)[0].strip()
        if key in ('vendor_id', 'model name', 'flags') and line not in keep:
            keep.append(line)
    return hashlib.sha256('\n'.join(keep).encode()).hexdigest()[:16] if keep else ''


def _source_digests(paths: list[str]) -> dict[str, str]:
    """Package-relative source path -> sha256 of its bytes ('' where it is missing)."""
    out = {}
    for rel in paths:
        try:
            out[rel] = hashlib.sha256((_PACKAGE_ROOT / rel).read_bytes()).hexdigest()
        except OSError:
            out[rel] = ''
    return out


def _identity() -> dict[str, str]:
    """What the extension must have been built for: Python, numpy and the CPU."""
    return {
        'python': importlib.machinery.EXTENSION_SUFFIXES[0],
        'numpy': np.__version__,
        'cpu': _cpu_key(),
    }


def _load() -> tuple[_Entries | None, str]:
    """The extension's entries by kernel name, or (None, why not)."""
    if os.environ.get('MOCAP_CALIB_AOT') == '0':
        return None, 'MOCAP_CALIB_AOT=0'
    manifest_path = AOT_DIR / _MANIFEST
    try:
        manifest = json.loads(manifest_path.read_text(encoding='utf-8'))
        fmt, sources, kernels = manifest['format'], manifest['sources'], manifest['kernels']
        extension = str(manifest['extension'])
    except FileNotFoundError:
        return None, f'not built ({manifest_path} missing: mocap-calib kernels --build)'
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return None, f'{manifest_path}: unreadable ({type(exc).__name__}: {exc})'
    if fmt != _FORMAT:
        return None, f'{manifest_path}: format {fmt!r}, not {_FORMAT} (built by another version)'
    for key, value in _identity().items():
        if not value or manifest.get(key) != value:
            return None, f'built for another {key} ({manifest.get(key)!r}, here {value!r})'
    stale = [
        rel for rel, digest in _source_digests(sorted(sources)).items() if digest != sources[rel]
    ]
    if stale:
        return None, f'sources changed since the build: {", ".join(stale)}'
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    if not re.fullmatch(re.escape(_EXTENSION) + '-[0-9a-f]{12}' + re.escape(suffix), extension):
        return None, f'{manifest_path}: names no extension of ours ({extension!r})'
    path = AOT_DIR / extension
    try:
        loader = importlib.machinery.ExtensionFileLoader(_EXTENSION, str(path))
        spec = importlib.util.spec_from_file_location(_EXTENSION, path, loader=loader)
        if spec is None:
            raise ImportError('no module spec')
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
        return {
            name: [(getattr(module, symbol), _checker(signature)) for symbol, signature in built]
            for name, built in kernels.items()
        }, ''
    except (ImportError, OSError, AttributeError, KeyError, TypeError, ValueError) as exc:
        return None, f'{path}: cannot be loaded ({type(exc).__name__}: {exc})'


# --------------------------------------------------------------------------- building
def warm_all() -> list[ModuleType]:
    """Import every kernel module (:data:`KERNEL_MODULES`, in order) and call its
    ``warm()``: on the JIT path that compiles (or loads from numba's cache) every kernel
    with the types the product calls it with (``./run setup``: ``python -m
    mocap_calib.core.compiled warm``). Returns the modules."""
    modules = [importlib.import_module(name) for name in KERNEL_MODULES]
    for module in modules:
        module.warm()
    return modules


def _imported_sources(module_names: tuple[str, ...]) -> list[str]:
    """The kernel modules' files and those of every ``mocap_calib`` module they import
    names from at module level, and so on (constants and inlined functions are compiled
    in), package-relative."""
    seen: list[str] = []
    todo = list(module_names)
    while todo:
        name = todo.pop()
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ConfigError(f'kernel sources: module {name} not found')
        rel = str(Path(spec.origin).resolve().relative_to(_PACKAGE_ROOT))
        if rel in seen:
            continue
        seen.append(rel)
        tree = ast.parse(Path(spec.origin).read_bytes(), filename=spec.origin)
        for node in tree.body:  # the module's own imports, not a function's lazy ones
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module.startswith('mocap_calib.') and node.module != __name__:
                    todo.append(node.module)
    return sorted(seen)


def _signature_items(sig: Any) -> list[list[Any]] | None:
    """A numba signature -> the manifest's items (see ``_SCALAR_TYPES``); None for a
    signature with a literal argument (a call from another kernel, never from Python);
    ConfigError for a type the checks cannot tell apart."""
    from numba.core import types

    items: list[list[Any]] = []
    for t in sig.args:
        if isinstance(t, types.Literal):
            return None
        if isinstance(t, types.Array) and t.layout == 'C' and t.aligned:
            items.append(['array', str(np.dtype(str(t.dtype))), t.ndim, t.mutable])
        elif t == types.float64:
            items.append(['scalar', 'float64'])
        elif t == types.int64:
            items.append(['scalar', 'int64'])
        elif t == types.boolean:
            items.append(['scalar', 'bool'])
        else:
            raise ConfigError(f'argument type {t} of {sig} cannot be built ahead of time')
    return items


def _entry(dispatcher: Any) -> Callable[[tuple[Any, ...]], Any]:
    """The function exported in a kernel's place: it takes the call's arguments as one
    tuple and calls the kernel's dispatcher with them, so that the kernel is compiled with
    its own options (``error_model``; pycc compiles what it exports with its defaults)."""

    def entry(args: tuple[Any, ...]) -> Any:
        return dispatcher(*args)

    return entry


def build(out_dir: Path = AOT_DIR) -> dict[str, Any]:
    """Build every kernel module's kernels, with the signatures its ``warm()`` compiles,
    into the extension and manifest in ``out_dir`` (atomically: the old ones stay until the
    new are complete). Needs numba, a C compiler and the JIT path in this process
    (``MOCAP_CALIB_AOT=0``: ``python -m mocap_calib.core.compiled build`` sets it).
    Returns the manifest."""
    if _state().entries is not None:
        raise ConfigError("build(): run with MOCAP_CALIB_AOT=0 (the kernels must be numba's)")
    import numba

    types: Any = importlib.import_module('numba.core.types')
    pycc: Any = importlib.import_module('numba.pycc')  # untyped
    sources = _imported_sources(KERNEL_MODULES)
    kernels: dict[str, list[list[Any]]] = {}
    cc = pycc.CC(_EXTENSION)
    cc.target_cpu = 'host'
    cc.verbose = False
    for module in warm_all():
        module_name = module.__name__
        for attr, obj in vars(module).items():
            if not isinstance(obj, numba.core.dispatcher.Dispatcher):
                continue
            obj = cast(Any, obj)
            if obj.py_func.__module__ != module_name or not obj.signatures:
                continue
            name = f'{module_name}.{obj.py_func.__qualname__}'
            for i, sig in enumerate(obj.signatures):
                full = obj.overloads[sig].signature
                symbol = f'{attr}__{module_name.split(".")[-2]}_{module_name.split(".")[-1]}_{i}'
                items = _signature_items(full)
                if items is None:
                    continue
                packed = full.return_type(types.Tuple(full.args))
                cc.export(symbol, packed)(_entry(obj))
                kernels.setdefault(name, []).append([symbol, items])
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix='.build-') as tmp:
        cc.output_dir = tmp
        cc.compile()
        built = [p for p in Path(tmp).iterdir() if p.name.startswith(_EXTENSION)]
        if len(built) != 1:
            raise ConfigError(f'build(): expected one extension in {tmp}, found {built}')
        digest = hashlib.sha256(built[0].read_bytes()).hexdigest()[:12]
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        extension = f'{_EXTENSION}-{digest}{suffix}'
        manifest = {
            'format': _FORMAT,
            **_identity(),
            'numba': numba.__version__,
            'extension': extension,
            'sources': _source_digests(sources),
            'kernels': kernels,
        }
        os.replace(built[0], out_dir / extension)
        staged = Path(tmp) / _MANIFEST
        staged.write_text(json.dumps(manifest, indent=1, sort_keys=True) + '\n', 'utf-8')
        previous = _previous_extension(out_dir)
        os.replace(staged, out_dir / _MANIFEST)
    if previous and previous != extension:
        (out_dir / previous).unlink(missing_ok=True)
    return manifest


def _previous_extension(out_dir: Path) -> str | None:
    """The extension the manifest in ``out_dir`` names now (replaced by a build)."""
    try:
        return str(json.loads((out_dir / _MANIFEST).read_text('utf-8'))['extension'])
    except (OSError, ValueError, KeyError):
        return None


def _main(argv: list[str]) -> int:
    """``python -m mocap_calib.core.compiled check`` exits 0 when the extension in
    :data:`AOT_DIR` (``MOCAP_CALIB_AOT_DIR``) is current, 1 with the reason otherwise;
    ``warm`` runs :func:`warm_all`; ``build [DIR]`` builds it into DIR (default
    :data:`AOT_DIR`)."""
    command = argv[0] if argv else ''
    if command not in ('check', 'warm', 'build') or (command != 'build' and argv[1:]):
        print(
            'usage: python -m mocap_calib.core.compiled check | warm | build [DIR]',
            file=sys.stderr,
        )
        return 2
    if command == 'warm':
        warm_all()
        return 0
    if argv[0] == 'check':
        s = status()
        print(s.path if s.path == 'aot' else f'{s.path}: {s.reason}')
        return 0 if s.path == 'aot' else 1
    manifest = build(Path(argv[1]) if len(argv) > 1 else AOT_DIR)
    n = sum(len(v) for v in manifest['kernels'].values())
    print(f'built {n} entries of {len(manifest["kernels"])} kernels: {manifest["extension"]}')
    return 0


if __name__ == '__main__':
    if sys.argv[1:2] == ['build']:
        os.environ['MOCAP_CALIB_AOT'] = '0'
    # the kernel modules import mocap_calib.core.compiled, not this __main__ copy
    from mocap_calib.core import compiled as _compiled

    sys.exit(_compiled._main(sys.argv[1:]))
