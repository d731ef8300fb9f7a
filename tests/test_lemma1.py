"""Tests of certify.lemma1 and its radius kernels (paper Lemma 1; issue 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqr_meta_analysis import lqr, maml
from lqr_meta_analysis.certify._radii import (
    directional_radius,
    hinf_norm,
    real_stability_radius,
    sigma_max_at,
)
from lqr_meta_analysis.certify.lemma1 import _paper_radii, safe_step_sizes, step_radii
from lqr_meta_analysis.generate import similar_systems
from lqr_meta_analysis.systems import LQRSystem, SystemSet

#: python-control's norm(sys, 'inf') is accurate to about 1e-6 relative (observed), ours to 1e-9.
CONTROL_RTOL = 1e-5
#: Directional radius vs bisection on rho (bisection to 1e-12 absolute; eigenvalue accuracy).
DIR_RTOL = 1e-7


def _stable_pair(rng, d, k, rho=0.9):
    A = rng.standard_normal((d, d))
    A *= rho / max(abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((d, k))


def _rho(M):
    return float(max(abs(np.linalg.eigvals(M))))


@pytest.mark.parametrize("d,k,seed", [(1, 1, 0), (2, 2, 1), (3, 3, 2), (5, 5, 3), (4, 2, 4)])
def test_hinf_agrees_with_python_control(d, k, seed):
    control = pytest.importorskip("control")
    A, B = _stable_pair(np.random.default_rng(seed), d, k)
    h = hinf_norm(A, B)
    sys = control.ss(A, B, np.eye(d), np.zeros((d, k)), dt=True)
    try:
        ref = control.norm(sys, "inf")
    except Exception as exc:  # noqa: BLE001 - non-square systems need slycot
        pytest.skip(f"python-control cannot compute the H-inf norm of a {d}x{k} system here: {exc}")
    assert h.lower == pytest.approx(ref, rel=CONTROL_RTOL)
    assert h.lower <= h.upper <= h.lower * (1 + 1e-8)
    assert h.certified_upper is not None and h.upper <= h.certified_upper <= h.upper * (1 + 1e-5)


def test_hinf_upper_bounds_a_dense_frequency_grid_nonsquare():
    """Non-square case (python-control needs slycot): certified upper >= dense grid max."""
    A, B = _stable_pair(np.random.default_rng(7), 5, 2, rho=0.97)
    h = hinf_norm(A, B)
    grid = max(sigma_max_at(A, B, t) for t in np.linspace(0, math.pi, 4001))
    assert grid <= h.certified_upper
    assert h.lower >= grid * (1 - 1e-12)  # the level set finds at least the grid's peak


def test_small_gain_radius_is_certified_and_tight():
    """Random complex Delta at 0.999 r keeps stability; the peak's singular vectors destabilize."""
    rng = np.random.default_rng(11)
    for d, k in [(2, 1), (3, 2), (4, 4)]:
        A, B = _stable_pair(rng, d, k, rho=0.95)
        s = LQRSystem(A, B)
        rad = step_radii(s, np.zeros((k, d)))
        r = rad.small_gain_radius
        for _ in range(200):
            D = rng.standard_normal((k, d)) + 1j * rng.standard_normal((k, d))
            D *= 0.999 * r / np.linalg.norm(D, 2)
            assert _rho(A - B @ D) < 1
        h = hinf_norm(A, B)
        z = np.exp(1j * h.theta_peak)
        U, sv, Vh = np.linalg.svd(np.linalg.solve(z * np.eye(d) - A, B))
        worst = -np.outer(Vh[0].conj(), U[:, 0].conj()) / sv[0]  # G worst u1 = -u1
        assert np.linalg.norm(worst, 2) == pytest.approx(1 / h.lower)
        assert _rho(A - B @ worst) == pytest.approx(1.0, abs=1e-8)
        assert _rho(A - B @ (1.01 * worst)) > 1


def test_real_stability_radius_scalar_closed_form_and_ordering():
    # d = k = 1: a - b Delta leaves the unit disk at |Delta| = (1 - |a|) / |b|
    r, _ = real_stability_radius(np.array([[0.6]]), np.array([[2.0]]))
    assert r == pytest.approx(0.2, rel=1e-12)
    rng = np.random.default_rng(5)
    A, B = _stable_pair(rng, 4, 2, rho=0.9)
    rR, _ = real_stability_radius(A, B)
    sg = 1 / hinf_norm(A, B).lower
    assert sg <= rR * (1 + 1e-9)
    # every real direction destabilizes only beyond r_R (in spectral norm)
    steps = []
    for _ in range(300):
        V = rng.standard_normal((2, 4))
        steps.append(directional_radius(A, B @ V) * np.linalg.norm(V, 2))
    assert min(steps) >= rR * (1 - 1e-7)
    assert rR > sg * 1.01  # this instance has a complex peak: the real radius is strictly larger


