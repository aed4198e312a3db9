"""The live session's values: its settings, its status, what a step did.

Apart from the state machine (:mod:`mocap_calib.core.session`) so that the status tools
and the calibrator's parameters name them without the machine's workings.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Literal

from mocap_calib.core.checks import check_field_types
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.pipeline import PipelineConfig, PipelineResult
from mocap_calib.core.states import State

__all__ = [
    'MODES',
    'SessionConfig',
    'StatusSnapshot',
    'StepKind',
    'StepOutcome',
    'MarkersTaken',
]

MODES = ('full', 'refine', 'static-only', 'wand-only')


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionConfig:
    """Live-session settings.

    Attributes:
        static_frames: frames of the still frame to average per camera.
        wand_frames_target: valid wand frames to collect (paper: ~1000).
        wand_frame_stride: keep a valid wand frame only when its ``frame_index`` is at
            least this many frames after the last one kept (1 = every frame). At 120 Hz
            the paper's 1000 consecutive frames are 8.3 s of wanding, which covers only
            part of the volume and of each image; 8 spreads them over ~67 s and brings
            the simulated validation error from 1.05-1.16x to within 1.02x of its floor
            (bench/bench_optimize.py, ``--wand-strides``).
        pipeline: method, wand length and stage settings (shared with offline runs).
    """

    static_frames: int = 30
    wand_frames_target: int = 1000
    wand_frame_stride: int = 1
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)

    def __post_init__(self) -> None:
        check_field_types(self, 'session parameter')
        if not 1 <= self.static_frames <= 100_000:
            raise ConfigError(f'static_frames must be in [1, 100000], got {self.static_frames}')
        if not 20 <= self.wand_frames_target <= 1_000_000:
            raise ConfigError(
                f'wand_frames_target must be in [20, 1000000], got {self.wand_frames_target}'
            )
        if not 1 <= self.wand_frame_stride <= 10_000:
            raise ConfigError(
                f'wand_frame_stride must be in [1, 10000], got {self.wand_frame_stride}'
            )

    @classmethod
    def from_mapping(cls, data: Mapping[str, object]) -> SessionConfig:
        """From parameters (``static_frames``, ``wand_frames_target``, ``wand_frame_stride``,
        ``pipeline``); unknown keys are refused."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'session: unknown keys {unknown}; allowed: {sorted(known)}')
        return cls(**data)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class StatusSnapshot:
    """What the status topic shows (CalibrationStatus fields).

    ``coverage_cells`` holds, per camera in rig order, the ``coverage_rows`` x
    ``coverage_cols`` wand-observation counts of the image cells (row-major, top row
    first) that ``coverage_fraction`` and the ``min_coverage`` gate count.
    """

    state: State
    mode: str
    camera_names: tuple[str, ...]
    static_marker_counts: tuple[int, ...]
    wand_sample_counts: tuple[int, ...]
    coverage_fraction: tuple[float, ...]
    wand_frames: int
    wand_frames_target: int
    progress: float
    live_wand_length_error_mm: float
    message: str
    coverage_cols: int = 0
    coverage_rows: int = 0
    coverage_cells: tuple[int, ...] = ()
    min_samples_per_camera: int = 0
    min_coverage: float = 0.0


StepKind = Literal['none', 'initial', 'done', 'candidate', 'failed']
MarkersTaken = Literal['static', 'wand', 'repeat', '']
"""What :meth:`CalibrationSession.add_markers` did with one camera's blobs: ``static``
(taken into the static capture), ``wand`` (kept for re-matching), ``repeat`` (a frame the
camera delivered already, while it still owes frames), ``''`` (not wanted now)."""


@dataclass(frozen=True, slots=True)
class StepOutcome:
    """What one :meth:`CalibrationSession.step` did.

    Attributes:
        kind: ``none`` (nothing due), ``initial`` (the static frame is calibrated:
            ``rig`` is the initial rig the matcher needs), ``done`` (the gates passed:
            ``result`` is to be written and published), ``candidate`` (the gates failed:
            ``result`` is kept as a candidate; the session failed), ``failed`` (an error;
            the session failed, ``message`` says why).
        message: one line for the log.
        rig: the initial rig (``initial``) or the calibrated one (``done``, ``candidate``).
        result: the finished calibration (``done``, ``candidate``).
        internal: a ``failed`` step was a bug, not bad input.
    """

    kind: StepKind
    message: str = ''
    rig: Rig | None = None
    result: PipelineResult | None = None
    internal: bool = False

    @property
    def failed(self) -> bool:
        """The session failed in this step (``candidate`` or ``failed``)."""
        return self.kind in ('candidate', 'failed')
