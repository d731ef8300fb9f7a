"""Statistical and exact tests of the zeroth-order estimators (Algorithms 1 and 2).

In one dimension (d = k = 1) the Frobenius sphere of radius r is the two points {-r, +r}, so
the r-smoothed gradient has the closed form ``grad J_r(K) = (J(K + r) - J(K - r)) / (2 r)``
(one-point mean) and the two-point estimator *equals* it for every draw. This gives exact
targets; the Monte Carlo tolerances below come from stated variance bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import examples, lqr, maml
from lqr_meta_analysis.learning.estimators import estimate_gradient, estimate_meta_gradient, sample_sphere
from lqr_meta_analysis.systems import LQRSystem, SystemSet

Z_SIGMA = 5.0
SCALAR = LQRSystem([[0.8]], [[1.0]], [[2.0]], [[0.5]], [[1.0]], [[1.0]], name="scalar")


def central(f, K: float, r: float) -> float:  # type: ignore[no-untyped-def]
    return (f(K + r) - f(K - r)) / (2 * r)


def test_sphere_samples_have_radius_and_isotropic_second_moment() -> None:
    """``||U||_F = r`` exactly, and ``E[U_ij^2] = r^2 / n`` (n = dk) for the uniform law.

    Variance bound: ``U_ij^2 / r^2 ~ Beta(1/2, (n-1)/2)``, variance ``2 (n-1) / (n^2 (n+2))``;
    with N samples the mean of each entry's square has standard error ``sqrt(var / N) r^2``.
    """
    n_draw, k, d, r = 50_000, 2, 3, 0.05
    U = sample_sphere(n_draw, k, d, r, rng=0)
    np.testing.assert_allclose(np.linalg.norm(U.reshape(n_draw, -1), axis=1), r, rtol=1e-14)
    n = k * d
    se = np.sqrt(2 * (n - 1) / (n**2 * (n + 2)) / n_draw) * r**2
    assert np.all(np.abs((U**2).mean(axis=0) - r**2 / n) < Z_SIGMA * se)
    # off-diagonal second moments vanish: |E U_11 U_12| has the same order of standard error
    assert abs(np.mean(U[:, 0, 0] * U[:, 0, 1])) < Z_SIGMA * r**2 / n / np.sqrt(n_draw) * 2


def test_two_point_scalar_ergodic_equals_smoothed_gradient_exactly() -> None:
    r, K = 0.05, 0.3
    est = estimate_gradient(SCALAR, [[K]], num_samples=7, radius=r, oracle="ergodic", two_point=True, rng=1)
    expected = central(lambda x: lqr.cost(SCALAR, [[x]]), K, r)
    assert est.gradient[0, 0] == pytest.approx(expected, rel=1e-12)
    assert est.rollouts == 14 and est.diverged == 0


def test_one_point_rollout_mean_matches_smoothed_finite_horizon_gradient() -> None:
    """Algorithm 1 with the rollout oracle: its mean is the central difference of
    ``expected_rollout_cost`` at ``K +- r`` (exact in 1-D).

    Variance bound: each sample is ``+- J_hat / r``, so its variance is at most
    ``max_{+-} E[J_hat(K +- r)^2] / r^2``, with ``E[J_hat^2] = Var + mean^2`` computed exactly
    (``exact_rollout_variance`` of test_simulate). M = 100 000 samples at r = 0.1: the second
    assertion needs M >= 44 000 there (a wrong factor dk, 2 or r would be caught).
    """
    from test_simulate import exact_rollout_variance

    r, K, l, M = 0.1, 0.3, 20, 100_000
    est = estimate_gradient(SCALAR, [[K]], num_samples=M, radius=r, horizon=l, rng=2)
    target = central(lambda x: lqr.expected_rollout_cost(SCALAR, [[x]], l), K, r)
    second = max(
        exact_rollout_variance(SCALAR, np.array([[x]]), l) + lqr.expected_rollout_cost(SCALAR, [[x]], l) ** 2
        for x in (K - r, K + r)
    )
    se = np.sqrt(second / r**2 / M)
    assert abs(est.gradient[0, 0] - target) < Z_SIGMA * se
    assert Z_SIGMA * se < 0.25 * abs(target)  # the test can tell a wrong factor (dk, 2, r)


def test_meta_gradient_two_point_scalar_ergodic_is_the_exact_formula() -> None:
    """In 1-D with the ergodic oracle the two-point Algorithm 2 is deterministic:
    ``(J(K+r - eta g(K+r)) - J(K-r - eta g(K-r))) / (2r)`` with ``g`` the central difference."""
    r, K, eta = 0.05, 0.2, 0.01
    J = lambda x: lqr.cost(SCALAR, [[x]])  # noqa: E731
    g = lambda x: central(J, x, r)  # noqa: E731
    expected = (J(K + r - eta * g(K + r)) - J(K - r - eta * g(K - r))) / (2 * r)
    est = estimate_meta_gradient(
        SCALAR,
        [[K]],
        eta=eta,
        num_meta_samples=5,
        num_inner_samples=3,
        radius=r,
        oracle="ergodic",
        two_point=True,
        rng=0,
    )
    assert est.gradient[0, 0] == pytest.approx(expected, rel=1e-11)
    assert est.rollouts == 4 * 5 * 3 + 2 * 5


def test_one_point_meta_gradient_scalar_mean() -> None:
    """One-point Algorithm 2, 1-D, ergodic oracle, M = 1: both the outer ``U = +-r`` and the
    inner ``V = +-r`` take two values, so the estimator's mean is the exact four-term average

    ``(1/(4r)) [J(K+r - eta J(K+2r)/r) + J(K+r + eta J(K)/r) - J(K-r - eta J(K)/r)
    - J(K-r + eta J(K-2r)/r)]``

    (inner estimate ``+J(x+r)/r`` or ``-J(x-r)/r``). Variance bound: each outer sample is
    ``+- J(adapted)/r`` with ``J(adapted)`` one of those four values, so the standard error is
    at most ``max J / (r sqrt(D))``. D = 300 000.
    """
    r, K, eta, D = 0.05, 0.2, 1e-3, 300_000
    J = lambda x: lqr.cost(SCALAR, [[x]])  # noqa: E731
    vals = [
        J(K + r - eta * J(K + 2 * r) / r),
        J(K + r + eta * J(K) / r),
        J(K - r - eta * J(K) / r),
        J(K - r + eta * J(K - 2 * r) / r),
    ]
    target = (vals[0] + vals[1] - vals[2] - vals[3]) / (4 * r)
    est = estimate_meta_gradient(
        SCALAR, [[K]], eta=eta, num_meta_samples=D, num_inner_samples=1, radius=r, oracle="ergodic", rng=3
    )
    se = max(vals) / (r * np.sqrt(D))
    assert abs(est.gradient[0, 0] - target) < Z_SIGMA * se
    assert Z_SIGMA * se < 0.3 * abs(target)
    # the inner noise matters: the naive target with the exact inner mean is far outside the bound
    g = lambda x: central(J, x, r)  # noqa: E731
    naive = (J(K + r - eta * g(K + r)) - J(K - r - eta * g(K - r))) / (2 * r)
    assert abs(naive - target) > Z_SIGMA * se


def test_zo_meta_gradient_aligns_with_exact_meta_gradient_on_paper_2x2() -> None:
    """Ergodic oracle, D = 4000, M = 20: cosine with ``maml.meta_gradient`` > 0.9.

    Variance bound: each outer term has entries of standard deviation at most
    ``(dk/r^2) max_i J_i r / sqrt(dk) ~ 40 max J``; with weights 1/5 over 5 systems and
    D = 4000 the error norm is about 1.5 against an exact norm of 18.5 (cosine ~ 0.99).
    """
    S = examples.load("paper-2x2")
    K = np.zeros((2, 2))
    est = estimate_meta_gradient(
        S, K, eta=1e-5, num_meta_samples=4000, num_inner_samples=20, oracle="ergodic", rng=0
    )
    G = maml.meta_gradient(S, K, 1e-5)
    cos = float(np.sum(G * est.gradient) / (np.linalg.norm(G) * np.linalg.norm(est.gradient)))
    assert cos > 0.9
    assert est.rollouts == 5 * (4000 * 20 + 4000)


def test_diverged_queries_are_excluded_from_the_mean() -> None:
    """a = 0.99, K = 0, r = 0.05: K - r is unstable (a - b(K-r) = 1.04), K + r is stable. The
    ergodic oracle flags every -r sample; the surviving mean is exactly ``J(K + r) / r``."""
    s = LQRSystem([[0.99]], [[1.0]])
    est = estimate_gradient(s, [[0.0]], num_samples=50, radius=0.05, oracle="ergodic", rng=4)
    assert 0 < est.diverged < 50
    assert est.gradient[0, 0] == pytest.approx(lqr.cost(s, [[0.05]]) / 0.05, rel=1e-12)


def test_outer_samples_whose_inner_estimate_all_diverged_are_excluded() -> None:
    """a = 0 (stable for |K| < 1), K = 0, r = 0.9, M = 1, ergodic oracle: K_d = +-0.9 is stable,
    and its single inner query K_d + V is unstable (|K| = 1.8) exactly when V has the sign of
    U_d (probability 1/2), otherwise it is K = 0. A failed inner estimate has no surviving
    sample, so that outer sample must be dropped even though K_d itself (the adapted gain with
    g = 0) is stable: ``used = D - inner_diverged``. A surviving sample adapts to
    +-(r + eta J(0) / r) (stable), contributing +-J(r + eta J(0)/r) / r."""
    s = LQRSystem([[0.0]], [[1.0]], name="a0")
    D, r, eta = 40, 0.9, 0.01
    est = estimate_meta_gradient(
        s, [[0.0]], eta=eta, num_meta_samples=D, num_inner_samples=1, radius=r, oracle="ergodic", rng=2
    )
    assert 0 < est.inner_diverged < D and est.outer_diverged == 0
    assert est.used == D - est.inner_diverged
    J_ad = lqr.cost(s, [[r + eta * lqr.cost(s, [[0.0]]) / r]])
    # the mean of +-J_ad / r over the survivors: an integer multiple of J_ad / (r * used)
    m = est.gradient[0, 0] * r * est.used / J_ad
    assert m == pytest.approx(round(m), abs=1e-9) and abs(m) <= est.used


def test_batch_is_drawn_from_p_with_replacement() -> None:
    S = SystemSet([SCALAR.replace(name="a"), SCALAR.replace(name="b", A=[[0.5]])], weights=[0.0, 1.0])
    est = estimate_meta_gradient(
        S, [[0.0]], eta=0.0, num_meta_samples=3, num_inner_samples=2, batch_size=4, oracle="ergodic", rng=0
    )
    assert est.batch == ("b",) * 4
    np.testing.assert_allclose(est.batch_weights, 0.25)
    np.testing.assert_allclose(est.gradient, est.per_system.mean(axis=0))


def test_same_seed_same_estimate() -> None:
    S = examples.load("paper-2x2")
    a = estimate_meta_gradient(
        S, np.zeros((2, 2)), eta=1e-5, num_meta_samples=20, num_inner_samples=10, rng=9
    )
    b = estimate_meta_gradient(
        S, np.zeros((2, 2)), eta=1e-5, num_meta_samples=20, num_inner_samples=10, rng=9
    )
    assert np.array_equal(a.gradient, b.gradient)


def test_unknown_oracle_is_rejected() -> None:
    with pytest.raises(ValueError, match="oracle must be one of"):
        estimate_gradient(SCALAR, [[0.0]], oracle="exact")


def test_nonpositive_sample_count_is_rejected() -> None:
    with pytest.raises(ValueError, match="num_meta_samples must be a positive integer"):
        estimate_meta_gradient(SCALAR, [[0.0]], eta=1e-5, num_meta_samples=0)


def test_negative_eta_is_rejected() -> None:
    with pytest.raises(ValueError, match="eta must be finite and >= 0"):
        estimate_meta_gradient(SCALAR, [[0.0]], eta=-1.0)


def test_two_point_pairs_with_both_sides_diverged_are_dropped_silently() -> None:
    """a = 2, K = 0, r = 0.05: both K + r and K - r are unstable, so every pair is dropped (the
    costs are inf on both sides; no ``inf - inf`` warning, which pytest turns into an error)."""
    s = LQRSystem([[2.0]], [[1.0]])
    est = estimate_gradient(s, [[0.0]], num_samples=8, radius=0.05, oracle="ergodic", two_point=True, rng=1)
    assert est.diverged == 16
    assert est.gradient[0, 0] == 0.0


def test_two_point_pairs_with_one_side_diverged_are_dropped() -> None:
    """a = 0.99, K = 0, r = 0.05: of K +- U (U = +-r) exactly one side is unstable
    (|0.99 + 0.05| >= 1), so each pair has one diverged query and none survives: the estimate is
    0 by convention, never +-inf from the finite side alone, and ``diverged`` counts one per pair."""
    s = LQRSystem([[0.99]], [[1.0]])
    est = estimate_gradient(s, [[0.0]], num_samples=8, radius=0.05, oracle="ergodic", two_point=True, rng=1)
    assert est.diverged == 8 and est.rollouts == 16
    assert est.gradient[0, 0] == 0.0


@pytest.mark.parametrize("variant", [{}, {"baseline": True}])
def test_trace_variance_matches_the_spread_of_independent_estimates(variant: dict) -> None:
    """``trace_variance`` is unbiased for ``tr Var(gradient)`` with i.i.d. directions and
    independent noise: its mean over ``N = 500`` independent estimates (two systems, weights
    1/2, so a missing square on the weights doubles it) equals the empirical trace of the
    covariance of those estimates within ``Z_SIGMA`` combined standard errors (each the
    sample standard deviation of its summands over ``sqrt(N)``; failure probability ~1e-6
    by the normal approximation)."""
    S = examples.load("paper-2x2")[:2]
    N, D = 500, 20
    ests = [
        estimate_meta_gradient(
            S, np.zeros((2, 2)), eta=1e-3, num_meta_samples=D, num_inner_samples=10, rng=s, **variant
        )
        for s in range(N)
    ]
    G = np.array([e.gradient.ravel() for e in ests])
    sq = ((G - G.mean(axis=0)) ** 2).sum(axis=1) * N / (N - 1)  # mean(sq) = empirical tr Var
    tv = np.array([e.trace_variance for e in ests])
    se = np.hypot(sq.std(ddof=1), tv.std(ddof=1)) / np.sqrt(N)
    assert abs(sq.mean() - tv.mean()) < Z_SIGMA * se
    assert all(e.used == 2 * D for e in ests)  # nothing diverged: one term is D times the mean's
    np.testing.assert_allclose([e.per_sample_trace_variance for e in ests], D * tv, rtol=1e-12)


def test_trace_variance_needs_two_surviving_terms() -> None:
    est = estimate_meta_gradient(
        SCALAR, [[0.0]], eta=1e-3, num_meta_samples=1, num_inner_samples=4, oracle="ergodic", rng=0
    )
    assert est.used == 1 and np.isnan(est.trace_variance) and np.isnan(est.per_sample_trace_variance)
    two = estimate_meta_gradient(
        SCALAR, [[0.0]], eta=1e-3, num_meta_samples=2, num_inner_samples=4, oracle="ergodic", rng=0
    )
    assert two.trace_variance > 0 and two.per_sample_trace_variance == pytest.approx(2 * two.trace_variance)
