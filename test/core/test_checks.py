"""The shared configuration checks: one meaning of integer/number, one message shape."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from mocap_calib.core.checks import ParameterChecks, Span, check_ranges, is_int, is_real
from mocap_calib.core.errors import ConfigError

CHECK = ParameterChecks('widget parameter')


def test_bool_is_neither_int_nor_real_numpy_scalars_are_both() -> None:
    assert is_int(3) and is_int(np.int64(3)) and not is_int(True) and not is_int(3.0)
    assert is_real(3) and is_real(np.float32(0.5)) and not is_real(False) and not is_real('1')


def test_real_ranges_and_messages() -> None:
    CHECK.real('gain', 0.0, low=0.0)
    CHECK.real('gain', 1.0, low=0.0, high=1.0)
    with pytest.raises(ConfigError, match=r"widget parameter 'gain': must be > 0.0, got 0.0"):
        CHECK.real('gain', 0.0, low=0.0, low_open=True)
    with pytest.raises(ConfigError, match=r"'gain': must be >= 1.0, got 0.5"):
        CHECK.real('gain', 0.5, low=1.0)
    with pytest.raises(ConfigError, match=r"'gain': must be <= 1.0, got 2"):
        CHECK.real('gain', 2, high=1.0)
    for bad in (float('nan'), float('inf'), True, '1.0', None):
        with pytest.raises(ConfigError, match=r"'gain': expected a finite number"):
            CHECK.real('gain', bad)


def test_int_ranges_and_messages() -> None:
    CHECK.int('count', np.int32(2), low=2)
    with pytest.raises(ConfigError, match=r"widget parameter 'count': must be >= 1, got 0"):
        CHECK.int('count', 0, low=1)
    for bad in (1.0, True, '2'):
        with pytest.raises(ConfigError, match=r"'count': expected an integer"):
            CHECK.int('count', bad, low=0)


def test_span_says_its_bounds_and_holds_only_numbers_within_them() -> None:
    assert str(Span(low=0, low_open=True)) == '> 0'
    assert str(Span(low=1)) == '>= 1'
    assert str(Span(0, 1, high_open=True)) == 'in [0, 1)'
    assert str(Span(0, 0.5, low_open=True, high_open=True)) == 'in (0, 0.5)'
    assert str(Span(high=2)) == '<= 2'
    half_open = Span(0, 1, high_open=True)
    assert half_open.holds(0) and half_open.holds(np.float32(0.5)) and not half_open.holds(1)
    for bad in (True, '0.5', None, float('nan'), float('inf')):
        assert not Span(low=0).holds(bad)
    assert Span(low=1, finite=False).holds(float('inf'))
    assert not Span(low=1, finite=False).holds(float('nan'))
    assert Span(low=1, integer=True).holds(np.int64(3))
    assert not Span(low=1, integer=True).holds(3.0)


@dataclass(frozen=True)
class _Widget:
    gain: float = 1.0
    count: int = 2


def test_check_ranges_words_the_first_field_out_of_its_span() -> None:
    spans = {'gain': Span(low=0, low_open=True), 'count': Span(low=3, integer=True)}
    with pytest.raises(ConfigError, match=r'^widget\.count must be >= 3, got 2$'):
        check_ranges(_Widget(), spans, 'widget.{name} must be {span}, got {value}')
    with pytest.raises(ConfigError, match=r"^widget 'gain': 0 outside \[0, None\]$"):
        check_ranges(
            _Widget(gain=0, count=9), spans, 'widget {name!r}: {value} outside [{low}, {high}]'
        )
    check_ranges(_Widget(count=3), spans, 'unused {name}')
