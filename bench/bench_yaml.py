#!/usr/bin/env python3
"""CPU of writing a calibration's YAML files: libyaml's emitter against PyYAML's, A/B.

Usage::

    python bench/bench_yaml.py [--presets paper4,ring8,room16] [--runs 7]

Per preset (a simulated rig, skew and distortion) the texts ``calibrate`` writes
(``calibration.yaml`` and one camera_info file per camera, by
:func:`mocap_calib.io.yamlfiles._dump`) and the store's one parse of ``calibration.yaml``
(:func:`mocap_calib.io.yamlfiles.load_yaml`'s loader) are made ``--runs`` times, alternating
with the same by PyYAML's pure-Python ``yaml.safe_dump`` / ``yaml.safe_load`` (the code
before libyaml was used). Printed: the load average, the median CPU of each side, the
ratio, and whether the texts and the parsed values are the same (they must be).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.io import yamlfiles  # noqa: E402
from mocap_calib.io.yamlfiles import camera_info_mapping, rig_to_mapping  # noqa: E402
from mocap_calib.lab.simulate import make_rig  # noqa: E402


def _pyyaml_dump(data: object) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--presets', default='paper4,ring8,room16')
    ap.add_argument('--runs', type=int, default=7)
    args = ap.parse_args()
    print(f'libyaml: {yaml.__with_libyaml__}; dumper {yamlfiles._DUMPER.__name__}, '
          f'loader {yamlfiles._LOADER.__name__}; load {os.getloadavg()[0]:.1f}')  # fmt: skip
    sides = {
        'new': (yamlfiles._dump, yamlfiles._safe_load),
        'baseline': (_pyyaml_dump, yaml.safe_load),
    }
    for preset in args.presets.split(','):
        rig = make_rig(preset, np.random.default_rng(0), skew=True)
        docs = [rig_to_mapping(rig), *(camera_info_mapping(c) for c in rig.cameras)]
        cpu: dict[str, list[float]] = {k: [] for k in sides}
        out: dict[str, tuple[list[str], object]] = {}
        for _ in range(args.runs):
            for name, (dump, load) in sides.items():
                t = time.process_time()
                texts = [dump(d) for d in docs]
                value = load(texts[0])
                cpu[name].append(time.process_time() - t)
                out[name] = (texts, value)
        med = {k: statistics.median(v) for k, v in cpu.items()}
        same = out['new'] == out['baseline']
        ratio = med['baseline'] / med['new']
        print(f'{preset}: {len(docs)} files; median CPU new {med["new"] * 1e3:.1f} ms, '
              f'baseline {med["baseline"] * 1e3:.1f} ms, ratio {ratio:.2f}x; '
              f'texts and values the same: {same}; load {os.getloadavg()[0]:.1f}')  # fmt: skip
    return 0


if __name__ == '__main__':
    sys.exit(main())
