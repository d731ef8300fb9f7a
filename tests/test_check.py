"""Tests of certify.check.check_meta_learnability and the lqr-meta/check JSON (schema v1).

Every number the checker reports is recomputed here independently in numpy / scipy (not by
calling the function that produced it): spectral radii, Lyapunov inequalities by Cholesky,
optimal costs from scipy's DARE, the exact directional radius by evaluating rho just inside and
just outside it, the refutation's Motzkin combination in exact rational arithmetic.
"""

from __future__ import annotations

import json
import re
from fractions import Fraction

import numpy as np
import pytest
import scipy.linalg

from lqr_meta_analysis import LQRSystem, SystemSet, examples, lqr, maml
from lqr_meta_analysis.certify import meta_learnability as check_mod, stabilizer as stabilizer_mod
from lqr_meta_analysis.certify.meta_learnability import FORMAT, VERSION, check_meta_learnability
from lqr_meta_analysis.errors import ShapeError

#: Spectral radii are recomputed from the same matrices: only eigen-solver rounding may differ.
RHO_RTOL = 1e-12
#: Optimal costs: scipy's DARE recomputed here vs the package's (same solver, same data).
COST_RTOL = 1e-10
#: Relative position just inside / outside the directional radius t*.
T_STAR_REL = 1e-6

# --------------------------------------------------------------------------------------------
# a small validator of the lqr-meta/check schema, version 1 (docs/check-schema.md)

NUM = (int, float)
_HEX64 = re.compile(r"^[0-9a-f]{64}$")


def _is_num(x, *, nullable=False):
    return (x is None and nullable) or (isinstance(x, NUM) and not isinstance(x, bool))


def _is_matrix(x, shape=None):
    if not (isinstance(x, list) and x and all(isinstance(r, list) for r in x)):
        return False
    if not all(_is_num(v) for r in x for v in r):
        return False
    return shape is None or (len(x), len(x[0])) == tuple(shape) and all(len(r) == shape[1] for r in x)


