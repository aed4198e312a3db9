"""Two-view geometry for blob matching: fundamental matrices, epipolar distance, eq. 9 cost.

Paper section 2.3.1, eq. 7-9. Every function here works on *ideal* pixels: observed
centroids are first undistorted to normalised coordinates and mapped back through ``K``
(:meth:`Camera.undistort_pixels`), and the fundamental matrix is built from the linear
projections ``K [R | t]``. Lens distortion bends epipolar lines in raw pixels; in ideal
pixels they are straight and the distances below are true point-line distances in the
pixel units of each camera.

Also here: :class:`RigGeometry`, the per-rig constants that the matcher's vectorised
core reads (stacked rotations, intrinsics, the fundamental matrix of every camera pair),
and :func:`assign_gated`, the Hungarian assignment with a gate that every matching stage
uses.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, TypeAlias

import numpy as np
import numpy.typing as npt

from mocap_calib.core.errors import ConfigError, ObservationError
from mocap_calib.core.geometry.camera import (
    Array,
    Camera,
    Rig,
    distort_normalized,
    undistort_normalized,
)

__all__ = [
    'ImageTerm',
    'IMAGE_TERMS',
    'RigGeometry',
    'fundamental_from_projections',
    'fundamental_matrices',
    'epipolar_distance_px',
    'image_distance_px',
    'pair_cost_px',
    'assign_gated',
    'match_pair',
]

#: :meth:`RigGeometry.undistort` and :func:`assign_gated` by the compiled :mod:`.kernels`
#: unless ``MOCAP_CALIB_NUMBA=0`` (the same results to the last bit; benchmarks switch it;
#: the assignment is then scipy's).
COMPILED: bool = os.environ.get('MOCAP_CALIB_NUMBA', '1') != '0'

IntArray: TypeAlias = npt.NDArray[np.int64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]

ImageTerm: TypeAlias = Literal['none', 'raw', 'centered']
IMAGE_TERMS: tuple[ImageTerm, ...] = ('none', 'raw', 'centered')
"""Forms of the image-distance term of eq. 9 (see :func:`image_distance_px`)."""


def fundamental_from_projections(P1: Array, P2: Array) -> Array:
    """Fundamental matrix of two linear cameras from their projections (paper eq. 7).

    Each element is a 4x4 determinant of rows of ``P1`` and ``P2`` (Hartley & Zisserman,
    *Multiple View Geometry*, 2nd ed., eq. 17.3): with ``~a^i`` the 2x4 matrix ``P1``
    without row ``i`` and ``~b^j`` likewise for ``P2``,
    ``F[j, i] = (-1)^(i + j) det [~a^i; ~b^j]``. The result is scaled to unit Frobenius
    norm (the epipolar distance is scale invariant).

    Args:
        P1: (3, 4) projection of the first camera (``x1 ~ P1 X``).
        P2: (3, 4) projection of the second camera.

    Returns:
        (3, 3) ``F`` with ``x2^T F x1 = 0`` for homogeneous images of any world point.

    Raises:
        ConfigError: the two projections share their centre (F is zero).
    """
    P = np.array([P1, P2], dtype=np.float64)
    F, shared = _pair_matrices(P, np.array([0]), np.array([1]))
    if shared[0]:
        raise ConfigError('fundamental matrix is zero: the two cameras share their centre')
    pair: Array = F[0]
    return pair


def fundamental_matrices(cameras: Sequence[Camera]) -> Array:
    """Fundamental matrix of every ordered camera pair, in ideal pixels (paper eq. 7).

    Built from each camera's linear projection ``K [R | t]``, i.e. for undistorted
    observations; apply it to :meth:`Camera.undistort_pixels` of the blobs. Each pair's
    is :func:`fundamental_from_projections`'s, all pairs in one batch
    (:func:`_pair_matrices`).

    Args:
        cameras: C cameras.

    Returns:
        (C, C, 3, 3) ``F[a, b]`` mapping a point in camera a to its epipolar line in b;
        ``F[a, a] = 0``.
    """
    c_count = len(cameras)
    out = np.zeros((c_count, c_count, 3, 3))
    if c_count < 2:
        return out
    P = np.array([c.projection for c in cameras], dtype=np.float64)  # (C, 3, 4)
    pa, pb = np.triu_indices(c_count, 1)  # pairs (a < b) in the order a, then b
    F, shared = _pair_matrices(P, pa, pb)
    if shared.any():
        k = int(np.argmax(shared))
        raise ConfigError(
            f'cameras {cameras[pa[k]].name!r} and {cameras[pb[k]].name!r}: fundamental '
            'matrix is zero: the two cameras share their centre'
        )
    out[pa, pb] = F
    out[pb, pa] = np.swapaxes(F, 1, 2)
    return out


def _pair_matrices(P: Array, pa: IntArray, pb: IntArray) -> tuple[Array, BoolArray]:
    """The unit-norm fundamental matrices of the projection pairs ``(P[pa[k]], P[pb[k]])``
    (:func:`fundamental_from_projections`) and which pairs share their centre.

    One batched ``np.linalg.det`` over every pair's nine 4x4 determinants (the same LU of
    each as one at a time) and one batched SVD for the cameras' centres (each camera's
    once, not once per pair).

    Args:
        P: (C, 3, 4) projections.
        pa, pb: (n,) camera indices of the pairs' first and second camera.

    Returns:
        (n, 3, 3) F (a shared-centre pair's is not scaled: it is zero), (n,) shared.
    """
    rest = P[:, _OTHER_ROWS]  # (C, 3 (row left out), 2, 4)
    n = pa.size
    M = np.concatenate(
        [
            np.broadcast_to(rest[pa][:, :, None], (n, 3, 3, 2, 4)),
            np.broadcast_to(rest[pb][:, None, :], (n, 3, 3, 2, 4)),
        ],
        axis=3,
    )  # (n, 3 (i), 3 (j), 4, 4): [P_a without row i; P_b without row j]
    F_all = np.swapaxes(_COFACTOR_SIGN * np.linalg.det(M), 1, 2)  # F[j, i]
    h_all = np.linalg.svd(P)[2][:, -1]  # (C, 4) the cameras' homogeneous centres
    centres = [
        h[:3] / h[3] if abs(h[3]) > 1e-12 * np.linalg.norm(h) else h[:3] * 1e12 for h in h_all
    ]
    shared = np.zeros(n, dtype=bool)
    for k, (a, b) in enumerate(zip(pa.tolist(), pb.tolist(), strict=True)):
        gap = float(np.linalg.norm(centres[a] - centres[b]))
        shared[k] = not gap > 1e-9 * (1.0 + float(np.linalg.norm(centres[a])))
        if not shared[k]:
            F_all[k] /= float(np.linalg.norm(F_all[k]))
    return F_all, shared


_OTHER_ROWS = np.array([[1, 2], [0, 2], [0, 1]])
"""Row ``i`` of this table: the rows of a (3, 4) projection without row ``i``."""

_COFACTOR_SIGN = np.array([[1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, -1.0, 1.0]])
"""``(-1)^(i + j)``."""


def _homogeneous(uv: Array) -> Array:
    return np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)


def epipolar_distance_px(F: Array, uv1_px: Array, uv2_px: Array) -> Array:
    """Symmetric epipolar distance of every point pair, ideal px (paper eq. 8).

    The paper divides the algebraic residual ``|x2^T F x1|`` by a norm of the epipolar
    line; we use the exact point-line distances in both images and average them:
    ``d = (|x2^T F x1| / ||(F x1)_{1,2}|| + |x2^T F x1| / ||(F^T x2)_{1,2}||) / 2``, which
    is symmetric in the two cameras and in pixels of each.

    Args:
        F: (3, 3) with ``x2^T F x1 = 0`` (:func:`fundamental_matrices` ``[cam1, cam2]``).
        uv1_px: (N1, 2) ideal (undistorted) pixels in camera 1.
        uv2_px: (N2, 2) ideal pixels in camera 2.

    Returns:
        (N1, N2) distances, px (``inf`` where a point sits on the epipole).
    """
    x1 = _homogeneous(np.asarray(uv1_px, dtype=np.float64).reshape(-1, 2))
    x2 = _homogeneous(np.asarray(uv2_px, dtype=np.float64).reshape(-1, 2))
    l2 = x1 @ F.T  # (N1, 3): lines in image 2
    l1 = x2 @ F  # (N2, 3): lines in image 1
    r = np.abs(l2 @ x2.T)  # (N1, N2) = |x2^T F x1|
    n2 = np.hypot(l2[:, 0], l2[:, 1])
    n1 = np.hypot(l1[:, 0], l1[:, 1])
    with np.errstate(divide='ignore', invalid='ignore'):
        d = 0.5 * (r / n2[:, None] + r / n1[None, :])
    return np.asarray(np.where(np.isfinite(d), d, np.inf))


def image_distance_px(uv1_px: Array, uv2_px: Array, term: ImageTerm) -> Array:
    """The image-distance term of eq. 9 between two cameras' points, px.

    The paper adds ``||(u_i, v_i) - (u_j, v_j)||``, the raw distance between a point in
    one camera and a point in another. Between two different cameras that distance is
    mostly the pair's disparity (their relative pose and the depth), the same order of
    magnitude for right and wrong partners, so it carries little information and can
    swamp the epipolar term. The forms offered:

    * ``'none'``: 0 (the cost is the epipolar distance alone);
    * ``'raw'``: the paper's literal term;
    * ``'centered'``: the distance after subtracting each camera's blob centroid, i.e.
      it compares where a blob sits *relative to the other blobs of its view*. For
      neighbouring cameras with similar orientation (the paper's four cameras on one
      stand) the markers keep their layout across views, and this term separates two
      markers lying on one epipolar line, where eq. 8 cannot. For cameras facing each
      other it means nothing: give it zero weight there.

    Args:
        uv1_px: (N1, 2) ideal pixels of camera 1.
        uv2_px: (N2, 2) ideal pixels of camera 2.
        term: one of :data:`IMAGE_TERMS`.

    Returns:
        (N1, N2) distances, px.

    Raises:
        ConfigError: unknown ``term``.
    """
    a = np.asarray(uv1_px, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(uv2_px, dtype=np.float64).reshape(-1, 2)
    if term == 'none':
        return np.zeros((a.shape[0], b.shape[0]))
    if term == 'centered':
        if a.shape[0]:
            a = a - a.mean(axis=0)
        if b.shape[0]:
            b = b - b.mean(axis=0)
    elif term != 'raw':
        raise ConfigError(f'image_term: unknown {term!r}; choose one of {list(IMAGE_TERMS)}')
    diff = a[:, None, :] - b[None, :, :]
    return np.asarray(np.hypot(diff[..., 0], diff[..., 1]))


def pair_cost_px(
    F: Array,
    uv1_px: Array,
    uv2_px: Array,
    *,
    image_term: ImageTerm = 'none',
    image_weight: float = 0.0,
) -> tuple[Array, Array]:
    """The pairwise cost of eq. 9: epipolar distance plus weighted image distance.

    ``C_ij = d_ij + w * D_ij`` with ``d`` from :func:`epipolar_distance_px` (eq. 8) and
    ``D`` from :func:`image_distance_px`. The paper's form is ``image_term='raw'``,
    ``image_weight=1``.

    Args:
        F: (3, 3) fundamental matrix of the pair, ``x2^T F x1 = 0``.
        uv1_px: (N1, 2) ideal pixels of camera 1.
        uv2_px: (N2, 2) ideal pixels of camera 2.
        image_term: form of the image-distance term.
        image_weight: its weight ``w`` (>= 0).

    Returns:
        ``(cost, epipolar)``: both (N1, N2), px; gate on ``epipolar``, rank on ``cost``.
    """
    d = epipolar_distance_px(F, uv1_px, uv2_px)
    if image_weight == 0.0 or image_term == 'none':
        return d, d
    return d + image_weight * image_distance_px(uv1_px, uv2_px, image_term), d


def _linear_sum_assignment(cost: Array) -> tuple[IntArray, IntArray]:
    """Minimum-cost assignment of the smaller side of ``cost`` (N1, N2), rows ascending.

    The compiled :func:`~mocap_calib.core.geometry.kernels.assign_rows` (the same
    algorithm and tie-breaking as ``scipy.optimize.linear_sum_assignment``, whose import
    it spares), or scipy's with ``MOCAP_CALIB_NUMBA=0``.

    Raises:
        ObservationError: a cost is NaN or ``-inf``.
    """
    if not COMPILED:
        from scipy.optimize import linear_sum_assignment

        try:
            rows, cols = linear_sum_assignment(cost)
        except ValueError as exc:
            raise ObservationError(f'assignment of a {cost.shape} cost matrix: {exc}') from exc
        return rows.astype(np.int64), cols.astype(np.int64)
    from mocap_calib.core.geometry.kernels import assign_rows

    transposed = cost.shape[0] > cost.shape[1]
    m = np.ascontiguousarray(cost.T if transposed else cost)
    col4row = np.empty(m.shape[0], dtype=np.int64)
    if not assign_rows(m, col4row):
        raise ObservationError(f'assignment of a {cost.shape} cost matrix: a cost is NaN or -inf')
    if transposed:
        order = np.argsort(col4row)
        return col4row[order], order.astype(np.int64)
    return np.arange(m.shape[0], dtype=np.int64), col4row


def assign_gated(cost: Array, gate: float) -> tuple[IntArray, IntArray]:
    """Optimal one-to-one assignment (Hungarian algorithm) in which no pair exceeds a gate.

    Entries above the gate are clipped to the gate before solving, so leaving a row and a
    column unmatched costs exactly the gate: two mediocre pairs are taken over one good
    pair only if together they cost less than the good pair plus the gate. Pairs at or
    above the gate (and non-finite entries) are then dropped, so a point with no partner
    stays unmatched instead of being forced onto a wrong one.

    Args:
        cost: (N1, N2) assignment costs (``inf`` = forbidden).
        gate: largest admissible cost (> 0).

    Returns:
        ``(rows, cols)``: matched index pairs, ordered by row.
    """
    if not 0 < gate < math.inf:
        raise ConfigError(f'assignment gate must be finite and > 0, got {gate}')
    cost = np.asarray(cost, dtype=np.float64)
    if cost.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    clipped = np.where(cost < gate, cost, gate)
    rows, cols = _linear_sum_assignment(clipped)
    keep = cost[rows, cols] < gate
    return rows[keep].astype(np.int64), cols[keep].astype(np.int64)


def match_pair(
    F: Array,
    uv1_px: Array,
    uv2_px: Array,
    *,
    gate_px: float,
    image_term: ImageTerm = 'none',
    image_weight: float = 0.0,
) -> tuple[IntArray, IntArray]:
    """Match two cameras' blobs by the Hungarian algorithm on the eq. 9 cost, gated.

    A pair is admissible only when its epipolar distance (eq. 8) is below ``gate_px``.
    The assignment has the largest number of admissible pairs and, among those, the
    smallest total eq. 9 cost; a point without an admissible partner stays unmatched.

    Args:
        F: (3, 3) fundamental matrix of the pair, ``x2^T F x1 = 0``.
        uv1_px: (N1, 2) ideal pixels of camera 1.
        uv2_px: (N2, 2) ideal pixels of camera 2.
        gate_px: epipolar gate, px (> 0).
        image_term: form of the image-distance term of eq. 9.
        image_weight: its weight.

    Returns:
        ``(i1, i2)``: indices of matched points in camera 1 and camera 2.

    Raises:
        ObservationError: non-finite pixel coordinates.
    """
    uv1 = np.asarray(uv1_px, dtype=np.float64).reshape(-1, 2)
    uv2 = np.asarray(uv2_px, dtype=np.float64).reshape(-1, 2)
    if not (np.all(np.isfinite(uv1)) and np.all(np.isfinite(uv2))):
        raise ObservationError('match_pair: non-finite pixel coordinates')
    cost, d = pair_cost_px(F, uv1, uv2, image_term=image_term, image_weight=image_weight)
    big = np.inf
    cost = np.where(d < gate_px, cost, big)
    finite = np.isfinite(cost)
    if not np.any(finite):
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    # Leaving a point unmatched costs more than any augmenting path of admissible pairs
    # (at most min(N1, N2) of them), so the number of admissible pairs is maximal.
    top = float(cost[finite].max()) * (min(cost.shape) + 1) + 1.0
    return assign_gated(cost, top)


@dataclass(frozen=True, slots=True, eq=False)
class RigGeometry:
    """Per-rig constants of the matcher's vectorised core (computed once per rig).

    Attributes:
        cameras: the C cameras, rig order.
        R_cw: (C, 3, 3) world -> camera rotations.
        t_cw_mm: (C, 3) translations, mm.
        K: (C, 3, 3) intrinsics.
        focal_px: (C,) mean focal length ``(fx + fy) / 2``, px: converts normalised
            distances to (ideal) pixels.
        F: (C, C, 3, 3) fundamental matrices in ideal pixels (:func:`fundamental_matrices`).
        pair_a, pair_b: (P,) camera indices of every unordered pair, ``a < b``.
        size_px: (C, 2) image width and height, px.
        distorted: (C,) whether each camera has non-zero distortion coefficients.
        pair_incidence_a, pair_incidence_b: (P, C) one-hot of ``pair_a`` / ``pair_b``.
        dist: (C, 5) distortion coefficients.
    """

    cameras: tuple[Camera, ...]
    R_cw: Array
    t_cw_mm: Array
    K: Array
    focal_px: Array
    F: Array
    pair_a: IntArray
    pair_b: IntArray
    size_px: Array
    distorted: BoolArray
    pair_incidence_a: Array
    pair_incidence_b: Array
    dist: Array

    @classmethod
    def from_rig(cls, rig: Rig) -> RigGeometry:
        """Stack the rig's cameras and compute every pair's fundamental matrix.

        Raises:
            ConfigError: fewer than two cameras, or two cameras with the same centre.
        """
        cams = tuple(rig.cameras)
        if len(cams) < 2:
            raise ConfigError(f'matching needs >= 2 cameras, the rig has {len(cams)}')
        pa, pb = np.triu_indices(len(cams), k=1)
        arrays = [
            np.stack([c.R_cw for c in cams]),
            np.stack([c.t_cw_mm for c in cams]),
            np.stack([c.K for c in cams]),
            np.array([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in cams]),
            fundamental_matrices(cams),
            np.array([[c.width_px, c.height_px] for c in cams], dtype=np.float64),
        ]
        distorted = np.array([bool(np.any(c.dist != 0)) for c in cams])
        eye = np.eye(len(cams))
        inc_a = eye[pa]
        inc_b = eye[pb]
        dist = np.stack([c.dist for c in cams])
        for arr in (*arrays, distorted, inc_a, inc_b, dist):
            arr.setflags(write=False)
        R, t, K, f, F, size = arrays
        return cls(
            cams,
            R,
            t,
            K,
            f,
            F,
            pa.astype(np.int64),
            pb.astype(np.int64),
            size,
            distorted,
            inc_a,
            inc_b,
            dist,
        )

    @property
    def n_cameras(self) -> int:
        """C."""
        return len(self.cameras)

    def ideal_pixels(self, cam: IntArray, xy_n: Array) -> Array:
        """(N, 2) normalised coordinates of cameras ``cam`` (N,) -> ideal pixels ``K x``."""
        K = self.K[cam]
        u = K[:, 0, 0] * xy_n[:, 0] + K[:, 0, 1] * xy_n[:, 1] + K[:, 0, 2]
        v = K[:, 1, 1] * xy_n[:, 1] + K[:, 1, 2]
        return np.stack([u, v], axis=1)

    def undistort(self, cam: IntArray, uv_px: Array) -> Array:
        """(N, 2) observed pixels of cameras ``cam`` (N,) -> ideal normalised coordinates.

        Same as :meth:`Camera.undistort_to_normalized` row by row; ``K^-1`` is applied to
        all rows at once and the Newton inversion of the distortion runs only for the
        cameras that have distortion, all their rows in one pass.
        """
        K = self.K[cam]
        y = (uv_px[:, 1] - K[:, 1, 2]) / K[:, 1, 1]
        x = (uv_px[:, 0] - K[:, 0, 2] - K[:, 0, 1] * y) / K[:, 0, 0]
        xy = np.stack([x, y], axis=1)
        sel = self.distorted[cam]
        if np.any(sel):
            if COMPILED:
                from mocap_calib.core.geometry.kernels import undistort_points

                xy[sel] = undistort_points(xy[sel], self.dist[cam[sel]])
            else:
                xy[sel] = undistort_normalized(xy[sel], self.dist[cam[sel]])
        return xy

    def triangulate(
        self, xy_n: Array, mask: BoolArray, *, iterations: int = 1
    ) -> tuple[Array, BoolArray]:
        """Triangulate N points from ideal normalised views (paper eq. 6).

        Linear least squares on the inhomogeneous form of eq. 6
        (``(x r3 - r1) X = t1 - x t3``, ``(y r3 - r2) X = t2 - y t3`` per view), then
        ``iterations`` Gauss-Newton steps on the focal-weighted reprojection error.
        Equivalent to :func:`~mocap_calib.core.geometry.triangulate.triangulate_normalized` but
        reads the pre-stacked rig, so it costs little per call (the matcher calls it per
        frame).

        Args:
            xy_n: (N, C, 2) undistorted normalised coordinates.
            mask: (N, C) visibility.
            iterations: Gauss-Newton steps (0 = the linear solution).

        Returns:
            points_w_mm (N, 3) (0 where not valid) and valid (N,): seen by >= 2 cameras
            and in front of all of them.
        """
        R = self.R_cw
        t = self.t_cw_mm
        R01 = R[:, :2]  # (C, 2, 3)
        R2 = R[:, 2]  # (C, 3)
        # Rows (x r3 - r1, y r3 - r2) and right-hand sides, (N, C, 2, 3) and (N, C, 2).
        A = xy_n[..., :, None] * R2[:, None, :] - R01
        b = t[:, :2] - xy_n * t[:, 2:3]
        Aw = A * mask[:, :, None, None]
        M = np.einsum('ncki,nckj->nij', Aw, A)
        g = np.einsum('ncki,nck->ni', Aw, b)
        valid = np.count_nonzero(mask, axis=1) >= 2
        n = xy_n.shape[0]
        X = np.zeros((n, 3))
        if not np.any(valid):
            return X, valid
        Mv = M[valid]
        Mv += np.eye(3) * (1e-12 * np.trace(Mv, axis1=1, axis2=2))[:, None, None]
        Xv = np.linalg.solve(Mv, g[valid][:, :, None])[:, :, 0]
        wv = (mask[valid] * self.focal_px)[:, :, None]  # (n, C, 1)
        xv = xy_n[valid]
        Rflat = R.reshape(-1, 3).T
        for _ in range(iterations):
            pc = np.matmul(Xv, Rflat).reshape(-1, R.shape[0], 3) + t
            z = pc[:, :, 2:3]
            z = np.where(np.abs(z) < 1e-9, 1e-9, z)
            p = pc[:, :, :2] / z
            r = (p - xv) * wv
            J = (R01 - p[..., None] * R2[:, None, :]) * (wv / z)[..., None]  # (n, C, 2, 3)
            H = np.einsum('ncki,nckj->nij', J, J)
            gg = np.einsum('ncki,nck->ni', J, r)
            H += np.eye(3) * (1e-12 * np.trace(H, axis1=1, axis2=2))[:, None, None]
            Xv = Xv - np.linalg.solve(H, gg[:, :, None])[:, :, 0]
        pc = np.matmul(Xv, R.reshape(-1, 3).T).reshape(-1, R.shape[0], 3) + t
        front = np.all((pc[:, :, 2] > 0) | ~mask[valid], axis=1)
        finite = np.all(np.isfinite(Xv), axis=1)
        good = front & finite
        idx = np.flatnonzero(valid)
        valid[idx[~good]] = False
        X[idx[good]] = Xv[good]
        return X, valid

    def to_pixels(self, cam: IntArray, xy_n: Array) -> Array:
        """(N, 2) ideal normalised coordinates of cameras ``cam`` (N,) -> observed pixels.

        Applies each camera's distortion and ``K``: with the projection to normalised
        coordinates this equals :meth:`Camera.project`.
        """
        xy = np.asarray(xy_n, dtype=np.float64)
        if np.any(self.distorted[cam]):
            xy = distort_normalized(xy, self.dist[cam])
        K = self.K[cam]
        u = K[:, 0, 0] * xy[:, 0] + K[:, 0, 1] * xy[:, 1] + K[:, 0, 2]
        v = K[:, 1, 1] * xy[:, 1] + K[:, 1, 2]
        return np.stack([u, v], axis=1)

    def to_cameras(self, points_w_mm: Array) -> Array:
        """(..., 3) world points -> (..., C, 3) camera-frame points of every camera, mm."""
        X = np.asarray(points_w_mm, dtype=np.float64)
        return np.asarray(
            np.einsum('cij,...j->...ci', self.R_cw, X) + self.t_cw_mm, dtype=np.float64
        )
