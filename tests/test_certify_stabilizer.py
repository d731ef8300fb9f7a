"""Known-answer tests of Assumption 1.1 certificates (certify/stabilizer.py and its methods)."""

from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest

from lqr_meta_analysis import LQRSystem, ShapeError, SystemSet, examples
from lqr_meta_analysis.certify import certify_common_stabilizer, verify_common_stabilizer
from lqr_meta_analysis.certify._lp import jury2_system, solve_strict
from lqr_meta_analysis.certify._search import max_rho_and_gradient

#: Central finite-difference step and tolerance for the eigenvalue-modulus gradient.
FD_STEP, FD_TOL = 1e-6, 1e-6


def _fr(s: str) -> Fraction:
    return Fraction(s)


def _check_motzkin(ref: dict) -> None:
    """Re-verify a Motzkin certificate from its JSON numbers: y >= 0, sum y_j G_j = 0, sum y_j c_j <= 0."""
    y = [_fr(v) for v in ref["multipliers"]]
    G = [[_fr(v) for v in row] for row in ref["G_rows_exact"]]
    c = [_fr(v) for v in ref["c_exact"]]
    assert np.allclose(np.array(G, dtype=float), ref["G_rows"])
    assert np.allclose(np.array(c, dtype=float), ref["c"])
    assert all(v >= 0 for v in y) and any(v > 0 for v in y)
    n = len(G[0])
    assert all(sum(yj * Gj[col] for yj, Gj in zip(y, G, strict=True)) == 0 for col in range(n))
    assert sum(yj * cj for yj, cj in zip(y, c, strict=True)) <= 0


def paper_scalar() -> SystemSet:
    """Section V: A1 = 3, B1 = 4, A2 = 1, B2 = -1; stabilizing sets (1/2, 1) and (-2, 0)."""
    return SystemSet([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[-1.0]])])


def test_paper_scalar_example_refuted_with_exact_certificate():
    c = certify_common_stabilizer(paper_scalar())
    assert c.status == "refuted" and c.method == "slab_lp" and c.K is None
    ref = c.refutation.to_dict()
    _check_motzkin(ref)
    # the rows used are true slab inequalities g K < c of the systems: -b K < 1 - a or b K < 1 + a
    true_rows = {(-4.0, -2.0), (4.0, 4.0), (1.0, 0.0), (-1.0, 2.0)}
    assert {(g[0], cj) for g, cj in zip(ref["G_rows"], ref["c"], strict=True)} <= true_rows
    # K > 1/2 (system S0) and K < 0 (system S1): the paper's empty intersection
    assert {(g[0], cj) for g, cj in zip(ref["G_rows"], ref["c"], strict=True)} == {(-4.0, -2.0), (1.0, 0.0)}
    json.dumps(c.to_dict(), allow_nan=False)


def test_search_alone_never_refutes():
    c = certify_common_stabilizer(paper_scalar(), methods=("search",), rng=0, search_starts=3)
    assert c.status == "inconclusive" and c.refutation is None
    assert "best max rho" in c.message


def test_slab_lp_gives_the_exact_minimax_gain():
    """|3 - 4K| and |1 - K| are equal at K = 0.8 where both are 0.2 (the minimax)."""
    S = SystemSet([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[1.0]])])
    c = certify_common_stabilizer(S, methods=("slab_lp",))
    assert c.status == "certified" and c.method == "slab_lp"
    assert c.K[0, 0] == pytest.approx(0.8, abs=1e-9)
    assert c.max_rho == pytest.approx(0.2, abs=1e-9)
    assert 0.2 < c.decay_rate <= 0.2 + 1e-3


def test_pbh_refutes_with_left_eigenvector():
    """The mode 1.5 of A = [[1.5, 0], [0.3, 0.5]] is invisible to B = e2: e1^T A = 1.5 e1^T, e1^T B = 0."""
    bad = LQRSystem([[1.5, 0.0], [0.3, 0.5]], [[0.0], [1.0]], name="bad")
    good = LQRSystem([[0.5, 0.0], [0.0, 0.5]], [[1.0], [1.0]], name="good")
    c = certify_common_stabilizer([good, bad])
    assert c.status == "refuted" and c.method == "pbh"
    ref = c.refutation.to_dict()
    assert ref["name"] == "bad"
    lam = complex(*ref["eigenvalue"])
    w = np.array(ref["left_vector_re"]) + 1j * np.array(ref["left_vector_im"])
    assert abs(lam - 1.5) < 1e-12 and abs(lam) >= 1
    assert np.linalg.norm(w) == pytest.approx(1.0)
    assert np.linalg.norm(w @ bad.A - lam * w) < 1e-12
    assert np.linalg.norm(w @ bad.B) < 1e-12
    # consequence: 1.5 is a closed-loop eigenvalue for any gain
    K = np.random.default_rng(0).standard_normal((1, 2))
    assert np.min(np.abs(np.linalg.eigvals(bad.A - bad.B @ K) - 1.5)) < 1e-9