def _bisect_first_crossing(A, W, t_hi):
    ts = np.linspace(0, t_hi, 4001)
    rhos = np.array([_rho(A - t * W) for t in ts])
    j = int(np.argmax(rhos >= 1))
    lo, hi = ts[j - 1], ts[j]
    while hi - lo > 1e-13 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _rho(A - mid * W) < 1 else (lo, mid)
    return hi


@pytest.mark.parametrize("d,k,seed", [(1, 1, 0), (2, 1, 1), (3, 2, 2), (5, 3, 3), (6, 6, 4)])
def test_directional_radius_matches_bisection(d, k, seed):
    rng = np.random.default_rng(seed)
    A, B = _stable_pair(rng, d, k)
    W = B @ rng.standard_normal((k, d))
    t = directional_radius(A, W)
    assert math.isfinite(t)
    assert t == pytest.approx(_bisect_first_crossing(A, W, 3 * t), rel=DIR_RTOL)


def test_directional_radius_unbounded_ray():
    # A - t W with W = diag(0, 1) moves only the second eigenvalue 0.2 - t: crosses -1 at t = 1.2;
    # with W = 0 the ray never destabilizes; with W = diag(0, -1) ... crosses +1 at t = 0.8.
    A = np.diag([0.5, 0.2])
    assert directional_radius(A, np.zeros((2, 2))) == math.inf
    assert directional_radius(A, np.diag([0.0, 1.0])) == pytest.approx(1.2, rel=1e-12)
    assert directional_radius(A, np.diag([0.0, -1.0])) == pytest.approx(0.8, rel=1e-12)
    # a nilpotent direction: A - t N has eigenvalues of A for every t (never destabilizes)
    assert directional_radius(np.diag([0.5, 0.5]), np.array([[0.0, 1.0], [0.0, 0.0]])) == math.inf


def test_paper_radius_steps_keep_stability_random_directions():
    """Lemma 1's radius (both forms) is safe: random steps of that spectral norm stabilize."""
    rng = np.random.default_rng(3)
    checked = 0
    for d, k in [(1, 1), (2, 1), (3, 2), (4, 4)]:
        for _ in range(5):
            A = rng.standard_normal((d, d))
            s = LQRSystem(A, rng.standard_normal((d, k)))
            Ks, _ = lqr.optimal_gain(s)
            K = Ks + 0.1 * rng.standard_normal(Ks.shape)
            if not lqr.is_stabilizing(s, K):
                continue
            cl = lqr.evaluate(s, K)
            paper, fazel, _ = _paper_radii(s, cl)
            assert paper <= fazel
            for _ in range(50):
                D = rng.standard_normal((k, d))
                D *= fazel / np.linalg.norm(D, 2)
                assert lqr.is_stabilizing(s, K + D)
            # the worst real direction cannot beat the radius either (real radius bounds all)
            assert fazel <= real_stability_radius(cl.A_K, s.B, grid=64)[0]
            checked += 1
    assert checked >= 10


def test_bounded_real_lemma_certificate_brackets_the_closed_form_norm():
    """Scalar a = 0.5, b = 1: ||G||_inf = max_|z|=1 |1 / (z - a)| = 1 / (1 - a) = 2 (at z = 1).
    The BRL certificate is a proof of ``||G||_inf < gamma``: it must refuse every gamma below 2
    (even 0.05 % below) and accept gamma above sqrt(1 + slack) * 2. Same on a 2x1 system
    against the norm bracket of ``hinf_norm`` (lower is attained on the circle)."""
    from lqr_meta_analysis.certify._radii import _brl_certificate

    A, B = np.array([[0.5]]), np.array([[1.0]])
    for gamma, ok in ((1.5, False), (1.999, False), (2.001, True), (3.0, True)):
        assert _brl_certificate(A, B, gamma, 1e-6) is ok, gamma
    A2, B2 = np.array([[0.5, 0.4], [-0.3, 0.2]]), np.array([[1.0], [0.5]])
    h = hinf_norm(A2, B2)
    peak = sigma_max_at(A2, B2, h.theta_peak)
    assert h.lower == pytest.approx(peak, rel=1e-12)
    assert not _brl_certificate(A2, B2, 0.999 * peak, 1e-6)
    assert _brl_certificate(A2, B2, 1.001 * peak, 1e-6)


