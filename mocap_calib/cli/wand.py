"""``calibrate`` without a static object, or from a given rig: the wand-only paths.

- ``calibrate --wand W.csv --wand-length L --out DIR``: a rig from the wand alone
  (:func:`mocap_calib.core.wand.calibrate.calibrate_wand_only`), world = the first
  camera's optical frame;
- ``calibrate --initial RIG.yaml --wand W.csv [--fix GROUPS]``: refine a given rig
  (:func:`mocap_calib.core.wand.calibrate.refine_from_rig`), the offline twin of the
  calibrator node's refine mode;
- ``calibrate --initial RIG.yaml --static S.csv [--frame F.yaml]`` (after either, or
  alone): the static object sets the world frame by a similarity
  (:func:`mocap_calib.core.wand.world.align_to_static`); the rig's shape is unchanged.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import typing
from pathlib import Path
from typing import Any

import numpy as np

from mocap_calib.cli.common import _load_frame, _print_errors, _print_validation, _read_progress
from mocap_calib.core.errors import ConfigError

__all__ = ['wants_wand_path', 'run_wand_calibrate']


def wants_wand_path(args: argparse.Namespace) -> bool:
    """True for ``--initial``, or ``--wand`` with neither a bag nor ``--static``."""
    return args.initial is not None or (
        args.bag is None and args.static is None and args.wand is not None
    )


def _summary(refined: Any, gates: Any, validation: Any) -> dict[str, Any]:
    from mocap_calib.core.error_stats import with_length_unit
    from mocap_calib.io.results import gates_summary

    return {
        'unit': gates.unit,
        'before': with_length_unit(refined.before.as_dict(), gates.unit),
        'after': with_length_unit(refined.after.as_dict(), gates.unit),
        'optimizer': {
            'status': refined.status,
            'message': refined.message,
            'iterations': refined.iterations,
            'time_s': round(refined.time_s, 4),
        },
        'gates': gates_summary(gates),
        'validation': [v.as_dict() for v in validation],
    }  # fmt: skip


def _write(
    args: argparse.Namespace,
    rig: Any,
    published: bool,
    extra: dict[str, Any],
    summary: dict[str, Any],
    report: Any,
) -> Path:
    """calibration.yaml, camera files, errors.json and the report's numbers
    (``report_data.npz``; ``report``: a :class:`~mocap_calib.io.report.ReportData`) as one
    generation of ``out``'s store (:class:`mocap_calib.io.store.CalibrationStore`); a failed
    run goes to candidate/. The report page as every ``calibrate`` draws it (``--report``:
    in the background, before returning, or none)."""
    import dataclasses

    from mocap_calib.cli.inputs import unit_of
    from mocap_calib.io.atomic import atomic_write_text
    from mocap_calib.io.report import REPORT_HTML, write_report, write_report_data
    from mocap_calib.io.store import CalibrationStore
    from mocap_calib.io.yamlfiles import write_calibration

    out = args.out
    mode = getattr(args, 'report', 'wait')
    store = CalibrationStore(out, purpose=f'mocap-calib calibrate --out {out}')
    html = None
    with store.stage() if published else store.stage_candidate() as stage:
        atomic_write_text(
            stage.dir / 'errors.json', json.dumps(summary, indent=2, default=float) + '\n'
        )
        write_calibration(stage.dir, rig, extra=extra, unit=unit_of(args))
        if mode != 'none':
            write_report_data(stage.dir, dataclasses.replace(report, summary=summary))
        if mode == 'wait':
            try:
                html = write_report(stage.dir, into=stage.dir, frame=report.frame)
            except Exception as err:  # a report is no reason to lose the calibration
                print(f'calibration report not written: {type(err).__name__}: {err}',
                      file=sys.stderr)  # fmt: skip
    folder = stage.generation.path if stage.generation is not None else stage.dir
    where = out if published else out / 'candidate'
    if html is not None:
        print(f'  report: {where / REPORT_HTML}')
    elif mode == 'background':
        from mocap_calib.cli.report_job import REPORT_LOG, start_report_process

        pid = start_report_process(folder, archive=published, frame=getattr(args, 'frame', None))
        print(
            f'  report: {where / REPORT_HTML} (drawn in the background, pid {pid}; '
            f'log {where / REPORT_LOG})'
        )
    return where / 'calibration.yaml'


# Long: the wand-only and --initial paths share their arguments' checks and the written result; one
# linear story of one verb.
def run_wand_calibrate(args: argparse.Namespace) -> int:
    """The wand-only and ``--initial`` paths of ``mocap-calib calibrate`` (module doc)."""
    from mocap_calib.cli.inputs import (
        csv_layout,
        gate_config,
        print_warnings,
        rate_hz,
        read_csv_takes,
        relative_gates,
        rematch_config,
        unit_of,
    )
    from mocap_calib.core.refine.fixing import parse_fix
    from mocap_calib.core.refine.optimize import RefineConfig
    from mocap_calib.io.csvfiles import read_observations
    from mocap_calib.io.results import provenance
    from mocap_calib.io.yamlfiles import (
        check_calibration_unit,
        load_refine_config,
        read_calibration,
        read_static_samples,
    )

    if args.bag is not None:
        raise ConfigError('--initial works on CSV files (--wand, --static), not a session bag')
    if args.method not in (None, 'airls'):
        raise ConfigError(f'--method {args.method}: a wand-only or --initial run uses airls')
    if args.wand_length is not None and not args.wand_length > 0:
        raise ConfigError(f'--wand-length must be > 0 {unit_of(args)}, got {args.wand_length:g}')
    if args.fix and args.initial is None:
        raise ConfigError('--fix needs --initial RIG.yaml (the rig whose parameters it holds)')
    if args.initial is not None and args.wand is None and args.static is None:
        raise ConfigError('--initial needs --wand (to refine) and/or --static (to set the world)')
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if args.verbose or sys.stderr.isatty():
            print(f'[{time.perf_counter() - t0:6.2f} s] {msg}', file=sys.stderr)

    refine_cfg = load_refine_config(args.refine) if args.refine else RefineConfig()
    # the run's settings (--rematch, --gates, --rate), read before the work: the still-blob
    # rule of the wand-only start and of the validation takes, the takes' matchers
    rematch = rematch_config(args)
    match_gates = relative_gates(args)
    rate = rate_hz(args)
    inputs: dict[str, Any] = {'wand': str(args.wand) if args.wand else None}
    extra: dict[str, Any] = {}
    rig = None
    refined = gates = out_wand = None
    wand_length = args.wand_length
    vals = list(args.validate or [])
    if args.initial is not None:
        check_calibration_unit(args.initial, unit_of(args))
        initial = read_calibration(args.initial)
        inputs['initial'] = str(args.initial)
        names = initial.names
        sizes = [(c.width_px, c.height_px) for c in initial.cameras]
        rig = initial
        layout = csv_layout(args)
        wand_obs = (
            read_observations(
                args.wand,
                camera_names=names,
                image_sizes_px=sizes,
                layout=layout,
                progress=_read_progress(args),
            )
            if args.wand is not None
            else None
        )
        val_obs = [
            read_observations(
                p,
                camera_names=names,
                image_sizes_px=sizes,
                layout=layout,
                progress=_read_progress(args),
            )
            for p, _ in vals
        ]
    else:
        if wand_length is None:
            raise ConfigError(
                'a wand-only calibration needs --wand-length (the centre distance of the '
                "wand's two markers, in --unit): without a static object nothing else sets the "
                'scale'
            )
        takes, sizes = read_csv_takes(args, [args.wand, *(p for p, _ in vals)])
        wand_obs, val_obs = takes[0], takes[1:]
        names = wand_obs.camera_names
    obj = _load_frame(getattr(args, 'frame', None))
    validation = {
        path.stem: (obs, length) for (path, length), obs in zip(vals, val_obs, strict=True)
    }
    if wand_obs is not None:
        if args.initial is None:
            from mocap_calib.core.wand.calibrate import WandOnlyConfig, calibrate_wand_only

            say(f'wand-only calibration of {len(names)} cameras {list(names)}')
            result = calibrate_wand_only(
                wand_obs, sizes, float(wand_length), np.random.default_rng(0),
                config=WandOnlyConfig(
                    refine=refine_cfg, gates=gate_config(args),
                    static_share=rematch.static_share, static_radius_px=rematch.static_radius_px,
                ),
                progress=say,
            )  # fmt: skip
            rig, refined, gates = result.rig, result.refined, result.gates
            out_wand = result.wand
            assert result.init is not None
            extra['world_frame'] = result.world_frame
            extra['wand_start'] = {
                'focal_px': round(result.init.focal_px, 3),
                'reference_pair': list(result.init.reference_pair),
                'labelled_frames': len(result.init.samples),
            }
            method = 'wand-only'
        else:
            from mocap_calib.core.wand.calibrate import refine_from_rig

            if wand_length is None:
                if obj.wand_length_mm is None:
                    raise ConfigError(f'static object {obj.name!r} has no wand length; give '
                                      '--wand-length')  # fmt: skip
                wand_length = obj.wand_length_mm
            stored = read_static_samples(args.initial, names)
            fix = parse_fix(args.fix or '', names)
            out = refine_from_rig(
                initial, wand_obs, float(wand_length), fix=fix,
                static=(stored, obj) if stored is not None else None, config=refine_cfg,
                gates=gate_config(args), progress=say,
            )  # fmt: skip
            rig, refined, gates = out.rig, out.refined, out.gates
            out_wand = out.wand
            extra['fixed'] = fix.describe()
            extra['world_frame'] = _world_of_initial(args.initial, out.world)
            if stored is not None:
                extra['static_samples'] = {
                    'uv_px': np.round(stored.uv_px, 6).tolist(),
                    'mask': stored.mask.tolist(),
                }
            method = 'refine'
    else:
        method = 'align'
    assert rig is not None
    if args.static is not None:
        rig = _align(args, rig, names, sizes, obj, extra, inputs, say)
    scores: list[Any] = []
    if validation:
        from mocap_calib.core.pipeline import PipelineConfig, validation_stage

        # matched and gated as calibrate --static --wand does: the take's matcher in the
        # capture's unit (--gates, --rate), its still blobs left out (--rematch's
        # static_share, static_radius_px), and its error against the wand's
        run = PipelineConfig(
            gates=gate_config(args), rematch=rematch, match_gates=match_gates, rate_hz=rate
        )
        found, gates = validation_stage(
            rig, validation, run, wand=out_wand,
            gates=gates, wand_length_mm=None if wand_length is None else float(wand_length),
            progress=say,
        )  # fmt: skip
        scores = list(found)
    published = gates is None or gates.passed
    extra.update({
        'method': method,
        'created': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        'gates_passed': published,
        'provenance': provenance(obj.name, inputs),
        'validation': [v.as_dict() for v in scores],
    })  # fmt: skip
    summary: dict[str, Any] = {'method': method}
    if refined is not None and gates is not None:
        extra['errors'] = refined.after.as_dict()
        summary.update(_summary(refined, gates, scores))
    from mocap_calib.io.report import ReportData, validation_takes

    world = extra.get('world_frame')
    wand_only = isinstance(world, dict) and world.get('kind') == 'camera'
    report = ReportData(
        rig=rig,
        summary=summary,
        source=f'{method} calibration in {args.out}',
        wand=out_wand,
        wand_length_mm=None if wand_length is None else float(wand_length),
        validation=validation_takes(scores),
        frame=None if wand_only else obj,
        world=str(world.get('description', '')) if isinstance(world, dict) else '',
        static_frame=not wand_only,
    )
    path = _write(args, rig, published, extra, summary, report)
    print(f'{method} calibration of {len(rig)} cameras in {time.perf_counter() - t0:.2f} s '
          f'-> {path}')  # fmt: skip
    world = extra.get('world_frame')
    if isinstance(world, dict):
        print(f'  world frame: {world.get("description", world)}')
    if refined is not None:
        after = refined.after.as_dict()
        _print_errors({k: v for k, v in after.items() if v['count']}, unit_of(args))
        length = after['wand_length_mm']
        if length['count'] and wand_length is not None:
            score = _wand_score(rig, out_wand, wand_length)
            print(f'  wand score (easyWand: 100 SD / mean length) {score:.4f}')
    if gates is not None:
        print(f'  {gates.summary()}')
    if not published:
        print(f'not published: kept as a candidate in {args.out / "candidate"}', file=sys.stderr)
    _print_validation(scores, unit=unit_of(args))
    print_warnings(args)
    return 0 if published else 3


def _wand_score(rig: Any, wand: Any, length_mm: float) -> float:
    from mocap_calib.core.metrics import wand_length_errors

    err, _ = wand_length_errors(rig, wand, length_mm)
    lengths = length_mm + err
    return 100.0 * float(np.std(lengths)) / float(np.mean(lengths))


def _world_of_initial(path: Path, how: str) -> Any:
    """The world_frame entry of a rig refined from ``path`` (``how``: RigRefinement.world)."""
    from mocap_calib.io.yamlfiles import load_yaml

    before = load_yaml(path).get('world_frame')
    if how == 'static' and before is None:
        return {'kind': 'static_object', 'description': 'the static object of the initial rig'}
    note = {
        'static': 'kept by the static samples stored with the initial rig',
        'fixed': 'kept by a fixed camera pose',
        'initial': 'kept: rigid fit of the refined camera poses onto the initial rig',
    }[how]
    if isinstance(before, dict):
        return {**before, 'refined': note}
    return {'kind': 'initial_rig', 'source': str(path), 'description': note}


def _align(
    args: argparse.Namespace,
    rig: Any,
    names: tuple[str, ...],
    sizes: list[tuple[int, int]],
    obj: Any,
    extra: dict[str, Any],
    inputs: dict[str, Any],
    say: typing.Callable[[str], None],
) -> Any:
    """Move ``rig`` into the frame of the static object of ``--static`` (similarity)."""
    from mocap_calib.cli.inputs import csv_layout, unit_of
    from mocap_calib.core.static.calibrate import calibrate_static
    from mocap_calib.core.wand.world import align_to_static
    from mocap_calib.io.csvfiles import read_observations

    static_obs = read_observations(
        args.static,
        camera_names=names,
        image_sizes_px=sizes,
        layout=csv_layout(args),
        progress=_read_progress(args),
    )
    say(f'world frame: labelling {obj.name!r} in {args.static}')
    samples = calibrate_static(static_obs, obj, sizes).samples
    aligned = align_to_static(rig, samples, obj)
    rms = float(np.sqrt(np.nanmean(aligned.residual_mm**2)))
    extra['world_frame'] = {
        'kind': 'static_object',
        'object': obj.name,
        'source': str(args.static),
        'scale': aligned.scale,
        'residual_rms_mm': rms,
        'description': f'the frame of static object {obj.name!r} (similarity from '
        f'{aligned.markers_used} markers, scale {aligned.scale:.6f}, residual RMS {rms:.3f} '
        f'{unit_of(args)})',
    }
    extra['static_samples'] = {
        'uv_px': np.round(samples.uv_px, 6).tolist(),
        'mask': samples.mask.tolist(),
    }
    inputs['static'] = str(args.static)
    return aligned.rig
