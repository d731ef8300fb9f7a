"""The moment relaxation for three inputs: ``z = (vec K, 2x2 minors, 3x3 minors)``, the quadratic
Pluecker relations of ``[I_3 | K]``, a refutation re-checked exactly and by the standalone checker,
tampering, and a set with a common stabilizer that is not refuted."""

from __future__ import annotations

import copy
from fractions import Fraction

import numpy as np
import pytest

from lqr_meta_analysis.certify import standalone as certcheck
from lqr_meta_analysis.certify._coeff import closed_loop_coefficients
from lqr_meta_analysis.certify._moment import (
    checker_piece,
    moment_relaxation,
    pluecker_relations,
    to_z,
    z_coordinates,
)
from lqr_meta_analysis.certify.certificate import exact_systems
from lqr_meta_analysis.systems import LQRSystem, SystemSet

#: Entries are multiples of 1/8 (exact in binary, short rationals in the certificate).
A = np.array([[1.5, 0.25, 0.0], [0.0, 1.25, 0.5], [0.125, 0.0, 0.75]])
B = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.25], [0.5, 0.0, 1.0]])


def _z(K: np.ndarray) -> np.ndarray:
    """``(vec K, minors)`` in the order of :func:`z_coordinates`, by numpy determinants."""
    _, mins = z_coordinates(K.shape[1], K.shape[0])
    return np.concatenate([K.ravel(), [np.linalg.det(K[np.ix_(r, c)]) for r, c in mins]])


def _peval(p, z) -> float:
    return float(sum(float(v) * np.prod(z ** np.array(e)) for e, v in p.items()))


def _grassmann_quadrics(d: int, k: int) -> int:
    """Dimension of the quadratic part of the ideal of Gr(3, d + 3): all quadratic monomials in the
    ``C(n, 3)`` Pluecker coordinates minus the degree-2 part of the coordinate ring (semistandard
    tableaux of shape (2, 2, 2), hook-content formula)."""
    n = d + k
    N = n * (n - 1) * (n - 2) // 6
    ring = n * (n + 1) * (n - 1) * n * (n - 2) * (n - 1) // 144
    return N * (N + 1) // 2 - ring


@pytest.mark.parametrize("d", [3, 4])
def test_relations_vanish_count_the_ideal_and_coefficients_are_affine_in_z(d):
    """Every relation vanishes at random gains, there are as many as the quadratic part of the
    Grassmannian's ideal (35, 140: a basis), the closed-loop coefficients in ``z`` agree with
    ``np.poly`` and the checker's basis is ``(1, z)`` in the same order."""
    k = 3
    rng = np.random.default_rng(d)
    rels = pluecker_relations(d, k)
    assert len(rels) == _grassmann_quadrics(d, k) == {3: 35, 4: 140}[d]
    Am, Bm = rng.standard_normal((d, d)), rng.standard_normal((d, k))
    C = closed_loop_coefficients(Am, Bm)
    basis = certcheck.moment_basis(d, k)
    for _ in range(3):
        K = rng.standard_normal((k, d))
        z = _z(K)
        assert max(abs(_peval(r.entries[0][0], z)) for r in rels) < 1e-11
        cz = [_peval(to_z({mono: v[m] for mono, v in C.items() if v[m]}, d, k), z) for m in range(d)]
        np.testing.assert_allclose(cz, np.poly(Am - Bm @ K)[1:], rtol=1e-10, atol=1e-10)
        x = K.ravel()
        values = [sum(float(v) * np.prod([x[i] for i in m]) for m, v in b.items()) for b in basis]
        np.testing.assert_allclose(values, [1.0, *z], rtol=1e-12, atol=1e-12)