def test_paper_radius_is_zero_at_K_zero():
    """At K = 0 the printed min(., ||K||) is 0; the Fazel form is the closed form
    sigma_min(Q) sigma_min(Psi) / (4 J ||B|| (||A|| + 1)) with J = Tr(P) (Q = Psi = I), P from
    scipy's discrete Lyapunov solver."""
    import scipy.linalg

    s = LQRSystem([[0.5, 0.1], [0.0, 0.3]], [[1.0], [0.5]])
    rad = step_radii(s, np.zeros((1, 2)))
    P = scipy.linalg.solve_discrete_lyapunov(s.A.T, np.eye(2))
    fazel = 1.0 / (4 * np.trace(P) * np.linalg.norm(s.B, 2) * (np.linalg.norm(s.A, 2) + 1))
    assert rad.paper_radius == 0.0 and rad.fazel_radius == pytest.approx(fazel, rel=1e-12)
    assert any("||K|| = 0" in n for n in rad.notes)


def test_paper_radius_scalar_closed_form():
    """Scalar a = 0.5, b = 2, q = 3, r = 1, psi = 0.5, K = 0.1: c = a - b K = 0.3,
    J = psi (q + r K^2) / (1 - c^2); Fazel radius q psi / (4 J |b| (|c| + 1)) = 0.0467 < |K|,
    so the printed min(., |K|) equals it. At K = 0.01 the |K| term is the smaller one."""
    s = LQRSystem([[0.5]], [[2.0]], [[3.0]], [[1.0]], [[0.5]])
    for K, expect_k_term in ((0.1, False), (0.01, True)):
        c = 0.5 - 2 * K
        J = 0.5 * (3 + K**2) / (1 - c**2)
        fazel = 3 * 0.5 / (4 * J * 2 * (abs(c) + 1))
        rad = step_radii(s, [[K]])
        assert rad.fazel_radius == pytest.approx(fazel, rel=1e-12)
        assert rad.paper_radius == pytest.approx(K if expect_k_term else fazel, rel=1e-12)
        assert (K < fazel) == expect_k_term


def test_step_radii_singular_Q_reports_nan():
    s = LQRSystem([[0.5, 0.1], [0.0, 0.3]], [[1.0], [0.5]], Q=np.diag([1.0, 0.0]))
    rad = step_radii(s, np.zeros((1, 2)))
    assert math.isnan(rad.paper_radius) and math.isnan(rad.fazel_radius)
    assert rad.small_gain_radius > 0 and any("sigma_min(Q) = 0" in n for n in rad.notes)
    assert rad.to_dict()["paper_radius"] is None


def test_step_radii_without_the_real_radius_keeps_every_other_radius():
    """``real=False`` skips only Qiu's estimate: every other radius is the same number."""
    s = similar_systems(4, 2, 1, spread=0.25, rng=7)[0]
    K = np.zeros((2, 4))
    V = -lqr.evaluate(s, K).gradient
    full, lean = step_radii(s, K, direction=V), step_radii(s, K, direction=V, real=False)
    assert full.real_stability_radius > 0 and math.isnan(lean.real_stability_radius)
    for name in ("rho", "paper_radius", "fazel_radius", "small_gain_radius", "hinf_lower", "hinf_upper",
                 "directional_radius", "direction_norm"):
        assert getattr(lean, name) == getattr(full, name), name
    assert any("real stability radius not computed" in n for n in lean.notes)
    assert math.isnan(lean.conservativeness["small_gain_over_real"])


def test_step_radii_not_stabilizing_is_a_status():
    s = LQRSystem([[3.0]], [[4.0]])
    rad = step_radii(s, [[0.0]])
    assert rad.status == "not-stabilizing" and rad.rho == pytest.approx(3.0)


def test_step_radii_direction_shape_error():
    s = LQRSystem([[0.5]], [[1.0]])
    with pytest.raises(ValueError, match="direction V has shape"):
        step_radii(s, [[0.0]], direction=np.zeros((2, 2)))