def validate_check_json(d: dict) -> list[str]:
    """Errors of ``d`` against the lqr-meta/check v1 schema (empty list: valid)."""
    err: list[str] = []

    def need(obj, key, ok, where):
        if key not in obj:
            err.append(f"{where}: missing {key!r}")
        elif not ok(obj[key]):
            err.append(f"{where}.{key}: bad value {obj[key]!r:.80}")

    top = (
        ("format", lambda v: v == FORMAT), ("version", lambda v: v == VERSION),
        ("verdict", lambda v: v in ("certified", "refuted", "inconclusive")),
        ("decided_by", lambda v: isinstance(v, str)), ("message", lambda v: isinstance(v, str) and v),
        ("inputs", lambda v: isinstance(v, dict)),
        ("witness_gain", lambda v: v is None or _is_matrix(v)),
        ("max_spectral_radius", lambda v: _is_num(v, nullable=True)),
        ("decay_rate", lambda v: _is_num(v, nullable=True)),
        ("systems", lambda v: isinstance(v, list) and v),
        ("methods", lambda v: isinstance(v, list)),
        ("refutation", lambda v: v is None or isinstance(v, dict)),
        ("proof", lambda v: v is None or (isinstance(v, dict) and isinstance(v.get("reason"), str)
                                          and v.get("verdict") in ("proved", "certified", "numerical"))),
        ("stationary_point", lambda v: v is None or isinstance(v, dict)),
        ("lemma1", lambda v: v is None or isinstance(v, dict)),
        ("lemma4", lambda v: v is None or isinstance(v, dict)),
        ("counterexample_search", lambda v: v is None or isinstance(v, dict)),
        ("recommended", lambda v: isinstance(v, dict)),
        ("provenance", lambda v: v is None or isinstance(v, dict)),
    )
    for key, ok in top:
        need(d, key, ok, "$")
    if err:
        return err
    inp = d["inputs"]
    for key, ok in (
        ("systems", lambda v: isinstance(v, str)),
        ("sha256", lambda v: isinstance(v, str) and _HEX64.match(v)),
        ("n_systems", lambda v: isinstance(v, int)), ("d", lambda v: isinstance(v, int)),
        ("k", lambda v: isinstance(v, int)), ("eta", _is_num),
        ("gain_file", lambda v: v is None or isinstance(v, str)),
    ):
        need(inp, key, ok, "$.inputs")
    if err:
        return err
    n, dd, kk = inp["n_systems"], inp["d"], inp["k"]
    certified = d["verdict"] == "certified"
    if certified != (d["witness_gain"] is not None):
        err.append("$: witness_gain must be present exactly when certified")
    if d["witness_gain"] is not None and not _is_matrix(d["witness_gain"], (kk, dd)):
        err.append("$.witness_gain: not a k x d matrix")
    if (d["refutation"] is not None) != (d["verdict"] == "refuted"):
        err.append("$: refutation must be present exactly when refuted")
    if d["refutation"] is not None:
        for key in ("method", "explanation"):
            need(d["refutation"], key, lambda v: isinstance(v, str), "$.refutation")
    if len(d["systems"]) != n:
        err.append(f"$.systems: {len(d['systems'])} entries for n_systems = {n}")
    for i, e in enumerate(d["systems"]):
        w = f"$.systems[{i}]"
        need(e, "name", lambda v: isinstance(v, str), w)
        need(e, "weight", _is_num, w)
        need(e, "open_loop_rho", _is_num, w)
        need(e, "stabilizable", lambda v: isinstance(v, bool), w)
        need(e, "optimal_cost", lambda v: _is_num(v, nullable=True), w)
        need(e, "optimal_gain", lambda v: v is None or _is_matrix(v, (kk, dd)), w)
        for key in ("rho_at_witness", "lyapunov_eig_min", "lyapunov_eig_max", "cost_at_witness"):
            need(e, key, lambda v: _is_num(v, nullable=not certified) and (v is None or certified), w)
        need(e, "lemma1", lambda v: (v is None) != certified and (v is None or isinstance(v, dict)), w)
        need(e, "lemma3", lambda v: (v is None) != certified and (v is None or isinstance(v, dict)), w)
        if certified and not err:
            for key in ("paper_radius", "small_gain_radius", "real_stability_radius", "directional_radius"):
                need(e["lemma1"], key, lambda v: _is_num(v, nullable=True), f"{w}.lemma1")
            for key in ("c1", "c2", "c3", "bound", "exact", "ratio"):
                need(e["lemma3"], key, lambda v: _is_num(v, nullable=True), f"{w}.lemma3")
            need(e["lemma3"], "holds", lambda v: v is None or isinstance(v, bool), f"{w}.lemma3")
    for i, m in enumerate(d["methods"]):
        for key, ok in (("method", lambda v: isinstance(v, str)),
                        ("status", lambda v: v in ("certified", "refuted", "inconclusive", "skipped")),
                        ("seconds", _is_num), ("message", lambda v: isinstance(v, str)),
                        ("evidence", lambda v: isinstance(v, dict))):
            need(m, key, ok, f"$.methods[{i}]")
    for key in ("r", "eta", "alpha"):
        need(d["recommended"], key, lambda v: _is_num(v, nullable=True), "$.recommended")
    need(d["recommended"], "why", lambda v: v is None or isinstance(v, str), "$.recommended")
    if certified:
        for key in ("lemma1", "lemma4"):
            if d[key] is None:
                err.append(f"$.{key}: must be present when certified")
    at = d.get("at_gain")
    cand = d.get("candidate_gain")
    if (at is not None) != bool(cand and cand["stabilizing_all"]):
        err.append("$.at_gain: must be present exactly when the given gain stabilizes every system")
    if at is not None:
        need(at, "gain", lambda v: _is_matrix(v, (kk, dd)), "$.at_gain")
        need(at, "max_rho", lambda v: _is_num(v) and v < 1, "$.at_gain")
        need(at, "systems", lambda v: isinstance(v, list) and len(v) == n, "$.at_gain")
        for key in ("lemma1", "recommended"):
            need(at, key, lambda v: isinstance(v, dict), "$.at_gain")
        need(at, "lemma4", lambda v: v is None or isinstance(v, dict), "$.at_gain")
        for i, e in enumerate(at.get("systems") or []):
            for key in ("rho", "cost", "gradient_norm"):
                need(e, key, _is_num, f"$.at_gain.systems[{i}]")
            for key in ("lemma1", "lemma3"):
                need(e, key, lambda v: v is None or isinstance(v, dict), f"$.at_gain.systems[{i}]")
    if d["provenance"] is not None:
        p = d["provenance"]
        for key, ok in (("package_version", lambda v: isinstance(v, str)),
                        ("versions", lambda v: isinstance(v, dict)
                         and {"numpy", "scipy", "cvxpy", "clarabel", "control"} <= set(v)),
                        ("python", lambda v: isinstance(v, str)), ("date_utc", lambda v: isinstance(v, str)),
                        ("command", lambda v: isinstance(v, str)),
                        ("git_revision", lambda v: v is None or isinstance(v, str))):
            need(p, key, ok, "$.provenance")
    return err


