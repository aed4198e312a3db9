"""What the command groups share: argument types, the pipeline run, summaries."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mocap_calib.core.errors import ConfigError

__all__ = [
    '_image_size',
    '_validation_arg',
    '_load_frame',
    '_print_errors',
    '_report_and_archive',
    'REPORT_MODES',
    '_bag_takes',
    '_run_pipeline',
    '_print_rig',
    '_print_validation',
    'Subparsers',
    'Handler',
    'Verb',
]

Subparsers = argparse._SubParsersAction  # argparse has no public name for it
Handler = Callable[[argparse.Namespace], int]
Verb = tuple[Callable[[Any], None], Handler]
"""(add the subparser and its arguments, run the command)."""


def _image_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected WIDTHxHEIGHT, e.g. 1280x1024, got {text!r}'
        ) from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f'image size must be positive, got {text!r}')
    return w, h


def _validation_arg(text: str) -> tuple[Path, float]:
    path, sep, length = text.rpartition(':')
    try:
        if not sep:
            raise ValueError
        return Path(path), float(length)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected FILE.csv:LENGTH_MM, got {text!r}') from None


def _load_frame(path: Path | None):  # type: ignore[no-untyped-def]
    from mocap_calib.core.static_object import THREE_AXIS_FRAME
    from mocap_calib.io.yamlfiles import load_static_object

    if path is None:
        return THREE_AXIS_FRAME
    return load_static_object(path)


def _print_errors(errors: dict[str, dict[str, object]]) -> None:
    for name, e in errors.items():
        mean, sd, worst = (float(e[k]) for k in ('mean', 'sd', 'max'))  # type: ignore[arg-type]
        print(f'  {name:<24} mean {mean:.3f} {e["unit"]}  sd {sd:.3f}  max {worst:.3f}')


REPORT_MODES: tuple[str, ...] = ('background', 'wait', 'none')


def _report_and_archive(
    out: Path,
    result: Any,
    wand_length_mm: float,
    obj: Any,
    *,
    mode: str = 'wait',
    frame_file: Path | None = None,
) -> None:
    """Write the HTML report beside the result; archive a published one in the history.

    ``mode`` (``--report``): ``wait`` draws the report here, then archives; ``background``
    writes the report's numbers (``report_data.npz``) and leaves the drawing and the
    archiving to a detached ``mocap-calib report`` (:mod:`mocap_calib.cli.report_job`:
    the calibration is written and published before, and never waits for the plots);
    ``none`` draws no report (its numbers are written: ``mocap-calib report DIR`` draws it
    later) and archives at once.
    """
    from mocap_calib.io.export import archive_calibration

    if mode not in REPORT_MODES:
        raise ConfigError(f'--report {mode!r}: choose one of {list(REPORT_MODES)}')
    if mode == 'wait':
        from mocap_calib.io.report import write_report

        report = write_report(out, result, wand_length_mm=wand_length_mm, frame=obj)
        print(f'  report: {report}')
    else:
        from mocap_calib.io.report import report_data_from_result, write_report_data

        target = out if result.published else out / 'candidate'
        data = report_data_from_result(
            result,
            wand_length_mm=wand_length_mm,
            frame=obj,
            source=f'{result.method} calibration in {target}',
        )
        write_report_data(target, data)  # also for none: `mocap-calib report` draws it later
    if mode == 'background':
        from mocap_calib.cli.report_job import REPORT_LOG, start_report_process
        from mocap_calib.io.report import REPORT_HTML

        pid = start_report_process(target, archive=result.published, frame=frame_file)
        print(
            f'  report: {target / REPORT_HTML} (drawn in the background, pid {pid}; '
            f'log {target / REPORT_LOG})'
        )
        return  # the background process archives after the report, with its figures
    if result.published:
        archive_calibration(out)


def _bag_takes(bag: Path, source: str = 'auto') -> tuple[Any, Any, dict[str, Any]]:
    """(static, wand, {validation take: (observations, length mm)}) of a session bag."""
    from mocap_calib.core.detection.config import DetectorConfig
    from mocap_calib.core.detection.detector import detect_markers
    from mocap_calib.io.bags.session import read_session_bag, validation_takes

    detector = DetectorConfig()
    takes = read_session_bag(
        bag, detector=lambda image, _cam: detect_markers(image, detector).uv_px
    )
    for need in ('static', 'wand'):
        if need not in takes:
            raise ConfigError(f'{bag}: no {need!r} take; takes are {list(takes)}')
    validation = {
        v.name: (v.observations, v.wand_length_mm)
        for v in validation_takes(bag, takes)
        if v.wand_length_mm is not None
    }
    return takes['static'], takes['wand'], validation


def _run_pipeline(
    args: argparse.Namespace,
    static_obs: Any,
    wand_obs: Any,
    validation: dict[str, Any],
    sizes: list[tuple[int, int]],
    method: str,
    inputs: dict[str, Any],
    *,
    stages_s: dict[str, float] | None = None,
) -> Any:
    """Run, write (result, report, history) and summarise a calibration.

    ``stages_s``: times of the stages the caller ran first (e.g. ``read``), printed with
    the others under ``-v``.
    """
    from mocap_calib.cli.inputs import rate_hz, relative_gates
    from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline
    from mocap_calib.core.refine.optimize import RefineConfig
    from mocap_calib.core.static.calibrate import StaticConfig
    from mocap_calib.io.results import write_result
    from mocap_calib.io.yamlfiles import load_refine_config

    obj = _load_frame(getattr(args, 'frame', None))
    refine_file = getattr(args, 'refine', None)
    config = PipelineConfig(
        method=method,
        wand_length_mm=getattr(args, 'wand_length', None),
        refine=load_refine_config(refine_file) if refine_file else RefineConfig(),
        static=StaticConfig(refine_min_points=getattr(args, 'static_refine_points', 20)),
        match_gates=relative_gates(args),
        rate_hz=rate_hz(args),
    )
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        if args.verbose or sys.stderr.isatty():
            print(f'[{time.perf_counter() - t0:6.2f} s] {msg}', file=sys.stderr)

    result = calibrate_offline(
        static_obs, wand_obs, obj, sizes, config, validation=validation, progress=progress
    )
    t = time.perf_counter()
    path = write_result(args.out, result, inputs=inputs, frame=obj)
    t_write = time.perf_counter() - t
    t = time.perf_counter()
    mode = getattr(args, 'report', 'wait')
    # a static-only calibration needs no wand length (the report shows none then)
    length = (
        config.resolved_wand_length(obj)
        if result.wand is not None
        else config.wand_length_mm or obj.wand_length_mm
    )
    _report_and_archive(
        args.out, result, length, obj, mode=mode, frame_file=getattr(args, 'frame', None)
    )
    t_report = time.perf_counter() - t
    refined_static = [r for r in result.static.resections if r is not None]
    label = 'static (DLT + nonlinear resection)' if refined_static else result.method
    print(
        f'{label if result.method == "dlt" else result.method} calibration of '
        f'{len(result.rig)} cameras in {result.timings_s["total"]:.2f} s -> {path}'
    )
    if refined_static:
        _print_resections(result, obj, config.static.resection)
    if result.refined is not None:
        _print_errors(result.refined.after.as_dict())
    else:
        _print_errors({k: v.as_dict() for k, v in result.static.errors.items()})
    from mocap_calib.core.geometry.skew import skew_warning

    warning = skew_warning(result.rig, target='OpenCV, anipose or ROS image_geometry')
    if warning:
        print(warning, file=sys.stderr)
    if result.gates is not None:
        print(f'  {result.gates.summary()}')
    if not result.published:
        print(f'not published: kept as a candidate in {args.out / "candidate"}', file=sys.stderr)
    if args.verbose:
        stages = dict(stages_s or {})
        stages.update((k, v) for k, v in result.timings_s.items() if k != 'total')
        stages['write'] = t_write
        stages[f'report ({mode})'] = t_report
        line = ', '.join(f'{k} {v:.3f}' for k, v in stages.items())
        print(f'stages (s): {line}; total {sum(stages.values()):.3f}', file=sys.stderr)
    from mocap_calib.cli.inputs import print_warnings

    print_warnings(args)
    return result


def _print_resections(result: Any, obj: Any, config: Any) -> None:
    """The static target's nonlinear resection per camera, and its cross-validation."""
    from mocap_calib.core.static.resection import cross_validate_cameras

    s = result.static.samples
    cv = {
        c.camera: c
        for c in cross_validate_cameras(
            result.rig.cameras, s.uv_px, s.mask, obj.markers_w_mm, config=config
        )
    }
    print('  static target: nonlinear resection (distortion, zero skew) after the DLT;')
    print('  camera   points  RMS px: DLT -> refined   5-fold cross-validated px: DLT -> refined')
    for name, r in zip(result.rig.names, result.static.resections, strict=True):
        if r is None:
            print(f'  {name:<8} DLT only (fewer points than the refinement needs)')
            continue
        c = cv.get(name)
        cross = f'{c.dlt_px:.4f} -> {c.refined_px:.4f}' if c is not None else 'n/a'
        print(f'  {name:<8} {r.points:6d}  {r.start_rms_px:10.4f} -> {r.rms_px:.4f}   {cross}')


