"""The lab: simulator, renderer, statistics and the paper's experiments.

Nothing in ``core``, ``io`` or ``ros`` imports this package; the CLI's lab commands
(simulate, make-bag, experiments) and the tests and benchmarks do.
"""

from __future__ import annotations

__all__: list[str] = []
