"""WandSamples.take: the checked constructor's samples (copies, read-only); others refused."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.samples import WandSamples


def _samples(f: int = 40, c: int = 3) -> WandSamples:
    rng = np.random.default_rng(5)
    uv = rng.uniform(0, 1000, (f, 2, c, 2))
    mask = rng.random((f, 2, c)) > 0.3
    uv[~mask] = np.nan  # the constructor zeroes what is not seen
    return WandSamples(tuple(f'cam{i}' for i in range(c)), np.arange(f) * 3, uv, mask)


def test_take_equals_the_checked_constructor() -> None:
    w = _samples()
    rng = np.random.default_rng(1)
    for rows in (
        w.valid,
        np.zeros(len(w), dtype=bool),
        np.flatnonzero(rng.random(len(w)) > 0.5),
        np.array([5, 1, 5], dtype=np.int32),
    ):
        got = w.take(rows)
        want = WandSamples(w.camera_names, w.frame[rows], w.uv_px[rows], w.mask[rows])
        assert got.camera_names == want.camera_names
        for name in ('frame', 'uv_px', 'mask'):
            a, b = getattr(got, name), getattr(want, name)
            assert a.dtype == b.dtype and np.array_equal(a, b), name
            assert not a.flags.writeable, name
            assert not np.shares_memory(a, getattr(w, name)), name


def test_take_of_anything_else_is_checked() -> None:
    w = _samples()
    with pytest.raises(ObservationError):
        w.take(3)  # (2, C) mask: not samples
    with pytest.raises(IndexError):
        w.take(np.ones(len(w) + 1, dtype=bool))
    assert len(w.take(slice(2, 9))) == 7
