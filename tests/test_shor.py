"""Known-answer and soundness tests of the scaled Shor relaxation (certify/_shor.py): closed-form
stabilizing sets (intervals for d = 1, Jury triangles for d = 2), the exact fixed factor of
block-triangular plants, sets with a known stabilizer (never refuted), tampered certificates
(rejected by the exact re-check) and the bundled COMPleib aircraft families."""

from __future__ import annotations

import json
from dataclasses import replace
from fractions import Fraction

import numpy as np
import numpy.polynomial.polynomial as P
import pytest
import scipy.linalg

from lqr_meta_analysis import LQRSystem, SystemSet, examples
from lqr_meta_analysis.certify._search import search_common_stabilizer
from lqr_meta_analysis.certify._shor import (
    active_coordinates,
    recheck_shor,
    reduced_loops,
    shor_basis,
    shor_constraints,
    shor_relaxation,
)
from lqr_meta_analysis.errors import ValidationError

#: The relaxation keeps the closures: at a common stabilizer t* >= 0, up to Clarabel's accuracy.
T_TOL = 1e-7
#: Closed-loop spectral radius at a first-moment gain inside the closed stabilizing set.
RHO_TOL = 1e-6


def _rho(S: SystemSet, K: np.ndarray) -> float:
    return max(float(np.max(np.abs(np.linalg.eigvals(s.A - s.B @ K)))) for s in S)


def scalar_pair(a, b, d: int = 1) -> SystemSet:
    """``x+ = a_i x + b_i u`` (stabilizing K: the interval ``|a_i - b_i K| < 1``), as the first state
    of d-state plants whose other states (eigenvalues 0.5, -0.4) feed the first but not back and
    get no input: the closed loop's eigenvalues are ``a_i - b_i K[0, 0]``, 0.5 and -0.4."""
    rng = np.random.default_rng(d)
    systems = []
    for ai, bi in zip(a, b, strict=True):
        A = np.zeros((d, d))
        A[0, 0] = ai
        A[0, 1:] = rng.standard_normal(d - 1)
        A[1:, 1:] = np.diag([0.5, -0.4][: d - 1])
        B = np.zeros((d, 1))
        B[0, 0] = bi
        systems.append(LQRSystem(A, B))
    return SystemSet(systems)


def jury_pair(delta) -> SystemSet:
    """Companion plants (z^2 and z^2 + delta_1 z + delta_0) with b = e_2: ``A - b K`` has the
    characteristic polynomial ``z^2 + (a_1 + K_1) z + (a_0 + K_0)``, so the stabilizing gains are
    the Jury triangle ``|c_0| < 1, |c_1| < 1 + c_0`` translated by ``-(a_0, a_1)``."""
    out = []
    for a0, a1 in ((0.0, 0.0), (delta[0], delta[1])):
        out.append(LQRSystem(np.array([[0.0, 1.0], [-a0, -a1]]), np.array([[0.0], [1.0]])))
    return SystemSet(out)


@pytest.mark.parametrize("d", [1, 3])
def test_scalar_intervals_closed_form(d):
    """The paper's counterexample (K in (1/2, 1) and in (-2, 0)) is refuted, with an exact
    certificate; intervals overlapping on [1/2, 1] are not, and the first moment lies in the overlap."""
    S = scalar_pair((3.0, 1.0), (4.0, -1.0), d)
    r = shor_relaxation(S, products="all")
    assert r.status == "refuted" and r.t < 0, r.message
    assert recheck_shor(S, r.certificate)[0]
    S = scalar_pair((3.0, 1.0), (4.0, 1.0), d)
    r = shor_relaxation(S, products="all")
    assert r.status != "refuted" and r.t >= -T_TOL
    assert r.K is not None and 0.5 - 1e-6 <= r.K[0, 0] <= 1 + 1e-6


@pytest.mark.parametrize("delta,overlap", [((1.5, 0.0), True), ((0.0, 3.0), True),
                                           ((2.5, 0.0), False), ((0.0, 4.2), False)])
def test_jury_triangles_closed_form(delta, overlap):
    """d = 2: the two triangles meet iff ``delta`` is in their difference body; here (shifts 1.5 and
    3 overlap; 2.5 in ``c_0`` and 4.2 in ``c_1`` are disjoint). For d = 2 the hull rows are exact,
    so the relaxation refutes exactly the disjoint pairs, and otherwise its first moments lie in the
    closed intersection (rho <= 1)."""
    S = jury_pair(delta)
    r = shor_relaxation(S)
    if overlap:
        assert r.status != "refuted" and r.t >= -T_TOL
        assert r.K is not None and _rho(S, r.K) <= 1 + RHO_TOL
    else:
        assert r.status == "refuted", r.message
        assert recheck_shor(S, r.certificate)[0]


