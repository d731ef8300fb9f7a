"""Known-answer tests of the coefficient-hull LP (certify/_coeff.py) and the moment relaxation
(certify/_moment.py), and a soundness test of their refutations against an independent search."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import scipy.optimize

from lqr_meta_analysis import LQRSystem, SystemSet
from lqr_meta_analysis.certify import certify_common_stabilizer
from lqr_meta_analysis.certify._coeff import (
    barycentric_matrix,
    closed_loop_coefficients,
    coeff_hull_system,
    fam_meditch_vertices,
)
from lqr_meta_analysis.certify._lp import necessary_system, solve_strict
from lqr_meta_analysis.certify._moment import (
    check_certificate,
    moment_relaxation,
    pluecker_relations,
    stabilizer_constraints,
    to_z,
    z_coordinates,
)
from lqr_meta_analysis.certify._refutation import recheck_refutation
from lqr_meta_analysis.certify._schur import schur_cohn_matrix
from lqr_meta_analysis.generate import similar_systems


def _peval(p, x) -> float:
    return float(sum(float(v) * np.prod([x[i] ** e for i, e in enumerate(m)]) for m, v in p.items()))


def _random_real_poly(rng, d: int, radius: float) -> np.ndarray:
    roots: list[complex] = []
    while len(roots) < d:
        if d - len(roots) >= 2 and rng.random() < 0.5:
            r = rng.uniform(0, radius) * np.exp(1j * rng.uniform(0, np.pi))
            roots += [r, np.conj(r)]
        else:
            roots.append(rng.uniform(-radius, radius))
    return np.real(np.poly(roots))


# --------------------------------------------------------------------------------------------
# the Fam-Meditch simplex and the exact coefficients


@pytest.mark.parametrize("d", [1, 2, 3, 4, 5])
def test_barycentric_coordinates_of_vertices_and_of_schur_polynomials(d):
    """Vertices map to unit vectors; 300 random Schur polynomials (roots in the disc) have all
    coordinates > 0 and summing to 1; the coordinates equal the Cayley transform's coefficients
    (evaluated independently with numpy's polynomial arithmetic)."""
    u, W = barycentric_matrix(d)

    def lam(c):
        return np.array([float(u[j]) + sum(float(W[j][m]) * c[m] for m in range(d)) for j in range(d + 1)])

    for j, v in enumerate(fam_meditch_vertices(d)):
        assert np.allclose(lam(v), np.eye(d + 1)[j], atol=1e-15)
    rng = np.random.default_rng(d)
    for _ in range(300):
        p = _random_real_poly(rng, d, 0.999)
        L = lam(p[1:])
        assert L.min() > 0 and L.sum() == pytest.approx(1.0)
        # (1 - w)^d p((1 + w)/(1 - w)) = sum_m p_m (1 + w)^(d - m) (1 - w)^m  (p_m: coefficient of z^(d-m))
        P = np.polynomial.Polynomial
        q = sum(p[m] * P([1, 1]) ** (d - m) * P([1, -1]) ** m for m in range(d + 1))
        assert np.allclose(np.asarray(q.coef) / 2**d, L, atol=1e-12)


def test_coordinates_detect_an_unstable_root_in_some_cases():
    """A polynomial with a root at 1.5 and the others at 0 has lambda_0 = p(1)/2^d < 0."""
    d = 3
    u, W = barycentric_matrix(d)
    c = np.poly([1.5, 0.0, 0.0])[1:]
    assert float(u[0]) + sum(float(W[0][m]) * c[m] for m in range(d)) < 0


@pytest.mark.parametrize("d,k", [(3, 1), (4, 2), (3, 3), (2, 2)])
def test_closed_loop_coefficients_match_numpy(d, k):
    rng = np.random.default_rng(10 * d + k)
    A, B = rng.standard_normal((d, d)), rng.standard_normal((d, k))
    C = closed_loop_coefficients(A, B)
    assert all(len(m) <= k and len({i // d for i in m}) == len(m) for m in C)  # multi-affine in rows
    for _ in range(5):
        K = rng.standard_normal((k, d))
        x = K.ravel()
        c = sum(np.array([float(v) for v in vec]) * np.prod([x[i] for i in m]) for m, vec in C.items())
        assert np.allclose(c, np.poly(A - B @ K)[1:], rtol=1e-10, atol=1e-10)


def test_schur_cohn_matrix_is_definite_iff_schur():
    rng = np.random.default_rng(7)
    n = 1
    for _ in range(400):
        d = int(rng.integers(1, 6))
        p = _random_real_poly(rng, d, 1.3)
        a = [{(0,): Fraction(float(v))} for v in p[::-1]]  # ascending, constant polynomials in one variable
        H = np.array([[float(h.get((0,), 0)) for h in row] for row in schur_cohn_matrix(a)])
        schur = np.max(np.abs(np.roots(p))) < 1
        assert (np.linalg.eigvalsh(H).min() > 0) == schur
    assert n == 1


def test_pluecker_relations_and_z_coordinates_vanish_and_agree():
    d = 4
    rng = np.random.default_rng(3)
    A, B = rng.standard_normal((d, d)), rng.standard_normal((d, 2))
    C = closed_loop_coefficients(A, B)
    nz, pairs = z_coordinates(d)
    for _ in range(3):
        K = rng.standard_normal((2, d))
        z = np.concatenate([K.ravel(), [K[0, a] * K[1, b] - K[0, b] * K[1, a] for a, b in pairs]])
        for rel in pluecker_relations(d):
            assert abs(_peval(rel.entries[0][0], z)) < 1e-12
        for m in range(d):
            cz = to_z({mono: v[m] for mono, v in C.items() if v[m]}, d)
            assert _peval(cz, z) == pytest.approx(np.poly(A - B @ K)[m + 1], rel=1e-10, abs=1e-10)
    assert len(pluecker_relations(d)) == 15 and nz == 14


# --------------------------------------------------------------------------------------------
# known answers


def companion(a) -> np.ndarray:
    """Controllable canonical form with char poly z^d + a_1 z^{d-1} + ... + a_d (B = e_d)."""
    d = len(a)
    A = np.eye(d, k=1)
    A[-1] = -np.asarray(a, dtype=float)[::-1]
    return A


def test_coeff_hull_is_strictly_stronger_than_trace_and_jury_necessary_conditions():
    """d = 3, k = 1: two companion systems with c_2(K) = c_1(K) + 1.2 ((z-1)^3 - (z-1)(z+1)^2)
    coefficients, so lambda_1 would have to exceed 1.2 (impossible in the simplex) while the trace
    and Jury necessary conditions (p(0), p(1), p(-1)) stay satisfiable."""
    b = np.array([[0.0], [0.0], [1.0]])
    a1 = np.array([0.0, 0.0, 0.0])
    a2 = a1 + 1.2 * (np.array([-3.0, 3.0, -1.0]) - np.array([1.0, -1.0, -1.0]))
    S = SystemSet([LQRSystem(companion(a1), b), LQRSystem(companion(a2), b)])
    assert solve_strict(necessary_system(S)).feasible is True
    st, variables = coeff_hull_system(S)
    assert variables == [(0,), (1,), (2,)] and len(st.c) == 8
    out = solve_strict(st)
    assert out.feasible is False and out.certificate is not None
    c = certify_common_stabilizer(S, rng=0)
    assert c.status == "refuted" and c.method == "coeff_hull"
    assert recheck_refutation(S, c.refutation) == (True, "Motzkin multipliers re-checked exactly on rows "
                                                   "rebuilt from the data")
    assert {a.method: a.status for a in c.attempts}["necessary_lp"] == "inconclusive"


def embedded_scalar_pair(d: int, k: int, a=(3.0, 1.0), b=(4.0, -1.0)) -> SystemSet:
    """The paper's scalar counterexample (K in (1/2, 1) and in (-2, 0)) as the first state of
    d-state systems with a stable uncontrollable rest (eigenvalues 0.5, -0.4, 0.3, ...): the 1-D
    argument refutes (the first eigenvalue is a_i - b_i K[0, 0] - ... for every K)."""
    rng = np.random.default_rng(d + 10 * k)
    systems = []
    for ai, bi in zip(a, b, strict=True):
        A = np.zeros((d, d))
        A[0, 0] = ai
        A[0, 1:] = rng.standard_normal(d - 1)  # coupling into the first state only
        A[1:, 1:] = np.diag([0.5, -0.4, 0.3, -0.2][: d - 1])
        B = np.zeros((d, k))
        B[0] = bi * np.array([1.0, 0.5][:k])
        systems.append(LQRSystem(A, B))
    return SystemSet(systems)


@pytest.mark.parametrize("d,k", [(3, 1), (4, 1), (3, 2), (4, 2)])
def test_one_dimensional_argument_embedded_in_d_3_and_4_is_refuted(d, k):
    S = embedded_scalar_pair(d, k)
    c = certify_common_stabilizer(S, methods=("pbh", "coeff_hull"))
    assert c.status == "refuted" and c.method == "coeff_hull"
    assert recheck_refutation(S, c.refutation)[0]
    if k == 2:  # the relaxation is infeasible too; on this rank-one B its Gram matrix is singular
        m = moment_relaxation(S)  # (the closed loop depends on K only through B K), so no exact proof
        assert m.t < -0.1 and m.status in ("refuted", "inconclusive")
        assert m.status == "inconclusive" or m.certificate.exact["ok"]


def sets_with_known_stabilizer(d: int, k: int, seed: int, n: int = 4) -> tuple[SystemSet, np.ndarray]:
    """A_i = F_i + B_i K* with rho(F_i) = 0.9: K* stabilizes every system."""
    rng = np.random.default_rng(seed)
    K = rng.standard_normal((k, d))
    systems = []
    for _ in range(n):
        F = rng.standard_normal((d, d))
        F *= 0.9 / np.max(np.abs(np.linalg.eigvals(F)))
        B = rng.standard_normal((d, k))
        systems.append(LQRSystem(F + B @ K, B))
    return SystemSet(systems), K


@pytest.mark.parametrize("d,k,seed", [(3, 1, 0), (4, 1, 1), (3, 2, 2), (4, 2, 3),
                                      pytest.param(5, 2, 4, marks=pytest.mark.slow)])
def test_sets_with_a_known_stabilizer_are_never_refuted(d, k, seed):
    S, K = sets_with_known_stabilizer(d, k, seed, n=3)
    assert max(np.max(np.abs(np.linalg.eigvals(s.A - s.B @ K))) for s in S) == pytest.approx(0.9)
    c = certify_common_stabilizer(S, methods=("coeff_hull", "moment_sdp"))
    assert c.status != "refuted", c.message
    status = {a.method: a.status for a in c.attempts}
    assert status["coeff_hull"] == "inconclusive"
    sdp = next(a for a in c.attempts if a.method == "moment_sdp")
    assert sdp.status in ("inconclusive", "certified") and sdp.evidence["t"] >= 0


def test_touching_stabilizing_sets_are_not_certified():
    """K[0, 0] must lie in (0, 1) for one system and in (1, 2) for the other (|1 - 2K| < 1 and
    |3 - 2K| < 1), embedded in d = 3, k = 2: the closures touch at K = 1, where rho = 1."""
    S = embedded_scalar_pair(3, 2, a=(1.0, 3.0), b=(2.0, 2.0))
    c = certify_common_stabilizer(S, rng=0)
    assert c.status in ("refuted", "inconclusive")
    if c.status == "refuted":
        assert recheck_refutation(S, c.refutation)[0]
    m = moment_relaxation(S)
    assert m.status != "refuted" or m.certificate.exact["ok"]
    assert m.t is None or m.t < 1e-6  # the closures meet: t* is (numerically) zero or negative


# --------------------------------------------------------------------------------------------
# the moment relaxation's certificate


def phase_set(d: int, k: int, index: int, spread: float = 1.0) -> SystemSet:
    """Set ``index`` of a phase-diagram cell (the experiment's seeds, 5 systems, rho(A0) = 1.5)."""
    root = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(0,)))
    g_set, _ = root.spawn(10)[index].spawn(2)
    return similar_systems(d, k, 5, spread=spread, rng=g_set, rho_max=None, nominal_rho=1.5)


@pytest.fixture(scope="module")
def moment_refuted():
    """(4, 2) set 4 at spread 1: the lifted coefficient-hull LP is feasible, the moment relaxation refutes."""
    S = phase_set(4, 2, 4)
    return S, moment_relaxation(S)


def test_moment_relaxation_refutes_where_the_lifted_lp_cannot(moment_refuted):
    S, m = moment_refuted
    assert solve_strict(coeff_hull_system(S)[0]).feasible is True
    assert m.status == "refuted" and m.t < -1e-3
    cert = m.certificate
    assert cert.c < 0 and cert.exact["ok"] and cert.numeric["ok"]
    assert cert.numeric["lambda_min_Z0"] > 1e-6
    assert m.sizes["moment_matrix"] == 1 + 8 + 6 and m.sizes["pluecker"] == 15


def test_tampered_certificates_fail_the_exact_check(moment_refuted):
    S, m = moment_refuted
    cert = m.certificate
    cons = stabilizer_constraints(S)
    good = {"c": cert.c, "w": cert.w, "nu": cert.nu, "Z": cert.Z, "Z0": cert.Z0}
    assert check_certificate(cons, good)["exact"]["ok"]
    for bad in ({**good, "c": -cert.c}, {**good, "w": 3 * cert.w}, {**good, "nu": -cert.nu}):
        assert not check_certificate(cons, bad)["exact"]["ok"]
    other = phase_set(4, 2, 3)  # a set with a stabilizer: the same multipliers prove nothing about it
    assert not check_certificate(stabilizer_constraints(other), good)["exact"]["ok"]


# --------------------------------------------------------------------------------------------
# soundness against an independent search


def _independent_best_rho(S: SystemSet, starts: int, seed: int) -> float:
    """Nelder-Mead on log max_i rho(A_i - B_i K) from random and LQR-free starts (no code of
    certify/_search.py)."""
    rng = np.random.default_rng(seed)
    As = [s.A for s in S]
    Bs = [s.B for s in S]
    k, d = S.k, S.d

    def f(x):
        K = x.reshape(k, d)
        return max(np.max(np.abs(np.linalg.eigvals(A - B @ K))) for A, B in zip(As, Bs, strict=True))

    best = np.inf
    for j in range(starts):
        x0 = rng.standard_normal(k * d) * (0.5 + j % 4)
        res = scipy.optimize.minimize(f, x0, method="Nelder-Mead",
                                      options={"maxfev": 1500, "xatol": 1e-8, "fatol": 1e-10})
        best = min(best, float(res.fun))
    return best


@pytest.mark.slow
@pytest.mark.parametrize("d,k,index", [(3, 2, 2), (4, 2, 4), (4, 1, 0)])
def test_refuted_sets_admit_no_stabilizer_from_a_long_independent_search(d, k, index):
    S = phase_set(d, k, index)
    c = certify_common_stabilizer(S, rng=0)
    assert c.status == "refuted", c.message
    assert recheck_refutation(S, c.refutation)[0]
    assert _independent_best_rho(S, starts=12, seed=index) >= 1.0


def test_moment_refutation_in_the_check_json_and_recheck():
    """The refutation serializes to the documented fields; tampering with it is caught by the
    independent re-check from the data."""
    import dataclasses
    import json

    S = phase_set(4, 2, 7)
    c = certify_common_stabilizer(S, methods=("pbh", "moment_sdp"))
    assert c.status == "refuted" and c.method == "moment_sdp"
    doc = json.loads(json.dumps(c.to_dict()))
    ref = doc["refutation"]
    assert ref["kind"] == "positivstellensatz" and ref["exact_check"]["ok"] and ref["c"] < 0
    scalar_rows = [lab for lab in ref["labels"] if "Pluecker" not in lab and "Schur" not in lab]
    assert len(ref["w"]) == len(scalar_rows)
    assert len(ref["Z"]) == len(S) and len(ref["nu"]) == 15 and ref["t"] < 0
    assert "Schur-Cohn" in ref["explanation"] and ref["explanation"] == c.refutation.explanation
    levels = next(a for a in c.attempts if a.method == "moment_sdp").evidence["levels"]
    assert levels[-1]["status"] == "refuted" and levels[0]["sizes"]["moment_matrix"] == 15
    assert recheck_refutation(S, c.refutation)[0]
    cert = c.refutation.certificate
    bad = dataclasses.replace(c.refutation, certificate=dataclasses.replace(cert, c=-2 * cert.c))
    assert not recheck_refutation(S, bad)[0]


@pytest.mark.slow
def test_split_refutation_where_the_relaxation_is_feasible():
    """(3, 2) s = 0.25 set 8 (best max rho 1.035 over 40 search starts): the all-products
    relaxation is feasible (t* ~ 5e-5), but each half of a split at the first moment of K[0, 0]
    is infeasible with an exact identity; both halves must be the two sides of one hyperplane."""
    import dataclasses

    from lqr_meta_analysis.certify._moment import BranchCertificate

    S = phase_set(3, 2, 8, spread=0.25)
    c = certify_common_stabilizer(S, methods=("moment_sdp",))
    assert c.status == "refuted" and isinstance(c.refutation.certificate, BranchCertificate)
    pieces = c.refutation.certificate.pieces
    assert {p.branch[2] for p in pieces} == {1, -1} and all(p.exact["ok"] and p.c < 0 for p in pieces)
    assert recheck_refutation(S, c.refutation)[0]
    one_side = dataclasses.replace(c.refutation.certificate, pieces=(pieces[0], pieces[0]))
    assert not recheck_refutation(S, dataclasses.replace(c.refutation, certificate=one_side))[0]
