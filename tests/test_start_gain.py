"""Tests of the recommended start of training (certify/start_gain.py, ``recommended_start``).

The references are independent of the code under test: costs from scipy's Lyapunov and Riccati
solvers, spectral radii from numpy's eigenvalues, the closed-form scalar cost
``J(K) = psi (q + r K^2) / (1 - (a - b K)^2)`` minimized on a dense grid, and the LQR gain ``K*``
(the stationary point of ``L`` of identical systems, and the minimizer of their mean cost ratio).
"""

from __future__ import annotations

import json
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest
import scipy.linalg

from lqr_meta_analysis import LQRSystem, SystemSet, examples
from lqr_meta_analysis.certify import (
    certify_common_stabilizer,
    check_stationary_point,
    proof as proof_mod,
    start_gain,
)
from lqr_meta_analysis.certify.lemma1 import safe_step_sizes
from lqr_meta_analysis.certify.meta_learnability import check_meta_learnability
from lqr_meta_analysis.certify.start_gain import recommend_start

#: Costs recomputed with scipy's solvers vs the package's Stein solver.
COST_RTOL = 1e-9
#: Distance of the recommended start from K* on identical systems (Newton converges far below it).
K_STAR_ATOL = 1e-6
#: Grid of the scalar reference: 200001 points on the common stable interval.
GRID = 200_001
ETA = 1e-3


def _cost(s: LQRSystem, K: np.ndarray) -> float:
    A_K = s.A - s.B @ K
    Sigma = scipy.linalg.solve_discrete_lyapunov(A_K, s.Psi)
    return float(np.trace((s.Q + K.T @ s.R @ K) @ Sigma))


def _optimal(s: LQRSystem) -> tuple[np.ndarray, float]:
    P = scipy.linalg.solve_discrete_are(s.A, s.B, s.Q, s.R)
    K = np.linalg.solve(s.R + s.B.T @ P @ s.B, s.B.T @ P @ s.A)
    return K, float(np.trace(P @ s.Psi))


def _mean_ratio(S: SystemSet, K: np.ndarray) -> float:
    return float(sum(p * _cost(s, K) / _optimal(s)[1] for s, p in zip(S, S.weights, strict=True)))


def _assert_stabilizes(S: SystemSet, K: np.ndarray) -> None:
    rho = [float(np.max(np.abs(np.linalg.eigvals(s.A - s.B @ K)))) for s in S]
    assert max(rho) < 1, rho


def _identical() -> SystemSet:
    s = LQRSystem([[1.1, 0.3], [0.0, 0.8]], [[1.0], [0.5]], Q=np.diag([1.0, 2.0]))
    return SystemSet([s.replace(name=n) for n in ("a", "b", "c")], name="identical")


def test_identical_systems_start_at_the_lqr_gain():
    """Identical systems: grad J(K*) = 0, so K* is the stationary point of L (the adapted gain is
    K* itself) and the minimizer of the mean cost ratio (ratio 1); both candidates find it."""
    S = _identical()
    K_star, _ = _optimal(S[0])
    witness = certify_common_stabilizer(S, rng=0)
    assert np.linalg.norm(witness.K - K_star) > 0.1  # the margin-maximizing witness is elsewhere
    sp = check_stationary_point(S, witness.K, ETA, tol=1e-9)
    start = recommend_start(S, witness, eta=ETA, stationary=sp)
    assert np.allclose(start.gain, K_star, atol=K_STAR_ATOL)
    stationary = next(c for c in start.candidates if c.source == "stationary_point")
    assert np.allclose(stationary.gain, K_star, atol=K_STAR_ATOL)
    assert 1.0 - 1e-12 <= start.mean_cost_ratio <= 1.0 + 1e-9  # J* is the minimum, up to rounding
    assert _mean_ratio(S, start.gain) == pytest.approx(start.mean_cost_ratio, rel=COST_RTOL)
    assert start.witness_mean_cost_ratio == pytest.approx(_mean_ratio(S, witness.K), rel=COST_RTOL)
    assert start.mean_cost_ratio < start.witness_mean_cost_ratio
    _assert_stabilizes(S, start.gain)


