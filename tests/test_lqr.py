"""Exact LQR analytics (lqr.py) against finite differences, closed forms, python-control, the
DAREX benchmark collection and Monte Carlo simulation."""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import (
    LQRSystem,
    NotStabilizableError,
    NotStabilizingError,
    cost,
    evaluate,
    expected_rollout_cost,
    gradient,
    hessian,
    hessian_norm,
    hessian_vector_product,
    is_stabilizing,
    lyapunov,
    optimal_cost,
    optimal_gain,
    spectral_radius,
)
from lqr_meta_analysis._core.linalg import stein
from lqr_meta_analysis.lqr import _hvp

#: Relative error allowed between an exact derivative and its central finite difference
#: (the issue's criterion). Central differences with step h have truncation O(h^2) and
#: rounding O(eps J / h); with h = 1e-5 both are far below 1e-6 on these systems.
FD_RTOL = 1e-6
FD_STEP = 1e-5
SIZES = [(1, 1), (2, 1), (3, 2), (6, 3), (20, 10)]


def _spd(n: int, rng: np.random.Generator, floor: float = 0.5) -> np.ndarray:
    G = rng.standard_normal((n, n))
    return G @ G.T / n + floor * np.eye(n)


def random_system(d: int, k: int, seed: int) -> LQRSystem:
    """Random system with open-loop rho(A) = 1.1 (unstable, so K = 0 is not a solution) and
    random SPD Q, R, Psi, Sigma0."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((d, d))
    A *= 1.1 / np.max(np.abs(np.linalg.eigvals(A)))
    return LQRSystem(
        A,
        rng.standard_normal((d, k)),
        _spd(d, rng),
        _spd(k, rng),
        _spd(d, rng),
        _spd(d, rng),
        name=f"rand{d}x{k}",
    )


def generic_gain(s: LQRSystem, seed: int) -> np.ndarray:
    """A stabilizing gain away from the optimum: K* plus a perturbation of 20 % of its norm."""
    rng = np.random.default_rng(seed)
    K_star, _ = optimal_gain(s)
    V = rng.standard_normal(K_star.shape)
    for scale in (0.2, 0.1, 0.05):
        K = K_star + scale * np.linalg.norm(K_star) * V / np.linalg.norm(V)
        if spectral_radius(s, K) < 0.98:
            return K
    raise AssertionError("test setup: no stabilizing perturbation found")


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# --------------------------------------------------------------------------- derivatives


@pytest.mark.parametrize(("d", "k"), SIZES)
def test_gradient_matches_central_differences(d, k):
    s = random_system(d, k, seed=10 * d + k)
    K = generic_gain(s, seed=d)
    G = gradient(s, K)
    G_fd = np.empty_like(K)
    for idx in np.ndindex(*K.shape):
        E = np.zeros_like(K)
        E[idx] = FD_STEP
        G_fd[idx] = (cost(s, K + E) - cost(s, K - E)) / (2 * FD_STEP)
    assert rel(G, G_fd) < FD_RTOL


@pytest.mark.parametrize(("d", "k"), SIZES)
def test_hvp_matches_central_differences_of_gradient(d, k):
    s = random_system(d, k, seed=10 * d + k)
    K = generic_gain(s, seed=d)
    rng = np.random.default_rng(d + k)
    for _ in range(3):
        V = rng.standard_normal(K.shape)
        V /= np.linalg.norm(V)
        HV = hessian_vector_product(s, K, V)
        HV_fd = (gradient(s, K + FD_STEP * V) - gradient(s, K - FD_STEP * V)) / (2 * FD_STEP)
        assert rel(HV, HV_fd) < FD_RTOL


def test_hessian_is_symmetric_before_symmetrization():
    """Columns from the HVP form a matrix symmetric to rounding (a wrong HVP, e.g. a missing
    dSigma term, breaks this symmetry at order 1)."""
    s = random_system(6, 3, seed=3)
    cl = evaluate(s, generic_gain(s, seed=1))
    n = s.k * s.d
    H = np.column_stack([_hvp(cl, e.reshape(s.k, s.d)).ravel() for e in np.eye(n)])
    assert np.linalg.norm(H - H.T) <= 1e-11 * np.linalg.norm(H)
    np.testing.assert_allclose(hessian(s, cl.K, at=cl), 0.5 * (H + H.T), rtol=0, atol=0)


def test_hessian_quadratic_form_matches_second_difference_of_cost():
    s = random_system(3, 2, seed=5)
    K = generic_gain(s, seed=2)
    H = hessian(s, K)
    V = np.random.default_rng(0).standard_normal(K.shape)
    h = 1e-4
    second = (cost(s, K + h * V) - 2 * cost(s, K) + cost(s, K - h * V)) / h**2
    v = V.ravel()
    assert abs(v @ H @ v - second) < 1e-5 * abs(second)
    assert hessian_norm(s, K) == pytest.approx(np.max(np.abs(np.linalg.eigvalsh(H))), rel=1e-14)


@pytest.mark.parametrize(("d", "k"), [(2, 1), (6, 3), (20, 10)])
def test_at_optimum_gradient_vanishes_and_hessian_has_closed_form(d, k):
    """At K*, E_K* = 0, so grad J = 0 and the Hessian is 2 (R + B^T P* B) (x) Sigma_K*
    (row-major vec), which is positive definite."""
    s = random_system(d, k, seed=7 * d)
    K_star, P_star = optimal_gain(s)
    cl = evaluate(s, K_star)
    assert np.linalg.norm(cl.gradient) < 1e-9 * np.linalg.norm(gradient(s, generic_gain(s, seed=0)))
    H = hessian(s, K_star)
    H_closed = 2 * np.kron(s.R + s.B.T @ P_star @ s.B, cl.Sigma)
    assert rel(H, H_closed) < 1e-9
    assert np.linalg.eigvalsh(H)[0] > 0


# --------------------------------------------------------------------------- cost, DARE


def test_scalar_closed_form_cost_and_gradient():
    a, b, q, r, psi = 1.2, 0.7, 2.0, 0.5, 0.3
    s = LQRSystem([[a]], [[b]], [[q]], [[r]], [[psi]])
    for K in (0.5, 1.0, 2.0, 2.9):
        c = a - b * K
        J = psi * (q + r * K**2) / (1 - c**2)
        dJ = psi * (2 * r * K * (1 - c**2) - (q + r * K**2) * 2 * b * c) / (1 - c**2) ** 2
        assert cost(s, [[K]]) == pytest.approx(J, rel=1e-13)
        assert gradient(s, [[K]])[0, 0] == pytest.approx(dJ, rel=1e-12)


def test_cost_equals_trace_forms_and_lyapunov_residuals():
    s = random_system(5, 2, seed=11)
    K = generic_gain(s, seed=4)
    P, Sigma = lyapunov(s, K)
    A_K = s.A - s.B @ K
    QK = s.Q + K.T @ s.R @ K
    assert np.linalg.norm(P - (QK + A_K.T @ P @ A_K)) < 1e-12 * np.linalg.norm(P)
    assert np.linalg.norm(Sigma - (s.Psi + A_K @ Sigma @ A_K.T)) < 1e-12 * np.linalg.norm(Sigma)
    J = cost(s, K)
    assert J == pytest.approx(np.trace(P @ s.Psi), rel=1e-13)
    assert J == pytest.approx(np.trace(QK @ Sigma), rel=1e-11)


@pytest.mark.parametrize(("d", "k"), [(1, 1), (4, 2), (20, 10)])
def test_optimal_gain_matches_python_control_dlqr(d, k):
    control = pytest.importorskip("control")
    s = random_system(d, k, seed=d + 100)
    K_star, P_star = optimal_gain(s)
    K_c, S_c, _ = control.dlqr(s.A, s.B, s.Q, s.R)
    assert rel(K_star, np.asarray(K_c)) < 1e-10
    assert rel(P_star, np.asarray(S_c)) < 1e-10
    assert optimal_cost(s) == pytest.approx(np.trace(P_star @ s.Psi), rel=1e-14)
    assert cost(s, K_star) == pytest.approx(optimal_cost(s), rel=1e-10)


def _dare_residual(s: LQRSystem, P: np.ndarray) -> float:
    A, B, Q, R = s.A, s.B, s.Q, s.R
    res = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) - P
    return float(np.linalg.norm(res) / max(np.linalg.norm(P), np.linalg.norm(Q)))


_GOLD = (1 + np.sqrt(5)) / 2
_U13 = np.linalg.eigh(np.array([[16, 10, -2], [10, 13, -8], [-2, -8, 7]]) / 9)[1]

#: DAREX cases (Benner, Laub, Mehrmann 1995, "A collection of benchmark examples for the
#: numerical solution of algebraic Riccati equations II: discrete-time case"; data as carried
#: by scipy/linalg/tests/test_solvers.py, cases "darex #1, #5, #12, #13"), with closed-form
#: solutions: (name, A, B, Q, R, P_exact, rtol).
DAREX = [
    # darex #1 (Jonckheere): X = (1 + sqrt 5)/2 * Q. Well conditioned.
    (
        "darex1",
        [[4, 3], [-4.5, -3.5]],
        [[1], [-1]],
        [[9, 6], [6, 4]],
        [[1]],
        _GOLD * np.array([[9, 6], [6, 4]]),
        1e-13,
    ),
    # darex #5: A nilpotent, Q = c c^T with c = (1, 2): X = [[1, 2], [2, 2 + sqrt 5]]
    # (first row and column follow from A^T X A and A^T X B vanishing there; x22 solves
    # x^2 - 4x - 1 = 0). Well conditioned.
    (
        "darex5",
        [[0, 1], [0, 0]],
        [[0], [1]],
        [[1, 2], [2, 4]],
        [[1]],
        np.array([[1, 2], [2, 2 + np.sqrt(5)]]),
        1e-13,
    ),
    # darex #12, "numerically least accurate example": A = [[0, a], [0, 0]], a = 1e6, Q = I:
    # X = diag(1, 1 + a^2). The tolerance is loosened to 1e-10 (relative, Frobenius) because
    # the data span 12 orders of magnitude: the off-diagonal is recovered only to ~ eps * a^2.
    ("darex12", [[0, 1e6], [0, 0]], [[0], [1]], np.eye(2), [[1]], np.diag([1.0, 1.0 + 1e12]), 1e-10),
    # darex #13: symmetric A with eigenvalues 0, 1, 3, B = I, Q = R = 1e6 I: X commutes with A;
    # per eigenvalue l, x = 1e6 (l^2 + sqrt(l^4 + 4)) / 2. Tolerance loosened to 1e-11 because
    # Q = R = 1e6 I makes the scaled problem only moderately conditioned (scipy's own residual
    # tolerance for this case is 2e-2 absolute on entries of size 1e7).
    (
        "darex13",
        np.array([[16, 10, -2], [10, 13, -8], [-2, -8, 7]]) / 9,
        np.eye(3),
        1e6 * np.eye(3),
        1e6 * np.eye(3),
        1e6 * (_U13 * ((np.array([0.0, 1.0, 9.0]) + np.sqrt(np.array([0.0, 1.0, 81.0]) + 4)) / 2)) @ _U13.T,
        1e-11,
    ),
]


@pytest.mark.parametrize(("name", "A", "B", "Q", "R", "P_exact", "rtol"), DAREX, ids=[c[0] for c in DAREX])
def test_darex_benchmark_solutions(name, A, B, Q, R, P_exact, rtol):
    s = LQRSystem(
        np.asarray(A, float), np.asarray(B, float), np.asarray(Q, float), np.asarray(R, float), name=name
    )
    K_star, P_star = optimal_gain(s)
    assert rel(P_star, P_exact) < rtol
    assert _dare_residual(s, P_star) < 10 * rtol
    assert spectral_radius(s, K_star) < 1


def test_darex6_plug_back_residual():
    """darex #6 (no closed form): the DARE residual of P* plugged back is at rounding level."""
    A = np.array([[0.998, 0.067, 0, 0], [-0.067, 0.998, 0, 0], [0, 0, 0.998, 0.153], [0, 0, -0.153, 0.998]])
    B = np.array([[0.0033, 0.0200], [0.1000, -0.0007], [0.0400, 0.0073], [-0.0028, 0.1000]])
    Q = np.array([[1.87, 0, 0, -0.244], [0, 0.744, 0.205, 0], [0, 0.205, 0.589, 0], [-0.244, 0, 0, 1.048]])
    s = LQRSystem(A, B, Q, np.eye(2), name="darex6")
    K_star, P_star = optimal_gain(s)
    assert _dare_residual(s, P_star) < 1e-12
    assert np.linalg.norm(gradient(s, K_star)) < 1e-8 * np.linalg.norm(gradient(s, generic_gain(s, seed=0)))