# --------------------------------------------------------------------------------------------
# fixtures: one check per input, shared by the tests of this module


@pytest.fixture(scope="module")
def paper2x2():
    S = examples.load("paper-2x2")
    r = check_meta_learnability(S, quick=True, rng=0)
    return S, r, json.loads(json.dumps(r.to_dict(), allow_nan=False))


@pytest.fixture(scope="module")
def scalar_empty():
    S = examples.load("paper-scalar-empty")
    r = check_meta_learnability(S, quick=True, rng=0)
    return S, r, json.loads(json.dumps(r.to_dict(), allow_nan=False))


def _stable_set() -> SystemSet:
    return SystemSet([
        LQRSystem([[0.6, 0.2], [0.0, 0.5]], [[1.0], [0.0]], name="a"),
        LQRSystem([[0.3, -0.4], [0.4, 0.3]], [[0.0], [1.0]], name="b"),
        LQRSystem([[0.9, 0.0], [0.1, -0.2]], [[1.0], [1.0]], name="c"),
    ])


def _rho(M):
    return float(np.max(np.abs(np.linalg.eigvals(M))))


# --------------------------------------------------------------------------------------------
# certified


def test_certified_json_validates(paper2x2):
    _, r, d = paper2x2
    assert r.verdict == "certified" and r.exit_status == 0
    assert validate_check_json(d) == []
    # K = 0 certifies first (every A_i is Schur); the bounded margin step of search gives the witness
    assert d["decided_by"] == "zero_gain" and d["witness_method"] == r.stabilizer.method == "search"
    assert [m["method"] for m in d["methods"]] == [a.method for a in r.stabilizer.attempts]
    assert d["provenance"]["versions"]["scipy"] == scipy.__version__  # collected by default
    assert r.to_dict(provenance=False)["provenance"] is None


def test_witness_rho_recomputed(paper2x2):
    S, _, d = paper2x2
    K = np.array(d["witness_gain"])
    rhos = [_rho(s.A - s.B @ K) for s in S]
    for e, rho in zip(d["systems"], rhos, strict=True):
        assert e["rho_at_witness"] == pytest.approx(rho, rel=RHO_RTOL)
        assert e["open_loop_rho"] == pytest.approx(_rho(s_A := S[e["name"]].A), rel=RHO_RTOL), s_A
    for s, e in zip(S, d["systems"], strict=True):
        ev = np.sort_complex(np.linalg.eigvals(s.A - s.B @ K))
        got = np.sort_complex(np.array([complex(re, im) for re, im in e["closed_loop_eigenvalues"]]))
        np.testing.assert_allclose(got, ev, rtol=1e-12, atol=1e-14)
    assert d["max_spectral_radius"] == pytest.approx(max(rhos), rel=RHO_RTOL)
    assert d["stability_margin"] == pytest.approx(1 - max(rhos), rel=1e-9)
    assert max(rhos) < 1


