"""A simulated static target of many known points (a stepped plate) seen by a few cameras.

For the static-target refinement (:mod:`mocap_calib.core.static.resection`): a rectangular grid
of points on a plate with steps in depth (a 3D object, as the DLT needs), cameras on an
arc in front of it at the distance where the target fills most of the image for the
chosen field of view, plumb_bob distortion of a realistic size, Gaussian centroid noise.
Observations carry labels (the point's index), as a ``label`` column of a real target's
CSV does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array, Camera, Rig
from mocap_calib.core.observations import Observations
from mocap_calib.core.static_object import StaticObject

__all__ = ['TargetSession', 'stepped_plate', 'simulate_static_target']


@dataclass(frozen=True, slots=True)
class TargetSession:
    """A simulated static-target capture.

    Attributes:
        target: the known points.
        truth: the true cameras (zero skew, with distortion).
        observations: labelled centroids of every frame (label = point index).
        image_size_px: (width, height) of every camera.
    """

    target: StaticObject
    truth: Rig
    observations: Observations
    image_size_px: tuple[int, int]


def stepped_plate(
    rows: int = 20,
    cols: int = 20,
    *,
    pitch_mm: float = 10.0,
    step_mm: float = 15.0,
    steps: int = 4,
) -> StaticObject:
    """A ``rows x cols`` grid on a plate whose column bands step ``step_mm`` in depth.

    Args:
        rows, cols: grid size (400 points by default).
        pitch_mm: grid spacing.
        step_mm: depth of each step; ``steps`` bands of columns.
        steps: number of depth levels (>= 2: a flat plate is coplanar).
    """
    if rows < 2 or cols < 2 or steps < 2 or cols < steps:
        raise ConfigError(
            f'stepped plate: need rows, cols >= 2 and 2 <= steps <= cols, got '
            f'{rows}x{cols}, {steps} steps'
        )
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing='ij')
    band = (c * steps) // cols
    pts = np.column_stack(
        [c.ravel() * pitch_mm, r.ravel() * pitch_mm, band.ravel() * step_mm]
    ).astype(np.float64)
    return StaticObject(name=f'stepped_plate_{rows}x{cols}', markers_w_mm=pts)


def _look_at(center: Array, target: Array, up: Array) -> tuple[Array, Array]:
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ center


def simulate_static_target(
    rng: np.random.Generator,
    *,
    target: StaticObject | None = None,
    cameras: int = 3,
    fov_deg: float = 11.0,
    image_size_px: tuple[int, int] = (1280, 1024),
    noise_px: float = 0.15,
    frames: int = 1,
    distortion: float = 1.0,
) -> TargetSession:
    """Cameras on an arc in front of a target, and their noisy labelled centroids.

    Args:
        rng: random source (camera jitter, principal point, distortion, noise).
        target: the points (default :func:`stepped_plate`, 400 points).
        cameras: number of cameras (on an arc of +-30 degrees).
        fov_deg: horizontal field of view.
        image_size_px: (width, height).
        noise_px: centroid noise per frame, px (Gaussian, per coordinate).
        frames: frames of the still target (the static stage averages them).
        distortion: scale of the plumb_bob coefficients (0 = ideal lenses; 1: k1 in
            [-0.25, -0.05], k2 in [0, 0.1], p1, p2 ~ 5e-4, more at a narrow field of view
            where the normalised radius is small).
    """
    obj = target if target is not None else stepped_plate()
    if not 1.0 <= fov_deg <= 120.0:
        raise ConfigError(f'fov_deg must be in [1, 120], got {fov_deg}')
    w, h = image_size_px
    pts = obj.markers_w_mm
    centre = pts.mean(axis=0)
    extent = float(np.max(np.ptp(pts[:, :2], axis=0)))
    f = (w / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    dist_mm = f * extent / (0.75 * h)
    r_max = 0.5 * np.hypot(w, h) / f  # normalised radius of the image corner
    cams = []
    for i, az in enumerate(np.linspace(-30.0, 30.0, cameras) if cameras > 1 else [0.0]):
        a = np.radians(az + rng.normal(0.0, 2.0))
        e = np.radians(rng.normal(0.0, 5.0))
        eye = centre + dist_mm * np.array([np.sin(a), np.sin(e), np.cos(a) * np.cos(e)])
        R, t = _look_at(eye, centre + rng.normal(0.0, 0.02 * extent, 3), np.array([0.0, 1.0, 0]))
        fx = f * (1.0 + rng.normal(0.0, 0.02))
        K = np.array(
            [
                [fx, 0.0, w / 2.0 + rng.normal(0.0, 15.0)],
                [0.0, fx * (1.0 + rng.normal(0.0, 0.002)), h / 2.0 + rng.normal(0.0, 15.0)],
                [0.0, 0.0, 1.0],
            ]
        )
        # coefficients sized so that the radial displacement at the corner is a few px
        k1 = distortion * rng.uniform(-0.25, -0.05) * min(1.0, 0.5 / r_max) ** 2
        k2 = distortion * rng.uniform(0.0, 0.1) * min(1.0, 0.5 / r_max) ** 4
        p = distortion * rng.normal(0.0, 5e-4, 2)
        cams.append(Camera(f'cam{i}', w, h, K, np.array([k1, k2, p[0], p[1], 0.0]), R, t))
    rig = Rig(tuple(cams))
    frame_l: list[npt.NDArray[np.int64]] = []
    cam_l: list[npt.NDArray[np.int64]] = []
    uv_l: list[Array] = []
    lab_l: list[npt.NDArray[np.int64]] = []
    for c, cam in enumerate(rig.cameras):
        uv = cam.project(pts)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        idx = np.flatnonzero(inside)
        for k in range(frames):
            noisy = uv[idx] + rng.normal(0.0, noise_px, (idx.size, 2))
            noisy = np.clip(noisy, 0.0, [w - 1, h - 1])
            frame_l.append(np.full(idx.size, k, dtype=np.int64))
            cam_l.append(np.full(idx.size, c, dtype=np.int64))
            uv_l.append(noisy)
            lab_l.append(idx.astype(np.int64))
    obs = Observations(
        rig.names,
        np.concatenate(frame_l),
        np.concatenate(cam_l),
        np.concatenate(uv_l),
        np.concatenate(lab_l),
    )
    return TargetSession(obj, rig, obs, (w, h))
