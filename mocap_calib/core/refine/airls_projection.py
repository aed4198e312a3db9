"""The paper's own AIRLS variant: refine the flattened 3x4 projection matrices (section 2.3.2).

Parameters are the C projection matrices, each scaled so that ``P[2, 3] = 1`` and
flattened row-major (12 per camera). Inside the residual every point is re-triangulated
by the linear DLT of eq. 6 through the current P's (raw pixels: a projection matrix has no
distortion), solved as the linear least-squares problem ``min sum_rows (a_3 . X + a_4)^2``
with rows ``a = u P_3 - P_1`` and ``a = v P_3 - P_2``. Its derivative with respect to P
follows from the normal equations ``N X = -b`` (implicit differentiation, exact):
``dX = -N^-1 sum_rows [da_3 rho + a_3 (da . X~)]`` with ``rho = a . X~``.

Terms: the static ones of eq. 10-14 on the re-triangulated frame markers (eq. 14 through
P) and the dynamic wand length of eq. 15 on the re-triangulated wand points. Bounds: the
initial entries +- ``bound`` (paper: 10; meaningful with the ``P[2, 3] = 1`` scaling,
where the fourth column holds pixel offsets). After AIRLS each P is decomposed by RQ
(eq. 3) into K, R, t; distortion stays zero (the variant cannot model it, which is why it
stops short of the noise floor on real lenses -- see ``refine(method='airls')``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.geometry.camera import Array, Rig
from mocap_calib.core.geometry.dlt import camera_from_projection
from mocap_calib.core.refine.airls import AIRLSConfig, AIRLSResult, airls
from mocap_calib.core.refine.lm import DenseSystem, NormalSystem
from mocap_calib.core.refine.parameters import BoolArray, CostProblem, CostTerms, IntArray
from mocap_calib.core.refine.projection import frame_geometry_terms

__all__ = [
    'ProjectionLayout',
    'projections_from_rig',
    'rig_from_projections',
    'projection_residuals',
    'projection_jacobian',
    'projection_layout',
    'triangulate_linear',
    'refine_projections',
]

_TERMS = CostTerms.STATIC | CostTerms.WAND_LENGTH


def projections_from_rig(rig: Rig) -> Array:
    """(C * 12,) flattened linear projections ``K [R | t]`` scaled to ``P[2, 3] = 1``."""
    Ps = rig.projections()
    scale = Ps[:, 2, 3]
    if np.any(np.abs(scale) < 1e-12):
        raise CalibrationError(
            'a camera has the world origin on its principal plane '
            '(P[2, 3] = 0); the P[2, 3] = 1 scaling is undefined'
        )
    return np.asarray((Ps / scale[:, None, None]).reshape(-1), dtype=np.float64)


def rig_from_projections(x: Array, template: Rig) -> Rig:
    """Cameras from flattened projections by RQ decomposition (eq. 3), distortion zero."""
    Ps = x.reshape(-1, 3, 4)
    cams = []
    for P, tmpl in zip(Ps, template.cameras, strict=True):
        cams.append(
            camera_from_projection(
                P, name=tmpl.name, width_px=tmpl.width_px, height_px=tmpl.height_px
            )
        )
    return Rig(tuple(cams))


def triangulate_linear(
    Ps: Array,
    cam_idx: IntArray,
    pt_idx: IntArray,
    uv_px: Array,
    n_points: int,
    *,
    with_jacobian: bool,
) -> tuple[Array, Array]:
    """Linear DLT triangulation (eq. 6) as least squares, with its exact Jacobian.

    Args:
        Ps: (C, 3, 4) projections.
        cam_idx, pt_idx: (N,) camera and point of each observation.
        uv_px: (N, 2) raw pixels.
        n_points: number of points.
        with_jacobian: also return dX/dP.

    Returns:
        X (n_points, 3) and dX/dP (n_points, 3, C, 12) (empty if not asked).
    """
    P = Ps[cam_idx]  # (N, 3, 4)
    alpha = np.zeros((cam_idx.size, 2, 3))
    alpha[:, 0, 0] = -1.0
    alpha[:, 0, 2] = uv_px[:, 0]
    alpha[:, 1, 1] = -1.0
    alpha[:, 1, 2] = uv_px[:, 1]
    a = np.einsum('nsr,nrk->nsk', alpha, P)  # (N, 2, 4): the two rows of eq. 6
    a3 = a[:, :, :3]
    NN = np.einsum('nsi,nsj->nij', a3, a3).reshape(-1, 9)
    bb = np.einsum('nsi,ns->ni', a3, a[:, :, 3])
    N = np.stack([np.bincount(pt_idx, NN[:, k], n_points) for k in range(9)], axis=1)
    b = np.stack([np.bincount(pt_idx, bb[:, k], n_points) for k in range(3)], axis=1)
    N = N.reshape(n_points, 3, 3)
    Ninv = np.linalg.inv(N)
    X = -np.einsum('nij,nj->ni', Ninv, b)
    if not with_jacobian:
        return X, np.zeros((0, 3, Ps.shape[0], 12))
    Xh = np.concatenate([X, np.ones((n_points, 1))], axis=1)[pt_idx]  # (N, 4)
    rho = np.einsum('nsk,nk->ns', a, Xh)  # (N, 2)
    T = np.einsum('nsi,nk->nsik', a3, Xh)  # (N, 2, 3, 4)
    T[:, :, [0, 1, 2], [0, 1, 2]] += rho[:, :, None]
    G = np.einsum('nsr,nsik->nirk', alpha, T).reshape(-1, 3, 12)
    dX = np.zeros((n_points, 3, Ps.shape[0], 12))
    dX[pt_idx, :, cam_idx, :] = -np.einsum('nij,njk->nik', Ninv[pt_idx], G)
    return X, dX


@dataclass(frozen=True, slots=True)
class ProjectionLayout:
    """Residual layout of the projection variant: term -> (slice, components per error)."""

    slices: dict[CostTerms, tuple[slice, int]]
    comp_to_error: IntArray
    is_dynamic: BoolArray


def projection_layout(problem: CostProblem) -> ProjectionLayout:
    """Layout of :func:`projection_residuals` for the static terms and the wand length."""
    used = int(np.count_nonzero(problem.marker_used))
    sizes = [
        (CostTerms.THREE_D, used, 3),
        (CostTerms.DISTANCE, problem.pair_idx.shape[0], 1),
        (CostTerms.ANGLE, problem.angle_idx.shape[0], 1),
        (CostTerms.STATIC_REPROJECTION, problem.s_cam_idx.size, 2),
        (CostTerms.WAND_LENGTH, problem.n_frames, 1),
    ]
    slices: dict[CostTerms, tuple[slice, int]] = {}
    comp: list[IntArray] = []
    dyn: list[BoolArray] = []
    start = 0
    err = 0
    for term, n, k in sizes:
        if term & problem.terms & _TERMS:
            slices[term] = (slice(start, start + n * k), k)
            comp.append(np.repeat(err + np.arange(n, dtype=np.int64), k))
            dyn.append(np.full(n, term is CostTerms.WAND_LENGTH))
            start += n * k
            err += n
    return ProjectionLayout(slices, np.concatenate(comp), np.concatenate(dyn))


def _evaluate(x: Array, problem: CostProblem, *, with_jacobian: bool) -> tuple[Array, Array]:
    Ps = x.reshape(-1, 3, 4)
    c_count = Ps.shape[0]
    n = 12 * c_count
    terms = problem.terms
    parts: list[Array] = []
    jrows: list[Array] = []
    if terms & CostTerms.STATIC:
        m = problem.markers_true_w_mm.shape[0]
        X, dX = triangulate_linear(
            Ps,
            problem.s_cam_idx,
            problem.s_pt_idx,
            problem.s_uv_px,
            m,
            with_jacobian=with_jacobian,
        )
        used = problem.marker_used
        dXf = dX.reshape(m, 3, n) if with_jacobian else dX
        frame_geometry_terms(X, dXf, used, problem, parts, jrows, with_jacobian)
        if terms & CostTerms.STATIC_REPROJECTION:
            cam, pt = problem.s_cam_idx, problem.s_pt_idx
            Xh = np.concatenate([X[pt], np.ones((pt.size, 1))], axis=1)
            P = Ps[cam]
            h = np.einsum('nrk,nk->nr', P, Xh)
            uv = h[:, :2] / h[:, 2:3]
            parts.append((uv - problem.s_uv_px).reshape(-1))
            if with_jacobian:
                s = pt.size
                w = h[:, 2]
                dX_pt = (P[:, :2, :3] - uv[:, :, None] * P[:, 2:3, :3]) / w[:, None, None]
                J = np.einsum('nki,nij->nkj', dX_pt, dXf[pt]).reshape(s, 2, c_count, 12)
                direct = np.zeros((s, 2, 12))
                direct[:, 0, 0:4] = Xh / w[:, None]
                direct[:, 1, 4:8] = Xh / w[:, None]
                direct[:, :, 8:12] = -uv[:, :, None] * Xh[:, None, :] / w[:, None, None]
                J[np.arange(s), :, cam, :] += direct
                jrows.append(J.reshape(2 * s, n))
    if terms & CostTerms.WAND_LENGTH:
        f_count = problem.n_frames
        Xw, dXw = triangulate_linear(
            Ps,
            problem.w_cam_idx,
            problem.w_pt_idx,
            problem.w_uv_px,
            2 * f_count,
            with_jacobian=with_jacobian,
        )
        d = Xw[1::2] - Xw[0::2]
        nd = np.linalg.norm(d, axis=1)
        parts.append(nd - problem.wand_length_mm)
        if with_jacobian:
            dXw = dXw.reshape(2 * f_count, 3, n)
            jrows.append(np.einsum('fi,fik->fk', d / nd[:, None], dXw[1::2] - dXw[0::2]))
    r = np.concatenate(parts)
    J = np.concatenate(jrows, axis=0) if with_jacobian else np.zeros((0, n))
    return r, J


def projection_residuals(x: Array, problem: CostProblem) -> Array:
    """(M,) residuals of the projection variant (layout: :func:`projection_layout`).

    Args:
        x: (C * 12,) flattened projections.
        problem: index arrays (its ``terms`` select among the static terms and
            ``WAND_LENGTH``; the wand reprojection is implicit in the re-triangulation).
    """
    r, _ = _evaluate(x, problem, with_jacobian=False)
    return r


def projection_jacobian(x: Array, problem: CostProblem) -> tuple[Array, Array]:
    """Residuals (M,) and their exact dense Jacobian (M, C * 12)."""
    return _evaluate(x, problem, with_jacobian=True)


def refine_projections(
    x0: Array,
    problem: CostProblem,
    *,
    bound: float,
    ridge: float,
    config: AIRLSConfig,
) -> AIRLSResult:
    """AIRLS over flattened projections, bounds ``x0 +- bound`` and a ridge toward ``x0``.

    The ridge rows are ``sqrt(ridge) (x - x0) / s`` with ``s = |x0| + 1e-3 * mean |row|``
    per entry (a relative change).
    """
    lay = projection_layout(problem)
    Ps0 = x0.reshape(-1, 3, 4)
    row_mean = np.mean(np.abs(Ps0), axis=2, keepdims=True)
    s = (np.abs(Ps0) + 1e-3 * row_mean).reshape(-1)
    ridge_sqrt = np.sqrt(ridge) / s

    def residual(x: Array) -> Array:
        return projection_residuals(x, problem)

    def ridge_res(x: Array) -> Array:
        return np.asarray(ridge_sqrt * (x - x0))

    def linearize(x: Array, sqrt_w: Array) -> tuple[Array, NormalSystem]:
        r, J = projection_jacobian(x, problem)
        rw = np.concatenate([sqrt_w * r, ridge_res(x)])
        Jw = np.concatenate([J * sqrt_w[:, None], np.diag(ridge_sqrt)], axis=0)
        return rw, DenseSystem(Jw, rw)

    return airls(
        x0,
        residual,
        linearize,
        ridge_res,
        lay.comp_to_error,
        lay.is_dynamic,
        lower=x0 - bound,
        upper=x0 + bound,
        config=config,
    )
