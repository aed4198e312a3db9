"""Levenberg-Marquardt with a Schur complement over the wand points (numpy only).

The normal equations of the calibration cost (:mod:`mocap_calib.core.refine.cost`) have the
bundle-adjustment arrow structure (Triggs et al., *Bundle Adjustment -- A Modern
Synthesis*, 2000, section 6.1; Lourakis & Argyros' SBA, the paper's ref. 20)::

    [ U   W ] [dc]   [-g_c]      U: (C n, C n) cameras, dense (static rows couple them)
    [ W^T V ] [dp] = [-g_p]      V: F blocks of 6 x 6 (both markers of a wand frame,
                                    coupled by the wand length, eq. 15)

The points are eliminated frame by frame, ``S = U - W V^-1 W^T``, ``S dc = -g_c + W V^-1
g_p``, then ``dp = -V^-1 (g_p + W^T dc)``. Assembly is vectorised: per-observation blocks by
batched ``matmul`` / ``einsum``, per-point sums by ``np.bincount``, per-camera sums by one
GEMM per camera, and ``W V^-1 W^T`` by batched GEMMs over chunks of frames, whose
per-observation blocks ``J_p^T J_c`` are formed chunk by chunk (bounded memory: no
(W, 3, n) array). No Python loop runs over points.

The LM loop (:func:`levenberg_marquardt`) is generic over a linearisation object and
handles bounds by projecting each trial step onto the box and scoring it with the model
reduction of the projected step (a projected LM; bounds are rarely active here).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from mocap_calib.core.checks import Span, check_field_types, check_ranges
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.order_stats import unique
from mocap_calib.core.refine.cost import Jacobian, jmul
from mocap_calib.core.refine.parameters import CostProblem
from mocap_calib.core.refine.projection import _f64

__all__ = [
    'LMConfig',
    'LMIteration',
    'LMResult',
    'NormalSystem',
    'SchurPattern',
    'SchurSystem',
    'DenseSystem',
    'levenberg_marquardt',
]

_log = logging.getLogger(__name__)
_CHUNK_FRAMES = 1024

#: The wand points' normal blocks, the damped point blocks' Cholesky factors, the chunks'
#: whitened point-camera blocks ``L^-1 W^T`` and the points' back-substitution by the
#: compiled :mod:`mocap_calib.core.refine.kernels` (one pass over the observations each,
#: no (W, 3, 3) / (W, 3, n) temporaries, no V^-1) unless ``MOCAP_CALIB_NUMBA=0`` (then
#: numpy, the reference).
COMPILED: bool = os.environ.get('MOCAP_CALIB_NUMBA', '1') != '0'


@dataclass(frozen=True, slots=True, kw_only=True)
class LMConfig:
    """Levenberg-Marquardt settings, validated once.

    Attributes:
        max_iterations: linearisations at most.
        ftol: stop when a successful step lowers the cost by less than ``ftol * cost``.
        xtol: stop when ``||dx|| <= xtol * (||x|| + xtol)``.
        gtol: stop when ``max |J^T r| <= gtol`` (weighted cost units).
        initial_damping: mu of the first iteration, relative to diag(J^T J) (Marquardt).
        max_rejections: consecutive rejected steps (mu raised each time) before giving up.
    """

    max_iterations: int = 100
    ftol: float = 1e-6
    xtol: float = 1e-10
    gtol: float = 1e-12
    initial_damping: float = 1e-4
    max_rejections: int = 12

    def __post_init__(self) -> None:
        check_field_types(self, 'lm parameter')
        if self.max_iterations < 1:
            raise ConfigError(f'lm.max_iterations must be >= 1, got {self.max_iterations}')
        check_ranges(
            self,
            dict.fromkeys(('ftol', 'xtol', 'gtol', 'initial_damping'), Span(low=0)),
            'lm.{name} must be finite and {span}, got {value}',
        )
        if self.max_rejections < 1:
            raise ConfigError(f'lm.max_rejections must be >= 1, got {self.max_rejections}')


@dataclass(frozen=True, slots=True)
class LMIteration:
    """One LM iteration: cost after it, damping, accepted or not."""

    iteration: int
    cost: float
    damping: float
    accepted: bool


@dataclass(frozen=True, slots=True)
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes:
        x: (n,) final parameters.
        cost: ``0.5 ||r(x)||^2`` (weighted).
        status: ``ftol``, ``xtol``, ``gtol``, ``max_iterations`` or ``stalled``.
        message: human-readable reason.
        history: one entry per iteration.
        iterations: linearisations done.
        evaluations: residual evaluations (incl. rejected trial steps).
    """

    x: Array
    cost: float
    status: str
    message: str
    history: tuple[LMIteration, ...]
    iterations: int
    evaluations: int


