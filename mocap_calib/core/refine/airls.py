"""Adaptive iteratively reweighted least squares (AIRLS), paper eq. 17-21.

One AIRLS iteration k, exactly as section 2.3.2 defines it:

1. errors ``e`` of every static and dynamic error at ``x_k`` (the norms of eq. 10-15);
   balancing factor ``b_k = mean(e_dynamic) / mean(e_static)`` (eq. 17);
2. weighted residual ``sqrt(w_static) * r_static`` and ``sqrt(w_dynamic) * r_dynamic *
   b_k`` (eq. 18), plus the Tikhonov (ridge) rows ``sqrt(ridge) (theta - theta_0) / s``
   toward the initial estimate; minimised by Levenberg-Marquardt within the bounds (eq. 19):
   to ``lm.ftol`` in the first iteration (equal weights, from the initial estimate), by
   at most ``inner_max_iterations`` LM steps in the later ones, warm-started at ``x_k``
   with the damping where the previous solve ended (the weights differ little from the
   previous iteration's: the usual IRLS step);
3. new weights ``w = 1 / (|e(x_{k+1})| + tol_w)`` (eq. 20-21), the first iteration using
   equal weights ``w = 1``;
4. stop when the total error of eq. 16, ``E = sum(e)``, changes by at most ``tol * E``
   (tol = 1e-6, section 3.2).

A vector error (a 3D coordinate or a reprojection) has one weight for its components, so
``||sqrt(w) r||^2 = |e|^2 / (|e| + tol_w) ~ |e|``: AIRLS minimises the *sum of errors* of
eq. 16 (an L1 cost of the norms, Weiszfeld-style IRLS), which is also what makes it
robust to corrupted wand frames.

The loop is generic: the caller gives the residual, the mapping of residual components to
errors and a linearisation that accepts row weights (the Schur system of
:mod:`mocap_calib.core.refine.lm` for the camera model, a dense one for the projection variant).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mocap_calib.core.checks import Span, check_field_types, check_ranges
from mocap_calib.core.errors import ConfigError
from mocap_calib.core.geometry.camera import Array
from mocap_calib.core.refine.lm import LMConfig, NormalSystem, levenberg_marquardt
from mocap_calib.core.refine.parameters import BoolArray, IntArray

__all__ = [
    'AIRLSConfig',
    'AIRLSIteration',
    'AIRLSResult',
    'airls_weights',
    'balancing_factor',
    'errors_from_residual',
    'airls',
]

_log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True, kw_only=True)
class AIRLSConfig:
    """AIRLS settings, validated once.

    Attributes:
        max_iterations: reweighting iterations at most.
        tol: convergence on the relative change of the total error (paper: 1e-6).
        weight_tol: ``tol`` of eq. 20-21 (mm / px / deg). The paper only says "small";
            0.2 (about the centroid noise) keeps inlier weights near-uniform (efficient, fast
            to converge: 8-12 reweightings on the simulated rigs) while a 5-20 px outlier
            still gets ~1/e.
        balance: apply the balancing factor of eq. 17 (False = plain IRLS).
        lm: settings of each inner least-squares solve (eq. 19). Its initial damping is
            1e-6 of diag(J^T J): from the conditioned start (PnP on the frame) the first
            solve's steps are all accepted, and from 1e-4 it spent 4-5 of its 10-11
            iterations lowering the damping by a third each (same optimum, measured with
            ``bench/bench_optimize.py`` on paper4 / ring8 / room16, seeds 1-3); a rejected
            step raises it again.
        inner_max_iterations: LM iterations at most in each reweighting after the first
            (the first, from the initial estimate, runs to ``lm.ftol``); 0 = no cap, None =
            the caller's default (:func:`mocap_calib.core.refine.optimize.refine`: 1 for
            ``airls``, no cap for ``airls-projection``). The weights change little between
            reweightings, so near the solution one (warm-started) Gauss-Newton step per
            reweighting is what IRLS needs: solving each weighted problem to ``lm.ftol``
            spends linearisations that the next reweighting redoes.
    """

    max_iterations: int = 30
    tol: float = 1e-6
    weight_tol: float = 0.2
    balance: bool = True
    lm: LMConfig = field(
        default_factory=lambda: LMConfig(max_iterations=50, ftol=1e-6, initial_damping=1e-6)
    )
    inner_max_iterations: int | None = None

    def __post_init__(self) -> None:
        check_field_types(self, 'airls parameter')
        m = self.max_iterations
        if not (isinstance(m, int) and not isinstance(m, bool) and m >= 1):
            raise ConfigError(f'airls.max_iterations must be an integer >= 1, got {m!r}')
        check_ranges(
            self,
            {'tol': Span(low=0), 'weight_tol': Span(low=0, low_open=True)},
            'airls.{name} must be a finite number {span}, got {value!r}',
        )
        n = self.inner_max_iterations
        if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 0):
            raise ConfigError(
                f'airls.inner_max_iterations must be an integer >= 0 or null, got {n!r}'
            )


@dataclass(frozen=True, slots=True)
class AIRLSIteration:
    """One reweighting iteration (values after its least-squares solve).

    Attributes:
        iteration: 1-based.
        total_error: eq. 16, the sum of every error (mixed units, as the paper).
        static_mean, dynamic_mean: mean error of each group.
        balancing_factor: the b_k used in this iteration's solve (eq. 17).
        cost: the weighted least-squares cost reached.
        lm_iterations: iterations of the inner solve; lm_status its status.
    """

    iteration: int
    total_error: float
    static_mean: float
    dynamic_mean: float
    balancing_factor: float
    cost: float
    lm_iterations: int
    lm_status: str


@dataclass(frozen=True, slots=True)
class AIRLSResult:
    """Outcome of :func:`airls`: x, cost, status (``converged`` / ``max_iterations`` /
    ``stalled``), message, history, iterations, the final per-error weights, and the LM
    damping where the last inner solve ended (to warm-start a following solve)."""

    x: Array
    cost: float
    status: str
    message: str
    history: tuple[AIRLSIteration, ...]
    iterations: int
    weights: Array
    damping: float


def airls_weights(errors: Array, tol: float) -> Array:
    """Per-error weights ``1 / (|e| + tol)`` (paper eq. 20-21).

    Args:
        errors: (E,) errors.
        tol: small positive tolerance.

    Returns:
        (E,) weights.
    """
    return np.asarray(1.0 / (np.abs(errors) + tol), dtype=np.float64)


def balancing_factor(errors: Array, is_dynamic: BoolArray) -> float:
    """``mean(dynamic errors) / mean(static errors)`` (paper eq. 17); 1 if a group is empty
    or the static mean is zero."""
    if not np.any(is_dynamic) or np.all(is_dynamic):
        return 1.0
    ms = float(np.mean(errors[~is_dynamic]))
    md = float(np.mean(errors[is_dynamic]))
    if ms <= 0 or not math.isfinite(ms) or not math.isfinite(md):
        return 1.0
    return md / ms


def errors_from_residual(r: Array, comp_to_error: IntArray, n_errors: int) -> Array:
    """(E,) error norms from residual components (M,) and their error index (M,)."""
    return np.sqrt(np.bincount(comp_to_error, r * r, n_errors))


def airls(
    x0: Array,
    residual: Callable[[Array], Array],
    linearize: Callable[[Array, Array], tuple[Array, NormalSystem]],
    ridge_residual: Callable[[Array], Array],
    comp_to_error: IntArray,
    is_dynamic: BoolArray,
    *,
    lower: Array | None = None,
    upper: Array | None = None,
    config: AIRLSConfig | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    warm_damping: float | None = None,
) -> AIRLSResult:
    """Run AIRLS (eq. 17-21) from ``x0``.

    Args:
        x0: (n,) initial estimate (also the centre of the ridge).
        residual: ``x -> r`` (M,), unweighted data residuals -- pure.
        linearize: ``(x, sqrt_w) -> (r_weighted incl. ridge rows, system)`` -- pure.
        ridge_residual: ``x -> (R,)`` the Tikhonov rows (already scaled).
        comp_to_error: (M,) error index of each residual component.
        is_dynamic: (E,) True for dynamic (wand) errors.
        lower, upper: (n,) bounds.
        config: settings.
        progress: ``progress(text, k, max_iterations)`` before the first reweighting
            iteration (``k`` 0) and after each iteration ``k`` (its total error, balancing
            factor and LM pass); at the end ``progress(text, n, n)``.
        warm_damping: ``x0`` is where AIRLS ended on a nearly equal problem (the last
            pass of match-refine-rematch: a few frames' views differ) and this the LM
            damping its last solve ended at: the first reweighting uses the weights of
            ``x0``'s errors (eq. 20-21) and the capped inner solve from that damping, as
            every later reweighting does. None: the paper's start (equal weights, the
            first solve to ``lm.ftol``).

    Returns:
        The result; ``history`` has one entry per reweighting iteration.
    """
    cfg = config if config is not None else AIRLSConfig()
    n_err = int(is_dynamic.size)
    x = np.array(x0, dtype=np.float64)
    e = errors_from_residual(residual(x), comp_to_error, n_err)
    total = float(e.sum())
    w = np.ones(n_err) if warm_damping is None else airls_weights(e, cfg.weight_tol)
    history: list[AIRLSIteration] = []
    status, message = 'max_iterations', f'reached {cfg.max_iterations} reweighting iterations'
    cost = math.nan
    inner = cfg.lm
    cap = cfg.inner_max_iterations or 0  # None (no caller default) = no cap
    if 0 < cap < cfg.lm.max_iterations:
        inner = dataclasses.replace(cfg.lm, max_iterations=cap)
    lm_cfg = cfg.lm
    mu = cfg.lm.initial_damping
    if warm_damping is not None:
        mu = warm_damping
        lm_cfg = dataclasses.replace(inner, initial_damping=min(mu, cfg.lm.initial_damping))
    if progress is not None:
        progress(f'AIRLS: total error {total:.6g} before reweighting', 0, cfg.max_iterations)
    for k in range(1, cfg.max_iterations + 1):
        b = balancing_factor(e, is_dynamic) if cfg.balance else 1.0
        scale = np.sqrt(w) * np.where(is_dynamic, b, 1.0)
        sqrt_w = scale[comp_to_error]

        def lin(xv: Array, sw: Array = sqrt_w) -> tuple[Array, NormalSystem]:
            return linearize(xv, sw)

        out = levenberg_marquardt(x, lin, lower=lower, upper=upper, config=lm_cfg)
        # warm start of the next solve: its damping where this one ended (never above the
        # configured start). Restarting at lm.initial_damping would spend several steps
        # re-lowering it in the weakly determined directions (narrow-baseline rigs).
        mu = out.history[-1].damping if out.history else mu
        lm_cfg = dataclasses.replace(inner, initial_damping=min(mu, cfg.lm.initial_damping))
        x = out.x
        cost = out.cost
        e = errors_from_residual(residual(x), comp_to_error, n_err)
        new_total = float(e.sum())
        history.append(
            AIRLSIteration(
                iteration=k,
                total_error=new_total,
                static_mean=float(np.mean(e[~is_dynamic])) if np.any(~is_dynamic) else math.nan,
                dynamic_mean=float(np.mean(e[is_dynamic])) if np.any(is_dynamic) else math.nan,
                balancing_factor=b,
                cost=cost,
                lm_iterations=out.iterations,
                lm_status=out.status,
            )
        )
        _log.debug(
            'AIRLS %d: total error %.6g, b=%.4g, LM %s/%d',
            k,
            new_total,
            b,
            out.status,
            out.iterations,
        )
        if progress is not None:
            progress(
                f'AIRLS {k}/{cfg.max_iterations}: total error {new_total:.6g}, b={b:.4g}, '
                f'LM {out.status} after {out.iterations} iterations',
                k,
                cfg.max_iterations,
            )
        w = airls_weights(e, cfg.weight_tol)
        change = abs(new_total - total)
        total = new_total
        if change <= cfg.tol * max(total, 1e-300):
            status = 'converged'
            message = f'total error changed by {change:.3g} <= {cfg.tol:g} * {total:.6g}'
            break
    if progress is not None:
        progress(f'AIRLS {status} after {len(history)} iterations', len(history), len(history))
    return AIRLSResult(
        x=x,
        cost=cost,
        status=status,
        message=message,
        history=tuple(history),
        iterations=len(history),
        weights=w,
        damping=mu,
    )
