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
    'REPORT_MODES',
    '_csv_limit_args',
    '_csv_options',
    '_bag_takes',
    '_run_pipeline',
    '_print_rig',
    '_print_validation',
    '_bundled',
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


def _print_errors(errors: dict[str, dict[str, object]], unit: str = 'mm') -> None:
    from mocap_calib.core.error_stats import with_length_unit
    from mocap_calib.core.units import length_decimals

    for name, e in with_length_unit(errors, unit).items():
        mean, sd, worst = (float(e[k]) for k in ('mean', 'sd', 'max'))  # type: ignore[arg-type]
        d = length_decimals(str(e['unit']))
        print(f'  {name:<24} mean {mean:.{d}f} {e["unit"]}  sd {sd:.{d}f}  max {worst:.{d}f}')


REPORT_MODES: tuple[str, ...] = ('background', 'wait', 'none')


def _csv_limit_args(p: argparse.ArgumentParser) -> None:
    """The options that raise the limits of an observations CSV (``CsvLimits``)."""
    from mocap_calib.io.csvfiles import CsvLimits

    d = CsvLimits()
    g = p.add_argument_group('CSV limits (a larger file is refused while it is read)')
    g.add_argument('--max-blobs', type=int, default=d.max_blobs, help='rows per file')
    g.add_argument('--max-frames', type=int, default=d.max_frames, help='frames per file')
    g.add_argument(
        '--max-blobs-per-frame',
        type=int,
        default=d.max_blobs_per_frame,
        help='rows of one camera in one frame',
    )
    g.add_argument('--max-cameras', type=int, default=d.max_cameras, help='cameras per file')


def _csv_options(args: argparse.Namespace) -> dict[str, Any]:
    """``limits`` and ``progress`` for ``read_observations`` from :func:`_csv_limit_args`."""
    from mocap_calib.io.csvfiles import CsvLimits

    limits = CsvLimits(
        max_blobs=args.max_blobs,
        max_frames=args.max_frames,
        max_blobs_per_frame=args.max_blobs_per_frame,
        max_cameras=args.max_cameras,
    )

    return {'limits': limits, 'progress': _read_progress(args)}


def _read_progress(args: argparse.Namespace) -> Any:
    """The ``progress`` of ``read_observations`` for this command: a stage per large file
    (``<command>: reading wand.csv (195 MB) ...``), a bar of the bytes read on a terminal."""
    from mocap_calib.cli.progress import FileProgress, Progress

    return FileProgress(Progress(prefix=f'{getattr(args, "command", None) or "calibrate"}: '))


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