def test_not_stabilizable_raises():
    s = LQRSystem([[2.0]], [[0.0]], name="uncontrollable")
    with pytest.raises(NotStabilizableError, match="system 'uncontrollable': the DARE"):
        optimal_gain(s)


# --------------------------------------------------------------------------- stability


def test_not_stabilizing_error_names_rho_and_system():
    s = LQRSystem([[3.0]], [[4.0]], name="S1")
    assert spectral_radius(s, [[0.5]]) == 1.0 and not is_stabilizing(s, [[0.5]])
    assert is_stabilizing(s, [[0.75]])
    with pytest.raises(
        NotStabilizingError, match=r"system 'S1': gain K is not stabilizing, rho\(A - B K\) = 3 >= 1"
    ) as e:
        cost(s, [[0.0]])
    assert e.value.rho == 3.0 and e.value.system == "S1"
    for f in (lyapunov, gradient, hessian):
        with pytest.raises(NotStabilizingError):
            f(s, [[0.5]])  # boundary rho = 1 is not stabilizing


# --------------------------------------------------------------------------- rollouts


def _simulate_rollout_means(s: LQRSystem, K: np.ndarray, horizon: int, n: int, seed: int) -> np.ndarray:
    """n independent rollouts x_0 ~ N(0, Sigma0), x_{t+1} = (A - B K) x_t + w_t, w_t ~ N(0, Psi);
    returns (1/l) sum_{t=1}^{l} x_t^T (Q + K^T R K) x_t for each."""
    rng = np.random.default_rng(seed)
    A_K = s.A - s.B @ K
    QK = s.Q + K.T @ s.R @ K
    L0, LW = np.linalg.cholesky(s.Sigma0), np.linalg.cholesky(s.Psi)
    x = rng.standard_normal((n, s.d)) @ L0.T
    total = np.zeros(n)
    for _ in range(horizon):
        x = x @ A_K.T + rng.standard_normal((n, s.d)) @ LW.T
        total += np.einsum("ni,ij,nj->n", x, QK, x)
    return total / horizon


