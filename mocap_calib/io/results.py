"""Writing a calibration run: ``calibration.yaml``, camera_info files, ``errors.json``,
the report, as one generation of the output directory's store
(:mod:`mocap_calib.io.store`).

A run whose quality gates fail is written to ``<out>/candidate/`` instead, so the
published calibration in ``<out>`` stays the previous one (never overwritten by a result
that failed its gates).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mocap_calib import __version__
from mocap_calib.core import compiled
from mocap_calib.core.error_stats import with_length_unit
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.gates import GateReport
from mocap_calib.core.pipeline import PipelineResult
from mocap_calib.core.static_object import StaticObject
from mocap_calib.io.atomic import atomic_write_text
from mocap_calib.io.store import CalibrationStore
from mocap_calib.io.yamlfiles import write_calibration

__all__ = [
    'gates_summary',
    'result_summary',
    'write_summary',
    'write_result',
    'Published',
    'publish_result',
]


def gates_summary(gates: GateReport) -> dict[str, Any]:
    """errors.json's ``gates``: every gate's value and limit (with the validation take or
    the note it has), coverage, warnings and the worst outlier frames; the same for
    every kind of calibration (static frame and wand, wand-only, refined from a rig)."""
    out: dict[str, Any] = {
        'passed': gates.passed,
        'summary': gates.summary(),
        # the unit of the *_mm gates' value and limit (the capture's: GateConfig.unit)
        'unit': gates.unit,
        'results': [
            {
                'name': g.name,
                'camera': g.camera,
                'value': g.value,
                'limit': g.limit,
                'passed': g.passed,
            }
            for g in gates.results
        ],
        'coverage': list(gates.coverage),
        'image_coverage': list(gates.image_coverage),
        'samples': list(gates.samples),
        'warnings': [w.describe() for w in gates.warnings],
        # the outlier frames the wand gates left out, worst first (at most 50)
        'outlier_frames': [o.as_dict() for o in gates.outliers[:50]],
        'outlier_count': len(gates.outliers),
    }
    for item, g in zip(out['results'], gates.results, strict=True):
        if g.take:
            item['take'] = g.take
        if g.note:
            item['note'] = g.note
    return out


def result_summary(result: PipelineResult) -> dict[str, Any]:
    """The figures of a run as plain data (errors before/after, gates, validation)."""
    unit = result.length_unit
    out: dict[str, Any] = {
        'method': result.method,
        # the capture's length unit: that of every length below (the names end in _mm)
        'unit': unit,
        'timings_s': {k: round(v, 4) for k, v in result.timings_s.items()},
        'static_stage': with_length_unit(
            {k: v.as_dict() for k, v in result.static.errors.items()}, unit
        ),
    }
    if result.refined is not None:
        out['before'] = with_length_unit(result.refined.before.as_dict(), unit)
        out['after'] = with_length_unit(result.refined.after.as_dict(), unit)
        out['optimizer'] = {
            'status': result.refined.status,
            'message': result.refined.message,
            'iterations': result.refined.iterations,
            'time_s': round(result.refined.time_s, 4),
        }
    if result.gates is not None:
        out['gates'] = gates_summary(result.gates)
    if result.matching:
        out['matching'] = list(result.matching)
    if result.validation:
        out['validation'] = [v.as_dict() for v in result.validation]
    return out


def write_summary(target_dir: Path, result: PipelineResult) -> Path:
    """Write :func:`result_summary` as ``target_dir/errors.json`` atomically; returns its path."""
    path = Path(target_dir) / 'errors.json'
    atomic_write_text(path, json.dumps(result_summary(result), indent=2, default=float) + '\n')
    return path


@dataclass(frozen=True, slots=True)
class Published:
    """Where :func:`publish_result` put a run.

    Attributes:
        calibration: ``<out>/calibration.yaml``, or ``<out>/candidate/calibration.yaml``
            for a run that failed its gates.
        generation: the history entry id of a published run ('' for a candidate).
        folder: the folder it was written to (its history entry, or the candidate's).
        report: ``report.html`` beside it, or None when not drawn.
        report_error: why the report is missing ('' when drawn or not asked for).
    """

    calibration: Path
    generation: str
    folder: Path
    report: Path | None
    report_error: str = ''


def provenance(frame_name: str, inputs: Mapping[str, Any]) -> dict[str, Any]:
    """``calibration.yaml``'s ``provenance``: the version, the static frame's name, the
    compiled kernels' path in this process (:func:`~mocap_calib.core.compiled.status`:
    ahead of time, the JIT with the reason, or ``numpy``) and ``inputs``."""
    return {
        'version': __version__,
        'frame': frame_name,
        'kernels': compiled.status().as_dict(),
        **dict(inputs),
    }


def result_extra(
    result: PipelineResult, *, inputs: Mapping[str, Any], frame: StaticObject
) -> dict[str, Any]:
    """The keys ``calibration.yaml`` gets beside the rig: method, creation time, gates,
    provenance, the static samples (so a later ``refine`` keeps the world frame) and the
    errors."""
    summary = result_summary(result)
    samples = result.static.samples
    return {
        'method': result.method,
        'created': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        'gates_passed': result.published,
        'provenance': provenance(frame.name, inputs),
        'static_samples': {
            'uv_px': np.round(samples.uv_px, 6).tolist(),
            'mask': samples.mask.tolist(),
        },
        'errors': summary.get('after', summary['static_stage']),
        'validation': summary.get('validation', []),
    }


def publish_result(
    out_dir: Path,
    result: PipelineResult,
    *,
    inputs: Mapping[str, Any],
    frame: StaticObject,
    wand_length_mm: float | None = None,
    report: str = 'draw',
    input_files: Sequence[Path] = (),
    store: CalibrationStore | None = None,
    warn: Callable[[str], None] | None = None,
    extra: Mapping[str, Any] | None = None,
    world_frame: Mapping[str, Any] | None = None,
) -> Published:
    """Write a run as one generation of ``out_dir``'s store (or as its candidate).

    ``calibration.yaml``, the camera_info files, ``errors.json``, the report (``report``:
    ``draw`` the page, ``data`` only its numbers, ``report_data.npz``, for a report drawn
    later into the same folder, ``none``) and ``input_files`` are written into a new
    generation which then becomes
    current in one rename (:meth:`CalibrationStore.stage`); a run that failed its gates
    goes to ``candidate/`` the same way. A report that cannot be drawn is no reason to
    lose the calibration: ``warn`` is told and :attr:`Published.report_error` says why.
    ``extra`` adds keys to ``calibration.yaml`` (e.g. the calibrator's ``calibration_id``;
    a None value leaves the key out); ``world_frame`` is the calibration's ``world_frame``
    entry (None: the static object's), in the report too.

    Raises:
        StoreBusyError: another writer kept the store's lock.
        ConfigError, InputError: a camera name the store refuses, an unwritable directory.
    """
    from mocap_calib.io.report import report_data_from_result, write_report, write_report_data

    if report not in ('draw', 'data', 'none'):
        raise ConfigError(f"report must be 'draw', 'data' or 'none', got {report!r}")
    store = store or CalibrationStore(out_dir)
    extra = {**result_extra(result, inputs=inputs, frame=frame), **dict(extra or {})}
    if world_frame is not None:
        extra['world_frame'] = dict(world_frame)
    extra = {k: v for k, v in extra.items() if v is not None}
    drawn = frame if world_frame is None or world_frame.get('kind') != 'camera' else None
    stage_cm = store.stage() if result.published else store.stage_candidate()
    error = ''
    html: Path | None = None
    with stage_cm as stage:
        write_summary(stage.dir, result)
        write_calibration(stage.dir, result.rig, extra=extra, unit=result.length_unit)
        for path in input_files:
            stage.add_file(Path(path))
        if report == 'data':
            write_report_data(
                stage.dir,
                report_data_from_result(
                    result,
                    wand_length_mm=wand_length_mm,
                    frame=drawn,
                    source=f'{result.method} calibration in {out_dir}',
                    world_frame=world_frame,
                ),
            )
        if report == 'draw':
            try:
                html = write_report(
                    stage.dir, result, wand_length_mm=wand_length_mm, frame=drawn,
                    into=stage.dir, world_frame=world_frame,
                )  # fmt: skip
            except Exception as err:  # a report is no reason to lose the calibration
                error = f'{type(err).__name__}: {err}'
                if warn is not None:
                    warn(f'calibration report not written: {error}')
    where = store.root if result.published else store.root / 'candidate'
    return Published(
        calibration=where / 'calibration.yaml',
        generation=stage.generation.id if stage.generation is not None else '',
        folder=stage.generation.path if stage.generation is not None else stage.dir,
        report=where / html.name if html is not None else None,
        report_error=error,
    )


def write_result(
    out_dir: Path,
    result: PipelineResult,
    *,
    inputs: Mapping[str, Any],
    frame: StaticObject,
) -> Path:
    """:func:`publish_result` without the report; returns the ``calibration.yaml`` path."""
    return publish_result(out_dir, result, inputs=inputs, frame=frame, report='none').calibration
