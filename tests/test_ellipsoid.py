"""Data certificates over a matrix ellipsoid (lqr_meta_analysis.certify.ellipsoid).

Every certified verdict is checked against something the LMI does not compute: a closed form
(scalar systems), the true systems behind the data, an independent LMI (van Waarde et al.'s
Theorem 14 against the ellipsoid form), or exact arithmetic.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from lqr_meta_analysis.certify import standalone
from lqr_meta_analysis.certify.ellipsoid import (
    ModelSet,
    certify_gain_from_data,
    model_set_from_identification,
    model_set_from_noise_bound,
    prove_data_certificate,
    robust_lmi_matrix,
    synthesize_gain_from_data,
    synthesize_gain_from_noise_bound,
)
from lqr_meta_analysis.errors import DefinitenessError, ShapeError, ValidationError
from lqr_meta_analysis.sysid.least_squares import identify

#: Distance from the closed form's boundary (|a - b K| + r(K) = 1) inside which the LMI's verdict
#: is not asserted: the SDP maximizes a margin that vanishes there.
BOUNDARY_BAND = 0.02


def _scalar_worst(theta, W, c, K):
    """``max |a - b K|`` over ``([a, b] - theta) W ([a, b] - theta)^T <= c``: the center's value
    plus ``sqrt(c m^T W^-1 m)``, ``m = [1, -K]`` (Cauchy-Schwarz in the W metric)."""
    m = np.array([1.0, -K])
    return abs(float(np.asarray(theta) @ m)) + np.sqrt(c * m @ np.linalg.solve(W, m))


@pytest.mark.parametrize("W", [np.diag([400.0, 100.0]), np.array([[300.0, 120.0], [120.0, 90.0]])])
def test_scalar_analysis_matches_the_closed_form(W):
    """d = k = 1: robust stability over the ellipsoid is exactly ``max |a - b K| < 1``."""
    theta, c = [1.3, 0.9], 1.0
    m = ModelSet("S", [theta], W=W, C=[[c]], confidence=0.9, source="identification")
    decided = 0
    for K in np.linspace(-0.5, 3.5, 41):
        worst = _scalar_worst(theta, W, c, K)
        if abs(worst - 1.0) < BOUNDARY_BAND:
            continue
        cert = certify_gain_from_data([m], [[K]], prove=False)
        assert (cert.status == "certified") == (worst < 1.0), (K, worst, cert.message)
        decided += 1
    assert decided >= 35


def test_lmi_matrix_is_the_schur_form_of_the_robust_lyapunov_inequality():
    """At a certified point, ``Y - A_K Y A_K^T > 0`` for sampled models on the ellipsoid's boundary."""
    rng = np.random.default_rng(3)
    Th = np.array([[1.05, 0.2, 0.0], [0.1, 0.95, 1.0]])
    W = np.array([[900.0, 50.0, 10.0], [50.0, 400.0, -20.0], [10.0, -20.0, 600.0]])
    C = np.diag([0.5, 0.2])
    m = ModelSet("S", Th, W=W, C=C, confidence=0.95, source="identification")
    cert = synthesize_gain_from_data([m], prove=False)
    assert cert.status == "certified", cert.message
    Y, K = cert.margins[0].Y, cert.K
    Cs, Wis = np.linalg.cholesky(C), np.linalg.inv(np.linalg.cholesky(W)).T  # W^-1/2 (any square root)
    for _ in range(200):
        F = rng.standard_normal((2, 3))
        F /= np.linalg.norm(F, 2)  # on the boundary ||F|| = 1
        Theta = Th + Cs @ F @ Wis.T
        assert m.contains(Theta[:, :2], Theta[:, 2:])
        A_K = Theta[:, :2] - Theta[:, 2:] @ K
        assert np.linalg.eigvalsh(Y - A_K @ Y @ A_K.T)[0] > 0
        assert max(abs(np.linalg.eigvals(A_K))) < 1