def test_pbh_reports_its_residuals_for_a_nearly_uncontrollable_mode():
    """B = (1e-11, 1): the mode 1.5 is invisible to B up to 1e-11 < PBH_RTOL * ||[A, B]||, so
    PBH refutes; the reported residuals ||w^H (A - lambda I)|| and ||w^H B|| (both ~5e-12 here,
    not 0) are recomputed from the reported (lambda, w)."""
    from lqr_meta_analysis.certify._pbh import PBH_RTOL, pbh_test

    s = LQRSystem([[1.5, 0.0], [0.3, 0.5]], [[1e-11], [1.0]], name="weak")
    r = pbh_test(s)
    assert not r.stabilizable and r.eigenvalue is not None and r.left_vector is not None
    lam = r.eigenvalue
    w = r.left_vector
    res_A = np.linalg.norm(w @ (s.A - lam * np.eye(2)))
    res_B = np.linalg.norm(w @ s.B)
    assert res_A > 0 and res_B > 0
    assert r.residual_A == pytest.approx(res_A, rel=1e-6)
    assert r.residual_B == pytest.approx(res_B, rel=1e-6)
    assert max(res_A, res_B) <= PBH_RTOL * np.linalg.norm(np.hstack([s.A, s.B]), 2)
    assert r.scale == pytest.approx(np.linalg.norm(np.hstack([s.A, s.B]), 2), rel=1e-12)


def _grid_feasible(S, K1, K2) -> bool:
    for a in K1:
        for b in K2:
            K = np.array([[a, b]])
            if all(np.max(np.abs(np.linalg.eigvals(s.A - s.B @ K))) < 1 for s in S):
                return True
    return False


def test_jury_lp_agrees_with_grid_on_random_2x1_instances():
    """d = 2, k = 1: the Jury LP is exact. Brute force on a grid of K must agree: a grid point
    that stabilizes all systems implies LP-feasible; an LP-infeasible instance has no such point
    (and a verified certificate); LP-feasible instances with a Chebyshev ball well inside the
    grid have a stabilizing grid point."""
    rng = np.random.default_rng(7)
    grid = np.linspace(-4, 4, 81)
    step = grid[1] - grid[0]
    seen = {True: 0, False: 0}
    interior = 0
    for _ in range(24):
        S = SystemSet([LQRSystem(0.9 * rng.standard_normal((2, 2)), rng.standard_normal((2, 1)))
                       for _ in range(2)])
        st = jury2_system(S)
        out = solve_strict(st)
        assert out.feasible is not None
        seen[out.feasible] += 1
        grid_ok = _grid_feasible(S, grid, grid)
        if grid_ok:
            assert out.feasible is True
        if out.feasible is False:
            assert not grid_ok
            _check_motzkin(out.certificate.to_dict())
            continue
        cheb = solve_strict(st, chebyshev_box=1e3)
        K = cheb.x.reshape(1, 2)
        assert verify_common_stabilizer(S, K).ok
        # the Chebyshev ball (radius t in K-space) lies in the open polytope; a disk of radius
        # > step centered in [-3, 3]^2 contains a grid point of [-4, 4]^2
        if np.all(np.abs(K) < 3) and cheb.t > step:
            interior += 1
            assert grid_ok
    assert seen[True] >= 3 and seen[False] >= 3 and interior >= 2, (seen, interior)


