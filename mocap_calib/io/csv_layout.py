"""Other tools' long-form CSVs: column names, row filters and the pixel origin.

A long-form CSV from another tool has the same content as ours (one row per blob) under
other names (``Frame,Camera,X,Y,...``), often with rows to leave out (a status column:
raw, filtered, interpolated) and sometimes 1-based pixels (MATLAB and the tools built on
it: the top-left pixel's centre is (1, 1), ours and OpenCV's (0, 0)). A
:class:`CsvLayout` says how to read one without a conversion script:

* ``--columns frame=Frame,camera=Camera,u=X,v=Y[,label=Marker]``: our column = theirs;
* ``--where Status=Raw`` (repeatable; ``COLUMN=VALUE`` keeps rows equal to VALUE,
  ``COLUMN!=VALUE`` drops them; all must hold): the kept rows;
* ``--origin matlab``: 1-based pixels, converted on reading (``u - 1``, ``v - 1``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from mocap_calib.core.errors import ConfigError

__all__ = [
    'COLUMNS',
    'ORIGINS',
    'RowFilter',
    'CsvLayout',
    'parse_columns',
    'parse_where',
]

COLUMNS: tuple[str, ...] = ('frame', 'camera', 'u', 'v', 'label', 'size')
"""Our columns: ``frame``, ``camera``, ``u``, ``v`` (required), ``label`` and ``size`` (the
blob diameter, px; optional)."""

ORIGINS: Mapping[str, float] = {'opencv': 0.0, 'matlab': 1.0}
"""Pixel origins of a long-form CSV: the coordinate of the top-left pixel's centre."""


@dataclass(frozen=True, slots=True)
class RowFilter:
    """One ``--where``: keep the rows whose ``column`` equals (or, negated, differs from)
    ``value`` (text compared after stripping spaces)."""

    column: str
    value: str
    negate: bool = False

    def keeps(self, cell: str) -> bool:
        """True when a row with this cell is kept."""
        return (cell.strip() == self.value) != self.negate

    def __str__(self) -> str:
        return f'{self.column}{"!=" if self.negate else "="}{self.value}'


@dataclass(frozen=True, slots=True)
class CsvLayout:
    """How to read a long-form observations CSV.

    Attributes:
        columns: our column name -> the file's header name (missing ones: the same name).
        where: filters every kept row satisfies.
        origin: pixel origin of the file, a key of :data:`ORIGINS`.
    """

    columns: Mapping[str, str] = field(default_factory=dict)
    where: tuple[RowFilter, ...] = ()
    origin: str = 'opencv'

    def __post_init__(self) -> None:
        unknown = sorted(set(self.columns) - set(COLUMNS))
        if unknown:
            raise ConfigError(f'--columns: unknown columns {unknown}; ours are {list(COLUMNS)}')
        theirs = list(self.columns.values())
        twice = sorted({c for c in theirs if theirs.count(c) > 1})
        if twice:
            raise ConfigError(f'--columns: the file column(s) {twice} are given for two of ours')
        if self.origin not in ORIGINS:
            raise ConfigError(f'--origin must be one of {list(ORIGINS)}, got {self.origin!r}')
        object.__setattr__(self, 'columns', dict(self.columns))
        object.__setattr__(self, 'where', tuple(self.where))

    def header_name(self, ours: str) -> str:
        """The file's header name of one of our columns."""
        return self.columns.get(ours, ours)

    @property
    def offset_px(self) -> float:
        """What to subtract from the file's pixels to get ours (OpenCV's)."""
        return ORIGINS[self.origin]

    @property
    def is_default(self) -> bool:
        """True for our own layout (`frame,camera,u,v`, OpenCV pixels: the README's CSV files)."""
        return (
            not self.where
            and self.origin == 'opencv'
            and all(k == v for k, v in self.columns.items())
        )


def parse_columns(text: str) -> dict[str, str]:
    """``frame=Frame,camera=Camera,u=X,v=Y`` -> ``{'frame': 'Frame', ...}``.

    Raises:
        ConfigError: an item without ``=``, an empty name, or one of ours twice.
    """
    out: dict[str, str] = {}
    for item in text.split(','):
        ours, sep, theirs = item.partition('=')
        ours, theirs = ours.strip(), theirs.strip()
        if not sep or not ours or not theirs:
            raise ConfigError(f'--columns: expected OURS=THEIRS (e.g. u=X), got {item!r}')
        if ours in out:
            raise ConfigError(f'--columns: {ours!r} given twice')
        out[ours] = theirs
    return out


def parse_where(items: Sequence[str]) -> tuple[RowFilter, ...]:
    """``['Status=Raw', 'Flag!=1']`` -> filters.

    Raises:
        ConfigError: an item without ``=`` or with an empty column name.
    """
    out = []
    for item in items:
        negate = '!=' in item
        column, sep, value = item.partition('!=' if negate else '=')
        if not sep or not column.strip():
            raise ConfigError(f'--where: expected COLUMN=VALUE or COLUMN!=VALUE, got {item!r}')
        out.append(RowFilter(column.strip(), value.strip(), negate))
    return tuple(out)