def _print_rig(rig: Any, truth: Any) -> None:
    print(
        '  camera      fx        fy        cx       cy      k1       k2     centre (mm)'
        + ('   centre err' if truth else '')
    )
    for i, cam in enumerate(rig.cameras):
        c = cam.center_w_mm
        line = (
            f'  {cam.name:<6} {cam.K[0, 0]:8.2f}  {cam.K[1, 1]:8.2f}  {cam.K[0, 2]:7.2f}  '
            f'{cam.K[1, 2]:7.2f}  {cam.dist[0]:+.4f}  {cam.dist[1]:+.4f}  '
            f'({c[0]:7.1f}, {c[1]:7.1f}, {c[2]:7.1f})'
        )
        if truth:
            line += f'   {np.linalg.norm(c - truth.cameras[i].center_w_mm):6.3f} mm'
        print(line)


def _print_validation(results: Sequence[Any]) -> None:
    if not results:
        return
    print('  validation (paper Table 3):   mean     SD      min      max    frames')
    for v in results:
        print(
            f'  {v.name:<8} {v.wand_length_mm:6.1f} mm      {v.stats.mean:.3f}  {v.stats.sd:.3f}  '
            f'{v.stats.min:.3f}  {v.stats.max:.3f}  {v.frames - v.rejected_frames}/{v.frames}'
        )
