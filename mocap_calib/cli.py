"""The ``mocap-calib`` command: thin verbs over ``mocap_calib.core`` and ``mocap_calib.io``.

Every verb parses its options, reads files through ``io``, calls the core, writes
results through ``io`` and prints a short summary. A :class:`MocapCalibError` ends the
command with one line on stderr and exit status 1; no traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mocap_calib import __version__
from mocap_calib.core.errors import ConfigError, MocapCalibError

__all__ = ['main']

_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {}


def _command(
    name: str,
) -> Callable[[Callable[[argparse.Namespace], int]], Callable[[argparse.Namespace], int]]:
    def register(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
        _COMMANDS[name] = fn
        return fn

    return register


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


def _load_frame(path: Path | None):  # type: ignore[no-untyped-def]
    from mocap_calib.core.static_object import THREE_AXIS_FRAME
    from mocap_calib.io.yamlfiles import load_static_object

    if path is None:
        return THREE_AXIS_FRAME
    return load_static_object(path)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='mocap-calib',
        description='Calibrate a multi-camera motion-capture rig (3-axis frame + wand, AIRLS).',
    )
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    parser.add_argument('-v', '--verbose', action='store_true', help='log progress details')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')

    p = sub.add_parser('simulate', help='simulate a rig and a capture session with known truth')
    p.add_argument('--preset', default='paper4', help='paper4 | ring8 | room16 (default paper4)')
    p.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    p.add_argument('--out', type=Path, required=True, help='output directory')
    p.add_argument('--noise-px', type=float, default=0.15, help='centroid noise, px (0.15)')
    p.add_argument('--dropout', type=float, default=0.03, help='marker dropout rate (0.03)')
    p.add_argument('--ghost-rate', type=float, default=0.01, help='ghosts per camera-frame (0.01)')
    p.add_argument('--reflections', type=int, default=0, help='static reflections per camera')
    p.add_argument('--static-frames', type=int, default=30)
    p.add_argument('--wand-frames', type=int, default=1000)
    p.add_argument('--validation-frames', type=int, default=1000)
    p.add_argument('--no-distortion', action='store_true', help='ideal lenses')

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
    p.add_argument('--wand', type=Path, help='wand observations CSV (omit for static-only)')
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
    p.add_argument('--wand-length', type=float, help="wand length, mm (default: the frame's)")
    p.add_argument(
        '--refine',
        type=Path,
        metavar='YAML',
        help='refinement settings, e.g. "polish: false" for the paper\'s AIRLS as it converged'
        ' (keys of RefineConfig: terms, camera_model, ridge, airls, lm, polish, ...)',
    )
    p.add_argument(
        '--image-size',
        type=_image_size,
        default=(1280, 1024),
        help="WIDTHxHEIGHT of every camera, px (default 1280x1024, the paper's cameras)",
    )
    p = sub.add_parser('match', help='match and track blobs across cameras (epipolar + Hungarian)')
    p.add_argument('--rig', type=Path, required=True, help='calibration.yaml of the rig')
    p.add_argument('--observations', type=Path, required=True, help='unlabelled blobs CSV')
    p.add_argument('--out', type=Path, required=True, help='matched CSV (frame,camera,u,v,marker)')
    p.add_argument('--markers', type=int, default=2, help='markers per frame (2 = a wand)')
    p.add_argument('--wand-length', type=float, help='wand length gate, mm (default: none)')

    p = sub.add_parser('detect', help='detect marker centroids in the image topics of a bag')
    p.add_argument('bag', type=Path, help='bag directory or .mcap file')
    p.add_argument('--out', type=Path, required=True, help='observations CSV (frame,camera,u,v)')
    p.add_argument('--topics', nargs='+', help='image topics (default: every sensor_msgs/Image)')
    p.add_argument('--mode', default='fast', help='detector mode: fast | paper (default fast)')

    p = sub.add_parser('demo', help='the main job: calibrate the bundled sample recording')
    p.add_argument('--bag', type=Path, default=Path('bags/paper4_session'), help='session bag')
    p.add_argument('--out', type=Path, default=Path('out/demo'), help='output directory')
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
        '(default config/paper4.yaml)',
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

    p = sub.add_parser('replay', help='publish a recorded bag into the live ROS graph')
    p.add_argument('bag', type=Path, help='bag directory or .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='time scale (1; 0: flat out)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='topics or patterns (default all)')
    p.add_argument('--loop', action='store_true', help='start again at the end, until stopped')
    p.add_argument(
        '--wait-for-subscribers',
        type=int,
        default=0,
        metavar='N',
        help='wait until every replayed topic has N matched subscribers (default 0: start)',
    )
    p.add_argument('--wait-timeout', type=float, default=10.0, help='give up waiting after S s')

    p = sub.add_parser('record', help='record live topics into an MCAP bag (rosbag2 layout)')
    p.add_argument('out', type=Path, help='bag directory to create')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='topics or patterns (default all)')
    p.add_argument('--duration', type=float, help='stop after S seconds (default: Ctrl-C)')
    p.add_argument('--flush-interval', type=float, default=1.0, help='flush to disk every S s')
    p.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd')

    p = sub.add_parser('make-bag', help='simulate a session and write it as a bag (+ truth/)')
    p.add_argument('out', type=Path, help='bag directory to create')
    p.add_argument('--preset', default='paper4', help='paper4 | ring8 | room16 (default paper4)')
    p.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    p.add_argument('--images', action='store_true', help='also write mono8 image topics')
    p.add_argument('--image-noise', type=float, default=0.0, help='image sensor noise, DN (0)')
    p.add_argument(
        '--saturated',
        type=float,
        default=0.0,
        help='share of the imaged blobs rendered over-exposed, 0-1 (0)',
    )
    p.add_argument('--reflections', type=int, default=0, help='static reflections per camera')
    p.add_argument('--static-frames', type=int, default=30)
    p.add_argument('--wand-frames', type=int, default=1000)
    p.add_argument('--validation-frames', type=int, default=1000)
    p.add_argument('--rate', type=float, default=120.0, help='frame rate, Hz (120)')
    _live_parsers(sub)
    _validation_parsers(sub)
    return parser


@_command('simulate')
def _simulate(args: argparse.Namespace) -> int:
    from mocap_calib.core.simulate import SimConfig, simulate_session
    from mocap_calib.io.csvfiles import write_observations
    from mocap_calib.io.yamlfiles import write_calibration

    cfg = SimConfig(
        preset=args.preset,
        noise_px=args.noise_px,
        dropout=args.dropout,
        ghost_rate=args.ghost_rate,
        reflections=args.reflections,
        static_frames=args.static_frames,
        wand_frames=args.wand_frames,
        validation_frames=args.validation_frames,
        distortion=not args.no_distortion,
    )
    session = simulate_session(cfg, np.random.default_rng(args.seed))
    out: Path = args.out
    takes = [session.static, session.wand, *session.validation]
    for take in takes:
        write_observations(out / f'{take.name}.csv', take.observations)
    write_calibration(
        out / 'truth',
        session.rig,
        extra={'provenance': {'simulated': True, 'preset': args.preset, 'seed': args.seed}},
    )
    print(
        f'simulated {args.preset} (seed {args.seed}): '
        + ', '.join(f'{t.name}.csv ({len(t.observations)} blobs)' for t in takes)
        + f'; truth in {out / "truth"}'
    )
    return 0


def _validation_arg(text: str) -> tuple[Path, float]:
    path, sep, length = text.rpartition(':')
    try:
        if not sep:
            raise ValueError
        return Path(path), float(length)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected FILE.csv:LENGTH_MM, got {text!r}') from None


def _print_errors(errors: dict[str, dict[str, object]]) -> None:
    for name, e in errors.items():
        mean, sd, worst = (float(e[k]) for k in ('mean', 'sd', 'max'))  # type: ignore[arg-type]
        print(f'  {name:<24} mean {mean:.3f} {e["unit"]}  sd {sd:.3f}  max {worst:.3f}')


def _report_and_archive(out: Path, result: Any, wand_length_mm: float, obj: Any) -> None:
    """Write the HTML report beside the result; archive a published one in the history."""
    from mocap_calib.io.export import archive_calibration
    from mocap_calib.io.report import write_report

    report = write_report(out, result, wand_length_mm=wand_length_mm, frame=obj)
    print(f'  report: {report}')
    if result.published:
        archive_calibration(out)


def _bag_takes(bag: Path, source: str = 'auto') -> tuple[Any, Any, dict[str, Any]]:
    """(static, wand, {validation take: (observations, length mm)}) of a session bag."""
    from mocap_calib.core.detect import DetectorConfig, detect_markers
    from mocap_calib.io.bags import read_session_bag

    detector = DetectorConfig()
    takes = read_session_bag(
        bag, detector=lambda image, _cam: detect_markers(image, detector).uv_px
    )
    for need in ('static', 'wand'):
        if need not in takes:
            raise ConfigError(f'{bag}: no {need!r} take; takes are {list(takes)}')
    validation = {
        name: (obs, float(name[3:]))
        for name, obs in takes.items()
        if name.startswith('val') and name[3:].replace('.', '', 1).isdigit()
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
) -> Any:
    """Run, write (result, report, history) and summarise a calibration."""
    from mocap_calib.core.optimize import RefineConfig
    from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline
    from mocap_calib.io.results import write_result
    from mocap_calib.io.yamlfiles import load_refine_config

    obj = _load_frame(getattr(args, 'frame', None))
    refine_file = getattr(args, 'refine', None)
    config = PipelineConfig(
        method=method,
        wand_length_mm=getattr(args, 'wand_length', None),
        refine=load_refine_config(refine_file) if refine_file else RefineConfig(),
    )
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        if args.verbose or sys.stderr.isatty():
            print(f'[{time.perf_counter() - t0:6.2f} s] {msg}', file=sys.stderr)

    result = calibrate_offline(
        static_obs, wand_obs, obj, sizes, config, validation=validation, progress=progress
    )
    path = write_result(args.out, result, inputs=inputs, frame=obj)
    _report_and_archive(args.out, result, config.resolved_wand_length(obj), obj)
    print(
        f'{result.method} calibration of {len(result.rig)} cameras in '
        f'{result.timings_s["total"]:.2f} s -> {path}'
    )
    if result.refined is not None:
        _print_errors(result.refined.after.as_dict())
    else:
        _print_errors({k: v.as_dict() for k, v in result.static.errors.items()})
    if result.gates is not None:
        print(f'  {result.gates.summary()}')
    if not result.published:
        print(f'not published: kept as a candidate in {args.out / "candidate"}', file=sys.stderr)
    return result


@_command('calibrate')
def _calibrate(args: argparse.Namespace) -> int:
    from mocap_calib.io.csvfiles import read_observations

    if (args.bag is None) == (args.static is None):
        raise ConfigError('give either a session BAG or --static (and --wand) CSV files')
    if args.bag is not None:
        static_obs, wand_obs, validation = _bag_takes(args.bag, args.source)
        inputs: dict[str, Any] = {'bag': str(args.bag), 'source': args.source}
        method = args.method or 'airls'
    else:
        method = args.method or ('airls' if args.wand else 'dlt')
        if args.wand is None and method != 'dlt':
            raise ConfigError(f'--method {method} needs --wand observations; use --method dlt')
        names = read_observations(args.static).camera_names
        sizes = [args.image_size] * len(names)
        static_obs = read_observations(args.static, camera_names=names, image_sizes_px=sizes)
        wand_obs = (
            read_observations(args.wand, camera_names=names, image_sizes_px=sizes)
            if args.wand
            else None
        )
        validation = {
            path.stem: (read_observations(path, camera_names=names, image_sizes_px=sizes), length)
            for path, length in (args.validate or [])
        }
        inputs = {'static': str(args.static), 'wand': str(args.wand) if args.wand else None}
    sizes = [args.image_size] * len(static_obs.camera_names)
    result = _run_pipeline(args, static_obs, wand_obs, validation, sizes, method, inputs)
    _print_validation(result.validation)
    return 0 if result.published else 3


@_command('match')
def _match(args: argparse.Namespace) -> int:
    from mocap_calib.core.matching import MatcherConfig, match_take
    from mocap_calib.core.observations import Observations
    from mocap_calib.io.csvfiles import read_observations, write_observations
    from mocap_calib.io.yamlfiles import read_calibration

    rig = read_calibration(args.rig)
    sizes = [(c.width_px, c.height_px) for c in rig.cameras]
    obs = read_observations(args.observations, camera_names=rig.names, image_sizes_px=sizes)
    config = MatcherConfig(expected_markers=args.markers, wand_length_mm=args.wand_length)
    result = match_take(rig, obs, config)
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
        f'{int(result.filled.sum())} gap-filled samples -> {args.out}'
    )
    return 0


@_command('detect')
def _detect(args: argparse.Namespace) -> int:
    from mocap_calib.core.detect import DetectorConfig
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


@_command('demo')
def _demo(args: argparse.Namespace) -> int:
    from mocap_calib.core.pipeline import PipelineConfig, validate_take
    from mocap_calib.io.yamlfiles import read_calibration

    t0 = time.perf_counter()
    static_obs, wand_obs, validation = _bag_takes(args.bag)
    truth_path = args.bag / 'truth' / 'calibration.yaml'
    truth = read_calibration(truth_path) if truth_path.exists() else None
    n_wand = int(np.unique(wand_obs.frame).size)
    print(
        f'{args.bag}: {len(static_obs.camera_names)} cameras; static '
        f'{int(np.unique(static_obs.frame).size)} frames, wand {n_wand} frames, validation '
        + ', '.join(
            f'{k} ({int(np.unique(v[0].frame).size)} frames)' for k, v in validation.items()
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
        path = run_live_demo(
            args.bag.resolve(),
            args.out,
            params=[p.resolve() for p in args.params or [Path('config/paper4.yaml')]],
            replay_rate=args.replay_rate,
            wand_frames_target=args.target or int(0.9 * n_wand),
            method=args.method,
        )
        rig = read_calibration(path)
        print(f'live calibration in {time.perf_counter() - t0:.2f} s -> {path}')
        matcher = PipelineConfig().matcher
        vals = tuple(
            validate_take(rig, obs, length, name=name, matcher=matcher)
            for name, (obs, length) in validation.items()
        )
        published = True
    _print_rig(rig, truth)
    _print_validation(vals)
    return 0 if published else 3


@_command('replay')
def _replay(args: argparse.Namespace) -> int:
    from mocap_calib.ros.replay import ReplayConfig, run_replay

    cfg = ReplayConfig(
        rate=args.rate,
        topics=tuple(args.topics) if args.topics else None,
        loop=args.loop,
        wait_for_subscribers=args.wait_for_subscribers,
        wait_timeout_s=args.wait_timeout,
    )
    stats = run_replay(args.bag, cfg)
    state = 'stopped' if stats.stopped else 'done'
    print(
        f'replayed {stats.messages} messages on {len(stats.per_topic)} topics in '
        f'{stats.wall_s:.2f} s ({stats.loops} loop(s), {state})'
    )
    return 0


@_command('record')
def _record(args: argparse.Namespace) -> int:
    from mocap_calib.ros.record import RecordConfig, run_record

    cfg = RecordConfig(
        topics=tuple(args.topics) if args.topics else None,
        duration_s=args.duration,
        flush_interval_s=args.flush_interval,
        compression=args.compression,
    )
    info = run_record(args.out, cfg)
    print(
        f'recorded {info.message_count} messages on {len(info.topics)} topics '
        f'({info.duration_ns * 1e-9:.2f} s) -> {info.path}'
    )
    return 0


@_command('make-bag')
def _make_bag(args: argparse.Namespace) -> int:
    from mocap_calib.core.simulate import SimConfig, simulate_session
    from mocap_calib.io.bags import write_session_bag
    from mocap_calib.io.yamlfiles import write_calibration

    image_only = [f'--{n}' for n, v in (('image-noise', args.image_noise),
                                        ('saturated', args.saturated)) if v]
    if image_only and not args.images:
        raise ConfigError(f'{" and ".join(image_only)} shape the rendered images: add --images')
    cfg = SimConfig(
        preset=args.preset,
        static_frames=args.static_frames,
        wand_frames=args.wand_frames,
        validation_frames=args.validation_frames,
        reflections=args.reflections,
    )
    session = simulate_session(cfg, np.random.default_rng(args.seed))
    provenance = f'mocap-calib make-bag --preset {args.preset} --seed {args.seed}'
    info = write_session_bag(
        args.out,
        session,
        images=args.images,
        rate_hz=args.rate,
        image_noise_sigma=args.image_noise,
        image_saturated_fraction=args.saturated,
        rng=np.random.default_rng(args.seed + 1),
        custom_data={'mocap_calib/provenance': provenance},
    )
    write_calibration(
        args.out / 'truth',
        session.rig,
        extra={'provenance': {'simulated': True, 'preset': args.preset, 'seed': args.seed}},
    )
    size = sum(f.stat().st_size for f in info.files)
    print(
        f'{info.path}: {info.message_count} messages, {len(info.topics)} topics, '
        f'{size / 1e6:.1f} MB; truth in {args.out / "truth"}'
    )
    return 0


# -- live operation, formats, history ---------------------------------------------


def _live_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser('live', help='run the calibration nodes as processes (like ros2 launch)')
    p.add_argument(
        '--params',
        type=Path,
        action='append',
        default=[],
        metavar='FILE',
        help='ros__parameters YAML for every node (repeatable; later wins)',
    )
    p.add_argument('--cameras', nargs='+', metavar='NAME', help="override the files' cameras")
    p.add_argument('--replay', type=Path, metavar='BAG', help='replay a bag into the graph')
    p.add_argument('--replay-rate', type=float,
                   help='replay time scale (default 1; 0 = as fast as acknowledged, the default '
                   'when the detector is fed)')
    p.add_argument(
        '--replay-start',
        choices=('trigger', 'now'),
        default='trigger',
        help='hold the bag until a calibration starts (default) or start at once',
    )
    p.add_argument(
        '--detector',
        action=argparse.BooleanOptionalAction,
        default=None,
        help='start the detector (default: when the replayed bag has images)',
    )
    p.add_argument('--no-visualizer', action='store_true', help='do not start the visualizer')
    p.add_argument(
        '--stop-timeout',
        type=float,
        default=10.0,
        help='seconds between SIGINT and SIGTERM when stopping (10)',
    )

    p = sub.add_parser('status', help="show the calibrator's status (live table)")
    p.add_argument('--once', action='store_true', help='print one status and exit')
    p.add_argument(
        '--until',
        nargs='+',
        metavar='STATE',
        default=[],
        help='exit 0 once the state is one of these (e.g. published)',
    )
    p.add_argument('--timeout', type=float, help='give up after S seconds (exit 1)')

    p = sub.add_parser('trigger', help='start a calibration on the running calibrator')
    p.add_argument('--mode', choices=('full', 'refine', 'static-only'), default='full')
    p.add_argument(
        '--wand-length',
        type=float,
        default=0.0,
        metavar='MM',
        help='nominal wand length, mm (default: configured)',
    )
    p.add_argument(
        '--target',
        type=int,
        default=0,
        metavar='N',
        help='good wand frames to collect (default: configured)',
    )
    p.add_argument('--method', default='', help='refinement method (default: configured)')
    p.add_argument('--timeout', type=float, default=10.0, help='wait for the service, s (10)')

    p = sub.add_parser('cancel', help='cancel the calibration in progress')
    p.add_argument('--timeout', type=float, default=10.0, help='wait for the service, s (10)')

    p = sub.add_parser('export', help='write a calibration for OpenCV, anipose or DLT tools')
    p.add_argument('--rig', type=Path, required=True, help='calibration.yaml')
    p.add_argument('--format', choices=('opencv', 'anipose', 'dlt'), required=True)
    p.add_argument('--out', type=Path, required=True, help='output file')
    p.add_argument(
        '--origin',
        choices=('opencv', 'dltdv8', 'argus'),
        default='opencv',
        help='pixel convention of the DLT coefficients (dlt only; default opencv)',
    )

    p = sub.add_parser('import-wide', help='argus/easyWand wide CSV -> long observations CSV')
    p.add_argument('input', type=Path, metavar='IN.csv')
    p.add_argument('--out', type=Path, required=True, help='long CSV frame,camera,u,v')
    p.add_argument(
        '--cameras',
        nargs='+',
        required=True,
        metavar='NAME',
        help='names of cameras 1..M of the file',
    )
    p.add_argument(
        '--origin',
        choices=('opencv', 'dltdv8', 'argus'),
        required=True,
        help="the file's pixel convention: dltdv8 (top-left, first pixel 1), "
        'argus (bottom-left, first pixel 1) or opencv',
    )
    p.add_argument('--image-size', type=_image_size, help='WIDTHxHEIGHT (needed for argus)')
    p.add_argument('--points', type=int, help='points per frame of a file without header')
    p.add_argument('--first-frame', type=int, default=0, help='frame number of row 1 (0)')
    p.add_argument('--labels', action='store_true', help='keep point numbers as labels')

    p = sub.add_parser('history', help='list archived calibrations, or compare two')
    p.add_argument('dir', type=Path, help='output directory (or its history/)')
    p.add_argument(
        '--compare',
        nargs=2,
        metavar=('A', 'B'),
        help="two entries (ids, unique id prefixes, paths, or 'current')",
    )
    p.add_argument('--tol-mm', type=float, default=1.0, help='centre shift tolerance (1 mm)')
    p.add_argument('--tol-deg', type=float, default=0.1, help='rotation tolerance (0.1 deg)')
    p.add_argument('--check', action='store_true', help='exit 4 when a camera moved')


@_command('live')
def _live(args: argparse.Namespace) -> int:
    from mocap_calib.ros.live import LiveConfig, run_live

    config = LiveConfig(
        params_files=tuple(args.params),
        cameras=tuple(args.cameras) if args.cameras else None,
        replay_bag=args.replay,
        replay_rate=args.replay_rate,
        replay_start=args.replay_start,
        detector=args.detector,
        visualizer=not args.no_visualizer,
        stop_timeout_s=args.stop_timeout,
    )
    return run_live(config)


@_command('status')
def _status(args: argparse.Namespace) -> int:
    from mocap_calib.ros.status_cli import watch_status

    return watch_status(once=args.once, until=args.until, timeout_s=args.timeout)


@_command('trigger')
def _trigger(args: argparse.Namespace) -> int:
    from mocap_calib.ros.status_cli import TriggerRequest, call_trigger

    request = TriggerRequest(
        mode=args.mode,
        wand_length_mm=args.wand_length,
        target_wand_frames=args.target,
        method=args.method,
    )
    response = call_trigger(request, timeout_s=args.timeout)
    if not response.success:
        print(f'refused: {response.message}')
        return 1
    print(f'{response.message} (calibration id {response.calibration_id})')
    return 0


@_command('cancel')
def _cancel(args: argparse.Namespace) -> int:
    from mocap_calib.ros.status_cli import call_cancel

    response = call_cancel(timeout_s=args.timeout)
    print(response.message if response.success else f'refused: {response.message}')
    return 0 if response.success else 1


@_command('export')
def _export(args: argparse.Namespace) -> int:
    from mocap_calib.io.export import export_rig
    from mocap_calib.io.yamlfiles import read_calibration

    rig = read_calibration(args.rig)
    path = export_rig(rig, args.format, args.out, origin=args.origin)
    print(f'{args.format}: {len(rig)} cameras {list(rig.names)} -> {path} (units: mm)')
    if args.format == 'dlt':
        print(f'  11 rows x {len(rig)} columns (cameras in that order), pixels: {args.origin}')
        worst = max(float(np.abs(c.dist).max()) for c in rig.cameras)
        if worst > 0:
            print(f'  note: DLT is linear; the lens distortion (max |coefficient| {worst:.3g}) '
                  'is not in it: undistort the 2D points first', file=sys.stderr)  # fmt: skip
    return 0


@_command('import-wide')
def _import_wide(args: argparse.Namespace) -> int:
    from mocap_calib.io.csvfiles import write_observations
    from mocap_calib.io.wide_csv import read_wide_csv

    heights = [args.image_size[1]] * len(args.cameras) if args.image_size else None
    obs = read_wide_csv(
        args.input,
        camera_names=args.cameras,
        origin=args.origin,
        image_heights_px=heights,
        points=args.points,
        first_frame=args.first_frame,
        labels=args.labels,
    )
    write_observations(args.out, obs)
    frames = int(np.unique(obs.frame).size)
    print(f'{args.input}: {len(obs)} blobs in {frames} frames of {len(obs.camera_names)} '
          f'cameras ({args.origin} pixels -> OpenCV) -> {args.out}')  # fmt: skip
    return 0


def _history_pick(directory: Path, key: str):  # type: ignore[no-untyped-def]
    from mocap_calib.io.export import history_entry, list_history

    if key == 'current':
        return history_entry(directory)
    if Path(key).exists():
        return history_entry(Path(key))
    entries = list_history(directory)
    hits = [e for e in entries if e.id == key] or [e for e in entries if e.id.startswith(key)]
    if len(hits) != 1:
        known = ', '.join(e.id for e in entries) or 'none'
        raise ConfigError(
            f'{directory}: {"no" if not hits else "several"} history entries match {key!r} '
            f'(entries: {known})'
        )
    return hits[0]


@_command('history')
def _history(args: argparse.Namespace) -> int:
    from mocap_calib.core.history import compare_rigs
    from mocap_calib.io.export import list_history

    if not args.compare:
        entries = list_history(args.dir)
        if not entries:
            print(f'{args.dir}: no archived calibrations')
            return 0
        print(f'{"id":<20} {"method":<16} cameras  wand err   summary')
        for e in entries:
            err = f'{e.wand_error_mm:6.3f} mm' if np.isfinite(e.wand_error_mm) else '     n/a '
            print(f'{e.id:<20} {e.method or "?":<16} {len(e.rig):7d}  {err}  {e.summary[:60]}')
            if e.inputs:
                print(f'{"":<20} inputs: {e.inputs}')
        return 0
    a = _history_pick(args.dir, args.compare[0])
    b = _history_pick(args.dir, args.compare[1])
    cmp = compare_rigs(a.rig, b.rig, tol_mm=args.tol_mm, tol_deg=args.tol_deg)
    print(f'{a.id} -> {b.id}: camera motion (tolerance {args.tol_mm:g} mm, {args.tol_deg:g} deg)')
    print('camera      centre moved   rotated   | common motion removed |  focal  princ.pt')
    for c in cmp.cameras:
        rel = (f'{c.relative_shift_mm:9.3f} mm {c.relative_rotation_deg:7.4f} deg'
               if np.isfinite(c.relative_shift_mm) else f'{"n/a":>22}')  # fmt: skip
        flag = '  MOVED' if c.moved else ''
        print(f'{c.name:<10} {c.shift_mm:9.3f} mm {c.rotation_deg:7.4f} deg | {rel} | '
              f'{c.focal_change_px:+6.2f} px {c.principal_shift_px:5.2f} px{flag}')  # fmt: skip
    if np.isfinite(cmp.common_rotation_deg):
        on = (', '.join(cmp.aligned_on) if cmp.aligned_on
              else 'the best 3 cameras (no camera agrees within the tolerances)')
        print(f'common motion (world frame change) fitted on {on}: '
              f'{cmp.common_rotation_deg:.4f} deg, rig centroid moved '
              f'{cmp.common_shift_mm:.3f} mm')  # fmt: skip
    else:
        print('common motion: needs 3 cameras in common; absolute motion only')
    for name in cmp.only_in_a:
        print(f'{name}: only in {a.id}')
    for name in cmp.only_in_b:
        print(f'{name}: only in {b.id}')
    if cmp.moved:
        print(f'moved: {", ".join(cmp.moved)}')
        return 4 if args.check else 0
    print('no camera moved beyond the tolerance')
    return 0


# -- validation, the paper's experiments, reports ----------------------------------


def _validation_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser('validate', help='score a calibration with a validation wand (Table 3)')
    p.add_argument('--rig', type=Path, required=True, help='calibration.yaml to score')
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        '--observations',
        type=Path,
        metavar='VAL.csv',
        help='validation blobs, CSV frame,camera,u,v (needs --wand-length)',
    )
    src.add_argument('--bag', type=Path, help="session bag: every take named 'val...'")
    src.add_argument('bag_arg', type=Path, nargs='?', metavar='BAG', help='the same as --bag')
    p.add_argument(
        '--wand-length',
        type=float,
        metavar='MM',
        help='validation wand length, mm (with --bag default: take record / name)',
    )
    p.add_argument('--json', type=Path, metavar='OUT', help='also write the figures as JSON')

    p = sub.add_parser('experiments', help="the paper's Tables 1-3 and Figure 4/S1, simulated")
    p.add_argument(
        '--quick',
        action='store_true',
        help='reduced smoke configuration: few frames, 2 trials (seconds)',
    )
    p.add_argument(
        '--out',
        type=Path,
        default=Path('out/experiments'),
        help='directory for experiments.md/.json (default out/experiments)',
    )
    p.add_argument('--seed', type=int, help='named seed (default 20240867); trial i: seed + i')
    p.add_argument('--trials', type=int, help='Table 3 trials (default 5, --quick 2)')
    p.add_argument('--preset', help='paper4 (default) | ring8 | room16')
    p.add_argument(
        '--sensitivity',
        choices=('all', 'reduced', 'none'),
        help='sensitivity costs: all 30 (default), reduced 10 (--quick), none',
    )

    p = sub.add_parser('report', help='write DIR/report.html for a calibration output directory')
    p.add_argument('dir', type=Path, metavar='DIR', help='has calibration.yaml and errors.json')


def _bag_validation_takes(bag: Path, rig, wand_length_mm: float | None):  # type: ignore[no-untyped-def]
    """(take name, observations, wand length, frame count) of every 'val...' take."""
    from mocap_calib.io.bags import TAKES_TOPIC, BagReader, TakeRecord, read_session_bag

    takes = read_session_bag(bag)
    records: dict[str, TakeRecord] = {}
    with BagReader(bag) as reader:
        if TAKES_TOPIC in [t.name for t in reader.info.topics]:
            for m in reader.messages([TAKES_TOPIC]):
                r = TakeRecord.from_yaml(m.message.data, source=f'{bag}: {m.topic}')
                records[r.name] = r
    out = []
    for name, obs in takes.items():
        if not name.startswith('val'):
            continue
        if obs.camera_names != rig.names:
            raise ConfigError(
                f'{bag}: take {name!r} has cameras {list(obs.camera_names)}, the rig has '
                f'{list(rig.names)}'
            )
        rec = records.get(name)
        length = wand_length_mm
        if length is None and rec is not None:
            length = rec.wand_length_mm
        if length is None and name[3:].replace('.', '', 1).isdigit():
            length = float(name[3:])
        if length is None:
            raise ConfigError(
                f'{bag}: take {name!r}: no wand length in its take record or name; '
                'give --wand-length'
            )
        out.append((name, obs, float(length), rec.frame_count if rec is not None else None))
    if not out:
        raise ConfigError(f"{bag}: no validation take (named 'val...'); takes are {list(takes)}")
    return out


@_command('validate')
def _validate(args: argparse.Namespace) -> int:
    from mocap_calib.core.errors import CalibrationError
    from mocap_calib.core.experiments import (
        format_validation,
        summarize_validation,
        validate_observations,
    )
    from mocap_calib.io.report import write_json
    from mocap_calib.io.yamlfiles import read_calibration

    if args.wand_length is not None and not 0 < args.wand_length < 10_000:
        raise ConfigError(f'--wand-length must be in (0, 10000) mm, got {args.wand_length}')
    rig = read_calibration(args.rig)
    results = []
    bag = args.bag or args.bag_arg
    if args.observations is not None:
        from mocap_calib.io.csvfiles import read_observations

        if args.wand_length is None:
            raise ConfigError('--observations needs --wand-length MM (the validation wand)')
        sizes = [(c.width_px, c.height_px) for c in rig.cameras]
        obs = read_observations(args.observations, camera_names=rig.names, image_sizes_px=sizes)
        source = str(args.observations)
        results.append(
            validate_observations(rig, obs, args.wand_length, name=args.observations.stem)
        )
    else:
        source = str(bag)
        for name, obs, length, count in _bag_validation_takes(bag, rig, args.wand_length):
            results.append(validate_observations(rig, obs, length, name=name, frame_count=count))
    summary = summarize_validation(results)
    if summary.pooled.count == 0:
        raise CalibrationError(
            f'{source}: no validation frame gave a wand length with {args.rig} '
            f'({summary.rejected_frames} of {summary.frames} frames rejected: '
            + ', '.join(f'{k} {v}' for k, v in summary.rejected.items())
            + ')'
        )
    print(f'validation of {args.rig} ({len(rig)} cameras) on {source}')
    print(format_validation(summary))
    if args.json is not None:
        doc = {'rig': str(args.rig), 'source': source, **summary.as_dict()}
        print(f'-> {write_json(args.json, doc)}')
    return 0


@_command('experiments')
def _experiments(args: argparse.Namespace) -> int:
    import dataclasses

    from mocap_calib.core.experiments import (
        EXPERIMENT_SEED,
        ExperimentConfig,
        format_experiments,
        run_experiments,
    )
    from mocap_calib.io.report import write_experiments

    seed = EXPERIMENT_SEED if args.seed is None else args.seed
    if args.quick:
        config = ExperimentConfig.quick_config(seed=seed)
    else:
        config = ExperimentConfig(seed=seed)
    changes = {
        k: v
        for k, v in (
            ('trials', args.trials),
            ('preset', args.preset),
            ('sensitivity', args.sensitivity),
        )
        if v is not None
    }
    if changes:
        config = dataclasses.replace(config, **changes)
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        print(f'[{time.perf_counter() - t0:7.1f} s] {msg}', file=sys.stderr, flush=True)

    results = run_experiments(config, progress=progress)
    print(format_experiments(results))
    files = write_experiments(args.out, results)
    print('wrote ' + ', '.join(str(p) for p in files.values()))
    return 0


@_command('report')
def _report(args: argparse.Namespace) -> int:
    from mocap_calib.io.report import write_report

    print(f'report -> {write_report(args.dir)}')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the process exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format='%(levelname)s %(name)s: %(message)s',
    )
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return _COMMANDS[args.command](args)
    except MocapCalibError as err:
        print(f'mocap-calib {args.command}: error: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'mocap-calib {args.command}: interrupted', file=sys.stderr)
        return 130
    except Exception as err:  # a bug, not bad input: one line, the traceback on request
        if args.verbose:
            raise
        print(
            f'mocap-calib {args.command}: internal error: {type(err).__name__}: {err} '
            '(run again with -v for the traceback, and please report it)',
            file=sys.stderr,
        )
        return 2


if __name__ == '__main__':
    raise SystemExit(main())