def test_scalar_start_minimizes_the_mean_cost_ratio():
    """Three scalar systems with overlapping stable intervals: the start matches the minimum of
    the closed-form mean cost ratio on a dense grid of the common stable interval."""
    a, b = np.array([1.2, 0.9, 1.5]), np.array([1.0, 0.6, 1.4])
    S = SystemSet([LQRSystem([[ai]], [[bi]], Q=[[1.0]], R=[[0.5]]) for ai, bi in zip(a, b, strict=True)])
    lo = max((ai - 1) / bi for ai, bi in zip(a, b, strict=True))
    hi = min((ai + 1) / bi for ai, bi in zip(a, b, strict=True))
    grid = np.linspace(lo, hi, GRID)[1:-1]
    J_star = np.array([_optimal(s)[1] for s in S])
    J = (1.0 + 0.5 * grid[:, None] ** 2) / (1.0 - (a - b * grid[:, None]) ** 2)  # psi = q = 1, r = 0.5
    mean = (J / J_star).mean(axis=1)
    j = int(np.argmin(mean))
    witness = certify_common_stabilizer(S, rng=0)
    start = recommend_start(S, witness, eta=ETA)
    assert start.source == "cost_descent"
    assert start.mean_cost_ratio <= mean[j] * (1 + 1e-12)
    assert abs(start.gain[0, 0] - grid[j]) <= 2 * (hi - lo) / GRID
    assert start.mean_cost_ratio < start.witness_mean_cost_ratio
    # the steps are those of the recommended start, not of the witness
    steps = safe_step_sizes(S, start.gain, eta=ETA)
    assert start.steps is not None and start.steps.r == steps.r and start.steps.alpha == steps.alpha


@pytest.mark.parametrize("name", ["paper-2x2", "boeing747-family"])
def test_start_is_certified_and_not_worse_than_the_witness(name):
    S = examples.load(name)
    witness = certify_common_stabilizer(S, rng=0)
    assert witness.proved
    start = recommend_start(S, witness, eta=1e-5)
    _assert_stabilizes(S, start.gain)
    ratios = [_cost(s, start.gain) / _optimal(s)[1] for s in S]
    assert np.allclose(start.cost_ratios, ratios, rtol=COST_RTOL)
    assert start.mean_cost_ratio == pytest.approx(_mean_ratio(S, start.gain), rel=COST_RTOL)
    assert start.mean_cost_ratio <= _mean_ratio(S, witness.K)
    # the witness is proved, so the start is proved too, and the gain is exactly the proved one
    assert start.proof.verdict == "proved" and start.proof.exact is not None
    assert [[Fraction(float(x)) for x in row] for row in start.gain] == [list(r) for r in start.proof.exact.K]
    assert start.work["cost_descent_iterations"] <= start_gain.COST_DESCENT_ITERATIONS


def test_steps_at_a_new_start_are_those_of_safe_step_sizes():
    """The start's steps skip only the real stability radius (reported, not used): every step and
    limit is the number ``safe_step_sizes`` gives at the same gain with all radii."""
    S = examples.load("paper-2x2")
    start = recommend_start(S, certify_common_stabilizer(S, rng=0), eta=1e-5)
    assert start.source != "witness" and start.work["step_size_runs"] == 1
    full = safe_step_sizes(S, start.gain, eta=1e-5)
    for name in ("r", "eta", "alpha", "r_max", "eta_max", "alpha_max", "alpha_curvature", "eta_curvature"):
        assert getattr(start.steps, name) == getattr(full, name), name
    assert start.steps.descent == full.descent
    assert all(np.isnan(p["real_stability_radius"]) for p in start.steps.per_system)
    assert all(p["real_stability_radius"] > 0 for p in full.per_system)


