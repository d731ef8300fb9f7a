"""Tests of certify.audit (policy audit and certified SDP lower bound on J*; issue 3)."""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import lqr, maml
from lqr_meta_analysis.certify.audit import (
    _lmi,
    audit_policy,
    exact_suboptimality,
    riccati_lower_bound,
    riccati_lower_bound_details,
)
from lqr_meta_analysis.systems import LQRSystem, SystemSet

pytest.importorskip("cvxpy")

#: Required closeness of the certified lower bound to J* (issue 3).
LB_RTOL = 1e-6

# DARE benchmark-style cases after Benner, Laub & Mehrmann's DAREX collection (as used by
# scipy.linalg's solve_discrete_are tests): (A, B, Q, R). Where the original has R singular or Q
# indefinite (not an LQR problem of the paper), that matrix is replaced and the comment says so.
DAREX = {
    # DAREX 1: singular Q (rank 1) -- shrinking cannot round, the shift does
    "darex1": ([[4, 3], [-4.5, -3.5]], [[1], [-1]], [[9, 6], [6, 4]], [[1]]),
    # DAREX 2
    "darex2": (
        [[0.9512, 0], [0, 0.9048]],
        [[4.877, 4.877], [-1.1895, 3.569]],
        [[0.005, 0], [0, 0.02]],
        [[1 / 3, 0], [0, 3]],
    ),
    # DAREX 3 (original R = 0 replaced by R = 1; singular Q)
    "darex3": ([[2, -1], [1, 0]], [[1], [0]], [[0, 0], [0, 1]], [[1]]),
    # DAREX 4 dynamics (original indefinite Q replaced by I, R made positive definite)
    "darex4": ([[0, 1], [0, -1]], [[1, 0], [2, 1]], [[1, 0], [0, 1]], [[9, 3], [3, 1.5]]),
}


@pytest.mark.parametrize("name", sorted(DAREX))
def test_sdp_lower_bound_is_certified_and_tight(name):
    A, B, Q, R = DAREX[name]
    s = LQRSystem(A, B, Q, R)
    J_star = lqr.optimal_cost(s)
    lb = riccati_lower_bound_details(s)
    assert lb.value is not None and lb.sdp_rounded_value is not None
    for v in (lb.value, lb.sdp_rounded_value):
        assert v <= J_star
        assert (J_star - v) / J_star <= LB_RTOL
    # re-check the certificate independently: the LMI matrix at the rounded P is PSD
    assert np.linalg.eigvalsh(_lmi(s, lb.P)).min() >= 0
    assert float(np.sum(lb.P * s.Psi)) == lb.value


def test_lower_bound_random_instance_matches_dare():
    rng = np.random.default_rng(3)
    s = LQRSystem(rng.standard_normal((4, 4)), rng.standard_normal((4, 2)))
    v, J = riccati_lower_bound(s), lqr.optimal_cost(s)
    assert v <= J and (J - v) / J <= LB_RTOL


def test_exact_suboptimality_identity():
    """Fazel et al. Lemma 12 at K*: J(K) - J* = Tr(Sigma_K (K-K*)^T (R + B^T P* B)(K-K*))."""
    rng = np.random.default_rng(0)
    for d, k in [(1, 1), (3, 2), (5, 3)]:
        s = LQRSystem(
            rng.standard_normal((d, d)) / np.sqrt(d),
            rng.standard_normal((d, k)),
            R=np.diag(rng.uniform(0.5, 2, k)),
        )
        Ks, Ps = lqr.optimal_gain(s)
        K = Ks + 0.05 * rng.standard_normal(Ks.shape)
        direct = lqr.cost(s, K) - lqr.optimal_cost(s)
        assert exact_suboptimality(s, K, Ks, Ps) == pytest.approx(direct, rel=1e-8)
        assert direct > 0


def _set():
    return SystemSet(
        [
            LQRSystem([[0.9, 0.2], [0.0, 0.7]], [[1.0], [0.5]], name="a"),
            LQRSystem([[0.8, 0.1], [0.1, 0.9]], [[1.0], [0.3]], name="b"),
        ],
        weights=[1, 3],
    )


