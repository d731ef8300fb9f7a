"""Exact proofs of certified and refuted verdicts (certify/exact.py, certify/certificate.py)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

import lqr_meta_analysis as lm
from lqr_meta_analysis import LQRSystem, SystemSet
from lqr_meta_analysis.certify import certify_common_stabilizer, standalone as certcheck
from lqr_meta_analysis.certify.certificate import certificate_document, prove_verdict
from lqr_meta_analysis.certify.proof import prove_common_stabilizer, prove_uncontrollable_mode


def _accepts(S, proof) -> bool:
    return _accepts_doc(certificate_document(S, proof))


def _accepts_doc(doc) -> bool:
    try:
        certcheck.check_certificate(doc)
    except certcheck.NotProved:
        return False
    return True


@pytest.mark.parametrize("name", ["paper-1x1", "paper-2x2", "boeing747", "boeing747-family"])
def test_bundled_certified_examples_are_proved_with_short_dyadics(name):
    S = lm.examples.load(name)
    c = certify_common_stabilizer(S, rng=0)
    p = prove_verdict(S, c)
    assert c.status == "certified" and p is not None and p.proved, p
    ex = p.exact
    assert ex is not None and ex.bits is not None and ex.bits < 53
    Kq = np.array([[float(x) for x in r] for r in ex.K])
    for x in (x for M in (ex.K, *ex.P) for r in M for x in r):
        assert x.denominator & (x.denominator - 1) == 0  # dyadic
    for P in ex.P:
        assert all(P[i][j] == P[j][i] for i in range(S.d) for j in range(S.d))
    assert ex.gamma >= Fraction(c.decay_rate) and ex.gamma < 1
    # independent numpy check of what was proved: rho(A_i - B_i K_q) <= gamma_q
    assert max(np.max(np.abs(np.linalg.eigvals(s.A - s.B @ Kq))) for s in S) <= float(ex.gamma)
    np.testing.assert_allclose(Kq, c.K, rtol=0, atol=2.0 ** (1 - ex.bits) * np.abs(c.K).max())
    assert _accepts(S, p)


def test_failure_names_the_system_and_the_inequality():
    S = SystemSet([LQRSystem([[0.5, 0.1], [0.0, 0.4]], [[1.0], [0.0]], name="a"),
                   LQRSystem([[0.3, 0.0], [0.2, 0.6]], [[0.0], [1.0]], name="b")])
    K = np.zeros((1, 2))
    good = np.eye(2) * 10
    p = prove_common_stabilizer(S, K, [good, -good], None, bits=(8, None))
    assert not p.proved and p.reason.startswith("not proved at any precision")
    assert "system 'b': P_i > 0 fails" in p.reason and len(p.attempts) == 2
    p = prove_common_stabilizer(S, K, [good, good], 0.58)  # ||A_a|| = 0.52 < gamma < ||A_b|| = 0.64
    assert not p.proved and "system 'b': gamma^2 P_i - A_Ki^T P_i A_Ki >= 0 fails" in p.reason
    p = prove_common_stabilizer(S, K, [good, good], 0.9)
    assert p.proved
    p = prove_common_stabilizer(S, K, [good, good], None, time_budget=0.0)
    assert not p.proved and "time budget of 0 s used up" in p.reason


def test_decrease_inequality_is_strict():
    """A_K = I/2 with P = I: P - A^T P A = 3/4 I > 0 is proved; A_K = I (rho = 1) with P = I has
    P - A^T P A = 0, which is PSD but not PD: never a proof of rho < 1."""
    S = SystemSet([LQRSystem(np.eye(2), np.eye(2))])
    assert prove_common_stabilizer(S, 0.5 * np.eye(2), [np.eye(2)], None).proved
    p = prove_common_stabilizer(S, np.zeros((2, 2)), [np.eye(2)], None)
    assert not p.proved and "P_i - A_Ki^T P_i A_Ki > 0 fails" in p.reason
    # the decay inequality is non-strict: gamma = 1 with A_K = I holds (rho = 1 <= 1), but without
    # strict decrease nothing is proved
    assert not prove_common_stabilizer(S, np.zeros((2, 2)), [np.eye(2)], 1.0).proved


def test_refutations_of_every_lp_family_are_proved():
    rng = np.random.default_rng(11)
    sets = {
        "slab_lp": lm.examples.load("paper-scalar-empty"),
        "necessary_lp": SystemSet([LQRSystem(3 * np.eye(2), np.eye(2)), LQRSystem(np.eye(2), np.eye(2))]),
        "necessary_lp/det": SystemSet([LQRSystem(1.2 * rng.standard_normal((3, 3)),
                                                 rng.standard_normal((3, 1))) for _ in range(2)]),
    }
    rng = np.random.default_rng(7)
    for _ in range(50):
        S = SystemSet([LQRSystem(0.9 * rng.standard_normal((2, 2)), rng.standard_normal((2, 1)))
                       for _ in range(2)])
        if certify_common_stabilizer(S, methods=("jury_lp",)).status == "refuted":
            sets["jury_lp"] = S
            break
    families = set()
    for key, S in sets.items():
        methods = ("jury_lp",) if key == "jury_lp" else None
        c = certify_common_stabilizer(S, rng=0, methods=methods)
        assert c.status == "refuted" and c.method == key.split("/")[0], (key, c.message)
        p = prove_verdict(S, c)
        assert p is not None and p.proved, p.reason
        families |= {r["family"] for r in p.block["rows"]}
        assert _accepts(S, p)
    assert families >= {"slab", "trace", "jury2", "jury_det"}


def test_exact_pbh_refutation():
    bad = LQRSystem([[1.5, 0.0], [0.3, 0.5]], [[0.0], [1.0]], name="bad")
    good = LQRSystem([[0.5, 0.0], [0.0, 0.5]], [[1.0], [1.0]], name="good")
    S = SystemSet([good, bad])
    c = certify_common_stabilizer(S, rng=0)
    p = prove_verdict(S, c)
    assert c.method == "pbh" and p.proved and p.block["system"] == 1, p
    assert p.block["W"] == [["1", "0"]]  # e1^T B = 0, e1^T A = 1.5 e1^T
    assert _accepts(S, p)


def test_nearly_uncontrollable_mode_is_only_numerical():
    weak = LQRSystem([[1.5, 0.0], [0.3, 0.5]], [[1e-11], [1.0]], name="weak")
    pbh = prove_uncontrollable_mode(weak, 0)
    assert pbh.status == "controllable" and pbh.block is None and "controllable in exact" in pbh.reason


@pytest.mark.parametrize("sign", [-1, 1])
def test_near_boundary_uncontrollable_mode(sign):
    """B = 0, A = r R(theta) with r = 1 -+ 1e-12: the best max rho is r. r < 1 must never be
    refuted exactly (the float PBH test, with its tolerance, calls the mode unstable); r > 1 is."""
    t = 0.7
    A = (1 + sign * 1e-12) * np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    S = SystemSet([LQRSystem(A, np.zeros((2, 1)), name="rot")])
    F = [[Fraction(float(x)) for x in r] for r in A]
    det = F[0][0] * F[1][1] - F[0][1] * F[1][0]
    assert (det > 1) == (sign > 0)  # |lambda|^2 = det A exactly for this rotation-scaling
    pbh = prove_uncontrollable_mode(S[0], 0)
    assert pbh.status == ("proved" if sign > 0 else "stable"), pbh.reason
    c = certify_common_stabilizer(S, rng=0)
    if sign > 0:
        assert c.status == "refuted" and c.proved
    else:  # the float PBH flags the mode; the exact test clears it; A itself is stable (rho = r < 1),
        # too close to 1 for the numpy margins, so the Jury LP's exact witness proves it (issue 20)
        assert c.status == "certified" and c.proved and c.exact_witness, c.message
        assert c.proof.block["kind"] == "schur_cohn"
        assert "exactly" in c.attempts[0].message and c.attempts[0].status == "inconclusive"


@pytest.mark.parametrize("x", [-2e-12, 2e-12])
def test_near_boundary_slabs(x):
    """|K| < 1 and |2 + x - K| < 1: the best max rho is 1 + x/2 = 1 -+ 1e-12. The answer must be
    right or inconclusive, and a proof is only ever of the true statement."""
    S = SystemSet([LQRSystem([[0.0]], [[1.0]]), LQRSystem([[2.0 + x]], [[1.0]])])
    truly_empty = Fraction(2.0 + x) - 2 >= 0
    c = certify_common_stabilizer(S, rng=0)
    p = prove_verdict(S, c)
    assert c.status in ("refuted" if truly_empty else "certified", "inconclusive"), c.message
    if p is not None and p.proved:
        assert p.claim == ("no_common_stabilizer" if truly_empty else "common_stabilizer")
        assert _accepts(S, p)


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), dk=st.sampled_from([(2, 1), (3, 2), (4, 1)]),
       scale=st.floats(0.3, 1.6))
@example(seed=70688, dk=(4, 1), scale=1.5)  # certified without a decay rate (gamma None)
def test_random_certified_sets_are_proved_and_accepted(seed, dk, scale):
    """Random pairs of systems: every certified verdict is proved, the checker accepts it, and the
    proved statement is true (numpy: rho(A_i - B_i K_q) <= gamma_q); a refuted one is proved too
    or labelled certified; tampering with gamma below the true max rho is rejected."""
    rng = np.random.default_rng(seed)
    d, k = dk
    S = SystemSet([LQRSystem(scale * rng.standard_normal((d, d)) / np.sqrt(d), rng.standard_normal((d, k)))
                   for _ in range(2)])
    c = certify_common_stabilizer(S, rng=0, search_starts=2, methods=("pbh", "necessary_lp", "search"))
    p = prove_verdict(S, c)
    if c.status == "inconclusive":
        assert p is None
        return
    assert p is not None
    if c.status == "refuted":
        assert not p.proved or _accepts(S, p)
        return
    assert p.proved, p.reason
    assert _accepts(S, p)
    ex = p.exact
    Kq = np.array([[float(x) for x in r] for r in ex.K])
    rho = max(np.max(np.abs(np.linalg.eigvals(s.A - s.B @ Kq))) for s in S)
    doc = certificate_document(S, p)
    if ex.gamma is None:  # no decay rate was certified in floating point: rho < 1 is what is proved
        assert rho < 1
        for t in (1e-3, 1e-1, 1.0):  # soundness: an accepted perturbed K is truly stabilizing
            Kt = Kq + t
            doc["stabilizer"]["K"] = [[str(Fraction(float(x))) for x in r] for r in Kt]
            if _accepts_doc(doc):
                assert max(np.max(np.abs(np.linalg.eigvals(s.A - s.B @ Kt))) for s in S) < 1
        return
    assert rho <= float(ex.gamma) * (1 + 1e-12) and ex.gamma < 1
    doc["stabilizer"]["gamma"] = str(Fraction(0.99 * rho))
    with pytest.raises(certcheck.NotProved, match="gamma"):
        certcheck.check_certificate(doc)


def test_coeff_hull_refutation_is_named_and_proved():
    """A strict LP of the Fam-Meditch rows (built here from certcheck.rows_of, as issue 10's
    coefficient-hull LP does) that is infeasible: its rows are identified by value as
    ``coeff_hull`` rows and the refutation is proved."""
    from lqr_meta_analysis.certify._lp import StrictSystem, solve_strict
    from lqr_meta_analysis.certify.proof import exact_systems
    from lqr_meta_analysis.certify.stabilizer import Refutation, StabilizerCertificate

    rng = np.random.default_rng(5)
    for _ in range(200):
        S = SystemSet([LQRSystem(1.3 * rng.standard_normal((3, 3)), rng.standard_normal((3, 1)))
                       for _ in range(2)])
        st = StrictSystem([], [], [], 3)
        for i, (A, B) in enumerate(exact_systems(S)):
            for name, (G, c) in certcheck.rows_of("coeff_hull", A, B).items():
                st.add(G, c, f"S{i}: {name}")
        out = solve_strict(st)
        if out.feasible is False and out.certificate is not None:
            break
    else:  # pragma: no cover
        pytest.fail("no infeasible coefficient-hull LP found")
    ref = Refutation(method="coeff_lp", explanation="test", certificate=out.certificate)
    cert = StabilizerCertificate(status="refuted", method="coeff_lp", message="", margin=1e-9, attempts=(),
                                 refutation=ref)
    p = prove_verdict(S, cert)
    assert p.proved, p.reason
    assert {r["family"] for r in p.block["rows"]} == {"coeff_hull"}
    assert _accepts(S, p)


def test_budget_used_up_keeps_the_floating_point_verdict():
    S = lm.examples.load("paper-2x2")
    c = certify_common_stabilizer(S, rng=0, proof_budget=0.0)
    assert c.status == "certified" and not c.proved
    assert c.proof.verdict == "certified" and "time budget of 0 s used up" in c.proof.reason
    assert "not proved exactly" in c.message
    c = certify_common_stabilizer(S, rng=0, prove=False)
    assert c.proof.verdict == "certified" and c.proof.reason == "exact step skipped"
