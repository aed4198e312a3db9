"""Shared checks of configuration values: one wording for every component's config.

Each frozen config dataclass validates itself once, on construction (ARCHITECTURE.md,
"Conventions"); these helpers give them one definition of "an integer" and "a finite
number" (bool is neither; numpy scalars are both) and one message shape that names the
parameter and the value seen: ``detector parameter 'stride': must be >= 1, got 0``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal, Union, cast, get_args, get_origin, get_type_hints

import numpy as np

from mocap_calib.core.errors import ConfigError

__all__ = [
    'ParameterChecks',
    'Span',
    'check_field_types',
    'check_ranges',
    'is_int',
    'is_real',
    'nearest_name',
    'refuse_unknown_keys',
]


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


def _is_bool(value: object) -> bool:
    return isinstance(value, bool | np.bool_)


def _is_str(value: object) -> bool:
    return isinstance(value, str)


def _describe(hint: Any) -> str:
    """How a message names the type a field expects."""
    origin = get_origin(hint)
    if hint is int:
        return 'an integer'
    if hint is float:
        return 'a finite number'
    if hint is bool:
        return 'a bool'
    if hint is str:
        return 'a string'
    if origin is Literal:
        return f'one of {get_args(hint)!r}'
    if origin in (Union, types.UnionType):
        return ' or '.join('null' if a is type(None) else _describe(a) for a in get_args(hint))
    if origin in (tuple, frozenset, set, list):
        raw = get_args(hint)
        args = [a for a in raw if a is not Ellipsis]
        plural = {int: 'integers', float: 'numbers', str: 'strings', bool: 'bools'}
        if len(set(args)) != 1 or args[0] not in plural:
            return 'a list'
        count = '' if Ellipsis in raw or origin is not tuple else f'{len(args)} '
        return f'a list of {count}{plural[args[0]]}'
    if isinstance(hint, type):
        return f'a {hint.__name__}'
    return str(hint)


def _checker(hint: Any) -> Callable[[object], bool] | None:
    """A predicate for values of ``hint``, or None when the hint is not checked here."""
    origin = get_origin(hint)
    if hint is int:
        return is_int
    if hint is float:
        return is_real
    if hint is bool:
        return _is_bool
    if hint is str:
        return _is_str
    if hint is type(None):
        return lambda v: v is None
    if origin is Literal:
        choices = get_args(hint)
        return lambda v: any(type(v) is type(c) and v == c for c in choices)
    if origin in (Union, types.UnionType):
        parts = [_checker(a) for a in get_args(hint)]
        if any(p is None for p in parts):
            return None
        checks = cast(list[Callable[[object], bool]], parts)
        return lambda v: any(c(v) for c in checks)
    if origin in (tuple, frozenset, set):
        args = get_args(hint)
        container = (tuple, list) if origin is tuple else (frozenset, set, tuple, list)
        if origin is tuple and args and args[-1] is not Ellipsis:
            items = [_checker(a) for a in args]
            if any(c is None for c in items):
                return lambda v: isinstance(v, container)
            fixed = cast(list[Callable[[object], bool]], items)
            return lambda v: (
                isinstance(v, container)
                and len(v) == len(fixed)
                and all(c(x) for c, x in zip(fixed, v, strict=True))
            )
        item = _checker(args[0]) if args else None
        if item is None:
            return lambda v: isinstance(v, container)
        each = item
        return lambda v: isinstance(v, container) and all(each(x) for x in v)
    if isinstance(hint, type) and origin is None and hint.__module__ != 'typing':
        if hint is object:
            return None
        return lambda v: isinstance(v, hint)
    return None  # Any, callables, type variables: not checked


@cache
def _field_checks(cls: type) -> tuple[tuple[str, Callable[[object], bool], str], ...]:
    hints = get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        hint = hints.get(f.name)
        check = _checker(hint) if hint is not None else None
        if check is not None:
            out.append((f.name, check, _describe(hint)))
    return tuple(out)


def check_field_types(config: object, what: str) -> None:
    """Check every field of the dataclass instance ``config`` against its annotation.

    ``int`` takes Python and numpy integers but not bool (a YAML ``true`` is no count);
    ``float`` takes any real number but bool; ``bool`` only true/false; a ``Literal`` one
    of its values; ``tuple[...]``/``frozenset[...]`` a list of the element type; a
    dataclass or other class an instance of it. ``Any`` and callables are not checked.
    Called first in each config's ``__post_init__``, so a value of the wrong type is a
    :class:`ConfigError` naming the parameter, never a ``TypeError`` deep in the solver.

    Args:
        config: a dataclass instance.
        what: how a message names the owner, e.g. ``'lm parameter'``.

    Raises:
        ConfigError: ``lm parameter 'max_iterations': expected an integer, got 2.5``.
    """
    cls: Any = type(config)
    for name, check, expected in _field_checks(cls):
        value = getattr(config, name)
        if not check(value):
            raise ConfigError(f'{what} {name!r}: expected {expected}, got {value!r}')


@dataclass(frozen=True, slots=True)
class Span:
    """The values a numeric config field may take: a finite number (an integer with
    ``integer``; infinity too with ``finite=False``, NaN never) within the bounds;
    ``None`` leaves that side open.

    ``str(span)`` is how a message says it: ``> 0``, ``>= 1``, ``in [0, 1)``.

    Attributes:
        low, high: the bounds, or None for no bound on that side.
        low_open, high_open: the bound itself is excluded.
        integer: only integers (bool is none).
        finite: refuse infinity (e.g. ``outlier_factor: .inf`` is "no outliers").
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    finite: bool = True

    def holds(self, value: object) -> bool:
        """True when ``value`` is a finite number (integer) within the bounds."""
        if not (is_int(value) if self.integer else is_real(value)):
            return False
        x = float(cast(float, value))
        if math.isnan(x) or (self.finite and math.isinf(x)):
            return False
        if self.low is not None and (x < self.low or (self.low_open and x == self.low)):
            return False
        return self.high is None or not (x > self.high or (self.high_open and x == self.high))

    def __str__(self) -> str:
        if self.low is not None and self.high is not None:
            left = '(' if self.low_open else '['
            right = ')' if self.high_open else ']'
            return f'in {left}{self.low}, {self.high}{right}'
        if self.low is not None:
            return f'{">" if self.low_open else ">="} {self.low}'
        if self.high is not None:
            return f'{"<" if self.high_open else "<="} {self.high}'
        return 'finite'