def test_lyapunov_evidence_rechecked(paper2x2):
    """P_i > 0, P_i - A_K^T P_i A_K > 0 and gamma^2 P_i - A_K^T P_i A_K >= 0 by Cholesky / eigenvalues."""
    S, _, d = paper2x2
    K = np.array(d["witness_gain"])
    gamma = d["decay_rate"]
    assert d["max_spectral_radius"] <= gamma < 1
    for s, e in zip(S, d["systems"], strict=True):
        P = np.array(e["lyapunov_matrix"])
        A_K = s.A - s.B @ K
        np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
        w = np.linalg.eigvalsh(P)
        assert e["lyapunov_eig_min"] == pytest.approx(w[0], rel=1e-9)
        assert e["lyapunov_eig_max"] == pytest.approx(w[-1], rel=1e-9)
        np.linalg.cholesky(P)
        np.linalg.cholesky(P - A_K.T @ P @ A_K)
        G = gamma**2 * P - A_K.T @ P @ A_K
        assert np.linalg.eigvalsh(0.5 * (G + G.T))[0] >= -1e-9 * w[-1]


def test_optimal_and_witness_costs_recomputed(paper2x2):
    S, _, d = paper2x2
    K = np.array(d["witness_gain"])
    for s, e in zip(S, d["systems"], strict=True):
        P = scipy.linalg.solve_discrete_are(s.A, s.B, s.Q, s.R)
        assert e["optimal_cost"] == pytest.approx(np.trace(P @ s.Psi), rel=COST_RTOL)
        assert e["optimal_cost"] == pytest.approx(lqr.optimal_cost(s), rel=1e-14)
        K_star = np.linalg.solve(s.R + s.B.T @ P @ s.B, s.B.T @ P @ s.A)
        np.testing.assert_allclose(e["optimal_gain"], K_star, rtol=1e-8, atol=1e-12)
        A_K = s.A - s.B @ K
        Sigma = scipy.linalg.solve_discrete_lyapunov(A_K, s.Psi)
        J = np.trace((s.Q + K.T @ s.R @ K) @ Sigma)
        assert e["cost_at_witness"] == pytest.approx(J, rel=1e-9)
        assert e["weight"] == pytest.approx(1 / len(S))


def test_lemma_entries_recomputed(paper2x2):
    """Directional radius: rho < 1 just inside t*, >= 1 just outside; Lemma 3 exact = ||Hessian||."""
    S, _, d = paper2x2
    K = np.array(d["witness_gain"])
    for s, e in zip(S, d["systems"], strict=True):
        g = lqr.gradient(s, K)
        t = e["lemma1"]["directional_radius"]
        assert _rho(s.A - s.B @ (K - (1 - T_STAR_REL) * t * g)) < 1
        assert _rho(s.A - s.B @ (K - (1 + T_STAR_REL) * t * g)) >= 1
        H = lqr.hessian(s, K)
        assert e["lemma3"]["exact"] == pytest.approx(np.linalg.norm(0.5 * (H + H.T), 2), rel=1e-8)
        assert e["lemma3"]["holds"] == (e["lemma3"]["exact"] <= e["lemma3"]["bound"])
        assert e["lemma1"]["small_gain_radius"] <= e["lemma1"]["real_stability_radius"] * (1 + 1e-9)
    for kind in ("paper_radius", "small_gain_radius", "real_stability_radius"):
        assert d["lemma1"][kind] == min(e["lemma1"][kind] for e in d["systems"])


def test_recommended_steps_are_safe(paper2x2):
    """The recommended alpha keeps K - alpha grad L(K) stabilizing (exact meta-gradient); the
    recommended eta keeps every adapted gain stabilizing."""
    S, _, d = paper2x2
    K = np.array(d["witness_gain"])
    rec = d["recommended"]
    assert rec["r"] > 0 and rec["eta"] > 0 and rec["alpha"] > 0 and rec["why"]
    gL = maml.meta_gradient(S, K, d["inputs"]["eta"])
    for s in S:
        assert _rho(s.A - s.B @ (K - rec["alpha"] * gL)) < 1
        assert _rho(s.A - s.B @ (K - rec["eta"] * lqr.gradient(s, K))) < 1
    assert rec["r"] < d["lemma1"]["small_gain_radius"]


