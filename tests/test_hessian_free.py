"""The Hessian-free zeroth-order MAML meta-gradient (learning/hessian_free.py): exact against
eq. (refinedgrad) with the ergodic oracle, unbiased from rollouts (a statistical bound), its
Hessian-vector products against lqr.hessian_vector_product, its rollout count in closed form
and its variance estimate against the spread of independent estimates.

Tolerances: with the ergodic oracle, the two-point variant and full orthogonal frames every
zeroth-order gradient is exact up to the odd third-order term, ``O(r^2)``, and the central
difference up to ``O(delta^2)``; the statistical tests use ``Z_SIGMA`` standard errors
estimated from the samples (failure probability ~1e-6 each by the normal approximation).
"""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import examples, lqr, maml
from lqr_meta_analysis.errors import ValidationError
from lqr_meta_analysis.learning import hessian_free as hf
from lqr_meta_analysis.learning.hessian_free import (
    estimate_hessian_vector_product,
    estimate_meta_gradient_hf,
    hf_rollouts_per_task,
)
from lqr_meta_analysis.learning.options import EstimatorOptions
from lqr_meta_analysis.systems import LQRSystem

Z_SIGMA = 5.0
S = examples.load("paper-2x2")
K0 = np.zeros((2, 2))
#: two-point, full orthogonal frames (dk = 4), the ergodic oracle: exact up to O(r^2)
EXACT = {"oracle": "ergodic", "variant": "two_point", "directions": "orthogonal", "common_noise": 0}


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.parametrize("eta", [1.7e-5, 1e-3])
def test_ergodic_oracle_gives_the_exact_meta_gradient_up_to_r_squared(eta: float) -> None:
    """At eta = 1e-3 the Hessian term is 2.6 ||grad L|| (first-order MAML is 256 % off), so a
    dropped or mis-scaled Hessian-vector product fails; halving r = delta cuts the error by
    about 4 (at least 2.5), the O(r^2) law."""
    G = maml.meta_gradient(S, K0, eta)
    errors = []
    for r in (2e-3, 1e-3):
        est = estimate_meta_gradient_hf(
            S, K0, eta=eta, num_meta_samples=4, num_inner_samples=4, radius=r, rng=0, **EXACT
        )
        errors.append(rel(est.gradient, G))
    assert errors[1] < 2e-3
    assert errors[0] / errors[1] > 2.5
    assert rel(maml.meta_gradient(S, K0, eta, first_order=True), G) > 100 * errors[1]


def test_hessian_vector_products_match_the_exact_ones() -> None:
    W = np.array([[1.0, 2.0], [3.0, -1.0]])
    for s in S:
        exact = lqr.hessian_vector_product(s, K0, W)
        est = estimate_hessian_vector_product(s, K0, W, num_inner_samples=4, radius=1e-3, rng=1, **EXACT)
        assert rel(est.gradient, exact) < 1e-3, s.name
        assert est.rollouts == 16  # two sides, two-point, 4 directions


def test_rollout_estimate_is_unbiased_for_the_noise_free_one() -> None:
    """The mean of ``N = 150`` rollout estimates (baseline, orthogonal frames, a noise path per
    frame) on two systems equals the same estimator with the ``expected`` oracle (the exact
    mean of each rollout cost: same smoothing, same horizon) within ``Z_SIGMA`` standard
    errors per entry (about 7 % of the entries: a bias of a third is caught); that one is
    averaged over 20 draws of the frames (two-point, so its own spread is O(r^2))."""
    N, eta, r = 150, 1.7e-5, 0.05
    opts = {"num_meta_samples": 8, "num_inner_samples": 8, "radius": r}
    ref = np.mean(
        [
            estimate_meta_gradient_hf(
                S[2:4], K0, eta=eta, oracle="expected", variant="two_point", rng=q, **opts
            ).gradient
            for q in range(20)
        ],
        axis=0,
    )
    est = np.array([estimate_meta_gradient_hf(S[2:4], K0, eta=eta, rng=q, **opts).gradient for q in range(N)])
    se = est.std(axis=0, ddof=1) / np.sqrt(N)
    assert np.all(np.abs(est.mean(axis=0) - ref) < Z_SIGMA * se + 1e-3 * np.abs(ref))


