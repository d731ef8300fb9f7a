"""Tests of learning.steps: the norm test, the variance-aware step, the trust region, choose_steps."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from lqr_meta_analysis import examples, lqr, maml
from lqr_meta_analysis.certify.lemma1 import DESCENT_GAMMA, safe_step_sizes
from lqr_meta_analysis.errors import ValidationError
from lqr_meta_analysis.generate import similar_systems
from lqr_meta_analysis.learning import TrainConfig, estimate_meta_gradient
from lqr_meta_analysis.learning.steps import (
    AUTO_GAMMA,
    HORIZON_TOLERANCE,
    INNER_DISPLACEMENT,
    TRUST_RTOL,
    ProbeOptions,
    choose_horizon,
    choose_steps,
    hf_sample_sizes,
    horizon_bias_bound,
    norm_test_sample_size,
    rollout_horizon,
    rollouts_per_iteration,
    trust_step,
    variance_aware_step,
)
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks import as_task
from lqr_meta_analysis.tasks.protocol import DIVERGENCE_BOUND

#: The certified ball is ``1 /`` the H-infinity level at which the bounded-real LMI passed, tried
#: first at the norm's upper bound ``x (1 + 1e-6)`` (certify._radii.hinf_norm).
CERT_RTOL = 1e-5
#: Two-sided normal quantile of the Monte Carlo checks: each fails with probability ~6e-5 (CLT).
Z = 4.0


# ----------------------------------------------------------------------------------- norm test


@pytest.mark.parametrize(
    "v,g,theta", [(100.0, 2.0, 0.5), (101.0, 2.0, 0.5), (3.7e4, 21.3, 0.5), (1e-3, 7.0, 0.1), (5.0, 0.3, 0.9)]
)
def test_norm_test_sample_size_is_the_closed_form(v, g, theta):
    """D = ceil(tr Var / (theta^2 ||g||^2)), Byrd et al. eq. (3.12): it passes (3.9), D - 1 does not."""
    D = norm_test_sample_size(v, g, theta=theta)
    assert D == max(1, math.ceil(v / (theta**2 * g**2)))
    assert v / D <= theta**2 * g**2
    assert D == 1 or v / (D - 1) > theta**2 * g**2


def test_norm_test_bounds_and_degenerate_cases():
    assert norm_test_sample_size(100.0, 2.0, theta=0.5, minimum=150) == 150
    assert norm_test_sample_size(100.0, 2.0, theta=0.5, maximum=40) == 40
    assert norm_test_sample_size(0.0, 2.0, theta=0.5, minimum=7) == 7  # no noise: the minimum
    assert norm_test_sample_size(1.0, 0.0, theta=0.5, maximum=99) == 99  # no signal: the maximum


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"per_sample_trace_variance": -1.0}, "per_sample_trace_variance"),
        ({"grad_norm": math.nan}, "grad_norm"),
        ({"theta": 0.0}, "theta"),
        ({"minimum": 0}, "minimum"),
        ({"minimum": 5, "maximum": 4}, "above maximum"),
    ],
)
def test_norm_test_rejects_bad_input(kwargs, match):
    args = {"per_sample_trace_variance": 1.0, "grad_norm": 1.0, "theta": 0.5} | kwargs
    with pytest.raises(ValidationError, match=match):
        norm_test_sample_size(**args)


def test_norm_test_sample_size_holds_for_a_simulated_zo_estimator():
    """A two-point ZO estimator of a quadratic with noisy costs: the term of U ~ Unif(S_r) is
    ``(n / (2 r^2)) (f(x + U) - f(x - U) + eps) U = (n / r^2) <g, U> U + (n / (2 r^2)) eps U``,
    mean ``g`` and per-sample ``tr Var = (n - 1) ||g||^2 + n^2 s^2 / (4 r^2)`` (E U U^T = r^2 I / n).
    With the norm test's D, ``E ||g_hat - g||^2 = tr Var / D`` lies in
    ``((D - 1) / D theta^2 ||g||^2, theta^2 ||g||^2]``; the mean over R replicates is checked
    against both ends, ``Z`` standard errors wide (probabilistic, fixed seed)."""
    rng = np.random.default_rng(0)
    n, r, s, theta, R = 6, 0.05, 0.02, 0.5, 4000
    g = rng.standard_normal(n)
    v = (n - 1) * g @ g + n**2 * s**2 / (4 * r**2)
    D = norm_test_sample_size(v, float(np.linalg.norm(g)), theta=theta)
    U = rng.standard_normal((R, D, n))
    U *= r / np.linalg.norm(U, axis=2, keepdims=True)
    eps = s * rng.standard_normal((R, D))
    terms = (n / r**2) * (U @ g)[..., None] * U + (n / (2 * r**2)) * eps[..., None] * U
    err2 = np.sum((terms.mean(axis=1) - g) ** 2, axis=1)
    mse, se = err2.mean(), err2.std(ddof=1) / math.sqrt(R)
    target = theta**2 * (g @ g)
    assert 20 < D < 200  # the case exercises the rule
    assert mse <= target + Z * se
    assert mse >= (D - 1) / D * target - Z * se
    # the per-sample variance is what the estimator's terms show
    assert np.sum(terms.reshape(-1, n).var(axis=0)) == pytest.approx(v, rel=0.02)


# ------------------------------------------------------------------------- variance-aware step


def test_variance_aware_step_closed_form():
    assert variance_aware_step(10.0, 2.0, 4.0) == pytest.approx(1 / (10 * (1 + 4.0 / 4.0)))
    assert variance_aware_step(10.0, 2.0, 0.0) == pytest.approx(0.1)  # the paper's 1 / L
    assert variance_aware_step(10.0, 2.0, 0.0, gamma=1.5) == pytest.approx(0.15)
    assert variance_aware_step(10.0, 0.0, 1.0) == 0.0


def _expected_decrease(ell: float, g2: float, V: float, a: float) -> float:
    """``f(K) - E f(K - a g_hat)`` for ``f = (ell / 2) ||K||^2`` and an unbiased ``g_hat``."""
    return a * g2 - ell * a * a / 2 * (g2 + V)


@pytest.mark.parametrize("gamma", [1.0, 1.5])
def test_variance_aware_step_expected_decrease(gamma):
    """On ``f = (ell/2) ||K||^2`` (the smoothness bound is attained) the expected decrease at
    ``a = gamma / (ell (1 + V / ||g||^2))`` is exactly ``(1 - gamma / 2) a ||g||^2``; ``gamma = 1``
    maximizes it, and at ``2 / (ell (1 + V / ||g||^2))`` it is 0 (the constant of the derivation).
    A Monte Carlo of the noisy step agrees within Z standard errors."""
    rng = np.random.default_rng(1)
    ell, n, R = 40.0, 4, 200_000
    K = rng.standard_normal(n)
    g = ell * K
    sd = np.array([3.0, 1.0, 0.5, 2.0])
    V, g2 = float(np.sum(sd**2)), float(g @ g)
    a = variance_aware_step(ell, math.sqrt(g2), V, gamma=gamma)
    assert _expected_decrease(ell, g2, V, a) == pytest.approx((1 - gamma / 2) * a * g2, rel=1e-12)
    a1 = variance_aware_step(ell, math.sqrt(g2), V)
    best = _expected_decrease(ell, g2, V, a1)
    assert best > max(_expected_decrease(ell, g2, V, a1 * f) for f in (0.9, 1.1))
    assert _expected_decrease(ell, g2, V, 2 * a1) == pytest.approx(0.0, abs=1e-12 * g2 * a1)
    g_hat = g + sd * rng.standard_normal((R, n))
    drop = ell / 2 * (K @ K - np.sum((K - a * g_hat) ** 2, axis=1))
    assert abs(drop.mean() - (1 - gamma / 2) * a * g2) <= Z * drop.std(ddof=1) / math.sqrt(R)


@pytest.mark.parametrize(
    "args,kwargs,match",
    [((0.0, 1.0, 1.0), {}, "ell"), ((1.0, -1.0, 1.0), {}, "grad_norm"), ((1.0, 1.0, math.inf), {}, "trace"),
     ((1.0, 1.0, 1.0), {"gamma": 2.0}, "gamma")],
)
def test_variance_aware_step_rejects_bad_input(args, kwargs, match):
    with pytest.raises(ValidationError, match=match):
        variance_aware_step(*args, **kwargs)


def test_auto_gamma_is_checks_descent_gamma():
    """With no noise choose_steps' step is check's descent step gamma / ell."""
    assert AUTO_GAMMA == DESCENT_GAMMA


# ----------------------------------------------------------------------------------- trust region


@pytest.mark.parametrize("a,b,K,G", [(0.5, 1.0, 0.0, -1.0), (0.5, 1.0, 0.0, 1.0), (1.3, -2.0, -0.6, 0.7),
                                     (-0.9, 0.5, -0.2, -3.0)])
@pytest.mark.parametrize("fraction", [0.3, 1.0])
def test_trust_step_scalar_closed_form(a, b, K, G, fraction):
    """x+ = a x + b u, u = -K x: ``A(t) = a - b (K - t G) = a_K + t b G`` is stable while
    ``|a_K + t b G| < 1``, so ``t* = (1 - a_K) / (b G)`` for ``b G > 0``, ``(1 + a_K) / |b G|``
    otherwise; the ball is ``(1 - |a_K|) / |b|`` (``|(z - a_K)^{-1} b|`` peaks at ``z = sign a_K``)."""
    aK = a - b * K
    t_star = (1 - aK) / (b * G) if b * G > 0 else (1 + aK) / abs(b * G)
    tr = trust_step([LQRSystem([[a]], [[b]])], [[K]], [[G]], fraction=fraction)
    assert tr.certified
    ball = (1 - abs(aK)) / abs(b)
    assert ball * (1 - CERT_RTOL) <= tr.radius <= ball
    assert tr.distance == pytest.approx(t_star * abs(G), rel=10 * TRUST_RTOL)
    assert tr.step == pytest.approx(fraction * t_star, rel=10 * TRUST_RTOL)
    assert tr.step * abs(G) <= fraction * tr.distance * (1 + 1e-15)
    assert tr.max_rho == pytest.approx(abs(aK + tr.step * b * G), rel=1e-12) and tr.max_rho < 1


def _rho(s: LQRSystem, K: np.ndarray) -> float:
    return float(max(abs(np.linalg.eigvals(s.A - s.B @ K))))


def test_trust_step_never_leaves_the_stabilizing_set():
    """On a generated (3, 2) set and random directions: the step travels ``fraction x distance``,
    its end stabilizes every model, the distance is at least the certified ball and is the
    boundary (just beyond it a model is destabilized), and the ball's points are stabilizing."""
    S = similar_systems(3, 2, 5, spread=0.25, rng=np.random.default_rng(3))
    rng = np.random.default_rng(4)
    K = np.zeros((2, 3))
    for _ in range(5):
        G = rng.standard_normal((2, 3))
        tr = trust_step(S, K, G, fraction=0.5)
        gn = np.linalg.norm(G)
        assert tr.certified and tr.radius <= tr.distance
        assert tr.step * gn == pytest.approx(0.5 * tr.distance, rel=1e-12)
        assert max(_rho(s, K - tr.step * G) for s in S) == pytest.approx(tr.max_rho) and tr.max_rho < 1
        assert max(_rho(s, K - 2 * tr.step * G * (1 + 1e-6)) for s in S) >= 1  # the boundary is there
        Delta = rng.standard_normal((200, 2, 3))
        Delta *= 0.999 * tr.radius / np.linalg.norm(Delta, axis=(1, 2), keepdims=True)
        assert all(_rho(s, K + D) < 1 for s in S for D in Delta)


