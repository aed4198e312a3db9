"""Lab commands: simulate a session, write it as a bag, run the paper's experiments."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mocap_calib.cli.common import Subparsers, Verb
from mocap_calib.core.errors import ConfigError

__all__ = ['VERBS']


def add_simulate(sub: Subparsers) -> None:
    p = sub.add_parser('simulate', help='simulate a rig and a capture session with known truth')
    p.add_argument(
        '--preset', default='paper4', help='paper4 | ring8 | room16 | telephoto4 (default paper4)'
    )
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


def add_make_bag(sub: Subparsers) -> None:
    p = sub.add_parser('make-bag', help='simulate a session and write it as a bag (+ truth/)')
    p.add_argument('out', type=Path, help='bag directory to create')
    p.add_argument(
        '--preset', default='paper4', help='paper4 | ring8 | room16 | telephoto4 (default paper4)'
    )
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


def add_experiments(sub: Subparsers) -> None:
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


def run_simulate(args: argparse.Namespace) -> int:
    from mocap_calib.io.csvfiles import write_observations
    from mocap_calib.io.yamlfiles import write_calibration
    from mocap_calib.lab.simulate import SimConfig, simulate_session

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
    from mocap_calib.io.cameras_file import write_cameras_file

    write_cameras_file(out / 'cameras.yaml', session.rig)
    print(
        f'simulated {args.preset} (seed {args.seed}): '
        + ', '.join(f'{t.name}.csv ({len(t.observations)} blobs)' for t in takes)
        + f'; cameras.yaml; wand {cfg.wand_length():g} mm; truth in {out / "truth"}'
    )
    return 0


def run_make_bag(args: argparse.Namespace) -> int:
    from mocap_calib.io.yamlfiles import write_calibration
    from mocap_calib.lab.session_bag import write_session_bag
    from mocap_calib.lab.simulate import SimConfig, simulate_session

    image_only = [
        f'--{n}'
        for n, v in (('image-noise', args.image_noise), ('saturated', args.saturated))
        if v
    ]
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
    from mocap_calib.cli.progress import Progress

    shown = Progress(prefix='make-bag: ')
    stage = ['']

    def progress(take: str, done: int, total: int) -> None:
        if total == 0:  # an empty take: nothing to show
            return
        if take != stage[0]:
            stage[0] = take
            shown.stage(take, f'{total} frames')
        shown.update(done, total)

    info = write_session_bag(
        args.out,
        session,
        progress=progress if args.images else None,
        images=args.images,
        rate_hz=args.rate,
        image_noise_sigma=args.image_noise,
        image_saturated_fraction=args.saturated,
        rng=np.random.default_rng(args.seed + 1),
        custom_data={'mocap_calib/provenance': provenance},
    )
    shown.end()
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


def run_experiments(args: argparse.Namespace) -> int:
    import dataclasses

    from mocap_calib.lab.experiment_config import EXPERIMENT_SEED, ExperimentConfig
    from mocap_calib.lab.experiments import run_experiments
    from mocap_calib.lab.experiments_report import write_experiments
    from mocap_calib.lab.experiments_text import format_experiments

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
    from mocap_calib.cli.progress import Progress, format_duration

    progress = Progress(prefix='experiments: ')
    results = run_experiments(config, progress=progress.step)
    progress.finish(f'done in {format_duration(progress.elapsed())}')
    print(format_experiments(results))
    files = write_experiments(args.out, results)
    print('wrote ' + ', '.join(str(p) for p in files.values()))
    return 0


VERBS: dict[str, Verb] = {
    'simulate': (add_simulate, run_simulate),
    'make-bag': (add_make_bag, run_make_bag),
    'experiments': (add_experiments, run_experiments),
}
