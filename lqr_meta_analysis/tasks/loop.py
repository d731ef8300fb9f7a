"""The Python-level rollout loop: a user's step function ``x_next = step(x, u)`` closed with ``u = -K x``.

Vectorized over rollouts (arrays of shape ``(N, d)``); the per-rollout policy and stage cost are the
small compiled kernels of :mod:`~lqr_meta_analysis.tasks._loop_kernels`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ShapeError
from ._loop_kernels import linear_policy, quadratic_rows
from .protocol import DIVERGENCE_BOUND, RngLike, RolloutCosts, Trajectories, check_horizon

__all__ = [
    "StepFunction",
    "CostFunction",
    "closed_loop_costs",
    "closed_loop_trajectories",
    "quadratic_cost",
]

#: ``step(x, u) -> x_next`` and ``cost(x, u) -> g`` on arrays of shape ``(N, d)``, ``(N, k)``.
StepFunction = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]


CostFunction = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]


def _closed_loop(
    step: StepFunction,
    cost: CostFunction,
    x0: NDArray[np.float64],
    K: NDArray[np.float64],
    *,
    horizon: int,
    divergence_bound: float,
    input_noise: float,
    rng: RngLike,
    record: bool,
) -> RolloutCosts | Trajectories:
    l = check_horizon(horizon)
    N, k, d = K.shape
    if np.shape(x0) != (N, d):
        raise ShapeError(f"initial states have shape {np.shape(x0)}, expected (N, d) = ({N}, {d})")
    gen = np.random.default_rng(rng) if input_noise else None
    half = l // 2
    total = np.zeros(N)
    second = np.zeros(N)
    bad = np.zeros(N, dtype=bool)
    X = np.empty((N, l + 1, d))
    U = np.empty((N, l, k))
    G = np.empty((N, l))
    x = np.array(x0, dtype=np.float64)
    bound = float(divergence_bound)
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(l + 1):
            u = linear_policy(K, x)
            if gen is not None and t < l:
                u = u + input_noise * gen.standard_normal((N, k))
            if record:
                X[:, t] = x
                if t == l:
                    break
                U[:, t] = u
                G[:, t] = np.asarray(cost(x, u), dtype=np.float64).reshape(N)
            elif t >= 1:
                g = np.asarray(cost(x, u), dtype=np.float64).reshape(N)
                ok = g <= bound
                if not ok.all():  # rare: newly diverged rollouts are frozen at x = 0
                    bad |= ~ok
                    x = np.where(bad[:, None], 0.0, x)
                    g = np.where(bad, 0.0, g)
                total += g
                if t > half:
                    second += g
            if t < l:
                x = np.asarray(step(x, u), dtype=np.float64)
                if x.shape != (N, d):
                    raise ShapeError(f"step function returned shape {x.shape}, expected (N, d) = ({N}, {d})")
                if not record and bad.any():
                    x = np.where(bad[:, None], 0.0, x)
    if record:
        return Trajectories(X, U, G)
    return RolloutCosts(np.where(bad, np.inf, total / l), bad, np.where(bad, np.inf, second / (l - half)), l)


def closed_loop_costs(
    step: StepFunction,
    cost: CostFunction,
    x0: NDArray[np.float64],
    K: NDArray[np.float64],
    *,
    horizon: int,
    divergence_bound: float = DIVERGENCE_BOUND,
) -> RolloutCosts:
    """Algorithm 1's rollout costs of ``u_t = -K[n] x_t`` through a step function, vectorized over rollouts.

    Parameters
    ----------
    step : callable
        ``step(x, u) -> x_next`` on arrays of shape ``(N, d)``, ``(N, k)`` (process noise is
        the step function's own: it closes over its generator).
    cost : callable
        ``cost(x, u) -> g``, shape ``(N,)``.
    x0 : ndarray, shape (N, d)
    K : ndarray, shape (N, k, d)
    horizon : int
        ``l``: ``costs`` averages ``g_1 .. g_l`` (``g_t = cost(x_t, u_t)``), ``late_costs``
        ``g_t`` for ``t > l // 2``, as :func:`lqr_meta_analysis.simulate.rollout_costs`.
    divergence_bound : float
        A rollout whose stage cost exceeds it (or is not finite) is flagged diverged, its cost
        is ``inf`` and its state is frozen at ``x = 0`` from then on.
    """
    out = _closed_loop(
        step,
        cost,
        x0,
        K,
        horizon=horizon,
        divergence_bound=divergence_bound,
        input_noise=0.0,
        rng=None,
        record=False,
    )
    return cast("RolloutCosts", out)


def closed_loop_trajectories(
    step: StepFunction,
    cost: CostFunction,
    x0: NDArray[np.float64],
    K: NDArray[np.float64],
    *,
    horizon: int,
    input_noise: float = 0.0,
    rng: RngLike = None,
) -> Trajectories:
    """The :class:`Trajectories` of ``u_t = -K[n] x_t + input_noise e_t`` (``e_t ~ N(0, I)`` from
    ``rng``, drawn before the step at each ``t``) through a step function (see
    :func:`closed_loop_costs`); no divergence stop."""
    out = _closed_loop(
        step,
        cost,
        x0,
        K,
        horizon=horizon,
        divergence_bound=np.inf,
        input_noise=float(input_noise),
        rng=rng,
        record=True,
    )
    return cast("Trajectories", out)


def quadratic_cost(Q: ArrayLike, R: ArrayLike) -> CostFunction:
    """The stage cost ``g(x, u) = x^T Q x + u^T R u``, row-wise on ``(N, d)``, ``(N, k)`` arrays."""
    Qm = np.ascontiguousarray(Q, dtype=np.float64)
    Rm = np.ascontiguousarray(R, dtype=np.float64)

    def cost(x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        return quadratic_rows(x, Qm, u, Rm)

    return cost