def test_destabilizing_stationary_point_is_rejected():
    S = _identical()
    witness = certify_common_stabilizer(S, rng=0)
    sp = check_stationary_point(S, witness.K, ETA, max_iter=2)
    bad = replace(sp, K=np.array([[0.0, 0.0]]))  # A is unstable (rho 1.1)
    start = recommend_start(S, witness, eta=ETA, stationary=bad)
    rejected = next(c for c in start.candidates if c.source == "stationary_point")
    assert rejected.status == "rejected" and "not stabilizing" in rejected.reason
    assert start.source == "cost_descent"
    _assert_stabilizes(S, start.gain)


def test_a_failed_proof_is_never_a_recommendation(monkeypatch):
    """The exact step fails for every candidate: the start falls back on the witness, with the
    witness's own steps (not recomputed)."""
    S = _identical()
    witness = certify_common_stabilizer(S, rng=0)
    steps = safe_step_sizes(S, witness.K, eta=ETA)

    def fail(*args, **kwargs):
        return proof_mod.ExactProof(False, "forced failure")

    monkeypatch.setattr(start_gain, "prove_common_stabilizer", fail)
    start = recommend_start(S, witness, eta=ETA, steps=steps)
    assert start.source == "witness" and np.array_equal(start.gain, witness.K)
    assert start.proof is witness.proof and start.steps is steps and start.work["step_size_runs"] == 0
    other = next(c for c in start.candidates if c.source == "cost_descent")
    assert other.status == "rejected" and other.reason == "not proved exactly: forced failure"


def test_unproved_witness_gives_a_numpy_certified_start():
    S = _identical()
    witness = certify_common_stabilizer(S, rng=0, prove=False)
    start = recommend_start(S, witness, eta=ETA)
    assert start.source == "cost_descent"
    assert start.proof.verdict == "certified" and not start.proved and "numpy" in start.proof.reason
    assert start.work["proofs"] == 0
    _assert_stabilizes(S, start.gain)


def test_deterministic():
    S = examples.load("paper-1x1")
    witness = certify_common_stabilizer(S, rng=0)
    a = recommend_start(S, witness, eta=ETA)
    b = recommend_start(S, witness, eta=ETA, rng=123)
    assert np.array_equal(a.gain, b.gain) and a.mean_cost_ratio == b.mean_cost_ratio


def test_bad_input():
    refuted = certify_common_stabilizer([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[-1.0]])])
    with pytest.raises(ValueError, match="witness: expected a certified common stabilizer"):
        recommend_start([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[-1.0]])], refuted, eta=ETA)
    S = _identical()
    with pytest.raises(ValueError, match="eta"):
        recommend_start(S, certify_common_stabilizer(S, rng=0), eta=-1.0)


def test_check_json_and_report_recommend_the_start(tmp_path):
    from lqr_meta_analysis.report import render_check

    S = examples.load("paper-1x1")
    res = check_meta_learnability(S, rng=0, quick=True)
    d = json.loads(json.dumps(res.to_dict(provenance=False)))
    rs = d["recommended_start"]
    assert rs["source"] == res.recommended_start.source
    assert rs["gain"] == res.recommended_start.gain.tolist()
    assert rs["mean_cost_ratio"] < rs["witness_mean_cost_ratio"]
    assert rs["proof"]["verdict"] == "proved" and rs["steps"]["alpha"] is not None
    assert len(rs["cost_ratios"]) == len(S) and "recommended_start" in d["timings"]
    assert d["witness_gain"] == res.witness_gain.tolist()  # the witness stays the certificate
    out = render_check(d, tmp_path / "check.md")
    text = out.read_text()
    phrase = f"Start training from K_start, the cost-descent gain (mean J/J* {rs['mean_cost_ratio']:.6g}"
    assert phrase in text
    assert "proved in exact arithmetic" in text


def test_refuted_check_has_no_start():
    S = [LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[-1.0]])]
    res = check_meta_learnability(S, rng=0, quick=True)
    assert res.verdict == "refuted" and res.recommended_start is None
    assert "no certified common stabilizer" in res.reasons["recommended_start"]
    assert res.to_dict(provenance=False)["recommended_start"] is None