def _no_common_stabilizer() -> SystemSet:
    """Seven (3, 3) systems; the first two share ``B`` and ``A_2 = A_1 - 2.5 I``, so their closed
    loops are ``M`` and ``M - 2.5 I``: an eigenvalue ``lambda`` of ``M`` gives ``lambda - 2.5`` of
    the other, and both cannot lie in the unit disc. Five more systems (fixed seed, multiples of
    1/8) make the closed-loop coefficients span all ``19`` coordinates of ``z`` (``7 * 3 >= 19``),
    so the Gram matrix of the identity can be positive definite."""
    rng = np.random.default_rng(0)
    extra = [LQRSystem(np.round(8 * (A + 0.5 * rng.standard_normal((3, 3)))) / 8,
                       np.round(8 * (B + 0.5 * rng.standard_normal((3, 3)))) / 8) for _ in range(5)]
    return SystemSet([LQRSystem(A, B), LQRSystem(A - 2.5 * np.eye(3), B), *extra])


@pytest.fixture(scope="module")
def refuted():
    S = _no_common_stabilizer()
    return S, moment_relaxation(S)


def test_k3_set_without_common_stabilizer_is_refuted_exactly(refuted):
    S, res = refuted
    assert res.sizes["moment_matrix"] == 20 and res.sizes["pluecker"] == 35
    assert res.status == "refuted" and res.t is not None and res.t < 0
    cert = res.certificate
    assert cert is not None and cert.exact is not None and cert.exact["ok"] and cert.c < 0
    assert cert.numeric["lambda_min_Z0"] > 0


def test_standalone_checker_verifies_the_k3_identity_and_rejects_a_changed_multiplier(refuted):
    S, res = refuted
    piece = checker_piece(S, res.certificate)
    data, names = exact_systems(S), [s.label for s in S]
    reason = certcheck.check_moment({"pieces": [piece]}, S.d, S.k, names, data)
    assert reason.startswith("no K stabilizes all 7 systems")
    bad = copy.deepcopy(piece)
    bad["rows"][0]["multiplier"] = str(Fraction(bad["rows"][0]["multiplier"]) * 2)
    with pytest.raises(certcheck.NotProved, match="the identity fails|constant"):
        certcheck.check_moment({"pieces": [bad]}, S.d, S.k, names, data)


def test_k3_set_with_a_common_stabilizer_is_not_refuted():
    """``(A, B)`` and ``(A - I, B)``: ``K = B^-1 (A - 0.5 I)`` gives the closed loops ``0.5 I`` and
    ``-0.5 I``, so the relaxation must be feasible (``t* >= 0``)."""
    S = SystemSet([LQRSystem(A, B), LQRSystem(A - np.eye(3), B)])
    K = np.linalg.solve(B, A - 0.5 * np.eye(3))
    assert max(max(abs(np.linalg.eigvals(s.A - s.B @ K))) for s in S) < 1
    res = moment_relaxation(S)
    assert res.status in ("feasible", "candidate") and res.t is not None and res.t >= 0


def test_moment_stage_refutes_a_k3_set_and_the_checker_proves_it():
    """Eight (3, 3) systems (spread 4, seed 5): no cheaper stage decides, ``moment_sdp`` refutes and
    the standalone checker proves the identity."""
    from lqr_meta_analysis.certify.stabilizer import certify_common_stabilizer
    from lqr_meta_analysis.generate import similar_systems

    S = similar_systems(3, 3, 8, spread=4.0, rng=np.random.default_rng(5), rho_max=None, nominal_rho=1.5)
    res = certify_common_stabilizer(S, rng=0, time_budget=10)
    assert res.status == "refuted" and res.method == "moment_sdp"
    proof = res.proof
    assert proof is not None and proof.verdict == "proved" and proof.block["kind"] == "moment", proof
    assert proof.reason.startswith("no K stabilizes all 8 systems: an SOS polynomial")


def test_singular_gram_matrix_is_inconclusive_not_refuted():
    """The first two systems alone (``n d = 6 < 19``): ``t* < 0``, but every certificate's Gram
    matrix is singular on the directions the coefficients do not see (module docstring of
    ``_moment``), the exact check fails, and the verdict stays inconclusive."""
    S = _no_common_stabilizer()[:2]
    res = moment_relaxation(S)
    assert res.t is not None and res.t < -0.1
    assert res.status == "inconclusive" and res.certificate is not None
    assert res.certificate.exact is not None and not res.certificate.exact["ok"]
