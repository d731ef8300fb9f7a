"""Robust common stabilizer from identified models (lqr_meta_analysis.certify.robust)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqr_meta_analysis import LQRSystem, SystemSet, examples
from lqr_meta_analysis.certify.robust import certify_robust_stabilizer, robust_margins
from lqr_meta_analysis.errors import ShapeError, ValidationError


def _scalar_set():
    return SystemSet([LQRSystem([[1.2]], [[1.0]], name="a"), LQRSystem([[1.1]], [[0.9]], name="b")])


def test_scalar_closed_form():
    """d = k = 1: ||[1; -K] / (z - a_K)||_inf = sqrt(1 + K^2) / (1 - |a_K|)."""
    S = _scalar_set()
    K = np.array([[1.0]])
    ms = robust_margins(S, K, [0.05, 0.02], [0.99, 0.99], [False, False])
    for s, m, e in zip(S, ms, [0.05, 0.02], strict=True):
        aK = float(s.A[0, 0] - s.B[0, 0] * K[0, 0])
        h = math.sqrt(2.0) / (1 - abs(aK))
        assert m.hinf == pytest.approx(h, rel=1e-5) and m.hinf >= h * (1 - 1e-12)
        assert m.margin == pytest.approx(1 - e * h, rel=1e-5)


def test_scalar_test_is_tight():
    """For d = 1 the small-gain test is exact: just beyond the radius a real Delta destabilizes."""
    S = _scalar_set()
    K = np.array([[1.0]])
    (m,) = robust_margins(S[:1], K, [0.0], [1.0], [False])
    aK = 1.2 - 1.0
    # Delta = [da, db] aligned with [1, -K]: a_K + da - K db = a_K + r sqrt(1 + K^2) at ||Delta|| = r
    assert m.radius == pytest.approx(0.8 / math.sqrt(2), rel=1e-5) and m.radius <= 0.8 / math.sqrt(2)
    r = m.radius * (1 + 1e-4)
    da, db = r / math.sqrt(2), -r / math.sqrt(2)
    assert abs(aK + da - 1.0 * db) > 1.0
    (beyond,) = robust_margins(S[:1], K, [r], [0.99], [False])
    assert beyond.margin < 0


def test_too_large_error_is_inconclusive():
    """eps = 0.7: no K has 0.7 sqrt(1 + K^2) < 1 - |1.2 - K| (best K = 1.2 needs eps < 0.64)."""
    cert = certify_robust_stabilizer(_scalar_set(), [0.7, 0.7], [0.99, 0.99], rng=0)
    assert cert.status == "inconclusive" and cert.margin < 0 and "shrink" in cert.message
    assert cert.required_shrink > 1


def test_certified_gain_stabilizes_sampled_perturbations():
    S = examples.load("boeing747-family")
    eps = [0.02] * len(S)
    cert = certify_robust_stabilizer(S, eps, [0.99] * len(S), refine=False, rng=0)
    assert cert.status == "certified" and cert.margin > 0
    assert cert.confidence == pytest.approx(1 - 0.01 * len(S))
    rng = np.random.default_rng(0)
    d, k = S.d, S.k
    for s in S:
        for _ in range(200):
            D = rng.standard_normal((d, d + k))
            D *= 0.02 / np.linalg.norm(D, 2)
            F = (s.A + D[:, :d]) - (s.B + D[:, d:]) @ cert.K
            assert np.max(np.abs(np.linalg.eigvals(F))) < 1


def test_refinement_does_not_lose_margin():
    S = _scalar_set()
    plain = certify_robust_stabilizer(S, [0.05, 0.05], [0.99, 0.99], gain=[[1.0]], refine=False, rng=0)
    refined = certify_robust_stabilizer(S, [0.05, 0.05], [0.99, 0.99], gain=[[1.0]], rng=0)
    assert refined.margin >= plain.margin - 1e-12
    assert {c["source"] for c in refined.candidates} >= {"given_gain", "nominal_witness", "refined"}


def test_refuted_models_only():
    S = examples.load("paper-scalar-empty")
    cert = certify_robust_stabilizer(S, [0.01, 0.01], [0.99, 0.99], rng=0)
    assert cert.status == "refuted" and "identified models only" in cert.message


def test_flagged_is_not_certified():
    S = _scalar_set()
    cert = certify_robust_stabilizer(S, [0.01, 0.01], [0.99, 0.99], flagged=[False, True], rng=0)
    assert cert.status == "inconclusive" and cert.margin > 0 and "'b'" in cert.message


def test_end_to_end_identified_pair_is_stabilized():
    """Identify two unstable scalar plants, certify, and check the true plants."""
    from lqr_meta_analysis.sysid.least_squares import identify

    true = [(1.05, 1.0), (1.1, 0.8)]
    models, eps, conf = [], [], []
    rng = np.random.default_rng(7)
    for i, (a, b) in enumerate(true):
        x = np.zeros((100, 11, 1))
        u = rng.standard_normal((100, 10, 1))
        for t in range(10):
            x[:, t + 1] = a * x[:, t] + b * u[:, t] + 0.1 * rng.standard_normal((100, 1))
        ident = identify(x, u, confidence=0.975, noise_cov=[[0.01]])
        models.append(LQRSystem(ident.A, ident.B, name=f"S{i}"))
        eps.append(ident.eps)
        conf.append(ident.confidence)
    cert = certify_robust_stabilizer(SystemSet(models), eps, conf, rng=0)
    assert cert.status == "certified" and cert.confidence == pytest.approx(0.95)
    for a, b in true:
        assert abs(a - b * cert.K[0, 0]) < 1


def test_errors():
    S = _scalar_set()
    with pytest.raises(ShapeError, match="2 models but 1 eps"):
        certify_robust_stabilizer(S, [0.1], [0.9, 0.9])
    with pytest.raises(ValidationError, match="system 'a': eps"):
        certify_robust_stabilizer(S, [-1.0, 0.1], [0.9, 0.9])
    with pytest.raises(ValidationError, match="confidence"):
        certify_robust_stabilizer(S, [0.1, 0.1], [1.5, 0.9])


def test_destabilizing_gain_is_refuted_with_confidence():
    """d = 1: a_K = a - b K with |a_K| > 1; sup_{|z|=1} |[1; -K] / (z - a_K)| = sqrt(1 + K^2) /
    (|a_K| - 1), so the gain is refuted iff eps sqrt(1 + K^2) < |a_K| - 1 (the exact condition:
    the worst Delta moves a_K by eps sqrt(1 + K^2) toward the circle)."""
    S = _scalar_set()  # a = 1.2, b = 1 and a = 1.1, b = 0.9
    K = np.array([[3.0]])  # a_K = -1.8 and -1.6
    eps = [0.1, 0.5]
    ms = robust_margins(S, K, eps, [0.99, 0.98], [False, False])
    for m, aK, e in zip(ms, (-1.8, -1.6), eps, strict=True):
        exact = math.sqrt(10.0) / (abs(aK) - 1)
        assert m.circle_gain == pytest.approx(exact, rel=3e-3) and m.circle_gain >= exact  # grid slack
        assert m.refuted == (e * math.sqrt(10) < abs(aK) - 1)
    cert = certify_robust_stabilizer(S, eps, [0.99, 0.98], gain=K, refine=False, rng=0)
    assert cert.given["status"] == "refuted" and cert.given["refuted_systems"] == ["a"]
    assert cert.given["confidence"] == 0.99
    # refuted means: every system in the ball is unstable (sampled check inside the ball)
    rng = np.random.default_rng(1)
    for _ in range(500):
        da, db = 0.1 * rng.uniform(-1, 1, 2) / math.sqrt(2)
        assert abs(1.2 + da - (1.0 + db) * 3.0) > 1


def test_refutation_is_tighter_than_the_unstructured_bound():
    """d = 2: the structured circle gain beats ||M|| / min sigma_min(zI - F)."""
    from lqr_meta_analysis.certify.robust import circle_gain_upper_bound

    F = np.array([[1.2, 0.5], [0.0, 0.3]])
    K = np.array([[2.0, 7.0]])
    M = np.vstack([np.eye(2), -K])
    z = np.exp(1j * np.linspace(0, 2 * np.pi, 20001))[:, None, None]
    dense = np.max(np.linalg.norm(M @ np.linalg.inv(z * np.eye(2) - F), 2, axis=(1, 2)))
    bound = circle_gain_upper_bound(F, M)
    smin = np.min(np.linalg.svd(z * np.eye(2) - F, compute_uv=False)[:, -1])
    assert dense * (1 - 1e-9) <= bound <= dense * 1.01
    assert bound < np.linalg.norm(M, 2) / smin


def test_given_gain_certified():
    S = _scalar_set()
    cert = certify_robust_stabilizer(S, [0.02, 0.02], [0.99, 0.99], gain=[[1.0]], refine=False, rng=0)
    assert cert.given["status"] == "certified" and cert.given["confidence"] == pytest.approx(0.98)
    assert cert.to_dict()["given"]["margins"][0]["system"] == "a"
