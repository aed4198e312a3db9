"""Shared checks of configuration values: one wording for every component's config.

Each frozen config dataclass validates itself once, on construction (ARCHITECTURE.md,
"Conventions"); these helpers give them one definition of "an integer" and "a finite
number" (bool is neither; numpy scalars are both) and one message shape that names the
parameter and the value seen: ``detector parameter 'stride': must be >= 1, got 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np

from mocap_calib.core.errors import ConfigError

__all__ = ['ParameterChecks', 'is_int', 'is_real']


def is_int(value: object) -> bool:
    """True for a Python or numpy integer, False for bool (a YAML ``true`` is no count)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def is_real(value: object) -> bool:
    """True for a Python or numpy integer or float, False for bool."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool
    )


@dataclass(frozen=True, slots=True)
class ParameterChecks:
    """Range checks that raise :class:`ConfigError` naming ``what`` and the parameter.

    Attributes:
        what: how a message names the parameter's owner, e.g. ``'detector parameter'``.
    """

    what: str

    def real(
        self,
        name: str,
        value: object,
        *,
        low: float | None = None,
        high: float | None = None,
        low_open: bool = False,
    ) -> None:
        """A finite number in ``[low, high]`` (``(low, high]`` with ``low_open``).

        Raises:
            ConfigError: not a finite number, or out of range.
        """
        if not is_real(value) or not math.isfinite(float(cast(float, value))):
            raise ConfigError(f'{self.what} {name!r}: expected a finite number, got {value!r}')
        number = float(cast(float, value))
        if low is not None and (number < low or (low_open and number == low)):
            bound = '>' if low_open else '>='
            raise ConfigError(f'{self.what} {name!r}: must be {bound} {low}, got {value!r}')
        if high is not None and number > high:
            raise ConfigError(f'{self.what} {name!r}: must be <= {high}, got {value!r}')

    def int(self, name: str, value: object, *, low: int) -> None:
        """An integer >= ``low``.

        Raises:
            ConfigError: not an integer (bool included), or below ``low``.
        """
        if not is_int(value):
            raise ConfigError(f'{self.what} {name!r}: expected an integer, got {value!r}')
        if int(cast(int, value)) < low:
            raise ConfigError(f'{self.what} {name!r}: must be >= {low}, got {value!r}')
