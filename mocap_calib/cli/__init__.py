"""The ``mocap-calib`` command (``python -m mocap_calib.cli``): one module per group of verbs."""

from __future__ import annotations

import time

#: When the command started importing (``-v`` prints the imports as a stage).
IMPORT_START_S = time.perf_counter()

from mocap_calib.cli.app import main, run  # noqa: E402

__all__ = ['IMPORT_START_S', 'main', 'run']