def test_safe_step_sizes_are_safe():
    rng = np.random.default_rng(8)
    A0 = np.array([[0.9, 0.3], [-0.2, 0.8]])
    S = SystemSet([LQRSystem(A0 + 0.05 * rng.standard_normal((2, 2)), [[1.0], [0.5]]) for _ in range(3)])
    K = np.array([[0.2, 0.1]])
    rec = safe_step_sizes(S, K)
    assert 0 < rec.r < rec.r_max and 0 < rec.eta < rec.eta_max and 0 < rec.alpha < rec.alpha_max
    for s in S:
        cl = lqr.evaluate(s, K)
        for _ in range(100):
            U = rng.standard_normal(K.shape)
            U *= rec.r / np.linalg.norm(U)
            assert lqr.is_stabilizing(s, K + U)
            assert lqr.is_stabilizing(s, K + U - rec.eta * lqr.gradient(s, K + U))
        assert lqr.is_stabilizing(s, K - rec.eta * cl.gradient)
    gL = maml.meta_gradient(S, K, rec.eta_used_for_alpha)
    assert all(lqr.is_stabilizing(s, K - rec.alpha * gL) for s in S)
    # alpha_max is exact: at it one system sits on the unit circle
    assert max(lqr.spectral_radius(s, K - rec.alpha_max * gL) for s in S) == pytest.approx(1.0, abs=1e-8)
    # so is the limit along the inner steps: eta_max_at_K = min_i t*_i along -grad J_i(K)
    at_limit = max(lqr.spectral_radius(s, K - rec.eta_max_at_K * lqr.gradient(s, K)) for s in S)
    assert at_limit == pytest.approx(1.0, abs=1e-8)
    assert rec.eta_max == min(rec.eta_max_at_K, rec.eta_max_perturbed)
    # the default r is half the certified small-gain limit min_i 1 / ||(zI - A_K)^-1 B||_inf;
    # a dense frequency grid (numpy) gives 1 / max_grid sigma_max >= 1 / ||G||_inf >= r_max,
    # and the grid on 20001 points is within 1e-4 of the peak here
    assert rec.r == pytest.approx(0.5 * rec.r_max, rel=1e-15)
    thetas = np.linspace(0, np.pi, 20001)
    grid = []
    for s in S:
        A_K = s.A - s.B @ K
        G = np.linalg.solve(np.exp(1j * thetas)[:, None, None] * np.eye(2) - A_K, s.B)
        grid.append(1 / np.linalg.norm(G, 2, axis=(1, 2)).max())
    assert min(grid) * (1 - 1e-4) <= rec.r_max <= min(grid)


def test_safe_step_sizes_not_stabilizing():
    S = SystemSet([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[0.5]], [[1.0]])])
    rec = safe_step_sizes(S, [[0.0]])
    assert rec.eta is None and rec.alpha is None and "not stabilizing" in rec.why


def test_small_gain_worst_case_is_real_when_the_peak_is_at_a_real_frequency():
    """A_K = diag(0.9, 0.5): the peak is at theta = 0, G(1) is real, so the worst Delta is real
    and the small-gain radius equals the real stability radius (exactly tight for real Delta)."""
    A, B = np.diag([0.9, 0.5]), np.array([[1.0], [1.0]])
    h = hinf_norm(A, B)
    assert h.theta_peak == 0.0
    U, sv, Vh = np.linalg.svd(np.linalg.solve(np.eye(2) - A, B))
    worst = -np.outer(Vh[0], U[:, 0]) / sv[0]
    assert np.isrealobj(worst)
    assert _rho(A - B @ worst) == pytest.approx(1.0, abs=1e-12)
    assert _rho(A - B @ (1.001 * worst)) > 1
    rR, _ = real_stability_radius(A, B)
    assert rR == pytest.approx(1 / h.lower, rel=1e-9)