def test_family_without_common_stabilizer_is_never_certified():
    """The paper's scalar pair (A1 = 3, B1 = 4; A2 = 1, B2 = -1: stabilizing sets (1/2, 1) and
    (-2, 0)), known to within tiny ellipsoids: no gain is certified, by synthesis or analysis."""
    sets = [
        ModelSet("S1", [[3.0, 4.0]], W=1e8 * np.eye(2), C=[[1.0]], confidence=0.99, source="identification"),
        ModelSet("S2", [[1.0, -1.0]], W=1e8 * np.eye(2), C=[[1.0]], confidence=0.99, source="identification"),
    ]
    assert synthesize_gain_from_data(sets).status == "inconclusive"
    for K in np.linspace(-3, 2, 26):
        assert certify_gain_from_data(sets, [[K]], prove=False).status == "inconclusive"


def _closed_loop_data(A, B, K0, T, sigma, rng, excite=1.0):
    d, k = B.shape
    x = np.zeros((d, T + 1))
    u = np.zeros((k, T))
    w = sigma * rng.uniform(-1, 1, size=(d, T))
    for t in range(T):
        u[:, t] = -K0 @ x[:, t] + excite * rng.standard_normal(k)
        x[:, t + 1] = A @ x[:, t] + B @ u[:, t] + w[:, t]
    return x[:, :-1], u, x[:, 1:], w


A2 = np.array([[1.1, 0.2], [0.0, 0.95]])
B2 = np.array([[0.0], [1.0]])
K0 = np.array([[0.5, 1.2]])


def test_noise_bound_set_is_exactly_the_consistent_systems():
    """``contains(Theta)`` iff ``(X+ - Theta Z)(X+ - Theta Z)^T <= Phi``, on random Theta."""
    rng = np.random.default_rng(0)
    Xm, U, Xp, w = _closed_loop_data(A2, B2, K0, 60, 0.2, rng)
    Phi = 60 * 2 * 0.2**2 * np.eye(2)  # ||w_t||^2 <= 2 sigma^2
    assert np.linalg.eigvalsh(Phi - w @ w.T)[0] >= 0
    m = model_set_from_noise_bound(Xm, U, Xp, Phi, name="d")
    assert m.contains(A2, B2)
    Z = np.vstack([Xm, U])
    agree = 0
    for _ in range(300):
        Theta = m.Theta_hat + 0.05 * rng.standard_normal((2, 3))
        R = Xp - Theta @ Z
        inside = np.linalg.eigvalsh(Phi - R @ R.T)[0] >= 0
        assert m.contains(Theta[:, :2], Theta[:, 2:]) == inside
        agree += inside
    assert 0 < agree < 300  # both outcomes were exercised


@pytest.mark.parametrize("sigma", [0.01, 0.1, 0.6, 2.0])
def test_raw_data_form_agrees_with_the_ellipsoid_form(sigma):
    """Theorem 14 of van Waarde et al. (their LMI on X-, U-, X+ and Phi) and the ellipsoid
    synthesis on the same data decide alike; a certified gain stabilizes the true system."""
    rng = np.random.default_rng(7)
    T = 80
    Xm, U, Xp, _ = _closed_loop_data(A2, B2, K0, T, sigma, rng)
    Phi = T * 2 * sigma**2 * np.eye(2)
    raw = synthesize_gain_from_noise_bound(Xm, U, Xp, Phi)
    ell = synthesize_gain_from_data([model_set_from_noise_bound(Xm, U, Xp, Phi, name="d")])
    assert raw.status == ell.status
    for cert in (raw, ell):
        if cert.status == "certified":
            assert max(abs(np.linalg.eigvals(A2 - B2 @ cert.K))) < 1
            assert cert.proof is not None and cert.proof.proved


def test_raw_data_form_decides_both_ways():
    """At small noise both forms certify, at large noise neither does (so the agreement test
    above compares non-trivial outcomes)."""
    rng = np.random.default_rng(7)
    outcomes = set()
    for sigma in (0.01, 2.0):
        Xm, U, Xp, _ = _closed_loop_data(A2, B2, K0, 80, sigma, rng)
        outcomes.add(synthesize_gain_from_noise_bound(Xm, U, Xp, 160 * sigma**2 * np.eye(2)).status)
    assert outcomes == {"certified", "inconclusive"}


