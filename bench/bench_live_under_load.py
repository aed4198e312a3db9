"""Live at 4 cameras x 120 Hz of centroids, idle and beside CPU hogs: counted, no hang, published?

The live graph as ``mocap-calib live`` runs it for real cameras (calibrator and matcher
as processes, ``config/paper4.yaml``'s live synchroniser: 50 ms, 16 open frames), fed
the bundled session's marker topics at the recorded 120 Hz by a replay that does *not*
wait for the nodes (cameras do not: no ``--paced-by``; it holds only the wand take until
the static frame is calibrated, as an operator would). Once idle (the baseline of this
run), then beside ``--hogs`` CPU busy loops (stopped by pid after). For each run: whether
the calibration published (or failed, and why), the wall time to it, the wand frames it
used against the target, per camera the matcher's frames received / dropped / late as
the status showed them last, how many status tables said STALLED, and the session
file's events (an early end of the take and its cause). The issue's target: dropped
frames counted and shown, no hang (``collect_timeout_s`` bounds the collection), the
calibration publishes when at least the target frames arrive.

    ./run python bench/bench_live_under_load.py [--hogs 3] [--target 600] [--timeout-s 90]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocap_calib.io.session_log import read_session_log  # noqa: E402
from mocap_calib.lab.netns import stop  # noqa: E402
from mocap_calib.ros.status_cli import frame_counters  # noqa: E402

PY = sys.executable
BAG = 'bags/paper4_session'
CAMS = ('cam0', 'cam1', 'cam2', 'cam3')


def one_run(folder: Path, *, target: int, timeout_s: float, hogs: int) -> dict:
    """One live calibration; what it measured."""
    folder.mkdir(parents=True, exist_ok=True)
    out_dir = folder / 'out'
    override = folder / 'override.yaml'
    override.write_text(yaml.safe_dump({'calibrator': {'ros__parameters': {
        'output_dir': str(out_dir), 'wand_frames_target': target,
        'collect_timeout_s': timeout_s}}}))  # fmt: skip
    env = dict(os.environ, PYTHONUNBUFFERED='1', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    spawn = {'cwd': ROOT, 'env': env, 'start_new_session': True, 'stderr': subprocess.STDOUT}
    hog_procs = [subprocess.Popen(['sh', '-c', 'while :; do :; done']) for _ in range(hogs)]
    procs: dict[str, subprocess.Popen[bytes]] = {}
    t0 = time.monotonic()
    try:
        with (folder / 'live.log').open('wb') as log:
            procs['live'] = subprocess.Popen(
                [PY, '-m', 'mocap_calib.cli', 'live', '--params', 'config/paper4.yaml',
                 '--params', str(override), '--no-visualizer'], stdout=log, **spawn,
            )  # fmt: skip
        with (folder / 'cameras.log').open('wb') as log:  # cameras: no flow control
            procs['cameras'] = subprocess.Popen(
                [PY, '-m', 'mocap_calib.ros.live', 'replay', BAG, '--rate', '1', '--start',
                 'trigger', '--wait-topic', '/mocap/*/markers', '--wait-count', '2',
                 '--topics', *(f'/mocap/{c}/markers' for c in CAMS), '/mocap/session/takes'],
                stdout=log, **spawn,
            )  # fmt: skip
        deadline = time.monotonic() + 300
        while True:
            trig = subprocess.run([PY, '-m', 'mocap_calib.cli', 'trigger', '--timeout', '20'],
                                  cwd=ROOT, env=env, capture_output=True, text=True)  # fmt: skip
            if trig.returncode == 0 or time.monotonic() > deadline:
                break
        status = subprocess.run(
            [PY, '-m', 'mocap_calib.cli', 'status', '--until', 'published', '--timeout',
             str(timeout_s + 900)], cwd=ROOT, env=env, capture_output=True, text=True,
        )  # fmt: skip
        wall = time.monotonic() - t0
    finally:
        for name in ('cameras', 'live'):
            stop(procs.get(name), timeout_s=60)
        for hog in hog_procs:
            hog.kill()
            hog.wait()
    shown = status.stdout
    (folder / 'status.log').write_text(shown + status.stderr)
    counters = frame_counters(shown, len(CAMS))
    frames = re.findall(r'^wand frames: (\d+) / (\d+)', shown, re.M)
    events: list[str] = []
    for name in ('session.done', 'session.log'):
        if (out_dir / name).is_file():
            events = [t for _, t in read_session_log(out_dir / name, len(CAMS)).events]
            break
    return {
        'published': status.returncode == 0,
        'why': status.stderr.strip().splitlines()[-1] if status.returncode else '',
        'wall_s': wall,
        'frames': frames[-1] if frames else ('0', str(target)),
        'counters': counters,
        'stalled': sum(1 for line in shown.splitlines() if line.startswith('STALLED')),
        'events': events,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--hogs', type=int, default=3, help='CPU busy loops of the loaded run (3)')
    p.add_argument('--target', type=int, default=600, help='wand frames to collect (600)')
    p.add_argument('--timeout-s', type=float, default=90.0, help='collect_timeout_s (90)')
    p.add_argument('--out', type=Path, default=Path('out/bench_live_under_load'))
    args = p.parse_args()
    runs = {}
    for name, hogs in (('idle', 0), (f'{args.hogs} hogs', args.hogs)):
        folder = (args.out / name.replace(' ', '_')).resolve()
        r = runs[name] = one_run(folder, target=args.target, timeout_s=args.timeout_s, hogs=hogs)
        state = 'published' if r['published'] else f'NOT published ({r["why"]})'
        cams = ', '.join(f'{c} {"/".join(map(str, v))}' for c, v in r['counters'].items())
        print(f'{name:8s}: {state} after {r["wall_s"]:.1f} s; wand frames '
              f'{"/".join(r["frames"])}; {r["stalled"]} STALLED tables; received/dropped/late '
              f'{cams}', flush=True)  # fmt: skip
        for e in r['events']:
            print(f'          session event: {e}')
    idle, loaded = runs['idle'], runs[f'{args.hogs} hogs']
    if idle['published'] and loaded['published']:
        print(f'loaded / idle time: x{loaded["wall_s"] / idle["wall_s"]:.2f}')
    return 0 if loaded['published'] or int(loaded['frames'][0]) < args.target else 1


if __name__ == '__main__':
    raise SystemExit(main())
