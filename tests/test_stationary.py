"""Tests of Assumption 1.2: exact meta-gradient descent to a stationary point (certify/stationary.py)."""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import LQRSystem, SystemSet, optimal_gain
from lqr_meta_analysis.certify import check_stationary_point, verify_common_stabilizer
from lqr_meta_analysis.lqr import evaluate
from lqr_meta_analysis.maml import meta_gradient, meta_objective

#: Finite-difference step for the stationarity cross-check.
FD_STEP = 1e-5


def test_eta_zero_single_system_reaches_the_lqr_gain():
    """With eta = 0 and one system, L = J, whose unique stationary point is the DARE gain K*."""
    s = LQRSystem([[1.1, 0.3], [0.0, 0.8]], [[1.0], [0.5]], Q=np.diag([1.0, 2.0]))
    K_star, _ = optimal_gain(s)
    K0 = K_star + np.array([[0.1, -0.05]])
    r = check_stationary_point([s], K0, 0.0, tol=1e-9)
    assert r.status == "certified" and "numerically stationary" in r.message
    assert np.allclose(r.K, K_star, atol=1e-7)


def test_two_scalar_systems_stationary_point_is_stationary():
    S = SystemSet([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[1.0]])])
    eta = 0.01
    r = check_stationary_point(S, [[0.8]], eta, tol=1e-8)
    assert r.status == "certified"
    assert np.linalg.norm(meta_gradient(S, r.K, eta)) <= 1e-8
    fd = (meta_objective(S, r.K + FD_STEP, eta) - meta_objective(S, r.K - FD_STEP, eta)) / (2 * FD_STEP)
    assert abs(fd) < 1e-6
    assert r.objective <= r.initial_objective
    assert r.stability_margin == pytest.approx(1 - verify_common_stabilizer(S, r.K).max_rho)
    adapted = [abs(s.A[0, 0] - s.B[0, 0] * (r.K[0, 0] - eta * evaluate(s, r.K).gradient[0, 0])) for s in S]
    assert r.adapted_max_rho == pytest.approx(max(adapted), rel=1e-12)
    objs = [h["objective"] for h in r.history]
    # Armijo: monotone up to rounding
    assert all(b <= a + 1e-13 * abs(a) for a, b in zip(objs, objs[1:], strict=False))


def test_unstable_start_is_inconclusive():
    r = check_stationary_point([LQRSystem([[2.0]], [[1.0]])], [[0.0]], 0.01)
    assert r.status == "inconclusive" and "cannot start" in r.message and "not stabilizing" in r.message


def test_max_iter_reached_is_inconclusive():
    r = check_stationary_point([LQRSystem([[0.9]], [[1.0]])], [[0.0]], 0.01, max_iter=0)
    assert r.status == "inconclusive" and "max_iter" in r.message and r.grad_norm > 1e-6


def test_bad_tolerance():
    with pytest.raises(ValueError, match="tol"):
        check_stationary_point([LQRSystem([[0.9]], [[1.0]])], [[0.0]], 0.01, tol=0.0)


@pytest.mark.parametrize("eta", [-1e-3, float("nan")])
def test_bad_inner_step(eta):
    with pytest.raises(ValueError, match="inner step eta"):
        check_stationary_point([LQRSystem([[0.9]], [[1.0]])], [[0.0]], eta)


def test_from_certified_witness_on_paper_2x2():
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify import certify_common_stabilizer

    S = examples.load("paper-2x2")
    c = certify_common_stabilizer(S, rng=0)
    r = check_stationary_point(S, c.K, 1e-3, tol=1e-6)
    assert r.status == "certified", r.message
    assert np.linalg.norm(meta_gradient(S, r.K, 1e-3)) <= 1e-6
    assert r.stability_margin > 0 and r.adapted_stability_margin > 0


def test_destabilizing_adapted_gain_at_start_is_inconclusive():
    """A = 0.5, B = 1, K = 0: grad J(0) < 0, and eta = 2 / |grad J(0)| puts the adapted gain at
    K - eta grad J = 2, outside the stabilizing interval (-0.5, 1.5)."""
    s = LQRSystem([[0.5]], [[1.0]])
    g = evaluate(s, [[0.0]]).gradient[0, 0]
    assert g < 0
    eta = 2.0 / abs(g)  # adapted gain = 2 > 1.5
    r = check_stationary_point([s], [[0.0]], eta)
    assert r.status == "inconclusive" and "adapted gain" in r.message


def test_adapted_gain_failing_the_recheck_is_not_certified(monkeypatch):
    """The final numpy re-check of the adapted gains is a separate gate: if it fails (forced
    here for one system) a converged run is 'inconclusive' and names that system."""
    from lqr_meta_analysis.certify import stationary as stationary_mod

    real = stationary_mod._adapted_rho

    def fail_second(S, K, eta):
        rhos, oks = real(S, K, eta)
        return rhos, [oks[0], False]

    monkeypatch.setattr(stationary_mod, "_adapted_rho", fail_second)
    S = SystemSet([LQRSystem([[3.0]], [[4.0]], name="a"), LQRSystem([[1.0]], [[1.0]], name="b")])
    r = check_stationary_point(S, [[0.8]], 0.01, tol=1e-8)
    assert r.status == "inconclusive" and r.grad_norm <= 1e-8
    assert "adapted gain of system 'b' not certified stable" in r.message


def test_projected_work_extrapolates_the_log_linear_rate() -> None:
    """From 100 to 10 in 1 unit of work (one decade per unit), tol = 1e-6 is 7 decades away: 7."""
    from lqr_meta_analysis.certify.stationary import projected_work

    assert projected_work(100.0, 10.0, 1e-6, 1.0) == pytest.approx(7.0, rel=1e-12)
    assert projected_work(100.0, 100.0, 1e-6, 1.0) == float("inf")  # no progress
    assert projected_work(100.0, 10.0, 1e-6, 0.0) == float("inf")


def test_a_hopeless_descent_stops_early_and_says_why() -> None:
    """paper-20x10 from the check's witness needs far more than 50 iterations (||grad L|| ~ 2.4
    after 200): with a budget of 50 the descent ends inconclusive, early, by the projection."""
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify import certify_common_stabilizer

    S = examples.load("paper-20x10")
    K = certify_common_stabilizer(S, rng=0, prove=False).K
    r = check_stationary_point(S, K, 1e-5, max_iter=50)
    assert r.status == "inconclusive" and r.stopped_by == "iterations" and r.max_iter == 50
    assert r.iterations < 50 and f"stopped after {r.iterations} of the 50 iterations" in r.message
    assert "reaching tol would take about" in r.message


def test_the_stop_says_which_budget_ended_the_descent() -> None:
    """Converged, the iteration budget, a wall-clock cap (0 s: used up at once) and a start
    where the meta-objective is undefined (an unstable gain)."""
    S = SystemSet([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[1.0]])])
    done = check_stationary_point(S, [[0.8]], 0.01, tol=1e-8)
    assert done.stopped_by == "converged" and done.status == "certified"
    assert 1 < done.iterations
    short = check_stationary_point(S, [[0.8]], 0.01, tol=1e-8, max_iter=1)
    assert short.stopped_by == "iterations" and short.iterations == 1
    assert "max_iter = 1 reached" in short.message
    capped = check_stationary_point(S, [[0.8]], 0.01, tol=1e-8, time_budget=0.0)
    assert capped.stopped_by == "time_limit" and capped.iterations == 0 and capped.status == "inconclusive"
    bad = check_stationary_point(S, [[0.0]], 0.01)
    assert bad.stopped_by == "not_stabilizing" and "cannot start" in bad.message