def test_fixed_factor_and_active_entries_of_a_block_triangular_plant():
    """The uncontrollable block's characteristic polynomial (z - 1/2)(z + 2/5) is found exactly and
    divided out; only K[0, 0] enters the closed-loop spectrum, so it is the only active entry."""
    S = scalar_pair((3.0, 1.0), (4.0, -1.0), 3)
    for (f, rows), s in zip(reduced_loops(S), S, strict=True):
        q = Fraction(0.4)  # the double nearest 0.4, exactly
        assert f == [1, Fraction(-1, 2) + q, -Fraction(1, 2) * q]
        assert len(rows) == 2  # g of degree 1: lambda_0 = (1 + c)/2, lambda_1 = (1 - c)/2, c = b K - a
        a, b = Fraction(float(s.A[0, 0])), Fraction(float(s.B[0, 0]))
        assert rows[0] == {mono: v for mono, v in {(): (1 - a) / 2, (0,): b / 2}.items() if v}
    assert active_coordinates(S) == (0,)


def _xeval(p, u) -> float:
    return float(sum(float(v) * np.prod([u[i] ** e for i, e in enumerate(mono)]) for mono, v in p.items()))


def _schur_cohn_numpy(a_desc: np.ndarray) -> np.ndarray:
    """``T_1 T_1^T - T_2 T_2^T`` from the descending coefficients (the definition in _schur.py)."""
    m = len(a_desc) - 1
    asc = a_desc[::-1]
    T1 = scipy.linalg.toeplitz(asc[m:0:-1], np.zeros(m))
    T2 = scipy.linalg.toeplitz(asc[:m], np.zeros(m))
    return T1 @ T1.T - T2 @ T2.T


def test_scaled_constraints_match_an_independent_numpy_construction():
    """At random gains: the exact hull rows equal 2^-m [w^j] (1 - w)^m g((1 + w)/(1 - w)) times
    sigma^j, with g = det(zI - A + BK) / f by numpy; the roots of g_sigma are the roots of g moved by
    w -> w / sigma (so it is Schur iff g is); the matrix rows equal T^T H(g_sigma) T from the
    Toeplitz definition; every constraint up to its power-of-two scale."""
    S, K = sets_with_known_stabilizer(5, 7, n=2, fixed=2)
    basis = shor_basis(S, K, products="system")
    cons = shor_constraints(S, basis)
    hull = [g for g in cons if g.kind == "hull"]
    mats = [g for g in cons if g.kind == "schur_cohn"]
    rng = np.random.default_rng(0)
    for _ in range(3):
        u = rng.standard_normal(len(basis.active))
        x = np.array([float(v) for v in basis.x0])
        x[list(basis.active)] += np.array([float(basis.s[v]) for v in basis.active]) * u
        for i, ((f, _), s) in enumerate(zip(reduced_loops(S), S, strict=True)):
            g = np.polydiv(np.poly(s.A - s.B @ x[None, :]), np.array([float(c) for c in f]))[0]
            m, sg = len(g) - 1, float(basis.sigma[i])
            cay = sum(c * P.polymul(P.polypow([1, 1], m - r), P.polypow([1, -1], r))
                      for r, c in enumerate(g)) / 2**m
            lam = cay * sg ** np.arange(m + 1)  # ascending in w
            rows = [g_ for g_ in hull if g_.source[1] == i]
            assert [_xeval(r.entries[0][0], u) * float(r.scale) for r in rows] == pytest.approx(lam, rel=1e-9)
            gs = sum(lj * P.polymul(P.polypow([-1, 1], j), P.polypow([1, 1], m - j))
                     for j, lj in enumerate(lam))[::-1]  # descending in z
            wr = (np.roots(g) - 1) / (np.roots(g) + 1) / sg
            moved = np.sort_complex((1 + wr) / (1 - wr))
            assert np.sort_complex(np.roots(gs)) == pytest.approx(moved, rel=1e-7)
            T = np.array([[float(v) for v in r] for r in basis.T[i]])
            H = T.T @ _schur_cohn_numpy(gs) @ T
            Hx = np.array([[_xeval(h, u) for h in row] for row in mats[i].entries]) * float(mats[i].scale)
            assert Hx == pytest.approx(H, rel=1e-8, abs=1e-10 * np.abs(H).max())


