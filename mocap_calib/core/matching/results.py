"""Matching results: per-frame statistics, matched markers, a take's :class:`MatchResult`."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.geometry.epipolar import (
    BoolArray,
    IntArray,
)
from mocap_calib.core.matching.config import BLOB_USED, Int8Array
from mocap_calib.core.samples import WandSamples

__all__ = ['FrameStats', 'FrameStatsTable', 'MatchedMarker', 'MatchedFrameResult', 'MatchResult']


# --------------------------------------------------------------------------------------
# Result types


@dataclass(frozen=True, slots=True)
class FrameStats:
    """Blob bookkeeping of one frame (fields as in ``mocap_calib_msgs/MatchedFrame``).

    ``blobs_used + blobs_dropped_ghost + blobs_dropped_merged + blobs_dropped_unmatched
    == blobs_total``. See the module docstring for the reasons.
    """

    frame: int
    blobs_total: int
    blobs_used: int
    blobs_dropped_ghost: int
    blobs_dropped_merged: int
    blobs_dropped_unmatched: int
    wand_valid: bool


@dataclass(frozen=True, slots=True)
class FrameStatsTable:
    """:class:`FrameStats` of F frames as columns, each (F,)."""

    frame: IntArray
    blobs_total: IntArray
    blobs_used: IntArray
    blobs_dropped_ghost: IntArray
    blobs_dropped_merged: IntArray
    blobs_dropped_unmatched: IntArray
    wand_valid: BoolArray

    def __len__(self) -> int:
        return int(self.frame.size)

    def row(self, i: int) -> FrameStats:
        """The stats of the ``i``-th frame."""
        return FrameStats(
            frame=int(self.frame[i]),
            blobs_total=int(self.blobs_total[i]),
            blobs_used=int(self.blobs_used[i]),
            blobs_dropped_ghost=int(self.blobs_dropped_ghost[i]),
            blobs_dropped_merged=int(self.blobs_dropped_merged[i]),
            blobs_dropped_unmatched=int(self.blobs_dropped_unmatched[i]),
            wand_valid=bool(self.wand_valid[i]),
        )

    def totals(self) -> dict[str, int]:
        """Sums over all frames (``wand_valid`` counts valid frames)."""
        return {
            f.name: int(np.sum(getattr(self, f.name))) for f in fields(self) if f.name != 'frame'
        }


@dataclass(frozen=True, slots=True)
class MatchedMarker:
    """One marker identity in one frame (fields as in ``mocap_calib_msgs/MatchedMarker``).

    Attributes:
        track_id: identity kept frame to frame.
        slot: marker index in :class:`WandSamples` (0..M-1).
        camera_indices: (n,) rig indices of the cameras with a sample.
        uv_px: (n, 2) observed centroid, or the projected prediction where ``filled``, px.
        filled: (n,) the sample was gap-filled (never a calibration observation).
        position_w_mm: (3,) triangulated (or, when ``position_filled``, predicted) position.
        position_valid: triangulated from >= 2 measured views this frame.
        position_filled: ``position_w_mm`` is a prediction.
        reprojection_rms_px: RMS reprojection error of a valid position, ideal px (0 else).
        reference_camera: the first rig camera that measured the marker (-1 if none).
    """

    track_id: int
    slot: int
    camera_indices: IntArray
    uv_px: Array
    filled: BoolArray
    position_w_mm: Array
    position_valid: bool
    position_filled: bool
    reprojection_rms_px: float
    reference_camera: int


@dataclass(frozen=True, slots=True)
class MatchedFrameResult:
    """What :meth:`Matcher.push` returns for one frame (M slots, C cameras, n blobs).

    Attributes:
        frame: frame number.
        camera_names: C names, rig order.
        track_id: (M,) track in each slot, -1 = empty.
        uv_px: (M, C, 2) measured centroid where ``measured``, projected prediction where
            ``filled``, 0 elsewhere, px.
        measured: (M, C) camera c observed the slot's marker (a calibration observation).
        filled: (M, C) gap-filled sample (never a calibration observation).
        points_w_mm: (M, 3) position of each slot's marker, mm (0 where neither flag).
        point_measured: (M,) triangulated from >= 2 measured views.
        point_filled: (M,) predicted (gap-filled).
        reprojection_rms_px: (M,) RMS reprojection error of measured points, ideal px.
        wand_length_mm: distance of the two slots' points when both are measured (else 0).
        stats: blob bookkeeping.
        row_track_id: (n,) track id of each pushed blob (input order), -1 = not used.
        row_slot: (n,) slot of each pushed blob, -1 = not used.
        row_reason: (n,) ``BLOB_*`` code of each pushed blob.
    """

    frame: int
    camera_names: tuple[str, ...]
    track_id: IntArray
    uv_px: Array
    measured: BoolArray
    filled: BoolArray
    points_w_mm: Array
    point_measured: BoolArray
    point_filled: BoolArray
    reprojection_rms_px: Array
    wand_length_mm: float
    stats: FrameStats
    row_track_id: IntArray
    row_slot: IntArray
    row_reason: Int8Array

    @property
    def markers(self) -> tuple[MatchedMarker, ...]:
        """The live slots as :class:`MatchedMarker` (message layout), in slot order."""
        out = []
        for s in np.flatnonzero(self.track_id >= 0).tolist():
            cams = np.flatnonzero(self.measured[s] | self.filled[s])
            meas = np.flatnonzero(self.measured[s])
            out.append(
                MatchedMarker(
                    track_id=int(self.track_id[s]),
                    slot=int(s),
                    camera_indices=cams.astype(np.int64),
                    uv_px=self.uv_px[s, cams].copy(),
                    filled=self.filled[s, cams].copy(),
                    position_w_mm=self.points_w_mm[s].copy(),
                    position_valid=bool(self.point_measured[s]),
                    position_filled=bool(self.point_filled[s]),
                    reprojection_rms_px=float(self.reprojection_rms_px[s]),
                    reference_camera=int(meas[0]) if meas.size else -1,
                )
            )
        return tuple(out)


@dataclass(frozen=True, slots=True)
class MatchResult:
    """Matched take (F frames, M slots, C cameras, N input blobs).

    Attributes:
        camera_names: C names, rig order.
        frame: (F,) frame numbers (every frame with at least one blob, increasing).
        track_id: (F, M) track in each slot, -1 = empty.
        uv_px: (F, M, C, 2) measured centroid / projected prediction / 0, px.
        measured: (F, M, C) measured observations.
        filled: (F, M, C) gap-filled samples.
        points_w_mm: (F, M, 3) triangulated or predicted positions, mm (0 where neither).
        point_measured: (F, M) triangulated from >= 2 measured views.
        point_filled: (F, M) predicted.
        reprojection_rms_px: (F, M) RMS reprojection error of measured points, ideal px.
        wand_length_mm: (F,) distance of slots 0 and 1 where both are measured (else 0).
        stats: per-frame blob bookkeeping.
        row_track_id: (N,) track id of every input blob (input row order), -1 = not used.
        row_slot: (N,) slot of every input blob, -1 = not used.
        row_reason: (N,) ``BLOB_*`` code of every input blob.
        wand: with two expected markers, the wand samples (measured observations only;
            frames whose triangulated length fails the gate carry no observations);
            None otherwise.
    """

    camera_names: tuple[str, ...]
    frame: IntArray
    track_id: IntArray
    uv_px: Array
    measured: BoolArray
    filled: BoolArray
    points_w_mm: Array
    point_measured: BoolArray
    point_filled: BoolArray
    reprojection_rms_px: Array
    wand_length_mm: Array
    stats: FrameStatsTable
    row_track_id: IntArray
    row_slot: IntArray
    row_reason: Int8Array
    wand: WandSamples | None

    @property
    def row_used(self) -> BoolArray:
        """(N,) input blobs used in a matched marker."""
        return np.asarray(self.row_reason == BLOB_USED)

    @property
    def reference_camera(self) -> IntArray:
        """(F, M) first rig camera that measured each slot's marker, -1 = none.

        The paper's reference camera: it changes from frame to frame when the first
        camera loses the marker (see the module docstring).
        """
        first = np.argmax(self.measured, axis=2)
        return np.where(self.measured.any(axis=2), first, -1).astype(np.int64)

    def __len__(self) -> int:
        return int(self.frame.size)