@pytest.mark.parametrize(
    ("options", "per_task"),
    [
        # 3 q(M) + q(D): two-point q(n) = 2n
        ({"variant": "two_point", "directions": "iid", "common_noise": 0}, 3 * 2 * 6 + 2 * 10),
        # one-point q(n) = n
        ({"variant": "one_point", "directions": "iid", "common_noise": 0}, 3 * 6 + 10),
        # baseline without common noise: one centre query
        ({"variant": "baseline_subtracted", "directions": "orthogonal", "common_noise": 0}, 3 * 7 + 11),
        # baseline, frames of 4 on their own paths: ceil(6/4) = 2 and ceil(10/4) = 3 centres
        ({"variant": "baseline_subtracted", "directions": "orthogonal", "common_noise": 1000}, 3 * 8 + 13),
        # baseline, every direction its own block, at most 3 paths
        ({"variant": "baseline_subtracted", "directions": "iid", "common_noise": 3}, 3 * 9 + 13),
    ],
)
def test_rollout_count_closed_form(options: dict, per_task: int) -> None:
    opts = EstimatorOptions(num_meta_samples=10, num_inner_samples=6, radius=0.05, batch_size=3, **options)
    est = estimate_meta_gradient_hf(S, K0, eta=1e-5, options=opts, rng=2)
    assert hf_rollouts_per_task(opts, 2, 2) == per_task
    assert est.rollouts == 3 * per_task and len(est.batch) == 3


def test_trace_variance_matches_the_spread_of_independent_estimates() -> None:
    """With a noise path per frame the frames are independent, so the batch-means estimate is
    unbiased: its mean over ``N = 300`` estimates equals the empirical trace of the covariance
    within ``Z_SIGMA`` combined standard errors (about 0.35 of it). The check is sharp:
    per-direction spreads (ignoring the frames) over-state it 8-fold here."""
    N = 300
    opts = EstimatorOptions(
        num_meta_samples=40,
        num_inner_samples=8,
        radius=0.05,
        variant="baseline_subtracted",
        directions="orthogonal",
        common_noise=1000,
    )
    ests = [estimate_meta_gradient_hf(S[:2], K0, eta=1e-3, options=opts, rng=q) for q in range(N)]
    G = np.array([e.gradient.ravel() for e in ests])
    sq = ((G - G.mean(axis=0)) ** 2).sum(axis=1) * N / (N - 1)
    tv = np.array([e.trace_variance for e in ests])
    se = np.hypot(sq.std(ddof=1), tv.std(ddof=1)) / np.sqrt(N)
    assert abs(sq.mean() - tv.mean()) < Z_SIGMA * se
    np.testing.assert_allclose([e.per_sample_trace_variance for e in ests], 40 * tv)


def test_one_noise_path_per_part_leaves_the_variance_unknown() -> None:
    est = estimate_meta_gradient_hf(
        S, K0, eta=1e-5, num_meta_samples=8, num_inner_samples=8, common_noise=1, rng=0
    )
    assert np.isnan(est.trace_variance)


def test_a_task_whose_queries_all_diverge_contributes_nothing() -> None:
    unstable = LQRSystem([[2.0]], [[1.0]], name="unstable")
    est = estimate_meta_gradient_hf(
        unstable, [[0.0]], eta=1e-3, num_meta_samples=4, num_inner_samples=4, rng=0
    )
    assert est.used == 0 and np.all(est.gradient == 0.0) and est.diverged == est.rollouts


def test_same_seed_same_estimate_and_options_equal_keywords() -> None:
    kw = {"num_meta_samples": 8, "num_inner_samples": 4, "batch_size": 2}
    a = estimate_meta_gradient_hf(S, K0, eta=1e-5, rng=5, **kw)
    b = estimate_meta_gradient_hf(S, K0, eta=1e-5, rng=5, **kw)
    c = estimate_meta_gradient_hf(
        S,
        K0,
        eta=1e-5,
        rng=5,
        options=EstimatorOptions(
            variant="baseline_subtracted", directions="orthogonal", common_noise=1000, **kw
        ),
    )
    assert np.array_equal(a.gradient, b.gradient) and np.array_equal(a.gradient, c.gradient)
    assert a.batch == b.batch


