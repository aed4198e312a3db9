"""Benchmark the marker detector (paper section 2.2) on rendered moving markers.

Usage::

    python bench/bench_detect.py [--frames N] [--sequence L] [--seed S] [--repeat R]
                                 [--sigmas 2,3,4,5]
    python bench/bench_detect.py --accuracy-only --frames 200   # no timing: quick, any load

For each noise level (sigma 2, 3, 4, 5 DN) it renders ``N`` 1280x1024 mono8 frames as
sequences of ``L`` frames (default 100), the same moving markers at every level (only the
sensor noise differs, so the levels compare): 2-10 markers of radius 3-8 px (peak 120-230 DN over
a 20 DN background) moving at 0-4 px per frame with a random acceleration; a marker is in a
frame when it is at least 4 px inside the border and 6 px rim to rim from the markers
before it, and a third of them are hidden for 1-10 frames once (so blobs are lost, appear
and leave). Every variant runs on every frame, on one core (``cv2.setNumThreads(1)``):

* ``paper``         -- the paper's pipeline with the default weighted refinement;
* ``paper-literal`` -- the paper's steps verbatim: Otsu without the floor and
  ``cv2.cornerSubPix`` (``refine='cornersubpix'``, ``paper_threshold_floor=False``);
* ``paper-moments`` -- the contour moment centroid ``M10/M00, M01/M00`` unrefined;
* ``fast``          -- strided candidates + ROI measurement (the compiled kernel);
* ``fast-numpy``    -- the same with the numpy measurement (``MOCAP_CALIB_NUMBA=0``);
* ``tracked``       -- ROIs predicted from the previous frames, a full fast scan when a
  blob is lost or a new one appears (``mode='tracked'``, ``track_markers``);
* ``tracked-numpy`` -- the same with the numpy measurement and check.

Each frame reaches the detector as the detector node gets it: a ``sensor_msgs/Image``
(its fields as rclpy gives them, the pixels an ``array('B')``) read by the node's
``image_from_msg`` (a view of the buffer) and given to ``detect_image`` or
``track_markers`` with its encoding; both are timed. Speed is CPU time of the detecting
thread (``time.thread_time``: the machine is shared, so wall time would count the other
processes' turns); each frame is detected right after it is rendered, as a frame just
received from the driver would be, and its time is the best of ``R`` runs (the tracked
variants run each repeat from the same previous state). Per row:
frames/s, centroid RMS error (2-D, px, over matched markers), recall (markers with a
detection within 1.5 px) and false blobs per frame. Then the ratios of this run (fast and
tracked against paper, compiled against numpy), the share of tracked frames that needed a
full scan, where the tracked variant's time went (its full scans by cause,
``TrackState.scan_cause``; CPU per full-scan frame and per tracked frame; blobs per
frame), and the targets: RMS <= 0.03 px, recall >= 99.9 %, false <= 0.01 / frame for
paper, fast and tracked; fast >= 4000 frames/s and >= 10x paper; tracked >= 10,000
frames/s. ``--accuracy-only`` runs each variant once per frame, prints no speed and checks
only the accuracy targets.
"""

from __future__ import annotations

import argparse
import sys
import time
from array import array
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_calib.core.detection import measure  # noqa: E402
from mocap_calib.core.detection.config import DetectorConfig  # noqa: E402
from mocap_calib.core.detection.detector import detect_image  # noqa: E402
from mocap_calib.core.detection.tracked import TrackState, track_markers  # noqa: E402
from mocap_calib.io.messages import image_from_msg  # noqa: E402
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
    'fast-numpy': DetectorConfig(mode='fast'),
    'tracked': DetectorConfig(mode='tracked'),
    'tracked-numpy': DetectorConfig(mode='tracked'),
}
#: Variants run with the numpy measurement instead of the compiled kernel.
NUMPY = frozenset({'fast-numpy', 'tracked-numpy'})
TRACKED = frozenset({'tracked', 'tracked-numpy'})


@dataclass
class Tally:
    """Running totals of one variant at one noise level."""

    seconds: float = 0.0
    frames: int = 0
    markers: int = 0
    matched: int = 0
    false: int = 0
    squared_errors_px2: float = 0.0
    scans: int = 0
    scan_seconds: float = 0.0
    blobs: int = 0
    causes: Counter[str] = field(default_factory=Counter)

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