@pytest.mark.parametrize(
    "d,k,sign,seed", [(6, 3, 1.0, 0), (6, 3, -1.0, 1), (20, 10, 1.0, 2), (20, 10, -1.0, 3)]
)
def test_real_stability_radius_equals_small_gain_radius_at_a_real_peak(d, k, sign, seed):
    """Independent reference: symmetric ``A = Q diag(lambda) Q^T`` with all ``lambda`` of one sign.

    ``G(e^{i theta})^* G(e^{i theta}) = B^T Q diag(1 / |e^{i theta} - lambda|^2) Q^T B`` decreases
    (Loewner order) in ``theta`` for ``lambda > 0`` (increases for ``lambda < 0``), so the
    H-infinity peak is at ``theta = 0`` (``pi``) where ``G`` is real; there ``mu_R = sigma_1``
    and ``r_R = 1 / ||G||_inf`` exactly (``mu_R <= sigma_1`` everywhere). The real ``Delta``
    from the peak's singular vectors puts an eigenvalue on the unit circle (plugged back)."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    A = sign * (Q * rng.uniform(0.3, 0.97, d)) @ Q.T
    B = rng.standard_normal((d, k))
    h = hinf_norm(A, B)
    peak = 0.0 if sign > 0 else math.pi
    assert h.theta_peak == pytest.approx(peak, abs=1e-6)
    rR, theta = real_stability_radius(A, B)
    assert theta == pytest.approx(peak, abs=1e-6)
    assert rR == pytest.approx(1 / h.lower, rel=1e-10)
    G = np.linalg.solve(np.exp(1j * peak) * np.eye(d) - A, B).real
    U, sv, Vh = np.linalg.svd(G)
    worst = -np.outer(Vh[0], U[:, 0]) / sv[0]  # real, norm 1/sigma_1, (I + G worst) u_1 = 0
    assert np.linalg.norm(worst, 2) == pytest.approx(rR, rel=1e-10)
    assert _rho(A - B @ worst) == pytest.approx(1.0, abs=1e-9)


def _mu_reference(M):
    """Qiu et al.'s formula evaluated independently: scipy's bounded Brent search on log gamma."""
    import scipy.optimize

    Re, Im = M.real, M.imag

    def s2(lg):
        g = math.exp(lg)
        return np.linalg.svd(np.block([[Re, -g * Im], [Im / g, Re]]), compute_uv=False)[1]

    res = scipy.optimize.minimize_scalar(s2, bounds=(math.log(1e-8), 0.0), method="bounded",
                                         options={"xatol": 1e-11})
    return min(res.fun, s2(0.0))


#: (4, 2)...(6, 4) use the zoom refinement, (5, 5) and (7, 5) golden section (``ZOOM_MAX_SIZE``).
@pytest.mark.parametrize("d,k,seed", [(4, 2, 3), (5, 3, 1), (3, 3, 1), (6, 4, 1), (5, 5, 1), (7, 5, 2)])
def test_real_stability_radius_matches_brute_force_dense_grid(d, k, seed):
    """Independent reference for a complex (interior) peak: ``mu_R`` by scipy's Brent search on
    a dense grid of 1201 frequencies, then Brent in ``theta`` around the best grid point. The
    vectorized sweep (pruning, Gram eigenvalues, warm-started refinement) must find the same
    supremum to 1e-8 relative."""
    import scipy.optimize

    A, B = _stable_pair(np.random.default_rng(seed), d, k, rho=0.95)
    mu = lambda t: _mu_reference(np.linalg.solve(np.exp(1j * t) * np.eye(d) - A, B))  # noqa: E731
    ts = np.linspace(0, math.pi, 1201)
    vals = np.array([mu(t) for t in ts])
    j = int(np.argmax(vals))
    h = ts[1] - ts[0]
    bounds = (max(0, ts[j] - h), min(math.pi, ts[j] + h))
    res = scipy.optimize.minimize_scalar(
        lambda t: -mu(t), bounds=bounds, method="bounded", options={"xatol": 1e-10}
    )
    ref = max(vals[j], -res.fun)
    rR, theta = real_stability_radius(A, B)
    assert 0.05 < theta < math.pi - 0.05  # a genuinely complex peak (not the real-frequency case)
    assert 1 / rR == pytest.approx(ref, rel=1e-8)
    assert rR <= 1 / vals.max() * (1 + 1e-12)  # never below what the dense grid attains


@pytest.mark.parametrize("d,k,seed", [(8, 4, 0), (12, 6, 1), (20, 10, 2), (24, 12, 3)])
def test_directional_bracket_contains_the_exact_kronecker_radius(d, k, seed):
    """The certified stepping used above KRONECKER_MAX_D against the exact Kronecker method (both
    along -grad J and along a random direction): lo <= t* <= hi, hi / lo - 1 <= DIRECTIONAL_RTOL,
    and plugged back, rho(A - lo W) < 1 <= rho(A - hi W)."""
    from lqr_meta_analysis.certify import _radii
    from lqr_meta_analysis.generate import similar_systems

    assert d <= _radii.KRONECKER_MAX_D
    rng = np.random.default_rng(seed)
    s = similar_systems(d, k, 1, rng=seed)[0]
    cl = lqr.evaluate(s, np.zeros((k, d)))
    for V in (-cl.gradient, rng.standard_normal((k, d))):
        W = s.B @ V
        exact = directional_radius(cl.A_K, W)
        lo, hi = _radii.directional_bracket(cl.A_K, W)
        assert lo <= exact * (1 + 1e-9) and exact <= hi * (1 + 1e-9)
        assert hi / lo - 1 <= _radii.DIRECTIONAL_RTOL * (1 + 1e-6)
        assert _rho(cl.A_K - lo * W) < 1 <= _rho(cl.A_K - hi * W)


def test_directional_radius_above_the_kronecker_size_is_the_certified_lower_end(monkeypatch):
    """At d = 30 directional_radius steps (no d^4 Kronecker matrix); forcing the Kronecker method
    on the same ray gives t* within DIRECTIONAL_RTOL above the returned value."""
    from lqr_meta_analysis.certify import _radii
    from lqr_meta_analysis.generate import similar_systems

    d, k = 30, 15
    s = similar_systems(d, k, 1, rng=7)[0]
    cl = lqr.evaluate(s, np.zeros((k, d)))
    W = s.B @ (-cl.gradient)
    t = directional_radius(cl.A_K, W)
    monkeypatch.setattr(_radii, "KRONECKER_MAX_D", 100)
    exact = directional_radius(cl.A_K, W)
    assert t <= exact * (1 + 1e-9)
    assert exact <= t * (1 + _radii.DIRECTIONAL_RTOL) * (1 + 1e-9)


def test_directional_bracket_closed_forms():
    from lqr_meta_analysis.certify._radii import directional_bracket

    A = np.diag([0.5, 0.2])
    assert directional_bracket(A, np.zeros((2, 2))) == (math.inf, math.inf)
    lo, hi = directional_bracket(A, np.diag([0.0, 1.0]))  # 0.2 - t reaches -1 at t = 1.2
    assert lo <= 1.2 <= hi and hi / lo - 1 <= 2e-7


def test_real_stability_radius_matches_a_dense_grid_at_moderate_size():
    """(d, k) = (16, 8), golden-section refinement and the pruned sweep, against an independent
    evaluation: mu_R by the SVD-based :func:`mu_real` on 300 frequencies plus the eigenvalue
    angles, then scipy's Brent search in theta around the best one."""
    import scipy.optimize

    from lqr_meta_analysis.certify._radii import mu_real

    d, k = 16, 8
    A, B = _stable_pair(np.random.default_rng(11), d, k, rho=0.95)
    mu = lambda t: mu_real(np.linalg.solve(np.exp(1j * t) * np.eye(d) - A, B))  # noqa: E731
    ts = np.unique(np.concatenate([np.linspace(0, math.pi, 300), np.abs(np.angle(np.linalg.eigvals(A)))]))
    vals = np.array([mu(t) for t in ts])
    j = int(np.argmax(vals))
    h = math.pi / 299
    bounds = (max(0, ts[j] - h), min(math.pi, ts[j] + h))
    res = scipy.optimize.minimize_scalar(lambda t: -mu(t), bounds=bounds, method="bounded",
                                         options={"xatol": 1e-10})
    ref = max(vals[j], -res.fun)
    rR, _ = real_stability_radius(A, B)
    assert 1 / rR == pytest.approx(ref, rel=1e-7)
    assert rR <= 1 / vals.max() * (1 + 1e-9)


def test_step_radii_notes_an_open_directional_bracket():
    """A nilpotent direction at d = 30 (A - t W keeps the eigenvalues 0.5, never destabilizes):
    the stepping cannot prove t* = inf; the radius reported is a certified lower bound (plugged
    back: stable there) and the notes say the bracket is open."""
    d = 30
    s = LQRSystem(0.5 * np.eye(d), np.eye(d))
    V = np.diag(np.ones(d - 1), 1)
    r = step_radii(s, np.zeros((d, d)), direction=V)
    assert 0 < r.directional_radius < math.inf
    assert _rho(s.A - r.directional_radius * V) < 1
    assert any("did not close the bracket" in n for n in r.notes)