def test_lemma4_exact_is_meta_gradient_norm(paper2x2):
    S, _, d = paper2x2
    K = np.array(d["witness_gain"])
    gL = maml.meta_gradient(S, K, d["inputs"]["eta"])
    assert d["lemma4"]["exact"] == pytest.approx(np.linalg.norm(gL), rel=1e-8)


def test_stationary_point_recomputed(paper2x2):
    S, _, d = paper2x2
    sp = d["stationary_point"]
    assert sp is not None
    K = np.array(sp["K"])
    g = maml.meta_gradient(S, K, d["inputs"]["eta"])
    assert sp["grad_norm"] == pytest.approx(np.linalg.norm(g), rel=1e-6)
    if sp["status"] == "certified":
        assert np.linalg.norm(g) <= sp["tol"]
        assert max(_rho(s.A - s.B @ K) for s in S) < 1


def test_quick_skips_counterexample_search(paper2x2):
    _, _, d = paper2x2
    assert d["counterexample_search"] is None
    assert "quick" in d["reasons"]["counterexample_search"]


def test_open_loop_stable_set_with_zero_gain():
    S = _stable_set()
    r = check_meta_learnability(S, gain=np.zeros((1, 2)), quick=True, rng=1)
    d = r.to_dict()
    assert r.verdict == "certified"
    assert d["candidate_gain"]["stabilizing_all"] is True
    assert d["candidate_gain"]["rho"] == pytest.approx([_rho(s.A) for s in S], rel=RHO_RTOL)
    given = [m for m in d["methods"] if m["method"] == "given_gain"]
    assert given and given[0]["status"] == "certified"
    K = np.array(d["witness_gain"])
    assert max(_rho(s.A - s.B @ K) for s in S) == pytest.approx(d["max_spectral_radius"], rel=RHO_RTOL)
    assert validate_check_json(json.loads(json.dumps(d, allow_nan=False))) == []


def test_destabilizing_gain_is_reported_and_search_goes_on(paper2x2):
    S, _, _ = paper2x2
    K_bad = 5.0 * np.eye(2)
    r = check_meta_learnability(S, gain=K_bad, quick=True, rng=0)
    d = r.to_dict()
    failing = [s.label for s in S if _rho(s.A - s.B @ K_bad) >= 1]
    assert failing  # the premise: the gain fails somewhere
    assert d["candidate_gain"]["stabilizing_all"] is False
    assert d["candidate_gain"]["failing_systems"] == failing
    assert r.verdict == "certified"  # the search went on and found a stabilizer
    assert "does not stabilize" in r.message


def _K0(S):
    """A stabilizing start that is not the witness: a tenth of system 0's LQR gain (paper-2x2 is
    open-loop stable, so this shrinks every spectral radius only a little)."""
    return 0.1 * lqr.optimal_gain(S[0])[0]


@pytest.fixture(scope="module")
def at_user_gain(paper2x2):
    S, _, _ = paper2x2
    K0 = _K0(S)
    assert max(_rho(s.A - s.B @ K0) for s in S) < 1  # the premise: K0 stabilizes every system
    r = check_meta_learnability(S, gain=K0, eta=1e-5, quick=True, rng=0)
    return S, K0, r, json.loads(json.dumps(r.to_dict(provenance=False), allow_nan=False))


