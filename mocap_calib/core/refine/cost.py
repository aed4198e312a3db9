"""The comprehensive calibration cost of the paper (section 2.3.2, eq. 10-16), term by term.

Parameterisation (the optimiser's vector ``x``):

- per camera the full pinhole + plumb_bob model, 16 numbers in :data:`CAMERA_PARAMS` order
  ``fx fy cx cy skew k1 k2 p1 p2 k3 rx ry rz tx ty tz`` (px, normalised-coordinate
  distortion, rotation vector rad, translation mm; ``x_cam = R(r) X + t``); a
  :class:`CameraModel` says which of them are free (the rest stay at their initial
  value). ``x`` holds the free ones, camera-major: ``x[:C * n_free]``;
- every wand marker's 3D position ``X_f,k`` (mm, world), marker k of frame f at point index
  ``2 f + k``: ``x[C * n_free:]`` reshaped to ``(2 F, 3)``.

The seven static-frame markers are *not* parameters: as in the paper, ``X_reconstructed``
of eq. 10-14 is the reconstruction of the static observations through the current
cameras. It is the maximum-likelihood triangulation (pixel reprojection error, full
camera model, Gauss-Newton to convergence), and its derivative with respect to the
cameras comes from the implicit-function theorem (``dX/dtheta = -(dg/dX)^-1 dg/dtheta``
with ``g = J_X^T r`` the triangulation gradient). So every static term is a function of the cameras
alone, each term is meaningful on its own, and the world frame (gauge) and scale are
fixed by the static terms, as in the paper. The derivative is the exact implicit one
(including the second-order terms Gauss-Newton would drop: with them dropped, LM stalls
at a spurious stationary point while the static residual is still large).

Terms (:class:`CostTerms`); residual components and the per-term *error* (the norm the
paper writes) in brackets:

- ``THREE_D`` eq. 10: ``X_j - X_true_j`` (3 per marker) [mm, ``||.||``];
- ``DISTANCE`` eq. 11: ``||X_i - X_j|| - ||X_true_i - X_true_j||`` for all 21 pairs [mm];
- ``ANGLE`` eq. 12-13: ``theta_rec - theta_true`` between every pair of axis vectors
  (inner -> outer marker) [deg];
- ``STATIC_REPROJECTION`` eq. 14: ``u_projected - u_observed`` of the reconstructed
  markers [px, ``||.||``];
- ``WAND_LENGTH`` eq. 15: ``||X_f,1 - X_f,0|| - L`` for every wand frame [mm];
- ``WAND_REPROJECTION``: ``u_projected(X_f,k) - u_observed`` of every wand observation
  [px, ``||.||``]; the measurement model of the wand points (with the wand points as
  parameters it plays the part of the paper's re-triangulation, eq. 6).

Any subset is a cost (eq. 16). Each term is a pure function of ``x`` and the index arrays
of :class:`CostProblem` (``s_cam_idx``, ``s_pt_idx``, ``s_uv_px`` for the static
observations, ``w_cam_idx``, ``w_pt_idx``, ``w_uv_px`` for the wand) with an analytic,
vectorised Jacobian (:func:`jacobian`), checked against finite differences in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mocap_calib.core.errors import CalibrationError
from mocap_calib.core.geometry.camera import (
    Array,
)
from mocap_calib.core.refine.parameters import (
    ROTATION,
    TERM_ORDER,
    BoolArray,
    CostProblem,
    CostTerms,
    IntArray,
    full_camera_params,
)
from mocap_calib.core.refine.projection import (
    _rotations,
    _static_triangulation,
    frame_geometry_terms,
    project_wand,
)

if TYPE_CHECKING:  # imported by the two functions that build one (the solver needs none)
    import scipy.sparse

__all__ = [
    'Jacobian',
    'residuals',
    'term_errors',
    'term_layout',
    'error_groups',
    'jacobian',
    'jacobian_matrix',
    'jac_sparsity',
    'jmul',
]


# ---------------------------------------------------------------------------------------
# residuals and Jacobian


def term_layout(problem: CostProblem) -> dict[CostTerms, tuple[slice, int]]:
    """Where each selected term sits in :func:`residuals`: (slice, components per error)."""
    used = int(np.count_nonzero(problem.marker_used))
    sizes = {
        CostTerms.THREE_D: (used, 3),
        CostTerms.DISTANCE: (problem.pair_idx.shape[0], 1),
        CostTerms.ANGLE: (problem.angle_idx.shape[0], 1),
        CostTerms.STATIC_REPROJECTION: (problem.s_cam_idx.size, 2),
        CostTerms.WAND_LENGTH: (problem.n_frames, 1),
        CostTerms.WAND_REPROJECTION: (problem.w_cam_idx.size, 2),
    }
    out: dict[CostTerms, tuple[slice, int]] = {}
    start = 0
    for term in TERM_ORDER:
        if term & problem.terms:
            n, k = sizes[term]
            out[term] = (slice(start, start + n * k), k)
            start += n * k
    return out


def error_groups(problem: CostProblem) -> tuple[IntArray, BoolArray]:
    """Which error each residual component belongs to, and which errors are dynamic.

    Returns:
        comp_to_error (M,) error index per component of :func:`residuals`, and
        is_dynamic (E,) True for the wand errors (eq. 15 and the wand reprojection).
    """
    comp: list[IntArray] = []
    dyn: list[BoolArray] = []
    offset = 0
    for term, (sl, k) in term_layout(problem).items():
        n = (sl.stop - sl.start) // k
        comp.append(np.repeat(offset + np.arange(n, dtype=np.int64), k))
        dyn.append(np.full(n, bool(term & CostTerms.DYNAMIC)))
        offset += n
    if not comp:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    return np.concatenate(comp), np.concatenate(dyn)


def _wand_points(x: Array, problem: CostProblem) -> Array:
    return x[problem.n_camera_params :].reshape(-1, 3)


def _evaluate(
    x: Array, problem: CostProblem, *, with_jacobian: bool
) -> tuple[list[Array], Jacobian | None]:
    cp = full_camera_params(x, problem)
    terms = problem.terms
    parts: list[Array] = []
    c_count = problem.n_cameras
    free = problem.free
    static_rows: list[Array] = []
    # the cameras' rotations and their derivatives, once for both projections
    rot = _rotations(cp[:, ROTATION])
    if problem.has_static:
        X, dX, rs, Jcs, JXs = _static_triangulation(
            cp, problem, with_jacobian=with_jacobian, rotations=rot
        )
        used = problem.marker_used
        dXf = dX[:, :, :, free].reshape(X.shape[0], 3, c_count * problem.n_free)
        frame_geometry_terms(X, dXf, used, problem, parts, static_rows, with_jacobian)
        if terms & CostTerms.STATIC_REPROJECTION:
            parts.append(rs.reshape(-1))
            if with_jacobian:
                s = problem.s_cam_idx.size
                J = np.einsum('nki,nij->nkj', JXs, dXf[problem.s_pt_idx])  # (S, 2, C*nf)
                J = J.reshape(s, 2, c_count, problem.n_free)
                J[np.arange(s), :, problem.s_cam_idx, :] += Jcs[:, :, free]
                static_rows.append(J.reshape(2 * s, -1))
    Xw = _wand_points(x, problem)
    jl = np.zeros((0, 6))
    jwc = np.zeros((0, 2, problem.n_free))
    jwp = np.zeros((0, 2, 3))
    if terms & CostTerms.WAND_LENGTH:
        d = Xw[1::2] - Xw[0::2]
        nd = np.linalg.norm(d, axis=1)
        parts.append(nd - problem.wand_length_mm)
        if with_jacobian:
            u = d / nd[:, None]
            jl = np.concatenate([-u, u], axis=1)
    if terms & CostTerms.WAND_REPROJECTION:
        uv, jwc_free, JX = project_wand(
            cp, problem.w_cam_idx, problem.w_pt_idx, Xw, problem.free,
            with_jacobian=with_jacobian, rotations=rot,
        )  # fmt: skip
        parts.append((uv - problem.w_uv_px).reshape(-1))
        if with_jacobian:
            jwc = jwc_free  # (W, 2, n_free), C-contiguous
            jwp = JX
    if not with_jacobian:
        return parts, None
    static = (
        np.concatenate(static_rows, axis=0)
        if static_rows
        else np.zeros((0, problem.n_camera_params))
    )
    return parts, Jacobian(static=static, wand_length=jl, wand_reproj_cam=jwc, wand_reproj_pt=jwp)


def residuals(x: Array, problem: CostProblem) -> Array:
    """The residual vector of the selected terms, unweighted (order: :func:`term_layout`).

    Args:
        x: (n_params,) parameter vector (see the module docstring).
        problem: index arrays and constants.

    Returns:
        (M,) residual components: eq. 10 (mm, 3 per marker), eq. 11 (mm), eq. 12 (deg),
        eq. 14 (px, 2 per observation), eq. 15 (mm), wand reprojection (px, 2 per
        observation) -- the selected ones, in that order.
    """
    parts, _ = _evaluate(x, problem, with_jacobian=False)
    return np.concatenate(parts) if parts else np.zeros(0)


def term_errors(r: Array, problem: CostProblem) -> dict[CostTerms, Array]:
    """Per-term errors (the norms of eq. 10-15) from a residual vector of :func:`residuals`.

    Returns:
        term -> (n_errors,) non-negative errors (mm, deg or px as the term).
    """
    out: dict[CostTerms, Array] = {}
    for term, (sl, k) in term_layout(problem).items():
        out[term] = np.linalg.norm(r[sl].reshape(-1, k), axis=1)
    return out


@dataclass(frozen=True, slots=True)
class Jacobian:
    """The Jacobian of :func:`residuals` in its block structure (rows in residual order).

    Attributes:
        static: (S_rows, C * n_free) rows of the static terms: they depend on every camera
            that sees the frame (through the reconstructed markers) and on no wand point.
        wand_length: (F, 6) d r_f / d (X_f,0, X_f,1) of eq. 15.
        wand_reproj_cam: (W, 2, n_free) d uv / d (the observing camera's free params).
        wand_reproj_pt: (W, 2, 3) d uv / d (the observed wand point).
    """

    static: Array
    wand_length: Array
    wand_reproj_cam: Array
    wand_reproj_pt: Array


def jacobian(x: Array, problem: CostProblem) -> tuple[Array, Jacobian]:
    """Residuals and their analytic Jacobian (block-structured, see :class:`Jacobian`).

    Returns:
        r (M,) as :func:`residuals`, and the Jacobian blocks.
    """
    parts, jac = _evaluate(x, problem, with_jacobian=True)
    if jac is None:  # pragma: no cover - _evaluate always builds it when asked
        raise CalibrationError('internal: the Jacobian was not built')
    return (np.concatenate(parts) if parts else np.zeros(0)), jac


def _row_blocks(problem: CostProblem) -> tuple[int, int, int]:
    layout = term_layout(problem)
    n_static = sum(sl.stop - sl.start for t, (sl, _) in layout.items() if t & CostTerms.STATIC)
    n_len = problem.n_frames if CostTerms.WAND_LENGTH in layout else 0
    n_rep = 2 * problem.w_cam_idx.size if CostTerms.WAND_REPROJECTION in layout else 0
    return n_static, n_len, n_rep


def jmul(
    jac: Jacobian, v: Array, problem: CostProblem, *, wand_reprojection: bool = True
) -> Array:
    """``J @ v`` for a block-structured Jacobian, (n_params,) -> (M,); without
    ``wand_reprojection`` only its rows before the wand reprojection rows (the static
    and wand-length rows, for a caller that computes those itself)."""
    nc = problem.n_camera_params
    vc = v[:nc]
    vp = v[nc:].reshape(-1, 3)
    out: list[Array] = []
    if jac.static.shape[0]:
        out.append(jac.static @ vc)
    if jac.wand_length.shape[0]:
        out.append(np.einsum('fk,fk->f', jac.wand_length, vp.reshape(-1, 6)))
    if wand_reprojection and jac.wand_reproj_cam.shape[0]:
        vcc = vc.reshape(problem.n_cameras, problem.n_free)
        jv = np.einsum('nki,ni->nk', jac.wand_reproj_cam, vcc[problem.w_cam_idx])
        jv += np.einsum('nki,ni->nk', jac.wand_reproj_pt, vp[problem.w_pt_idx])
        out.append(jv.reshape(-1))
    return np.concatenate(out) if out else np.zeros(0)


def _sparse_pattern(problem: CostProblem) -> tuple[IntArray, IntArray, int]:
    """Row and column indices of the non-zeros of the Jacobian, in :func:`jacobian_matrix`
    value order."""
    n_static, n_len, n_rep = _row_blocks(problem)
    nc = problem.n_camera_params
    nf = problem.n_free
    rows: list[IntArray] = []
    cols: list[IntArray] = []
    if n_static:
        rr, cc = np.meshgrid(np.arange(n_static), np.arange(nc), indexing='ij')
        rows.append(rr.ravel())
        cols.append(cc.ravel())
    start = n_static
    if n_len:
        f = np.arange(n_len)
        rows.append(np.repeat(start + f, 6))
        cols.append((nc + 6 * f[:, None] + np.arange(6)[None]).ravel())
        start += n_len
    if n_rep:
        w = problem.w_cam_idx.size
        obs_rows = start + 2 * np.arange(w)[:, None] + np.arange(2)[None]  # (W, 2)
        cam_cols = problem.w_cam_idx[:, None] * nf + np.arange(nf)[None]  # (W, nf)
        pt_cols = nc + 3 * problem.w_pt_idx[:, None] + np.arange(3)[None]  # (W, 3)
        all_cols = np.concatenate([cam_cols, pt_cols], axis=1)  # (W, nf + 3)
        rows.append(np.repeat(obs_rows[:, :, None], nf + 3, axis=2).ravel())
        cols.append(np.repeat(all_cols[:, None, :], 2, axis=1).ravel())
        start += n_rep
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), start
    return (np.concatenate(rows).astype(np.int64), np.concatenate(cols).astype(np.int64), start)


def jac_sparsity(problem: CostProblem) -> scipy.sparse.csr_matrix:
    """(M, n_params) 0/1 sparsity of the Jacobian, from the same index arrays."""
    import scipy.sparse

    rows, cols, m = _sparse_pattern(problem)
    data = np.ones(rows.size, dtype=np.int8)
    return scipy.sparse.csr_matrix((data, (rows, cols)), shape=(m, problem.n_params))


def jacobian_matrix(x: Array, problem: CostProblem) -> scipy.sparse.csr_matrix:
    """The Jacobian of :func:`residuals` as a sparse (M, n_params) matrix."""
    import scipy.sparse

    _, jac = jacobian(x, problem)
    rows, cols, m = _sparse_pattern(problem)
    vals: list[Array] = []
    if jac.static.shape[0]:
        vals.append(jac.static.ravel())
    if jac.wand_length.shape[0]:
        vals.append(jac.wand_length.ravel())
    if jac.wand_reproj_cam.shape[0]:
        vals.append(np.concatenate([jac.wand_reproj_cam, jac.wand_reproj_pt], axis=2).ravel())
    data = np.concatenate(vals) if vals else np.zeros(0)
    return scipy.sparse.csr_matrix((data, (rows, cols)), shape=(m, problem.n_params))
