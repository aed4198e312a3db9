"""Shared by the benchmarks that time the offline calibration of a simulated session.

``offline_args`` builds what :func:`mocap_calib.core.pipeline.calibrate_offline` takes for
the session ``bench/profile_calibrate.py`` simulates (0.15 px noise, 3 % dropout, 1 %
ghosts, distortion; room16 at 2048x1536); ``run_json_child`` runs a benchmark's
``--child`` mode with another source tree first on ``sys.path`` (an A/B baseline) and
returns the JSON line it printed last; ``ab_arguments``, ``ab_parse``, ``ab_alternate``
and ``ab_runs`` are the A/B benchmarks' common command line and their alternating runs.
mocap_calib is imported inside the functions, so the tree the child chose is the one used.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

#: One run's result as its child printed it (JSON), ``cpu_s`` among its keys.
Run = dict[str, Any]


def offline_args(preset: str, frames: int, seed: int) -> tuple[Any, ...]:
    """``(static_obs, wand_obs, THREE_AXIS_FRAME, sizes, PipelineConfig('airls'))`` of the
    seeded simulated session of ``preset`` with ``frames`` wand frames."""
    import numpy as np

    from mocap_calib.core.pipeline import PipelineConfig
    from mocap_calib.core.static_object import THREE_AXIS_FRAME
    from mocap_calib.lab.simulate import SimConfig, simulate_session

    cfg = SimConfig(preset=preset, wand_frames=frames, validation_frames=0)
    session = simulate_session(cfg, np.random.default_rng(seed))
    sizes = [(c.width_px, c.height_px) for c in session.rig.cameras]
    return (
        session.static.observations,
        session.wand.observations,
        THREE_AXIS_FRAME,
        sizes,
        PipelineConfig(method='airls'),
    )


def run_json_child(script: str, src: Path, args: list[str]) -> dict[str, Any]:
    """Run ``python script --child ARGS`` in ``src`` with ``src`` first on ``sys.path``;
    the last line it printed, parsed as JSON."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(src), *filter(None, [env.get('PYTHONPATH')])])
    cmd = [sys.executable, str(Path(script).resolve()), '--child', *args]
    out = subprocess.run(cmd, env=env, cwd=src, check=True, capture_output=True, text=True)
    data: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return data


def ab_arguments(doc: str, *, runs: int) -> argparse.ArgumentParser:
    """The A/B benchmarks' command line: ``--baseline-src DIR --presets --frames --runs
    --seed`` (and the hidden ``--child PRESET``); add your own, then parse."""
    ap = argparse.ArgumentParser(description=doc.split('\n')[0])
    ap.add_argument('--baseline-src', type=Path, required=False)
    ap.add_argument('--presets', default='paper4,ring8,room16')
    ap.add_argument('--frames', type=int, default=1000)
    ap.add_argument('--runs', type=int, default=runs)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--child', default=None, help=argparse.SUPPRESS)
    return ap


def ab_parse(
    ap: argparse.ArgumentParser, child: Callable[[argparse.Namespace], None]
) -> argparse.Namespace | None:
    """Parse ``ap`` (:func:`ab_arguments` and your own): in a child process (``--child``)
    run ``child(args)`` and return None; else the arguments, ``--baseline-src`` required."""
    a = ap.parse_args()
    if a.child:  # a preset name (ab_arguments) or a store_true flag
        child(a)
        return None
    if a.baseline_src is None:
        ap.error('--baseline-src DIR is required')
    return a


def ab_alternate(
    a: argparse.Namespace,
    run_one: Callable[[Path], Run],
    show: Callable[[int, str, Run, str], None],
) -> dict[str, list[Run]]:
    """``a.runs`` runs of ``run_one(src)`` by this tree (``new``) and by
    ``a.baseline_src`` (``baseline``), alternating, each shown by ``show(run index,
    variant, result, load average text)``; returns ``{variant: results}``."""
    root = Path(__file__).resolve().parents[1]
    variants = {'new': root, 'baseline': a.baseline_src.resolve()}
    results: dict[str, list[Run]] = {name: [] for name in variants}
    for r in range(a.runs):
        for name, src in variants.items():
            d = run_one(src)
            results[name].append(d)
            show(r, name, d, ', '.join(f'{v:.1f}' for v in os.getloadavg()))
    return results


def ab_runs(
    a: argparse.Namespace,
    run_one: Callable[[Path, str], Run],
    show: Callable[[int, str, Run, str], None],
) -> Iterator[tuple[str, dict[str, list[Run]]]]:
    """Per preset of ``a.presets``: :func:`ab_alternate` of ``run_one(src, preset)``;
    yields ``(preset, {variant: results})``."""
    for preset in a.presets.split(','):
        print(f'== {preset}: {a.frames} wand frames, seed {a.seed}', flush=True)
        yield preset, ab_alternate(a, lambda src, p=preset: run_one(src, p), show)
