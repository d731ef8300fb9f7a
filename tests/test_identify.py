"""Least-squares identification and its high-probability bound (lqr_meta_analysis.sysid.least_squares).

The coverage tests are statistical: over ``SEEDS`` independent data sets the true error may
exceed the bound at most as often as a Binomial(SEEDS, delta) count exceeds its
``1 - ALLOWANCE_P`` quantile; the seeds are fixed, so the tests are deterministic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from lqr_meta_analysis.errors import ShapeError, ValidationError
from lqr_meta_analysis.sysid.least_squares import LAMBDA_GRID, identification_bound, identify

SEEDS = 200
ALLOWANCE_P = 1e-6
#: The self-normalized bound is conservative: eps / ||error|| is about 4-5 at delta = 0.2 here.
#: The median ratio must stay below this (a bound loose by 10x is a bug, e.g. a lost sqrt).
MAX_MEDIAN_LOOSENESS = 10.0

A0 = np.array([[1.01, 0.1], [0.0, 0.9]])
B0 = np.array([[0.0], [1.0]])
K0 = np.array([[0.5, 0.5]])  # stabilizes (A0, B0): closed-loop data from an unstable plant


def simulate(A, B, Psi, N, L, rng, *, K=None, input_noise=1.0, f=None):
    """Rollouts of x+ = A x + B u + w (or f(x, u) + w), u = -K x + s e."""
    d, k = B.shape
    K = np.zeros((k, d)) if K is None else K
    x = np.zeros((N, L + 1, d))
    u = np.zeros((N, L, k))
    x[:, 0] = 0.3 * rng.standard_normal((N, d))
    C = np.linalg.cholesky(Psi)
    for t in range(L):
        u[:, t] = -x[:, t] @ K.T + input_noise * rng.standard_normal((N, k))
        nxt = x[:, t] @ A.T + u[:, t] @ B.T if f is None else f(x[:, t], u[:, t])
        x[:, t + 1] = nxt + rng.standard_normal((N, d)) @ C.T
    return x, u


def _coverage(known: bool, delta: float, N: int, L: int, seeds: int = SEEDS):
    Psi = np.diag([0.01, 0.04])
    exceed, ratios = 0, []
    for seed in range(seeds):
        x, u = simulate(A0, B0, Psi, N, L, np.random.default_rng(seed), K=K0)
        ident = identify(x, u, confidence=1 - delta, noise_cov=Psi if known else None)
        err = np.linalg.norm(np.hstack([ident.A - A0, ident.B - B0]), 2)
        exceed += err > ident.eps
        ratios.append(ident.eps / err)
    return exceed, float(np.median(ratios))


@pytest.mark.parametrize("known", [True, False])
@pytest.mark.parametrize(("N", "L"), [(40, 10), (1, 300)])
def test_bound_coverage(known, N, L):
    """The bound holds at the stated rate (binomial allowance) and is not vacuous."""
    delta = 0.2
    seeds = SEEDS if N > 1 else SEEDS // 2
    exceed, median_ratio = _coverage(known, delta, N, L, seeds)
    allowed = scipy.stats.binom.ppf(1 - ALLOWANCE_P, seeds, delta)
    assert exceed <= allowed
    assert 1.0 < median_ratio < MAX_MEDIAN_LOOSENESS


def test_bound_formula_scalar():
    """eps for d = k = 1 recomputed from the closed form, minimizing over the grid by hand."""
    G = np.array([[400.0, 30.0], [30.0, 250.0]])
    R2 = np.array([0.09])
    delta = 0.05
    w = np.linalg.eigvalsh(G)
    vals = [
        math.sqrt(
            2 * (1 + lam / w[0]) * 0.09
            * (0.5 * math.log(np.prod(1 + w / lam)) + math.log(len(LAMBDA_GRID) / delta))
            / w[0]
        )
        for lam in LAMBDA_GRID
    ]
    eps, lam = identification_bound(G, R2, delta=delta)
    assert eps == pytest.approx(min(vals), rel=1e-12)
    assert lam == LAMBDA_GRID[int(np.argmin(vals))]


def test_bound_shrinks_like_one_over_sqrt_samples():
    """Four times the data: the bound drops by about 2 (up to the log det term)."""
    Psi = 0.01 * np.eye(2)
    rng = np.random.default_rng(1)
    e1 = identify(*simulate(A0, B0, Psi, 50, 10, rng, K=K0), noise_cov=Psi).eps
    e4 = identify(*simulate(A0, B0, Psi, 200, 10, rng, K=K0), noise_cov=Psi).eps
    assert 1.6 < e1 / e4 < 2.4


def test_estimate_matches_lstsq_and_noise_estimate():
    Psi = np.diag([0.01, 0.04])
    x, u = simulate(A0, B0, Psi, 100, 20, np.random.default_rng(2), K=K0)
    ident = identify(x, u)
    Z = np.concatenate([x[:, :-1], u], axis=2).reshape(-1, 3)
    Y = x[:, 1:].reshape(-1, 2)
    Theta = np.linalg.lstsq(Z, Y, rcond=None)[0].T
    np.testing.assert_allclose(np.hstack([ident.A, ident.B]), Theta, rtol=1e-10, atol=1e-12)
    # 2000 samples: the variance estimate is within ~5 standard errors (sqrt(2/2000) ~ 3%)
    np.testing.assert_allclose(np.diag(ident.noise_cov), np.diag(Psi), rtol=0.15)
    assert not ident.noise_known and np.all(ident.noise_bound > np.diag(ident.noise_cov))


def test_linear_gaussian_not_flagged():
    Psi = 0.01 * np.eye(2)
    data = (simulate(A0, B0, Psi, 40, 20, np.random.default_rng(s), K=K0) for s in range(20))
    flagged = sum(identify(x, u, noise_cov=Psi).diagnostics.flagged for x, u in data)
    assert flagged == 0


def test_nonlinear_task_flagged():
    """A sine term with small noise: the residuals are explained by state monomials."""

    def f(x, u):
        return 0.2 * x + 0.3 * np.sin(2 * x) + u @ B0.T

    Psi = 1e-4 * np.eye(2)
    x, u = simulate(A0, B0, Psi, 40, 20, np.random.default_rng(3), f=f)
    diag = identify(x, u).diagnostics
    assert diag.flagged and "nonlinear" in diag.message
    assert diag.nonlinearity_pvalue < 1e-6 and diag.nonlinear_fraction > 0.3


def test_autocorrelated_residuals_flagged():
    """Noise that is a moving average (not independent): the whiteness test rejects."""
    rng = np.random.default_rng(4)
    N, L = 40, 40
    e = rng.standard_normal((N, L + 1, 2)) * 0.1
    w = e[:, 1:] + 0.9 * e[:, :-1]
    x = np.zeros((N, L + 1, 2))
    u = rng.standard_normal((N, L, 1))
    for t in range(L):
        x[:, t + 1] = x[:, t] @ (0.5 * np.eye(2)).T + u[:, t] @ B0.T + w[:, t]
    diag = identify(x, u).diagnostics
    assert diag.flagged and diag.whiteness_pvalue < 1e-6 and "autocorrelated" in diag.message


def test_noise_larger_than_stated_flagged():
    Psi = 0.04 * np.eye(2)
    x, u = simulate(A0, B0, Psi, 40, 20, np.random.default_rng(5), K=K0)
    diag = identify(x, u, noise_cov=0.01 * np.eye(2)).diagnostics
    assert diag.flagged and diag.noise_ratio == pytest.approx(4.0, rel=0.15)


def test_errors():
    x = np.zeros((2, 6, 2))
    with pytest.raises(ShapeError, match=r"u must be \(2, 5, k\)"):
        identify(x, np.zeros((2, 6, 1)))
    with pytest.raises(ValidationError, match="excite every direction"):
        identify(x, np.zeros((2, 5, 1)))
    with pytest.raises(ValidationError, match="need more than"):
        identify(np.ones((1, 3, 2)), np.ones((1, 2, 1)))
    with pytest.raises(ValidationError, match="confidence"):
        identify(x, np.zeros((2, 5, 1)), confidence=1.0)
    bad = np.zeros((2, 6, 2))
    bad[0, 3, 1] = np.nan
    with pytest.raises(ValidationError, match="NaN"):
        identify(bad, np.zeros((2, 5, 1)), name="S1")
