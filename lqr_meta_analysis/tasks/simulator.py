"""Batched black-box rollouts and batched exact cost oracles (Algorithm 1's ``J_hat``).

:func:`rollout_costs` simulates ``x_{t+1} = (A - B K_m) x_t + w_t`` with ``x_0 ~ N(0, Sigma0)``
and ``w_t ~ N(0, Psi)`` for many gains ``K_m`` at once and returns, per rollout, Algorithm 1's

.. math:: \\widehat J_m = \\frac1\\ell \\sum_{t=1}^{\\ell} g_t, \\qquad
          g_t = x_t^T (Q + K_m^T R K_m) x_t,

(the cost of ``x_0`` is not counted, as in the paper and in
:func:`lqr_meta_analysis.lqr.expected_rollout_cost`, which is its exact mean).

Reproducibility: the Gaussian draws of rollout ``n`` come from block ``n // block`` whose
stream is ``SeedSequence(entropy, spawn_key=(b,))``, where ``entropy`` is drawn once from
``rng`` and the block size depends only on ``(horizon, d)``. The numbers therefore do not
depend on ``chunk_size``, the backend's thread count or the machine's core count.

Common random numbers: with ``paths`` (one integer per rollout), rollouts with the same index
see the same ``x_0`` and ``w_t`` (the noise of path ``p`` is that of rollout ``p`` without
``paths``), and only the ``max(paths) + 1`` distinct paths are drawn.

Memory: rollouts are processed in chunks whose noise buffer is at most ``CHUNK_BYTES``, so
the peak is bounded whatever the number of rollouts (besides the ``(N,)`` outputs and the
caller's ``(N, k, d)`` gains).

:func:`expected_costs` and :func:`ergodic_costs` are exact, batched oracles with the same
return type, used by :mod:`~lqr_meta_analysis.learning.estimators` to separate error sources.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ShapeError
from ..systems import LQRSystem
from . import _lqr_kernels as _kernels
from .protocol import DIVERGENCE_BOUND, RolloutCosts

__all__ = [
    "PRECISIONS",
    "rollout_costs",
    "expected_costs",
    "ergodic_costs",
    "noise_block_size",
]

#: Arithmetic of the rollout simulation (:func:`rollout_costs`).
PRECISIONS = ("float64", "float32")
#: Upper bound on the bytes of one chunk's noise buffer.
CHUNK_BYTES = 32 * 2**20
_BLOCK_NORMALS = 2**16
#: Below this many multiply-adds (N l d (d + k)) a chunk runs single-threaded.
_PARALLEL_WORK = 2**22
#: Up to this state dimension the lane kernel (SIMD across rollouts) is used.
_LANES_MAX_D = 3

_POOL: tuple[int, ThreadPoolExecutor] | None = None


def _pool() -> ThreadPoolExecutor:
    """Threads for noise generation (numpy releases the GIL while filling); recreated in a
    forked child process, whose copy of the parent's pool has no live threads."""
    global _POOL
    if _POOL is None or _POOL[0] != os.getpid():
        _POOL = (os.getpid(), ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))))
    return _POOL[1]


def _gains(system: LQRSystem, K: ArrayLike) -> NDArray[np.float64]:
    K = np.asarray(K, dtype=np.float64)
    if K.ndim == 2:
        K = K[None]
    if K.ndim != 3 or K.shape[1:] != (system.k, system.d):
        raise ShapeError(
            f"system {system.label!r}: gains have shape {K.shape}, expected (k, d) or (N, k, d) "
            f"with (k, d) = ({system.k}, {system.d})"
        )
    if not np.all(np.isfinite(K)):
        raise ShapeError(f"system {system.label!r}: gains (shape {K.shape}) contain NaN or Inf")
    return K


def _horizon(horizon: int) -> int:
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    return int(horizon)


def _paths(paths: ArrayLike, N: int) -> NDArray[np.int64]:
    index = np.asarray(paths)
    if index.shape != (N,) or (index.size and (index.dtype.kind not in "iu" or index.min() < 0)):
        raise ValueError(
            f"paths must be {N} nonnegative integers (one noise path per rollout), got an array of "
            f"shape {index.shape} and dtype {index.dtype}"
        )
    return np.ascontiguousarray(index, dtype=np.int64)