def test_trust_step_degenerate_cases():
    S = [LQRSystem([[0.5]], [[1.0]])]
    zero = trust_step(S, [[0.0]], [[0.0]], fraction=0.5)
    assert zero.step == math.inf and zero.max_rho == pytest.approx(0.5)
    unstable = trust_step(S, [[-1.0]], [[1.0]], fraction=0.5)  # a_K = 1.5
    assert unstable.step == 0.0 and not unstable.certified and "not stabilizing" in unstable.how
    never = trust_step([LQRSystem([[0.5]], [[0.0]])], [[0.0]], [[1.0]], fraction=0.5)  # B = 0
    assert never.radius == math.inf and never.step == math.inf
    with pytest.raises(ValidationError, match="fraction"):
        trust_step(S, [[0.0]], [[1.0]], fraction=1.5)
    with pytest.raises(ValidationError, match="direction G"):
        trust_step(S, [[0.0]], [[1.0, 2.0]], fraction=0.5)


# -------------------------------------------------------------------------------------- choose_steps


@pytest.mark.parametrize(
    "method,extra", [("zo", {}), ("zo", {"baseline": True, "common_noise": 3}), ("zo2", {}),
                     ("zo", {"batch_size": 3})]
)
def test_rollouts_per_iteration_is_what_the_estimator_spends(method, extra):
    S = examples.load("paper-2x2")
    opts = TrainConfig(method=method, num_meta_samples=5, num_inner_samples=4, **extra).estimator_options()
    est = estimate_meta_gradient(S, np.zeros((2, 2)), eta=1e-5, options=opts, rng=0)
    batch = opts.batch_size if opts.batch_size is not None else len(S)
    assert rollouts_per_iteration(opts, batch) == est.rollouts


