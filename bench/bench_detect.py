"""Benchmark the marker detector (paper section 2.2) on rendered frames.

Usage::

    python bench/bench_detect.py [--frames N] [--seed S] [--repeat R] [--sigmas 2,3,4,5]
    python bench/bench_detect.py --accuracy-only --frames 200   # no timing: quick, any load

For each noise level (sigma 2, 3, 4, 5 DN) it renders ``N`` 1280x1024 mono8 frames with 2-10
markers of radius 3-8 px (peak 120-230 DN over a 20 DN background, no two markers closer
than 6 px rim to rim, at least 4 px from the image border) and runs, on one core
(``cv2.setNumThreads(1)``):

* ``paper``         -- the paper's pipeline with the default weighted refinement;
* ``paper-literal`` -- the paper's steps verbatim: Otsu without the floor and
  ``cv2.cornerSubPix`` (``refine='cornersubpix'``, ``paper_threshold_floor=False``);
* ``paper-moments`` -- the contour moment centroid ``M10/M00, M01/M00`` unrefined;
* ``fast``          -- strided candidates + ROI refinement (the live default).

Per row: frames/s (each frame is detected right after it is rendered, as a frame just
received from the driver would be, and timed as the best of ``R`` runs; rendering is not
timed),
centroid RMS error (2-D, px, over matched markers), recall (markers with a detection
within 1.5 px) and false blobs per frame (detections matching no marker). Then the
fast/paper speed ratio of this run and the targets (RMS <= 0.03 px, recall >= 99.9 %,
false <= 0.01 / frame, fast >= 2000 frames/s and >= 5x paper), and the time the renderer
took per frame. ``--accuracy-only`` runs each variant once per frame, prints no speed and
checks only the accuracy targets (for a loaded machine, where times mean nothing).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.core.detection.config import DetectorConfig
from mocap_calib.core.detection.detector import detect_markers  # noqa: E402
from mocap_calib.lab.render import render_frame  # noqa: E402

WIDTH, HEIGHT = 1280, 1024
SIGMAS = (2.0, 3.0, 4.0, 5.0)
MATCH_PX = 1.5
VARIANTS: dict[str, DetectorConfig] = {
    'paper': DetectorConfig(mode='paper'),
    'paper-literal': DetectorConfig(
        mode='paper', refine='cornersubpix', paper_threshold_floor=False
    ),
    'paper-moments': DetectorConfig(mode='paper', refine='none'),
    'fast': DetectorConfig(mode='fast'),
}


@dataclass
class Tally:
    """Running totals of one variant at one noise level."""

    seconds: float = 0.0
    frames: int = 0
    markers: int = 0
    matched: int = 0
    false: int = 0
    squared_errors_px2: float = 0.0

    @property
    def fps(self) -> float:
        return self.frames / self.seconds

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(self.squared_errors_px2 / self.matched)) if self.matched else np.nan

    @property
    def recall(self) -> float:
        return self.matched / self.markers

    @property
    def false_per_frame(self) -> float:
        return self.false / self.frames


def make_scene(
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """2-10 non-touching markers of radius 3-8 px: ``(uv_px (N, 2), radius_px (N,))``."""
    n = int(rng.integers(2, 11))
    centres: list[npt.NDArray[np.float64]] = []
    radii: list[float] = []
    while len(centres) < n:
        r = float(rng.uniform(3.0, 8.0))
        p = rng.uniform([r + 4.0, r + 4.0], [WIDTH - 1 - r - 4.0, HEIGHT - 1 - r - 4.0])
        if all(np.hypot(*(p - q)) > r + rq + 6.0 for q, rq in zip(centres, radii, strict=True)):
            centres.append(p)
            radii.append(r)
    return np.array(centres), np.array(radii)


def score(
    found: npt.NDArray[np.float64], truth: npt.NDArray[np.float64]
) -> tuple[float, int, int]:
    """Greedy unique nearest matching: (sum of squared errors, matched, false blobs)."""
    if len(found) == 0:
        return 0.0, 0, 0
    dist = np.hypot(found[:, None, 0] - truth[None, :, 0], found[:, None, 1] - truth[None, :, 1])
    sq = 0.0
    used_f: set[int] = set()
    used_t: set[int] = set()
    for flat in np.argsort(dist, axis=None):
        i, j = divmod(int(flat), truth.shape[0])
        if dist[i, j] > MATCH_PX:
            break
        if i in used_f or j in used_t:
            continue
        used_f.add(i)
        used_t.add(j)
        sq += float(dist[i, j]) ** 2
    return sq, len(used_t), len(found) - len(used_f)


def run_level(
    sigma: float, frames: int, repeat: int, rng: np.random.Generator
) -> tuple[dict[str, Tally], float]:
    """Render ``frames`` frames; time and score every variant on each one as it comes.

    A frame is detected right after it is rendered (in cache, as a frame just received
    from the driver is); each variant's time for it is the best of ``repeat`` runs.
    Returns the tallies and the mean render time per frame, s.
    """
    tallies = {name: Tally() for name in VARIANTS}
    render_s = 0.0
    for _ in range(frames):
        uv, radius = make_scene(rng)
        peak = rng.uniform(120.0, 230.0, size=len(radius))
        start = time.perf_counter()
        image = render_frame(
            uv,
            radius,
            width=WIDTH,
            height=HEIGHT,
            rng=rng,
            noise_sigma=sigma,
            background=20.0,
            peak=peak,
        )
        render_s += time.perf_counter() - start
        for name, config in VARIANTS.items():
            best = float('inf')
            for _ in range(repeat):
                start = time.perf_counter()
                det = detect_markers(image, config)
                best = min(best, time.perf_counter() - start)
            sq, hit, extra = score(det.uv_px, uv)
            t = tallies[name]
            t.seconds += best
            t.frames += 1
            t.markers += len(uv)
            t.matched += hit
            t.false += extra
            t.squared_errors_px2 += sq
    return tallies, render_s / frames


def _sigmas(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected numbers like 2,3,4,5, got {text!r}') from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f'noise levels must be >= 0, got {text!r}')
    return values


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=500, help='frames per noise level')
    parser.add_argument('--seed', type=int, default=0, help='seed of the rendered frames')
    parser.add_argument(
        '--repeat', type=int, default=3, help='timed runs per frame and variant (the best is kept)'
    )
    parser.add_argument(
        '--sigmas', type=_sigmas, default=SIGMAS, help='sensor noise levels, DN (default 2,3,4,5)'
    )
    parser.add_argument(
        '--accuracy-only',
        action='store_true',
        help='one run per frame, no speed figures or speed targets',
    )
    args = parser.parse_args(argv)
    if args.frames < 1 or args.repeat < 1:
        parser.error('--frames and --repeat must be >= 1')
    timed = not args.accuracy_only
    repeat = args.repeat if timed else 1
    cv2.setNumThreads(1)
    rng = np.random.default_rng(args.seed)
    runs = f'best of {repeat} runs per frame' if timed else 'accuracy only (not timed)'
    print(
        f'{args.frames} frames of {WIDTH}x{HEIGHT} mono8 per noise level, seed {args.seed}, '
        f'{runs}, 1 thread, OpenCV {cv2.__version__}'
    )
    header = (
        f'{"variant":<14} {"sigma":>5} {"frames/s":>9} {"RMS px":>8} {"recall %":>9} '
        f'{"false/fr":>9}'
    )
    print(header)
    print('-' * len(header))
    by: dict[tuple[str, float], Tally] = {}
    render_s: list[float] = []
    for sigma in args.sigmas:
        tallies, per_frame_s = run_level(sigma, args.frames, repeat, rng)
        render_s.append(per_frame_s)
        for name, t in tallies.items():
            by[name, sigma] = t
            fps = f'{t.fps:>9.0f}' if timed else f'{"-":>9}'
            print(
                f'{name:<14} {sigma:>5g} {fps} {t.rms_px:>8.4f} '
                f'{100 * t.recall:>9.3f} {t.false_per_frame:>9.3f}',
                flush=True,
            )
        print()

    failures = []
    for sigma in args.sigmas:
        fast, paper = by['fast', sigma], by['paper', sigma]
        if timed:
            ratio = fast.fps / paper.fps
            print(f'sigma {sigma:g}: fast/paper speed ratio {ratio:.1f}x')
            if ratio < 5.0:
                failures.append(f'sigma {sigma:g}: fast/paper ratio {ratio:.1f}x < 5x')
            if fast.fps < 2000.0:
                failures.append(f'sigma {sigma:g}: fast {fast.fps:.0f} frames/s < 2000')
        for name, t in (('fast', fast), ('paper', paper)):
            if not t.rms_px <= 0.03:
                failures.append(f'{name} sigma {sigma:g}: RMS {t.rms_px:.4f} > 0.03')
            if t.recall < 0.999:
                failures.append(f'{name} sigma {sigma:g}: recall {100 * t.recall:.3f} % < 99.9 %')
            if t.false_per_frame > 0.01:
                failures.append(
                    f'{name} sigma {sigma:g}: {t.false_per_frame:.3f} false/frame > 0.01'
                )
    if timed:
        print(
            f'render_frame: {1e3 * float(np.mean(render_s)):.1f} ms per frame (not in the '
            'detector times)'
        )
    what = 'targets' if timed else 'accuracy targets'
    print(f'{what}: ' + ('all met' if not failures else 'MISSED'))
    for line in failures:
        print('  ' + line)
    return 0 if not failures else 1


if __name__ == '__main__':
    raise SystemExit(main())
