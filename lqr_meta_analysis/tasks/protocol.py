"""The task protocol: anything the model-free learner can roll out.

Algorithms 1-3 of the paper touch a system only through the empirical cost of a rollout of
the linear policy ``u = -K x``. A *task* is exactly that contract:

.. code-block:: python

    class Task(Protocol):
        name: str                  # used in every message about the task
        d: int                     # state dimension
        k: int                     # input dimension
        def rollout_costs(self, K, *, horizon, rng, divergence_bound=DIVERGENCE_BOUND) -> RolloutCosts

``K`` has shape ``(N, k, d)``, one rollout per gain; the result holds, per rollout, Algorithm
1's average stage cost ``(1/l) sum_{t=1}^{l} g_t`` (the cost of ``x_0`` is not counted), the
mean over the second half ``t > l // 2`` (``late_costs``, used by the trainer's model-free
stability probe) and a ``diverged`` flag (a stage cost above ``divergence_bound``; such rollouts
have cost ``inf`` and are excluded by the estimators). Randomness comes only from ``rng``.

Optional capabilities, checked with ``isinstance``:

- :class:`SupportsTrajectories`: ``rollout_trajectories(K, *, horizon, rng, input_noise=0.0)``
  returns the states, inputs and stage costs (:class:`Trajectories`), with
  ``u_t = -K x_t + input_noise * e_t``, ``e_t ~ N(0, I)`` (excitation for identification).
- :class:`SupportsCommonNoise`: ``common_noise_costs(K, *, paths, horizon, rng,
  divergence_bound)`` is ``rollout_costs`` where rollouts with the same ``paths[n]`` see the same
  initial state and disturbance sequence (common random numbers, used by the estimators'
  ``common_noise`` option). A simulator can replay its noise; a physical plant cannot.
- a *model*: :func:`task_model` returns the :class:`~lqr_meta_analysis.systems.LQRSystem` of a
  task that has one (an ``LQRSystem`` itself, or any task with an ``LQRSystem`` attribute
  ``model``), which the exact oracles (``expected``, ``ergodic``) and the trainer's exact
  diagnostics need; model-free tasks get neither.

An :class:`~lqr_meta_analysis.systems.LQRSystem` is a task through :func:`as_task`, which wraps
it in :class:`LQRTask` whose ``rollout_costs`` is the compiled kernel
(:func:`lqr_meta_analysis.tasks.simulator.rollout_costs`), bit for bit. :class:`TaskSet` is a
sequence of tasks of one ``(d, k)`` with the sampling weights ``p`` (as
:class:`~lqr_meta_analysis.systems.SystemSet` is for systems). Adapters for python-control,
Gymnasium and plain step functions are in :mod:`lqr_meta_analysis.tasks.adapters`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ShapeError

__all__ = [
    "DIVERGENCE_BOUND",
    "RolloutCosts",
    "RngLike",
    "Task",
    "Trajectories",
    "SupportsTrajectories",
    "SupportsCommonNoise",
    "check_gains",
    "check_horizon",
]

DIVERGENCE_BOUND = 1e12


@dataclass(frozen=True, eq=False)
class RolloutCosts:
    """Per-rollout results of :func:`rollout_costs` (or of an exact oracle).

    Attributes
    ----------
    costs : ndarray, shape (N,)
        ``(1/l) sum_{t=1}^{l} g_t`` per rollout; ``inf`` where ``diverged``.
    diverged : ndarray of bool, shape (N,)
        The rollout's stage cost exceeded ``divergence_bound`` (or, for the ``ergodic``
        oracle, the gain is not stabilizing).
    late_costs : ndarray, shape (N,)
        Mean stage cost over the second half ``t > l // 2`` (``inf`` where diverged); its
        ratio to ``costs`` is a model-free growth indicator used by the trainer's probe.
    horizon : int or None
        ``l`` (None for the ergodic oracle).
    """

    costs: NDArray[np.float64]
    diverged: NDArray[np.bool_]
    late_costs: NDArray[np.float64]
    horizon: int | None

    @property
    def n_diverged(self) -> int:
        return int(np.count_nonzero(self.diverged))


RngLike = np.random.Generator | int | None


@runtime_checkable
class Task(Protocol):
    """A black-box system that runs batched rollouts of ``u = -K x`` (module docstring)."""

    @property
    def name(self) -> str: ...

    @property
    def d(self) -> int: ...

    @property
    def k(self) -> int: ...

    def rollout_costs(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        """One rollout of length ``horizon`` per gain ``K[n]`` (shape ``(N, k, d)``)."""
        ...


@dataclass(frozen=True, eq=False)
class Trajectories:
    """States, inputs and stage costs of ``N`` rollouts (:class:`SupportsTrajectories`).

    Attributes
    ----------
    x : ndarray, shape (N, horizon + 1, d)
        ``x_0 .. x_l``.
    u : ndarray, shape (N, horizon, k)
        ``u_0 .. u_{l-1}``, ``u_t = -K x_t + input_noise * e_t``.
    costs : ndarray, shape (N, horizon)
        Stage costs ``g(x_t, u_t)``, ``t = 0 .. l-1``.
    """

    x: NDArray[np.float64]
    u: NDArray[np.float64]
    costs: NDArray[np.float64]

    @property
    def horizon(self) -> int:
        return int(self.u.shape[1])


@runtime_checkable
class SupportsTrajectories(Task, Protocol):
    """A task that also returns whole trajectories (used by identification from data)."""

    def rollout_trajectories(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike,
        input_noise: float = 0.0,
    ) -> Trajectories:
        """Rollouts with ``u_t = -K[n] x_t + input_noise * e_t``, ``e_t ~ N(0, I_k)``."""
        ...


@runtime_checkable
class SupportsCommonNoise(Task, Protocol):
    """A task that can replay its noise: common random numbers across rollouts."""

    def common_noise_costs(
        self,
        K: NDArray[np.float64],
        *,
        paths: NDArray[np.int64],
        horizon: int,
        rng: RngLike,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        """``rollout_costs`` where rollouts ``n`` with equal ``paths[n]`` share ``x_0, w_0, w_1, ...``."""
        ...


def check_gains(K: ArrayLike, k: int, d: int, *, name: str) -> NDArray[np.float64]:
    """``K`` as finite float64 gains of shape ``(N, k, d)`` (a single ``(k, d)`` gain gives N = 1)."""
    K = np.asarray(K, dtype=np.float64)
    if K.ndim == 2:
        K = K[None]
    if K.ndim != 3 or K.shape[1:] != (k, d):
        raise ShapeError(
            f"task {name!r}: gains have shape {K.shape}, expected (k, d) or (N, k, d) "
            f"with (k, d) = ({k}, {d})"
        )
    if not np.all(np.isfinite(K)):
        raise ShapeError(f"task {name!r}: gains (shape {K.shape}) contain NaN or Inf")
    return K


def check_horizon(horizon: int) -> int:
    """``horizon`` as a positive int (ValueError otherwise)."""
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    return int(horizon)


#: A rollout is declared diverged (and stopped) when a stage cost ``g_t`` exceeds this value.