@pytest.fixture(scope="module")
def paper2x2():
    return examples.load("paper-2x2")


@pytest.fixture(scope="module")
def zo2_choice(paper2x2):
    return choose_steps(paper2x2, np.zeros((2, 2)), TrainConfig(method="zo2"), rng=0)


def test_choose_steps_model_free_rules(zo2_choice):
    """zo2 on paper-2x2: identified models (never the true ones), D by the norm test at the
    measured numbers, alpha the smaller of the descent and the variance-aware step."""
    ch = zo2_choice
    assert ch.models == "identified" and "identified" in ch.why["radius"]
    theta = ProbeOptions().theta
    assert ch.trace_variance == pytest.approx(ch.per_sample_trace_variance / ch.num_meta_samples, rel=0.2)
    assert ch.trace_variance <= theta**2 * ch.grad_norm**2
    assert ch.num_meta_samples - 1 < ch.per_sample_trace_variance * 1.2 / (theta**2 * ch.grad_norm**2)
    alpha_var = variance_aware_step(ch.smoothness, ch.grad_norm, ch.trace_variance, gamma=AUTO_GAMMA)
    assert ch.alpha <= alpha_var * (1 + 1e-12) and ch.alpha <= AUTO_GAMMA / ch.smoothness
    cost = rollouts_per_iteration(
        TrainConfig(method="zo2").replace(num_meta_samples=ch.num_meta_samples,
                                          num_inner_samples=ch.num_inner_samples).estimator_options(), 5)
    assert ch.rollouts_per_iteration == cost <= rollouts_per_iteration(TrainConfig(method="zo2")
                                                                       .estimator_options(), 5)
    assert set(ch.why) == {"models", "radius", "eta", "alpha", "num_meta_samples", "num_inner_samples",
                           "trust_fraction", "horizon"}
    assert all("\n" not in line for line in ch.why.values())


