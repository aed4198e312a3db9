"""Simulated rigs and capture sessions with known ground truth.

Every test and benchmark of the project draws its data from here: a rig preset with
realistic intrinsics and lens distortion, the static frame seen by every camera, a
smooth tumbling wand at 120 Hz through the capture volume (paper section 2.3.1), and
validation takes with the 390 mm and 500 mm wands (section 2.4). Blob-level artefacts
are modelled: pixel noise, dropout (occlusion), ghost blobs, static reflections and
merged blobs. Everything is a pure function of the config and ``rng``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocap_calib.core.checks import check_field_types
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array, Camera, Rig
from mocap_calib.core.geometry.dlt import camera_from_projection, dlt_resection
from mocap_calib.core.observations import UNLABELLED, IntArray, Observations
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM, THREE_AXIS_FRAME, StaticObject

__all__ = [
    'PRESETS',
    'GHOST',
    'MERGED',
    'SimConfig',
    'SimTake',
    'SimSession',
    'make_rig',
    'wand_trajectory',
    'observe',
    'simulate_session',
    'capture_volume',
    'truth_wand_samples',
    'truth_static_samples',
    'dlt_rig',
    'TELEPHOTO_WAND_LENGTH_MM',
    'TELEPHOTO_VALIDATION_MM',
]

PRESETS = ('paper4', 'ring8', 'room16', 'telephoto4')
GHOST = -1
"""``truth_marker`` of a blob that belongs to no marker (ghost or reflection)."""
MERGED = -2
"""``truth_marker`` of a blob made of two markers merged in the image."""

_MARKER_DIAMETER_MM = 14.0
TELEPHOTO_WAND_LENGTH_MM = 100.0
"""The wand of the ``telephoto4`` preset (its field is 0.6 x 0.4 m at the volume)."""
TELEPHOTO_VALIDATION_MM = (160.0, 200.0)
"""Validation wands of ``telephoto4`` (``SimConfig.validation_lengths_mm`` None)."""


@dataclass(frozen=True, slots=True)
class _Volume:
    center_mm: tuple[float, float, float]
    half_size_mm: tuple[float, float, float]


def _look_at(center_w: Array, target_w: Array, roll_rad: float = 0.0) -> tuple[Array, Array]:
    """R_cw, t_cw of a camera at ``center_w`` looking at ``target_w`` (world z is up)."""
    z = target_w - center_w
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    R = roll @ R
    t = -R @ center_w
    return R, t


def _preset_layout(preset: str) -> tuple[list[Array], Array, _Volume, tuple[int, int], float]:
    """Camera centres, a look-at target, the wand volume, image size, focal length."""
    if preset == 'paper4':
        # Four cameras ~1 m apart on one stand in a cross, the volume ~2.5 m away
        # (paper section 2.1, Table 2: tz ~ 2400-3200 mm, f ~ 1230-1280 px).
        stand = np.array([250.0, -2100.0, 1100.0])
        offsets = [(-500.0, 0.0, 0.0), (500.0, 0.0, 0.0), (0.0, 0.0, 500.0), (0.0, 0.0, -500.0)]
        centers = [stand + np.array(o) for o in offsets]
        target = np.array([250.0, 350.0, 300.0])
        vol = _Volume((250.0, 350.0, 650.0), (850.0, 450.0, 600.0))
        return centers, target, vol, (1280, 1024), 1250.0
    if preset == 'ring8':
        ring_c = np.array([250.0, 300.0, 0.0])
        centers = [
            ring_c + np.array([3200.0 * np.cos(a), 3200.0 * np.sin(a), 2300.0])
            for a in np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False) + np.deg2rad(20.0)
        ]
        target = np.array([250.0, 300.0, 400.0])
        vol = _Volume((250.0, 300.0, 800.0), (800.0, 800.0, 600.0))
        return centers, target, vol, (1280, 1024), 1100.0
    if preset == 'room16':
        ring_c = np.array([250.0, 300.0, 0.0])
        high = [
            ring_c + np.array([4300.0 * np.cos(a), 4300.0 * np.sin(a), 2700.0])
            for a in np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False) + np.deg2rad(20.0)
        ]
        low = [
            ring_c + np.array([3800.0 * np.cos(a), 3800.0 * np.sin(a), 900.0])
            for a in np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False) + np.deg2rad(42.5)
        ]
        target = np.array([250.0, 300.0, 500.0])
        vol = _Volume((250.0, 300.0, 900.0), (1200.0, 1200.0, 700.0))
        return high + low, target, vol, (2048, 1536), 1500.0
    if preset == 'telephoto4':
        # Four long-focus cameras (f ~ 25,000 px, 1280x800: 2.9 x 1.8 degrees of field of
        # view) 12 m from a small volume, on an arc of 120 degrees at 10-25 degrees of
        # elevation: the narrow-field case of a wand-only calibration (issue 14); the
        # wand is TELEPHOTO_WAND_LENGTH_MM long.
        target = np.array([0.0, 0.0, 1000.0])
        centers = []
        for i, az in enumerate(np.deg2rad([-60.0, -20.0, 20.0, 60.0])):
            el = np.deg2rad(10.0 + 5.0 * i)
            d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            centers.append(target + 12_000.0 * d)
        vol = _Volume((0.0, 0.0, 1000.0), (120.0, 120.0, 80.0))
        return centers, target, vol, (1280, 800), 25_000.0
    raise ConfigError(f'unknown rig preset {preset!r}; choose one of {list(PRESETS)}')


def make_rig(
    preset: str,
    rng: np.random.Generator,
    *,
    distortion: bool = True,
    skew: bool = False,
) -> Rig:
    """A rig preset with per-camera random intrinsics and realistic distortion.

    Args:
        preset: ``paper4`` (the paper's 4 cameras, 1280x1024), ``ring8`` (8-camera
            ring), ``room16`` (16 cameras on two rings, 2048x1536), ``telephoto4`` (4
            cameras, f ~ 25,000 px, 1280x800, ~3 degrees of field of view, 12 m away).
        rng: random source (focal length, principal point, distortion, pointing jitter).
        distortion: realistic plumb_bob coefficients (k1 in [-0.15, 0.05], ...) or none.
        skew: a small non-zero skew (|s| < 2 px) as the paper's Table 2 reports.

    Raises:
        ConfigError: unknown preset.
    """
    centers, target, _, (w, h), f = _preset_layout(preset)
    cams = []
    for i, c in enumerate(centers):
        jitter = rng.normal(0.0, 10.0 if preset == 'telephoto4' else 40.0, 3)
        R, t = _look_at(c, target + jitter, roll_rad=float(rng.normal(0.0, 0.02)))
        fx = f * (1.0 + rng.normal(0.0, 0.02))
        fy = fx * (1.0 + rng.normal(0.0, 0.002))
        s = float(rng.uniform(-2.0, 2.0)) if skew else 0.0
        K = np.array(
            [
                [fx, s, w / 2.0 + rng.normal(0.0, 15.0)],
                [0.0, fy, h / 2.0 + rng.normal(0.0, 15.0)],
                [0.0, 0.0, 1.0],
            ]
        )
        if distortion:
            dist = np.array(
                [
                    rng.uniform(-0.15, 0.05),
                    rng.uniform(-0.05, 0.10),
                    rng.normal(0.0, 4e-4),
                    rng.normal(0.0, 4e-4),
                    0.0,
                ]
            )
        else:
            dist = np.zeros(5)
        cams.append(Camera(f'cam{i}', w, h, K, dist, R, t))
    return Rig(tuple(cams))


def capture_volume(preset: str) -> tuple[Array, Array]:
    """(center_mm (3,), half_size_mm (3,)) of the preset's wand volume."""
    _, _, vol, _, _ = _preset_layout(preset)
    return np.array(vol.center_mm), np.array(vol.half_size_mm)


