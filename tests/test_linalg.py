"""SteinSolver: solutions plugged back into their equations, and against scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from lqr_meta_analysis._core.linalg import SteinSolver, spectral_radius_of, stein

#: Relative residual ||X - F X F^T - C|| / (||X|| + ||C||) accepted: a few ulps times d.
RESIDUAL_RTOL = 1e-13


def _stable(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    F = rng.standard_normal((n, n))
    return F * (rho / spectral_radius_of(F))


def _rel_residual(F, X, C, transpose):
    R = C + (F.T @ X @ F if transpose else F @ X @ F.T) - X
    return np.abs(R).max() / (np.abs(X).max() + np.abs(C).max())


@pytest.mark.parametrize("n", [1, 2, 3, 7, 20])
@pytest.mark.parametrize("transpose", [False, True])
def test_residual_and_scipy_agree(n, transpose):
    rng = np.random.default_rng(n)
    F = _stable(rng, n, 0.97)
    C = rng.standard_normal((n, n))
    C = C @ C.T
    X = SteinSolver(F).solve(C, transpose=transpose)
    assert _rel_residual(F, X, C, transpose) < RESIDUAL_RTOL
    ref = scipy.linalg.solve_discrete_lyapunov(F.T if transpose else F, C)
    assert np.allclose(X, ref, rtol=1e-9, atol=0)


def test_nonsymmetric_right_hand_side():
    rng = np.random.default_rng(5)
    F = _stable(rng, 6, 0.9)
    C = rng.standard_normal((6, 6))
    X = stein(F, C)
    assert _rel_residual(F, X, C, False) < RESIDUAL_RTOL
    assert not np.allclose(X, X.T)  # not forced symmetric when C is not


def test_eigenvalue_near_minus_one_is_refined():
    """Near lambda = -1 the Cayley transform is ill conditioned; refinement restores accuracy.

    Closed form for diagonal F: X_jj = C_jj / (1 - f_j^2). The forward error is limited by the
    conditioning (1 / (1 - f^2) ~ 5e5, so rtol 1e-8); the *residual* is what refinement fixes:
    the unrefined Cayley solve leaves ~3e-11 here, the refined one is at rounding level
    (RESIDUAL_RTOL), for both the plain and the transposed equation."""
    f = np.array([-0.999999, 0.0, 0.5, -0.3])
    F = np.diag(f)
    Qm = np.linalg.qr(np.random.default_rng(0).standard_normal((4, 4)))[0]
    F2 = Qm @ F @ Qm.T
    X = stein(F2, np.eye(4))
    expected = Qm @ np.diag(1.0 / (1.0 - f**2)) @ Qm.T
    assert np.allclose(X, expected, rtol=1e-8)
    solver = SteinSolver(F2)
    for transpose in (False, True):
        Xs = solver.solve(np.eye(4), transpose=transpose)
        assert _rel_residual(F2, Xs, np.eye(4), transpose) < RESIDUAL_RTOL


def test_singular_F():
    """A deadbeat closed loop (F nilpotent) is allowed: X = C + F C F^T for F^2 = 0."""
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    C = np.array([[2.0, 0.5], [0.5, 1.0]])
    assert np.allclose(stein(F, C), C + F @ C @ F.T, rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", [1, 2, 5, 20, 33])
def test_real_schur_is_scipys_to_the_bit(n):
    """The direct dgees call gives scipy.linalg.schur's T and U exactly (same call, same
    workspace), in C and Fortran order; a non-finite matrix raises ValueError as scipy does."""
    from lqr_meta_analysis._core.linalg import real_schur

    rng = np.random.default_rng(10 + n)
    M = rng.standard_normal((n, n))
    for X in (M, np.asfortranarray(M)):
        T, U = real_schur(X)
        T0, U0 = scipy.linalg.schur(X, output="real")
        assert np.array_equal(T, T0) and np.array_equal(U, U0)
    assert np.allclose(U @ T @ U.T, M, rtol=0, atol=1e-12 * n * np.abs(M).max())
    M[0, 0] = np.nan
    with pytest.raises(ValueError, match="infs or NaNs"):
        real_schur(M)