def test_choose_steps_is_deterministic_json_and_applies(paper2x2, zo2_choice):
    again = choose_steps(paper2x2, np.zeros((2, 2)), TrainConfig(method="zo2"), rng=0)
    assert again.to_dict() == zo2_choice.to_dict()
    json.dumps(zo2_choice.to_dict(), allow_nan=False)
    cfg = zo2_choice.apply(TrainConfig(method="zo2", seed=3))
    ch = zo2_choice
    assert (cfg.alpha, cfg.eta, cfg.radius, cfg.num_meta_samples, cfg.num_inner_samples, cfg.trust_region,
            cfg.variance_step, cfg.adaptive_samples, cfg.seed) == (
        ch.descent_alpha, ch.eta, ch.radius, ch.num_meta_samples, ch.num_inner_samples, ch.trust_fraction,
        True, True, 3)
    # the step at K0 is the variance-aware one: the descent step shrunk by 1 + tr Var / ||g||^2
    V, g = ch.trace_variance, ch.grad_norm
    assert ch.alpha == pytest.approx(min(ch.descent_alpha, ch.descent_alpha / (1 + V / g**2)), rel=1e-12)


def test_choose_steps_exact_method_takes_checks_steps(paper2x2):
    K0 = np.zeros((2, 2))
    ch = choose_steps(paper2x2, K0, TrainConfig(method="maml"), rng=0)
    rec = safe_step_sizes(paper2x2, K0)
    assert ch.models == "exact" and (ch.alpha, ch.eta) == (rec.alpha, rec.eta)
    assert (ch.num_meta_samples, ch.num_inner_samples, ch.probe_rollouts) == (100, 100, 0)
    assert ch.grad_norm == pytest.approx(np.linalg.norm(maml.meta_gradient(paper2x2, K0, rec.eta)), rel=1e-12)