def wand_trajectory(
    n_frames: int,
    length_mm: float,
    center_mm: Array,
    half_size_mm: Array,
    rng: np.random.Generator,
    *,
    rate_hz: float = 120.0,
) -> Array:
    """A smooth tumbling two-marker wand filling a box.

    The wand centre is a sum of slow sinusoids per axis (0.03-0.35 Hz) scaled into the
    box, the direction a normalised sum of sinusoids, so the wand sweeps the volume and
    tumbles through every orientation as a person waving it does.

    Returns:
        (F, 2, 3) marker positions, mm, ``|X1 - X0| == length_mm`` exactly.
    """
    t = np.arange(n_frames) / rate_hz
    k = 4
    freqs = rng.uniform(0.03, 0.35, (3, k))
    phases = rng.uniform(0.0, 2.0 * np.pi, (3, k))
    amps = rng.uniform(0.5, 1.0, (3, k))
    pos = np.einsum(
        'ak,akt->ta', amps, np.sin(2 * np.pi * freqs[:, :, None] * t + phases[:, :, None])
    )
    pos = pos / amps.sum(axis=1)[None, :]  # in [-1, 1]
    center = center_mm[None, :] + pos * half_size_mm[None, :]
    dfreq = rng.uniform(0.1, 0.5, (3, k))
    dphase = rng.uniform(0.0, 2.0 * np.pi, (3, k))
    d = np.einsum('akt->ta', np.sin(2 * np.pi * dfreq[:, :, None] * t + dphase[:, :, None]))
    d = d + rng.normal(0.0, 1e-3, d.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    half = 0.5 * length_mm * d
    return np.stack([center - half, center + half], axis=1)


@dataclass(frozen=True, slots=True)
class SimTake:
    """One simulated capture with its truth.

    Attributes:
        name: ``static``, ``wand``, ``val390``, ...
        observations: the blobs as a detector reports them (unlabelled).
        truth_marker: (N,) marker index of each blob in ``points_w_mm``'s second axis,
            ``GHOST`` or ``MERGED``.
        size_px: (N,) blob diameter, px.
        points_w_mm: (F, M, 3) true marker positions per frame (frame numbers ``0..F-1``).
        wand_length_mm: true wand length, or None for the static take.
    """

    name: str
    observations: Observations
    truth_marker: IntArray
    size_px: Array
    points_w_mm: Array
    wand_length_mm: float | None


@dataclass(frozen=True, slots=True)
class SimConfig:
    """What to simulate. Keyword-only; validated on construction.

    Attributes:
        preset: rig preset (:data:`PRESETS`).
        noise_px: Gaussian centroid noise per coordinate, px.
        dropout: probability that a marker is missing in a camera-frame (occlusion).
        ghost_rate: expected ghost blobs per camera-frame (uniform over the image).
        reflections: static reflections per camera (present in every frame).
        static_frames: frames of the still three-axis frame.
        wand_frames: frames of the 250.03 mm wand.
        wand_stride: the wand is waved for ``wand_frames * wand_stride`` camera frames
            and every ``wand_stride``-th is kept (1 = ``wand_frames`` consecutive frames,
            8.3 s at 120 Hz for 1000; 8 = the same count spread over 67 s of wanding, as
            the calibrator's ``wand_frame_stride`` keeps them). A short take covers
            less of the volume and of each image: what limits the accuracy at 1000
            frames (see bench/bench_optimize.py).
        validation_frames: frames of each validation take.
        validation_lengths_mm: one validation take per length; None = the preset's
            (390 and 500 mm, ``telephoto4``: :data:`TELEPHOTO_VALIDATION_MM`).
        wand_length_mm: the calibration wand; None = the static object's (the
            paper's 250.03 mm), ``telephoto4``: :data:`TELEPHOTO_WAND_LENGTH_MM`.
        distortion: realistic lens distortion (else none).
        skew: small non-zero skew.
    """

    preset: str = 'paper4'
    noise_px: float = 0.15
    dropout: float = 0.03
    ghost_rate: float = 0.01
    reflections: int = 0
    static_frames: int = 30
    wand_frames: int = 1000
    wand_stride: int = 1
    validation_frames: int = 1000
    validation_lengths_mm: tuple[float, ...] | None = None
    wand_length_mm: float | None = None
    distortion: bool = True
    skew: bool = False
    static_object: StaticObject = field(default=THREE_AXIS_FRAME)

    def __post_init__(self) -> None:
        check_field_types(self, 'simulator parameter')
        if self.preset not in PRESETS:
            raise ConfigError(f'preset: unknown {self.preset!r}; choose one of {list(PRESETS)}')
        checks = [
            ('noise_px', self.noise_px, 0.0, 10.0),
            ('dropout', self.dropout, 0.0, 0.9),
            ('ghost_rate', self.ghost_rate, 0.0, 20.0),
        ]
        for name, value, lo, hi in checks:
            if not lo <= value <= hi:
                raise ConfigError(f'{name}: {value} outside [{lo}, {hi}]')
        for name, count in (
            ('static_frames', self.static_frames),
            ('wand_frames', self.wand_frames),
            ('validation_frames', self.validation_frames),
            ('reflections', self.reflections),
        ):
            if count < 0:
                raise ConfigError(f'{name}: must be >= 0, got {count}')
        if not (isinstance(self.wand_stride, int) and self.wand_stride >= 1):
            raise ConfigError(f'wand_stride: must be an integer >= 1, got {self.wand_stride!r}')
        if any(not L > 0 for L in self.validation_lengths()):
            raise ConfigError(f'validation_lengths_mm must be > 0: {self.validation_lengths_mm}')
        if self.wand_length_mm is not None and not self.wand_length_mm > 0:
            raise ConfigError(f'wand_length_mm must be > 0, got {self.wand_length_mm}')

    def validation_lengths(self) -> tuple[float, ...]:
        """The validation wands, mm (the preset's when not given)."""
        if self.validation_lengths_mm is not None:
            return tuple(self.validation_lengths_mm)
        return TELEPHOTO_VALIDATION_MM if self.preset == 'telephoto4' else (390.0, 500.0)

    def wand_length(self) -> float:
        """The calibration wand, mm (the preset's or the static object's when not given)."""
        if self.wand_length_mm is not None:
            return float(self.wand_length_mm)
        if self.preset == 'telephoto4':
            return TELEPHOTO_WAND_LENGTH_MM
        obj = self.static_object
        return obj.wand_length_mm if obj.wand_length_mm is not None else PAPER_WAND_LENGTH_MM


@dataclass(frozen=True, slots=True)
class SimSession:
    """A whole simulated session: the true rig and its takes."""

    config: SimConfig
    rig: Rig
    static: SimTake
    wand: SimTake
    validation: tuple[SimTake, ...]


# Long: one pass over the frames of a simulated take (project, noise, dropout, merges); lab code.
def observe(
    rig: Rig,
    points_w_mm: Array,
    rng: np.random.Generator,
    *,
    name: str,
    noise_px: float,
    dropout: float,
    ghost_rate: float,
    reflections_px: tuple[Array, ...] = (),
    wand_length_mm: float | None = None,
    merge: bool = True,
) -> SimTake:
    """Blobs the rig's cameras see of markers moving through ``points_w_mm``.

    Args:
        rig: true cameras.
        points_w_mm: (F, M, 3) marker positions per frame.
        rng: random source.
        name: take name.
        noise_px: centroid noise per coordinate, px.
        dropout: per camera-marker-frame probability of a missing blob.
        ghost_rate: expected ghost blobs per camera-frame.
        reflections_px: per camera an (R, 2) array of static reflection positions.
        wand_length_mm: recorded with the take.
        merge: merge blobs of two markers that overlap in the image into one.

    Returns:
        The take; rows are in (frame, camera, random) order: blob order within a camera
        frame is shuffled, as a detector's is arbitrary.
    """
    n_frames, n_markers, _ = points_w_mm.shape
    frames: list[IntArray] = []
    cams: list[IntArray] = []
    uvs: list[Array] = []
    truths: list[IntArray] = []
    sizes: list[Array] = []
    flat = points_w_mm.reshape(-1, 3)
    per_cam = []
    for cam in rig.cameras:
        depth = cam.depth_mm(flat).reshape(n_frames, n_markers)
        uv = np.full((n_frames * n_markers, 2), np.nan)
        front = depth.reshape(-1) > 1.0
        uv[front] = cam.project(flat[front])
        uv = uv.reshape(n_frames, n_markers, 2)
        diam = np.where(depth > 1.0, _MARKER_DIAMETER_MM * cam.K[0, 0] / np.maximum(depth, 1.0), 0)
        per_cam.append((uv, diam))
    for f in range(n_frames):
        for c, cam in enumerate(rig.cameras):
            uv, diam = per_cam[c]
            u = uv[f]
            d = diam[f]
            margin = d / 2.0
            inside = (
                np.isfinite(u[:, 0])
                & (u[:, 0] >= margin - 0.5)
                & (u[:, 0] <= cam.width_px - 0.5 - margin)
                & (u[:, 1] >= margin - 0.5)
                & (u[:, 1] <= cam.height_px - 0.5 - margin)
            )
            keep = inside & (rng.random(n_markers) >= dropout)
            idx = np.flatnonzero(keep)
            blob_uv = u[idx] + rng.normal(0.0, noise_px, (idx.size, 2))
            blob_truth = idx.astype(np.int64)
            blob_size = d[idx]
            if merge and idx.size > 1:
                blob_uv, blob_truth, blob_size = _merge_blobs(
                    u[idx], blob_uv, blob_truth, blob_size
                )
            n_ghost = int(rng.poisson(ghost_rate))
            extra_uv = [blob_uv]
            extra_t = [blob_truth]
            extra_s = [blob_size]
            if n_ghost:
                extra_uv.append(
                    rng.uniform(
                        [0.0, 0.0], [cam.width_px - 1.0, cam.height_px - 1.0], (n_ghost, 2)
                    )
                )
                extra_t.append(np.full(n_ghost, GHOST, dtype=np.int64))
                extra_s.append(rng.uniform(3.0, 8.0, n_ghost))
            if c < len(reflections_px) and len(reflections_px[c]):
                refl = reflections_px[c]
                extra_uv.append(refl + rng.normal(0.0, noise_px, refl.shape))
                extra_t.append(np.full(refl.shape[0], GHOST, dtype=np.int64))
                extra_s.append(np.full(refl.shape[0], 6.0))
            b_uv = np.concatenate(extra_uv)
            b_t = np.concatenate(extra_t)
            b_s = np.concatenate(extra_s)
            order = rng.permutation(b_uv.shape[0])
            frames.append(np.full(order.size, f, dtype=np.int64))
            cams.append(np.full(order.size, c, dtype=np.int64))
            uvs.append(b_uv[order])
            truths.append(b_t[order])
            sizes.append(b_s[order])
    obs = Observations(
        rig.names,
        np.concatenate(frames) if frames else np.zeros(0, dtype=np.int64),
        np.concatenate(cams) if cams else np.zeros(0, dtype=np.int64),
        np.concatenate(uvs) if uvs else np.zeros((0, 2)),
        np.full(sum(a.size for a in frames), UNLABELLED, dtype=np.int64),
    )
    return SimTake(
        name=name,
        observations=obs,
        truth_marker=np.concatenate(truths) if truths else np.zeros(0, dtype=np.int64),
        size_px=np.concatenate(sizes) if sizes else np.zeros(0),
        points_w_mm=points_w_mm,
        wand_length_mm=wand_length_mm,
    )


def _merge_blobs(
    uv_true: Array, uv: Array, truth: IntArray, size: Array
) -> tuple[Array, IntArray, Array]:
    """Replace pairs of blobs that overlap in the image by one blob at their midpoint."""
    n = uv.shape[0]
    gone = np.zeros(n, dtype=bool)
    out_uv = []
    out_t = []
    out_s = []
    for i in range(n):
        if gone[i]:
            continue
        for j in range(i + 1, n):
            if gone[j]:
                continue
            if np.linalg.norm(uv_true[i] - uv_true[j]) < 0.5 * (size[i] + size[j]):
                gone[i] = gone[j] = True
                out_uv.append(0.5 * (uv[i] + uv[j]))
                out_t.append(MERGED)
                out_s.append(max(size[i], size[j]) * 1.5)
                break
    keep = ~gone
    merged_uv = np.array(out_uv).reshape(-1, 2)
    return (
        np.concatenate([uv[keep], merged_uv]),
        np.concatenate([truth[keep], np.array(out_t, dtype=np.int64)]),
        np.concatenate([size[keep], np.array(out_s)]),
    )


def simulate_session(config: SimConfig, rng: np.random.Generator) -> SimSession:
    """Simulate the paper's procedure: static frame, wanding, validation wands.

    The static frame stands still at the world origin for ``static_frames`` frames (it
    is the world); then the 250.03 mm wand (the frame's detached Z axis) is waved for
    ``wand_frames`` frames (one in ``wand_stride`` of a longer take), then each
    validation wand for ``validation_frames``.
    """
    rig = make_rig(config.preset, rng, distortion=config.distortion, skew=config.skew)
    obj = config.static_object
    center, half = capture_volume(config.preset)
    reflections = tuple(
        rng.uniform(
            [20.0, 20.0], [cam.width_px - 20.0, cam.height_px - 20.0], (config.reflections, 2)
        )
        for cam in rig.cameras
    )

    def take(name: str, points_w_mm: Array, dropout: float, length: float | None) -> SimTake:
        return observe(
            rig,
            points_w_mm,
            rng,
            name=name,
            noise_px=config.noise_px,
            dropout=dropout,
            ghost_rate=config.ghost_rate,
            reflections_px=reflections,
            wand_length_mm=length,
        )

    static_pts = np.repeat(obj.markers_w_mm[None], config.static_frames, axis=0)
    static = take('static', static_pts, 0.0, None)
    wand_len = config.wand_length()
    k = config.wand_stride
    wand_pts = wand_trajectory(config.wand_frames * k, wand_len, center, half, rng)[::k]
    wand = take('wand', wand_pts, config.dropout, wand_len)
    vals = []
    for length in config.validation_lengths():
        pts = wand_trajectory(config.validation_frames, length, center, half, rng)
        vals.append(take(f'val{length:g}', pts, config.dropout, length))
    return SimSession(config=config, rig=rig, static=static, wand=wand, validation=tuple(vals))


def truth_wand_samples(take: SimTake) -> WandSamples:
    """Wand samples labelled by the simulator's truth (ghost and merged blobs left out).

    What a perfect matcher would output; tests of the optimiser use it to stay
    independent of matching.
    """
    obs = take.observations
    n_frames, n_markers, _ = take.points_w_mm.shape
    if n_markers != 2:
        raise ConfigError(f'take {take.name!r}: a wand take has 2 markers, got {n_markers}')
    c_count = len(obs.camera_names)
    uv = np.zeros((n_frames, 2, c_count, 2))
    mask = np.zeros((n_frames, 2, c_count), dtype=bool)
    ok = take.truth_marker >= 0
    uv[obs.frame[ok], take.truth_marker[ok], obs.cam_idx[ok]] = obs.uv_px[ok]
    mask[obs.frame[ok], take.truth_marker[ok], obs.cam_idx[ok]] = True
    return WandSamples(obs.camera_names, np.arange(n_frames), uv, mask)


def truth_static_samples(session: SimSession) -> StaticSamples:
    """Mean truth-labelled centroids of every static-object marker per camera.

    What the static stage's labelling and averaging give when they are right; tests and
    benchmarks of the optimiser use it to stay independent of labelling.
    """
    take = session.static
    obs = take.observations
    c_count, m = len(session.rig), session.config.static_object.n_markers
    uv = np.zeros((c_count, m, 2))
    cnt = np.zeros((c_count, m))
    ok = take.truth_marker >= 0
    np.add.at(uv, (obs.cam_idx[ok], take.truth_marker[ok]), obs.uv_px[ok])
    np.add.at(cnt, (obs.cam_idx[ok], take.truth_marker[ok]), 1)
    mask = cnt > 0
    uv[mask] /= cnt[mask][:, None]
    return StaticSamples(
        session.rig.names, uv, mask, np.zeros((c_count, m)), cnt.max(axis=1).astype(np.int64)
    )


def dlt_rig(session: SimSession, samples: StaticSamples | None = None) -> Rig:
    """The static stage's initial rig from ``samples``: per-camera normalized DLT (eq. 1-3),
    distortion zero, image sizes of the true cameras.

    ``samples`` default: :func:`truth_static_samples` (each marker's mean truth-labelled
    pixel per camera), the rig a matcher meets in practice after a correct labelling.
    """
    if samples is None:
        samples = truth_static_samples(session)
    markers = session.config.static_object.markers_w_mm
    cams = []
    for c, cam in enumerate(session.rig.cameras):
        P = dlt_resection(samples.uv_px[c], markers, camera=cam.name)
        cams.append(
            camera_from_projection(
                P, name=cam.name, width_px=cam.width_px, height_px=cam.height_px
            )
        )
    return Rig(tuple(cams))
