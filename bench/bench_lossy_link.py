"""Calibration across two hosts on a clean link and on a lossy one (netem's 2 % / 20 +- 10 ms).

Two network namespaces, the camera host replaying the bundled session's marker topics
(held until the calibration starts, paced by the matcher and the calibrator) and the
calibration host running ``mocap-calib live --recording``, as in README's "Several
machines". First on one veth link (the lossless baseline), then through a third
namespace whose user-space bridge (``mocap_calib.lab.impair``) loses 2 % of the frames
each way and delays every frame by 20 +- 10 ms. For each: wall time to the published
calibration, the bridge's counts, the matcher's frames received / dropped / late, and the
validation of the published rig on the bag's validation takes (``mocap-calib validate``:
wand-length error mean over val390 and val500). The target (issue 13): the lossy run
publishes, with a validation mean within 5 % of the lossless run's; printed as the ratio,
with whether the two rigs are the same to the last digit.

    sudo ./run python bench/bench_lossy_link.py [--target 600] [--seed 1]

Needs root and ``ip netns``; loads the machine for a few minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocap_calib.lab.impair import Impairment  # noqa: E402
from mocap_calib.lab.netns import Network, stop, why_not  # noqa: E402
from mocap_calib.ros.status_cli import frame_counters  # noqa: E402

PY = sys.executable
BAG = 'bags/paper4_session'
CAMS = ('cam0', 'cam1', 'cam2', 'cam3')


def calibrate_across(net: Network, folder: Path, target: int, timeout_s: float) -> dict:
    """One calibration from host a's replay to host b's nodes; what it measured."""
    folder.mkdir(parents=True, exist_ok=True)
    out_dir = folder / 'out'
    override = folder / 'override.yaml'
    override.write_text(yaml.safe_dump({'calibrator': {'ros__parameters': {
        'output_dir': str(out_dir), 'wand_frames_target': target}}}))  # fmt: skip
    env_a, env_b = net.env_a(folder), net.env_b(folder)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    t0 = time.monotonic()
    try:
        procs['live'] = net.run(net.b, [PY, '-m', 'mocap_calib.cli', 'live', '--params',
                                        'config/paper4.yaml', '--params', str(override),
                                        '--no-visualizer', '--recording'], env_b,
                                folder / 'live.log', cwd=ROOT)  # fmt: skip
        procs['cameras'] = net.run(net.a, [PY, '-m', 'mocap_calib.ros.live', 'replay', BAG,
                                           '--rate', '1', '--start', 'trigger', '--wait-topic',
                                           '/mocap/*/markers', '--wait-count', '2',
                                           '--paced-by', 'matcher', 'calibrator', '--topics',
                                           *(f'/mocap/{c}/markers' for c in CAMS),
                                           '/mocap/session/takes'], env_a,
                                   folder / 'cameras.log', cwd=ROOT)  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while True:
            trig = net.exec(net.b, [PY, '-m', 'mocap_calib.cli', 'trigger', '--timeout', '20'],
                            env_b, cwd=ROOT, timeout_s=120)  # fmt: skip
            if trig.returncode == 0 or time.monotonic() > deadline:
                break
        if trig.returncode != 0:
            raise SystemExit(f'trigger failed: {trig.stdout}{trig.stderr}')
        status = net.exec(net.b, [PY, '-m', 'mocap_calib.cli', 'status', '--until', 'published',
                                  '--timeout', str(timeout_s)], env_b, cwd=ROOT,
                          timeout_s=timeout_s + 60)  # fmt: skip
        wall = time.monotonic() - t0
        (folder / 'status.log').write_text(status.stdout + status.stderr)
    finally:
        for name in ('cameras', 'live'):
            stop(procs.get(name))
    if status.returncode != 0:
        raise SystemExit(f'no published calibration ({folder}): {status.stderr[-2000:]}')
    shown = status.stdout
    counters = frame_counters(shown, len(CAMS))
    val = folder / 'validation.json'
    done = subprocess.run([PY, '-m', 'mocap_calib.cli', 'validate', '--rig',
                           str(out_dir / 'calibration.yaml'), '--bag', BAG, '--json', str(val)],
                          cwd=ROOT, capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f'validate failed: {done.stderr}')
    rig = yaml.safe_load((out_dir / 'calibration.yaml').read_text())['cameras']
    return {'wall_s': wall, 'counters': counters, 'validation': json.loads(val.read_text()),
            'rig': rig}  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--target', type=int, default=600, help='wand frames to collect (600)')
    p.add_argument('--seed', type=int, default=1, help="seed of the bridge's draws (1)")
    p.add_argument('--timeout', type=float, default=1200.0, help='per run, s (1200)')
    p.add_argument('--out', type=Path, default=Path('out/bench_lossy_link'))
    args = p.parse_args()
    why = why_not()
    if why:
        print(f'bench_lossy_link: {why}', file=sys.stderr)
        return 1
    runs = {}
    for name, imp in (('lossless', None), ('lossy', Impairment(0.02, 0.020, 0.010, args.seed))):
        net = Network(f'{name[0]}{name[-1]}{os.getpid() % 10000}', imp)
        folder = (args.out / name).resolve()
        folder.mkdir(parents=True, exist_ok=True)
        try:
            net.up(folder)
            runs[name] = calibrate_across(net, folder, args.target, args.timeout)
        finally:
            runs.setdefault(name, {})['bridge'] = net.down()
        r = runs[name]
        v = r['validation']
        print(f'{name:9s}: published in {r["wall_s"]:6.1f} s; validation mean '
              f'{v["mean_mm"]:.4f} mm, SD {v["sd_mm"]:.4f} mm over {v["frames"]} frames; '
              'matcher received/dropped/late '
              + ', '.join(f'{c} {"/".join(map(str, n))}' for c, n in r['counters'].items()),
              flush=True)  # fmt: skip
        if r['bridge']:
            print(f'           {r["bridge"]}')
    a, b = runs['lossless'], runs['lossy']
    ratio = b['validation']['mean_mm'] / a['validation']['mean_mm']
    same = 'identical to the last digit' if a['rig'] == b['rig'] else 'differ'
    print(f'lossy / lossless: validation mean x{ratio:.4f} ({100 * (ratio - 1):+.2f} %; target '
          f'within 5 %: {"met" if abs(ratio - 1) <= 0.05 else "NOT met"}); time '
          f'x{b["wall_s"] / a["wall_s"]:.2f}; rigs {same}')  # fmt: skip
    return 0 if abs(ratio - 1) <= 0.05 else 1


if __name__ == '__main__':
    raise SystemExit(main())