class NormalSystem(Protocol):
    """The Gauss-Newton model at a point: what the LM loop needs from a linearisation."""

    @property
    def gradient(self) -> Array:
        """(n,) ``J^T r``."""

    def solve(self, mu: float) -> Array | None:
        """Step of ``(J^T J + mu D) dx = -J^T r`` (D = Marquardt's diagonal); None if singular."""

    def jv(self, v: Array) -> Array:
        """``J v`` (all rows, same order as the residual)."""


@dataclass(frozen=True, slots=True)
class _Assembled:
    """The weighted normal equations of a :class:`SchurSystem` (built on first use).

    Attributes:
        U: (C n, C n) camera block incl. the Tikhonov diagonal; gc: (C n,) its gradient.
        V: (F, 6, 6) point blocks; gp: (F, 6) their gradient.
        DU: (C n,), DV: (F, 6) Marquardt's diagonal (floored).
        Jc: (W, 2, n), Jp: (W, 2, 3) the weighted wand reprojection blocks.
    """

    U: Array
    gc: Array
    V: Array
    gp: Array
    DU: Array
    DV: Array
    Jc: Array
    Jp: Array


@dataclass(frozen=True, slots=True)
class SchurPattern:
    """Index structures of a :class:`CostProblem` that every linearisation shares.

    Built once per problem (:meth:`of`) and handed to each :class:`SchurSystem`: the
    observations sorted by camera (for the camera blocks of U) and the frame chunks of
    the reduced camera system.

    Attributes:
        cam_order: (W,) wand observations in camera order (stable).
        cam_bounds: (C + 1,) where each camera's run starts in ``cam_order``.
        frame_edges: (K + 1,) frame chunk boundaries (``_CHUNK_FRAMES`` frames each).
        obs_edges: (K + 1,) the same boundaries in the frame-sorted observation list.
        pt_idx, cam_idx: (W,) the problem's ``w_pt_idx`` / ``w_cam_idx`` as writable int64
            arrays (the compiled kernels' one signature).
    """

    cam_order: npt.NDArray[np.intp]
    cam_bounds: npt.NDArray[np.intp]
    frame_edges: npt.NDArray[np.intp]
    obs_edges: npt.NDArray[np.intp]
    pt_idx: npt.NDArray[np.int64]
    cam_idx: npt.NDArray[np.int64]

    @classmethod
    def of(cls, problem: CostProblem) -> SchurPattern:
        """The pattern of ``problem``."""
        cam = problem.w_cam_idx
        order = np.argsort(cam, kind='stable')
        bounds = np.searchsorted(cam[order], np.arange(problem.n_cameras + 1))
        f_count = problem.n_frames
        edges = np.arange(0, f_count + _CHUNK_FRAMES, _CHUNK_FRAMES)
        frame_edges = unique(np.minimum(edges, f_count))
        obs_edges = np.searchsorted(problem.w_pt_idx // 2, frame_edges)
        pt = np.array(problem.w_pt_idx, dtype=np.int64)
        return cls(order, bounds, frame_edges, obs_edges, pt, np.array(cam, dtype=np.int64))


class SchurSystem:
    """Weighted normal equations of a :class:`CostProblem`, reduced by a Schur complement.

    Rows are weighted by ``sqrt_w`` (the residual components' square-root weights) and a
    diagonal Tikhonov block ``ridge_sqrt`` on the camera parameters is appended (its
    residual is part of ``r`` given by the caller).

    The assembly is lazy: it runs on the first :attr:`gradient` or :meth:`solve`. A trial
    point whose acceptance ends the LM loop (converged, or the iteration cap of an AIRLS
    reweighting) is never assembled; :meth:`jv` needs no assembly.

    Args:
        problem: index arrays.
        jac: the unweighted Jacobian blocks at x.
        sqrt_w: (M,) square-root weights of the residual rows.
        ridge_sqrt: (C n,) square roots of the Tikhonov weights (zeros = none).
        r_weighted: (M + C n,) weighted residual incl. the Tikhonov rows.
        pattern: ``SchurPattern.of(problem)``, built once by the caller (None: here).
    """

    def __init__(
        self,
        problem: CostProblem,
        jac: Jacobian,
        sqrt_w: Array,
        ridge_sqrt: Array,
        r_weighted: Array,
        pattern: SchurPattern | None = None,
    ) -> None:
        self._p = problem
        self._jac = jac
        self._sqrt_w = sqrt_w
        self._ridge_sqrt = ridge_sqrt
        self._r = r_weighted
        self._nc = problem.n_camera_params
        self._built: _Assembled | None = None
        self._pattern = pattern if pattern is not None else SchurPattern.of(problem)
        # frame chunk boundaries in the (frame-sorted) observation list
        self._frame_edges = self._pattern.frame_edges
        self._obs_edges = self._pattern.obs_edges
        self._widest_chunk = int(np.diff(self._frame_edges).max(initial=0))  # frames

    def _assemble(self) -> _Assembled:
        if self._built is not None:
            return self._built
        problem, jac, sqrt_w, r_weighted = self._p, self._jac, self._sqrt_w, self._r
        nc = self._nc
        nf = problem.n_free
        c_count = problem.n_cameras
        f_count = problem.n_frames
        m_s = jac.static.shape[0]
        m_l = jac.wand_length.shape[0]
        m_w = jac.wand_reproj_cam.shape[0]
        o_l, o_w = m_s, m_s + m_l
        o_r = o_w + 2 * m_w
        sw_w = sqrt_w[o_w:o_r].reshape(m_w, 2, 1)
        r_w = r_weighted[o_w:o_r].reshape(m_w, 2)
        # --- camera block U and gradient g_c: static rows (dense), Tikhonov, then the
        # wand observations (with the point blocks)
        Js = jac.static * sqrt_w[:m_s, None]
        U = Js.T @ Js if m_s else np.zeros((nc, nc))
        g_c = Js.T @ r_weighted[:m_s] if m_s else np.zeros(nc)
        g_c += self._ridge_sqrt * r_weighted[o_r:]
        U[np.diag_indices(nc)] += self._ridge_sqrt**2
        V = np.zeros((f_count, 6, 6))
        g_p = np.zeros((f_count, 6))
        if m_l:
            Jl = jac.wand_length * sqrt_w[o_l:o_w, None]
            V += Jl[:, :, None] * Jl[:, None, :]
            g_p += Jl * r_weighted[o_l:o_w, None]
        n_pts = 2 * f_count
        if COMPILED:
            Jc, Jp, V3, g3 = self._wand_blocks_compiled(U, g_c, o_w, o_r)
        else:
            # --- camera block U and gradient g_c: one GEMM per camera over its wand
            # observations; point blocks V (F, 6, 6) and gradient g_p (F, 6)
            Jc = jac.wand_reproj_cam * sw_w
            Jp = jac.wand_reproj_pt * sw_w
            order, bounds = self._pattern.cam_order, self._pattern.cam_bounds
            for c in range(c_count if m_w else 0):
                sel = order[bounds[c] : bounds[c + 1]]
                A = Jc[sel].reshape(-1, nf)
                blk = slice(c * nf, (c + 1) * nf)
                U[blk, blk] += A.T @ A
                g_c[blk] += A.T @ r_w[sel].reshape(-1)
            pt = problem.w_pt_idx
            JtJ = np.matmul(Jp.transpose(0, 2, 1), Jp).reshape(m_w, 9)
            Jtr = np.einsum('wki,wk->wi', Jp, r_w)
            V3 = np.empty((n_pts, 9))
            for k in range(9):
                V3[:, k] = np.bincount(pt, JtJ[:, k], n_pts)
            g3 = np.empty((n_pts, 3))
            for k in range(3):
                g3[:, k] = np.bincount(pt, Jtr[:, k], n_pts)
        if m_w:
            V3r = V3.reshape(f_count, 2, 3, 3)
            V[:, 0:3, 0:3] += V3r[:, 0]
            V[:, 3:6, 3:6] += V3r[:, 1]
            g_p += g3.reshape(f_count, 6)
        du = np.diag(U)
        DU = np.maximum(du, 1e-12 * max(float(np.max(du, initial=0)), 1e-30))
        dv = np.einsum('fii->fi', V)
        DV = np.maximum(dv, 1e-12 * max(float(np.max(dv, initial=0)), 1e-30))
        self._built = _Assembled(U=U, gc=g_c, V=V, gp=g_p, DU=DU, DV=DV, Jc=Jc, Jp=Jp)
        return self._built

    def _wand_blocks_compiled(
        self, U: Array, g_c: Array, o_w: int, o_r: int
    ) -> tuple[Array, Array, Array, Array]:
        """The wand observations' blocks by one compiled pass
        (:func:`~mocap_calib.core.refine.kernels.wand_normal_blocks`): ``U``'s camera
        diagonal blocks and ``g_c`` accumulated in place; returns the weighted ``Jc`` (W, 2,
        nf), ``Jp`` (W, 2, 3) and the points' ``V3`` (2 F, 3, 3), ``g3`` (2 F, 3)."""
        from mocap_calib.core.refine.kernels import wand_normal_blocks

        p, jac, pat = self._p, self._jac, self._pattern
        c_count, nf, m_w = p.n_cameras, p.n_free, jac.wand_reproj_cam.shape[0]
        n_pts = 2 * p.n_frames
        Jc = np.empty((m_w, 2, nf))
        Jp = np.empty((m_w, 2, 3))
        Uc = np.zeros((c_count, nf, nf))
        gc = np.zeros((c_count, nf))
        V3 = np.zeros((n_pts, 3, 3))
        g3 = np.zeros((n_pts, 3))
        wand_normal_blocks(
            _f64(jac.wand_reproj_cam), _f64(jac.wand_reproj_pt),
            _f64(self._sqrt_w[o_w:o_r].reshape(m_w, 2)),
            _f64(self._r[o_w:o_r].reshape(m_w, 2)), pat.pt_idx, pat.cam_idx,
            Jc, Jp, Uc, gc, V3, g3,
        )  # fmt: skip
        for c in range(c_count):
            blk = slice(c * nf, (c + 1) * nf)
            U[blk, blk] += Uc[c]
        g_c += gc.reshape(-1)
        return Jc, Jp, V3, g3

    @property
    def gradient(self) -> Array:
        """(n,) ``J^T r`` (cameras then points)."""
        a = self._assemble()
        return np.concatenate([a.gc, a.gp.reshape(-1)])

    def solve(self, mu: float) -> Array | None:
        """LM step for damping ``mu`` by the Schur complement on the cameras."""
        a = self._assemble()
        nc = self._nc
        S = a.U.copy()
        S[np.diag_indices(nc)] += mu * a.DU
        rhs = -a.gc
        if COMPILED:
            return self._solve_compiled(a, mu, S, rhs)
        p = self._p
        nf, c_count = p.n_free, p.n_cameras
        Vd = a.V.copy()
        f_count = Vd.shape[0]
        idx6 = np.arange(6)
        Vd[:, idx6, idx6] += mu * a.DV
        try:
            Vinv = np.linalg.inv(Vd)
            Lv = np.linalg.cholesky(0.5 * (Vinv + np.transpose(Vinv, (0, 2, 1))))
        except np.linalg.LinAlgError:
            return None
        pt = p.w_pt_idx
        cam = p.w_cam_idx
        Vg = np.einsum('fij,fj->fi', Vinv, a.gp)  # V^-1 g_p, (F, 6)
        W6_buf = np.empty((self._widest_chunk, 2, 3, c_count, nf))
        for f0, f1, o0, o1 in self._chunks():
            n = f1 - f0
            # W^T of the chunk, rows (frame, marker, xyz), columns (camera, param):
            # contiguous, so W^T V^-1 W is one BLAS GEMM without strided copies. The
            # per-observation blocks J_p^T J_c (3, n) are formed here, chunk by chunk.
            W6 = W6_buf[:n]
            W6.fill(0.0)
            ptc = pt[o0:o1]
            W6[ptc // 2 - f0, ptc % 2, :, cam[o0:o1], :] = np.matmul(
                a.Jp[o0:o1].transpose(0, 2, 1), a.Jc[o0:o1]
            )
            Wt = W6.reshape(n, 6, c_count * nf)
            # W V^-1 W^T = (L^T W^T)^T (L^T W^T) with V^-1 = L L^T (numpy takes Y^T Y
            # as one SYRK, symmetric result)
            Lt = np.transpose(Lv[f0:f1], (0, 2, 1))
            Y = np.matmul(Lt, Wt).reshape(6 * n, c_count * nf)
            S -= Y.T @ Y
            rhs += Wt.reshape(6 * n, -1).T @ Vg[f0:f1].reshape(-1)
        dc = _cho_solve(S, rhs)
        if dc is None:
            return None
        # back-substitution: dp_f = -V_f^-1 (g_f + W_f^T dc)
        t = np.zeros((f_count, 6))
        if a.Jc.shape[0]:
            dcc = dc.reshape(c_count, nf)
            jdc = np.einsum('wki,wi->wk', a.Jc, dcc[cam])  # J_c dc, (W, 2)
            wt = np.einsum('wki,wk->wi', a.Jp, jdc)  # J_p^T J_c dc, (W, 3)
            n_pts = 2 * f_count
            t3 = np.empty((n_pts, 3))
            for k in range(3):
                t3[:, k] = np.bincount(pt, wt[:, k], n_pts)
            t = t3.reshape(f_count, 6)
        dp = -np.einsum('fij,fj->fi', Vinv, a.gp + t)
        return np.concatenate([dc, dp.reshape(-1)])

    def _chunks(self) -> Iterator[tuple[int, int, int, int]]:
        """The frame chunks of the Schur step that have observations: ``(f0, f1, o0,
        o1)``, frames ``f0:f1`` and their observations ``o0:o1`` (the pattern's order)."""
        fe, oe = self._frame_edges, self._obs_edges
        for ci in range(fe.size - 1):
            if oe[ci + 1] > oe[ci]:
                yield int(fe[ci]), int(fe[ci + 1]), int(oe[ci]), int(oe[ci + 1])

    def _solve_compiled(self, a: _Assembled, mu: float, S: Array, rhs: Array) -> Array | None:
        """:meth:`solve` by the compiled kernels, given the damped camera block ``S`` and
        ``rhs = -g_c``: each damped point block factored once, ``V_f = L_f L_f^T``, the
        chunk's ``Y = L^-1 W^T`` (n, 6, C n) formed in one pass over its observations
        (no V^-1, no (n, 2, 3, C, n) copy of W), ``S -= Y^T Y`` (one SYRK) and
        ``rhs += Y^T L^-1 g_p``; the points' back-substitution in one more pass."""
        from mocap_calib.core.refine.kernels import point_cholesky, point_steps, reduced_blocks

        p = self._p
        nf, c_count = p.n_free, p.n_cameras
        f_count = a.V.shape[0]
        L = np.empty((f_count, 6, 6))
        z = np.empty((f_count, 6))
        if not point_cholesky(a.V, a.DV, float(mu), a.gp, L, z):
            return None
        pat = self._pattern
        Y_buf = np.empty((self._widest_chunk, 6, c_count, nf))
        for f0, f1, o0, o1 in self._chunks():
            n = f1 - f0
            Y4 = Y_buf[:n]
            reduced_blocks(
                L, a.Jp[o0:o1], a.Jc[o0:o1], pat.pt_idx[o0:o1], pat.cam_idx[o0:o1], f0, Y4
            )
            Y = Y4.reshape(6 * n, c_count * nf)
            S -= Y.T @ Y  # numpy takes Y^T Y as one SYRK (symmetric result)
            rhs += Y.T @ z[f0:f1].reshape(-1)
        dc = _cho_solve(S, rhs)
        if dc is None:
            return None
        dp = np.empty((f_count, 6))
        point_steps(L, a.gp, a.Jp, a.Jc, pat.pt_idx, pat.cam_idx, dc.reshape(c_count, nf), dp)
        return np.concatenate([dc, dp.reshape(-1)])

    def jv(self, v: Array) -> Array:
        """Weighted ``J v`` including the Tikhonov rows (no assembly needed; the wand
        reprojection rows compiled unless ``MOCAP_CALIB_NUMBA=0``)."""
        p, jac = self._p, self._jac
        m_w = jac.wand_reproj_cam.shape[0]
        if not (COMPILED and m_w):
            data = self._sqrt_w * jmul(jac, v, p)
            return np.concatenate([data, self._ridge_sqrt * v[: self._nc]])
        from mocap_calib.core.refine.kernels import wand_jv

        nc = self._nc
        o_w = jac.static.shape[0] + jac.wand_length.shape[0]
        out = np.empty(o_w + 2 * m_w + nc)
        vc, vp = v[:nc], v[nc:].reshape(-1, 3)
        out[:o_w] = self._sqrt_w[:o_w] * jmul(jac, v, p, wand_reprojection=False)
        wand_jv(
            _f64(jac.wand_reproj_cam), _f64(jac.wand_reproj_pt),
            _f64(self._sqrt_w[o_w : o_w + 2 * m_w].reshape(m_w, 2)), self._pattern.cam_idx,
            self._pattern.pt_idx, _f64(vc.reshape(p.n_cameras, p.n_free)), _f64(vp),
            out[o_w : o_w + 2 * m_w].reshape(m_w, 2),
        )  # fmt: skip
        out[o_w + 2 * m_w :] = self._ridge_sqrt * vc
        return out


def _cho_solve(S: Array, rhs: Array) -> Array | None:
    """``S^-1 rhs`` by Cholesky; None if ``S`` is not positive definite or the step not
    finite.

    ``S = U^T U`` by numpy's LAPACK ``potrf`` on the upper triangle
    (:func:`_upper_cholesky`: LinAlgError if ``S`` is not positive definite), the factor
    ``scipy.linalg.cho_factor`` gives, to the bit with numpy >= 2; then ``U^T y = rhs`` and
    ``U x = y`` by blocks of :data:`_TRIANGULAR_BLOCK` rows (:func:`_triangular_solve`),
    ``scipy.linalg.cho_solve``'s result to rounding (its ``potrs`` sums in another
    order), without importing ``scipy.linalg`` (~0.2 s of a command's start-up).

    Args:
        S: (n, n) symmetric matrix (its upper triangle is read).
        rhs: (n,) right-hand side.

    Returns:
        (n,) solution, or None.
    """
    try:
        U = _upper_cholesky(S)
        x = _triangular_solve(U, _triangular_solve(U, rhs, transposed=True), transposed=False)
    except np.linalg.LinAlgError:
        return None
    return x if np.all(np.isfinite(x)) else None


#: numpy >= 2.0 factors the upper triangle itself (``cholesky(upper=True)``); 1.26 (Ubuntu
#: 24.04's python3-numpy, a colcon install on an apt Jazzy) has no ``upper``.
_CHOLESKY_UPPER = np.lib.NumpyVersion(np.__version__) >= '2.0.0'


def _upper_cholesky(S: Array) -> Array:
    """(n, n) upper triangular ``U`` with ``S = U^T U``, from ``S``'s upper triangle:
    ``np.linalg.cholesky(S, upper=True)``, or with numpy < 2 the lower factor of ``S^T``
    transposed (the same triangle read, equal to rounding).

    Raises:
        np.linalg.LinAlgError: ``S`` is not positive definite.
    """
    if _CHOLESKY_UPPER:
        return np.asarray(np.linalg.cholesky(S, upper=True), dtype=np.float64)
    return np.asarray(np.linalg.cholesky(np.transpose(S)), dtype=np.float64).T


#: Rows per block of :func:`_triangular_solve` (a numpy call each: larger blocks cost
#: O(b^3) in the diagonal solves, smaller ones more calls; 32 is the faster of 16-64 on
#: the Schur systems of 4-16 cameras, n = 56-224).
_TRIANGULAR_BLOCK = 32


def _triangular_solve(U: Array, b: Array, *, transposed: bool) -> Array:
    """``U^-1 b`` (back substitution) or, ``transposed``, ``U^-T b`` (forward
    substitution), ``U`` upper triangular with a non-zero diagonal, by blocks of rows.

    numpy has no triangular solve: each diagonal block goes to ``np.linalg.solve`` as an
    upper triangular matrix (``U_kk``, or ``J U_kk^T J`` with ``J`` the exchange matrix,
    which reverses rows and columns), whose LU with partial pivoting takes no row swap
    (every entry below the diagonal is 0) and whose factor is the block itself,
    unrounded, so the solve is a back substitution on the block; the off-diagonal blocks
    are subtracted by GEMV.

    Args:
        U: (n, n) upper triangular matrix, zeros below the diagonal (as
            ``np.linalg.cholesky(upper=True)`` gives it).
        b: (n,) right-hand side.
        transposed: solve with ``U^T`` instead of ``U``.

    Returns:
        (n,) solution.
    """
    n = b.shape[0]
    bs = _TRIANGULAR_BLOCK
    x = np.array(b, dtype=np.float64)
    if transposed:
        for k0 in range(0, n, bs):
            k1 = min(n, k0 + bs)
            r = x[k0:k1] - U[:k0, k0:k1].T @ x[:k0]
            x[k0:k1] = np.linalg.solve(U[k0:k1, k0:k1].T[::-1, ::-1], r[::-1])[::-1]
        return x
    for k1 in range(n, 0, -bs):
        k0 = max(0, k1 - bs)
        r = x[k0:k1] - U[k0:k1, k1:] @ x[k1:]
        x[k0:k1] = np.linalg.solve(U[k0:k1, k0:k1], r)
    return x


class DenseSystem:
    """Normal equations of a small dense Jacobian (e.g. the projection-matrix variant)."""

    def __init__(self, J: Array, r: Array) -> None:
        self._J = J
        self._H = J.T @ J
        self._g = J.T @ r
        d = np.diag(self._H)
        self._D = np.maximum(d, 1e-12 * max(float(np.max(d, initial=0)), 1e-30))

    @property
    def gradient(self) -> Array:
        """(n,) ``J^T r``."""
        return self._g

    def solve(self, mu: float) -> Array | None:
        """LM step for damping ``mu``."""
        H = self._H.copy()
        H[np.diag_indices(H.shape[0])] += mu * self._D
        return _cho_solve(H, -self._g)

    def jv(self, v: Array) -> Array:
        """``J v``."""
        return self._J @ v


# Long: the LM loop (step, gain ratio, damping, stopping rules) reads best as one loop.
def levenberg_marquardt(
    x0: Array,
    linearize: Callable[[Array], tuple[Array, NormalSystem]],
    *,
    lower: Array | None = None,
    upper: Array | None = None,
    config: LMConfig | None = None,
) -> LMResult:
    """Minimise ``0.5 ||r(x)||^2`` by Levenberg-Marquardt (Marquardt scaling, Nielsen's
    damping update; Madsen, Nielsen & Tingleff, *Methods for Non-Linear Least Squares
    Problems*, 2004, section 3.2), projected onto the box ``[lower, upper]``.

    Args:
        x0: (n,) start (clipped into the box).
        linearize: ``x -> (r, system)`` -- pure; the system gives gradient, steps and ``J v``.
            Trial points are linearised directly (an accepted step needs no second call).
        lower, upper: (n,) bounds (``-inf`` / ``inf`` for none).
        config: settings.

    Returns:
        The result (x, cost, status, message, history).
    """
    cfg = config if config is not None else LMConfig()
    n = x0.size
    lo = np.full(n, -np.inf) if lower is None else lower
    hi = np.full(n, np.inf) if upper is None else upper
    x = np.clip(x0, lo, hi)
    r, system = linearize(x)
    cost = 0.5 * float(r @ r)
    mu = cfg.initial_damping
    nu = 2.0
    history: list[LMIteration] = []
    evaluations = 1
    status, message = 'max_iterations', f'reached {cfg.max_iterations} iterations'
    it = 0
    for it in range(1, cfg.max_iterations + 1):
        g = system.gradient
        if float(np.max(np.abs(g), initial=0.0)) <= cfg.gtol:
            status, message = 'gtol', f'gradient below {cfg.gtol:g}'
            it -= 1
            break
        accepted = False
        rejections = 0
        while not accepted:
            dx = system.solve(mu)
            if dx is None:
                mu *= nu
                nu *= 2.0
                rejections += 1
                if rejections >= cfg.max_rejections:
                    break
                continue
            x_new = np.clip(x + dx, lo, hi)
            step = x_new - x
            Jv = system.jv(step)
            predicted = -float(r @ Jv) - 0.5 * float(Jv @ Jv)
            if 0 <= predicted <= 1e-3 * cfg.ftol * cost and rejections == 0:
                status = 'ftol'
                message = f'predicted decrease {predicted:.2e} below ftol * cost'
                accepted = True
                history.append(LMIteration(it, cost, mu, False))
                break
            # The trial point is linearised at once: steps are rarely rejected, and an
            # accepted one then needs no second evaluation.
            r_new, system_new = linearize(x_new)
            evaluations += 1
            cost_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else math.inf
            actual = cost - cost_new
            rho = actual / predicted if predicted > 0 else -1.0
            if rho > 0 and math.isfinite(cost_new):
                accepted = True
                step_norm = float(np.linalg.norm(step))
                x_norm = float(np.linalg.norm(x))
                x = x_new
                old_cost = cost
                r, system = r_new, system_new
                cost = cost_new
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                history.append(LMIteration(it, cost, mu, True))
                if old_cost - cost <= cfg.ftol * old_cost:
                    status = 'ftol'
                    message = f'relative cost decrease {(old_cost - cost) / old_cost:.2e} <= ftol'
                elif step_norm <= cfg.xtol * (x_norm + cfg.xtol):
                    status, message = 'xtol', f'step {step_norm:.2e} <= xtol'
            else:
                mu *= nu
                nu *= 2.0
                rejections += 1
                history.append(LMIteration(it, cost, mu, False))
                if rejections >= cfg.max_rejections:
                    break
        if status == 'ftol':
            break
        if not accepted:
            status = 'stalled'
            message = f'no cost decrease after {rejections} damping increases (mu={mu:.3g})'
            break
        if status in ('ftol', 'xtol'):
            break
    _log.debug('LM: %s after %d iterations, cost %.6g', status, it, cost)
    return LMResult(
        x=x,
        cost=cost,
        status=status,
        message=message,
        history=tuple(history),
        iterations=it,
        evaluations=evaluations,
    )
