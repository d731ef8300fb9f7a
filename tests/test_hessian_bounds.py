"""Tests of certify.hessian_bounds (paper Lemmas 3 and 4; issue 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqr_meta_analysis import lqr, maml
from lqr_meta_analysis.certify.hessian_bounds import (
    ROUNDING_RTOL,
    lemma3_check,
    lemma4_check,
    search_counterexamples,
)
from lqr_meta_analysis.systems import LQRSystem, SystemSet


def _scalar_cost(a, b, q, r, psi, k):
    return psi * (q + r * k**2) / (1 - (a - b * k) ** 2)


def test_lemma3_printed_bound_is_false_scalar_counterexample():
    """A = 0.5, B = Q = R = Psi = 1, K = 0: J'' = 296/27 > 2 c1 + 4 c2 = 232/27.

    The exact second derivative is checked against a central finite difference of the closed-form
    scalar cost ``J(k) = psi (q + r k^2) / (1 - (a - b k)^2)``.
    """
    s = LQRSystem([[0.5]], [[1.0]])
    c = lemma3_check(s, [[0.0]])
    h = 1e-4
    fd = (
        _scalar_cost(0.5, 1, 1, 1, 1, h)
        - 2 * _scalar_cost(0.5, 1, 1, 1, 1, 0)
        + _scalar_cost(0.5, 1, 1, 1, 1, -h)
    ) / h**2
    assert c.exact == pytest.approx(fd, rel=1e-6)
    assert c.exact == pytest.approx(296 / 27, rel=1e-12)
    # c1 = (1 + J) J, J = 4/3; c3 = J * (0 + 0.5 J); c2 = c3 * 0.5 * J
    J = 4 / 3
    assert (c.c1, c.c3, c.c2) == pytest.approx(((1 + J) * J, 0.5 * J**2, 0.25 * J**3), rel=1e-12)
    assert c.bound == pytest.approx(232 / 27, rel=1e-12)
    assert not c.holds and c.ratio == pytest.approx(37 / 29, rel=1e-12)
    # the corrected bound 2 c1 + 8 sqrt(m) c2 holds, and is attained here (tight)
    assert c.corrected_holds and c.corrected_bound == pytest.approx(c.exact, rel=1e-12)


def test_lemma3_corrected_bound_holds_on_random_instances():
    rng = np.random.default_rng(2024)
    worst_paper, worst_corr, n = 0.0, 0.0, 0
    for d, k in [(1, 1), (2, 1), (2, 2), (3, 2), (4, 3), (5, 5)]:
        for _ in range(25):
            M = rng.standard_normal((d, d))
            s = LQRSystem(
                rng.standard_normal((d, d)) * rng.uniform(0.2, 1.5) / math.sqrt(d),
                rng.standard_normal((d, k)),
                Q=M @ M.T / d + 0.1 * np.eye(d),
            )
            Ks, _ = lqr.optimal_gain(s)
            K = Ks + rng.uniform(0, 0.5) * rng.standard_normal(Ks.shape)
            if not lqr.is_stabilizing(s, K):
                continue
            c = lemma3_check(s, K)
            n += 1
            assert c.corrected_holds, (d, k, c)
            assert (
                c.exact <= c.sharp_bound * (1 + ROUNDING_RTOL) <= c.corrected_bound * (1 + 2 * ROUNDING_RTOL)
            )
            worst_paper, worst_corr = max(worst_paper, c.ratio), max(worst_corr, c.corrected_ratio)
    assert n >= 100 and worst_corr <= 1


def _constants(s, K):
    """The paper's c1, c2, c3 and printed c4 (Lemmas 3, 4) from numpy norms, J = Tr(P Psi) with P
    from scipy's discrete Lyapunov solver."""
    import scipy.linalg

    n2, fro = (lambda M: np.linalg.norm(M, 2)), np.linalg.norm
    A_K = s.A - s.B @ K
    P = scipy.linalg.solve_discrete_lyapunov(A_K.T, s.Q + K.T @ s.R @ K)
    J = float(np.trace(P @ s.Psi))
    sQ, sP = np.linalg.eigvalsh(s.Q)[0], np.linalg.eigvalsh(s.Psi)[0]
    c1 = (n2(s.R) + n2(s.B) ** 2 * J / sP) * J / sQ
    c3 = J / sQ * (n2(s.R) * n2(K) + n2(s.B) * n2(A_K) * J / sP)
    c2 = c3 * n2(A_K) * n2(s.B) * J / (sQ * sP)
    d = s.d
    c4 = J * d / sQ * (fro(s.R @ K) + d * fro(s.B.T @ A_K) * J * d / sP)
    return c1, c2, c3, c4


