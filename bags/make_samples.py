"""Make the sample recordings in ``bags/`` from the simulator (deterministic).

Run from the repository root: ``./run python bags/make_samples.py``. Both samples are
simulated with :data:`SEED` (the paper's 4-camera rig, ``SimConfig(preset='paper4')``),
so they share the rig; the true calibration is written beside each bag in
``<bag>/truth/calibration.yaml`` (plus one camera_info YAML per camera) so that a
calibration of the bag can be scored. The same seed always gives the same files.

* ``paper4_session/``: marker level (``/mocap/<cam>/markers``), 30 static frames,
  1000 wand frames, a 390 mm and a 500 mm validation take of 1000 frames each.
* ``paper4_images/``: image level (``/mocap/<cam>/image_raw``, mono8 1280x1024, with the
  camera driver's ``/mocap/<cam>/camera_info`` beside it, plus the markers the images
  were rendered from), 30 static + 200 wand frames. Sensor noise is
  off: noisy frames compress to about 0.5 MB each, noise-free ones to a few kB.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

from mocap_calib.io.yamlfiles import write_calibration
from mocap_calib.lab.session_bag import write_session_bag
from mocap_calib.lab.simulate import SimConfig, simulate_session

SEED = 20240867
"""Seed of every sample (the paper: Photonics 2024, 11, 867)."""
BUDGET_BYTES = 30_000_000
"""All samples together stay below this (they live in git)."""

HERE = Path(__file__).resolve().parent

SAMPLES = {
    'paper4_session': (
        SimConfig(preset='paper4', static_frames=30, wand_frames=1000, validation_frames=1000),
        False,
    ),
    'paper4_images': (
        SimConfig(
            preset='paper4',
            static_frames=30,
            wand_frames=200,
            validation_frames=0,
            validation_lengths_mm=(),
        ),
        True,
    ),
}


def make(name: str, out_dir: Path) -> int:
    """Write one sample bag and its truth; returns the bag's size in bytes."""
    config, images = SAMPLES[name]
    session = simulate_session(config, np.random.default_rng(SEED))
    out = out_dir / name
    if out.exists():
        shutil.rmtree(out)
    provenance = f'bags/make_samples.py seed {SEED}'
    info = write_session_bag(
        out,
        session,
        images=images,
        rng=np.random.default_rng(SEED + 1),
        custom_data={'mocap_calib/provenance': provenance},
    )
    write_calibration(
        out / 'truth',
        session.rig,
        extra={'provenance': {'simulated': True, 'preset': config.preset, 'seed': SEED,
                              'script': 'bags/make_samples.py', 'bag': name}},
    )  # fmt: skip
    size = sum(p.stat().st_size for p in out.rglob('*') if p.is_file())
    takes = [session.static, session.wand, *session.validation]
    print(
        f'{out}: {info.message_count} messages on {len(info.topics)} topics, takes '
        + ', '.join(f'{t.name} ({t.points_w_mm.shape[0]} frames)' for t in takes)
        + f'; {size / 1e6:.2f} MB'
    )
    return size


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=HERE, help='directory (default bags/)')
    parser.add_argument('names', nargs='*', default=list(SAMPLES), help='samples to make')
    args = parser.parse_args(argv)
    total = sum(make(name, args.out) for name in args.names)
    print(f'total {total / 1e6:.2f} MB (budget {BUDGET_BYTES / 1e6:.0f} MB)')
    if total >= BUDGET_BYTES:
        print('error: over budget', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
