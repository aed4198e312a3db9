"""Matcher configuration (:class:`MatcherConfig`) and the blob-reason codes."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Final, cast, get_args

import numpy as np
import numpy.typing as npt

from mocap_calib.core.checks import ParameterChecks, check_field_types
from mocap_calib.core.checks import is_int as _is_int
from mocap_calib.core.checks import is_real as _is_real
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.epipolar import (
    IMAGE_TERMS,
    ImageTerm,
)

__all__ = [
    'BLOB_USED',
    'BLOB_GHOST',
    'BLOB_MERGED',
    'BLOB_UNMATCHED',
    'BLOB_REASONS',
    'MatcherConfig',
]


_log = logging.getLogger(__name__)

Int8Array = npt.NDArray[np.int8]

BLOB_USED: Final = 0
"""``row_reason`` of a blob used in a matched marker."""
BLOB_GHOST: Final = 1
"""``row_reason`` of a blob inconsistent with every accepted 3D marker."""
BLOB_MERGED: Final = 2
"""``row_reason`` of a blob made of two markers merged in the image."""
BLOB_UNMATCHED: Final = 3
"""``row_reason`` of a blob without any epipolar partner (or unusable)."""
BLOB_REASONS: Final = ('used', 'ghost', 'merged', 'unmatched')
"""Names of the ``row_reason`` codes, by code."""

# Elements of the largest (frames, hypotheses, cameras, blobs) array of one batch.
_BATCH_ELEMENTS: Final = 1_500_000
# Two-view normal equations are regularised by this fraction of their trace.
_RIDGE: Final = 1e-12
_KEY_SCALE: Final = 1e6


_CHECKS = ParameterChecks('matcher parameter')
_check_real = _CHECKS.real
_check_int = _CHECKS.int


@dataclass(frozen=True, slots=True, kw_only=True)
class MatcherConfig:
    """Parameters of cross-camera matching and tracking (validated on construction).

    Pixel gates are in ideal (undistorted) pixels. The defaults suit the initial rig of
    the static DLT stage, whose errors reach 5-25 px across the volume; after the
    optimisation much tighter gates (2-3 px) are appropriate.

    Attributes:
        expected_markers: marker identities (slots) to track; 2 for the wand.
        wand_length_mm: with two markers, the known wand length as a plausibility gate
            (None = unknown, no gate).
        wand_length_tol_mm: accepted deviation of the triangulated length, mm; generous,
            as the initial rig is only the static DLT one.
        epipolar_gate_px: largest symmetric epipolar distance (eq. 8) of a blob pair.
        image_term: form of eq. 9's image-distance term (``'none'``, ``'raw'`` = the
            paper's, ``'centered'``; see
            :func:`~mocap_calib.core.geometry.epipolar.image_distance_px`).
        image_weight: its weight in the ranking of hypotheses and in the two-camera
            Hungarian assignment (0 = off; the paper's eq. 9 is ``'raw'`` with 1).
        reprojection_gate_px: largest reprojection error of a supporting view.
        merge_separation_px: two markers projecting closer than this into a camera that
            shows a single blob near them make it a merged blob.
        duplicate_radius_mm: hypotheses closer than this to a selected candidate are the
            same marker.
        min_depth_mm: smallest depth in front of a camera of a triangulated point.
        max_blobs_per_camera: blobs per camera and frame considered (in ``(u, v)`` order);
            the rest count as unmatched. Bounds the work and memory of a frame, which grow
            as ``C^3 S^3`` with S blobs per camera.
        extra_candidates: candidates per frame beyond ``expected_markers`` (ghost points
            that compete for identities).
        min_views_birth: cameras a candidate needs to start a track (at most the rig's).
        track_gate_mm: 3D gate between a track's prediction and a candidate, one frame
            after the track was triangulated.
        track_gate_growth_mm: gate growth per further frame without triangulation.
        max_gap_frames: consecutive frames a track may be gap-filled; one more frame
            without a triangulation ends it.
        fallback_gate_px: 2D gate of the single-camera fallback (blob to the projected
            prediction).
        track_alpha: position gain of the tracker's alpha-beta filter, in (0, 1].
        track_beta: velocity gain of the tracker's alpha-beta filter, in (0, 1].
    """

    expected_markers: int = 2
    wand_length_mm: float | None = None
    wand_length_tol_mm: float = 80.0
    epipolar_gate_px: float = 20.0
    image_term: ImageTerm = 'none'
    image_weight: float = 0.0
    reprojection_gate_px: float = 20.0
    merge_separation_px: float = 25.0
    duplicate_radius_mm: float = 30.0
    min_depth_mm: float = 100.0
    max_blobs_per_camera: int = 10
    extra_candidates: int = 2
    min_views_birth: int = 3
    track_gate_mm: float = 100.0
    track_gate_growth_mm: float = 10.0
    max_gap_frames: int = 10
    fallback_gate_px: float = 20.0
    track_alpha: float = 0.6
    track_beta: float = 0.2

    def __post_init__(self) -> None:
        check_field_types(self, 'matcher parameter')
        _check_int('expected_markers', self.expected_markers, low=1)
        if self.wand_length_mm is not None:
            _check_real('wand_length_mm', self.wand_length_mm, low=0.0, low_open=True)
            if self.expected_markers != 2:
                raise ConfigError(
                    "matcher parameter 'wand_length_mm': a wand has 2 markers, but "
                    f'expected_markers is {self.expected_markers}'
                )
        _check_real('wand_length_tol_mm', self.wand_length_tol_mm, low=0.0, low_open=True)
        for name in (
            'epipolar_gate_px',
            'reprojection_gate_px',
            'merge_separation_px',
            'duplicate_radius_mm',
            'min_depth_mm',
            'track_gate_mm',
            'fallback_gate_px',
        ):
            _check_real(name, getattr(self, name), low=0.0, low_open=True)
        _check_real('image_weight', self.image_weight, low=0.0, low_open=False)
        _check_real('track_gate_growth_mm', self.track_gate_growth_mm, low=0.0, low_open=False)
        if self.image_term not in get_args(ImageTerm):
            raise ConfigError(
                f"matcher parameter 'image_term': expected one of "
                f'{IMAGE_TERMS}, got {self.image_term!r}'
            )
        _check_int('max_blobs_per_camera', self.max_blobs_per_camera, low=1)
        _check_int('extra_candidates', self.extra_candidates, low=0)
        _check_int('min_views_birth', self.min_views_birth, low=2)
        _check_int('max_gap_frames', self.max_gap_frames, low=0)
        for name in ('track_alpha', 'track_beta'):
            value = getattr(self, name)
            _check_real(name, value, low=0.0, low_open=True)
            if value > 1.0:
                raise ConfigError(f'matcher parameter {name!r}: must be <= 1, got {value!r}')

    @classmethod
    def from_mapping(cls, params: Mapping[str, Any]) -> MatcherConfig:
        """Build a config from a mapping, e.g. a node's ``ros__parameters`` section.

        Args:
            params: parameter names to values; missing names take their defaults. ROS
                parameter files cannot hold ``None``: ``wand_length_mm <= 0`` means
                "unknown" (no length gate).

        Raises:
            ConfigError: a key is not a matcher parameter, or a value is invalid.
        """
        defaults = {f.name: f.default for f in fields(cls)}
        for key in params:
            if key not in defaults:
                raise ConfigError(
                    f'unknown matcher parameter {key!r} (known: {", ".join(sorted(defaults))})'
                )
        values = dict(params)
        length = values.get('wand_length_mm')
        if _is_real(length) and float(cast(float, length)) <= 0:
            values['wand_length_mm'] = None
        for key, value in values.items():
            if _is_int(value) and (isinstance(defaults[key], float) or key == 'wand_length_mm'):
                values[key] = float(value)
        return cls(**values)

    @property
    def max_candidates(self) -> int:
        """Marker candidates kept per frame: ``expected_markers + extra_candidates``."""
        return self.expected_markers + self.extra_candidates