def _identify_excited(rng, Psi, N=4, L=25):
    """``identify`` at confidence 0.9 (known noise ``Psi``) from ``N`` rollouts of ``L`` steps of
    ``(A2, B2)`` under ``u = -K0 x + e``, ``e ~ N(0, 1)``."""
    x = np.zeros((N, L + 1, 2))
    u = np.zeros((N, L, 1))
    for t in range(L):
        u[:, t] = -x[:, t] @ K0.T + rng.standard_normal((N, 1))
        x[:, t + 1] = x[:, t] @ A2.T + u[:, t] @ B2.T + rng.multivariate_normal(np.zeros(2), Psi, N)
    return identify(x, u, confidence=0.9, noise_cov=Psi)


def test_identification_ellipsoid_covers_the_true_system():
    """The identification ellipsoid holds with probability >= 1 - delta: over 120 independent
    data sets at delta = 0.1 the true [A, B] is outside at most 25 times (binomial(120, 0.1)
    exceeds 24 with probability < 1e-3; the bound is conservative, so few or none are expected)."""
    rng = np.random.default_rng(11)
    Psi = 0.04 * np.eye(2)
    misses = 0
    for _ in range(120):
        ident = _identify_excited(rng, Psi)
        m = model_set_from_identification(ident.A, ident.B, ident.record, name="S")
        misses += not m.contains(A2, B2)
        # the ellipsoid is never larger than the ball the small-gain test uses
        assert m.ball_radius() <= ident.eps * (1 + 1e-9)
    assert misses <= 24


def test_exact_proof_rejects_tampered_evidence():
    m = ModelSet("S", [[1.2, 1.0]], W=1e4 * np.eye(2), C=[[1.0]], confidence=0.99, source="identification")
    cert = certify_gain_from_data([m], [[1.0]])
    assert cert.status == "certified" and cert.proof.proved
    Th, W, C = [[Fraction(1.2), Fraction(1)]], [[Fraction(10**4), 0], [0, Fraction(10**4)]], [[Fraction(1)]]
    Y, mu = [list(r) for r in cert.proof.Y[0]], cert.proof.mu[0]
    assert standalone.ellipsoid_failure(Th, W, C, [[Fraction(1)]], Y, mu) is None
    assert "> 0" in standalone.ellipsoid_failure(Th, W, C, [[Fraction(3)]], Y, mu)  # a destabilizing K
    assert "> 0" in standalone.ellipsoid_failure(Th, W, C, [[Fraction(1)]], Y, Fraction(0))  # no multiplier
    assert "> 0" in standalone.ellipsoid_failure(
        Th, W, [[Fraction(10**4)]], [[Fraction(1)]], Y, mu
    )  # bigger C
    assert standalone.ellipsoid_failure(Th, W, C, [[Fraction(1)]], Y, -mu) == "mu_i >= 0"
    proof = prove_data_certificate([m], [[1.0]], [np.array([[1.0]])], [0.0])
    assert not proof.proved and "system 'S'" in proof.reason


def test_numpy_recheck_refuses_what_the_solver_did_not_prove():
    """The re-check rebuilds M from K, Y, mu: an unstable gain has no (Y, mu) making M > 0."""
    m = ModelSet("S", [[1.2, 1.0]], W=1e4 * np.eye(2), C=[[1.0]], confidence=0.99, source="identification")
    M = robust_lmi_matrix(m, [[2.5]], [[1.0]], 1e-4)  # |1.2 - 2.5| > 1
    assert np.linalg.eigvalsh(M)[0] < 0
    cert = certify_gain_from_data([m], [[2.5]])
    assert cert.status == "inconclusive" and "not certified for ['S']" in cert.message


