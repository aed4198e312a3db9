"""How far each camera moved between two calibrations (``mocap-calib history --compare``).

Two measures per camera:

* **absolute**: the change of the camera's centre (mm) and orientation (deg) in the
  two calibrations' world frames. Meaningful when both share the world frame (a
  ``refine`` keeps it; so does a full calibration with the three-axis frame put back in
  the same place).
* **relative**: the same after removing the motion common to the rig, i.e. a change of
  the world frame (the frame placed elsewhere). The common motion is the rigid transform
  that best maps the second rig's camera poses onto the first's, fitted robustly: every
  triple of cameras proposes a transform (Kabsch / Umeyama without scale on the camera
  centres and points one metre along each camera axis), the one under which most cameras
  agree within the tolerances wins, and it is refitted on those cameras. A bumped camera
  is then one that disagrees, whatever happened to the world frame. It needs three
  cameras in common; with fewer, only the absolute measure exists.

A camera has *moved* when its relative (else absolute) centre shift or rotation exceeds
the tolerance.

Each rig is in its calibration's unit (``calibration.yaml``'s ``units``: mm, cm, m, in);
both are converted to mm first (:data:`~mocap_calib.core.units.LENGTH_UNITS_MM`), so the
shifts and the tolerance are millimetres whatever the units, and a rig in m compares with
one in mm.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array, Camera, Rig, rvec_from_rotation
from mocap_calib.core.units import LENGTH_UNITS_MM

__all__ = [
    'CameraMotion',
    'RigComparison',
    'compare_rigs',
    'rig_in_mm',
    'rigid_fit',
    'rotation_angle_deg',
]

_AXIS_MM = 1000.0  # length of the axis points used in the alignment
_MAX_TRIPLES = 2000


@dataclass(frozen=True, slots=True)
class CameraMotion:
    """The change of one camera from calibration A to calibration B.

    Attributes:
        name: camera name.
        shift_mm: distance between the camera centres in the two world frames, mm.
        rotation_deg: angle of the rotation between the two orientations, deg.
        relative_shift_mm: the centre shift after removing the common motion, mm (NaN
            when it could not be estimated).
        relative_rotation_deg: the rotation after removing the common motion, deg (NaN
            likewise).
        focal_change_px: change of the mean focal length ``(fx + fy) / 2``, px (B - A).
        principal_shift_px: distance between the principal points, px.
        moved: beyond the tolerances (relative measure when known, else absolute).
    """

    name: str
    shift_mm: float
    rotation_deg: float
    relative_shift_mm: float
    relative_rotation_deg: float
    focal_change_px: float
    principal_shift_px: float
    moved: bool


@dataclass(frozen=True, slots=True)
class RigComparison:
    """Per-camera motion between two calibrations of (mostly) the same cameras.

    Attributes:
        cameras: cameras present in both, in the order of A.
        only_in_a: cameras of A missing from B.
        only_in_b: cameras of B missing from A.
        common_rotation_deg: rotation of the common motion (world-frame change), deg;
            NaN without an alignment.
        common_shift_mm: how far the common motion moves the rig's centroid, mm; NaN
            without an alignment.
        aligned_on: cameras the common motion was fitted to (those that agree).
        tol_mm: centre-shift tolerance, mm.
        tol_deg: rotation tolerance, deg.
    """

    cameras: tuple[CameraMotion, ...]
    only_in_a: tuple[str, ...]
    only_in_b: tuple[str, ...]
    common_rotation_deg: float
    common_shift_mm: float
    aligned_on: tuple[str, ...]
    tol_mm: float
    tol_deg: float

    @property
    def moved(self) -> tuple[str, ...]:
        """Names of the cameras that moved beyond the tolerances."""
        return tuple(c.name for c in self.cameras if c.moved)


def rotation_angle_deg(R: Array) -> float:
    """Angle of a rotation matrix (3, 3), deg (accurate for small angles too)."""
    return float(np.degrees(np.linalg.norm(rvec_from_rotation(R))))


def rigid_fit(src: Array, dst: Array) -> tuple[Array, Array]:
    """Least-squares rigid transform ``dst ~ R src + t`` (Kabsch; Umeyama 1991, no scale).

    Args:
        src: (N, 3) points, N >= 3 not collinear.
        dst: (N, 3) corresponding points.

    Returns:
        ``R`` (3, 3) proper rotation and ``t`` (3,).
    """
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    H = (src - mu_s).T @ (dst - mu_d)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0)])
    R = Vt.T @ D @ U.T
    return np.asarray(R), np.asarray(mu_d - R @ mu_s)


def _pose_points(cam: Camera) -> Array:
    """(4, 3) the camera centre and points one metre along its x, y, z axes (world)."""
    c = cam.center_w_mm
    return np.vstack([c, c + _AXIS_MM * cam.R_cw])


def _relative(a: Camera, b: Camera, R: Array, t: Array) -> tuple[float, float]:
    """Centre shift (mm) and rotation (deg) of B's camera mapped into A's world by (R, t)."""
    c_b = R @ b.center_w_mm + t
    R_b = b.R_cw @ R.T
    return float(np.linalg.norm(c_b - a.center_w_mm)), rotation_angle_deg(R_b @ a.R_cw.T)


def rig_in_mm(rig: Rig, unit: str, *, what: str = 'rig') -> Rig:
    """``rig`` (lengths in ``unit``) with its translations in mm.

    Raises:
        ConfigError: a unit that is not one of :data:`LENGTH_UNITS_MM`, naming ``what``.
    """
    unit_mm = LENGTH_UNITS_MM.get(unit)
    if unit_mm is None:
        raise ConfigError(
            f'{what}: unknown length unit {unit!r} (one of {", ".join(LENGTH_UNITS_MM)})'
        )
    if unit_mm == 1.0:
        return rig
    return Rig(tuple(c.replace(t_cw_mm=np.asarray(c.t_cw_mm) * unit_mm) for c in rig.cameras))


def compare_rigs(
    a: Rig,
    b: Rig,
    *,
    tol_mm: float = 1.0,
    tol_deg: float = 0.1,
    rng: np.random.Generator | None = None,
    unit_a: str = 'mm',
    unit_b: str = 'mm',
) -> RigComparison:
    """Compare calibration B with calibration A camera by camera (matched by name).

    Args:
        a: the earlier (reference) calibration, lengths in ``unit_a``.
        b: the later one, lengths in ``unit_b``.
        tol_mm: centre shift beyond which a camera counts as moved, mm (whatever the
            rigs' units: they are compared in mm).
        tol_deg: rotation beyond which a camera counts as moved, deg.
        rng: picks the camera triples tried when there are more than 2000 (None: a fixed
            seed, so the result is deterministic).
        unit_a, unit_b: the rigs' length units (``calibration.yaml``'s ``units``).

    Returns:
        The comparison, every length in mm.

    Raises:
        ConfigError: tolerances not positive, an unknown unit, or no camera in common.
    """
    if not (tol_mm > 0 and tol_deg > 0):
        raise ConfigError(f'tolerances must be > 0, got {tol_mm} mm and {tol_deg} deg')
    a = rig_in_mm(a, unit_a, what='calibration A')
    b = rig_in_mm(b, unit_b, what='calibration B')
    names_b = set(b.names)
    common = [n for n in a.names if n in names_b]
    if not common:
        raise ConfigError(f'no camera in common: {list(a.names)} and {list(b.names)}')
    cams_a = [a.cameras[a.index(n)] for n in common]
    cams_b = [b.cameras[b.index(n)] for n in common]
    alignment = _robust_alignment(cams_a, cams_b, tol_mm, tol_deg, rng)
    motions = []
    for ca, cb in zip(cams_a, cams_b, strict=True):
        shift = float(np.linalg.norm(cb.center_w_mm - ca.center_w_mm))
        rot = rotation_angle_deg(cb.R_cw @ ca.R_cw.T)
        if alignment is not None:
            rel_shift, rel_rot = _relative(ca, cb, alignment[0], alignment[1])
            moved = rel_shift > tol_mm or rel_rot > tol_deg
        else:
            rel_shift = rel_rot = math.nan
            moved = shift > tol_mm or rot > tol_deg
        f_a = 0.5 * (ca.K[0, 0] + ca.K[1, 1])
        f_b = 0.5 * (cb.K[0, 0] + cb.K[1, 1])
        pp = float(np.linalg.norm(cb.K[:2, 2] - ca.K[:2, 2]))
        motions.append(
            CameraMotion(ca.name, shift, rot, rel_shift, rel_rot, float(f_b - f_a), pp, moved)
        )
    if alignment is not None:
        R, t, inliers = alignment
        centroid = np.mean([c.center_w_mm for c in cams_b], axis=0)
        common_rot = rotation_angle_deg(R)
        common_shift = float(np.linalg.norm(R @ centroid + t - centroid))
        aligned = tuple(common[i] for i in inliers)
    else:
        common_rot = common_shift = math.nan
        aligned = ()
    return RigComparison(
        cameras=tuple(motions),
        only_in_a=tuple(n for n in a.names if n not in names_b),
        only_in_b=tuple(n for n in b.names if n not in set(a.names)),
        common_rotation_deg=common_rot,
        common_shift_mm=common_shift,
        aligned_on=aligned,
        tol_mm=tol_mm,
        tol_deg=tol_deg,
    )


def _robust_alignment(
    cams_a: list[Camera],
    cams_b: list[Camera],
    tol_mm: float,
    tol_deg: float,
    rng: np.random.Generator | None,
) -> tuple[Array, Array, tuple[int, ...]] | None:
    """(R, t, inlier indices) mapping B's world into A's, or None with < 3 cameras."""
    n = len(cams_a)
    if n < 3:
        return None
    pts_a = [_pose_points(c) for c in cams_a]
    pts_b = [_pose_points(c) for c in cams_b]
    triples: list[tuple[int, ...]] = list(itertools.combinations(range(n), 3))
    if len(triples) > _MAX_TRIPLES:
        gen = rng if rng is not None else np.random.default_rng(0)
        pick = gen.choice(len(triples), size=_MAX_TRIPLES, replace=False)
        triples = [triples[int(i)] for i in np.sort(pick)]

    def score(R: Array, t: Array) -> tuple[tuple[int, ...], float]:
        inl: list[int] = []
        cost = 0.0
        for i in range(n):
            s, r = _relative(cams_a[i], cams_b[i], R, t)
            if s <= tol_mm and r <= tol_deg:
                inl.append(i)
            cost += min(s / tol_mm, 10.0) + min(r / tol_deg, 10.0)
        return tuple(inl), cost

    best_key: tuple[int, float] = (-1, 0.0)
    R, t = np.eye(3), np.zeros(3)
    for tri in triples:
        R_k, t_k = rigid_fit(np.vstack([pts_b[i] for i in tri]),
                             np.vstack([pts_a[i] for i in tri]))  # fmt: skip
        inl, cost = score(R_k, t_k)
        if (len(inl), -cost) > best_key:
            best_key, R, t = (len(inl), -cost), R_k, t_k
    inliers, _ = score(R, t)
    if len(inliers) >= 3:
        R, t = rigid_fit(np.vstack([pts_b[i] for i in inliers]),
                         np.vstack([pts_a[i] for i in inliers]))  # fmt: skip
        inliers, _ = score(R, t)
    return R, t, inliers
