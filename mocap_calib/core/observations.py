"""2D observations as a long, columnar table: one row per blob (ARCHITECTURE.md file contracts)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mocap_calib.core.errors import ObservationError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.order_stats import unique

__all__ = ['Observations', 'IntArray', 'UNLABELLED']

IntArray = npt.NDArray[np.int64]

UNLABELLED = -1


def _readonly(arr: npt.NDArray[np.generic]) -> None:
    arr.setflags(write=False)


@dataclass(frozen=True, slots=True)
class Observations:
    """Unmatched (or labelled) blob centroids of several cameras over several frames.

    Attributes:
        camera_names: camera names; ``cam_idx`` indexes into them (rig order).
        frame: (N,) int64 frame number of each blob (same number = same exposure).
        cam_idx: (N,) int64 camera index of each blob.
        uv_px: (N, 2) float64 centroid, px, origin at the centre of the top-left pixel.
        label: (N,) int64 marker label (static-object marker index or track id), or
            ``UNLABELLED`` (-1).
        size_px: (N,) float64 blob diameter (the disc of the blob's area), px, NaN where
            unknown; None when no blob has one (a detector or file without sizes). A wand
            whose two balls differ in size is labelled by it
            (:func:`~mocap_calib.core.matching.labelled.label_ends_by_size`).
    """

    camera_names: tuple[str, ...]
    frame: IntArray
    cam_idx: IntArray
    uv_px: Array
    label: IntArray
    size_px: Array | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, 'camera_names', tuple(self.camera_names))
        frame = np.asarray(self.frame, dtype=np.int64).reshape(-1)
        cam = np.asarray(self.cam_idx, dtype=np.int64).reshape(-1)
        uv = np.asarray(self.uv_px, dtype=np.float64).reshape(-1, 2)
        label = np.asarray(self.label, dtype=np.int64).reshape(-1)
        size = None if self.size_px is None else np.asarray(self.size_px, np.float64).reshape(-1)
        n = frame.size
        if cam.size != n or uv.shape[0] != n or label.size != n:
            raise ObservationError(
                f'observation columns differ in length: frame {n}, camera {cam.size}, '
                f'uv {uv.shape[0]}, label {label.size}'
            )
        if n and (cam.min() < 0 or cam.max() >= len(self.camera_names)):
            bad = int(cam[(cam < 0) | (cam >= len(self.camera_names))][0])
            raise ObservationError(
                f'camera index {bad} outside the {len(self.camera_names)} cameras '
                f'{list(self.camera_names)}'
            )
        finite = np.all(np.isfinite(uv), axis=1)
        if not np.all(finite):
            i = int(np.flatnonzero(~finite)[0])
            raise ObservationError(
                f'frame {int(frame[i])}, camera {self.camera_names[int(cam[i])]!r}: '
                f'non-finite centroid {uv[i].tolist()}'
            )
        if size is not None:
            if size.size != n:
                raise ObservationError(f'observation sizes: {size.size} for {n} blobs')
            wrong = ~(np.isnan(size) | (np.isfinite(size) & (size >= 0)))
            if np.any(wrong):
                i = int(np.flatnonzero(wrong)[0])
                raise ObservationError(
                    f'frame {int(frame[i])}, camera {self.camera_names[int(cam[i])]!r}: '
                    f'blob size {size[i]!r} px (a diameter >= 0, or NaN when unknown)'
                )
            _readonly(size)
            object.__setattr__(self, 'size_px', size)
        for arr in (frame, cam, uv, label):
            _readonly(arr)
        object.__setattr__(self, 'frame', frame)
        object.__setattr__(self, 'cam_idx', cam)
        object.__setattr__(self, 'uv_px', uv)
        object.__setattr__(self, 'label', label)

    @classmethod
    def empty(cls, camera_names: Sequence[str]) -> Observations:
        """No blobs, for the given cameras."""
        z = np.zeros(0, dtype=np.int64)
        return cls(tuple(camera_names), z, z, np.zeros((0, 2)), z)

    @classmethod
    def concatenate(cls, parts: Sequence[Observations]) -> Observations:
        """Rows of several tables with the same cameras, in the given order."""
        if not parts:
            raise ObservationError('nothing to concatenate')
        names = parts[0].camera_names
        for p in parts[1:]:
            if p.camera_names != names:
                raise ObservationError(
                    f'camera lists differ: {list(names)} vs {list(p.camera_names)}'
                )
        sizes = None
        if any(p.size_px is not None for p in parts):  # NaN for the parts without
            sizes = np.concatenate(
                [p.size_px if p.size_px is not None else np.full(len(p), np.nan) for p in parts]
            )
        return cls(
            names,
            np.concatenate([p.frame for p in parts]),
            np.concatenate([p.cam_idx for p in parts]),
            np.concatenate([p.uv_px for p in parts]),
            np.concatenate([p.label for p in parts]),
            sizes,
        )

    def __len__(self) -> int:
        return int(self.frame.size)

    @property
    def frames(self) -> IntArray:
        """Sorted unique frame numbers."""
        return unique(self.frame)

    @property
    def has_labels(self) -> bool:
        """True when every row carries a label."""
        return bool(self.label.size) and bool(np.all(self.label != UNLABELLED))

    def take(self, rows: npt.NDArray[np.bool_] | IntArray) -> Observations:
        """The sub-table of the selected rows (boolean mask or indices)."""
        return Observations(
            self.camera_names,
            self.frame[rows],
            self.cam_idx[rows],
            self.uv_px[rows],
            self.label[rows],
            None if self.size_px is None else self.size_px[rows],
        )

    def for_camera(self, c: int) -> Observations:
        """Rows of camera index ``c``."""
        return self.take(self.cam_idx == c)

    def with_labels(self, label: IntArray) -> Observations:
        """The same rows with new labels."""
        return Observations(
            self.camera_names, self.frame, self.cam_idx, self.uv_px, label, self.size_px
        )

    def sorted(self) -> Observations:
        """Rows ordered by (frame, camera, u, v): a canonical order for determinism."""
        order = np.lexsort((self.uv_px[:, 1], self.uv_px[:, 0], self.cam_idx, self.frame))
        return self.take(order)
