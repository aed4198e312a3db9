"""Wand-only calibration from no prior: a rig from an unlabelled two-marker wand alone.

No static object, no focal length, no rig: the start the static frame's DLT (paper eq.
1-3) gives is built from the wand itself, then refined on the wand terms of the
comprehensive cost (eq. 15 and the wand reprojection), as easyWand and argus calibrate.

Stages (:func:`initial_rig_from_wand`):

Stages 1-3 are :mod:`mocap_calib.core.wand.pairs`.

1. **Two-blob views.** Per camera and frame, the views with exactly two blobs (a wand with
   no ghost and no dropout). Which blob is which end is unknown in every view.
2. **Pairwise epipolar geometry with unknown end order.** For every camera pair, RANSAC
   over shared two-blob frames: 4 frames give 8 correspondences in each of the 16
   orderings of their ends; the normalised 8-point algorithm (Hartley & Zisserman 11.2)
   fits a fundamental matrix to each, scored over every shared frame by the better of
   its two orderings (Sampson distance, px). No intrinsics are needed. A frame is
   decided (same order / swapped) when one ordering is within the gate and the other
   clearly outside (a wand along the epipolar lines fits both and is left out).
3. **Labels.** Per frame, the pair decisions are propagated over the cameras (a parity
   per camera relative to the first); a frame whose decisions contradict each other is
   dropped. This yields labelled wand samples without any rig.
4. **Focal scan.** For each focal length on a geometric grid from wide angle to about
   0.5 degrees of field of view (shared by all cameras, principal point at the image
   centre, no distortion): the essential matrix ``E = K^T F K`` of the best-connected
   pair is decomposed (``cv2.recoverPose``, cheirality) and scaled by the wand length,
   the other cameras are resected by PnP on the triangulated wand points, and the rig
   is scored on every labelled frame by the spread of the re-triangulated wand lengths
   (easyWand's wand score, 100 SD / mean) and the reprojection error. A wrong focal
   length distorts the reconstruction projectively and the wand stops being rigid, for
   any field of view; where the views are nearly affine (telephoto) the score is flat
   above the true focal length and the refinement settles it.

The refinement (:func:`calibrate_wand_only`) then runs the project's AIRLS on the wand
terms from the scan's rig with the labelled frames, re-matches the whole take with the
matcher through the refined rig (ghost frames included) and refines again. The gauge
that the wand terms leave free (a rigid motion) is fixed afterwards:
``world_frame: camera <name>``, the first camera's optical frame (x right, y down, z
forward, origin at its centre), as easyWand and argus report a wand-only rig.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from mocap_calib.core.checks import Span, check_field_types, check_ranges
from mocap_calib.core.errors import CalibrationError, ConfigError, ObservationError
from mocap_calib.core.geometry.camera import Array, Camera, Rig
from mocap_calib.core.geometry.triangulate import reprojection_px, triangulate
from mocap_calib.core.observations import Observations
from mocap_calib.core.samples import BoolArray, WandSamples
from mocap_calib.core.wand.pairs import (
    PairGeometry,
    label_wand_frames,
    pair_geometry,
    two_blob_views,
)

__all__ = [
    'WandInitConfig',
    'PairGeometry',
    'FocalScore',
    'WandInit',
    'two_blob_views',
    'pair_geometry',
    'label_wand_frames',
    'rig_for_focal',
    'score_rig',
    'initial_rig_from_wand',
]

_log = logging.getLogger(__name__)

_MIN_RESECTION_POINTS = 6
_ROUND_RESECTION_POINTS = 40  # wand points that let a camera be resected in a round
_FINE_STEPS = 9  # focal lengths tried between the coarse minimum's neighbours


@dataclass(frozen=True, slots=True, kw_only=True)
class WandInitConfig:
    """Settings of the linear start from the wand alone (validated on construction).

    Attributes:
        epipolar_gate_fraction: Sampson-distance gate of a pair's fundamental matrix, as
            a fraction of the image diagonal (0.004: 6.5 px at 1280x1024; room for the
            lens distortion a fundamental matrix cannot model).
        swap_margin: a frame's end order is decided only when the other ordering's
            error is this many times the gate.
        ransac_iterations: frame samples per camera pair (16 orderings each).
        min_pair_frames: decided frames a camera pair needs to enter the reconstruction.
        max_frames: labelled frames used by the focal scan (evenly spaced).
        focal_min_fraction, focal_max_fraction: the scan's focal range as a fraction of
            the larger image side (0.3: 118 degrees of field of view; 120: 0.5 degrees).
        focal_step: ratio between neighbouring focal lengths of the scan.
    """

    epipolar_gate_fraction: float = 0.004
    swap_margin: float = 2.0
    ransac_iterations: int = 100
    min_pair_frames: int = 15
    max_frames: int = 400
    focal_min_fraction: float = 0.3
    focal_max_fraction: float = 120.0
    focal_step: float = 1.15

    def __post_init__(self) -> None:
        check_field_types(self, 'wand start parameter')
        check_ranges(
            self,
            {
                'epipolar_gate_fraction': Span(1e-5, 0.1),
                'swap_margin': Span(1.0, 100.0),
                'focal_min_fraction': Span(0.05, 1000.0),
                'focal_step': Span(1.01, 2.0),
            },
            'wand_init.{name}: {value} outside [{low}, {high}]',
        )
        if not self.focal_max_fraction > self.focal_min_fraction:
            raise ConfigError(
                f'wand_init.focal_max_fraction ({self.focal_max_fraction}) must exceed '
                f'focal_min_fraction ({self.focal_min_fraction})'
            )
        check_ranges(
            self,
            {
                'ransac_iterations': Span(low=1, integer=True),
                'min_pair_frames': Span(low=4, integer=True),
                'max_frames': Span(low=10, integer=True),
            },
            'wand_init.{name}: must be an integer {span}, got {value}',
        )


@dataclass(frozen=True, slots=True)
class FocalScore:
    """One focal length of the scan and how its rig fits the labelled wand frames.

    Attributes:
        focal_px: the focal length shared by every camera.
        wand_score: 100 SD / mean of the re-triangulated wand lengths (inf: no rig).
        reprojection_px: median reprojection error of the labelled observations.
    """

    focal_px: float
    wand_score: float
    reprojection_px: float


@dataclass(frozen=True, slots=True)
class WandInit:
    """The linear start: labelled frames, the pair geometry and the scan's rig.

    Attributes:
        rig: initial rig (best focal length of the scan; metric, scaled by the wand).
        samples: the labelled two-blob frames (camera order of the observations).
        pairs: the fitted pairs.
        scan: every focal length tried, in scan order.
        focal_px: the chosen focal length.
        reference_pair: the pair the reconstruction started from (camera names).
    """

    rig: Rig
    samples: WandSamples
    pairs: tuple[PairGeometry, ...]
    scan: tuple[FocalScore, ...]
    focal_px: float
    reference_pair: tuple[str, str]


# ---------------------------------------------------------------------------------------
# 1. two-blob views


def _intrinsics(focal_px: float, size: tuple[int, int]) -> Array:
    w, h = size
    return np.array(
        [[focal_px, 0.0, (w - 1) / 2.0], [0.0, focal_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]]
    )


def _camera(name: str, size: tuple[int, int], K: Array, R: Array, t: Array) -> Camera:
    return Camera(name, size[0], size[1], K, np.zeros(5), R, np.asarray(t, dtype=np.float64))


def _resect(
    name: str, size: tuple[int, int], K: Array, points_w_mm: Array, uv_px: Array
) -> Camera | None:
    """PnP (EPnP, then iterative) of one camera with known K on wand points; None: failed."""
    obj = np.ascontiguousarray(points_w_mm)
    img = np.ascontiguousarray(uv_px)
    try:
        good, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_EPNP)
        if good:
            good, rvec, tvec = cv2.solvePnP(
                obj,
                img,
                K,
                None,
                rvec=rvec,
                tvec=tvec,
                useExtrinsicGuess=True,
                flags=cv2.SOLVEPNP_ITERATIVE,
            )
    except cv2.error:
        return None
    if not good:
        return None
    Rc, _ = cv2.Rodrigues(rvec)
    try:
        return _camera(
            name, size, K, np.asarray(Rc, np.float64), np.asarray(tvec, np.float64).ravel()
        )
    except ConfigError:
        return None


def rig_for_focal(
    samples: WandSamples,
    image_sizes_px: Sequence[tuple[int, int]],
    focal_px: float,
    reference: PairGeometry,
    wand_length_mm: float,
) -> Rig | None:
    """The rig a focal length gives (stage 4): relative pose, scale, then resection.

    The reference pair's essential matrix ``E = K_j^T F K_i`` (H&Z 9.12) is decomposed
    with ``cv2.recoverPose`` on the labelled correspondences (cheirality picks one of the
    four solutions), the baseline scaled so the median triangulated wand length is
    ``wand_length_mm``; every further camera is resected by PnP (EPnP, then iterative)
    on the wand points the posed cameras triangulate, in rounds (every camera with >= 40
    such points, else the one with the most). World = camera i's frame.

    Returns:
        The rig in the samples' camera order, or None when a camera cannot be posed.
    """
    names = samples.camera_names
    c_count = len(names)
    Ks = [_intrinsics(focal_px, s) for s in image_sizes_px]
    i, j = reference.cams
    both = samples.mask[:, 0, i] & samples.mask[:, 0, j]
    if np.count_nonzero(both) < 5:
        return None
    E = Ks[j].T @ reference.F @ Ks[i]
    xi = np.concatenate([samples.uv_px[both, 0, i], samples.uv_px[both, 1, i]])
    xj = np.concatenate([samples.uv_px[both, 0, j], samples.uv_px[both, 1, j]])
    ni = cv2.undistortPoints(xi.reshape(-1, 1, 2), Ks[i], None).reshape(-1, 2)
    nj = cv2.undistortPoints(xj.reshape(-1, 1, 2), Ks[j], None).reshape(-1, 2)
    U, _, Vt = np.linalg.svd(E)
    E = U @ np.diag([1.0, 1.0, 0.0]) @ Vt
    try:
        _, R, t, _ = cv2.recoverPose(E, ni, nj, np.eye(3))
    except cv2.error:
        return None
    posed: dict[int, Camera] = {
        i: _camera(names[i], image_sizes_px[i], Ks[i], np.eye(3), np.zeros(3)),
        j: _camera(
            names[j],
            image_sizes_px[j],
            Ks[j],
            np.asarray(R, np.float64),
            1000.0 * np.asarray(t, np.float64).ravel(),
        ),
    }
    f_count = len(samples)
    uv = samples.uv_px.reshape(f_count * 2, c_count, 2)
    mask = samples.mask.reshape(f_count * 2, c_count)

    def points() -> tuple[Array, BoolArray]:
        order = sorted(posed)
        X = np.full((f_count * 2, 3), np.nan)
        ok = np.zeros(f_count * 2, dtype=bool)
        m = mask[:, order]
        rows = m.sum(axis=1) >= 2
        if np.any(rows):
            pts, good = triangulate(
                [posed[c] for c in order], uv[rows][:, order], m[rows], refine_iterations=0
            )
            idx = np.flatnonzero(rows)
            X[idx[good]] = pts[good]
            ok[idx[good]] = True
        return X, ok

    X, ok = points()
    pair_ok = ok.reshape(f_count, 2).all(axis=1)
    if np.count_nonzero(pair_ok) < 3:
        return None
    Xf = X.reshape(f_count, 2, 3)[pair_ok]
    length = float(np.median(np.linalg.norm(Xf[:, 1] - Xf[:, 0], axis=1)))
    if not (math.isfinite(length) and length > 0):
        return None
    s = wand_length_mm / length
    posed[j] = posed[j].replace(t_cw_mm=posed[j].t_cw_mm * s)
    X, ok = points()
    while len(posed) < c_count:
        counts = {
            c: int(np.count_nonzero(ok & mask[:, c])) for c in range(c_count) if c not in posed
        }
        best = max(counts, key=lambda k: (counts[k], -k))
        if counts[best] < _MIN_RESECTION_POINTS:
            return None
        # every camera with enough triangulated points is resected in this round (one
        # triangulation per round, not per camera), the best-seen one at least
        batch = [c for c in counts if counts[c] >= _ROUND_RESECTION_POINTS] or [best]
        for c in batch:
            cam = _resect(
                names[c], image_sizes_px[c], Ks[c], X[ok & mask[:, c]], uv[ok & mask[:, c], c]
            )
            if cam is None:
                return None
            posed[c] = cam
        X, ok = points()
    try:
        return Rig(tuple(posed[c] for c in range(c_count)))
    except ConfigError:
        return None


def score_rig(rig: Rig, samples: WandSamples) -> tuple[float, float]:
    """(wand score, median reprojection px) of a rig on labelled wand samples.

    The wand score is easyWand's: 100 SD / mean of the wand lengths re-triangulated by
    the rig from every frame both of whose ends >= 2 cameras see; inf when no frame is.
    """
    f_count = len(samples)
    c_count = len(rig)
    uv = samples.uv_px.reshape(f_count * 2, c_count, 2)
    mask = samples.mask.reshape(f_count * 2, c_count)
    X, ok = triangulate(rig.cameras, uv, mask)
    both = ok.reshape(f_count, 2).all(axis=1)
    if not np.any(both):
        return math.inf, math.inf
    Xf = X.reshape(f_count, 2, 3)[both]
    lengths = np.linalg.norm(Xf[:, 1] - Xf[:, 0], axis=1)
    mean = float(np.mean(lengths))
    # points behind a camera mean a wrong reconstruction
    front = all(np.all(cam.depth_mm(X[ok]) > 0) for cam in rig.cameras)
    if not (mean > 0 and front):
        return math.inf, math.inf
    rep = reprojection_px(rig.cameras, X, uv, mask)
    return 100.0 * float(np.std(lengths)) / mean, float(np.nanmedian(rep))


# ---------------------------------------------------------------------------------------
# the whole linear start


def _check_cameras(obs: Observations, image_sizes_px: Sequence[tuple[int, int]]) -> None:
    names = obs.camera_names
    if len(names) < 2:
        raise ObservationError(
            f'wand-only calibration needs >= 2 cameras; the observations have {len(names)} '
            f'({list(names)})'
        )
    if len(image_sizes_px) != len(names):
        raise ConfigError(
            f'{len(image_sizes_px)} image sizes for {len(names)} cameras {list(names)}'
        )
    # frames each camera shares with another one
    c_count = len(names)
    seen = np.zeros(c_count, dtype=bool)
    if len(obs):
        key = np.unique(obs.frame * c_count + obs.cam_idx)
        fr, cam = key // c_count, key % c_count
        multi = np.bincount(np.unique(fr, return_inverse=True)[1]) >= 2
        shared = multi[np.unique(fr, return_inverse=True)[1]]
        seen[np.unique(cam[shared])] = True
    lonely = [names[c] for c in range(c_count) if not seen[c]]
    if lonely:
        raise ObservationError(
            f'camera(s) {lonely} share no wand frame with any other camera; every camera '
            'must see the wand in frames another camera sees too'
        )


def _components(c_count: int, links: Sequence[tuple[int, int]]) -> list[set[int]]:
    parent = list(range(c_count))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in links:
        parent[find(a)] = find(b)
    groups: dict[int, set[int]] = {}
    for c in range(c_count):
        groups.setdefault(find(c), set()).add(c)
    return sorted(groups.values(), key=lambda g: (-len(g), min(g)))


def _even_subset(samples: WandSamples, limit: int) -> WandSamples:
    if len(samples) <= limit:
        return samples
    rows = np.unique(np.linspace(0, len(samples) - 1, limit).round().astype(np.int64))
    return samples.take(rows)


# Long: the wand-only start in order (pairs, essential matrices, chaining, scale); its helpers are
# local closures.
def initial_rig_from_wand(
    obs: Observations,
    image_sizes_px: Sequence[tuple[int, int]],
    wand_length_mm: float,
    rng: np.random.Generator,
    *,
    config: WandInitConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> WandInit:
    """Stages 1-4 of the module docstring: a metric rig from the unlabelled wand alone.

    Args:
        obs: the wand take's unlabelled blobs.
        image_sizes_px: (width, height) per camera of ``obs``.
        wand_length_mm: the wand's centre distance (sets the scale).
        rng: RANSAC samples.
        config: settings.
        progress: called with a short line per stage.

    Raises:
        ObservationError: fewer than 2 cameras, or a camera that shares no frame with
            another one (named).
        ConfigError: a wand length <= 0, image sizes that do not fit the cameras.
        CalibrationError: cameras the wand's epipolar geometry does not connect (named),
            or no focal length gives a rig.
    """
    cfg = config if config is not None else WandInitConfig()
    say = progress or (lambda _msg: None)
    if not (math.isfinite(wand_length_mm) and wand_length_mm > 0):
        raise ConfigError(f'wand length must be > 0, got {wand_length_mm:g}')
    _check_cameras(obs, image_sizes_px)
    names = obs.camera_names
    c_count = len(names)
    frames, uv, has = two_blob_views(obs)
    say(f'wand-only start: {frames.size} frames with two blobs in some camera')
    pairs: list[PairGeometry] = []
    for i in range(c_count):
        for j in range(i + 1, c_count):
            rows = np.flatnonzero(has[:, i] & has[:, j])
            if rows.size < cfg.min_pair_frames:
                continue
            diag_i = math.hypot(*image_sizes_px[i])
            diag_j = math.hypot(*image_sizes_px[j])
            gate = cfg.epipolar_gate_fraction * 0.5 * (diag_i + diag_j)
            p = pair_geometry(
                uv[rows, i], uv[rows, j], gate, rng, cams=(i, j), frames=rows, config=cfg
            )
            _log.info(
                'pair %s-%s: %d shared two-blob frames, %d decided',
                names[i],
                names[j],
                rows.size,
                p.decided,
            )
            if p.decided >= cfg.min_pair_frames:
                pairs.append(p)
    groups = _components(c_count, [p.cams for p in pairs])
    if len(groups) > 1:
        main = groups[0]
        others = sorted(names[c] for g in groups[1:] for c in g)
        raise CalibrationError(
            f'camera(s) {others} are not connected to {sorted(names[c] for c in main)} by '
            f'the wand: no camera pair between them has >= {cfg.min_pair_frames} frames '
            'with both wand ends in both views (wave the wand where they overlap)'
        )
    samples = label_wand_frames(frames, uv, has, pairs, names)
    say(f'wand-only start: {len(samples)} labelled frames from {len(pairs)} camera pairs')
    sub = _even_subset(samples, cfg.max_frames)
    reference = max(pairs, key=lambda p: (p.decided, -p.cams[0], -p.cams[1]))
    size_max = max(max(s) for s in image_sizes_px)
    f_lo = cfg.focal_min_fraction * size_max
    f_hi = cfg.focal_max_fraction * size_max
    n_steps = int(math.ceil(math.log(f_hi / f_lo) / math.log(cfg.focal_step))) + 1
    scan: list[FocalScore] = []
    best: tuple[float, float, Rig] | None = None

    def trial(f: float) -> None:
        nonlocal best
        rig = rig_for_focal(sub, image_sizes_px, f, reference, wand_length_mm)
        if rig is None:
            scan.append(FocalScore(f, math.inf, math.inf))
            return
        ws, rep = score_rig(rig, sub)
        scan.append(FocalScore(f, ws, rep))
        if best is None or ws < best[0]:
            best = (ws, f, rig)

    for f in (f_lo * cfg.focal_step ** np.arange(n_steps)).tolist():
        trial(f)
    if best is not None:  # then finer around the coarse minimum
        f_c = best[1]
        for f in f_c * cfg.focal_step ** np.linspace(-1.0, 1.0, _FINE_STEPS + 2)[1:-1]:
            trial(float(f))
    if best is None or not math.isfinite(best[0]):
        raise CalibrationError(
            f'no focal length in {f_lo:.0f}-{f_hi:.0f} px gives a rig from the wand '
            f'({len(samples)} labelled frames)'
        )
    ws, f, rig = best
    say(
        f'wand-only start: focal scan {f_lo:.0f}-{f_hi:.0f} px, best {f:.0f} px '
        f'(wand score {ws:.3f})'
    )
    i, j = reference.cams
    return WandInit(
        rig=rig,
        samples=samples,
        pairs=tuple(pairs),
        scan=tuple(scan),
        focal_px=f,
        reference_pair=(names[i], names[j]),
    )
