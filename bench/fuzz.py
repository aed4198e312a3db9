"""Mutation fuzz of the input readers: only the project's own errors may come out.

Mutates valid inputs (byte flips, deletions, insertions, truncation, duplicated chunks,
interesting tokens) and feeds them to

* ``read_observations`` (CSV contract),
* ``read_calibration`` and ``load_static_object`` (YAML) and ``GateConfig.from_mapping``,
* ``read_session_log`` (the calibrator's session file),
* ``read_session_bag`` / ``bag_info`` (rosbag2 MCAP; bag directory or bare file),

and counts, per target, how each run ended: accepted, refused with a
:class:`~mocap_calib.core.errors.MocapCalibError`, or anything else (a bug: the input is
saved under ``--out`` and its traceback printed). Prints one line per target::

    ./run python bench/fuzz.py --iterations 2000 --seed 1
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mocap_calib.core.errors import MocapCalibError

ROOT = Path(__file__).resolve().parents[1]

TOKENS = [
    b'nan', b'inf', b'-inf', b'1e309', b'-1', b'0', b'', b'\x00', b',', b'\n', b'"', b'\xff',
    b'99999999999999999999999', b'[', b']', b'{', b'}', b':', b'- ', b'!!', b'&a', b'*a',
    b'\t', b'\r\n', b'cam0', b'cam9', b'..', b'/', b'\xef\xbb\xbf',
]  # fmt: skip


def mutate(data: bytes, rng: np.random.Generator, *, max_ops: int = 4) -> bytes:
    """A random mutation of ``data`` (1..max_ops edits; never larger than 2x + 64 bytes)."""
    buf = bytearray(data)
    for _ in range(int(rng.integers(1, max_ops + 1))):
        op = int(rng.integers(0, 7))
        n = len(buf)
        i = int(rng.integers(0, n + 1)) if n else 0
        if op == 0 and n:  # flip bits of one byte
            buf[min(i, n - 1)] ^= 1 << int(rng.integers(0, 8))
        elif op == 1 and n:  # random byte
            buf[min(i, n - 1)] = int(rng.integers(0, 256))
        elif op == 2 and n:  # delete a run
            del buf[i : i + int(rng.integers(1, 16))]
        elif op == 3:  # insert a token
            tok = TOKENS[int(rng.integers(0, len(TOKENS)))]
            buf[i:i] = tok
        elif op == 4 and n:  # truncate
            del buf[i:]
        elif op == 5 and n:  # duplicate a chunk
            j = min(n, i + int(rng.integers(1, 64)))
            buf[i:i] = buf[i:j]
        elif op == 6 and n:  # overwrite a number-like run with a token
            tok = TOKENS[int(rng.integers(0, len(TOKENS)))]
            buf[i : i + len(tok)] = tok
    return bytes(buf[: 2 * len(data) + 64])


Target = Callable[[Path], object]


def _targets(work: Path) -> dict[str, tuple[bytes, str, Target]]:
    """name -> (seed input, file name, reader of a file holding a mutant)."""
    from mocap_calib.core.gates import GateConfig
    from mocap_calib.io.bags.reader import bag_info
    from mocap_calib.io.bags.session import read_session_bag
    from mocap_calib.io.csvfiles import format_rows, read_observations
    from mocap_calib.io.session_log import SessionLog, read_session_log
    from mocap_calib.io.yamlfiles import (
        load_static_object,
        load_yaml,
        read_calibration,
        write_calibration,
    )
    from mocap_calib.lab.session_bag import write_session_bag
    from mocap_calib.lab.simulate import SimConfig, simulate_session

    s = simulate_session(
        SimConfig(static_frames=3, wand_frames=8, validation_frames=0, validation_lengths_mm=()),
        np.random.default_rng(0),
    )
    csv = format_rows(s.static.observations.take(np.arange(40))).encode()
    write_calibration(work / 'seed', s.rig, extra={'gates': 'x'})
    cal = (work / 'seed' / 'calibration.yaml').read_bytes()
    frame = (ROOT / 'config' / 'three_axis_frame.yaml').read_bytes()
    gates = b'max_wand_sd_mm: 1.0\nmin_coverage: 0.1\ncoverage_cells: [8, 8]\n'
    log = SessionLog(work / 'seed.log', {'mode': 'full', 'cameras': list(s.rig.names)})
    for c in range(4):
        log.static(c, 0, s.static.observations.for_camera(c).uv_px[:7])
    log.wand(0, np.ones((2, 4, 2)), np.ones((2, 4), dtype=bool), 250.0)
    log.close()
    session = (work / 'seed.log').read_bytes()
    write_session_bag(work / 'bag', s, rng=np.random.default_rng(1))

    def session_bag(p: Path) -> object:
        return read_session_bag(p), bag_info(p)

    mcap_path = next((work / 'bag').glob('*.mcap'))
    mcap = mcap_path.read_bytes()
    meta = (work / 'bag' / 'metadata.yaml').read_bytes()

    def bag_dir(p: Path) -> object:  # the mutant is metadata.yaml of a copy of the bag
        shutil.copy(mcap_path, p.parent / mcap_path.name)
        return session_bag(p.parent)

    def gate_mapping(p: Path) -> object:
        data = load_yaml(p)
        if not isinstance(data, dict):
            raise MocapCalibError('not a mapping')  # what a loader of this file would say
        return GateConfig.from_mapping(data)

    return {
        'csv': (csv, 'obs.csv', lambda p: read_observations(p)),
        'csv+rig': (csv, 'obs.csv', lambda p: read_observations(
            p, camera_names=s.rig.names, image_sizes_px=[(1280, 1024)] * 4)),
        'calibration.yaml': (cal, 'calibration.yaml', read_calibration),
        'frame.yaml': (frame, 'frame.yaml', load_static_object),
        'gates.yaml': (gates, 'gates.yaml', gate_mapping),
        'session.log': (session, 'session.log', lambda p: read_session_log(p, 4)),
        'bag.mcap': (mcap, 'b.mcap', session_bag),
        'bag metadata.yaml': (meta, 'metadata.yaml', bag_dir),
    }  # fmt: skip


def run(
    iterations: int, seed: int, out: Path, only: list[str] | None = None
) -> dict[str, Counter[str]]:
    """Fuzz every target ``iterations`` times; returns outcome counts per target."""
    rng = np.random.default_rng(seed)
    results: dict[str, Counter[str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name, (data, fname, read) in _targets(work).items():
            if only and name not in only:
                continue
            counts: Counter[str] = Counter()
            t0 = time.perf_counter()
            for k in range(iterations):
                case = work / f'case-{name}'
                shutil.rmtree(case, ignore_errors=True)
                case.mkdir()
                path = case / fname
                mutant = mutate(data, rng) if k else data
                path.write_bytes(mutant)
                try:
                    read(path)
                    counts['accepted'] += 1
                except MocapCalibError:
                    counts['refused'] += 1
                except Exception:  # noqa: BLE001 - what the fuzz run is looking for
                    counts['CRASH'] += 1
                    out.mkdir(parents=True, exist_ok=True)
                    saved = out / f'{name}-{seed}-{k}{path.suffix}'
                    saved.write_bytes(mutant)
                    print(f'--- {name} #{k}: saved {saved}', file=sys.stderr)
                    traceback.print_exc(limit=4)
            counts['seconds'] = round(time.perf_counter() - t0)
            results[name] = counts
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--iterations', type=int, default=500, help='mutants per target')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--out', type=Path, default=Path('out/fuzz'), help='crashing inputs')
    parser.add_argument('--only', nargs='+', help='targets to run')
    args = parser.parse_args()
    results = run(args.iterations, args.seed, args.out, args.only)
    print(f'{"target":<20} {"mutants":>8} {"accepted":>9} {"refused":>8} {"crashed":>8} {"s":>5}')
    for name, c in results.items():
        total = c['accepted'] + c['refused'] + c['CRASH']
        print(f'{name:<20} {total:>8} {c["accepted"]:>9} {c["refused"]:>8} {c["CRASH"]:>8} '
              f'{c["seconds"]:>5}')  # fmt: skip
    return 1 if any(c['CRASH'] for c in results.values()) else 0


if __name__ == '__main__':
    raise SystemExit(main())
