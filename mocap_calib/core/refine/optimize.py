"""Refinement of an initial rig on the static frame and the wand (paper section 2.3.2, 3.2).

One entry point, :func:`refine`, for the paper's method and its baselines on the same data:

==================  =====================================================================
method              what it does
==================  =====================================================================
``airls``           AIRLS (eq. 17-21) on the comprehensive cost (eq. 10-16 + the wand
                    reprojection) over the full camera model (intrinsics, plumb_bob,
                    extrinsics) and the wand points; Schur-complement LM inside.
``airls-projection`` the paper's own variant: AIRLS over the flattened 3x4 P's, points
                    re-triangulated by DLT inside the residual, bounds +-10
                    (:mod:`mocap_calib.core.refine.airls_projection`).
``lm``              Levenberg-Marquardt on the comprehensive cost, no reweighting.
``sba``             sparse bundle adjustment: reprojection only (static + wand), then the
                    scale from the wand length and the gauge from the frame (similarity).
``reproj-wand``     sensitivity-analysis cost: static reprojection + wand length (LM;
                    rigid gauge from the frame afterwards, the cost leaves it free).
``3d-wand``         sensitivity-analysis cost: 3D coordinate + wand length (LM).
``dlt``             no refinement: the initial (normalised DLT) rig.
==================  =====================================================================

Final maximum-likelihood step of ``airls`` (``RefineConfig.polish``, on by default): the
comprehensive cost adds errors in px, mm and degrees with unit weights, and AIRLS's
weights ``1 / (|e| + tol)`` make it a sum of error norms (an L1 cost, robust but, for
Gaussian centroid noise, less efficient than least squares). Once AIRLS's weights have
settled (the total error changes by at most ``polish_handover_tol``, 3e-4, instead of the
paper's 1e-6: the reweightings after that move the validation errors by < 1e-4
relative), the errors it leaves far out (``> outlier_factor`` times their term's median: corrupted
wand frames, mismatches) are dropped, every other residual is divided by its term's
noise level (the RMS of the term's kept errors per component) and LM minimises that
weighted sum of squares from the AIRLS solution (warm-started at AIRLS's last damping
and Jacobian), without the ridge: the maximum
likelihood under Gaussian noise of the observations AIRLS accepted (with
``RefineConfig.distortion_prior_sd``, by default on k2, a Gaussian prior row per camera
on the distortion coefficients it names, centred on the initial rig's: the maximum a
posteriori, which keeps a coefficient the wand leaves unobserved near its prior instead
of at its box bound). Measured with
``bench/bench_optimize.py`` (5 seeds, 1000 wand frames one in 8): the validation error
drops by 0.1-1 % against AIRLS alone and against ``lm``.

Start: the camera-model methods begin from :func:`condition_initial_rig` (principal point
at the image centre, zero skew when it is fixed, pose by PnP on the frame): from the raw
DLT principal point (tens of px off from seven markers) LM settles in a wrong local
minimum on strongly distorted rigs (room16: 1.8x the noise floor instead of 1.05x).

``sba`` has no metric term: on a narrow-baseline rig (paper4) its cost is flat along a
depth-focal / distortion ambiguity and it drifts by millimetres even when started at the
true rig; on a rig that surrounds the volume (room16) it is well posed.

Bounds of the camera model (projected LM, documented in :class:`CameraBounds`): focal
lengths within a factor of the initial, the principal point within a fraction of the
image, radial coefficients within +-1, tangential within +-0.05, the rotation vector
within +-0.5 rad and the translation within +-500 mm of the initial values. They only
keep a wild step from leaving the region where the model is valid; on good data none is
active at the solution.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np

from mocap_calib.core.errors import CalibrationError, ConfigError
from mocap_calib.core.geometry.camera import (
    Array,
    Camera,
    Rig,
    rotation_from_rvec,
    rvec_from_rotation,
)
from mocap_calib.core.geometry.triangulate import triangulate
from mocap_calib.core.order_stats import median, setdiff
from mocap_calib.core.refine.airls import (
    AIRLSIteration,
    AIRLSResult,
    airls,
    errors_from_residual,
)
from mocap_calib.core.refine.airls_projection import (
    projections_from_rig,
    refine_projections,
    rig_from_projections,
)
from mocap_calib.core.refine.config import METHODS, CameraBounds, Method, RefineConfig
from mocap_calib.core.refine.cost import Jacobian, error_groups, jacobian, residuals, term_layout
from mocap_calib.core.refine.cost_stats import BeforeAfter, TermStatistics
from mocap_calib.core.refine.lm import (
    LMIteration,
    LMResult,
    NormalSystem,
    SchurPattern,
    SchurSystem,
    levenberg_marquardt,
)
from mocap_calib.core.refine.parameters import (
    CAMERA_PARAMS,
    INTRINSICS,
    ROTATION,
    TRANSLATION,
    CostProblem,
    CostTerms,
    IntArray,
    full_camera_params,
    rig_from_params,
)
from mocap_calib.core.refine.problem import build_problem
from mocap_calib.core.refine.projection import axis_angles, static_points
from mocap_calib.core.samples import StaticSamples, WandSamples
from mocap_calib.core.static_object import StaticObject

__all__ = [
    'METHODS',
    'Method',
    'CameraBounds',
    'RefineConfig',
    'RefineResult',
    'WarmStart',
    'refine',
    'finish_refine',
    'camera_bounds',
    'ridge_scales',
    'condition_initial_rig',
    'noise_weights',
    'frame_tolerance_variance',
    'distortion_prior',
]

_log = logging.getLogger(__name__)

# LM steps per AIRLS reweighting after the first (AIRLSConfig.inner_max_iterations None):
# on the camera model each weighted problem is nearly linear around the previous solution,
# one warm-started step suffices (paper4, ring8, room16 need about as many reweightings
# as with every weighted problem solved to ftol, and reach the same accuracy).
_AIRLS_INNER_ITERATIONS = 1


def camera_bounds(problem: CostProblem, bounds: CameraBounds) -> tuple[Array, Array]:
    """(n_params,) lower and upper bounds of ``x`` (points unbounded)."""
    p0 = problem.cam_params0
    lo = np.empty_like(p0)
    hi = np.empty_like(p0)
    f0 = p0[:, 0:2]
    lo[:, 0:2] = f0 / bounds.focal_factor
    hi[:, 0:2] = f0 * bounds.focal_factor
    size = problem.image_size_px.astype(np.float64)
    lo[:, 2:4] = p0[:, 2:4] - bounds.principal_fraction * size
    hi[:, 2:4] = p0[:, 2:4] + bounds.principal_fraction * size
    fs = bounds.skew_fraction * p0[:, 0]
    lo[:, 4] = p0[:, 4] - fs
    hi[:, 4] = p0[:, 4] + fs
    for k in (5, 6, 9):
        lo[:, k] = -bounds.radial
        hi[:, k] = bounds.radial
    for k in (7, 8):
        lo[:, k] = -bounds.tangential
        hi[:, k] = bounds.tangential
    lo[:, ROTATION] = p0[:, ROTATION] - bounds.rotation_rad
    hi[:, ROTATION] = p0[:, ROTATION] + bounds.rotation_rad
    lo[:, TRANSLATION] = p0[:, TRANSLATION] - bounds.translation_mm
    hi[:, TRANSLATION] = p0[:, TRANSLATION] + bounds.translation_mm
    # the initial value must be inside (e.g. a strong initial distortion)
    lo = np.minimum(lo, p0)
    hi = np.maximum(hi, p0)
    n_pts = problem.n_params - problem.n_camera_params
    free = problem.free
    return (
        np.concatenate([lo[:, free].reshape(-1), np.full(n_pts, -np.inf)]),
        np.concatenate([hi[:, free].reshape(-1), np.full(n_pts, np.inf)]),
    )


def ridge_scales(problem: CostProblem) -> Array:
    """(C n_free,) natural scale of each free camera parameter for the Tikhonov rows.

    Intrinsics (px) scale with the initial focal length (a relative change), distortion
    coefficients and rotation-vector components are dimensionless (1), translations
    scale with the camera's distance from the world origin.
    """
    p0 = problem.cam_params0
    s = np.ones_like(p0)
    s[:, INTRINSICS] = p0[:, 0:1]
    s[:, TRANSLATION] = np.linalg.norm(p0[:, TRANSLATION], axis=1, keepdims=True)
    return np.asarray(s[:, problem.free].reshape(-1))


def condition_initial_rig(
    rig: Rig, static_samples: StaticSamples, static_object: StaticObject, *, zero_skew: bool
) -> Rig:
    """Start for the camera-model refinement: principal point at the image centre.

    A normalised DLT from the frame's seven markers determines the principal point only to
    tens of pixels and gives a skew of a few pixels (noise). Started from them, LM on a rig
    with strong distortion settles in a wrong local minimum (room16: validation 1.8x the
    noise floor; from the image centre it reaches the truth's basin). So the principal
    point goes to the image centre (the usual start, as in Zhang's method / OpenCV), the
    skew to 0 when it is held fixed, the focal lengths stay, distortion stays, and each
    camera's pose is re-solved on the frame by PnP (iterative, from the DLT pose). A
    camera that sees fewer than 4 frame markers is left as it is (the problem set-up then
    reports what it lacks).

    Raises:
        CalibrationError: PnP fails for a camera.
    """
    cams = []
    for c, cam in enumerate(rig.cameras):
        seen = static_samples.mask[c]
        if np.count_nonzero(seen) < 4:
            cams.append(cam)
            continue
        K = np.array(cam.K)
        K[0, 2] = (cam.width_px - 1) / 2.0
        K[1, 2] = (cam.height_px - 1) / 2.0
        if zero_skew:
            K[0, 1] = 0.0
        rvec0 = rvec_from_rotation(cam.R_cw).reshape(3, 1)
        tvec0 = np.array(cam.t_cw_mm, dtype=np.float64).reshape(3, 1)
        ok, rvec, tvec = cv2.solvePnP(
            np.ascontiguousarray(static_object.markers_w_mm[seen]),
            np.ascontiguousarray(static_samples.uv_px[c][seen]),
            K,
            np.array(cam.dist),
            rvec=rvec0,
            tvec=tvec0,
            useExtrinsicGuess=True,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        if not ok:
            raise CalibrationError(f'camera {cam.name!r}: PnP on the frame markers failed')
        cams.append(
            Camera(
                cam.name,
                cam.width_px,
                cam.height_px,
                K,
                cam.dist,
                rotation_from_rvec(np.asarray(rvec, dtype=np.float64).ravel()),
                np.asarray(tvec, dtype=np.float64).ravel(),
            )
        )
    return Rig(tuple(cams))


@dataclass(frozen=True, slots=True)
class WarmStart:
    """Where an ``airls`` refinement's reweighting ended (before the maximum-likelihood
    step): the next refinement of nearly the same samples (the next pass of
    match-refine-rematch) starts there (:func:`refine` ``warm_start``).

    Attributes:
        frame: (F,) the wand frames of its problem (those valid), take numbering.
        x: (C n_free + 6 F,) AIRLS's last parameter vector: the free camera parameters,
            then each frame's two wand points (mm).
        free: (n_free,) indices of the free camera parameters (in ``CAMERA_PARAMS``).
        damping: the LM damping where its last inner solve ended.
    """

    frame: IntArray
    x: Array
    free: IntArray
    damping: float


@dataclass(frozen=True, slots=True)
class RefineResult:
    """Outcome of :func:`refine`.

    Attributes:
        method: the method run.
        rig: the refined rig (same names and order as the initial one).
        statistics: :attr:`before` and :attr:`after`, computed when first read.
        history: AIRLS iterations (reweighting methods) or LM iterations.
        status, message: why the optimiser stopped (``converged``/``ftol``/... ).
        iterations: AIRLS reweightings or LM iterations.
        time_s: wall time of the refinement proper (problem set-up + optimisation,
            without the before/after statistics).
        x: final parameter vector; cost: its weighted least-squares cost.
        warm: ``airls``: where its reweighting ended, to start a following refinement
            of nearly the same samples there (None for the other methods).
        ml_step: :func:`refine` ``ml_step=False`` of ``airls`` with ``polish``: this is
            AIRLS's result alone, and ``ml_step()`` runs the maximum-likelihood step
            from its state and returns what ``refine`` with ``ml_step=True`` returns,
            bit for bit (:func:`finish_refine`); None otherwise.
    """

    method: str
    rig: Rig
    statistics: BeforeAfter
    history: tuple[AIRLSIteration, ...] | tuple[LMIteration, ...]
    status: str
    message: str
    iterations: int
    time_s: float
    x: Array
    cost: float
    warm: WarmStart | None = None
    ml_step: Callable[[], RefineResult] | None = None

    @property
    def before(self) -> TermStatistics:
        """Per-term statistics of the initial rig on the calibration data (re-triangulated
        with it)."""
        return self.statistics.before

    @property
    def after(self) -> TermStatistics:
        """The same of the refined rig."""
        return self.statistics.after


def _schur_linearizer(
    problem: CostProblem,
    ridge_sqrt: Array,
    x_ref: Array,
    memo: dict[bytes, tuple[Array, Jacobian]] | None = None,
) -> tuple[
    Callable[[Array], Array],
    Callable[[Array, Array], tuple[Array, NormalSystem]],
    Callable[[Array], Array],
]:
    """The Tikhonov rows, the weighted Schur linearisation and the unweighted residual of
    ``problem``, sharing a one-entry memo of the Jacobian (``memo``: one to share with
    another linearizer of the same problem; the unweighted Jacobian does not depend on
    the weights or the ridge)."""
    nc = problem.n_camera_params

    def ridge_res(x: Array) -> Array:
        return np.asarray(ridge_sqrt * (x[:nc] - x_ref[:nc]))

    memo = {} if memo is None else memo
    pattern = SchurPattern.of(problem)

    def linearize(x: Array, sqrt_w: Array) -> tuple[Array, NormalSystem]:
        # One-entry memo of the unweighted Jacobian: AIRLS relinearises the last point
        # of one reweighting with the next weights (pure: keyed by the bytes of x).
        key = x.tobytes()
        if key not in memo:
            memo.clear()
            memo[key] = jacobian(x, problem)
        r, jac = memo[key]
        rw = np.concatenate([sqrt_w * r, ridge_res(x)])
        return rw, SchurSystem(problem, jac, sqrt_w, ridge_sqrt, rw, pattern)

    def residual(x: Array) -> Array:
        # the unweighted residual, from the memo when x was just linearised (AIRLS takes
        # the errors of the point its inner solve ended at)
        hit = memo.get(x.tobytes())
        return hit[0] if hit is not None else residuals(x, problem)

    return ridge_res, linearize, residual


def frame_tolerance_variance(problem: CostProblem, tolerance_mm: float) -> dict[CostTerms, Array]:
    """The variance per component a frame built to ``tolerance_mm`` adds to each static
    geometric error (``RefineConfig.frame_tolerance_mm``), to first order at the definition.

    With every marker off its definition by independent N(0, tol^2) per coordinate:
    eq. 10's 3D error ``tol^2`` per coordinate; eq. 11's distance error ``2 tol^2`` (the
    difference of two markers along their unit vector); eq. 12-13's angle error
    ``tol^2 sum_m |d theta / d X_m|^2`` over the (up to four) markers of its two axis
    vectors, a marker shared by both (the frame's origin) counted once with both its
    gradients summed, in deg^2.

    Returns:
        term -> (n_errors,) variance per component (mm^2 or deg^2), for the selected
        THREE_D, DISTANCE and ANGLE terms.
    """
    t2 = float(tolerance_mm) ** 2
    out: dict[CostTerms, Array] = {}
    terms = problem.terms
    if terms & CostTerms.THREE_D:
        out[CostTerms.THREE_D] = np.full(int(np.count_nonzero(problem.marker_used)), t2)
    if terms & CostTerms.DISTANCE:
        out[CostTerms.DISTANCE] = np.full(problem.pair_idx.shape[0], 2.0 * t2)
    if terms & CostTerms.ANGLE:
        q = problem.angle_idx
        _, gA, gB = axis_angles(problem.markers_true_w_mm, q)
        g = np.zeros((q.shape[0], problem.markers_true_w_mm.shape[0], 3))  # (A, M, 3)
        rows = np.arange(q.shape[0])
        for col, grad in ((0, -gA), (1, gA), (2, -gB), (3, gB)):
            np.add.at(g, (rows, q[:, col]), grad)
        out[CostTerms.ANGLE] = t2 * np.rad2deg(1.0) ** 2 * np.einsum('amk,amk->a', g, g)
    return out


def noise_weights(
    problem: CostProblem, r: Array, *, outlier_factor: float, frame_tolerance_mm: float = 0.0
) -> tuple[Array, str]:
    """Row weights of the maximum-likelihood step (module docstring) at residual ``r``.

    Per cost term (eq. 10-15 and the wand reprojection), with ``e`` its error norms
    (:func:`mocap_calib.core.refine.airls.errors_from_residual`, k components each): an error
    ``e > outlier_factor * median(e)`` gets weight 0, the others ``1 / sigma`` with
    ``sigma = sqrt(mean(e_kept^2) / k)``, the term's noise per component. With
    ``frame_tolerance_mm`` > 0 the static 3D, distance and angle errors (eq. 10-13) get
    ``1 / sqrt(sigma^2 + var_i)`` instead, ``var_i`` of :func:`frame_tolerance_variance`.

    Args:
        problem: the cost problem.
        r: (M,) unweighted residual of :func:`mocap_calib.core.refine.cost.residuals`.
        outlier_factor: > 1.
        frame_tolerance_mm: >= 0, the frame markers' SD about their definition.

    Returns:
        (M,) sqrt-weights per residual component, and a summary naming every term's
        sigma and how many of its errors were left out.
    """
    comp, dyn = error_groups(problem)
    e = errors_from_residual(r, comp, int(dyn.size))
    w = np.zeros(e.size)
    parts: list[str] = []
    offset = 0
    extra = frame_tolerance_variance(problem, frame_tolerance_mm) if frame_tolerance_mm else {}
    for term, (sl, k) in term_layout(problem).items():
        n = (sl.stop - sl.start) // k
        et = e[offset : offset + n]
        kept = et <= outlier_factor * median(et)
        # noiseless data (a test, a golden case) has sigma 0: any common sigma will do
        sigma = max(float(np.sqrt(np.mean(et[kept] ** 2) / k)) if np.any(kept) else 0.0, 1e-9)
        if term in extra:
            w[offset : offset + n] = kept / np.sqrt(sigma**2 + extra[term])
        else:
            w[offset : offset + n] = kept / sigma
        n_out = n - int(np.count_nonzero(kept))
        parts.append(f'{str(term.name).lower()} {sigma:.3g} ({n_out} out)')
        offset += n
    summary = 'sigma ' + ', '.join(parts)
    if extra:
        summary += f'; frame tolerance {frame_tolerance_mm:g} mm'
    return w[comp], summary


_HARD_RIDGE_SQRT = 1e4
"""Tikhonov sqrt-weight (on the relative change) of a parameter fixed for one camera:
the linear solve then knows it does not move; the box bounds clamp it exactly."""


def _hard_fixed(problem: CostProblem, cfg: RefineConfig) -> Array:
    """(C n_free,) True for the entries of x that ``cfg.fixed_per_camera`` holds.

    Raises:
        ConfigError: a camera that is not in the problem.
    """
    hard = np.zeros((problem.n_cameras, problem.n_free), dtype=bool)
    names = list(problem.camera_names)
    free = [CAMERA_PARAMS[i] for i in problem.free]
    for cam, param in cfg.fixed_per_camera:
        if cam not in names:
            raise ConfigError(f'refine.fixed_per_camera: camera {cam!r} is not in the rig {names}')
        if param in free:
            hard[names.index(cam), free.index(param)] = True
    return np.asarray(hard.reshape(-1))


def _fixed_ridge_and_bounds(
    problem: CostProblem, cfg: RefineConfig, ridge_sqrt: Array, x0: Array
) -> tuple[Array, Array, Array]:
    """The ridge sqrt-weights and box with the per-camera fixes applied."""
    lo, hi = camera_bounds(problem, cfg.bounds)
    hard = _hard_fixed(problem, cfg)
    if not np.any(hard):
        return ridge_sqrt, lo, hi
    nc = problem.n_camera_params
    rs = np.where(hard, _HARD_RIDGE_SQRT / ridge_scales(problem), ridge_sqrt)
    lo = lo.copy()
    hi = hi.copy()
    lo[:nc][hard] = x0[:nc][hard]
    hi[:nc][hard] = x0[:nc][hard]
    return rs, lo, hi


def distortion_prior(problem: CostProblem, cfg: RefineConfig) -> Array:
    """(C n_free,) sqrt-weights ``1 / sd`` of ``cfg.distortion_prior_sd``'s rows on the
    free distortion coefficients of every camera (0 elsewhere and for a coefficient the
    camera model holds fixed)."""
    full = np.zeros((problem.n_cameras, len(CAMERA_PARAMS)))
    for name, sd in cfg.distortion_prior_sd:
        full[:, CAMERA_PARAMS.index(name)] = 1.0 / sd
    return np.asarray(full[:, problem.free].reshape(-1))


def _run_airls(
    problem: CostProblem,
    x0: Array,
    cfg: RefineConfig,
    progress: _Report | None = None,
    start: tuple[Array, float] | None = None,
) -> tuple[AIRLSResult, Callable[[], AIRLSResult] | None]:
    """AIRLS, and (``cfg.polish``) the maximum-likelihood LM step from where it ended.

    Returns:
        AIRLS's own result (where its reweighting ended), and with ``cfg.polish`` the
        step: a call that runs it from that result and returns it with the last
        solve's x, cost and message (status and history AIRLS's); None without.

    The ridge, the bounds and the distortion prior are centred on ``x0``; AIRLS starts
    from ``x0`` or, with ``start`` ``(x, damping)``, from ``x`` warm
    (:func:`~mocap_calib.core.refine.airls.airls` ``warm_damping``)."""
    ridge_sqrt, lo, hi = _fixed_ridge_and_bounds(
        problem, cfg, np.sqrt(cfg.ridge) / ridge_scales(problem), x0
    )
    airls_cfg = cfg.airls
    if airls_cfg.inner_max_iterations is None:
        airls_cfg = replace(airls_cfg, inner_max_iterations=_AIRLS_INNER_ITERATIONS)
    if cfg.polish:
        # AIRLS only has to settle the weights (which errors are outliers) and bring x
        # into the basin: the maximum-likelihood step re-solves from there
        airls_cfg = replace(airls_cfg, tol=max(airls_cfg.tol, cfg.polish_handover_tol))
    memo: dict[bytes, tuple[Array, Jacobian]] = {}
    ridge_res, linearize, residual = _schur_linearizer(problem, ridge_sqrt, x0, memo)
    comp, dyn = error_groups(problem)
    x_start, warm_damping = (x0, None) if start is None else start
    out = airls(
        x_start, residual, linearize, ridge_res, comp, dyn, lower=lo, upper=hi,
        config=airls_cfg, progress=progress, warm_damping=warm_damping,
    )  # fmt: skip
    if not cfg.polish:
        return out, None

    def ml_step() -> AIRLSResult:
        sw, summary = noise_weights(
            problem,
            residual(out.x),
            outlier_factor=cfg.outlier_factor,
            frame_tolerance_mm=cfg.frame_tolerance_mm,
        )
        # warm start: the damping where AIRLS ended (the start is near the ML optimum;
        # from lm.initial_damping the step would spend iterations lowering it, a third
        # each), and the Jacobian at out.x from AIRLS's memo
        mu = min(out.damping, cfg.lm.initial_damping)
        prior = distortion_prior(problem, cfg)
        ml = _run_lm(
            problem, out.x, cfg, ridge=0.0, sqrt_w=sw, initial_damping=mu, memo=memo,
            prior=(prior, x0) if np.any(prior) else None,
        )  # fmt: skip
        if np.any(prior):
            summary += '; prior ' + ', '.join(
                f'{k} sd {sd:g}' for k, sd in cfg.distortion_prior_sd
            )
        if progress is not None:
            progress(
                f'maximum-likelihood LM pass: {ml.status} after {ml.iterations} iterations',
                out.iterations,
                out.iterations,
            )
        message = (
            f'{out.message}; maximum-likelihood step: {ml.status} after '
            f'{ml.iterations} LM iterations, {summary}'
        )
        return replace(out, x=ml.x, cost=ml.cost, message=message)

    return out, ml_step


def _run_lm(
    problem: CostProblem,
    x0: Array,
    cfg: RefineConfig,
    *,
    ridge: float,
    sqrt_w: Array | None = None,
    initial_damping: float | None = None,
    memo: dict[bytes, tuple[Array, Jacobian]] | None = None,
    prior: tuple[Array, Array] | None = None,
) -> LMResult:
    """LM from ``x0`` on the residual rows scaled by ``sqrt_w`` (None: unweighted), with
    the Tikhonov rows of weight ``ridge`` toward ``x0``, starting at ``initial_damping``
    (None: ``cfg.lm``'s) and reusing the Jacobians of ``memo`` (see
    :func:`_schur_linearizer`). ``prior``: ``(sqrt_w, centre)``, (C n_free,) sqrt-weights
    and (n_params,) centre of Gaussian prior rows replacing the ridge's rows where their
    weight is larger (:func:`distortion_prior`)."""
    ridge_sqrt, lo, hi = _fixed_ridge_and_bounds(
        problem, cfg, np.sqrt(ridge) / ridge_scales(problem), x0
    )
    x_ref = x0
    if prior is not None:
        prior_sqrt, centre = prior
        nc = problem.n_camera_params
        use = prior_sqrt > ridge_sqrt
        ridge_sqrt = np.where(use, prior_sqrt, ridge_sqrt)
        x_ref = x0.copy()
        x_ref[:nc] = np.where(use, centre[:nc], x0[:nc])
    _, linearize, residual = _schur_linearizer(problem, ridge_sqrt, x_ref, memo)
    sw = np.ones(residual(x0).size) if sqrt_w is None else sqrt_w
    lm_cfg = cfg.lm
    if initial_damping is not None:
        lm_cfg = replace(lm_cfg, initial_damping=initial_damping)

    def lin(x: Array) -> tuple[Array, NormalSystem]:
        return linearize(x, sw)

    return levenberg_marquardt(x0, lin, lower=lo, upper=hi, config=lm_cfg)


def _kabsch(src: Array, dst: Array) -> tuple[Array, Array]:
    """Rotation R and translation T minimising ``sum ||R src + T - dst||^2`` (Umeyama)."""
    cs = src.mean(axis=0)
    cd = dst.mean(axis=0)
    H = (src - cs).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)))])
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs


def _align_gauge(cp: Array, problem: CostProblem, x: Array, *, scale_from_wand: bool) -> Array:
    """Move the cameras by the similarity ``X' = s R X + T`` that puts the reconstructed
    frame on its true markers (and, if asked, the wand at its length): the gauge of a cost
    that does not fix it (``sba``, ``reproj-wand``)."""
    s = 1.0
    if scale_from_wand:
        Xw = x[problem.n_camera_params :].reshape(-1, 2, 3)
        s = problem.wand_length_mm / float(np.mean(np.linalg.norm(Xw[:, 1] - Xw[:, 0], axis=1)))
    X = static_points(x, problem)
    used = problem.marker_used
    if np.count_nonzero(used) < 3:
        raise CalibrationError(
            f'only {int(np.count_nonzero(used))} frame markers are seen by >= 2 cameras; the '
            'world frame cannot be fixed'
        )
    R, T = _kabsch(s * X[used], problem.markers_true_w_mm[used])
    out = cp.copy()
    for c in range(cp.shape[0]):
        Rc = rotation_from_rvec(cp[c, ROTATION])
        Rn = Rc @ R.T
        out[c, ROTATION] = rvec_from_rotation(Rn)
        out[c, TRANSLATION] = s * cp[c, TRANSLATION] - Rn @ T
    return out


@dataclass(frozen=True, slots=True)
class _Solved:
    """What one method's solver returns to :func:`refine`."""

    rig: Rig
    x: Array
    cost: float
    status: str
    message: str
    history: tuple[AIRLSIteration, ...] | tuple[LMIteration, ...]
    iterations: int
    warm: AIRLSResult | None = None
    ml_step: Callable[[], _Solved] | None = None
    """``airls`` with ``polish``: this is AIRLS's result, the call the one after the
    maximum-likelihood step from it (:func:`_run_airls`)."""


_Start = tuple[Array, float]
"""``(x, damping)``: a warm start of AIRLS (:func:`_run_airls` ``start``)."""
_Solver = Callable[
    [CostProblem, Array, 'RefineConfig', Rig, '_Report | None', '_Start | None'], _Solved
]
_Report = Callable[[str, int, int], None]
"""``progress(text, done, total)``: a pass of the solver, ``done`` of at most ``total``."""


@dataclass(frozen=True, slots=True)
class _MethodSpec:
    """How :func:`refine` runs one method: its default cost terms, its solver, and whether
    it refines the camera parameters (started from the conditioned rig) or not."""

    terms: CostTerms
    solve: _Solver
    camera_params: bool = True


def _solve_dlt(
    problem: CostProblem,
    x0: Array,
    cfg: RefineConfig,
    initial: Rig,
    progress: _Report | None = None,
    start: _Start | None = None,
) -> _Solved:
    """No refinement: the static stage's rig as it is."""
    return _Solved(initial, x0, math.nan, 'initial', 'no refinement', (), 0)


def _solve_projections(
    problem: CostProblem,
    x0: Array,
    cfg: RefineConfig,
    initial: Rig,
    progress: _Report | None = None,
    start: _Start | None = None,
) -> _Solved:
    """AIRLS over the flattened projection matrices (:mod:`.airls_projection`)."""
    out = refine_projections(
        projections_from_rig(initial), problem, bound=cfg.projection_bound, ridge=cfg.ridge,
        config=cfg.airls,
    )  # fmt: skip
    rig = rig_from_projections(out.x, initial)
    return _Solved(rig, out.x, out.cost, out.status, out.message, out.history, out.iterations)


def _camera_solver(
    *, airls: bool = False, ridge: bool = False, gauge: Literal['', 'frame', 'frame+wand'] = ''
) -> _Solver:
    """A solver over the camera parameters: AIRLS (then the ML polish) or plain LM, with
    the ridge toward the initial rig or none, and for a cost that leaves the gauge free
    the similarity onto the frame (and the wand's length)."""

    def solve(
        problem: CostProblem,
        x0: Array,
        cfg: RefineConfig,
        initial: Rig,
        progress: _Report | None = None,
        start: _Start | None = None,
    ) -> _Solved:
        def solved(out: AIRLSResult | LMResult, warm: AIRLSResult | None) -> _Solved:
            cp = full_camera_params(out.x, problem)
            if gauge:
                cp = _align_gauge(cp, problem, out.x, scale_from_wand=gauge == 'frame+wand')
            rig = rig_from_params(cp, initial)
            return _Solved(
                rig, out.x, out.cost, out.status, out.message, out.history, out.iterations, warm
            )

        if not airls:
            lm_out = _run_lm(problem, x0, cfg, ridge=cfg.ridge if ridge else 0.0)
            if progress is not None:
                progress(f'LM pass: {lm_out.status} after {lm_out.iterations} iterations', 1, 1)
            return solved(lm_out, None)
        warm, ml_step = _run_airls(problem, x0, cfg, progress, start)
        if ml_step is None:
            return solved(warm, warm)
        step = ml_step
        return replace(solved(warm, warm), ml_step=lambda: solved(step(), warm))

    return solve


_METHODS: dict[Method, _MethodSpec] = {
    'airls': _MethodSpec(CostTerms.COMPREHENSIVE, _camera_solver(airls=True)),
    'airls-projection': _MethodSpec(
        CostTerms.STATIC | CostTerms.WAND_LENGTH, _solve_projections, camera_params=False
    ),
    'lm': _MethodSpec(CostTerms.COMPREHENSIVE, _camera_solver()),
    # reprojection-only BA: its cost leaves the 7-dof gauge free, which the weak Tikhonov
    # prior pins (the similarity then moves the result into the frame's gauge)
    'sba': _MethodSpec(CostTerms.BUNDLE, _camera_solver(ridge=True, gauge='frame+wand')),
    'reproj-wand': _MethodSpec(CostTerms.REPROJECTION_WAND, _camera_solver(gauge='frame')),
    '3d-wand': _MethodSpec(CostTerms.THREE_D_WAND, _camera_solver()),
    'dlt': _MethodSpec(CostTerms.COMPREHENSIVE, _solve_dlt, camera_params=False),
}
"""Every :data:`Method` and how it runs (the module docstring's table)."""


_NO_SKEW = np.array([[1.0, 0.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])


def _warm_vector(
    problem: CostProblem, x0: Array, wand: WandSamples, warm: WarmStart, start_rig: Rig
) -> Array | None:
    """(n_params,) AIRLS's start from ``warm``: its cameras, its wand points for the
    frames it had, the others' triangulated by its cameras (those that cannot be keep
    ``x0``'s); None when ``warm`` is of another camera model or camera count.

    ``wand``: the samples ``problem`` was built of (its frames: those valid, in order).
    """
    nc = problem.n_camera_params
    if not np.array_equal(warm.free, problem.free) or warm.x.size != nc + 6 * warm.frame.size:
        return None
    x = x0.copy()
    x[:nc] = warm.x[:nc]
    pts = x[nc:].reshape(-1, 2, 3)
    _, new_i, old_i = np.intersect1d(problem.frame, warm.frame, return_indices=True)
    pts[new_i] = warm.x[nc:].reshape(-1, 2, 3)[old_i]
    rest = setdiff(problem.n_frames, new_i)
    if rest.size:
        rig = rig_from_params(full_camera_params(x, problem), start_rig)
        c = len(rig.cameras)
        rows = np.flatnonzero(wand.valid)[rest]  # the problem's frames among the samples'
        X, ok = triangulate(
            rig.cameras, wand.uv_px[rows].reshape(-1, c, 2), wand.mask[rows].reshape(-1, c)
        )
        both = ok.reshape(-1, 2).all(axis=1)
        pts[rest[both]] = X.reshape(-1, 2, 3)[both]
    return x


def refine(
    initial_rig: Rig,
    static_samples: StaticSamples,
    wand_samples: WandSamples,
    static_object: StaticObject,
    wand_length_mm: float,
    *,
    method: str = 'airls',
    config: RefineConfig | None = None,
    progress: _Report | None = None,
    warm_start: WarmStart | None = None,
    ml_step: bool = True,
) -> RefineResult:
    """Refine an initial rig on the static frame and the wand (paper section 2.3.2).

    Args:
        initial_rig: the static stage's rig (normalised DLT, eq. 1-3).
        static_samples: mean centroids of the frame markers, rig camera order.
        wand_samples: matched wand frames, rig camera order.
        static_object: the three-axis frame.
        wand_length_mm: the wand's centre distance (eq. 15).
        method: one of :data:`METHODS`.
        config: settings (defaults: :class:`RefineConfig`).
        progress: ``progress(text, done, total)`` per pass of the solver: each AIRLS
            reweighting iteration (eq. 17-21, ``done`` of ``max_iterations``), the
            maximum-likelihood polish, an LM solve.
        warm_start: ``airls`` only: a refinement of nearly the same samples done already
            (:attr:`RefineResult.warm`, the last pass of match-refine-rematch): AIRLS
            starts where that one's reweighting ended, with the weights of its errors
            there (its wand points for the frames it had, the others triangulated by its
            cameras). The cost is the same (ridge, bounds and prior centred on the
            conditioned ``initial_rig``); only the reweightings that would walk from the
            initial rig to there again are left out.
        ml_step: False: ``airls`` (with ``config.polish``) stops after AIRLS, its
            result's :attr:`RefineResult.ml_step` runs the maximum-likelihood step
            later (the same calls: the result is that of ``ml_step=True``, bit for bit);
            a refinement whose rig only re-matches the samples leaves it out. No effect
            on the other methods.

    Returns:
        The refined rig with before/after statistics, history, status and timing.

    Raises:
        ConfigError: unknown method or invalid settings.
        ObservationError: samples that do not match the rig.
        CalibrationError: too few wand frames, a camera without observations, or a
            refined camera that is not a valid camera.
    """
    spec = _METHODS.get(method)  # type: ignore[call-overload]
    if spec is None:
        raise ConfigError(f'refine: unknown method {method!r}; choose one of {list(METHODS)}')
    cfg = config if config is not None else RefineConfig()
    terms = cfg.terms if cfg.terms is not None else spec.terms
    if method == 'airls-projection':
        terms = terms & (CostTerms.STATIC | CostTerms.WAND_LENGTH)
        if not terms:
            raise ConfigError(
                'airls-projection: the terms must include a static term or '
                'wand_length (it has no wand reprojection)'
            )
    t0 = time.perf_counter()
    start_rig = initial_rig
    if cfg.condition_start and spec.camera_params:
        start_rig = condition_initial_rig(
            initial_rig, static_samples, static_object, zero_skew='skew' in cfg.camera_model.fixed
        )
    elif 'skew' in cfg.camera_model.fixed and spec.camera_params:
        # a fixed skew is a zero skew (OpenCV, anipose, CameraInfo have none), not the DLT's
        start_rig = Rig(tuple(c.replace(K=np.array(c.K) * _NO_SKEW) for c in initial_rig.cameras))
    problem, x0 = build_problem(
        start_rig,
        static_samples,
        wand_samples,
        static_object,
        wand_length_mm,
        terms=terms,
        camera_model=cfg.camera_model,
        min_wand_frames=cfg.min_wand_frames,
    )
    start: _Start | None = None
    if warm_start is not None and method == 'airls':
        xw = _warm_vector(problem, x0, wand_samples, warm_start, start_rig)
        start = None if xw is None else (xw, warm_start.damping)
    solved = spec.solve(problem, x0, cfg, initial_rig, progress, start)
    if ml_step and solved.ml_step is not None:
        solved = solved.ml_step()
    elapsed = time.perf_counter() - t0

    def result(solved: _Solved, elapsed: float) -> RefineResult:
        # the statistics are computed when read: a re-matching's earlier refinements are
        # never read
        step = solved.ml_step
        pending = step is not None
        statistics = BeforeAfter.of(
            initial_rig, solved.rig, static_samples, wand_samples, static_object, wand_length_mm
        )
        message = solved.message + ('; maximum-likelihood step not run yet' if pending else '')
        if _log.isEnabledFor(logging.INFO):
            before, after = statistics.before, statistics.after
            _log.info(
                'refine %s: %s (%s) in %.3f s; wand length %.4f -> %.4f mm, static %.4f -> '
                '%.4f mm',
                method,
                solved.status,
                message,
                elapsed,
                before.wand_length_mm.mean,
                after.wand_length_mm.mean,
                before.static_mm.mean,
                after.static_mm.mean,
            )
        later: Callable[[], RefineResult] | None = None
        if step is not None:
            run = step

            def finish() -> RefineResult:
                t1 = time.perf_counter()
                done = run()
                return result(done, elapsed + time.perf_counter() - t1)

            later = finish
        return RefineResult(
            method=method,
            rig=solved.rig,
            statistics=statistics,
            history=solved.history,
            status=solved.status,
            message=message,
            iterations=solved.iterations,
            time_s=elapsed,
            x=solved.x,
            cost=solved.cost,
            warm=(
                None
                if solved.warm is None
                else WarmStart(problem.frame, solved.warm.x, problem.free, solved.warm.damping)
            ),
            ml_step=later,
        )

    return result(solved, elapsed)


def finish_refine(result: RefineResult) -> RefineResult:
    """``result`` with its maximum-likelihood step run when :func:`refine` left it out
    (``ml_step=False``): the result of ``refine`` with ``ml_step=True`` on the same
    arguments, bit for bit; ``result`` itself when it has none to run."""
    return result if result.ml_step is None else result.ml_step()