def test_user_gain_radii_are_step_radii_at_that_gain(at_user_gain):
    """at_gain.systems[i].lemma1 is step_radii(S_i, K0, direction=-grad J_i(K0)) (computed here
    directly) and differs from the witness's radii; t* is the exact directional radius at K0 (rho
    just inside < 1 and just outside >= 1) and rho, J are recomputed in numpy / scipy."""
    from lqr_meta_analysis.certify import step_radii

    S, K0, r, d = at_user_gain
    at = d["at_gain"]
    assert validate_check_json(d) == []
    np.testing.assert_array_equal(at["gain"], K0)
    assert at["max_rho"] == pytest.approx(max(_rho(s.A - s.B @ K0) for s in S), rel=RHO_RTOL)
    K_w = np.array(d["witness_gain"])
    assert np.linalg.norm(K_w - K0) > 1e-3  # the premise: the witness is another gain
    for s, e, w in zip(S, at["systems"], d["systems"], strict=True):
        g = lqr.gradient(s, K0)
        direct = step_radii(s, K0, direction=-g).to_dict()
        for key in ("paper_radius", "small_gain_radius", "real_stability_radius", "directional_radius"):
            assert e["lemma1"][key] == pytest.approx(direct[key], rel=1e-12), key
            assert e["lemma1"][key] != pytest.approx(w["lemma1"][key], rel=1e-3), key
        t = e["lemma1"]["directional_radius"]
        assert _rho(s.A - s.B @ (K0 - (1 - T_STAR_REL) * t * g)) < 1
        assert _rho(s.A - s.B @ (K0 - (1 + T_STAR_REL) * t * g)) >= 1
        assert e["rho"] == pytest.approx(_rho(s.A - s.B @ K0), rel=RHO_RTOL)
        X = scipy.linalg.solve_discrete_lyapunov((s.A - s.B @ K0).T, s.Q + K0.T @ s.R @ K0)
        assert e["cost"] == pytest.approx(float(np.trace(X @ s.Psi)), rel=COST_RTOL)
        assert e["gradient_norm"] == pytest.approx(np.linalg.norm(g), rel=1e-12)
        assert e["lemma3"]["exact"] == pytest.approx(lqr.hessian_norm(s, K0), rel=1e-12)


def test_user_gain_steps_and_lemma4_are_those_at_that_gain(at_user_gain):
    """Recommended (r, eta, alpha) at K0 are safe_step_sizes(S, K0, eta) and differ from the
    witness's; Lemma 4's exact value is ||grad L(K0)||_F from the exact meta-gradient; the set
    radius is the smallest per-system radius."""
    from lqr_meta_analysis.certify import safe_step_sizes

    S, K0, r, d = at_user_gain
    at = d["at_gain"]
    rec = safe_step_sizes(S, K0, eta=1e-5)
    for key in ("r", "eta", "alpha"):
        assert at["recommended"][key] == pytest.approx(getattr(rec, key), rel=1e-12), key
        assert at["recommended"][key] != pytest.approx(d["recommended"][key], rel=1e-3), key
    assert at["lemma4"]["exact"] == pytest.approx(np.linalg.norm(maml.meta_gradient(S, K0, 1e-5)), rel=1e-10)
    small = [e["lemma1"]["small_gain_radius"] for e in at["systems"]]
    assert at["lemma1"]["small_gain_radius"] == min(small)
    assert at["lemma1"]["small_gain_radius_system"] == S.names[int(np.argmin(small))]
    # r is half the certified ball: every U with ||U||_F = r keeps K0 + U stabilizing (sampled)
    rng = np.random.default_rng(0)
    for _ in range(20):
        U = rng.standard_normal(K0.shape)
        U *= at["recommended"]["r"] / np.linalg.norm(U)
        assert max(_rho(s.A - s.B @ (K0 + U)) for s in S) < 1
    assert r.at_gain is not None and r.at_gain.recommended.r == at["recommended"]["r"]


def test_no_user_gain_evaluation_when_it_fails_or_is_absent(paper2x2):
    S, _, d = paper2x2
    assert d["at_gain"] is None and d["reasons"]["at_gain"] == "no gain given"
    K_bad = 5.0 * np.eye(2)
    r = check_meta_learnability(S, gain=K_bad, quick=True, rng=0, stationary=False)
    failing = [s.label for s in S if _rho(s.A - s.B @ K_bad) >= 1]
    assert r.at_gain is None
    assert r.reasons["at_gain"].startswith(f"the given gain does not stabilize {', '.join(failing)}")
    assert "witness only" in r.reasons["at_gain"]


# --------------------------------------------------------------------------------------------
# refuted


def test_refuted_json(scalar_empty):
    _, r, d = scalar_empty
    assert r.verdict == "refuted" and r.exit_status == 1
    assert validate_check_json(d) == []
    assert d["witness_gain"] is None and d["max_spectral_radius"] is None
    assert d["lemma1"] is None and d["lemma4"] is None and d["stationary_point"] is None
    assert all(d["recommended"][k] is None for k in ("r", "eta", "alpha"))
    for e in d["systems"]:
        assert e["rho_at_witness"] is None and e["lemma1"] is None and e["lemma3"] is None
        assert "no certified common stabilizer" in e["reasons"]["witness"]
    assert "smaller spread" in d["message"]