def test_choose_steps_budget_caps_the_sample_size(paper2x2):
    ch = choose_steps(paper2x2, np.zeros((2, 2)), TrainConfig(method="zo2", num_meta_samples=20),
                      rng=0, options=ProbeOptions(max_rollouts=300, min_meta_samples=2))
    assert ch.rollouts_per_iteration <= 300 and ch.num_meta_samples == 300 // (5 * 6)
    assert "capped by the budget" in ch.why["num_meta_samples"]
    assert ch.trace_variance > ProbeOptions().theta ** 2 * ch.grad_norm**2  # the test does not pass
    assert ch.alpha == pytest.approx(
        variance_aware_step(ch.smoothness, ch.grad_norm, ch.trace_variance, gamma=AUTO_GAMMA))


def test_choose_steps_rejects_what_it_cannot_choose_for(paper2x2):
    with pytest.raises(ValidationError, match="authors"):
        choose_steps(paper2x2, np.zeros((2, 2)), TrainConfig(method="authors"), rng=0)
    with pytest.raises(ValidationError, match="gain K"):
        choose_steps(paper2x2, np.zeros((2, 3)), TrainConfig(method="zo2"), rng=0)


@pytest.mark.parametrize(
    "kwargs,match",
    [({"theta": -1.0}, "theta"), ({"trust_fraction": 1.5}, "trust_fraction"),
     ({"min_meta_samples": 20, "max_meta_samples": 10}, "above"), ({"max_rollouts": 0}, "max_rollouts"),
     ({"identify_input_noise": 0.0}, "identify_input_noise")],
)
def test_probe_options_reject_bad_values(kwargs, match):
    with pytest.raises(ValidationError, match=match):
        ProbeOptions(**kwargs)


class _CostsOnly:
    """A task with rollout costs only: no trajectories to identify, no model."""

    def __init__(self, system: LQRSystem) -> None:
        self._task = as_task(system)
        self.name, self.d, self.k = self._task.name, self._task.d, self._task.k

    def rollout_costs(self, K, *, horizon, rng, divergence_bound=DIVERGENCE_BOUND):
        return self._task.rollout_costs(K, horizon=horizon, rng=rng, divergence_bound=divergence_bound)