def test_bad_input_names_the_matrix_and_system():
    with pytest.raises(ShapeError, match="system 'T': W"):
        ModelSet("T", [[1.0, 1.0]], W=np.eye(3), C=[[1.0]], confidence=0.9, source="identification")
    with pytest.raises(DefinitenessError, match="system 'T': W"):
        ModelSet("T", [[1.0, 1.0]], W=-np.eye(2), C=[[1.0]], confidence=0.9, source="identification")
    with pytest.raises(DefinitenessError, match="system 'T': C"):
        ModelSet("T", [[1.0, 1.0]], W=np.eye(2), C=[[-1.0]], confidence=0.9, source="identification")
    with pytest.raises(ValidationError, match="confidence"):
        ModelSet("T", [[1.0, 1.0]], W=np.eye(2), C=[[1.0]], confidence=1.5, source="identification")
    rng = np.random.default_rng(0)
    Xm, U, Xp, _ = _closed_loop_data(A2, B2, K0, 40, 0.5, rng)
    with pytest.raises(ValidationError, match="no linear system explains the data"):
        model_set_from_noise_bound(Xm, U, Xp, 1e-6 * np.eye(2), name="tight")
    with pytest.raises(ShapeError, match="system 'x'"):
        model_set_from_noise_bound(Xm, U, Xp[:, :-1], np.eye(2), name="x")


def test_a_flagged_task_is_not_claimed_for():
    """The confidence is about linear plants: a set flagged nonlinear is named in the claim and in
    what the verdict covers."""
    m = ModelSet("NL", [[1.2, 1.0]], W=1e4 * np.eye(2), C=[[1.0]], confidence=0.99,
                 source="identification", flagged=True)
    cert = certify_gain_from_data([m], [[1.0]])
    assert cert.status == "certified"
    assert "that is linear (the residual tests flag ['NL'] as nonlinear" in cert.message
    assert "best linear fit at this excitation" in cert.covers and "lower the excitation" in cert.covers


def test_identification_ellipsoid_is_inscribed_in_the_ball_of_eps():
    """The same union bound, two shapes: ``eps^2 = (1 + lambda / lambda_min(G)) sum_j beta_j^2 /
    lambda_min(G)`` and ``lambda_min(W) = lambda_min(G)^2 / (lambda_min(G) + lambda)`` for
    ``W = G (G + lambda I)^-1 G``, so ``sqrt(gamma / lambda_min(W)) = eps`` exactly: the ball the
    small-gain test uses is the ellipsoid's bounding ball (this pins ``gamma`` and ``W`` to the
    separately covered ``eps``)."""
    rng = np.random.default_rng(5)
    for known in (True, False):
        x = np.zeros((3, 41, 2))
        u = rng.standard_normal((3, 40, 1))
        for t in range(40):
            x[:, t + 1] = x[:, t] @ A2.T + u[:, t] @ B2.T + 0.2 * rng.standard_normal((3, 2))
        ident = identify(x, u, confidence=0.9, noise_cov=0.04 * np.eye(2) if known else None)
        m = model_set_from_identification(ident.A, ident.B, ident.record, name="S")
        assert m.ball_radius() == pytest.approx(ident.eps, rel=1e-9)


# ----------------------------------------------------------------------------- row-wise sets
def _record(W, row_gamma, confidence=0.9):
    from lqr_meta_analysis.sysid.least_squares import IdentificationRecord

    rows = np.asarray(row_gamma, dtype=float)
    return IdentificationRecord(eps=1.0, confidence=confidence, samples=100,
                                metric=np.asarray(W, dtype=float), gamma=float(rows.sum()), row_gamma=rows)


