"""A take too large for the refinement's memory is subsampled evenly, and says so."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.observations import UNLABELLED, Observations
from mocap_calib.core.pipeline import limit_frames
from mocap_calib.core.refine.config import RefineConfig


def _obs(frames: int) -> Observations:
    f = np.repeat(np.arange(frames, dtype=np.int64), 2)
    return Observations(
        ('a', 'b'),
        f,
        np.tile(np.array([0, 1], dtype=np.int64), frames),
        np.ones((f.size, 2)),
        np.full(f.size, UNLABELLED, dtype=np.int64),
    )


def test_a_take_that_fits_is_kept_whole() -> None:
    obs = _obs(100)
    kept, warning = limit_frames(obs, 100)
    assert kept is obs and warning is None


def test_a_larger_take_keeps_every_kth_frame_and_warns() -> None:
    kept, warning = limit_frames(_obs(1001), 100)
    frames = np.unique(kept.frame)
    assert frames.tolist() == list(range(0, 1001, 11))  # k = ceil(1001 / 100)
    assert frames.size <= 100 and len(kept) == 2 * frames.size
    assert warning is not None and warning.name == 'max_wand_frames'
    assert (warning.value, warning.limit, warning.passed) == (1001.0, 100.0, False)
    assert 'raise refine.max_wand_frames' in warning.describe()
    again, _ = limit_frames(_obs(1001), 100)
    assert np.array_equal(again.frame, kept.frame)  # deterministic


def test_the_limit_is_a_refine_parameter() -> None:
    assert RefineConfig.from_mapping({'max_wand_frames': 2000}).max_wand_frames == 2000
    with pytest.raises(ConfigError, match='max_wand_frames must be an integer'):
        RefineConfig.from_mapping({'max_wand_frames': 2.5})
    with pytest.raises(ConfigError, match='max_wand_frames must be >= min_wand_frames'):
        RefineConfig(max_wand_frames=5)