def test_jury_lp_refutation_rows_are_the_true_jury_quantities():
    """For an infeasible instance, each certificate row g.x < c must equal the stated Jury
    quantity, checked by evaluating det / trace of A - bK in numpy at random K."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        S = SystemSet([LQRSystem(0.9 * rng.standard_normal((2, 2)), rng.standard_normal((2, 1)))
                       for _ in range(2)])
        c = certify_common_stabilizer(S, methods=("jury_lp",))
        if c.status == "refuted":
            break
    else:  # pragma: no cover
        pytest.fail("no infeasible instance found")
    ref = c.refutation.to_dict()
    _check_motzkin(ref)
    for label, g, cj in zip(ref["rows"], ref["G_rows"], ref["c"], strict=True):
        name, cond = label.split(": ")
        s = S[name]
        for _ in range(3):
            K = rng.standard_normal((1, 2))
            M = s.A - s.B @ K
            tr, det = np.trace(M), np.linalg.det(M)
            lhs = float(np.dot(g, K[0]) - cj)  # must be < 0 iff the condition holds
            expect = {"det(A - bK) < 1": det - 1, "det(A - bK) > -1": -1 - det,
                      "1 - tr + det > 0": -(1 - tr + det), "1 + tr + det > 0": -(1 + tr + det)}[cond]
            assert lhs == pytest.approx(expect, abs=1e-9)


def test_necessary_trace_lp_refutes():
    """B = I, A1 = 3I, A2 = I: |tr(A_i - K)| < 2 needs tr K in (4, 8) and in (0, 4)."""
    S = SystemSet([LQRSystem(3 * np.eye(2), np.eye(2)), LQRSystem(np.eye(2), np.eye(2))])
    c = certify_common_stabilizer(S)
    assert c.status == "refuted" and c.method == "necessary_lp"
    _check_motzkin(c.refutation.to_dict())
    assert c.refutation.certificate.combined_rhs == 0  # the two open sets only touch


def lmi_hard_pair():
    """Both LMIs are infeasible for every K, yet K = [0, 0, 1.35] stabilizes both systems.

    A_i = [[M_i, 0], [n_i, a_i]], B = e3: the block M_i is unaffected by K. M1 = [[0.5, 3], [0, 0.5]]
    and M2 = M1^T are Schur stable, but rho(M1 M2) > 1, so no common quadratic Lyapunov function
    exists for {M1, M2} (a CQLF makes both contractions in one norm; cf. Liberzon & Morse, "Basic
    problems in stability and design of switched systems", IEEE Control Syst. Mag. 19(5), 1999,
    and Jungers, "The Joint Spectral Radius", 2009, Sec. 1.2), hence none for the closed loops
    (the (1,1) block of A Y A^T < Y is M Y11 M^T < Y11). And rho((M1 + M2)/2) = 2 > 1, while a
    feasible dilated LMI of de Oliveira et al. (1999) proves stability of the whole convex hull of
    the closed loops (their Thm. 2), so it is infeasible too. The scalar parts a = 1.5, 1.2 are
    unstable, so K = 0 is not a witness; |a_i - K_3| < 1 needs K_3 in (0.5, 2.2).
    """
    M1 = np.array([[0.5, 3.0], [0.0, 0.5]])
    M2 = M1.T
    A1 = np.block([[M1, np.zeros((2, 1))], [np.array([[0.2, -0.1]]), np.array([[1.5]])]])
    A2 = np.block([[M2, np.zeros((2, 1))], [np.array([[-0.3, 0.4]]), np.array([[1.2]])]])
    B = np.array([[0.0], [0.0], [1.0]])
    return SystemSet([LQRSystem(A1, B), LQRSystem(A2, B)]), M1, M2


def test_lmis_fail_but_search_certifies():
    S, M1, M2 = lmi_hard_pair()
    assert np.max(np.abs(np.linalg.eigvals(M1 @ M2))) > 1
    assert np.max(np.abs(np.linalg.eigvals(0.5 * (M1 + M2)))) > 1
    assert not verify_common_stabilizer(S, np.zeros((1, 3))).ok
    c = certify_common_stabilizer(S, methods=("cqlf_lmi", "dilated_lmi", "search"), rng=1)
    status = {a.method: a.status for a in c.attempts}
    assert status == {"cqlf_lmi": "inconclusive", "dilated_lmi": "inconclusive", "search": "certified"}
    assert c.status == "certified" and c.method == "search"
    assert 0.5 < c.K[0, 2] < 2.2
    chk = verify_common_stabilizer(S, c.K, c.P, gamma=c.decay_rate)
    assert chk.ok and c.decay_rate < 1
    # the auto strategy finds it too (LMIs are not needed there)
    assert certify_common_stabilizer(S, rng=1).status == "certified"


def test_both_lmis_certify_an_easy_set_and_pass_the_check():
    """Two systems with B = I: K = A_i - 0.3 I style gains exist; both LMIs are feasible and
    their own Lyapunov matrices pass the numpy re-check."""
    S = SystemSet([LQRSystem([[1.2, 1.0], [0.0, 0.9]], np.eye(2)),
                   LQRSystem([[1.0, 0.5], [0.2, 1.1]], np.eye(2))])
    c = certify_common_stabilizer(S, methods=("cqlf_lmi", "dilated_lmi"))
    assert [a.status for a in c.attempts] == ["certified", "certified"]
    assert c.status == "certified" and verify_common_stabilizer(S, c.K, c.P).ok


def test_lmi_solver_error_is_inconclusive(monkeypatch):
    import cvxpy as cp

    def boom(self, *args, **kwargs):
        raise cp.error.SolverError("forced failure")

    monkeypatch.setattr(cp.Problem, "solve", boom)
    S = SystemSet([LQRSystem([[0.5]], [[1.0]])])
    c = certify_common_stabilizer(S, methods=("cqlf_lmi",))
    assert c.status == "inconclusive"
    assert "solver error" in c.attempts[0].message and "forced failure" in c.attempts[0].message


def test_given_gain_failing_the_recheck_is_never_certified():
    """K = 0 leaves a = 3 unstable: the given-gain method alone must end inconclusive (no
    witness), with the failed re-check recorded, not certify the gain."""
    S = paper_scalar()
    c = certify_common_stabilizer(S, gain=np.zeros((1, 1)), methods=("given_gain",))
    assert c.status == "inconclusive" and c.K is None and c.max_rho is None
    assert [(a.method, a.status) for a in c.attempts] == [("given_gain", "inconclusive")]
    assert c.attempts[0].evidence["max_rho"] == pytest.approx(3.0, rel=1e-12)


def test_open_loop_stable_set_certifies_with_zero_gain():
    S = examples.load("paper-2x2")
    rho0 = max(np.max(np.abs(np.linalg.eigvals(s.A))) for s in S)
    assert rho0 < 1
    c = certify_common_stabilizer(S, gain=np.zeros((S.k, S.d)), methods=("given_gain",))
    assert c.status == "certified" and np.all(c.K == 0)
    assert c.max_rho == pytest.approx(rho0, rel=1e-12)
    auto = certify_common_stabilizer(S, rng=0)
    assert auto.status == "certified" and auto.max_rho <= rho0 + 1e-12


@pytest.mark.parametrize("name", ["paper-1x1", "paper-2x2", "boeing747-family"])
def test_every_certified_witness_passes_the_independent_check(name):
    S = examples.load(name)
    c = certify_common_stabilizer(S, rng=0)
    assert c.status == "certified"
    chk = verify_common_stabilizer(S, c.K, c.P, margin=c.margin, gamma=c.decay_rate)
    assert chk.ok
    assert c.max_rho <= c.decay_rate < 1
    rho = [np.max(np.abs(np.linalg.eigvals(s.A - s.B @ c.K))) for s in S]
    assert np.allclose(rho, c.rho, rtol=1e-12)
    json.dumps(c.to_dict(), allow_nan=False)


def test_eigenvalue_modulus_gradient_matches_finite_differences():
    rng = np.random.default_rng(3)
    As = [rng.standard_normal((4, 4)) for _ in range(3)]
    Bs = [rng.standard_normal((4, 2)) for _ in range(3)]
    K = rng.standard_normal((2, 4))
    _, G = max_rho_and_gradient(As, Bs, K)
    for _ in range(3):
        E = rng.standard_normal(K.shape)
        fd = (max_rho_and_gradient(As, Bs, K + FD_STEP * E)[0]
              - max_rho_and_gradient(As, Bs, K - FD_STEP * E)[0]) / (2 * FD_STEP)
        assert fd == pytest.approx(np.sum(G * E), abs=FD_TOL)


def test_bad_arguments():
    S = paper_scalar()
    with pytest.raises(ValueError, match="unknown method"):
        certify_common_stabilizer(S, methods=("magic",))
    with pytest.raises(ValueError, match="margin"):
        certify_common_stabilizer(S, margin=-1.0)
    with pytest.raises(ValueError, match="search_starts"):
        certify_common_stabilizer(S, search_starts=0)
    with pytest.raises(ShapeError, match="gain K"):
        certify_common_stabilizer(S, gain=np.zeros((2, 2)))


def test_necessary_jury_determinant_rows_refute_for_k1():
    """k = 1, d = 3: the affine determinant conditions (exact rational coefficients) refute a
    random pair; each certificate row g.x < c is checked against numpy determinants at random K."""
    rng = np.random.default_rng(11)
    S = SystemSet([LQRSystem(1.2 * rng.standard_normal((3, 3)), rng.standard_normal((3, 1)))
                   for _ in range(2)])
    c = certify_common_stabilizer(S)
    assert c.status == "refuted" and c.method == "necessary_lp"
    ref = c.refutation.to_dict()
    _check_motzkin(ref)
    assert any("det" in r for r in ref["rows"])
    I = np.eye(3)
    quantity = {  # value that must be < 0 when the named condition holds
        "tr(A - BK) > -d": lambda M: -3 - np.trace(M),
        "tr(A - BK) < d": lambda M: np.trace(M) - 3,
        "det(A - bK) < 1": lambda M: np.linalg.det(M) - 1,
        "det(A - bK) > -1": lambda M: -1 - np.linalg.det(M),
        "det(I - A + bK) > 0": lambda M: -np.linalg.det(I - M),
        "det(I + A - bK) > 0": lambda M: -np.linalg.det(I + M),
    }
    for label, g, cj in zip(ref["rows"], ref["G_rows"], ref["c"], strict=True):
        name, cond = label.split(": ")
        s = S[name]
        for _ in range(3):
            K = rng.standard_normal((1, 3))
            assert float(np.dot(g, K[0]) - cj) == pytest.approx(quantity[cond](s.A - s.B @ K), abs=1e-9)


def test_stable_pair_without_cqlf_certifies_with_zero_gain():
    """B = 0 (K irrelevant): A1 = [[0.5, 3], [0, 0.5]] and A2 = A1^T are Schur stable, so K = 0 is
    the natural witness, but rho(A1 A2) > 1 rules out a common quadratic Lyapunov function (see
    :func:`lmi_hard_pair`); the CQLF LMI must fail and the given gain must certify."""
    _, M1, M2 = lmi_hard_pair()
    S = SystemSet([LQRSystem(M1, np.zeros((2, 1))), LQRSystem(M2, np.zeros((2, 1)))])
    c = certify_common_stabilizer(S, gain=np.zeros((1, 2)), methods=("given_gain", "cqlf_lmi"))
    status = {a.method: a.status for a in c.attempts}
    assert status == {"given_gain": "certified", "cqlf_lmi": "inconclusive"}
    assert c.status == "certified" and c.method == "given_gain" and c.max_rho == pytest.approx(0.5)
    assert verify_common_stabilizer(S, c.K, c.P, gamma=c.decay_rate).ok


# --------------------------------------------------------------------------------------------
# typed results and the stage loop


def test_methods_are_the_stages_in_cost_order():
    from lqr_meta_analysis.certify import stabilizer as st

    assert st.METHODS == tuple(s.method for s in st.STAGES) == (
        "pbh", "zero_gain", "slab_lp", "jury_lp", "necessary_lp", "coeff_hull", "given_gain", "search",
        "moment_sdp", "shor_sdp", "cqlf_lmi", "dilated_lmi", "wide_search",
    )
    auto_skipped = {s.method for s in st.STAGES if s.only_without_witness}
    assert auto_skipped == {
        "necessary_lp", "coeff_hull", "moment_sdp", "shor_sdp", "cqlf_lmi", "dilated_lmi", "wide_search",
    }


def test_stage_outcome_keeps_verdict_and_evidence_consistent():
    from lqr_meta_analysis.certify.stabilizer import Candidate, StageOutcome

    with pytest.raises(ValueError, match="candidate"):
        StageOutcome(status="certified", message="no witness attached")
    with pytest.raises(ValueError, match="candidate"):
        StageOutcome(status="inconclusive", message="", candidate=Candidate("x", np.zeros((1, 1)), 0.5))
    with pytest.raises(ValueError, match="refutation"):
        StageOutcome(status="refuted", message="no certificate attached")
    with pytest.raises(ValueError, match="status"):
        StageOutcome(status="maybe", message="")


def test_an_added_stage_runs_in_the_loop_and_its_witness_is_rechecked(monkeypatch):
    """A stage appended to STAGES (the extension point) is selectable by name, runs after the
    others, and its proposal only certifies through the numpy re-check: K = 0.8 stabilizes
    |3 - 4K| = 0.2 and |1 - K| = 0.2; K = 5 does not."""
    from lqr_meta_analysis.certify import stabilizer as st

    S = SystemSet([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[1.0]])])
    seen = []

    def propose(K):
        def run(ctx):
            seen.append([a.method for a in ctx.attempts])
            return ctx.propose("oracle", np.array([[K]]), f"oracle gain {K}")
        return run

    monkeypatch.setattr(st, "STAGES", (*st.STAGES, st.Stage("oracle", propose(0.8))))
    c = certify_common_stabilizer(S, methods=("pbh", "oracle"))
    assert seen == [["pbh"]]
    assert c.status == "certified" and c.method == "oracle" and c.max_rho == pytest.approx(0.2, abs=1e-12)
    assert [(a.method, a.status) for a in c.attempts] == [("pbh", "inconclusive"), ("oracle", "certified")]
    monkeypatch.setattr(st, "STAGES", (*st.STAGES[:-1], st.Stage("oracle", propose(5.0))))
    c = certify_common_stabilizer(S, methods=("oracle",))
    assert c.status == "inconclusive" and c.attempts[0].evidence["max_rho"] == pytest.approx(17.0)


def test_refutation_is_typed_with_exact_multipliers():
    """The paper's scalar pair: y = (1/4, 1) on the rows -4K < -2 (K > 1/2) and K < 0 sums to
    0 . K < -1/2, exactly, in the typed certificate (Fractions, not strings)."""
    from lqr_meta_analysis.certify._lp import MotzkinCertificate

    c = certify_common_stabilizer(paper_scalar())
    cert = c.refutation.certificate
    assert isinstance(cert, MotzkinCertificate)
    assert all(isinstance(y, Fraction) for y in cert.multipliers)
    y_G = list(zip(cert.multipliers, cert.G_rows, strict=True))
    assert [sum(y * g[j] for y, g in y_G) for j in range(len(cert.G_rows[0]))] == [0]
    assert sum(y * cj for y, cj in zip(cert.multipliers, cert.c, strict=True)) == cert.combined_rhs < 0
    d = c.refutation.to_dict()
    assert d["method"] == "slab_lp"
    assert d["multipliers"] == [f"{y.numerator}/{y.denominator}" for y in cert.multipliers]
    assert Fraction(d["combined_rhs_exact"]) == cert.combined_rhs == Fraction(-1, 2)


def test_certificate_results_are_frozen():
    import dataclasses

    c = certify_common_stabilizer(paper_scalar())
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.status = "certified"  # type: ignore[misc]
    v = verify_common_stabilizer([LQRSystem([[0.5]], [[1.0]])], [[0.0]])
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.ok = False  # type: ignore[misc]


def test_open_loop_stable_set_is_certified_by_the_zero_gain_then_a_bounded_margin_effort():
    """paper-2x2 is open-loop stable: K = 0 is the first witness, the LPs and LMIs are skipped,
    and the search only runs BFGS from that witness (at most MARGIN_ITERATIONS iterations); its
    lower max rho must pass the same numpy re-check. The full multi-start effort gives the same
    verdict."""
    from lqr_meta_analysis.certify._search import MARGIN_ITERATIONS

    S = examples.load("paper-2x2")
    c = certify_common_stabilizer(S, rng=0)
    by = {a.method: a for a in c.attempts}
    assert by["zero_gain"].status == "certified"
    assert by["zero_gain"].evidence["max_rho"] == pytest.approx(
        max(float(np.max(np.abs(np.linalg.eigvals(s.A)))) for s in S), rel=1e-12)
    assert by["necessary_lp"].status == by["cqlf_lmi"].status == "skipped"
    runs = by["search"].evidence["runs"]
    assert len(runs) == 1 and runs[0].iterations <= MARGIN_ITERATIONS
    assert "bounded margin effort" in by["search"].message and "--margin-effort full" in by["search"].message
    assert c.status == "certified" and c.max_rho < by["zero_gain"].evidence["max_rho"]
    assert verify_common_stabilizer(S, c.K, c.P, margin=c.margin, gamma=c.decay_rate).ok
    full = certify_common_stabilizer(S, rng=0, margin_effort="full")
    assert full.status == "certified"
    assert len({a.method: a for a in full.attempts}["search"].evidence["runs"]) > 1
    with pytest.raises(ValueError, match="margin_effort"):
        certify_common_stabilizer(S, margin_effort="huge")


def test_zero_gain_is_no_witness_when_some_system_is_open_loop_unstable():
    S = [LQRSystem([[1.5]], [[1.0]]), LQRSystem([[0.5]], [[1.0]])]
    c = certify_common_stabilizer(S, rng=0)
    by = {a.method: a for a in c.attempts}
    assert by["zero_gain"].status == "inconclusive" and by["zero_gain"].evidence["max_rho"] == 1.5
    assert c.status == "certified" and c.method == "slab_lp"
