"""The recommended steps of ``safe_step_sizes`` / ``lqr-meta check`` are descent steps below the
stability limits (issue 19: "the recommended alpha is not a descent step").

The sets are seeded; the 2x2 set ``similar_systems(2, 2, 5, spread=0.25, rng=11)`` from ``K = 0``
is the issue's case: at 0.9 x the stability limit along ``-grad L(K)`` exact MAML leaves the
stabilizing set within 60 iterations, at the recommended alpha it descends at every step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqr_meta_analysis import examples, lqr, maml
from lqr_meta_analysis.certify import CheckOptions, check_meta_learnability, lemma1
from lqr_meta_analysis.certify.lemma1 import DESCENT_C, DESCENT_GAMMA, DESCENT_PATH_STEPS, safe_step_sizes
from lqr_meta_analysis.errors import NotStabilizingError
from lqr_meta_analysis.generate import similar_systems

ETA_CHECK = 1e-5  # lqr-meta check's default inner step


@pytest.fixture(scope="module")
def issue_case():
    S = similar_systems(2, 2, 5, spread=0.25, rng=11)
    K0 = np.zeros((2, 2))
    return S, K0, safe_step_sizes(S, K0, eta=ETA_CHECK)


def _exact_maml(S, K, alpha, eta, iterations):
    """``L(K_n)`` of ``K_{n+1} = K_n - alpha grad L(K_n)`` (inf once K or an adapted gain
    destabilizes), with the sufficient-decrease margins ``L_n - L_{n+1} - c alpha ||g_n||^2``."""
    L = [maml.meta_objective(S, K, eta)]
    margins = []
    for _ in range(iterations):
        g = maml.meta_gradient(S, K, eta)
        K = K - alpha * g
        try:
            L.append(maml.meta_objective(S, K, eta))
        except NotStabilizingError:
            L.append(math.inf)
            break
        margins.append(L[-2] - L[-1] - DESCENT_C * alpha * float(np.sum(g * g)))
    return L, margins


def _first_exit(rho_of, t_hi, n_grid=4000, tol=1e-12):
    """Independent ``t* = sup{t : rho(t') < 1 for t' in [0, t]}``: a grid for the first ``t``
    with ``rho >= 1``, then bisection."""
    grid = np.linspace(0.0, t_hi, n_grid + 1)
    bad = next((t for t in grid[1:] if rho_of(t) >= 1.0), None)
    assert bad is not None, "no exit found on the grid"
    lo, hi = bad - t_hi / n_grid, bad
    while hi - lo > tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rho_of(mid) < 1.0 else (lo, mid)
    return 0.5 * (lo + hi)


def test_recommended_alpha_gives_sufficient_decrease_at_K_and_along_the_run(issue_case):
    """L(K - alpha grad L) <= L(K) - c alpha ||grad L||^2 (c = 1 - gamma/2 = 1/4) at K, and at every
    one of 60 exact MAML iterations from K, at the recommended eta and at the check's eta."""
    S, K0, rec = issue_case
    assert rec.alpha is not None and rec.alpha_rule == "descent"
    for eta in (rec.eta, ETA_CHECK):
        g = maml.meta_gradient(S, K0, eta)
        drop = maml.meta_objective(S, K0, eta) - maml.meta_objective(S, K0 - rec.alpha * g, eta)
        assert drop >= DESCENT_C * rec.alpha * float(np.sum(g * g)) > 0
        L, margins = _exact_maml(S, K0, rec.alpha, eta, DESCENT_PATH_STEPS)
        assert len(L) == DESCENT_PATH_STEPS + 1 and all(math.isfinite(v) for v in L)
        assert min(margins) >= -1e-12 * L[0]  # every step: sufficient decrease
        assert all(b < a for a, b in zip(L, L[1:], strict=False))
    # alpha <= gamma / ell with ell >= the curvature of L at K0 along -grad L (a lower bound on ell)
    g = maml.meta_gradient(S, K0, rec.eta)
    u = g / np.linalg.norm(g)
    h = 1e-5
    dg = maml.meta_gradient(S, K0 + h * u, rec.eta) - maml.meta_gradient(S, K0 - h * u, rec.eta)
    curv = float(np.sum(dg * u)) / (2 * h)
    assert rec.alpha_curvature >= curv * (1 - 1e-4)
    assert rec.alpha * rec.alpha_curvature <= DESCENT_GAMMA * (1 + 1e-9)
    assert DESCENT_C == pytest.approx(1 - DESCENT_GAMMA / 2) and 1 <= DESCENT_GAMMA < 2


def test_the_recommendation_is_not_the_stability_limit_again(issue_case):
    """0.9 x the stability limit (the old recommendation) does not descend on this set: exact
    MAML at it raises L or leaves the stabilizing set within 60 iterations. The recommendation is
    well below it, and the limit is still reported, as a limit."""
    S, K0, rec = issue_case
    old = 0.9 * rec.alpha_max
    L_old, _ = _exact_maml(S, K0, old, rec.eta, DESCENT_PATH_STEPS)
    assert not all(b < a for a, b in zip(L_old, L_old[1:], strict=False))
    assert max(L_old) > L_old[0]
    assert rec.alpha < 0.5 * old
    assert "0.9 x the stability limit" in rec.why and "is a limit, not the recommendation" in rec.why
    assert "measured, not certified" in rec.why


def test_descent_test_rejects_the_stability_step(issue_case):
    """The path test itself: at 0.9 x the limit it fails (no sufficient decrease or the path leaves
    the stable set); at the recommended alpha it passes all steps with a curvature below gamma/alpha."""
    S, K0, rec = issue_case
    bad = lemma1._path(S, K0, rec.eta, 0.9 * rec.alpha_max, DESCENT_PATH_STEPS)
    assert not bad["ok"] and bad["steps_taken"] < DESCENT_PATH_STEPS
    good = lemma1._path(S, K0, rec.eta, rec.alpha, DESCENT_PATH_STEPS)
    assert good["ok"] and good["steps_taken"] == DESCENT_PATH_STEPS and good["inner_descent"]
    assert rec.alpha * good["curvature"] <= DESCENT_GAMMA * (1 + 1e-12)
    assert good["objective_end"] < good["objective_start"]
    (p0, *_rest) = rec.descent["paths"]
    assert p0["eta"] == rec.eta and p0["alpha"] == rec.alpha
    assert p0["objective_end"] == pytest.approx(good["objective_end"], rel=1e-12)


def test_stated_limits_equal_independent_directional_radii(issue_case):
    """alpha_max = min_i t*_i along -grad L(K) (at eta_used_for_alpha) and eta_max_at_K =
    min_i t*_i along -grad J_i(K), against a grid + bisection on rho."""
    S, K0, rec = issue_case
    assert rec.eta_used_for_alpha == ETA_CHECK  # below the eta limit here
    gL = maml.meta_gradient(S, K0, rec.eta_used_for_alpha)
    t_alpha = _first_exit(lambda t: max(lqr.spectral_radius(s, K0 - t * gL) for s in S), 2.0 * rec.alpha_max)
    assert rec.alpha_max == pytest.approx(t_alpha, rel=1e-6)
    t_eta = min(
        _first_exit(lambda t, s=s: lqr.spectral_radius(s, K0 - t * lqr.gradient(s, K0)),
                    2.0 * p["eta_max_at_K"])
        for s, p in zip(S, rec.per_system, strict=True)
    )
    assert rec.eta_max_at_K == pytest.approx(t_eta, rel=1e-6)
    assert rec.eta_max == min(rec.eta_max_at_K, rec.eta_max_perturbed)
    assert rec.eta <= 0.9 * rec.eta_max * (1 + 1e-15) and rec.alpha <= 0.9 * rec.alpha_max


def test_recommended_eta_decreases_every_J_i():
    """With a tiny ZO radius the perturbed-gain limit is loose and the descent step binds:
    eta <= gamma / max_i ||nabla^2 J_i(K)|| and every J_i drops by c eta ||grad J_i||^2."""
    S = examples.load("paper-1x1")
    K = np.zeros((S.k, S.d))
    rec = safe_step_sizes(S, K, r=1e-6)
    assert rec.eta_rule == "descent" and rec.eta < 0.9 * rec.eta_max
    assert rec.eta <= DESCENT_GAMMA / max(lqr.hessian_norm(s, K) for s in S)
    assert rec.eta * rec.eta_curvature <= DESCENT_GAMMA * (1 + 1e-12)
    for s in S:
        g = lqr.gradient(s, K)
        assert lqr.cost(s, K) - lqr.cost(s, K - rec.eta * g) >= DESCENT_C * rec.eta * float(np.sum(g * g))
    # the stability cap binds when the perturbed-gain limit is the tight one (default r)
    rec2 = safe_step_sizes(S, K)
    assert rec2.eta_rule == "stability" and rec2.eta == pytest.approx(0.9 * rec2.eta_max, rel=1e-15)


def test_meta_point_is_maml_objective_and_gradient():
    S = similar_systems(3, 2, 4, spread=0.25, rng=5)
    K = 0.05 * np.ones((2, 3))
    for eta in (0.0, 1e-4):
        p = lemma1._meta_point(S, K, eta)
        assert p is not None
        assert p.L == pytest.approx(maml.meta_objective(S, K, eta), rel=1e-14)
        np.testing.assert_allclose(p.g, maml.meta_gradient(S, K, eta), rtol=1e-13, atol=0)
        # the adapted closed loops (reused by the stationary-point descent) are at K - eta grad J_i(K)
        for s, cl in zip(S, p.adapted, strict=True):
            Kp = K - eta * lqr.gradient(s, K)
            np.testing.assert_array_equal(cl.K, Kp)
            assert cl.cost == pytest.approx(lqr.cost(s, Kp), rel=1e-14)
    assert lemma1._meta_point(S, 50 * np.ones((2, 3)), 1e-4) is None
    with pytest.raises(NotStabilizingError, match="adapted gain"):  # K stabilizes, an adapted gain not
        lemma1._meta_point_or_raise(S, K, 1e3)


def test_hessian_max_is_the_largest_eigenvalue_of_the_fd_hessian(issue_case):
    """For k d = 4 the Lanczos space is the whole space: lambda_max equals the largest
    eigenvalue of the dense central-difference Hessian of L (built here independently)."""
    S, K0, rec = issue_case
    eta, h = rec.eta, 1e-6
    n = K0.size
    H = np.empty((n, n))
    for j in range(n):
        E = np.zeros(n)
        E[j] = h
        E = E.reshape(K0.shape)
        dg = maml.meta_gradient(S, K0 + E, eta) - maml.meta_gradient(S, K0 - E, eta)
        H[:, j] = (dg / (2 * h)).ravel()
    lam = float(np.linalg.eigvalsh(0.5 * (H + H.T))[-1])
    got = lemma1._hessian_max(S, K0, eta, lemma1._fd_step(rec.r_max, K0))
    assert got == pytest.approx(lam, rel=1e-3)
    assert rec.descent["paths"][0]["hessian_max_start"] == pytest.approx(lam, rel=1e-3)


def test_check_reports_limits_and_rules_beside_the_descent_steps():
    """``recommended`` in the check JSON: the descent steps, the limits (equal to lemma1.step_sizes'),
    the rules; the summary prints the limits as limits."""
    from lqr_meta_analysis.cli._check import format_summary

    S = examples.load("paper-2x2")
    res = check_meta_learnability(S, options=CheckOptions.quick(), rng=0)
    d = res.to_dict(provenance=False)
    rec, steps = d["recommended"], d["lemma1"]["step_sizes"]
    assert rec["alpha"] == steps["alpha"] and rec["eta"] == steps["eta"]
    assert rec["alpha_limit"] == steps["alpha_max"] and rec["eta_limit"] == steps["eta_max"]
    assert rec["alpha_rule"] == steps["alpha_rule"] and rec["eta_rule"] == steps["eta_rule"]
    assert rec["alpha"] < 0.9 * rec["alpha_limit"] and rec["alpha_rule"] == "descent"
    K = np.array(d["witness_gain"])
    L, margins = _exact_maml(S, K, rec["alpha"], rec["eta"], DESCENT_PATH_STEPS)
    assert min(margins) >= -1e-12 * L[0]
    text = format_summary(d)
    assert f"alpha < {rec['alpha_limit']:.4g}" in text and "stability limits (not recommendations)" in text


def test_not_stabilizing_gain_has_no_rules():
    from lqr_meta_analysis.systems import LQRSystem, SystemSet

    S = SystemSet([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[0.5]], [[1.0]])])
    rec = safe_step_sizes(S, [[0.0]])
    assert rec.alpha is None and rec.alpha_rule == "none" and rec.eta_rule == "none"
    assert rec.to_dict()["descent"] == {}
