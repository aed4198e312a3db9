"""Calibration commands: calibrate, match, detect and the bundled demo."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from mocap_calib.cli.common import (
    REPORT_MODES,
    Subparsers,
    Verb,
    _bag_takes,
    _bundled,
    _csv_options,
    _print_rig,
    _print_validation,
    _run_pipeline,
    _validation_arg,
)
from mocap_calib.cli.inputs import (
    add_csv_options,
    add_gate_options,
    add_rematch_option,
    add_size_options,
    add_unit_option,
)
from mocap_calib.core.errors import ConfigError

__all__ = ['VERBS']


def add_calibrate(sub: Subparsers) -> None:
    p = sub.add_parser('calibrate', help='calibrate from a session bag or CSV observations')
    p.add_argument(
        'bag',
        type=Path,
        nargs='?',
        help='session bag (markers, or images: detected first); or give --static/--wand CSVs',
    )
    p.add_argument(
        '--source',
        default='auto',
        choices=('auto', 'markers', 'images'),
        help='with a BAG: marker topics, image topics (run the detector), or auto',
    )
    p.add_argument('--static', type=Path, help='static-frame observations CSV')
    p.add_argument(
        '--wand',
        type=Path,
        help='wand observations CSV (omit for static-only; alone, with --wand-length: '
        'wand-only calibration, no static object)',
    )
    p.add_argument(
        '--initial',
        type=Path,
        metavar='RIG.yaml',
        help='start from this calibration: refine it on --wand, and/or set its world frame '
        'from --static (a similarity; the rig keeps its shape)',
    )
    p.add_argument(
        '--fix',
        metavar='GROUPS',
        help='with --initial: parameters held, comma-separated: intrinsics, distortion, pose '
        'or a parameter (fx, k1, ...), for every camera or as CAMERA:GROUP (cam0:pose)',
    )
    p.add_argument('--out', type=Path, required=True, help='output directory')
    p.add_argument('--frame', type=Path, help='static object YAML (default: the paper frame)')
    p.add_argument(
        '--method',
        help='dlt (static frame only) | airls | lm | sba | airls-projection | reproj-wand'
        ' | 3d-wand (default: airls with --wand, dlt without)',
    )
    p.add_argument(
        '--validate',
        type=_validation_arg,
        action='append',
        metavar='CSV:LENGTH_MM',
        help='a validation take and its wand length, e.g. val390.csv:390 (repeatable)',
    )
    p.add_argument(
        '--wand-length', type=float, help="wand length, in --unit (default: the frame's)"
    )
    p.add_argument(
        '--refine',
        type=Path,
        metavar='YAML',
        help='refinement settings, e.g. "polish: false" for the paper\'s AIRLS as it converged'
        ' (keys of RefineConfig: terms, camera_model, ridge, airls, lm, polish, ...)',
    )
    p.add_argument(
        '--static-refine-points',
        type=int,
        default=20,
        metavar='N',
        help='refine a camera on the static object alone (nonlinear resection with distortion, '
        'zero skew) when it sees >= N points (default 20; 0 = the DLT only)',
    )
    p.add_argument(
        '--report',
        choices=REPORT_MODES,
        default='background',
        help='report.html: drawn by a background process after the calibration is written '
        '(default; it then archives the calibration in OUT/history, log in report.log), '
        'wait (drawn before the command returns), none',
    )
    add_size_options(p)
    add_csv_options(p)
    add_gate_options(p)
    add_rematch_option(p)
    add_unit_option(p)


def add_match(sub: Subparsers) -> None:
    p = sub.add_parser('match', help='match and track blobs across cameras (epipolar + Hungarian)')
    p.add_argument('--rig', type=Path, required=True, help='calibration.yaml of the rig')
    p.add_argument('--observations', type=Path, required=True, help='unlabelled blobs CSV')
    p.add_argument('--out', type=Path, required=True, help='matched CSV (frame,camera,u,v,marker)')
    p.add_argument('--markers', type=int, default=2, help='markers per frame (2 = a wand)')
    p.add_argument(
        '--wand-length',
        type=float,
        help="wand length, the rig's unit: a length gate, and the scale of the 3D gates "
        "(default: no length gate, the rig's scale)",
    )
    add_csv_options(p)
    add_gate_options(p)


def add_detect(sub: Subparsers) -> None:
    p = sub.add_parser('detect', help='detect marker centroids in the image topics of a bag')
    p.add_argument('bag', type=Path, help='bag directory or .mcap file')
    p.add_argument('--out', type=Path, required=True, help='observations CSV (frame,camera,u,v)')
    p.add_argument('--topics', nargs='+', help='image topics (default: every sensor_msgs/Image)')
    p.add_argument(
        '--mode',
        default='fast',
        choices=('fast', 'tracked', 'paper'),
        help="detector mode: fast (default), tracked (each topic's blobs followed from frame "
        'to frame, a full scan when one is lost or appears) or paper (the paper pipeline)',
    )


def add_demo(sub: Subparsers) -> None:
    p = sub.add_parser('demo', help='the main job: calibrate the bundled sample recording')
    p.add_argument(
        '--bag',
        type=Path,
        help='session bag (default: the bundled bags/paper4_session, found with the package)',
    )
    p.add_argument(
        '--out',
        type=Path,
        default=Path('out/demo'),
        help='output directory (default out/demo, in the working directory)',
    )
    p.add_argument('--method', default='airls', help='refinement method (default airls)')
    p.add_argument(
        '--offline',
        action='store_true',
        help='run the pipeline in this process instead of the nodes over DDS',
    )
    p.add_argument(
        '--params',
        type=Path,
        action='append',
        help='ros__parameters file(s) of the live nodes, later ones override '
        "(default: the package's config/paper4.yaml)",
    )
    p.add_argument(
        '--replay-rate',
        type=float,
        help='replay speed (default 1; 0 = as fast as the nodes acknowledge, the default for '
        'a bag of images, which one detector process cannot take at 120 Hz x 4 cameras)',
    )
    p.add_argument(
        '--target',
        type=int,
        default=0,
        help='good wand frames to collect live (default: 90 %% of the wand take)',
    )
    p.add_argument(
        '--timeout',
        type=float,
        default=600.0,
        metavar='S',
        help='live: give up when no calibration is published within S s (600)',
    )


def _check_method(method: str, *, have_wand: bool) -> None:
    """An unknown method is named as such, before what it would need."""
    from mocap_calib.core.pipeline import ALL_METHODS

    if method not in ALL_METHODS:
        only = '' if have_wand else ' (without --wand observations: dlt only)'
        raise ConfigError(f'--method: unknown {method!r}; choose one of {list(ALL_METHODS)}{only}')


def run_calibrate(args: argparse.Namespace) -> int:
    from mocap_calib.cli import IMPORT_START_S
    from mocap_calib.cli.inputs import read_csv_takes, resolve_sizes
    from mocap_calib.cli.startup import start_up_done
    from mocap_calib.cli.wand import run_wand_calibrate, wants_wand_path

    if wants_wand_path(args) or args.bag is not None:
        start_up_done()  # the CSV path's pipeline ends the start-up (cli.startup)
    if wants_wand_path(args):
        return run_wand_calibrate(args)
    if args.fix:
        raise ConfigError('--fix needs --initial RIG.yaml (the rig whose parameters it holds)')
    t_start = time.perf_counter()

    if (args.bag is None) == (args.static is None):
        raise ConfigError(
            'give either a session BAG or --static (and --wand) CSV files; or --wand alone '
            'with --wand-length (wand-only), or --initial RIG.yaml'
        )
    if args.bag is not None:
        from mocap_calib.core.image_size import check_inside
        from mocap_calib.io.bags.sizes import recording_image_sizes

        static_obs, wand_obs, validation = _bag_takes(args.bag, args.source)
        inputs: dict[str, Any] = {'bag': str(args.bag), 'source': args.source}
        method = args.method or 'airls'
        takes = {
            'static': static_obs,
            'wand': wand_obs,
            **{k: v[0] for k, v in validation.items()},
        }
        sizes = list(
            resolve_sizes(
                args,
                static_obs.camera_names,
                list(takes.values()),
                recording_image_sizes(args.bag),
            ).sizes_px
        )
        for name, obs in takes.items():
            check_inside(obs, sizes, source=f'{args.bag}: take {name!r}')
    else:
        method = args.method or ('airls' if args.wand else 'dlt')
        _check_method(method, have_wand=args.wand is not None)
        if args.wand is None and method != 'dlt':
            raise ConfigError(f'--method {method} needs --wand observations; use --method dlt')
        vals = list(args.validate or [])
        paths = [args.static, *([args.wand] if args.wand else []), *(p for p, _ in vals)]
        takes_read, sizes = read_csv_takes(args, paths)
        static_obs = takes_read[0]
        wand_obs = takes_read[1] if args.wand else None
        first_val = 2 if args.wand else 1
        validation = {
            path.stem: (takes_read[first_val + i], length) for i, (path, length) in enumerate(vals)
        }
        inputs = {'static': str(args.static), 'wand': str(args.wand) if args.wand else None}
    stages = {'imports': t_start - IMPORT_START_S, 'read': time.perf_counter() - t_start}
    result = _run_pipeline(
        args, static_obs, wand_obs, validation, sizes, method, inputs, stages_s=stages
    )
    _print_validation(result.validation, unit=getattr(args, 'unit', 'mm'))
    return 0 if result.published else 3


def run_match(args: argparse.Namespace) -> int:
    from mocap_calib.cli.inputs import csv_layout, rate_hz, relative_gates
    from mocap_calib.core.matching.config import MatcherConfig
    from mocap_calib.core.matching.labelled import (
        has_wand_end_labels,
        label_ends_by_size,
        match_wand_take,
    )
    from mocap_calib.core.matching.relative import matcher_for_wand, rig_reference_length
    from mocap_calib.core.observations import UNLABELLED, Observations
    from mocap_calib.io.csvfiles import read_observations, write_observations
    from mocap_calib.io.yamlfiles import read_calibration

    if args.wand_length is not None and not args.wand_length > 0:
        raise ConfigError(f'--wand-length must be > 0, got {args.wand_length}')
    rig = read_calibration(args.rig)
    sizes = [(c.width_px, c.height_px) for c in rig.cameras]
    obs = read_observations(
        args.observations,
        camera_names=rig.names,
        image_sizes_px=sizes,
        layout=csv_layout(args),
        **_csv_options(args),
    )
    length = args.wand_length if args.wand_length is not None else rig_reference_length(rig)
    config = matcher_for_wand(
        length,
        base=MatcherConfig(expected_markers=args.markers),
        gates=relative_gates(args),
        rate_hz=rate_hz(args),
        length_gate=args.wand_length is not None,
    )
    by_size = (
        args.markers == 2
        and not np.any(obs.label != UNLABELLED)
        and label_ends_by_size(obs) is not None
    )
    labelled = args.markers == 2 and (has_wand_end_labels(obs) or by_size)
    result = match_wand_take(rig, obs, config)
    f_idx, slot, cam = np.nonzero(result.measured | result.filled)
    rows = Observations(
        rig.names,
        result.frame[f_idx],
        cam,
        result.uv_px[f_idx, slot, cam],
        result.track_id[f_idx, slot],
    )
    filled = result.filled[f_idx, slot, cam].astype(int).tolist()
    write_observations(args.out, rows, extra={'filled': filled}, label_name='marker')
    used = int(result.row_used.sum())
    print(
        f'{args.observations}: {len(obs)} blobs in {len(result)} frames; {used} matched into '
        f'{int(np.unique(result.track_id[result.track_id >= 0]).size)} tracks, '
        f'{int(result.filled.sum())} gap-filled samples'
        + (
            f' (wand ends matched by their {"blob sizes" if by_size else "labels"})'
            if labelled
            else ''
        )
        + f' -> {args.out}'
    )
    return 0


def run_detect(args: argparse.Namespace) -> int:
    from mocap_calib.core.detection.config import DetectorConfig
    from mocap_calib.io.bag_detect import detect_bag
    from mocap_calib.io.csvfiles import write_observations

    t0 = time.perf_counter()
    obs = detect_bag(args.bag, DetectorConfig(mode=args.mode), topics=args.topics)
    write_observations(args.out, obs)
    frames = int(np.unique(obs.frame).size)
    print(
        f'{args.bag}: {len(obs)} blobs in {frames} frames of {len(obs.camera_names)} cameras '
        f'{list(obs.camera_names)} in {time.perf_counter() - t0:.2f} s -> {args.out}'
    )
    return 0


def run_demo(args: argparse.Namespace) -> int:
    from mocap_calib.core.pipeline import PipelineConfig
    from mocap_calib.core.validation import validate_take
    from mocap_calib.io.yamlfiles import read_calibration

    t0 = time.perf_counter()
    if args.bag is None:
        args.bag = _bundled('bags/paper4_session')
    static_obs, wand_obs, validation = _bag_takes(args.bag)
    truth_path = args.bag / 'truth' / 'calibration.yaml'
    truth = read_calibration(truth_path) if truth_path.exists() else None
    n_wand = int(np.unique(wand_obs.frame).size)
    print(
        f'{args.bag}: {len(static_obs.camera_names)} cameras; static '
        f'{int(np.unique(static_obs.frame).size)} frames, wand {n_wand} frames, '
        + (
            'validation '
            + ', '.join(
                f'{k} ({int(np.unique(v[0].frame).size)} frames)' for k, v in validation.items()
            )
            if validation
            else 'no validation take'
        )
    )
    if args.offline:
        sizes = (
            [(c.width_px, c.height_px) for c in truth.cameras]
            if truth
            else [(1280, 1024)] * len(static_obs.camera_names)
        )
        result = _run_pipeline(
            args, static_obs, wand_obs, validation, sizes, args.method, {'bag': str(args.bag)}
        )
        rig, vals, published = result.rig, result.validation, result.published
    else:
        from mocap_calib.ros.demo import run_live_demo

        # The replay holds the wand take until the calibrator asks for the wand, but some
        # frames have a marker in fewer than two cameras: collect 90 % of the wand take
        # (950 of the bundled bag's 1000 passed in a test run). The matcher's wand-length
        # gate keeps the validation takes' longer wands, replayed next, out of it.
        progress = _LiveProgress()
        try:
            path = run_live_demo(
                args.bag.resolve(),
                args.out,
                params=[p.resolve() for p in args.params or [_bundled('config/paper4.yaml')]],
                replay_rate=args.replay_rate,
                wand_frames_target=args.target or int(0.9 * n_wand),
                method=args.method,
                timeout_s=args.timeout,
                say=progress.message,
                on_status=progress.status,
            )
        finally:
            progress.done()
        rig = read_calibration(path)
        print(f'live calibration in {time.perf_counter() - t0:.2f} s -> {path}')
        matcher = PipelineConfig().matcher
        vals = tuple(
            validate_take(rig, obs, length, name=name, matcher=matcher).result
            for name, (obs, length) in validation.items()
        )
        published = True
    _print_rig(rig, truth)
    _print_validation(vals)
    return 0 if published else 3


class _LiveProgress:
    """The live demo's state and wand frames as they come (a stage per state)."""

    def __init__(self) -> None:
        from mocap_calib.cli.progress import Progress

        self.progress = Progress(prefix='live: ')
        self.state = ''

    def message(self, text: str) -> None:
        self.progress.message(text.removeprefix('live: '))

    def status(self, msg: Any) -> None:
        state = str(msg.state_name)
        if state != self.state:
            self.state = state
            # 'published: published: all 27 ...': the session's message may begin with it
            self.progress.stage(state, str(msg.message).removeprefix(f'{state}: '))
        if state == 'collecting_wand' and msg.wand_frames_target:
            err = float(msg.live_wand_length_error_mm)
            detail = f'wand length error {err:.2f} mm' if np.isfinite(err) else ''
            self.progress.update(int(msg.wand_frames), int(msg.wand_frames_target), detail)

    def done(self) -> None:
        self.progress.end()


VERBS: dict[str, Verb] = {
    'calibrate': (add_calibrate, run_calibrate),
    'match': (add_match, run_match),
    'detect': (add_detect, run_detect),
    'demo': (add_demo, run_demo),
}
