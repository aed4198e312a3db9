"""Result rows of the paper's experiments (Tables 1-3, the sensitivity analysis)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.error_stats import ErrorStats
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Camera
from mocap_calib.lab.experiment_config import ExperimentConfig
from mocap_calib.lab.paper_tables import (
    PAPER_SENSITIVITY,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLE3,
    PAPER_TABLE3_ANOVA,
    PAPER_TABLE3_POSTHOC,
    PAPER_TABLE_S2,
    STATIC_TERMS,
    _Stat4,
)
from mocap_calib.lab.stats import (
    AnovaResult,
    MeanSD,
    TukeyResult,
)
from mocap_calib.lab.truth import CalibrationErrors

__all__ = [
    'Table1Row',
    'CameraParameters',
    'Table3Cell',
    'Table3Row',
    'Table3Wand',
    'SensitivityRow',
    'ExperimentResults',
    'sensitivity_combinations',
]


@dataclass(frozen=True, slots=True)
class Table1Row:
    """One column group of Table 1: a method's static, dynamic and total error.

    Attributes:
        method: ``initial`` or a refine method.
        errors: the rig's errors on the calibration data of the first trial.
        status, iterations, time_s: the optimiser's (``initial``: none).
    """

    method: str
    errors: CalibrationErrors
    status: str
    iterations: int
    time_s: float

    def as_dict(self) -> dict[str, object]:
        """JSON-ready mapping."""
        return {
            'method': self.method,
            'errors': self.errors.as_dict(),
            'status': self.status,
            'iterations': self.iterations,
            'time_s': self.time_s,
            'paper': {k: list(v) for k, v in PAPER_TABLE1.get(self.method, {}).items()},
        }


_PARAMS = (
    'fx',
    'fy',
    's',
    'u0',
    'v0',
    'r11',
    'r12',
    'r13',
    'tx',
    'ty',
    'tz',
    'k1',
    'k2',
    'p1',
    'p2',
    'k3',
)


def _camera_params(cam: Camera) -> dict[str, float]:
    K, R, t, d = cam.K, cam.R_cw, cam.t_cw_mm, cam.dist
    vals = (
        K[0, 0],
        K[1, 1],
        K[0, 1],
        K[0, 2],
        K[1, 2],
        R[0, 0],
        R[0, 1],
        R[0, 2],
        t[0],
        t[1],
        t[2],
        d[0],
        d[1],
        d[2],
        d[3],
        d[4],
    )
    return {k: float(v) for k, v in zip(_PARAMS, vals, strict=True)}


def _rotation_error_deg(a: Camera, b: Camera) -> float:
    dR = a.R_cw @ b.R_cw.T
    c = (float(np.trace(dR)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


@dataclass(frozen=True, slots=True)
class CameraParameters:
    """Table 2 for one camera: parameters before (DLT) and after AIRLS, and the truth.

    Attributes:
        name: camera.
        truth, before, after: ``fx fy s u0 v0 r11 r12 r13 tx ty tz k1 k2 p1 p2 k3``
            (px, the first row of R, mm, OpenCV's normalised distortion).
        center_error_mm: (before, after) distance of the camera centre from the truth.
        rotation_error_deg: (before, after) angle of the rotation from the truth.
    """

    name: str
    truth: Mapping[str, float]
    before: Mapping[str, float]
    after: Mapping[str, float]
    center_error_mm: tuple[float, float]
    rotation_error_deg: tuple[float, float]

    def as_dict(self) -> dict[str, object]:
        """JSON-ready mapping."""
        return {
            'name': self.name,
            'truth': dict(self.truth),
            'before': dict(self.before),
            'after': dict(self.after),
            'center_error_mm': list(self.center_error_mm),
            'rotation_error_deg': list(self.rotation_error_deg),
        }


@dataclass(frozen=True, slots=True)
class Table3Cell:
    """One method's statistic over the trials.

    Attributes:
        method: refine method.
        values: (trials,) the statistic of each trial, mm.
        summary: mean +- sample SD over the trials.
    """

    method: str
    values: tuple[float, ...]
    summary: MeanSD


@dataclass(frozen=True, slots=True)
class Table3Row:
    """One row of Table 3 (a statistic of one wand): every method, ANOVA and post-hoc.

    Attributes:
        stat: ``mean``, ``sd``, ``min`` or ``max`` of the |wand length error|.
        cells: one per method, :data:`TABLE3_METHODS` order.
        anova: one-way ANOVA over the methods (trials as replicates).
        tukey: Tukey's HSD.
        order: the post-hoc notation, e.g. ``'(1) > (2) > (3) > (4)'``.
        floor: the statistic with the simulator's true rig over the trials (the noise
            floor of the validation data; not part of the tests).
    """

    stat: str
    cells: tuple[Table3Cell, ...]
    anova: AnovaResult
    tukey: TukeyResult
    order: str
    floor: MeanSD

    def as_dict(self) -> dict[str, object]:
        """JSON-ready mapping."""
        return {
            'stat': self.stat,
            'cells': {
                c.method: {'values': list(c.values), **c.summary.as_dict()} for c in self.cells
            },
            'anova': self.anova.as_dict(),
            'tukey': self.tukey.as_dict(),
            'order': self.order,
            'truth_rig': self.floor.as_dict(),
        }


@dataclass(frozen=True, slots=True)
class Table3Wand:
    """Table 3 for one validation wand.

    Attributes:
        wand_length_mm: the wand.
        rows: the ``mean``, ``sd``, ``min`` and ``max`` rows.
        frames: (method, trial) -> (frames, rejected frames) of the validation take.
    """

    wand_length_mm: float
    rows: tuple[Table3Row, ...]
    frames: Mapping[tuple[str, int], tuple[int, int]]

    def as_dict(self) -> dict[str, object]:
        """JSON-ready mapping (with the paper's figures where it has this wand)."""
        L = self.wand_length_mm
        paper = None
        if L in PAPER_TABLE3:
            paper = {
                'cells': {
                    m: {k: list(v) for k, v in c.items()} for m, c in PAPER_TABLE3[L].items()
                },
                'anova': {k: list(v) for k, v in PAPER_TABLE3_ANOVA[L].items()},
                'posthoc': dict(PAPER_TABLE3_POSTHOC[L]),
            }
        return {
            'wand_length_mm': self.wand_length_mm,
            'rows': [r.as_dict() for r in self.rows],
            'frames': [
                {'method': m, 'seed': s, 'frames': f, 'rejected_frames': r}
                for (m, s), (f, r) in self.frames.items()
            ],
            'paper': paper,
        }


@dataclass(frozen=True, slots=True)
class SensitivityRow:
    """One cost of the sensitivity analysis (Figure 4 with, Figure S1 without dynamic).

    Attributes:
        static_terms: names from :data:`STATIC_TERMS`.
        dynamic: the dynamic term is in the cost.
        errors: the rig's errors as the cost leaves it.
        static_aligned: static error after aligning the gauge the cost leaves free
            (:func:`align_rig_to_frame`: rigid without the 3D term, with scale when no
            term fixes it); equal to ``errors.static`` with the 3D term.
        status, iterations, time_s: the optimiser's.
    """

    static_terms: tuple[str, ...]
    dynamic: bool
    errors: CalibrationErrors
    static_aligned: ErrorStats
    status: str
    iterations: int
    time_s: float

    @property
    def label(self) -> str:
        """E.g. ``'3d+reprojection+dynamic'``."""
        return '+'.join(self.static_terms) + ('+dynamic' if self.dynamic else '')

    def paper(self) -> dict[str, _Stat4] | None:
        """The paper's figures for this cost, when section 3.1 quotes any."""
        return PAPER_SENSITIVITY.get((frozenset(self.static_terms), self.dynamic))

    def as_dict(self) -> dict[str, object]:
        """JSON-ready mapping."""
        paper = self.paper()
        return {
            'label': self.label,
            'static_terms': list(self.static_terms),
            'dynamic': self.dynamic,
            'errors': self.errors.as_dict(),
            'static_aligned': self.static_aligned.as_dict(),
            'status': self.status,
            'iterations': self.iterations,
            'time_s': self.time_s,
            'paper': None if paper is None else {k: list(v) for k, v in paper.items()},
        }


def sensitivity_combinations(kind: str) -> tuple[tuple[tuple[str, ...], bool], ...]:
    """The costs of the sensitivity analysis: (static term names, with dynamic).

    Args:
        kind: ``all``: every non-empty subset of the four static terms, without (Figure
            S1) and with (Figure 4) the dynamic term, 30 costs; ``reduced``: each single
            term and all four, 10 costs; ``none``.

    Raises:
        ConfigError: another kind.
    """
    names = tuple(n for n, _ in STATIC_TERMS)
    if kind == 'none':
        return ()
    if kind == 'all':
        subsets = [c for r in range(1, 5) for c in itertools.combinations(names, r)]
    elif kind == 'reduced':
        subsets = [(n,) for n in names] + [names]
    else:
        raise ConfigError(f"sensitivity: kind must be 'all', 'reduced' or 'none', got {kind!r}")
    return tuple((s, dyn) for dyn in (False, True) for s in subsets)


@dataclass(frozen=True, slots=True)
class ExperimentResults:
    """Everything :func:`run_experiments` measured.

    Attributes:
        config: what was run.
        table1: initial and one row per :data:`TABLE1_METHODS` (first trial).
        table_s2: (before, after) :class:`CalibrationErrors` of AIRLS (first trial).
        table2: one entry per camera (first trial).
        table3: one entry per validation wand.
        sensitivity: one row per cost.
        time_s: wall time.
    """

    config: ExperimentConfig
    table1: tuple[Table1Row, ...]
    table_s2: tuple[CalibrationErrors, CalibrationErrors]
    table2: tuple[CameraParameters, ...]
    table3: tuple[Table3Wand, ...]
    sensitivity: tuple[SensitivityRow, ...]
    time_s: float

    def as_dict(self) -> dict[str, object]:
        """The ``experiments.json`` document."""
        return {
            'config': self.config.as_dict(),
            'table1': [r.as_dict() for r in self.table1],
            'table_s2': {
                'before': self.table_s2[0].as_dict(),
                'after': self.table_s2[1].as_dict(),
                'paper': {k: list(v) for k, v in PAPER_TABLE_S2.items()},
            },
            'table2': {
                'cameras': [c.as_dict() for c in self.table2],
                'paper': {k: list(v) for k, v in PAPER_TABLE2.items()},
            },
            'table3': [w.as_dict() for w in self.table3],
            'sensitivity': [r.as_dict() for r in self.sensitivity],
            'time_s': self.time_s,
        }
