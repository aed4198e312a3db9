"""Writing a calibration run: ``calibration.yaml``, camera_info files, ``errors.json``.

A run whose quality gates fail is written to ``<out>/candidate/`` instead, so the
published calibration in ``<out>`` stays the previous one (never overwritten by a result
that failed its gates).
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mocap_calib import __version__
from mocap_calib.core.pipeline import PipelineResult
from mocap_calib.core.static_object import StaticObject
from mocap_calib.io.atomic import atomic_write_text
from mocap_calib.io.yamlfiles import write_calibration

__all__ = ['result_summary', 'write_summary', 'write_result']


def result_summary(result: PipelineResult) -> dict[str, Any]:
    """The figures of a run as plain data (errors before/after, gates, validation)."""
    out: dict[str, Any] = {
        'method': result.method,
        'timings_s': {k: round(v, 4) for k, v in result.timings_s.items()},
        'static_stage': {k: v.as_dict() for k, v in result.static.errors.items()},
    }
    if result.refined is not None:
        out['before'] = result.refined.before.as_dict()
        out['after'] = result.refined.after.as_dict()
        out['optimizer'] = {
            'status': result.refined.status,
            'message': result.refined.message,
            'iterations': result.refined.iterations,
            'time_s': round(result.refined.time_s, 4),
        }
    if result.gates is not None:
        out['gates'] = {
            'passed': result.gates.passed,
            'summary': result.gates.summary(),
            'results': [
                {
                    'name': g.name,
                    'camera': g.camera,
                    'value': g.value,
                    'limit': g.limit,
                    'passed': g.passed,
                }
                for g in result.gates.results
            ],
            'coverage': list(result.gates.coverage),
            'samples': list(result.gates.samples),
        }
    if result.validation:
        out['validation'] = [v.as_dict() for v in result.validation]
    return out


def write_summary(target_dir: Path, result: PipelineResult) -> Path:
    """Write :func:`result_summary` as ``target_dir/errors.json`` atomically; returns its path."""
    path = Path(target_dir) / 'errors.json'
    atomic_write_text(path, json.dumps(result_summary(result), indent=2, default=float) + '\n')
    return path


def write_result(
    out_dir: Path,
    result: PipelineResult,
    *,
    inputs: Mapping[str, Any],
    frame: StaticObject,
) -> Path:
    """Write a run atomically; a run that failed its gates goes to ``candidate/``.

    The static samples are stored in ``calibration.yaml`` so that a later ``refine``
    calibration keeps the same world frame without a new static capture.

    Returns:
        The path of the written ``calibration.yaml``.
    """
    out_dir = Path(out_dir)
    target = out_dir if result.published else out_dir / 'candidate'
    summary = result_summary(result)
    samples = result.static.samples
    extra = {
        'method': result.method,
        'created': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        'gates_passed': result.published,
        'provenance': {'version': __version__, 'frame': frame.name, **dict(inputs)},
        'static_samples': {
            'uv_px': np.round(samples.uv_px, 6).tolist(),
            'mask': samples.mask.tolist(),
        },
        'errors': summary.get('after', summary['static_stage']),
        'validation': summary.get('validation', []),
    }
    write_summary(target, result)
    return write_calibration(target, result.rig, extra=extra)
