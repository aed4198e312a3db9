"""order_stats: numpy's median, percentile, unique and setdiff1d to the bit, without numpy.ma."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mocap_calib.core.order_stats import median, percentile, setdiff, unique


def _same(a: float, b: float) -> bool:
    """Equal to the bit (NaN equal to NaN)."""
    return np.float64(a).tobytes() == np.float64(b).tobytes()


def _samples() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    out = []
    for n in [*range(1, 40), 99, 100, 1000, 1001]:
        out.append(rng.normal(0.0, 3.0, n))
        out.append(np.abs(rng.standard_cauchy(n)))  # heavy tails, like residuals
        out.append(rng.integers(0, 5, n).astype(np.float64))  # ties
    return out


def test_median_equals_numpy_to_the_bit() -> None:
    for a in _samples():
        assert _same(median(a), float(np.median(a))), a.size
    assert _same(median(np.array([[3.0, 1.0], [2.0, 4.0]])), float(np.median([1, 2, 3, 4.0])))
    assert np.isnan(median(np.array([1.0, np.nan, 2.0])))
    assert np.isnan(median(np.zeros(0)))


@pytest.mark.parametrize('q', [0.0, 1.0, 5.0, 25.0, 50.0, 62.5, 95.0, 99.0, 99.9, 100.0])
def test_percentile_equals_numpy_to_the_bit(q: float) -> None:
    for a in _samples():
        assert _same(percentile(a, q), float(np.percentile(a, q))), (a.size, q)
    assert _same(percentile(np.array([2.0, 1.0]), 95), float(np.percentile([2.0, 1.0], 95)))
    assert np.isnan(percentile(np.array([1.0, np.nan]), 50.0))
    with pytest.raises(ValueError):
        percentile(np.zeros(0), 50.0)
    with pytest.raises(ValueError):
        percentile(np.ones(3), 100.5)


def test_unique_and_setdiff_equal_numpy() -> None:
    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 17, 1000):
        a = rng.integers(-5, 40, n)
        u = unique(a)
        assert u.dtype == np.unique(a).dtype and np.array_equal(u, np.unique(a))
        m = int(rng.integers(0, 50))
        d = setdiff(m, a)
        want = np.setdiff1d(np.arange(m), a)
        assert d.dtype == want.dtype and np.array_equal(d, want), (n, m)


_WINDOW = r"""
import json, sys
import numpy as np
from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.lab.simulate import SimConfig, simulate_session
s = simulate_session(SimConfig(preset='paper4', wand_frames=150, validation_frames=0),
                     np.random.default_rng(2))
sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
before = 'numpy.ma' in sys.modules
result = calibrate_offline(s.static.observations, s.wand.observations, THREE_AXIS_FRAME,
                           sizes, PipelineConfig(method='airls'))
print(json.dumps({'before': before, 'after': 'numpy.ma' in sys.modules,
                  'gates': len(result.gates.results)}))
"""


def test_calibration_leaves_numpy_ma_unimported() -> None:
    """A cold process's calibration imports no numpy.ma (12-18 ms of the printed time)."""
    if np.lib.NumpyVersion(np.__version__) < '2.0.0':
        pytest.skip('numpy 1.x imports numpy.ma itself')
    proc = subprocess.run(
        [sys.executable, '-c', _WINDOW], capture_output=True, text=True, timeout=600, check=True
    )
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got['gates'] > 0
    assert not got['before'], 'the simulation imported numpy.ma: the test would prove nothing'
    assert not got['after'], 'calibrate_offline imported numpy.ma'