def test_lemma3_and_lemma4_constants_match_the_formulas_for_d_k_above_one():
    """(d, k) = (3, 2), non-identity Q, R, Psi and K != 0: the constants recomputed here, the
    printed bound 2 c1 + 4 c2, the corrected 2 c1 + 8 sqrt(min(k, d)) c2 (sqrt 2 here: the
    d = k = 1 cases cannot tell it from 8 c2), and Lemma 4's printed
    max_i (1 + eta (2 c1 + 4 c2)) 2 c4 with c4's factors d."""
    rng = np.random.default_rng(5)
    A = 0.5 * rng.standard_normal((3, 3)) / math.sqrt(3)
    s = LQRSystem(A, rng.standard_normal((3, 2)), Q=np.diag([1.0, 2.0, 0.5]), R=np.diag([0.7, 1.3]),
                  Psi=np.diag([0.4, 1.0, 1.5]))
    K = 0.1 * rng.standard_normal((2, 3))
    assert lqr.is_stabilizing(s, K)
    c1, c2, c3, c4 = _constants(s, K)
    c = lemma3_check(s, K)
    assert (c.c1, c.c2, c.c3) == pytest.approx((c1, c2, c3), rel=1e-10)
    assert c.bound == pytest.approx(2 * c1 + 4 * c2, rel=1e-10)
    assert c.corrected_bound == pytest.approx(2 * c1 + 8 * math.sqrt(2) * c2, rel=1e-10)
    assert c.exact == pytest.approx(lqr.hessian_norm(s, K), rel=1e-12)
    eta = 1e-3
    c_4 = lemma4_check([s], K, eta)
    assert c_4.c4 == pytest.approx((c4,), rel=1e-10)
    assert c_4.bound == pytest.approx((1 + eta * (2 * c1 + 4 * c2)) * 2 * c4, rel=1e-10)


def test_lemma3_singular_Q_is_undefined_not_a_crash():
    s = LQRSystem([[0.5, 0.0], [0.1, 0.3]], [[1.0], [0.0]], Q=np.diag([1.0, 0.0]))
    c = lemma3_check(s, np.zeros((1, 2)))
    assert c.status == "undefined" and math.isnan(c.bound) and c.holds is None
    assert c.exact > 0 and "sigma_min(Q) = 0" in c.reason
    assert c.to_dict()["bound"] is None


def test_lemma3_not_stabilizing_is_a_status():
    c = lemma3_check(LQRSystem([[3.0]], [[4.0]]), [[0.0]])
    assert c.status == "not-stabilizing" and c.holds is None and "rho" in c.reason


def test_lemma4_printed_bound_is_false_for_a_large_inner_step():
    """A = 0.5, B = 1, K = 0, eta = 0.8: c4 uses J(K) but the gradient is at K' (J(K') >> J(K))."""
    s = LQRSystem([[0.5]], [[1.0]])
    c = lemma4_check([s], [[0.0]], 0.8)
    assert c.exact == pytest.approx(float(np.linalg.norm(maml.meta_gradient([s], [[0.0]], 0.8))))
    assert c.status == "ok" and not c.holds and c.ratio > 100
    assert c.corrected_holds and c.exact <= c.intermediate_bound <= c.corrected_bound
    # closed forms (d = k = 1, q = r = psi = 1): J = 4/3, c1 = (1 + J) J, c2 = J^3 / 4,
    # c4 = J (|r K| + |b (a - b K)| J) = J^2 / 2 at K = 0; printed bound (1 + eta (2c1 + 4c2)) 2 c4
    J = 4 / 3
    c1, c2, c4 = (1 + J) * J, J**3 / 4, J**2 / 2
    assert c.c4 == pytest.approx((c4,), rel=1e-12)
    assert c.bound == pytest.approx((1 + 0.8 * (2 * c1 + 4 * c2)) * 2 * c4, rel=1e-12)
    # intermediate chain: (1 + eta |J''(0)|) |J'(K')| with K' = -eta J'(0), J''(0) = 296/27 and
    # J' from the closed-form scalar cost by central differences (h = 1e-6, error ~ 1e-10)
    def dJ(k):
        return (_scalar_cost(0.5, 1, 1, 1, 1, k + 1e-6) - _scalar_cost(0.5, 1, 1, 1, 1, k - 1e-6)) / 2e-6

    K_ad = -0.8 * dJ(0.0)
    assert c.intermediate_bound == pytest.approx((1 + 0.8 * 296 / 27) * abs(dJ(K_ad)), rel=1e-7)