def sets_with_known_stabilizer(d: int, seed: int, n: int = 3, fixed: int = 0):
    """``A_i = F_i + B_i K*`` with ``rho(F_i) = 0.9`` (K* stabilizes every system); with ``fixed > 0``
    the last ``fixed`` states are an uncontrollable stable block (eigenvalues in (-0.8, 0.8))
    feeding the others."""
    rng = np.random.default_rng(seed)
    K = rng.standard_normal((1, d))
    c = d - fixed
    systems = []
    for _ in range(n):
        F = rng.standard_normal((d, d))
        F[c:, :c] = 0.0
        F[c:, c:] = np.diag(rng.uniform(-0.8, 0.8, fixed))
        F[:c, :c] *= 0.9 / np.max(np.abs(np.linalg.eigvals(F[:c, :c])))
        B = np.zeros((d, 1))
        B[:c] = rng.standard_normal((c, 1))
        systems.append(LQRSystem(F + B @ K, B))
    return SystemSet(systems), K


@pytest.mark.parametrize("d,seed,fixed", [(3, 0, 0), (4, 1, 0), (5, 3, 2),
                                           pytest.param(7, 2, 0, marks=pytest.mark.slow)])
def test_sets_with_a_known_stabilizer_are_never_refuted(d, seed, fixed):
    """Fuzz: reference gain zero, the known stabilizer and the search's witness; t* >= 0 each time."""
    S, K = sets_with_known_stabilizer(d, seed, fixed=fixed)
    assert _rho(S, K) < 0.95
    witness = search_common_stabilizer(S, n_starts=2, rng=seed).K
    assert _rho(S, witness) < 1
    if fixed:
        assert all(len(f) == fixed + 1 for f, _ in reduced_loops(S))
    for ref in (None, K, witness):
        r = shor_relaxation(S, K_ref=ref, products="all")
        assert r.status != "refuted" and r.t >= -T_TOL, r.message


def test_tampered_certificates_and_bases_fail_the_exact_recheck():
    S = jury_pair((0.0, 4.2))
    r = shor_relaxation(S)
    cert = r.certificate
    assert r.status == "refuted" and cert is not None and recheck_shor(S, cert)[0]
    idn, basis = cert.identity, cert.basis

    def tampered(**changes):
        return replace(cert, identity=replace(idn, **changes))

    for bad in (tampered(c=-idn.c), tampered(w=3 * idn.w), tampered(w=idn.w[:-1]),
                tampered(Z=tuple(0 * Z for Z in idn.Z)),
                replace(cert, basis=replace(basis, sigma=tuple(-s for s in basis.sigma))),
                replace(cert, basis=replace(basis, active=basis.active[:1]))):
        ok, how = recheck_shor(S, bad)
        assert not ok, how
    assert not recheck_shor(jury_pair((0.0, 3.0)), cert)[0]  # a set with a stabilizer: proves nothing
    record = json.loads(json.dumps({"evidence": r.evidence(), "certificate": cert.to_dict()}))
    assert record["certificate"]["kind"] == "shor_positivstellensatz"
    assert record["certificate"]["exact_check"]["ok"] and record["evidence"]["basis"]["active"] == [0, 1]


def test_bad_input_is_one_validation_error():
    S2 = SystemSet([LQRSystem(np.eye(2) * 0.5, np.eye(2))])
    with pytest.raises(ValidationError, match="k = 2"):
        shor_basis(S2)
    with pytest.raises(ValidationError, match="gain K"):
        shor_basis(jury_pair((0.0, 1.0)), np.zeros((1, 3)))
    with pytest.raises(ValidationError, match="products"):
        shor_basis(jury_pair((0.0, 1.0)), products="none")


@pytest.mark.slow
def test_compleib_transport_aircraft():
    """The 3-plant family (a 60-start search stops at max rho 1.0046) is refuted with an exact
    certificate; the 2-plant family, which has a certified common stabilizer, is not."""
    S = examples.load("compleib-ac-transport3")
    r = shor_relaxation(S, products="all")
    assert r.status == "refuted", r.message
    assert recheck_shor(S, r.certificate)[0]
    assert [len(f) - 1 for f, _ in reduced_loops(S)] == [3, 3, 3]  # three uncontrollable modes each
    S = examples.load("compleib-ac-transport")
    r = shor_relaxation(S, products="all")
    assert r.status != "refuted" and r.t >= -T_TOL