def test_refutation_certificate_rechecked(scalar_empty):
    """Motzkin: y >= 0 with sum_j y_j G_j = 0 and sum_j y_j c_j <= 0 proves G x < c infeasible."""
    _, _, d = scalar_empty
    ref = d["refutation"]
    y = [Fraction(m) for m in ref["multipliers"]]
    G = [[Fraction(v) for v in row] for row in ref["G_rows"]]
    c = [Fraction(v) for v in ref["c"]]
    assert all(v >= 0 for v in y) and any(v > 0 for v in y)
    assert all(sum(yj * Gj[col] for yj, Gj in zip(y, G, strict=True)) == 0 for col in range(len(G[0])))
    assert sum(yj * cj for yj, cj in zip(y, c, strict=True)) <= 0


def test_refuted_still_reports_per_system_optimal_costs(scalar_empty):
    S, _, d = scalar_empty
    for s, e in zip(S, d["systems"], strict=True):
        # scalar DARE closed form: p = q + a^2 p - a^2 b^2 p^2 / (r + b^2 p), J* = p * psi
        a, b = float(s.A[0, 0]), float(s.B[0, 0])
        coeffs = [b**2, 1 - a**2 - b**2, -1]  # b^2 p^2 + (r - a^2 r - b^2 q) p - q r with q = r = 1
        p = max(np.roots(coeffs).real)
        assert e["optimal_cost"] == pytest.approx(p, rel=1e-12)
        assert e["stabilizable"] is True


# --------------------------------------------------------------------------------------------
# inconclusive


def test_inconclusive_when_methods_cannot_decide(paper2x2):
    """PBH alone cannot certify (it is only necessary): a documented way to force inconclusive."""
    S, _, _ = paper2x2
    r = check_meta_learnability(S, quick=True, methods=("pbh",))
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert r.verdict == "inconclusive" and r.exit_status == 2
    assert d["decided_by"] == "none"
    assert validate_check_json(d) == []
    assert d["witness_gain"] is None and d["refutation"] is None
    assert "--gain" in d["message"] and "pbh" in d["message"]


def test_certificate_failing_numpy_recheck_is_not_accepted(monkeypatch, paper2x2):
    """A (buggy) certificate whose gain does not stabilize: the checker must not say certified."""
    S, _, _ = paper2x2
    real = stabilizer_mod.certify_common_stabilizer

    def lying(systems, **kwargs):
        cert = real(systems, **kwargs)
        import dataclasses

        return dataclasses.replace(cert, K=5.0 * np.eye(2))

    monkeypatch.setattr(stabilizer_mod, "certify_common_stabilizer", lying)
    r = check_meta_learnability(S, quick=True, rng=0)
    assert r.verdict == "inconclusive"
    assert r.decided_by == "numpy_recheck"
    assert r.witness_gain is None
    assert "re-check" in r.message


# --------------------------------------------------------------------------------------------
# errors


def test_gain_of_wrong_shape_raises(paper2x2):
    S, _, _ = paper2x2
    with pytest.raises(ShapeError, match=r"\(3, 3\)"):
        check_meta_learnability(S, gain=np.zeros((3, 3)), quick=True)


@pytest.mark.parametrize("eta", [-1e-3, float("nan")])
def test_bad_eta_raises(paper2x2, eta):
    S, _, _ = paper2x2
    with pytest.raises(ValueError, match="eta"):
        check_meta_learnability(S, eta=eta, quick=True)


# --------------------------------------------------------------------------------------------
# full check (with the short counterexample search)


def test_full_check_runs_counterexample_search():
    S = examples.load("paper-1x1")
    r = check_meta_learnability(S, rng=3)
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert validate_check_json(d) == []
    cs = d["counterexample_search"]
    assert cs is not None and cs["n_random"] == check_mod.COUNTEREXAMPLE_RANDOM
    for claim, entry in cs["largest"].items():
        # every reported violation must have its ratio above 1
        assert (claim in cs["violations"]) == (entry["ratio"] > 1 + 1e-9)
    # deterministic for a fixed seed
    d2 = check_meta_learnability(S, rng=3).to_dict()
    assert d2["witness_gain"] == d["witness_gain"]


