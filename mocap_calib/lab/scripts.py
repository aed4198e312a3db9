"""Loading a script of the repository (a bench, a test harness) as a module.

``bench/`` and ``test/`` are no packages (pytest runs in importlib mode), so a test that
checks a benchmark, or a benchmark that reuses a test harness, loads the file itself.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

from mocap_calib.core.errors import ConfigError

__all__ = ['load_script']


def load_script(path: Path) -> ModuleType:
    """The Python file ``path`` imported as the module named after its stem.

    The module is registered in ``sys.modules`` before it runs: dataclasses look their
    module up there. Raises :class:`ConfigError` naming the file when it does not exist.
    """
    if not path.is_file():
        raise ConfigError(f'{path}: no such script')
    spec = importlib.util.spec_from_file_location(path.stem, path)
    if spec is None or spec.loader is None:
        raise ConfigError(f'{path}: not a Python module')
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module