def test_bad_input_is_refused_with_one_line() -> None:
    with pytest.raises(ValidationError, match="eta must be finite and >= 0"):
        estimate_meta_gradient_hf(S, K0, eta=-1.0)
    with pytest.raises(ValidationError, match="not both"):
        estimate_meta_gradient_hf(S, K0, eta=1e-5, options=EstimatorOptions(), radius=0.1)
    with pytest.raises(ValidationError, match="keywords are EstimatorOptions fields"):
        estimate_meta_gradient_hf(S, K0, eta=1e-5, num_samples=3)
    with pytest.raises(ValidationError, match="hvp_step must be a finite number > 0"):
        estimate_meta_gradient_hf(S, K0, eta=1e-5, hvp_step=0.0)
    with pytest.raises(ValidationError, match="K has shape"):
        estimate_meta_gradient_hf(S, np.zeros((3, 2)), eta=1e-5)


def test_frames_are_signed_copies_of_one_haar_frame_and_their_sums_are_the_generic_ones() -> None:
    """Every block of dk directions is the member's frame with its columns' signs redrawn, so
    orthonormal at radius r (U U^T = r^2 I); the mean and variance from the per-block products
    equal those of the generic per-direction code (_weighted_mean, _mean_variance), with
    partial blocks, diverged terms, shared and unshared paths."""
    s, opts = S[0], EstimatorOptions(directions="orthogonal", radius=0.1)
    rng = np.random.default_rng(0)
    base = hf._base_frame(s, opts, rng)
    for n, G in ((10, 1000), (12, 2), (7, 0)):
        V, signs = hf._directions(s, n, opts, base, rng)
        for b in range(0, n - 3, 4):
            F = V[b : b + 4].reshape(4, 4)
            assert np.allclose(F @ F.T, 0.01 * np.eye(4))
            assert np.allclose(np.abs(F), np.abs(base.reshape(4, 4)))
        coef, ok = rng.standard_normal(n), rng.random(n) > 0.2
        block = np.arange(n) // 4
        groups = block % G if G else block
        fast = hf._mean_and_variance(coef, ok, V, groups, signs, base)
        slow = hf._mean_and_variance(coef, ok, V, groups, None, None)
        assert np.allclose(fast[0], slow[0], rtol=1e-12, atol=0) and fast[1] == slow[1]
        assert fast[2] == pytest.approx(slow[2], rel=1e-12)


def test_stationary_estimate_has_no_finite_horizon_bias() -> None:
    """Horizon l = 40 on two systems (rho(A) = 0.9 and 0.73, Sigma0 = I): the mean of N = 150
    plain estimates misses the ergodic meta-gradient by the start transient (13 %, about 4.5
    standard errors per entry: the test requires 3), the stationary one (late window + path
    control variate) is within Z_SIGMA standard errors per entry and within 8 % (the late
    window's own transient, rho^(2 l / 2) ~ 1.5 %, and the control's O(1/P) bias)."""
    N, eta = 150, 1.7e-5
    T = S[2:4]
    G = maml.meta_gradient(T, K0, eta)
    kw = {"num_meta_samples": 40, "num_inner_samples": 4, "radius": 0.05, "horizon": 40}
    means = {}
    for stationary in (False, True):
        est = np.array(
            [
                estimate_meta_gradient_hf(T, K0, eta=eta, rng=q, stationary=stationary, **kw).gradient
                for q in range(N)
            ]
        )
        se = est.std(axis=0, ddof=1) / np.sqrt(N)
        means[stationary] = (est.mean(axis=0), se)
    plain, st = means[False], means[True]
    assert np.all(np.abs(plain[0] - G) > 3 * plain[1])
    assert np.all(np.abs(st[0] - G) < Z_SIGMA * st[1])
    assert rel(st[0], G) < 0.08 < rel(plain[0], G)


def test_stationary_rollout_count_and_options() -> None:
    opts = EstimatorOptions(num_meta_samples=10, num_inner_samples=4, radius=0.05, **hf.HF_DEFAULTS)
    est = estimate_meta_gradient_hf(S, K0, eta=1e-5, options=opts, rng=3, stationary=True)
    # 3 (4 + 1) + (10 + 3) + ceil(sqrt(5) 3) = 7 centres of the control mean
    assert hf_rollouts_per_task(opts, 2, 2, stationary=True) == 3 * 5 + 13 + 7
    assert est.rollouts == len(S) * (3 * 5 + 13 + 7) and np.all(np.isfinite(est.gradient))
    with pytest.raises(ValidationError, match="stationary=True needs variant='baseline_subtracted'"):
        estimate_meta_gradient_hf(S, K0, eta=1e-5, variant="two_point", stationary=True)
