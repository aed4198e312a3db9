"""The LM's Cholesky solve in numpy (``_cho_solve``): scipy's to rounding, None when the
damped system is not positive definite (the rejected step)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import mocap_calib.core.refine.lm as lm
from mocap_calib.core.refine.lm import (
    _TRIANGULAR_BLOCK,
    DenseSystem,
    _cho_solve,
    _triangular_solve,
    _upper_cholesky,
)


def _spd(rng: np.random.Generator, n: int, decades: float) -> np.ndarray:
    """(n, n) positive definite, condition ~10^(2 decades) (columns scaled)."""
    A = rng.standard_normal((2 * n + 3, n)) * np.logspace(0, decades, n)
    return A.T @ A


@pytest.mark.parametrize('n', [1, 5, _TRIANGULAR_BLOCK - 1, _TRIANGULAR_BLOCK,
                               _TRIANGULAR_BLOCK + 1, 56, 112, 224])  # fmt: skip
def test_triangular_solves_equal_scipys(n: int) -> None:
    rng = np.random.default_rng(n)
    U = _upper_cholesky(_spd(rng, n, 3.0))
    b = rng.standard_normal(n)
    for transposed in (False, True):
        got = _triangular_solve(U, b, transposed=transposed)
        ref = scipy.linalg.solve_triangular(U, b, trans='T' if transposed else 'N')
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13 * np.abs(ref).max())


def test_triangular_solve_leaves_its_arguments() -> None:
    rng = np.random.default_rng(2)
    U = _upper_cholesky(_spd(rng, 70, 2.0))
    b = rng.standard_normal(70)
    U0, b0 = U.copy(), b.copy()
    _triangular_solve(U, b, transposed=False)
    _triangular_solve(U, b, transposed=True)
    assert np.array_equal(U, U0) and np.array_equal(b, b0)


@pytest.mark.parametrize('n', [3, 56, 112, 224])
def test_cholesky_solve_equals_scipys_to_rounding(n: int) -> None:
    rng = np.random.default_rng(10 + n)
    for decades in (0.0, 3.0, 6.0):
        S = _spd(rng, n, decades)
        rhs = rng.standard_normal(n)
        got = _cho_solve(S, rhs)
        ref = scipy.linalg.cho_solve(scipy.linalg.cho_factor(S), rhs)
        assert got is not None
        # forward error bound: ~ condition number x unit roundoff
        tol = 1e-14 * np.linalg.cond(S) * np.abs(ref).max()
        np.testing.assert_allclose(got, ref, rtol=0, atol=tol)
        np.testing.assert_allclose(
            S @ got, rhs, rtol=0, atol=1e-9 * np.abs(S).max() * np.abs(got).max()
        )


def test_not_positive_definite_or_not_finite_gives_none() -> None:
    ones = np.ones(3)
    assert _cho_solve(np.diag([1.0, -1.0, 2.0]), ones) is None  # indefinite
    assert _cho_solve(np.zeros((3, 3)), ones) is None  # singular
    assert _cho_solve(np.array([[1.0, 2.0], [2.0, 1.0]]), np.ones(2)) is None
    for i, j in ((1, 1), (0, 2)):  # the upper triangle is read, as scipy's cho_factor
        S = np.eye(3)
        S[i, j] = np.nan
        assert _cho_solve(S, ones) is None
    assert _cho_solve(np.eye(3), np.array([1.0, np.inf, 0.0])) is None
    assert _cho_solve(np.eye(3) * 1e-320, ones) is None  # the step overflows


def test_dense_system_step_equals_scipys() -> None:
    rng = np.random.default_rng(4)
    J = rng.standard_normal((80, 12)) * np.logspace(0, 2, 12)
    r = rng.standard_normal(80)
    system = DenseSystem(J, r)
    H = J.T @ J
    D = np.diag(H)
    for mu in (1e-6, 1e-2, 10.0):
        step = system.solve(mu)
        ref = scipy.linalg.cho_solve(scipy.linalg.cho_factor(H + mu * np.diag(D)), -J.T @ r)
        assert step is not None
        np.testing.assert_allclose(step, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    # a negative damping that makes H + mu D indefinite: the rejected step
    assert system.solve(-2.0) is None


@pytest.mark.parametrize('n', [3, 56, 224])
def test_the_numpy_1_factor_reads_the_same_triangle(
    n: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """numpy < 2 (no ``cholesky(upper=True)``: a colcon install on Ubuntu 24.04's 1.26)
    factors ``S^T``'s lower triangle: the upper triangle of ``S`` is what is read, and the
    factor is numpy 2's to rounding."""
    rng = np.random.default_rng(30 + n)
    S = _spd(rng, n, 3.0)
    lopsided = np.triu(S) + np.tril(rng.standard_normal((n, n)), -1)  # lower triangle junk
    U2 = _upper_cholesky(lopsided) if lm._CHOLESKY_UPPER else None
    monkeypatch.setattr(lm, '_CHOLESKY_UPPER', False)
    U1 = _upper_cholesky(lopsided)
    assert np.array_equal(U1, np.triu(U1))
    np.testing.assert_allclose(U1.T @ U1, S, rtol=0, atol=1e-12 * np.abs(S).max())
    if U2 is not None:
        np.testing.assert_allclose(U1, U2, rtol=0, atol=1e-12 * np.abs(U2).max())
    rhs = rng.standard_normal(n)
    got = _cho_solve(lopsided, rhs)
    assert got is not None
    np.testing.assert_allclose(
        S @ got, rhs, rtol=0, atol=1e-9 * np.abs(S).max() * np.abs(got).max()
    )