def check_ranges(config: object, spans: Mapping[str, Span], message: str) -> None:
    """Check the fields ``spans`` names, in its order, against their spans.

    Called in a config's ``__post_init__`` after :func:`check_field_types`, so each
    component keeps its own wording in one template.

    Args:
        config: a dataclass instance.
        spans: field name -> the values it may take.
        message: a ``str.format`` template of the error; it may use ``{name}``,
            ``{value}`` (``{value!r}``), ``{span}`` (``> 0``, ``in [0, 1]``), ``{low}``
            and ``{high}``, e.g. ``'rematch.{name} must be a finite number {span}, got
            {value!r}'``.

    Raises:
        ConfigError: the first field out of its span, worded by ``message``.
    """
    for name, span in spans.items():
        value = getattr(config, name)
        if not span.holds(value):
            raise ConfigError(
                message.format(name=name, value=value, span=span, low=span.low, high=span.high)
            )


def nearest_name(name: str, known: Iterable[str]) -> str | None:
    """The known name closest to ``name`` (difflib's ratio >= 0.6), or None."""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return close[0] if close else None


def refuse_unknown_keys(keys: Iterable[object], known: Collection[str], where: str) -> None:
    """Refuse the first key that is not in ``known``, naming the nearest known one.

    Args:
        keys: the keys given (e.g. a YAML mapping's).
        known: the valid names.
        where: how the message names the mapping, e.g. ``'refine.lm'``.

    Raises:
        ConfigError: ``gates: unknown key 'min_coverag' (did you mean 'min_coverage'?);
            valid keys: ...``.
    """
    for key in keys:
        if key in known:
            continue
        near = nearest_name(str(key), known)
        hint = f' (did you mean {near!r}?)' if near else ''
        raise ConfigError(
            f'{where}: unknown key {key!r}{hint}; valid keys: {", ".join(sorted(known))}'
        )
