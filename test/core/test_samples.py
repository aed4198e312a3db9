"""The calibration samples (core/samples.py): WandSamples.take without checking again."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.samples import WandSamples


def _samples() -> WandSamples:
    rng = np.random.default_rng(3)
    mask = rng.random((6, 2, 3)) > 0.3
    uv = rng.random((6, 2, 3, 2)) * 1000.0
    uv[~mask] = np.nan  # not seen: any value, the constructor writes 0
    return WandSamples(('a', 'b', 'c'), np.arange(10, 16), uv, mask)


@pytest.mark.parametrize(
    'rows',
    [
        np.array([True, False, True, True, False, True]),
        np.array([4, 0, 4]),
        np.array([], dtype=np.int64),
        [5, 1],
        slice(1, 4),
    ],
)
def test_take_equals_the_checked_constructor(rows: object) -> None:
    w = _samples()
    got = w.take(rows)  # type: ignore[arg-type]
    want = WandSamples(w.camera_names, w.frame[rows], w.uv_px[rows], w.mask[rows])  # type: ignore[index]
    assert got.camera_names == want.camera_names
    for name in ('frame', 'uv_px', 'mask'):
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.array_equal(a, b)
        assert not a.flags.writeable
    for name in ('uv_px', 'mask'):  # copies, as the constructor's (frame: a slice's view)
        assert not np.shares_memory(getattr(got, name), getattr(w, name))
    assert np.array_equal(got.valid, want.valid)


def test_take_keeps_the_constructors_errors() -> None:
    w = _samples()
    with pytest.raises(IndexError):
        w.take(np.array([6]))
    with pytest.raises(ObservationError, match='mask must be'):
        w.take(2)  # type: ignore[arg-type]  # a scalar drops the frame axis
