"""Dense, labelled calibration samples: what the optimiser consumes.

The matcher turns unlabelled blobs into :class:`WandSamples` (two wand markers per frame,
each seen by a subset of cameras); the static stage turns the still frame into
:class:`StaticSamples` (every frame marker's mean centroid per camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.observations import IntArray

__all__ = ['BoolArray', 'StaticSamples', 'WandSamples']

BoolArray = npt.NDArray[np.bool_]


def _check(uv: Array, mask: BoolArray, what: str) -> tuple[Array, BoolArray]:
    uv = np.array(uv, dtype=np.float64)
    mask = np.array(mask, dtype=bool)
    if uv.shape[:-1] != mask.shape or uv.shape[-1] != 2:
        raise ObservationError(f'{what}: uv shape {uv.shape} does not fit mask shape {mask.shape}')
    if not np.all(np.isfinite(uv[mask])):
        raise ObservationError(f'{what}: non-finite pixel coordinates where the mask is set')
    uv[~mask] = 0.0
    uv.setflags(write=False)
    mask.setflags(write=False)
    return uv, mask


@dataclass(frozen=True, slots=True)
class StaticSamples:
    """Mean centroid of every static-object marker in every camera.

    Attributes:
        camera_names: C names, rig order.
        uv_px: (C, M, 2) mean pixel position of marker m in camera c.
        mask: (C, M) True where camera c saw marker m.
        spread_px: (C, M) RMS scatter of the per-frame centroids around the mean, px
            (large values mean the frame moved or a blob flickered).
        n_frames: (C,) frames averaged per camera.
    """

    camera_names: tuple[str, ...]
    uv_px: Array
    mask: BoolArray
    spread_px: Array
    n_frames: IntArray

    def __post_init__(self) -> None:
        uv, mask = _check(self.uv_px, self.mask, 'static samples')
        object.__setattr__(self, 'uv_px', uv)
        object.__setattr__(self, 'mask', mask)
        object.__setattr__(self, 'camera_names', tuple(self.camera_names))
        if mask.shape[0] != len(self.camera_names):
            raise ObservationError(
                f'static samples: {mask.shape[0]} camera rows for {len(self.camera_names)} names'
            )


@dataclass(frozen=True, slots=True)
class WandSamples:
    """Matched two-marker wand observations, one row per frame.

    The two markers of a frame need not be told apart for the length error (eq. 15),
    but a marker index stays with the same physical marker along a track.

    Attributes:
        camera_names: C names, rig order.
        frame: (F,) frame number of each sample.
        uv_px: (F, 2, C, 2) pixel position of wand marker k in camera c.
        mask: (F, 2, C) True where camera c observed marker k (never for gap-filled
            samples: those are not calibration observations).
    """

    camera_names: tuple[str, ...]
    frame: IntArray
    uv_px: Array
    mask: BoolArray

    def __post_init__(self) -> None:
        uv, mask = _check(self.uv_px, self.mask, 'wand samples')
        frame = np.asarray(self.frame, dtype=np.int64).reshape(-1)
        if mask.ndim != 3 or mask.shape[1] != 2 or mask.shape[0] != frame.size:
            raise ObservationError(
                f'wand samples: mask must be (F, 2, C) with F = {frame.size}, got {mask.shape}'
            )
        if mask.shape[2] != len(self.camera_names):
            raise ObservationError(
                f'wand samples: {mask.shape[2]} camera columns for {len(self.camera_names)} names'
            )
        frame.setflags(write=False)
        object.__setattr__(self, 'frame', frame)
        object.__setattr__(self, 'uv_px', uv)
        object.__setattr__(self, 'mask', mask)
        object.__setattr__(self, 'camera_names', tuple(self.camera_names))

    def __len__(self) -> int:
        return int(self.frame.size)

    @property
    def valid(self) -> BoolArray:
        """(F,) frames where both markers are seen by >= 2 cameras (usable for eq. 15)."""
        return np.asarray(np.all(self.mask.sum(axis=2) >= 2, axis=1))

    def take(self, rows: BoolArray | IntArray) -> WandSamples:
        """The selected frames."""
        return WandSamples(self.camera_names, self.frame[rows], self.uv_px[rows], self.mask[rows])