def test_expected_rollout_cost_matches_monte_carlo():
    """Probabilistic test with a fixed seed: the Monte Carlo mean of n = 20000 rollouts lies
    within 4 standard errors (CLT) of the exact expectation. Sigma0 = 10 I is far from the
    stationary covariance and the horizon is short (l = 5), so the off-by-one alternatives
    (summing t = 0..l-1, or using the ergodic cost) are many standard errors away: the test
    would catch them (checked below)."""
    s = LQRSystem(
        [[0.9, 0.3], [-0.2, 0.7]], [[1.0], [0.4]], Sigma0=10 * np.eye(2), Psi=[[0.5, 0.1], [0.1, 0.3]]
    )
    K = np.array([[0.3, 0.2]])
    horizon, n = 5, 20000
    samples = _simulate_rollout_means(s, K, horizon, n, seed=1)
    se = samples.std(ddof=1) / np.sqrt(n)
    exact = expected_rollout_cost(s, K, horizon)
    assert abs(samples.mean() - exact) < 4 * se
    # sensitivity: what a wrong implementation would return is far outside the band
    QK = s.Q + K.T @ s.R @ K
    shifted = exact + (np.trace(QK @ s.Sigma0) - _exact_g(s, K, horizon)) / horizon  # t = 0..l-1
    assert abs(shifted - samples.mean()) > 10 * se
    assert abs(cost(s, K) - samples.mean()) > 10 * se