@dataclass(frozen=True)
class ImageMessage:
    """The fields of a ``sensor_msgs/Image`` that the detector node reads, as rclpy gives
    them (``data`` an ``array('B')``)."""

    data: array[int]
    encoding: str
    width: int
    height: int
    step: int
    is_bigendian: int = 0


@dataclass
class Sequence:
    """Markers moving over ``L`` frames: ``uv_px (L, N, 2)``, ``radius_px (N,)``,
    ``peak_dn (N,)``, ``shown (L, N)`` bool."""

    uv_px: npt.NDArray[np.float64]
    radius_px: npt.NDArray[np.float64]
    peak_dn: npt.NDArray[np.float64]
    shown: npt.NDArray[np.bool_]


def make_sequence(rng: np.random.Generator, length: int) -> Sequence:
    """2-10 markers of radius 3-8 px moving at 0-4 px / frame over ``length`` frames."""
    n = int(rng.integers(2, 11))
    radius = rng.uniform(3.0, 8.0, n)
    peak = rng.uniform(120.0, 230.0, n)
    pos = rng.uniform([20.0, 20.0], [WIDTH - 21.0, HEIGHT - 21.0], size=(n, 2))
    angle = rng.uniform(0.0, 2.0 * np.pi, n)
    speed = rng.uniform(0.0, 4.0, n)
    vel = np.stack([speed * np.cos(angle), speed * np.sin(angle)], axis=1)
    uv = np.empty((length, n, 2))
    for f in range(length):
        uv[f] = pos
        vel += rng.normal(0.0, 0.05, size=vel.shape)
        pos = pos + vel
    hidden = np.zeros((length, n), dtype=bool)
    for i in np.flatnonzero(rng.random(n) < 1.0 / 3.0):
        start = int(rng.integers(0, length))
        hidden[start : start + int(rng.integers(1, 11)), i] = True
    shown = np.zeros((length, n), dtype=bool)
    for f in range(length):
        for i in range(n):
            x, y = uv[f, i]
            r = radius[i]
            inside = r + 4.0 <= x <= WIDTH - 1 - r - 4.0 and r + 4.0 <= y <= HEIGHT - 1 - r - 4.0
            apart = all(
                np.hypot(*(uv[f, i] - uv[f, j])) > r + radius[j] + 6.0
                for j in np.flatnonzero(shown[f, :i])
            )
            shown[f, i] = inside and apart and not hidden[f, i]
    return Sequence(uv, radius, peak, shown)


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
    sigma: float,
    frames: int,
    length: int,
    repeat: int,
    motion: np.random.Generator,
    noise: np.random.Generator,
) -> tuple[dict[str, Tally], float]:
    """Render ``frames`` frames (sequences of ``length``); time and score every variant.

    ``motion`` draws the sequences (the same seed at every level gives the same markers),
    ``noise`` the sensor noise. A frame is detected right after it is rendered (in cache,
    as a frame just received from the driver is); each variant's CPU time for it is the
    best of ``repeat`` runs. Returns the tallies and the mean render time per frame, s
    (CPU).
    """
    tallies = {name: Tally() for name in VARIANTS}
    render_s = 0.0
    done = 0
    while done < frames:
        seq = make_sequence(motion, min(length, frames - done))
        states: dict[str, TrackState | None] = dict.fromkeys(TRACKED)
        for f in range(seq.uv_px.shape[0]):
            shown = seq.shown[f]
            uv = seq.uv_px[f, shown]
            start = time.thread_time()
            image = render_frame(
                uv,
                seq.radius_px[shown],
                width=WIDTH,
                height=HEIGHT,
                rng=noise,
                noise_sigma=sigma,
                background=20.0,
                peak=seq.peak_dn[shown],
            )
            render_s += time.thread_time() - start
            msg = ImageMessage(array('B', image.tobytes()), 'mono8', WIDTH, HEIGHT, WIDTH)
            for name, config in VARIANTS.items():
                measure.COMPILED = name not in NUMPY
                best = float('inf')
                for _ in range(repeat):
                    # what the detector node does with a message: view its buffer, detect
                    start = time.thread_time()
                    frame = image_from_msg(msg)
                    if name in TRACKED:
                        det, state = track_markers(
                            frame, config, states[name], encoding=msg.encoding
                        )
                    else:
                        det = detect_image(frame, msg.encoding, config)
                    best = min(best, time.thread_time() - start)
                t = tallies[name]
                if name in TRACKED:
                    states[name] = state
                    if state.scanned:
                        t.scans += 1
                        t.scan_seconds += best
                        t.causes[state.scan_cause] += 1
                t.blobs += len(det)
                sq, hit, extra = score(det.uv_px, uv)
                t.seconds += best
                t.frames += 1
                t.markers += len(uv)
                t.matched += hit
                t.false += extra
                t.squared_errors_px2 += sq
        done += seq.uv_px.shape[0]
    measure.COMPILED = True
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
    parser.add_argument('--sequence', type=int, default=100, help='frames per moving sequence')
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
    if args.frames < 1 or args.repeat < 1 or args.sequence < 1:
        parser.error('--frames, --sequence and --repeat must be >= 1')
    timed = not args.accuracy_only
    repeat = args.repeat if timed else 1
    cv2.setNumThreads(1)
    runs = f'best of {repeat} runs per frame' if timed else 'accuracy only (not timed)'
    print(
        f'{args.frames} frames of {WIDTH}x{HEIGHT} mono8 per noise level in sequences of '
        f'{args.sequence}, seed {args.seed}, {runs}, 1 thread, CPU time, OpenCV '
        f'{cv2.__version__}'
    )
    # Compile the kernels (numba's cache) before anything is timed.
    warm = np.full((64, 64), 20, dtype=np.uint8)
    warm[30:36, 30:36] = 200
    track_markers(warm, VARIANTS['tracked'], track_markers(warm, VARIANTS['tracked'])[1])
    header = (
        f'{"variant":<14} {"sigma":>5} {"frames/s":>9} {"RMS px":>8} {"recall %":>9} '
        f'{"false/fr":>9}'
    )
    print(header)
    print('-' * len(header))
    by: dict[tuple[str, float], Tally] = {}
    render_s: list[float] = []
    for level, sigma in enumerate(args.sigmas):
        tallies, per_frame_s = run_level(
            sigma,
            args.frames,
            args.sequence,
            repeat,
            np.random.default_rng(args.seed),
            np.random.default_rng([args.seed, level]),
        )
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
        paper = by['paper', sigma]
        fast, tracked = by['fast', sigma], by['tracked', sigma]
        if timed:
            print(
                f'sigma {sigma:g}: fast/paper {fast.fps / paper.fps:.1f}x, '
                f'tracked/paper {tracked.fps / paper.fps:.1f}x, '
                f'fast/fast-numpy {fast.fps / by["fast-numpy", sigma].fps:.2f}x, '
                f'tracked/tracked-numpy {tracked.fps / by["tracked-numpy", sigma].fps:.2f}x, '
                f'tracked full scans {100.0 * tracked.scans / tracked.frames:.1f} %'
            )
            kept = tracked.frames - tracked.scans
            causes = ', '.join(f'{c} {k}' for c, k in sorted(tracked.causes.items()))
            per_scan = 1e6 * tracked.scan_seconds / max(tracked.scans, 1)
            per_kept = 1e6 * (tracked.seconds - tracked.scan_seconds) / max(kept, 1)
            share = 100.0 * tracked.scan_seconds / tracked.seconds
            print(
                f'  tracked: {tracked.scans} full scans ({causes}) at {per_scan:.0f} us each, '
                f'{share:.0f} % of its time; {kept} tracked frames at {per_kept:.1f} us; '
                f'{tracked.blobs / tracked.frames:.1f} blobs per frame'
            )
            if fast.fps / paper.fps < 10.0:
                failures.append(f'sigma {sigma:g}: fast/paper {fast.fps / paper.fps:.1f}x < 10x')
            if fast.fps < 4000.0:
                failures.append(f'sigma {sigma:g}: fast {fast.fps:.0f} frames/s < 4000')
            if tracked.fps < 10000.0:
                failures.append(f'sigma {sigma:g}: tracked {tracked.fps:.0f} frames/s < 10000')
        for name in ('paper', 'fast', 'fast-numpy', 'tracked', 'tracked-numpy'):
            t = by[name, sigma]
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
