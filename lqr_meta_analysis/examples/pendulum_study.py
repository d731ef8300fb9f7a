"""The pendulum study: meta-learn a balancing gain from ``env.step`` rollouts and check it.

Computations behind ``experiments/fig_pendulum.py`` (which only orchestrates and plots), on
the family of :mod:`lqr_meta_analysis.examples.pendulum`:

1. :func:`initial_gain_from_rollouts`: the cheapest (by simulated cost) gain of a coarse grid
   under which every simulated rollout of every training pendulum stays balanced
   (:func:`simulate_policy`): a model-free stabilizing ``K_0``, which Algorithm 3 needs.
2. :func:`train_iterates`: Algorithm 3 on the Gymnasium tasks (rollouts only), keeping every
   iterate (the loop of :func:`lqr_meta_analysis.learning.trainer.train`, same seeding, so the same
   final gain; tested).
3. :func:`linearized_ratios`: each iterate's exact ergodic cost on the linearized models
   relative to the per-task LQR optimum (``J_i(K) / J_i^*``), for the training and held-out
   pendulums: the check "by the linearized models" (Schur stability and cost).
4. :func:`simulate_policy`: the check "by simulation": long rollouts of ``u = -K x`` on the
   Gymnasium pendulum (no excitation), a pendulum counting as balanced when every rollout
   keeps ``|theta| < FALL_ANGLE`` throughout *and* it settles (:data:`SETTLE_RMS`,
   :data:`SETTLE_CLIP`: a gain whose linearized loop is unstable can keep the angle small in a
   chattering limit cycle at the torque limit); with the mean cost, the largest angle and the
   fraction of steps where the torque ``|K x|`` exceeds the limit (clipped).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import lqr
from ..learning.trainer import TrainConfig, TrainState, initial_gain, iteration_rng, meta_step
from ..tasks.task_set import TaskSet, as_task_set
from . import pendulum as pd

__all__ = [
    "FALL_ANGLE",
    "INITIAL_GRID",
    "initial_gain_from_rollouts",
    "linearized_ratios",
    "simulate_policy",
    "theta_samples",
    "train_iterates",
]

#: A rollout whose |theta| reaches this (rad) has fallen.
FALL_ANGLE = 0.5
#: A pendulum has settled when, over the last quarter of the rollouts, the RMS angle is below
#: SETTLE_RMS (rad; the noise alone keeps it near 0.01 under LQR) and at most SETTLE_CLIP of the
#: steps saturate the torque (a chattering limit cycle at the torque limit is not balance).
SETTLE_RMS = 0.05
SETTLE_CLIP = 0.01
#: Candidate initial gains [K_theta, K_thetadot].
INITIAL_GRID = tuple((a, b) for a in (2.5, 5.0, 10.0, 20.0) for b in (0.5, 1.0, 2.0, 4.0))


def simulate_policy(
    task: Any, K: ArrayLike, *, rollouts: int, horizon: int, rng: np.random.Generator | int | None
) -> dict[str, Any]:
    """Roll ``u = -K x`` out on one Gymnasium pendulum task; balance, cost and clipping stats."""
    rng = np.random.default_rng(rng)
    Km = np.asarray(K, dtype=np.float64).reshape(1, 1, 2)
    tr = task.rollout_trajectories(np.repeat(Km, rollouts, axis=0), horizon=horizon, rng=rng)
    theta = np.abs(tr.x[:, :, 0])
    finite = np.all(np.isfinite(tr.x), axis=(1, 2))
    max_theta = np.where(finite, np.max(np.where(np.isfinite(theta), theta, np.inf), axis=1), np.inf)
    upright = finite & (max_theta < FALL_ANGLE)
    tail = max(1, horizon // 4)
    rms_tail = float(np.sqrt(np.nanmean(tr.x[:, -tail:, 0] ** 2)))
    clip_tail = float(np.mean(np.abs(tr.u[:, -tail:]) > pd.MAX_TORQUE))
    settled = rms_tail <= SETTLE_RMS and clip_tail <= SETTLE_CLIP
    per_rollout = tr.costs.mean(axis=1)
    return {
        "balanced": bool(np.all(upright) and settled),
        "never_fell": bool(np.all(upright)),
        "settled": bool(settled),
        "upright_fraction": float(np.mean(upright)),
        "max_abs_theta": float(np.max(max_theta)),
        "rms_theta_last_quarter": rms_tail,
        "clipped_fraction_last_quarter": clip_tail,
        "mean_cost": float(np.mean(per_rollout)),
        "cost_se": float(np.std(per_rollout, ddof=1) / math.sqrt(rollouts)) if rollouts > 1 else math.nan,
        "clipped_fraction": float(np.mean(np.abs(tr.u) > pd.MAX_TORQUE)),
        "rollouts": int(rollouts),
        "horizon": int(horizon),
    }


def initial_gain_from_rollouts(
    tasks: Any,
    *,
    grid: tuple[tuple[float, float], ...] = INITIAL_GRID,
    rollouts: int = 50,
    horizon: int = 200,
    rng: np.random.Generator | int | None = None,
) -> tuple[NDArray[np.float64], list[dict[str, Any]]]:
    """The grid gain with the smallest mean simulated cost among those that balance every
    rollout of every task (a coarse model-free search for a stabilizing ``K_0``).

    Returns the gain and, per grid gain, ``{"K", "balanced", "max_abs_theta", "mean_cost"}``.

    Raises
    ------
    ValueError
        If no grid gain balances every task.
    """
    T = as_task_set(tasks)
    rng = np.random.default_rng(rng)
    tried = []
    for a, b in grid:
        K = np.array([[a, b]])
        stats = [simulate_policy(t, K, rollouts=rollouts, horizon=horizon, rng=rng) for t in T]
        tried.append(
            {
                "K": K.tolist(),
                "balanced": all(s["balanced"] for s in stats),
                "max_abs_theta": max(s["max_abs_theta"] for s in stats),
                "mean_cost": float(np.mean([s["mean_cost"] for s in stats])),
            }
        )
    ok = [t for t in tried if t["balanced"]]
    if not ok:
        raise ValueError(f"no gain of the grid {list(grid)} balances every task; widen the grid")
    best = min(ok, key=lambda t: t["mean_cost"])
    return np.array(best["K"]), tried


def train_iterates(
    tasks: Any, config: TrainConfig, K0: ArrayLike
) -> tuple[list[NDArray[np.float64]], list[dict[str, Any]], str]:
    """Algorithm 3 on ``tasks`` keeping every iterate: ``(K_0..K_n, history rows, stop reason)``.

    The loop of :func:`lqr_meta_analysis.learning.trainer.train` without the run folder, with its
    seeding (:func:`~lqr_meta_analysis.learning.trainer.iteration_rng`), so the iterates are ``train``'s.
    """
    T: TaskSet = as_task_set(tasks)
    state = TrainState(K=initial_gain(T, K0, config=config))
    Ks, rows = [state.K], []
    while state.stop_reason is None and state.iteration < config.iterations:
        state, row = meta_step(T, state, config, iteration_rng(config.seed, state.iteration))
        rows.append(row)
        if state.stop_reason is None:
            Ks.append(state.K)
    return Ks, rows, state.stop_reason or "max_iterations"


def linearized_ratios(params: list[pd.PendulumParams], Ks: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """``J_i(K) / J_i^*`` on the linearized models, shape ``(len(Ks), len(params))`` (``inf``
    where ``K`` does not stabilize the Jacobian)."""
    systems = [pd.linearized(p) for p in params]
    J_star = [lqr.optimal_cost(s) for s in systems]
    out = np.empty((len(Ks), len(systems)))
    for n, K in enumerate(Ks):
        for i, (s, js) in enumerate(zip(systems, J_star, strict=True)):
            out[n, i] = lqr.cost(s, K) / js if lqr.is_stabilizing(s, K) else math.inf
    return out


def theta_samples(
    task: Any, K: ArrayLike, *, n: int, horizon: int, rng: np.random.Generator | int | None
) -> NDArray[np.float64]:
    """``n`` angle trajectories ``theta_0`` to ``theta_l`` under ``u = -K x`` (for plotting)."""
    Km = np.asarray(K, dtype=np.float64).reshape(1, 1, 2)
    tr = task.rollout_trajectories(np.repeat(Km, n, axis=0), horizon=horizon, rng=rng)
    return tr.x[:, :, 0]