def test_row_wise_set_closed_form():
    """``beta = (1, 0.1)``, ``W = I``. With ``p`` proportional to ``beta``, ``C = (sum beta)
    diag(beta)``, and the error whose rows are ``beta_j u`` (``||u|| = 1``: every row bound active,
    rows aligned: Cauchy-Schwarz is tight) lies on the boundary: ``C - E E^T = (sum beta)
    diag(beta) - beta beta^T`` is singular, its null vector ``(1, 1)``. ``p = beta^2 / gamma``
    is the isotropic set; an error with ``e_2^T W e_2 = gamma > beta_2^2`` (violating the row
    bound, so outside the event) is in the isotropic set but not in the row-wise one."""
    beta = np.array([1.0, 0.1])
    rec = _record(np.eye(3), beta**2)
    Th = np.array([[0.5, 0.0, 1.0], [0.0, 0.5, 1.0]])
    rows = model_set_from_identification(Th[:, :2], Th[:, 2:], rec, name="S", row_weights=beta)
    np.testing.assert_allclose(rows.C, beta.sum() * np.diag(beta), rtol=1e-15)
    u = np.array([0.6, 0.0, 0.8])
    E = np.outer(beta, u)
    S = rows.C - E @ E.T
    w, V = np.linalg.eigh(S)
    assert abs(w[0]) < 1e-14 and w[1] > 0.1
    np.testing.assert_allclose(abs(V[:, 0]), np.full(2, 2**-0.5), atol=1e-12)
    assert rows.contains(Th[:, :2] + E[:, :2], Th[:, 2:] + E[:, 2:])
    E_out = 1.01 * E
    assert not rows.contains(Th[:, :2] + E_out[:, :2], Th[:, 2:] + E_out[:, 2:])
    iso = model_set_from_identification(Th[:, :2], Th[:, 2:], rec, name="S")
    same = model_set_from_identification(Th[:, :2], Th[:, 2:], rec, name="S", row_weights=beta**2)
    np.testing.assert_allclose(iso.C, 1.01 * np.eye(2), rtol=1e-15)
    np.testing.assert_allclose(same.C, iso.C, rtol=1e-15)
    E2 = np.outer([0.0, np.sqrt(1.01)], u)
    assert iso.contains(Th[:, :2] + E2[:, :2], Th[:, 2:] + E2[:, 2:])
    assert not rows.contains(Th[:, :2] + E2[:, :2], Th[:, 2:] + E2[:, 2:])


def test_row_wise_sets_cover_the_true_system():
    """The row-wise sets hold on the event of the row bounds, with probability >= 1 - delta: over
    100 data sets at delta = 0.1 (known, strongly anisotropic noise ``Psi = diag(0.04, 4e-6)``)
    the true [A, B] is outside some row bound at most 20 times (binomial(100, 0.1) exceeds 20
    with probability < 1e-3; the bound is conservative, so few or none are expected). Whenever
    every row bound holds, every row-wise set contains the truth (the containment is
    deterministic on the event); and the well-measured row's size is far below ``gamma``."""
    import scipy.stats

    assert scipy.stats.binom.sf(20, 100, 0.1) < 1e-3
    rng = np.random.default_rng(12)
    Psi = np.diag([0.04, 4e-6])
    misses = 0
    for _ in range(100):
        ident = _identify_excited(rng, Psi)
        rec, Th = ident.record, np.hstack([ident.A, ident.B])
        E = Th - np.hstack([A2, B2])
        on_event = bool(np.all(np.einsum("ji,ik,jk->j", E, rec.metric, E) <= rec.row_gamma))
        misses += not on_event
        for p in (np.sqrt(rec.row_gamma), np.ones(2), [0.3, 0.7]):
            m = model_set_from_identification(Th[:, :2], Th[:, 2:], rec, name="S", row_weights=p)
            assert m.contains(A2, B2) or not on_event
            assert m.C[1, 1] < 0.05 * rec.gamma
    assert misses <= 20


def test_row_weights_bad_input_is_named():
    rec = _record(np.eye(3), [1.0, 0.01])
    with pytest.raises(ValidationError, match="system 'S': row_weights must be 2 positive"):
        model_set_from_identification(np.eye(2), np.ones((2, 1)), rec, name="S", row_weights=[1.0, 0.0])
    with pytest.raises(ValidationError, match="system 'S': row_weights must be 2 positive"):
        model_set_from_identification(np.eye(2), np.ones((2, 1)), rec, name="S", row_weights=[1.0])
    from dataclasses import replace

    with pytest.raises(ValidationError, match="system 'S': the identification record has no row bounds"):
        model_set_from_identification(np.eye(2), np.ones((2, 1)), replace(rec, row_gamma=None), name="S",
                                      row_weights=[1.0, 1.0])