def _exact_g(s: LQRSystem, K: np.ndarray, t: int) -> float:
    A_K = s.A - s.B @ K
    S = s.Sigma0
    for _ in range(t):
        S = A_K @ S @ A_K.T + s.Psi
    return float(np.trace((s.Q + K.T @ s.R @ K) @ S))


def test_expected_rollout_cost_converges_at_rate_one_over_horizon():
    """E_l - J = (1/l) Tr(Q_K X_l) with X_l -> X solving X = A_K X A_K^T + A_K (Sigma0 - Sigma) A_K^T,
    so l (E_l - J) -> Tr(Q_K X): the bias is exactly O(1/l) with that constant."""
    s = random_system(4, 2, seed=21).replace(Sigma0=5 * np.eye(4))
    K = generic_gain(s, seed=3)
    cl = evaluate(s, K)
    QK = s.Q + K.T @ s.R @ K
    X = stein(cl.A_K, cl.A_K @ (s.Sigma0 - cl.Sigma) @ cl.A_K.T)
    C = float(np.trace(QK @ X))
    assert abs(C) > 0.1 * cl.cost  # the rate constant is not trivially small
    l_big = int(np.ceil(np.log(1e-14) / np.log(cl.rho))) + 10  # rho^l below rounding
    for horizon in (l_big, 2 * l_big):
        E = expected_rollout_cost(s, K, horizon)
        assert horizon * (E - cl.cost) == pytest.approx(C, rel=1e-6, abs=1e-9 * cl.cost * horizon)
    assert abs(expected_rollout_cost(s, K, 4 * l_big) - cl.cost) < abs(
        expected_rollout_cost(s, K, l_big) - cl.cost
    )


