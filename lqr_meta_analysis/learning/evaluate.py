"""Adaptation from a meta-gain on held-out tasks: the cost before and after the inner step(s).

:func:`evaluate_adaptation` returns an :class:`ExactAdaptation` (exact steps and costs) or a
:class:`RolloutAdaptation` (zeroth-order steps, costs from rollouts), both
:class:`AdaptationResult`; ``to_dict()`` is the JSON object of each.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_gain
from ..errors import NotStabilizingError, ValidationError
from ..lqr import evaluate
from ..maml import optimal_costs
from ..systems import LQRSystem, SystemSet
from ..tasks.protocol import Task
from ..tasks.task_set import TaskSet, as_task_set, run_rollouts, task_model
from .diagnostics import _DeprecatedItems
from .estimators import estimate_gradient

__all__ = [
    "AdaptationResult",
    "ExactAdaptation",
    "RolloutAdaptation",
    "evaluate_adaptation",
]


@dataclass(frozen=True, eq=False)
class AdaptationResult(_DeprecatedItems):
    """The cost of every task after ``0, 1, ...`` adaptation steps (:func:`evaluate_adaptation`).

    Attributes
    ----------
    steps : tuple of int
        The numbers of steps, increasing.
    eta : float
        The inner step.
    names : tuple of str
        The tasks (rows of ``cost``).
    cost : ndarray, shape (len(names), len(steps))
        ``cost[i, j]``: task ``i`` after ``steps[j]`` steps; ``inf`` where an adapted gain is not
        stabilizing (exact) or a rollout diverged (rollout), and for later steps.
    mode : str
        ``"exact"`` or ``"rollout"`` (the class).
    """

    mode: ClassVar[str]

    steps: tuple[int, ...]
    eta: float
    names: tuple[str, ...]
    cost: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ExactAdaptation(AdaptationResult):
    """Exact gradient steps and ergodic costs ``J_i`` (``mode="exact"``).

    Attributes
    ----------
    J_star : ndarray, shape (len(names),)
        The optimal costs ``J_i*``.
    cost_ratio : ndarray, shape (len(steps),)
        The paper's pooled ratio ``sum_i p_i (J_i - J_i*) / sum_i p_i J_i*`` after each number
        of steps.
    """

    mode: ClassVar[str] = "exact"

    J_star: NDArray[np.float64]
    cost_ratio: NDArray[np.float64]

    @property
    def ratio(self) -> NDArray[np.float64]:
        """``(J_i - J_i*) / J_i*``, shape ``(len(names), len(steps))``."""
        return (self.cost - self.J_star[:, None]) / self.J_star[:, None]

    def to_dict(self) -> dict[str, Any]:
        """``{"mode": "exact", "steps", "eta", "J_star", "per_system": {name: {"cost", "ratio"}},
        "cost_ratio"}`` (``inf`` kept; convert with ``to_jsonable`` before writing JSON)."""
        J = self.J_star
        return {
            "mode": self.mode,
            "steps": list(self.steps),
            "eta": self.eta,
            "J_star": J.tolist(),
            "per_system": {
                name: {"cost": self.cost[i].tolist(), "ratio": ((self.cost[i] - J[i]) / J[i]).tolist()}
                for i, name in enumerate(self.names)
            },
            "cost_ratio": self.cost_ratio.tolist(),
        }


@dataclass(frozen=True, eq=False)
class RolloutAdaptation(AdaptationResult):
    """Zeroth-order (Algorithm 1) steps and the mean cost of rollouts (``mode="rollout"``).

    Attributes
    ----------
    cost_se : ndarray, shape (len(names), len(steps))
        Standard error of each mean cost (``inf`` where it is undefined).
    diverged : ndarray of int, shape (len(names), len(steps))
        Diverged evaluation rollouts.
    mean_cost : ndarray, shape (len(steps),)
        ``sum_i p_i cost[i, j]`` (``inf`` where a task's cost is).
    """

    mode: ClassVar[str] = "rollout"

    cost_se: NDArray[np.float64]
    diverged: NDArray[np.int_]
    mean_cost: NDArray[np.float64]

    def to_dict(self) -> dict[str, Any]:
        """``{"mode": "rollout", "steps", "eta", "per_system": {name: {"cost", "cost_se",
        "diverged"}}, "mean_cost"}`` (``inf`` kept)."""
        return {
            "mode": self.mode,
            "steps": list(self.steps),
            "eta": self.eta,
            "per_system": {
                name: {
                    "cost": self.cost[i].tolist(),
                    "cost_se": self.cost_se[i].tolist(),
                    "diverged": self.diverged[i].tolist(),
                }
                for i, name in enumerate(self.names)
            },
            "mean_cost": self.mean_cost.tolist(),
        }


def evaluate_adaptation(
    systems: TaskSet | SystemSet | Sequence[Task | LQRSystem] | Task | LQRSystem,
    K: ArrayLike,
    *,
    eta: float,
    steps: tuple[int, ...] = (0, 1, 3),
    mode: str | None = None,
    num_samples: int = 100,
    radius: float = 0.05,
    horizon: int = 50,
    eval_rollouts: int = 1000,
    rng: np.random.Generator | int | None = None,
) -> ExactAdaptation | RolloutAdaptation:
    """Cost after ``0, 1, ...`` adaptation steps ``K <- K - eta grad J_i(K)`` per task.

    For held-out tasks (e.g. drawn from the same generator): how well a meta-learned ``K``
    adapts.

    ``mode="exact"`` (the default when every task has a model): exact gradients and ergodic
    costs. Returns an :class:`ExactAdaptation`: ``cost`` (task x steps), ``J_star``, ``ratio``
    ``(J_i - J_i*) / J_i*`` and ``cost_ratio``, the paper's pooled ratio
    ``sum_i p_i (J_i - J_i*) / sum_i p_i J_i*`` after each number of steps. An adapted gain that
    is not stabilizing gives ``inf`` for that system and later steps (``to_dict()`` keeps it;
    ``to_jsonable`` writes ``null``).

    ``mode="rollout"`` (the default otherwise; model-free): each step uses the Algorithm 1
    estimate (``num_samples`` perturbations of radius ``radius``, rollouts of length
    ``horizon``), and the cost is the mean of ``eval_rollouts`` rollouts of length ``horizon``
    (the finite-horizon cost, not ``J``). Returns a :class:`RolloutAdaptation`: ``cost``,
    ``cost_se``, ``diverged`` (task x steps) and ``mean_cost`` (weighted by ``p``; ``inf`` where a
    rollout diverged); there is no ``J_star`` or ratio without a model.

    Paper: the inner step ``K - eta grad J_i(K)`` of eq. (obj), exact and repeated.
    """
    T = as_task_set(systems)
    K = as_gain(K, T.k, T.d)
    eta = float(eta)
    steps = tuple(sorted({int(s) for s in steps}))
    if not steps or steps[0] < 0:
        raise ValueError(f"steps must be nonnegative integers, got {steps!r}")
    S = T.models()
    if mode is None:
        mode = "exact" if S is not None else "rollout"
    if mode == "rollout":
        return _evaluate_adaptation_from_rollouts(
            T,
            K,
            eta,
            steps,
            num_samples=num_samples,
            radius=radius,
            horizon=horizon,
            eval_rollouts=eval_rollouts,
            rng=rng,
        )
    if mode != "exact":
        raise ValueError(f"mode must be 'exact' or 'rollout', got {mode!r}")
    if S is None:
        raise ValidationError(
            f"mode 'exact' needs the model of every task, but task "
            f"{next(t.name for t in T if task_model(t) is None)!r} has none; use mode 'rollout'"
        )
    J_star = optimal_costs(S)
    table = np.full((len(S), len(steps)), np.inf)
    for i, s in enumerate(S):
        Ki = K.copy()
        done = 0
        for j, target in enumerate(steps):
            try:
                while done < target:
                    Ki = Ki - eta * evaluate(s, Ki).gradient
                    done += 1
                table[i, j] = evaluate(s, Ki).cost
            except NotStabilizingError:
                break
    w = S.weights
    with np.errstate(invalid="ignore"):
        pooled = (w @ (table - J_star[:, None])) / (w @ J_star)
    return ExactAdaptation(
        steps=steps, eta=eta, names=tuple(s.label for s in S), cost=table, J_star=J_star, cost_ratio=pooled
    )


def _evaluate_adaptation_from_rollouts(
    T: TaskSet,
    K: NDArray[np.float64],
    eta: float,
    steps: tuple[int, ...],
    *,
    num_samples: int,
    radius: float,
    horizon: int,
    eval_rollouts: int,
    rng: np.random.Generator | int | None,
) -> RolloutAdaptation:
    """``evaluate_adaptation(mode="rollout")``: ZO adaptation steps, costs from rollouts."""
    rng = np.random.default_rng(rng)
    cost = np.full((len(T), len(steps)), np.inf)
    se = np.full((len(T), len(steps)), np.inf)
    ndiv = np.zeros((len(T), len(steps)), dtype=int)
    for i, (task, child) in enumerate(zip(T, rng.spawn(len(T)), strict=True)):
        Ki = K.copy()
        done = 0
        for j, target in enumerate(steps):
            while done < target:
                est = estimate_gradient(
                    task, Ki, num_samples=num_samples, radius=radius, horizon=horizon, rng=child.spawn(1)[0]
                )
                Ki = Ki - eta * est.gradient
                done += 1
            out = run_rollouts(
                task, np.broadcast_to(Ki, (eval_rollouts,) + Ki.shape), horizon=horizon, rng=child.spawn(1)[0]
            )
            ndiv[i, j] = out.n_diverged
            if not out.n_diverged:
                cost[i, j] = float(out.costs.mean())
                se[i, j] = (
                    float(out.costs.std(ddof=1) / np.sqrt(eval_rollouts)) if eval_rollouts > 1 else np.inf
                )
    mean = [float(T.weights @ c) if np.all(np.isfinite(c)) else float("inf") for c in cost.T]
    return RolloutAdaptation(
        steps=steps,
        eta=eta,
        names=tuple(t.name for t in T),
        cost=cost,
        cost_se=se,
        diverged=ndiv,
        mean_cost=np.array(mean, dtype=np.float64),
    )
