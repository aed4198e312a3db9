"""The shared configuration checks: one meaning of integer/number, one message shape."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.checks import ParameterChecks, is_int, is_real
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