def test_expected_rollout_cost_for_unstable_gain_grows_and_overflows_to_inf():
    s = LQRSystem([[3.0]], [[4.0]], Sigma0=[[1.0]], Psi=[[1.0]])
    # K = 0: S_t = 9 S_{t-1} + 1 from S_0 = 1; E_2 = (10 + 91) / 2
    assert expected_rollout_cost(s, [[0.0]], 2) == pytest.approx(50.5, rel=1e-15)
    assert expected_rollout_cost(s, [[0.0]], 400) == float("inf")


def test_expected_rollout_cost_rejects_bad_horizon():
    s = LQRSystem([[0.5]], [[1.0]])
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        expected_rollout_cost(s, [[0.0]], 0)


@pytest.mark.parametrize("d,k,seed", [(12, 10, 0), (20, 10, 1), (30, 15, 2)])
def test_hessian_norm_by_lanczos_matches_the_dense_hessian(d, k, seed):
    """Above HESSIAN_DENSE_MAX the norm comes from Lanczos on Hessian-vector products; it must
    equal the largest |eigenvalue| of the dense Hessian (built column by column) to 1e-9."""
    from lqr_meta_analysis import lqr
    from lqr_meta_analysis.generate import similar_systems

    assert k * d > lqr.HESSIAN_DENSE_MAX
    s = similar_systems(d, k, 1, rng=seed)[0]
    for K in (np.zeros((k, d)), 0.6 * optimal_gain(s)[0]):
        dense = float(np.max(np.abs(np.linalg.eigvalsh(hessian(s, K)))))
        assert hessian_norm(s, K) == pytest.approx(dense, rel=1e-9)
