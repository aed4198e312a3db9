"""Simulated sessions of other kinds: wand trajectories and faults (for the gates' bench).

:func:`~mocap_calib.lab.simulate.simulate_session` waves the wand one way (sinusoids
filling the preset's box). A calibration tested only on that is tested on its own
simulator; here are other ways a person waves a wand, each with a different coverage of
the volume and of the images, and the faults a calibration must refuse:

==================  =====================================================================
trajectory          what the wand does
==================  =====================================================================
``tumble``          the simulator's own: sinusoids filling the box (default)
``sweep``           lanes across the box at three heights (a person walking rows)
``spiral``          a rising helix of varying radius
``center``          ``tumble`` in a box of half the size (a small, central volume)
``slab``            ``tumble`` in the lower third of the box (wanding near the floor)
==================  =====================================================================

==================  =====================================================================
fault               what goes wrong
==================  =====================================================================
``bump_mm``         one camera moves sideways by this many mm in the middle of the take
``bump_deg``        one camera turns by this many degrees in the middle of the take
``wand_error``      the wand waved is ``1 + e`` times the length the calibration is given
``frame_scale``     the frame is ``1 + e`` times its definition (markers and wand; the
                    validation wands are true)
``swap_share``      in this share of the wand frames two cameras' blobs are swapped
``starve``          one camera sees only this many wand samples
``frame_moved_mm``  the frame's remaining markers lie this far off during the wand take
==================  =====================================================================

The frame's X and Y axes stay on the floor while its Z axis is waved as the wand (paper
section 2.1), so their five markers are in every wand frame (``frame_in_wand_take``).
Everything is a pure function of the scenario and ``rng``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array, Rig, rotation_from_rvec
from mocap_calib.core.observations import Observations
from mocap_calib.core.static_object import PAPER_WAND_LENGTH_MM, StaticObject
from mocap_calib.lab.simulate import (
    SimConfig,
    SimSession,
    SimTake,
    capture_volume,
    make_rig,
    observe,
    wand_trajectory,
)

__all__ = ['TRAJECTORIES', 'FAULTS', 'Scenario', 'trajectory', 'simulate_scenario']

TRAJECTORIES = ('tumble', 'sweep', 'spiral', 'center', 'slab')
FAULTS = (
    '',
    'bump_mm',
    'bump_deg',
    'wand_error',
    'frame_scale',
    'swap_share',
    'starve',
    'frame_moved_mm',
)


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    """A simulated session: the simulator's settings, a trajectory and at most one fault.

    Attributes:
        sim: rig preset, noise, dropout, ghosts, frame counts (``wand_stride`` applies).
        trajectory: one of :data:`TRAJECTORIES`.
        fault: one of :data:`FAULTS` ('' = a good session).
        amount: the fault's size (mm, degrees, a relative error, a share or a count).
        camera: the camera the fault concerns (bump, swap, starve).
        frame_in_wand_take: the frame's X and Y axis markers lie in view during the wand
            take (and every validation take).
    """

    sim: SimConfig
    trajectory: str = 'tumble'
    fault: str = ''
    amount: float = 0.0
    camera: int = 0
    frame_in_wand_take: bool = True

    def __post_init__(self) -> None:
        if self.trajectory not in TRAJECTORIES:
            raise ConfigError(
                f'trajectory: unknown {self.trajectory!r}; choose one of {list(TRAJECTORIES)}'
            )
        if self.fault not in FAULTS:
            raise ConfigError(f'fault: unknown {self.fault!r}; choose one of {list(FAULTS)}')


def trajectory(
    kind: str,
    n_frames: int,
    length_mm: float,
    center_mm: Array,
    half_size_mm: Array,
    rng: np.random.Generator,
) -> Array:
    """(F, 2, 3) wand marker positions, mm, of one of :data:`TRAJECTORIES` (at 120 Hz).

    Raises:
        ConfigError: unknown kind.
    """
    if kind == 'tumble':
        return wand_trajectory(n_frames, length_mm, center_mm, half_size_mm, rng)
    if kind == 'center':
        return wand_trajectory(n_frames, length_mm, center_mm, 0.5 * half_size_mm, rng)
    if kind == 'slab':
        c = center_mm - np.array([0.0, 0.0, 2.0 / 3.0 * half_size_mm[2]])
        h = half_size_mm * np.array([1.0, 1.0, 1.0 / 3.0])
        return wand_trajectory(n_frames, length_mm, c, h, rng)
    t = np.linspace(0.0, 1.0, n_frames)
    if kind == 'sweep':
        lanes = 6
        s = t * lanes
        lane = np.minimum(np.floor(s), lanes - 1)
        frac = s - lane
        x = np.where(lane % 2 == 0, 2.0 * frac - 1.0, 1.0 - 2.0 * frac)
        y = 2.0 * (lane + 0.5) / lanes - 1.0 + 0.05 * np.sin(2 * np.pi * 3.0 * s)
        z = np.array([-0.6, 0.0, 0.6])[(lane // 2).astype(int) % 3] + 0.1 * np.sin(
            2 * np.pi * 5.0 * s
        )
        pos = np.column_stack([x, y, z])
    elif kind == 'spiral':
        turns = 5.0 + rng.uniform(0.0, 2.0)
        a = 2 * np.pi * turns * t + rng.uniform(0.0, 2 * np.pi)
        r = 0.55 + 0.4 * np.sin(2 * np.pi * 1.5 * t)
        pos = np.column_stack([r * np.cos(a), r * np.sin(a), 2.0 * t - 1.0])
    else:
        raise ConfigError(f'trajectory: unknown {kind!r}; choose one of {list(TRAJECTORIES)}')
    center = center_mm[None, :] + 0.95 * pos * half_size_mm[None, :]
    k = 3
    f = rng.uniform(0.2, 0.6, (3, k)) * n_frames / 120.0
    ph = rng.uniform(0.0, 2 * np.pi, (3, k))
    d = np.einsum('akt->ta', np.sin(2 * np.pi * f[:, :, None] * t + ph[:, :, None]))
    d = d + rng.normal(0.0, 1e-3, d.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    half = 0.5 * length_mm * d
    return np.stack([center - half, center + half], axis=1)


def _bumped(rig: Rig, c: int, *, mm: float, deg: float, rng: np.random.Generator) -> Rig:
    """``rig`` with camera ``c`` moved sideways by ``mm`` (perpendicular to its optical
    axis, random direction) or turned by ``deg`` about a random axis."""
    cam = rig.cameras[c]
    R, t = cam.R_cw, cam.t_cw_mm
    if mm:
        a = rng.uniform(0.0, 2 * np.pi)
        shift_c = np.array([np.cos(a), np.sin(a), 0.0]) * mm  # camera x-y: sideways
        # centre moves by R^T shift_c; t = -R C
        t = t - shift_c
    if deg:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        dR = rotation_from_rvec(axis * np.deg2rad(deg))
        center = cam.center_w_mm
        R = dR @ R
        t = -R @ center
    return rig.replace_camera(cam.replace(R_cw=R, t_cw_mm=t))


def _shift_frames(take: SimTake, offset: int) -> SimTake:
    o = take.observations
    obs = Observations(o.camera_names, o.frame + offset, o.cam_idx, o.uv_px, o.label)
    return replace(take, observations=obs)


def _scaled_object(obj: StaticObject, s: float) -> StaticObject:
    wand = None if obj.wand_length_mm is None else obj.wand_length_mm * s
    return replace(obj, markers_w_mm=obj.markers_w_mm * s, wand_length_mm=wand)


# Long: each fault of the bench is a branch of one scenario builder; lab code, not the product.
def simulate_scenario(scenario: Scenario, rng: np.random.Generator) -> SimSession:
    """Simulate the static frame, the wand take and the validation takes of ``scenario``.

    The session's ``config.static_object`` stays the frame's *definition* (what the
    calibration is given); with ``frame_scale`` the physical frame differs from it. The
    wand take's ``wand_length_mm`` is the length the calibration is given (with
    ``wand_error`` the waved wand differs); ``points_w_mm`` holds the wand's two markers
    first, then the frame's markers that stay in view.
    """
    cfg = scenario.sim
    obj = cfg.static_object
    fault, amount = scenario.fault, scenario.amount
    rig = make_rig(cfg.preset, rng, distortion=cfg.distortion, skew=cfg.skew)
    c_bad = scenario.camera % len(rig)
    physical = _scaled_object(obj, 1.0 + amount) if fault == 'frame_scale' else obj
    given_len = obj.wand_length_mm if obj.wand_length_mm is not None else PAPER_WAND_LENGTH_MM
    waved_len = given_len * (1.0 + amount) if fault in ('wand_error', 'frame_scale') else given_len
    center, half = capture_volume(cfg.preset)
    rest = np.ones(obj.n_markers, dtype=bool)
    if obj.axes:
        rest[list(obj.axes[-1])] = False  # the Z axis is the wand
    frame_rest = physical.markers_w_mm[rest]
    if fault == 'frame_moved_mm':
        a = rng.uniform(0.0, 2 * np.pi)
        frame_rest = frame_rest + amount * np.array([np.cos(a), np.sin(a), 0.0])

    def take(name: str, rig_: Rig, pts: Array, dropout: float, length: float | None) -> SimTake:
        return observe(
            rig_,
            pts,
            rng,
            name=name,
            noise_px=cfg.noise_px,
            dropout=dropout,
            ghost_rate=cfg.ghost_rate,
            wand_length_mm=length,
        )

    rest_rng = rng.spawn(1)[0]  # the frame's blobs do not change the wand's random draws

    def with_rest(wand_take: SimTake, rigs: tuple[tuple[Rig, int, int], ...]) -> SimTake:
        """``wand_take`` plus the frame's remaining markers seen by ``rigs`` (rig, first
        frame, end frame)."""
        if not scenario.frame_in_wand_take:
            return wand_take
        parts = [wand_take]
        for rig_, lo, hi in rigs:
            fr = np.repeat(frame_rest[None], hi - lo, axis=0)
            t = observe(
                rig_,
                fr,
                rest_rng,
                name=wand_take.name,
                noise_px=cfg.noise_px,
                dropout=0.0,
                ghost_rate=0.0,
                merge=False,
            )
            parts.append(replace(_shift_frames(t, lo), truth_marker=t.truth_marker + 2))
        n = wand_take.points_w_mm.shape[0]
        pts = np.concatenate(
            [wand_take.points_w_mm, np.repeat(frame_rest[None], n, axis=0)], axis=1
        )
        return SimTake(
            name=wand_take.name,
            observations=Observations.concatenate([p.observations for p in parts]),
            truth_marker=np.concatenate([p.truth_marker for p in parts]),
            size_px=np.concatenate([p.size_px for p in parts]),
            points_w_mm=pts,
            wand_length_mm=wand_take.wand_length_mm,
        )

    static_pts = np.repeat(physical.markers_w_mm[None], cfg.static_frames, axis=0)
    static = take('static', rig, static_pts, 0.0, None)
    k = cfg.wand_stride
    wand_pts = trajectory(scenario.trajectory, cfg.wand_frames * k, waved_len, center, half, rng)
    wand_pts = wand_pts[::k]
    n_wand = wand_pts.shape[0]
    rigs: tuple[tuple[Rig, int, int], ...] = ((rig, 0, n_wand),)
    if fault in ('bump_mm', 'bump_deg'):
        mid = wand_pts.shape[0] // 2
        moved = _bumped(
            rig,
            c_bad,
            mm=amount if fault == 'bump_mm' else 0.0,
            deg=amount if fault == 'bump_deg' else 0.0,
            rng=rng,
        )
        a = take('wand', rig, wand_pts[:mid], cfg.dropout, given_len)
        b = _shift_frames(take('wand', moved, wand_pts[mid:], cfg.dropout, given_len), mid)
        wand = SimTake(
            name='wand',
            observations=Observations.concatenate([a.observations, b.observations]),
            truth_marker=np.concatenate([a.truth_marker, b.truth_marker]),
            size_px=np.concatenate([a.size_px, b.size_px]),
            points_w_mm=wand_pts,
            wand_length_mm=given_len,
        )
        rigs = ((rig, 0, mid), (moved, mid, n_wand))
    else:
        wand = take('wand', rig, wand_pts, cfg.dropout, given_len)
    wand = with_rest(wand, rigs)
    if fault == 'swap_share':
        wand = _swap_cameras(wand, c_bad, (c_bad + 1) % len(rig), amount, rng)
    elif fault == 'starve':
        wand = _starve(wand, c_bad, int(amount), rng)
    vals = []
    for length in cfg.validation_lengths():
        pts = trajectory(scenario.trajectory, cfg.validation_frames, length, center, half, rng)
        val = take(f'val{length:g}', rig, pts, cfg.dropout, length)
        vals.append(with_rest(val, ((rig, 0, pts.shape[0]),)))
    return SimSession(config=cfg, rig=rig, static=static, wand=wand, validation=tuple(vals))


def _swap_cameras(
    take: SimTake, a: int, b: int, share: float, rng: np.random.Generator
) -> SimTake:
    """In ``share`` of the frames, camera ``a``'s blobs are reported as ``b``'s and back."""
    o = take.observations
    frames = np.unique(o.frame)
    n = int(round(share * frames.size))
    bad = rng.choice(frames, size=n, replace=False)
    rows = np.isin(o.frame, bad)
    cam = o.cam_idx.copy()
    cam[rows & (o.cam_idx == a)] = b
    cam[rows & (o.cam_idx == b)] = a
    obs = Observations(o.camera_names, o.frame, cam, o.uv_px, o.label)
    return replace(take, observations=obs)


def _starve(take: SimTake, c: int, samples: int, rng: np.random.Generator) -> SimTake:
    """Camera ``c`` keeps its wand blobs in only enough frames for ``samples`` samples
    (its blobs of the other frames are gone: occluded)."""
    o = take.observations
    mine = (o.cam_idx == c) & (take.truth_marker >= 0) & (take.truth_marker < 2)
    frames = np.unique(o.frame[mine])
    keep = rng.choice(frames, size=min(frames.size, max(samples // 2, 1)), replace=False)
    drop = mine & ~np.isin(o.frame, keep)
    return replace(
        take,
        observations=o.take(~drop),
        truth_marker=take.truth_marker[~drop],
        size_px=take.size_px[~drop],
    )