def test_audit_policy_values():
    S = _set()
    K = np.array([[0.3, 0.1]])
    eta = 0.01
    a = audit_policy(S, K, eta=eta)
    assert a.all_stabilizing and a.ratio_before == pytest.approx(maml.average_cost_ratio(S, K), rel=1e-12)
    Js = maml.optimal_costs(S)
    Ja = np.array([lqr.cost(s, maml.adapted_gain(s, K, eta)) for s in S])
    assert a.ratio_after == pytest.approx(S.weights @ (Ja - Js) / (S.weights @ Js), rel=1e-12)
    assert a.ratio_after < a.ratio_before  # a small exact gradient step lowers every cost
    for row, s in zip(a.per_system, S, strict=True):
        direct = lqr.cost(s, K) - lqr.optimal_cost(s)
        assert row["J"] == pytest.approx(lqr.cost(s, K), rel=1e-12)
        assert row["J_adapted"] == pytest.approx(lqr.cost(s, maml.adapted_gain(s, K, eta)), rel=1e-12)
        assert row["suboptimality_direct"] == pytest.approx(direct, rel=1e-10)
        assert row["suboptimality"] == pytest.approx(direct, rel=1e-8)  # Lemma 12 identity
        assert row["J_star"] - LB_RTOL * row["J_star"] <= row["J_star_lower_bound"] <= row["J_star"]
        np.testing.assert_allclose(row["K_adapted"], K - eta * lqr.gradient(s, K), rtol=1e-12)
        rho = max(abs(np.linalg.eigvals(s.A - s.B @ K)))
        assert row["stability_margin"] == pytest.approx(1 - rho, rel=1e-12)
        assert row["weight"] == pytest.approx({"a": 0.25, "b": 0.75}[s.label], rel=1e-15)
    d = a.to_dict()
    np.testing.assert_allclose(d["per_system"][0]["K_star"], lqr.optimal_gain(S[0])[0], rtol=1e-12)


def test_audit_non_stabilizing_gain_is_reported_per_system():
    S = SystemSet([LQRSystem([[3.0]], [[4.0]], name="unstable"), LQRSystem([[0.5]], [[1.0]], name="ok")])
    a = audit_policy(S, [[0.0]], eta=0.01, lower_bounds=False)
    st = {r["name"]: r["status"] for r in a.per_system}
    assert st == {"unstable": "not-stabilizing", "ok": "ok"}
    assert a.ratio_before is None and a.ratio_after is None and not a.all_stabilizing


def test_audit_document_is_built_by_the_library():
    """The lqr-meta/audit JSON comes from PolicyAudit.to_document: K = 0 leaves |3| unstable, so
    the document names that system and its max rho is 3 (numpy eigenvalue), 0.5 elsewhere."""
    import json

    S = SystemSet([LQRSystem([[3.0]], [[4.0]], name="unstable"), LQRSystem([[0.5]], [[1.0]], name="ok")])
    doc = audit_policy(S, [[0.0]], eta=0.01, lower_bounds=False).to_document(
        inputs={"systems": "pair"}, provenance=False
    )
    assert (doc["format"], doc["version"]) == ("lqr-meta/audit", 1)
    assert doc["inputs"] == {"systems": "pair", "eta": 0.01}
    assert doc["failing_systems"] == ["unstable"]
    assert doc["max_spectral_radius"] == pytest.approx(max(abs(np.linalg.eigvals(s.A)).max() for s in S))
    assert doc["provenance"] is None and doc["all_stabilizing"] is False
    json.dumps(doc, allow_nan=False)


def test_audit_adapted_gain_not_stabilizing():
    a = audit_policy([LQRSystem([[0.5]], [[1.0]])], [[0.0]], eta=50.0, lower_bounds=False)
    row = a.per_system[0]
    assert row["status"] == "adapted-not-stabilizing" and row["J_adapted"] is None and row["rho_adapted"] > 1
    assert a.ratio_before is not None and a.ratio_after is None


def test_audit_rejects_negative_eta():
    with pytest.raises(ValueError, match="eta"):
        audit_policy(_set(), [[0.0, 0.0]], eta=-1.0)
