"""What the detector returns: :class:`Detections` and the per-image :class:`RejectCounts`."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from mocap_calib.core.detection.config import BoolArray, FloatArray
from mocap_calib.core.errors import InputError

__all__ = ['Detections', 'RejectCounts']


@dataclass(frozen=True, slots=True)
class RejectCounts:
    """Candidates rejected in one frame (or summed over frames with ``+``), by reason.

    Attributes:
        too_small: Area at half maximum below ``min_area_px``.
        too_large: Area above ``max_area_px`` or blob larger than the ROI.
        faint: Peak contrast above the local background below ``min_contrast_dn``.
        not_circular: Circularity below ``min_circularity``.
        merged: Aspect above ``max_aspect`` with ``merged='reject'``.
        saturated: Saturated blob with ``saturation='reject'``.
        border: Blob touching the image border margin.
        masked: Candidate centre inside the reflection mask.
        refine_failed: The refiner gave no finite centre inside the blob.
        too_many: Candidates beyond ``max_candidates``.
        overexposed: Frames refused whole (foreground fraction above
            ``max_foreground_fraction``, or threshold above the saturation level).
    """

    too_small: int = 0
    too_large: int = 0
    faint: int = 0
    not_circular: int = 0
    merged: int = 0
    saturated: int = 0
    border: int = 0
    masked: int = 0
    refine_failed: int = 0
    too_many: int = 0
    overexposed: int = 0

    @property
    def total(self) -> int:
        """Number of rejected blobs (an over-exposed frame counts once)."""
        return sum(self.as_dict().values())

    def as_dict(self) -> dict[str, int]:
        """Counts by reason, in field order."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}

    def __add__(self, other: RejectCounts) -> RejectCounts:
        if not isinstance(other, RejectCounts):
            return NotImplemented
        return RejectCounts(**{k: v + getattr(other, k) for k, v in self.as_dict().items()})


_NO_REJECTS: Final = RejectCounts()


def _frozen(array: npt.NDArray[Any]) -> npt.NDArray[Any]:
    array.setflags(write=False)
    return array


@dataclass(frozen=True, slots=True, eq=False)
class Detections:
    """Markers found in one image (arrays read-only, sorted by ``v`` then ``u``).

    Attributes:
        uv_px: ``(N, 2)`` float64 centres ``(u, v)``, OpenCV pixel convention (centre of
            the top-left pixel at ``(0, 0)``).
        size_px: ``(N,)`` float64 equivalent diameter ``2 sqrt(area / pi)`` of the pixels
            above half the blob's peak contrast.
        intensity: ``(N,)`` float64 peak grey level of the blob (DN, background included).
        saturated: ``(N,)`` bool, the blob reaches the saturation level.
        merged: ``(N,)`` bool, the blob looks like touching markers (only with
            ``merged='flag'``; rejected otherwise).
        rejected: Rejected candidates by reason.
        threshold_dn: Binarisation threshold used for the candidates (DN; ``nan`` when
            no threshold was computed).
    """

    uv_px: FloatArray
    size_px: FloatArray
    intensity: FloatArray
    saturated: BoolArray
    merged: BoolArray
    rejected: RejectCounts = field(default_factory=RejectCounts)
    threshold_dn: float = float('nan')

    def __post_init__(self) -> None:
        n = self.uv_px.shape[0]
        one = (n,)
        if (
            self.uv_px.shape == (n, 2)
            and self.size_px.shape == one
            and self.intensity.shape == one
            and self.saturated.shape == one
            and self.merged.shape == one
        ):
            return  # (the usual case, checked once: a tracked frame costs microseconds)
        if self.uv_px.shape != (n, 2):
            raise InputError(f'Detections: uv_px must have shape (N, 2), got {self.uv_px.shape}')
        for name in ('size_px', 'intensity', 'saturated', 'merged'):
            shape = getattr(self, name).shape
            if shape != (n,):
                raise InputError(f'Detections: {name} must have shape ({n},), got {shape}')

    def __len__(self) -> int:
        return int(self.uv_px.shape[0])

    @classmethod
    def empty(
        cls, rejected: RejectCounts | None = None, threshold_dn: float = float('nan')
    ) -> Detections:
        """No markers (an empty or refused frame)."""
        return cls(
            uv_px=_frozen(np.zeros((0, 2))),
            size_px=_frozen(np.zeros(0)),
            intensity=_frozen(np.zeros(0)),
            saturated=_frozen(np.zeros(0, dtype=bool)),
            merged=_frozen(np.zeros(0, dtype=bool)),
            rejected=RejectCounts() if rejected is None else rejected,
            threshold_dn=threshold_dn,
        )