def test_choose_steps_without_trajectories_keeps_the_configured_steps(paper2x2):
    """Nothing to identify: r, eta, alpha stay the config's; M is the smallest that keeps the inner
    noise's displacement of an adapted gain within INNER_DISPLACEMENT r; D from the norm test."""
    tasks = [_CostsOnly(s) for s in paper2x2]
    cfg = TrainConfig(method="zo", eta=3e-5, num_meta_samples=400, num_inner_samples=50)
    ch = choose_steps(tasks, np.zeros((2, 2)), cfg, rng=0)
    assert ch.models == "none" and "no trajectories" in ch.why["models"]
    assert (ch.radius, ch.eta, ch.alpha) == (cfg.radius, cfg.eta, cfg.alpha)
    assert math.isnan(ch.smoothness) and "capped" not in ch.why["num_meta_samples"]
    bound, M = (INNER_DISPLACEMENT * cfg.radius) ** 2, ch.num_inner_samples
    assert 1 < M < 50  # the case exercises the rule
    assert cfg.eta**2 * ch.inner_trace_variance / M <= bound < cfg.eta**2 * ch.inner_trace_variance / (M - 1)
    assert ch.num_meta_samples == norm_test_sample_size(
        ch.per_sample_trace_variance, ch.grad_norm, theta=0.5, minimum=10, maximum=10_000)


# ------------------------------------------------------------------------------------- the horizon


def test_rollout_horizon_closed_form_and_bounds():
    """l = ceil((1 + rho^2) / (tol (1 - rho^2))) at the slowest closed loop, within [minimum, maximum]."""
    slow, fast = LQRSystem([[0.9]], [[1.0]]), LQRSystem([[0.5]], [[1.0]])
    assert rollout_horizon([slow], [[0.0]], minimum=1) == 96  # 1.81 / (0.1 x 0.19) = 95.26
    assert rollout_horizon([fast, slow], [[0.0]], minimum=1) == 96  # the slowest loop decides
    assert rollout_horizon([fast], [[0.0]], minimum=1) == math.ceil(1.25 / (HORIZON_TOLERANCE * 0.75))
    assert rollout_horizon([slow], [[0.0]], tolerance=0.01, minimum=1) == 953
    assert rollout_horizon([fast], [[0.0]]) == 50  # the paper's l is the floor
    assert rollout_horizon([slow], [[0.0]], minimum=1, maximum=60) == 60
    assert horizon_bias_bound(0.9, 96) <= HORIZON_TOLERANCE < horizon_bias_bound(0.9, 95)
    with pytest.raises(ValidationError, match="does not stabilize"):
        rollout_horizon([LQRSystem([[1.1]], [[1.0]])], [[0.0]])
    with pytest.raises(ValidationError, match="above"):
        rollout_horizon([slow], [[0.0]], minimum=10, maximum=5)
    with pytest.raises(ValidationError, match="rho"):
        horizon_bias_bound(1.0, 50)


@pytest.mark.parametrize("sigma0", [1e-9, 0.5, 1.0])
def test_horizon_bias_bound_bounds_the_exact_gradient_bias(sigma0):
    """Scalar a = 0.9 at K = 0 (fixed stage weight), 0 < Sigma0 <= Psi: the relative error of the
    gradient of the exact l-step mean cost (central difference of lqr.expected_rollout_cost) against
    the ergodic gradient is at most the bound, and within 15 % of it (tight as Sigma0 -> 0)."""
    s = LQRSystem([[0.9]], [[1.0]], Sigma0=[[sigma0]])
    g = float(lqr.gradient(s, [[0.0]])[0, 0])
    for l in (20, rollout_horizon([s], [[0.0]], minimum=1), 400):
        h = 1e-6
        g_l = (lqr.expected_rollout_cost(s, [[h]], l) - lqr.expected_rollout_cost(s, [[-h]], l)) / (2 * h)
        bias, bound = abs(g_l - g) / abs(g), horizon_bias_bound(0.9, l)
        assert 0.85 * bound < bias <= bound * (1 + 1e-6), (l, bias, bound)
        if l > 20:
            assert bias <= HORIZON_TOLERANCE * (1 + 1e-6)  # the rule's horizon meets its tolerance