def noise_block_size(horizon: int, d: int) -> int:
    """Rollouts per noise stream (a power of two depending only on ``(horizon, d)``).

    Not in the paper: how the rollouts of Algorithm 1 draw their noise (results do not depend on the
    chunking).
    """
    per = (horizon + 1) * d
    return max(16, 2 ** math.ceil(math.log2(max(1.0, _BLOCK_NORMALS / per))))


@dataclass(frozen=True, eq=False)
class _Whitened:
    At: NDArray[np.float64]
    Bt: NDArray[np.float64]
    Qt: NDArray[np.float64]
    R: NDArray[np.float64]
    L: NDArray[np.float64]
    M0: NDArray[np.float64]


def _whiten(system: LQRSystem, dtype: type[np.floating] | np.dtype = np.float64) -> _Whitened:
    """Whitened matrices (computed in float64, then stored in ``dtype``)."""
    # Psi is a validated float64 array (LQRSystem), so its Cholesky factor is float64
    L = cast("NDArray[np.float64]", np.linalg.cholesky(system.Psi))
    L0 = np.linalg.cholesky(system.Sigma0)
    Linv = np.linalg.inv(L)

    def c(X: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.ascontiguousarray(X, dtype=dtype)

    return _Whitened(
        At=c(Linv @ system.A @ L),
        Bt=c(Linv @ system.B),
        Qt=c(L.T @ system.Q @ L),
        R=c(system.R),
        L=c(L),
        M0=c(Linv @ L0),
    )


def _fill_noise(Z: NDArray[np.float64], first: int, block: int, entropy: list[int]) -> None:
    """Fill ``Z`` (rollouts ``first .. first + len(Z)``) from the per-block streams."""
    n = Z.shape[0]
    b0 = first // block

    def job(b: int) -> None:
        lo = max(b * block, first) - first
        hi = min((b + 1) * block, first + n) - first
        gen = np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy, spawn_key=(b,))))
        skip = first + lo - b * block  # only nonzero if a chunk starts inside a block
        if skip:
            gen.standard_normal((skip,) + Z.shape[1:], dtype=Z.dtype)
        gen.standard_normal(out=Z[lo:hi], dtype=Z.dtype)

    blocks = range(b0, (first + n - 1) // block + 1)
    if len(blocks) == 1 or Z.size < 2**19:
        for b in blocks:
            job(b)
    else:
        list(_pool().map(job, blocks))


def _simulate_numpy(w: _Whitened, Kt, Z, bound, costs, late, diverged) -> None:
    """Vectorized over rollouts, a Python loop over time steps only (fallback backend)."""
    N, _, d = Kt.shape
    l = Z.shape[1] - 1
    half = l // 2
    F = w.At[None] - np.matmul(w.Bt[None], Kt)
    G = w.Qt[None] + np.matmul(Kt.transpose(0, 2, 1), np.matmul(w.R[None], Kt))
    y = Z[:, 0] @ w.M0.T
    y = np.einsum("nij,nj->ni", F, y) + Z[:, 1]
    total = np.zeros(N)
    second = np.zeros(N)
    bad = np.zeros(N, dtype=bool)
    for t in range(1, l + 1):
        g = np.einsum("ni,nij,nj->n", y, G, y)
        newly = ~(g <= bound) & ~bad
        bad |= newly
        g[bad] = 0.0
        y[bad] = 0.0
        total += g
        if t > half:
            second += g
        if t < l:
            y = np.einsum("nij,nj->ni", F, y) + Z[:, t + 1]
    costs[:] = np.where(bad, np.inf, total / l)
    late[:] = np.where(bad, np.inf, second / (l - half))
    diverged[:] = bad


def rollout_costs(
    system: LQRSystem,
    K: ArrayLike,
    *,
    horizon: int,
    rng: np.random.Generator | int | None = None,
    divergence_bound: float = DIVERGENCE_BOUND,
    chunk_size: int | None = None,
    backend: str = "auto",
    paths: ArrayLike | None = None,
    precision: str = "float64",
) -> RolloutCosts:
    """Simulate one rollout per gain and return Algorithm 1's empirical costs.

    Parameters
    ----------
    system : LQRSystem
    K : array_like, shape (k, d) or (N, k, d)
        Gains (``u = -K x``), one rollout each.
    horizon : int
        Roll-out length ``l``; the cost averages ``g_1 .. g_l``.
    rng : Generator, int or None
        Source of the noise (see the module docstring for the stream layout).
    divergence_bound : float, optional
        A rollout stops and is flagged as diverged once ``g_t > divergence_bound``.
    chunk_size : int, optional
        Rollouts per chunk (default: as many as fit in ``CHUNK_BYTES`` of noise). Does not
        change the results.
    backend : {"auto", "numba", "numpy"}
        ``auto`` uses the compiled kernel when numba is installed.
    paths : array_like of int, shape (N,), optional
        Common random numbers: rollout ``n`` uses noise path ``paths[n]`` (module docstring);
        the ``(max(paths) + 1, horizon + 1, d)`` noise of all paths is held at once.
    precision : {"float64", "float32"}
        Arithmetic of the simulation (noise, states, matrix-vector products); stage costs are
        summed in float64 either way. float32 draws its normals from the float32 ziggurat, a
        different stream than float64's.

    Returns
    -------
    RolloutCosts

    References
    ----------
    Algorithm 1 (Gradient Estimation), the ``Simulate ... for l steps`` line.

    Examples
    --------
    >>> from lqr_meta_analysis.lqr import expected_rollout_cost
    >>> s = LQRSystem([[0.5]], [[1.0]])
    >>> out = rollout_costs(s, np.zeros((4000, 1, 1)), horizon=20, rng=0)
    >>> bool(abs(out.costs.mean() - expected_rollout_cost(s, [[0.0]], 20)) < 0.1)
    True
    """
    rng = np.random.default_rng(rng)
    l = _horizon(horizon)
    K = _gains(system, K)
    N, k, d = K.shape
    bound = float(divergence_bound)
    if backend == "auto":
        backend = "numba" if _kernels.HAVE_NUMBA else "numpy"
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" and not _kernels.HAVE_NUMBA:
        raise ValueError("backend 'numba' requested but numba is not installed")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(map(repr, PRECISIONS))}, got {precision!r}")
    dtype = np.dtype(precision)
    entropy = [int(x) for x in rng.integers(0, 2**63, size=4, dtype=np.int64)]
    block = noise_block_size(l, d)
    if chunk_size is None:
        chunk = max(block, (CHUNK_BYTES // ((l + 1) * d * 8)) // block * block)
        if backend == "numpy":
            chunk = max(block, chunk // 4 // block * block)
    else:
        chunk = int(chunk_size)
        if chunk < 1:
            raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    w = _whiten(system, dtype)
    costs = np.empty(N)
    late = np.empty(N)
    diverged = np.empty(N, dtype=bool)
    if paths is None:
        Zbuf = np.empty((min(chunk, N), l + 1, d), dtype)
        index = np.arange(min(chunk, N), dtype=np.int64)
    else:
        index = _paths(paths, N)
        Zbuf = np.empty((int(index.max(initial=-1)) + 1, l + 1, d), dtype)
        _fill_noise(Zbuf, 0, block, entropy)
    for lo in range(0, N, chunk):
        hi = min(lo + chunk, N)
        if paths is None:
            Z = Zbuf[: hi - lo]
            _fill_noise(Z, lo, block, entropy)
            idx = index[: hi - lo]
        else:
            Z, idx = Zbuf, index[lo:hi]
        if backend == "numba":
            parallel = (hi - lo) * l * d * (d + k) >= _PARALLEL_WORK
            name = "lanes" if d <= _LANES_MAX_D else "rollout"  # lanes: SIMD across rollouts
            kernel = _kernels.kernel(name if parallel else name + "_serial")
            kernel(
                np.ascontiguousarray(w.At.T),
                np.ascontiguousarray(w.Bt.T),
                w.Qt,
                w.R,
                w.L,
                np.ascontiguousarray(K[lo:hi], dtype=dtype),
                w.M0,
                Z,
                idx,
                bound,
                costs[lo:hi],
                late[lo:hi],
                diverged[lo:hi],
            )
        else:
            _simulate_numpy(
                w, K[lo:hi].astype(dtype) @ w.L, Z[idx], bound, costs[lo:hi], late[lo:hi], diverged[lo:hi]
            )
    return RolloutCosts(costs, diverged, late, l)


def _batched_closed_loops(system: LQRSystem, K: NDArray[np.float64]):  # type: ignore[no-untyped-def]
    A_K = system.A[None] - np.matmul(system.B[None], K)
    Q_K = system.Q[None] + np.matmul(K.transpose(0, 2, 1), np.matmul(system.R[None], K))
    return A_K, Q_K


def expected_costs(
    system: LQRSystem, K: ArrayLike, *, horizon: int, divergence_bound: float = DIVERGENCE_BOUND
) -> RolloutCosts:
    """Exact means of :func:`rollout_costs`, batched over gains (the ``expected`` oracle).

    ``E g_t = Tr(Q_K S_t)`` with ``S_0 = Sigma0``, ``S_t = A_K S_{t-1} A_K^T + Psi``; equals
    :func:`lqr_meta_analysis.lqr.expected_rollout_cost` per gain. A gain is flagged diverged
    when the expected stage cost exceeds ``divergence_bound`` (then its cost is ``inf``).

    Paper: the mean of the rollout cost estimate of Algorithm 1 (horizon ``l``).
    """
    l = _horizon(horizon)
    K = _gains(system, K)
    N = K.shape[0]
    costs = np.empty(N)
    late = np.empty(N)
    diverged = np.empty(N, dtype=bool)
    half = l // 2
    step = max(1, 2**22 // (system.d**2 * 8))
    for lo in range(0, N, step):
        A_K, Q_K = _batched_closed_loops(system, K[lo : lo + step])
        S = np.broadcast_to(system.Sigma0, A_K.shape)
        total = np.zeros(A_K.shape[0])
        second = np.zeros(A_K.shape[0])
        bad = np.zeros(A_K.shape[0], dtype=bool)
        for t in range(1, l + 1):
            S = np.matmul(np.matmul(A_K, S), A_K.transpose(0, 2, 1)) + system.Psi
            g = np.einsum("nij,nij->n", Q_K, S)
            bad |= ~(g <= divergence_bound)
            S = np.where(bad[:, None, None], 0.0, S)
            g = np.where(bad, 0.0, g)
            total += g
            if t > half:
                second += g
        hi = lo + A_K.shape[0]
        costs[lo:hi] = np.where(bad, np.inf, total / l)
        late[lo:hi] = np.where(bad, np.inf, second / (l - half))
        diverged[lo:hi] = bad
    return RolloutCosts(costs, diverged, late, l)


def ergodic_costs(system: LQRSystem, K: ArrayLike) -> RolloutCosts:
    """Exact ergodic costs ``J(K_m) = Tr((Q + K_m^T R K_m) Sigma_{K_m})`` for many gains.

    ``Sigma_K = sum_t A_K^t Psi (A_K^T)^t`` is summed by doubling
    (``S <- S + A^n S (A^n)^T``, ``A^n <- A^n A^n``) until ``A^n`` is negligible: batched over
    gains and exact to rounding. Gains with ``rho(A - B K_m) >= 1`` are flagged ``diverged``
    with cost ``inf`` (the ergodic cost is infinite there).

    Paper: ``J_i(K) = Tr((Q_i + K^T R_i K) Sigma_K)`` of Section III-A, with ``Sigma_K`` from eq.
    (xgramian).
    """
    K = _gains(system, K)
    N = K.shape[0]
    costs = np.full(N, np.inf)
    diverged = np.ones(N, dtype=bool)
    step = max(1, 2**22 // (system.d**2 * 8))
    for lo in range(0, N, step):
        A_K, Q_K = _batched_closed_loops(system, K[lo : lo + step])
        rho = np.max(np.abs(np.linalg.eigvals(A_K)), axis=-1)
        ok = rho < 1.0
        idx = np.flatnonzero(ok)
        if idx.size:
            An = A_K[idx]
            S = np.broadcast_to(system.Psi, An.shape).copy()
            for _ in range(64):
                S = S + np.matmul(np.matmul(An, S), An.transpose(0, 2, 1))
                An = np.matmul(An, An)
                if np.max(np.abs(An)) < 1e-18:
                    break
            costs[lo + idx] = np.einsum("nij,nij->n", Q_K[idx], S)
        diverged[lo : lo + A_K.shape[0]] = ~ok
    return RolloutCosts(costs, diverged, costs.copy(), None)