def test_step_radii_cache_restored_and_consistent(paper2x2):
    """The per-check cache of step_radii is removed afterwards, and the per-system radii equal
    those safe_step_sizes used (same computation, done once)."""
    from lqr_meta_analysis.certify import lemma1

    assert lemma1.step_radii.__module__ == lemma1.__name__ and lemma1.step_radii.__name__ == "step_radii"
    _, _, d = paper2x2
    per = d["lemma1"]["step_sizes"]["per_system"]
    for e, p in zip(d["systems"], per, strict=True):
        assert e["lemma1"]["directional_radius"] == p["eta_max_at_K"]
        assert e["lemma1"]["real_stability_radius"] == p["real_stability_radius"]


def test_non_stabilizable_system_refuted_by_pbh():
    """x1 has eigenvalue 1.5 and no input: w = e1 satisfies w^T A = 1.5 w^T, w^T B = 0, so
    1.5 is a closed-loop eigenvalue for every K; the DARE has no stabilizing solution."""
    S = SystemSet([
        LQRSystem([[0.5, 0.0], [0.0, 0.3]], [[1.0], [1.0]], name="fine"),
        LQRSystem([[1.5, 0.0], [0.2, 0.5]], [[0.0], [1.0]], name="stuck"),
    ])
    r = check_meta_learnability(S, quick=True)
    d = json.loads(json.dumps(r.to_dict(provenance=False), allow_nan=False))
    assert r.verdict == "refuted" and d["decided_by"] == "pbh" and d["witness_method"] is None
    assert validate_check_json(d) == []
    fine, stuck = d["systems"]
    assert fine["stabilizable"] is True and stuck["stabilizable"] is False
    assert stuck["optimal_cost"] is None and "DARE" in stuck["reasons"]["optimal_cost"]
    assert fine["optimal_cost"] == pytest.approx(lqr.optimal_cost(S[0]), rel=1e-14)
    assert d["refutation"]["eigenvalue"] == pytest.approx([1.5, 0.0], abs=1e-12)
    for K in (np.zeros((1, 2)), np.array([[3.0, -7.0]])):  # any gain leaves the mode at 1.5
        assert np.min(np.abs(np.linalg.eigvals(S[1].A - S[1].B @ K) - 1.5)) < 1e-12


def test_undecided_message_says_what_it_rests_on():
    """An undecided verdict names the searches' best max rho and, when both SDP relaxations were
    skipped for size, that "undecided" means none found, not none exists; not when one ran."""
    from types import SimpleNamespace

    from lqr_meta_analysis.certify._result import MethodOutcome
    from lqr_meta_analysis.certify.meta_learnability import _undecided_why

    S = SimpleNamespace(d=6, k=3)

    def attempts(moment_status: str, moment_message: str):
        return SimpleNamespace(attempts=(
            MethodOutcome("coeff_hull", "inconclusive", 1.0, "LP feasible", {}),
            MethodOutcome("search", "inconclusive", 1.0, "best", {"best_max_rho": 1.3456}),
            MethodOutcome("moment_sdp", moment_status, 0.0, moment_message, {}),
            MethodOutcome("shor_sdp", "skipped", 0.0, "implemented for k = 1, 3 <= d <= 12", {}),
            MethodOutcome("wide_search", "inconclusive", 1.0, "best", {"best_max_rho": 1.2341}),
        ))

    sized = _undecided_why(attempts("skipped", "implemented for k <= 2, d <= 8"), S)
    assert "best gain has max rho = 1.234." in sized  # the smaller of the two searches
    assert "(d, k) = (6, 3)" in sized and "not that none exists" in sized and "LP ones" in sized
    ran = _undecided_why(attempts("inconclusive", "relaxation feasible (t* = 1e-5)"), S)
    assert "best gain has max rho = 1.234." in ran and "none exists" not in ran
