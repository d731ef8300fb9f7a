"""Sets the phase diagram once left inconclusive: an ill-conditioned witness and a missed stabilizer.

Two sets of ``experiments/fig_phase_diagram.py`` (seed 0) are rebuilt from their seeds:
(3, 2) spread 1, set 4, stabilizable only by gains whose closed loops are nearly defective (the
search's best gain has a triple eigenvalue of modulus 0.997 and ``||P|| ~ 1e13``, so the relative
Lyapunov re-check fails); and (4, 2) spread 0.25, set 5, where the first search's best max rho is
1.052 but stabilizers exist (max rho 0.948 from a 200-start search).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from lqr_meta_analysis import LQRSystem
from lqr_meta_analysis.certify import certify_common_stabilizer, verify_common_stabilizer
from lqr_meta_analysis.certify._search import condition_witness
from lqr_meta_analysis.generate import similar_systems


def phase_diagram_set(d: int, k: int, spread: float, index: int):
    """Set ``index`` of the phase diagram's cell (d, k, spread), seed 0 (fig_phase_diagram.task)."""
    rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(0,)))
    g_set, g_cert = rng.spawn(10)[index].spawn(2)
    S = similar_systems(d, k, 5, spread=spread, rng=g_set, rho_max=None, nominal_rho=1.5)
    return S, g_cert


def _trace_P(S, K) -> float:
    return sum(float(np.trace(scipy.linalg.solve_discrete_lyapunov((s.A - s.B @ K).T, np.eye(len(s.A)))))
               for s in S)


def test_condition_witness_moves_a_jordan_block_to_a_checkable_gain():
    """K = 0 on a 3x3 Jordan block at 0.999 stabilizes (rho = 0.999), but ||P|| ~ 1e16 fails the
    relative re-check; the conditioned gain stabilizes with sum tr P orders of magnitude smaller
    and passes it, and certify says which gain it certified and why."""
    A = 0.999 * np.eye(3) + np.diag([1.0, 1.0], 1)
    S = [LQRSystem(A, np.eye(3)[:, :2], name="jordan")]
    K0 = np.zeros((2, 3))
    assert not verify_common_stabilizer(S, K0).ok
    K, max_rho, trace = condition_witness(S, K0)
    assert max_rho < 1 and verify_common_stabilizer(S, K).ok
    assert trace == pytest.approx(_trace_P(S, K), rel=1e-9)
    assert trace < 1e-6 * _trace_P(S, K0)
    c = certify_common_stabilizer(S, gain=K0, methods=("given_gain",))
    assert c.status == "certified" and c.method == "given_gain"
    assert "conditioned" in c.attempts[0].message and c.proved


def test_ill_conditioned_stabilizable_set_is_certified_and_proved():
    S, rng = phase_diagram_set(3, 2, 1.0, 4)
    from lqr_meta_analysis.certify._search import search_common_stabilizer

    best = search_common_stabilizer(S, n_starts=8, rng=0)
    assert best.max_rho < 1 and not verify_common_stabilizer(S, best.K).ok  # the failure mode
    c = certify_common_stabilizer(S, rng=rng, time_budget=20.0)
    assert c.status == "certified" and c.max_rho < 1
    assert verify_common_stabilizer(S, c.K, c.P, gamma=c.decay_rate).ok
    assert c.proved


def test_wide_search_finds_the_stabilizer_the_first_search_misses():
    S, rng = phase_diagram_set(4, 2, 0.25, 5)
    c = certify_common_stabilizer(S, methods=("search", "wide_search"), rng=rng)
    status = {a.method: a.status for a in c.attempts}
    assert status["search"] == "inconclusive"
    assert c.attempts[0].evidence["best_max_rho"] > 1.05
    assert status["wide_search"] == "certified" and c.method == "wide_search"
    assert c.max_rho < 0.99 and verify_common_stabilizer(S, c.K, c.P, gamma=c.decay_rate).ok


def test_log_trace_P_gradient_matches_central_differences():
    """d/dK log sum_i tr P_i, P_i = A_Ki^T P_i A_Ki + I: the closed form -2 B_i^T P_i A_Ki Sigma_i
    (divided by the sum) against central differences at a stabilizing K of two random systems."""
    from lqr_meta_analysis.certify._search import _log_trace_P

    rng = np.random.default_rng(4)
    Ms = [rng.standard_normal((3, 3)) for _ in range(2)]
    As = [0.7 * M / max(abs(np.linalg.eigvals(M))) for M in Ms]
    Bs = [rng.standard_normal((3, 2)) for _ in range(2)]
    K = 0.02 * rng.standard_normal((2, 3))
    f, G = _log_trace_P(As, Bs, K)
    systems = [LQRSystem(A, B) for A, B in zip(As, Bs, strict=True)]
    assert np.isfinite(f) and f == pytest.approx(np.log(_trace_P(systems, K)), rel=1e-10)
    h, fd = 1e-6, np.zeros_like(K)
    for idx in np.ndindex(K.shape):
        E = np.zeros_like(K)
        E[idx] = h
        fd[idx] = (_log_trace_P(As, Bs, K + E)[0] - _log_trace_P(As, Bs, K - E)[0]) / (2 * h)
    np.testing.assert_allclose(G, fd, rtol=1e-6, atol=1e-9)
