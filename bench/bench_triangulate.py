#!/usr/bin/env python3
"""ns a point of the compiled triangulation kernel: this checkout against another tree.

Usage::

    git archive main | tar -x -C /tmp/base          # any earlier version as the baseline
    python bench/bench_triangulate.py --baseline-src /tmp/base [--cameras 4] [--points 8000]
                                      [--runs 5] [--repeats 20] [--seed 1]

:func:`mocap_calib.core.geometry.kernels.triangulate_rows` (the kernels the current path
gives: ``aot`` or ``jit``, printed) on ``--points`` random points in a ring of
``--cameras`` cameras 3 m from the centre, every point seen by every camera, 0.2 px
noise at 800 px focal length, 3 Gauss-Newton steps (``iterations=0``: the linear start
alone, printed as well). One child process per run and variant (``new`` = this checkout,
``baseline`` = ``--baseline-src`` first on ``sys.path``), alternating so both see the
same load; each reports the smallest CPU time of ``--repeats`` calls after a warm-up.
Printed: every run with the load average, the medians and the ratio baseline / new per
variant, and the largest difference between the two trees' points, mm.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _offline import Run, ab_alternate, ab_parse, run_json_child  # noqa: E402


def _problem(cameras: int, points: int, seed: int) -> tuple[object, ...]:
    """(R (C, 3, 3), t (C, 3) mm, f (C,) px, xy (N, C, 2), mask (N, C)) of the ring."""
    import numpy as np

    rng = np.random.default_rng(seed)
    R = np.empty((cameras, 3, 3))
    t = np.empty((cameras, 3))
    for c in range(cameras):
        a = 2.0 * np.pi * c / cameras
        centre = np.array([3000.0 * np.cos(a), 3000.0 * np.sin(a), 1500.0])
        z = -centre / np.linalg.norm(centre)  # looking at the origin
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R[c] = np.stack([x, y, z])
        t[c] = -R[c] @ centre
    X = rng.uniform(-600.0, 600.0, (points, 3))
    pc = np.einsum('cij,nj->nci', R, X) + t[None]
    f = np.full(cameras, 800.0)
    xy = pc[:, :, :2] / pc[:, :, 2:3] + rng.normal(0.0, 0.2 / 800.0, (points, cameras, 2))
    mask = np.ones((points, cameras), dtype=np.bool_)
    return R, t, f, np.ascontiguousarray(xy), mask


def child(cameras: int, points: int, seed: int, repeats: int) -> None:
    """Run in a child process (``sys.path[0]`` chooses the tree): print one JSON line."""
    import time

    import numpy as np

    from mocap_calib.core import compiled
    from mocap_calib.core.geometry.kernels import triangulate_rows

    R, t, f, xy, mask = _problem(cameras, points, seed)
    out = np.empty((points, 3))
    valid = np.empty(points, dtype=np.bool_)
    result: dict[str, object] = {'path': compiled.status().path}
    for iterations in (0, 3):
        triangulate_rows(R, t, f, xy, mask, iterations, 1000.0, out, valid)  # warm-up
        best = float('inf')
        for _ in range(repeats):
            t0 = time.process_time()
            triangulate_rows(R, t, f, xy, mask, iterations, 1000.0, out, valid)
            best = min(best, time.process_time() - t0)
        result[f'ns_{iterations}'] = 1e9 * best / points
    result['points'] = out.tolist()
    result['valid'] = int(valid.sum())
    print(json.dumps(result))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--baseline-src', type=Path, required=False)
    ap.add_argument('--cameras', type=int, default=4)
    ap.add_argument('--points', type=int, default=8000)
    ap.add_argument('--runs', type=int, default=5)
    ap.add_argument('--repeats', type=int, default=20)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    a = ab_parse(ap, lambda c: child(c.cameras, c.points, c.seed, c.repeats))
    if a is None:
        return
    import numpy as np

    args = ['--cameras', str(a.cameras), '--points', str(a.points), '--seed', str(a.seed)]
    args += ['--repeats', str(a.repeats)]

    def show(r: int, name: str, d: Run, load: str) -> None:
        print(
            f'   run {r + 1} {name:8s} ({d["path"]}) linear start {d["ns_0"]:.0f} ns, '
            f'with 3 Gauss-Newton steps {d["ns_3"]:.0f} ns a point  load {load}',
            flush=True,
        )

    print(f'== {a.cameras} cameras, {a.points} points, seed {a.seed}', flush=True)
    runs = ab_alternate(a, lambda src: run_json_child(__file__, src, args), show)
    for key, what in (('ns_0', 'linear start'), ('ns_3', 'with 3 Gauss-Newton steps')):
        mn, mb = (statistics.median(float(d[key]) for d in runs[k]) for k in ('new', 'baseline'))
        print(f'   median {what}: new {mn:.0f} ns, baseline {mb:.0f} ns, ratio {mb / mn:.2f}x')
    new = np.asarray(runs['new'][-1]['points'], dtype=float)
    base = np.asarray(runs['baseline'][-1]['points'], dtype=float)
    print(
        f'   valid new {runs["new"][-1]["valid"]}, baseline {runs["baseline"][-1]["valid"]}; '
        f'largest point difference {np.nanmax(np.abs(new - base)):.1e} mm'
    )


if __name__ == '__main__':
    main()