def test_choose_steps_horizon_from_the_identified_contraction(paper2x2):
    """horizon_tolerance > 0: the horizon is the rule's at the slowest loop of the models identified
    around K0 (close to the true one), the same in choose_horizon and choose_steps (same stream), and
    it is applied to the config; tolerance 0 keeps the config's horizon."""
    S = similar_systems(2, 2, 3, spread=0.1, rng=np.random.default_rng(5))
    K0 = np.zeros((2, 2))
    rho = max(max(abs(np.linalg.eigvals(s.A))) for s in S)
    cfg = TrainConfig(method="zo2", steps="auto", horizon_tolerance=0.02, num_meta_samples=20,
                      num_inner_samples=5)
    hc = choose_horizon(S, K0, cfg, tolerance=0.02, rng=0)
    assert hc.models == "identified" and hc.probe_rollouts == ProbeOptions().identify_rollouts * len(S)
    assert hc.max_rho == pytest.approx(rho, abs=0.02)
    assert hc.horizon == max(50, math.ceil(horizon_bias_bound(hc.max_rho, 1) / 0.02))
    assert hc.horizon == pytest.approx(rollout_horizon(S, K0, tolerance=0.02), rel=0.3) and hc.horizon > 50
    ch = choose_steps(S, K0, cfg, rng=0)
    assert ch.horizon == hc.horizon and ch.apply(cfg).horizon == hc.horizon
    assert "horizon_tolerance 0.02" in ch.why["horizon"] and "identified" in hc.why
    off = choose_horizon(S, K0, cfg, tolerance=0.0, rng=0)
    assert (off.horizon, off.models, off.probe_rollouts) == (50, "none", 0)
    assert choose_steps(paper2x2, K0, TrainConfig(method="maml", horizon=70), rng=0).horizon == 70


# ---------------------------------------------------------------------- the Hessian-free budget split


def _hf_config(S, **changes):
    n = 8 * S.d * S.k
    return TrainConfig(method="zo_hf", directions="orthogonal", common_noise=1000, num_meta_samples=n,
                       num_inner_samples=n, radius=0.05, eta=1e-5).replace(**changes)


def test_hf_sample_sizes_split_the_budget(paper2x2):
    """M: the fewest whole frames (>= 2) with eta sqrt(v_in / M) <= 0.1 r; D: the most whole frames
    within the configured queries. At a small eta M is two frames; at an eta where the displacement
    rule binds (4.5 frames needed) it is five."""
    from lqr_meta_analysis.learning.hessian_free import hf_rollouts_per_task

    K0, f = np.zeros((2, 2)), 4
    cfg = _hf_config(paper2x2)
    small = hf_sample_sizes(paper2x2, K0, cfg, rng=0)
    assert small.num_inner_samples == 2 * f and small.num_meta_samples % f == 0
    opts = cfg.estimator_options()
    cost = lambda D, M: hf_rollouts_per_task(  # noqa: E731
        dataclasses.replace(opts, num_meta_samples=D, num_inner_samples=M), 2, 2)
    budget = hf_rollouts_per_task(opts, 2, 2)
    D, M = small.num_meta_samples, small.num_inner_samples
    assert small.rollouts_per_task == cost(D, M) <= budget < cost(D + f, M)
    assert D > cfg.num_meta_samples and small.probe_rollouts > 0
    v_in, bound = small.inner_trace_variance, INNER_DISPLACEMENT * cfg.radius
    eta = math.sqrt(4.5 * f * bound**2 / v_in)  # the rule asks for 18 directions: 5 frames
    big = hf_sample_sizes(paper2x2, K0, cfg.replace(eta=eta), rng=0)
    assert big.inner_trace_variance == v_in  # the probe runs at eta = 0
    assert big.num_inner_samples == 5 * f
    assert eta * math.sqrt(v_in / (5 * f)) <= bound < eta * math.sqrt(v_in / (4 * f))
    assert hf_sample_sizes(paper2x2, K0, cfg.replace(eta=100 * eta), rng=0).num_inner_samples == 8 * f  # cap
    with pytest.raises(ValidationError, match="zo_hf"):
        hf_sample_sizes(paper2x2, K0, TrainConfig(method="zo2"), rng=0)
