"""Tests of the batched simulator and the batched exact oracles (lqr_meta_analysis.tasks.simulator)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from lqr_meta_analysis import lqr
from lqr_meta_analysis.errors import ShapeError
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks._lqr_kernels import HAVE_NUMBA
from lqr_meta_analysis.tasks.simulator import ergodic_costs, expected_costs, rollout_costs

#: Number of standard deviations of a CLT bound (two-sided p ~ 6e-7 per test).
Z_SIGMA = 5.0


def _system_2x2() -> LQRSystem:
    # non-identity Psi, Sigma0, Q, R exercise the whitening of the kernel
    A = np.array([[0.6, 0.3], [-0.2, 0.7]])
    B = np.array([[1.0, 0.2], [0.0, 0.5]])
    Q = np.array([[2.0, 0.3], [0.3, 1.0]])
    R = np.array([[1.0, 0.1], [0.1, 0.5]])
    Psi = np.array([[0.5, 0.2], [0.2, 0.8]])
    Sigma0 = np.array([[1.5, -0.3], [-0.3, 0.7]])
    return LQRSystem(A, B, Q, R, Psi, Sigma0, name="two")


def exact_rollout_variance(
    system: LQRSystem, K: np.ndarray, horizon: int, weights: np.ndarray | None = None
) -> float:
    """Exact variance of ``sum_{t=1}^l w_t x_t^T Q_K x_t`` for the Gaussian trajectory
    (default ``w_t = 1/l``: the rollout cost).

    ``X = (x_1, ..., x_l) ~ N(0, C)`` with blocks ``Cov(x_u, x_t) = A_K^{u-t} S_t`` (``u >= t``),
    ``S_t = A_K S_{t-1} A_K^T + Psi``; for ``W = diag(w) (x) Q_K``, ``Var(X^T W X) = 2 Tr((W C)^2)``.
    """
    d = system.d
    A_K = system.A - system.B @ K
    Q_K = system.Q + K.T @ system.R @ K
    S, covs = system.Sigma0, []
    for _ in range(horizon):
        S = A_K @ S @ A_K.T + system.Psi
        covs.append(S)
    C = np.zeros((horizon * d, horizon * d))
    for t in range(horizon):
        P = covs[t]
        for u in range(t, horizon):
            C[u * d : (u + 1) * d, t * d : (t + 1) * d] = P
            C[t * d : (t + 1) * d, u * d : (u + 1) * d] = P.T
            P = A_K @ P
    w = np.full(horizon, 1.0 / horizon) if weights is None else np.asarray(weights, dtype=float)
    W = np.kron(np.diag(w), Q_K)
    WC = W @ C
    return 2.0 * float(np.trace(WC @ WC))


@pytest.mark.parametrize("backend", ["numba", "numpy"] if HAVE_NUMBA else ["numpy"])
def test_rollout_mean_matches_expected_rollout_cost(backend: str) -> None:
    """Mean of N rollout costs vs the exact mean ``expected_rollout_cost``.

    Variance bound: the exact variance ``v`` of one rollout cost (``exact_rollout_variance``);
    N = 40000 rollouts give a standard error ``sqrt(v / N)`` and we allow ``Z_SIGMA`` of it.
    """
    s = _system_2x2()
    K = np.array([[0.1, 0.2], [-0.1, 0.3]])
    horizon, N = 30, 40000
    out = rollout_costs(s, np.broadcast_to(K, (N, 2, 2)), horizon=horizon, rng=123, backend=backend)
    mean = lqr.expected_rollout_cost(s, K, horizon)
    se = np.sqrt(exact_rollout_variance(s, K, horizon) / N)
    assert not out.diverged.any()
    assert abs(out.costs.mean() - mean) < Z_SIGMA * se
    # the sample variance agrees with the exact one (a wrong covariance of w or x0 fails this)
    assert abs(out.costs.var() / exact_rollout_variance(s, K, horizon) - 1) < 0.05


def _exact_stage_costs(system: LQRSystem, K: np.ndarray, horizon: int) -> np.ndarray:
    """``E g_t = Tr(Q_K S_t)``, ``t = 1..l``, by the plain covariance recursion from ``Sigma0``."""
    A_K = system.A - system.B @ K
    Q_K = system.Q + K.T @ system.R @ K
    S, out = system.Sigma0, []
    for _ in range(horizon):
        S = A_K @ S @ A_K.T + system.Psi
        out.append(float(np.trace(Q_K @ S)))
    return np.array(out)


def test_expected_late_costs_are_the_second_half_mean() -> None:
    """``late_costs`` of the exact oracle is ``mean_{t > l//2} E g_t`` (odd and even horizons;
    a window off by one step differs by ~1e-2 relative here since Sigma0 is far from Sigma_K)."""
    s = _system_2x2().replace(Sigma0=10 * np.eye(2))
    K = np.array([[[0.1, 0.2], [-0.1, 0.3]], [[0.3, 0.0], [0.0, 0.2]]])
    for horizon in (9, 10):
        e = expected_costs(s, K, horizon=horizon)
        for m in range(2):
            g = _exact_stage_costs(s, K[m], horizon)
            assert e.costs[m] == pytest.approx(g.mean(), rel=1e-12)
            assert e.late_costs[m] == pytest.approx(g[horizon // 2 :].mean(), rel=1e-12)
            assert abs(g[horizon // 2 - 1 :].mean() / g[horizon // 2 :].mean() - 1) > 1e-3


@pytest.mark.parametrize("backend", ["numba", "numpy"] if HAVE_NUMBA else ["numpy"])
def test_rollout_late_costs_mean_matches_exact_second_half(backend: str) -> None:
    """Mean of ``late_costs`` over N = 40000 rollouts vs ``mean_{t > l//2} E g_t``; standard
    error from the exact variance of the second-half mean (``exact_rollout_variance`` with
    weights ``1/(l - l//2)`` on ``t > l//2``), Z_SIGMA of it allowed. Short horizon l = 7 from
    Sigma0 = 10 I, so the window matters (the off-by-one window is many standard errors away)."""
    s = _system_2x2().replace(Sigma0=10 * np.eye(2))
    K = np.array([[0.1, 0.2], [-0.1, 0.3]])
    horizon, N = 7, 40000
    half = horizon // 2
    out = rollout_costs(s, np.broadcast_to(K, (N, 2, 2)), horizon=horizon, rng=321, backend=backend)
    g = _exact_stage_costs(s, K, horizon)
    w = np.where(np.arange(1, horizon + 1) > half, 1.0 / (horizon - half), 0.0)
    se = np.sqrt(exact_rollout_variance(s, K, horizon, weights=w) / N)
    assert abs(out.late_costs.mean() - g[half:].mean()) < Z_SIGMA * se
    assert abs(g[half - 1 :].mean() - g[half:].mean()) > 2 * Z_SIGMA * se


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_numba_and_numpy_backends_agree_to_rounding() -> None:
    s = _system_2x2()
    K = np.random.default_rng(0).normal(scale=0.2, size=(500, 2, 2))
    a = rollout_costs(s, K, horizon=40, rng=7, backend="numba")
    b = rollout_costs(s, K, horizon=40, rng=7, backend="numpy")
    np.testing.assert_allclose(a.costs, b.costs, rtol=1e-11)
    np.testing.assert_allclose(a.late_costs, b.late_costs, rtol=1e-11)


def test_results_do_not_depend_on_chunk_size() -> None:
    s = _system_2x2()
    K = np.random.default_rng(1).normal(scale=0.2, size=(3000, 2, 2))
    a = rollout_costs(s, K, horizon=20, rng=5)
    b = rollout_costs(s, K, horizon=20, rng=5, chunk_size=77)
    assert np.array_equal(a.costs, b.costs)
    c = rollout_costs(s, K, horizon=20, rng=6)
    assert not np.array_equal(a.costs, c.costs)


@pytest.mark.parametrize("backend", ["numba", "numpy"] if HAVE_NUMBA else ["numpy"])
def test_divergence_is_flagged_per_rollout_without_warnings(backend: str) -> None:
    """Unstable gains stop at the bound (no overflow warning: pytest turns warnings into errors),
    and the other rollouts of the batch are exactly those of a batch without them. Both backends:
    the numpy fallback has its own divergence bookkeeping."""
    s = LQRSystem([[0.9]], [[1.0]])
    K = np.zeros((200, 1, 1))
    K[::7, 0, 0] = -2.0  # a - b K = 2.9: explodes
    out = rollout_costs(s, K, horizon=2000, rng=3, divergence_bound=1e10, backend=backend)
    assert np.array_equal(out.diverged, K[:, 0, 0] == -2.0)
    assert out.n_diverged == int(np.count_nonzero(K[:, 0, 0] == -2.0))
    assert np.all(np.isinf(out.costs[out.diverged])) and np.all(np.isinf(out.late_costs[out.diverged]))
    ref = rollout_costs(s, np.zeros((200, 1, 1)), horizon=2000, rng=3, divergence_bound=1e10, backend=backend)
    assert np.array_equal(out.costs[~out.diverged], ref.costs[~out.diverged])
    assert np.all(np.isfinite(ref.costs))


def test_memory_is_bounded_by_chunking(monkeypatch: pytest.MonkeyPatch) -> None:
    """20 000 rollouts of a 4-state system for 50 steps need 33 MB of noise in one piece; with
    ``CHUNK_BYTES`` set to 1 MiB the chunked simulator's peak stays below two noise chunks plus
    its outputs (12 times less than one piece), and its costs equal those of one piece."""
    from lqr_meta_analysis.tasks import simulator as simulate

    s = LQRSystem(0.5 * np.eye(4), np.eye(4)[:, :1])
    N, horizon = 20_000, 50
    K = np.zeros((N, 1, 4))
    whole = rollout_costs(s, K, horizon=horizon, rng=0, chunk_size=N)  # also compiles the kernels
    chunk_bytes = 2**20
    monkeypatch.setattr(simulate, "CHUNK_BYTES", chunk_bytes)
    bound = 2 * chunk_bytes + 4 * N * 8
    assert N * (horizon + 1) * 4 * 8 > 10 * bound  # one piece would break the bound
    tracemalloc.start()
    try:
        chunked = rollout_costs(s, K, horizon=horizon, rng=0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < bound
    np.testing.assert_array_equal(chunked.costs, whole.costs)


def test_expected_and_ergodic_oracles_match_lqr() -> None:
    s = _system_2x2()
    K = np.random.default_rng(2).normal(scale=0.3, size=(6, 2, 2))
    K[0] = [[5.0, 5.0], [5.0, 5.0]]  # unstable
    e = expected_costs(s, K, horizon=25)
    assert e.diverged[0] and np.isinf(e.costs[0])  # expected stage cost ~1e45 > bound
    assert lqr.expected_rollout_cost(s, K[0], 25) > 1e40
    for i in range(1, 6):
        assert e.costs[i] == pytest.approx(lqr.expected_rollout_cost(s, K[i], 25), rel=1e-12)
    g = ergodic_costs(s, K)
    assert g.diverged[0] and np.isinf(g.costs[0])
    for i in range(1, 6):
        assert not g.diverged[i]
        assert g.costs[i] == pytest.approx(lqr.cost(s, K[i]), rel=1e-10)


def test_bad_gain_shape_is_rejected() -> None:
    with pytest.raises(ShapeError, match=r"expected \(k, d\) or \(N, k, d\)"):
        rollout_costs(_system_2x2(), np.zeros((3, 2)), horizon=5)


def test_bad_horizon_is_rejected() -> None:
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        rollout_costs(_system_2x2(), np.zeros((2, 2)), horizon=0)


def test_bad_backend_is_rejected() -> None:
    with pytest.raises(ValueError, match="backend must be"):
        rollout_costs(_system_2x2(), np.zeros((2, 2)), horizon=5, backend="cuda")


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("d", [2, 5])
def test_all_kernel_variants_are_bit_identical(d: int) -> None:
    """Parallel/serial and per-rollout/lane kernels run the same operations per rollout."""
    from lqr_meta_analysis.tasks import _lqr_kernels as _kernels
    from lqr_meta_analysis.tasks.simulator import _whiten

    rng = np.random.default_rng(d)
    A = 0.3 * rng.standard_normal((d, d))
    s = LQRSystem(A, rng.standard_normal((d, 2)), Psi=np.eye(d) + 0.1 * np.ones((d, d)))
    N = 300
    K = 0.1 * rng.standard_normal((N, 2, d))
    K[7] = 50.0  # one diverging rollout
    Z = rng.standard_normal((N, 31, d))
    w = _whiten(s)
    outs = []
    for name in _kernels.KERNELS:
        c, late, dv = np.empty(N), np.empty(N), np.empty(N, dtype=bool)
        _kernels.kernel(name)(
            np.ascontiguousarray(w.At.T),
            np.ascontiguousarray(w.Bt.T),
            w.Qt,
            w.R,
            w.L,
            K,
            w.M0,
            Z,
            np.arange(N),
            1e12,
            c,
            late,
            dv,
        )
        outs.append((c, late, dv))
    assert outs[0][2][7] and outs[0][2].sum() == 1
    for c, late, dv in outs[1:]:
        assert (
            np.array_equal(c, outs[0][0])
            and np.array_equal(late, outs[0][1])
            and np.array_equal(dv, outs[0][2])
        )