def test_lemma4_corrected_bound_holds_on_random_sets():
    rng = np.random.default_rng(7)
    n = 0
    for d, k in [(1, 1), (2, 1), (3, 2), (4, 4)]:
        for _ in range(10):
            A0 = rng.standard_normal((d, d)) * 0.6 / math.sqrt(d)
            B0 = rng.standard_normal((d, k))
            S = SystemSet([LQRSystem(A0 + 0.05 * rng.standard_normal((d, d)), B0) for _ in range(3)])
            K = np.zeros((k, d))
            if not all(lqr.is_stabilizing(s, K) for s in S):
                continue
            g = max(np.linalg.norm(lqr.gradient(s, K)) for s in S)
            c = lemma4_check(S, K, float(rng.uniform(0.01, 0.3)) / g)
            if c.status != "ok":
                continue
            n += 1
            assert c.corrected_holds and c.exact <= c.intermediate_bound * (1 + ROUNDING_RTOL)
    assert n >= 20


def test_lemma4_given_hessian_norms_are_the_computed_ones():
    """Passing Lemma 3's exact norms (as the counterexample search does) gives the same check to
    the bit; other norms move the intermediate bound by exactly the implied amount; a wrong count
    is refused."""
    rng = np.random.default_rng(3)
    S = SystemSet([LQRSystem(0.5 * rng.standard_normal((3, 3)) / math.sqrt(3), rng.standard_normal((3, 2)))
                   for _ in range(3)])
    K = np.zeros((2, 3))
    eta = 1e-3
    hn = [lemma3_check(s, K).exact for s in S]
    assert hn == [lqr.hessian_norm(s, K) for s in S]
    assert lemma4_check(S, K, eta, hessian_norms=hn) == lemma4_check(S, K, eta)
    doubled = lemma4_check(S, K, eta, hessian_norms=[2 * h for h in hn])
    # intermediate bound: sum_i p_i (1 + eta ||H_i||) ||grad J_i(K - eta grad J_i(K))||_F
    extra = sum(p * eta * h * np.linalg.norm(lqr.gradient(s, maml.adapted_gain(s, K, eta)))
                for s, p, h in zip(S, S.weights, hn, strict=True))
    assert doubled.intermediate_bound == pytest.approx(lemma4_check(S, K, eta).intermediate_bound + extra,
                                                       rel=1e-12)
    with pytest.raises(ValueError, match="hessian_norms has 2 entries for 3 systems"):
        lemma4_check(S, K, eta, hessian_norms=hn[:2])


def test_lemma4_adapted_gain_not_stabilizing_is_a_status():
    c = lemma4_check([LQRSystem([[0.5]], [[1.0]])], [[0.0]], 50.0)
    assert c.status == "not-stabilizing" and c.holds is None and "adapted gain" in c.reason


def test_lemma4_singular_Q_is_undefined():
    s = LQRSystem([[0.5, 0.0], [0.1, 0.3]], [[1.0], [0.0]], Q=np.diag([1.0, 0.0]))
    c = lemma4_check([s], np.zeros((1, 2)), 0.01)
    assert c.status == "undefined" and math.isnan(c.bound) and c.exact <= c.intermediate_bound


def test_search_finds_the_lemma3_violation_and_reports_a_rechecked_instance():
    res = search_counterexamples(
        sizes=((1, 1), (2, 1)), n_random=5, n_local=1, local_iter=30, rng=0, claims=("lemma3_paper",)
    )
    assert "lemma3_paper" in res.violations and "lemma3_corrected" not in res.violations
    top = res.largest["lemma3_paper"]
    inst = top["instance"]
    s = LQRSystem(inst["A"], inst["B"], inst["Q"], inst["R"], inst["Psi"])
    again = lemma3_check(s, inst["K"])
    assert again.ratio == pytest.approx(top["ratio"], rel=1e-9) and again.ratio > 1
    assert res.largest["lemma1_fazel"]["ratio"] <= 1  # Lemma 1's radius was never exceeded
    d = res.to_dict()
    assert d["largest"]["lemma3_paper"]["instance"]["A"] == [list(r) for r in np.asarray(inst["A"])]


@pytest.mark.slow
def test_search_experiment_writes_json(tmp_path):
    """experiments/search_counterexamples.py --quick writes a report whose violations re-check."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "search_counterexamples.py"
    spec = importlib.util.spec_from_file_location("search_counterexamples", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "cx.json"
    assert mod.main(["--quick", "--seed", "1", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "lqr-meta/counterexamples" and doc["config"]["seed"] == 1
    res = doc["result"]
    assert "lemma3_paper" in res["violations"] and "lemma3_corrected" not in res["violations"]
    inst = res["largest"]["lemma3_paper"]["instance"]
    s = LQRSystem(inst["A"], inst["B"], inst["Q"], inst["R"], inst["Psi"])
    assert lemma3_check(s, inst["K"]).ratio > 1