# Long: the calibrate verb: configs from the arguments, the pipeline, the store, the printed
# summary, in order.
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
    from mocap_calib.cli.inputs import gate_config, rate_hz, relative_gates, rematch_config
    from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline
    from mocap_calib.core.refine.optimize import RefineConfig
    from mocap_calib.core.static.calibrate import StaticConfig
    from mocap_calib.io.results import publish_result
    from mocap_calib.io.store import CalibrationStore
    from mocap_calib.io.yamlfiles import load_refine_config

    obj = _load_frame(getattr(args, 'frame', None))
    refine_file = getattr(args, 'refine', None)
    config = PipelineConfig(
        method=method,
        wand_length_mm=getattr(args, 'wand_length', None),
        refine=load_refine_config(refine_file) if refine_file else RefineConfig(),
        static=StaticConfig(refine_min_points=getattr(args, 'static_refine_points', 20)),
        match_gates=relative_gates(args),
        gates=gate_config(args),
        rate_hz=rate_hz(args),
        rematch=rematch_config(args),
    )
    from mocap_calib.cli.progress import Progress, SolverProgress
    from mocap_calib.cli.startup import start_up_done

    progress = Progress(prefix=f'{getattr(args, "command", None) or "calibrate"}: ')
    stages: list[str] = []

    def step(text: str) -> None:
        if stages:  # the static frame's stage is over: its kernels loaded (cli.startup)
            start_up_done()
        stages.append(text)
        progress.step(text)

    try:
        result = calibrate_offline(
            static_obs,
            wand_obs,
            obj,
            sizes,
            config,
            validation=validation,
            progress=step,
            solver_progress=SolverProgress(progress),
        )
    finally:
        start_up_done()
    progress.finish()
    mode = getattr(args, 'report', 'wait')
    # a static-only calibration needs no wand length (the report shows none then)
    length = (
        config.resolved_wand_length(obj)
        if result.wand is not None
        else config.wand_length_mm or obj.wand_length_mm
    )
    if mode not in REPORT_MODES:
        raise ConfigError(f'--report {mode!r}: choose one of {list(REPORT_MODES)}')
    t = time.perf_counter()
    # One generation of the output directory: calibration, camera files, errors.json, the
    # report's numbers (and with --report wait its page) become current together, and are
    # the history entry (io/store.py).
    published = publish_result(
        args.out,
        result,
        inputs=inputs,
        frame=obj,
        wand_length_mm=length,
        report='draw' if mode == 'wait' else 'data',
        store=CalibrationStore(args.out, purpose=f'mocap-calib calibrate --out {args.out}'),
        warn=lambda msg: print(msg, file=sys.stderr),
    )
    path = published.calibration
    t_write = time.perf_counter() - t
    t = time.perf_counter()
    if published.report is not None:
        print(f'  report: {published.report}')
    elif mode == 'background':
        from mocap_calib.cli.report_job import REPORT_LOG, start_report_process
        from mocap_calib.io.report import REPORT_HTML

        # Drawn into this calibration's own folder (its history entry, or the candidate),
        # whatever another writer publishes meanwhile.
        pid = start_report_process(
            published.folder, archive=result.published, frame=getattr(args, 'frame', None)
        )
        where = path.parent
        print(
            f'  report: {where / REPORT_HTML} (drawn in the background, pid {pid}; '
            f'log {where / REPORT_LOG})'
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
    unit = result.length_unit
    if result.refined is not None:
        _print_errors(result.refined.after.as_dict(), unit)
    else:
        _print_errors({k: v.as_dict() for k, v in result.static.errors.items()}, unit)
    from mocap_calib.core.geometry.skew import skew_warning

    warning = skew_warning(result.rig, target='OpenCV, anipose or ROS image_geometry')
    if warning:
        print(warning, file=sys.stderr)
    if result.gates is not None:
        print(f'  {result.gates.summary()}')
    if not result.published:
        print(f'not published: kept as a candidate in {args.out / "candidate"}', file=sys.stderr)
        _print_advice(result)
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


def _print_advice(result: Any) -> None:
    """Why the gates failed and what to do, per camera (as the report shows it first)."""
    from mocap_calib.core.advice import gate_advice

    if result.gates is None:
        return
    advice = gate_advice(
        result.gates.results, rig=result.rig, wand=result.wand, unit=result.gates.unit
    )
    if advice:
        print('what to do:', file=sys.stderr)
    for a in advice:
        print(f'  {a.camera or "rig"}: {a.why}: {a.todo}', file=sys.stderr)


def _bundled(rel: str) -> Path:
    """A file shipped with mocap_calib (``bags/paper4_session``, ``config/paper4.yaml``):
    in the source tree this package runs from (a clone, an editable or symlink install),
    else in the installed ``share/mocap_calib``; never the working directory.

    Raises:
        ConfigError: in neither place (named).
    """
    tree = Path(__file__).resolve().parents[2]
    places = [tree / rel]
    try:
        from ament_index_python.packages import get_package_share_directory

        places.append(Path(get_package_share_directory('mocap_calib')) / rel)
    except Exception:  # no ament index (plain pip) or not installed: the tree only
        pass
    for place in places:
        if place.exists():
            return place
    raise ConfigError(
        f'{rel}: not found with the package ({" or ".join(str(p) for p in places)}); give its path'
    )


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


def _print_validation(results: Sequence[Any], *, unit: str = 'mm') -> None:
    if not results:
        return
    from mocap_calib.core.units import length_decimals

    d = length_decimals(unit)
    print('  validation (paper Table 3):   mean     SD      min      max    frames')
    for v in results:
        s = v.stats
        print(
            f'  {v.name:<8} {v.wand_length_mm:6.{max(1, d - 3)}f} {unit:<2}      {s.mean:.{d}f}  '
            f'{s.sd:.{d}f}  {s.min:.{d}f}  {s.max:.{d}f}  '
            f'{v.frames - v.rejected_frames}/{v.frames}'
        )
