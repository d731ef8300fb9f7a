"""Task sets: tasks of one ``(d, k)`` with sampling weights, and the validated rollout boundary.

:func:`as_task` makes a task of any supported object (an
:class:`~lqr_meta_analysis.systems.LQRSystem` becomes an :class:`LQRTask` whose rollouts are
the compiled kernel :func:`lqr_meta_analysis.tasks.simulator.rollout_costs`, bit for bit);
:func:`run_rollouts` is ``task.rollout_costs`` with the contract of
:mod:`~lqr_meta_analysis.tasks.protocol` enforced, which is what the estimators call;
:class:`TaskSet` is a sequence of tasks of one ``(d, k)`` with the sampling weights ``p`` (as
:class:`~lqr_meta_analysis.systems.SystemSet` is for systems).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import cast, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ShapeError, TaskError, ValidationError
from ..systems import LQRSystem, SystemSet
from . import simulator as simulate
from .loop import closed_loop_trajectories, quadratic_cost
from .protocol import (
    DIVERGENCE_BOUND,
    RngLike,
    RolloutCosts,
    SupportsCommonNoise,
    Task,
    Trajectories,
    check_gains,
    check_horizon,
)

__all__ = [
    "LQRTask",
    "TaskSet",
    "as_task",
    "as_task_set",
    "has_model",
    "task_model",
    "run_rollouts",
]


@dataclass(frozen=True, eq=False)
class LQRTask:
    """An :class:`~lqr_meta_analysis.systems.LQRSystem` as a task (what :func:`as_task` returns for one).

    ``rollout_costs`` is :func:`lqr_meta_analysis.tasks.simulator.rollout_costs` (the compiled kernel),
    so training on ``LQRTask(s)`` and on ``s`` gives the same iterates bit for bit. ``model``
    is the system itself, so the exact oracles and diagnostics are available.

    Examples
    --------
    >>> from lqr_meta_analysis.lqr import expected_rollout_cost
    >>> task = as_task(LQRSystem([[0.5]], [[1.0]], name="S"))
    >>> out = task.rollout_costs(np.zeros((4000, 1, 1)), horizon=20, rng=0)
    >>> bool(abs(out.costs.mean() - expected_rollout_cost(task.model, [[0.0]], 20)) < 0.1)
    True
    """

    model: LQRSystem

    @property
    def name(self) -> str:
        return self.model.label

    @property
    def d(self) -> int:
        return self.model.d

    @property
    def k(self) -> int:
        return self.model.k

    def rollout_costs(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        """Algorithm 1's rollouts on the compiled kernel (:func:`.simulator.rollout_costs`)."""
        return simulate.rollout_costs(
            self.model, K, horizon=horizon, rng=rng, divergence_bound=divergence_bound
        )

    def common_noise_costs(
        self,
        K: NDArray[np.float64],
        *,
        paths: NDArray[np.int64],
        horizon: int,
        rng: RngLike = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        """Common random numbers on the compiled kernel (``paths`` of :func:`.simulator.rollout_costs`)."""
        return simulate.rollout_costs(
            self.model, K, horizon=horizon, rng=rng, divergence_bound=divergence_bound, paths=paths
        )

    def rollout_trajectories(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike = None,
        input_noise: float = 0.0,
    ) -> Trajectories:
        """``x_{t+1} = A x_t + B u_t + w_t``, ``w_t ~ N(0, Psi)``, ``x_0 ~ N(0, Sigma0)``, in numpy.

        The stream differs from the kernel's: ``x_0`` first, then per step the excitation
        (if ``input_noise``) and ``w_t``.
        """
        s = self.model
        rng = np.random.default_rng(rng)
        K = check_gains(K, s.k, s.d, name=self.name)
        L = np.linalg.cholesky(s.Psi)
        x0 = rng.standard_normal((K.shape[0], s.d)) @ np.linalg.cholesky(s.Sigma0).T

        def step(x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
            return x @ s.A.T + u @ s.B.T + rng.standard_normal(x.shape) @ L.T

        return closed_loop_trajectories(
            step, quadratic_cost(s.Q, s.R), x0, K, horizon=horizon, input_noise=input_noise, rng=rng
        )

    def __repr__(self) -> str:
        return f"LQRTask({self.model!r})"


def task_model(task: object) -> LQRSystem | None:
    """The :class:`~lqr_meta_analysis.systems.LQRSystem` behind ``task``, or None (model-free).

    An ``LQRSystem`` is its own model; any other object has one if its attribute ``model``
    is an ``LQRSystem`` (as :class:`LQRTask` and the python-control ``StateSpace`` adapter do).
    """
    if isinstance(task, LQRSystem):
        return task
    model = getattr(task, "model", None)
    return model if isinstance(model, LQRSystem) else None


def has_model(task: object) -> bool:
    """Whether :func:`task_model` finds a model (exact oracles and diagnostics available)."""
    return task_model(task) is not None


def as_task(obj: object) -> Task:
    """``obj`` as a :class:`Task`: an ``LQRSystem`` becomes an :class:`LQRTask`; a task is checked.

    Raises
    ------
    TypeError
        If ``obj`` is neither an ``LQRSystem`` nor has ``name``, ``d``, ``k`` and ``rollout_costs``.
    ValidationError
        If ``d`` or ``k`` is not a positive integer or ``name`` is not a string.
    """
    if isinstance(obj, LQRSystem):
        return LQRTask(obj)
    if not isinstance(obj, Task):
        missing = [a for a in ("name", "d", "k", "rollout_costs") if not hasattr(obj, a)]
        raise TypeError(
            f"expected a task (attributes name, d, k and a method rollout_costs) or an LQRSystem, got "
            f"{type(obj).__name__} without {', '.join(missing)}"
        )
    name = obj.name
    if not isinstance(name, str):
        raise ValidationError(f"task of type {type(obj).__name__}: name must be a string, got {name!r}")
    for attr in ("d", "k"):
        v = getattr(obj, attr)
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise ValidationError(f"task {name!r}: {attr} must be a positive integer, got {v!r}")
    if not callable(obj.rollout_costs):
        raise TypeError(f"task {name!r}: rollout_costs is not callable")
    return obj


def run_rollouts(
    task: Task | LQRSystem,
    K: ArrayLike,
    *,
    horizon: int,
    rng: RngLike = None,
    divergence_bound: float = DIVERGENCE_BOUND,
    paths: NDArray[np.int64] | None = None,
    precision: str = "float64",
) -> RolloutCosts:
    """``task.rollout_costs`` with the contract enforced; what the estimators call.

    ``precision`` (``"float64"`` or ``"float32"``) is the arithmetic of the compiled kernel
    (:func:`.simulator.rollout_costs`) for an ``LQRSystem`` / :class:`LQRTask`; any other task
    simulates in its own precision.

    With ``paths`` (common random numbers) the task must be :class:`SupportsCommonNoise`
    (else :class:`~lqr_meta_analysis.errors.TaskError`) and ``common_noise_costs`` is called.
    An ``LQRSystem`` or :class:`LQRTask` goes straight to the compiled kernel. For any other
    task the gains are validated, the result is checked (a :class:`RolloutCosts` with arrays
    of shape ``(N,)``; a non-finite cost not flagged diverged is flagged), and an exception
    raised by the task becomes a :class:`~lqr_meta_analysis.errors.TaskError` naming it (a
    :class:`~lqr_meta_analysis.errors.ValidationError` of an adapter's own checks passes
    unchanged).
    """
    if isinstance(task, LQRSystem):
        return simulate.rollout_costs(
            task,
            K,
            horizon=horizon,
            rng=rng,
            divergence_bound=divergence_bound,
            paths=paths,
            precision=precision,
        )
    if type(task) is LQRTask:
        return simulate.rollout_costs(
            task.model,
            K,
            horizon=horizon,
            rng=rng,
            divergence_bound=divergence_bound,
            paths=paths,
            precision=precision,
        )
    if paths is not None and not isinstance(task, SupportsCommonNoise):
        raise TaskError(
            f"task {task.name!r} cannot replay its noise (no common_noise_costs method): common random "
            "numbers need a simulator; use common_noise=False",
            task=task.name,
        )
    Kn = check_gains(K, task.k, task.d, name=task.name)
    l = check_horizon(horizon)
    try:
        if paths is None:
            out = task.rollout_costs(Kn, horizon=l, rng=rng, divergence_bound=divergence_bound)
        else:
            out = cast("SupportsCommonNoise", task).common_noise_costs(
                Kn, paths=paths, horizon=l, rng=rng, divergence_bound=divergence_bound
            )
    except (ValidationError, TaskError):  # the adapters' own checks, a wrapper's error: they name the task
        raise
    except Exception as exc:  # noqa: BLE001 - any failure of user code is reported as the task's
        raise TaskError(
            f"task {task.name!r}: rollout_costs raised {type(exc).__name__}: {exc}", task=task.name
        ) from exc
    N = Kn.shape[0]
    if not isinstance(out, RolloutCosts):
        raise TaskError(
            f"task {task.name!r}: rollout_costs returned {type(out).__name__}, expected a RolloutCosts",
            task=task.name,
        )
    arrays = {}
    for field in ("costs", "late_costs", "diverged"):
        a = np.asarray(getattr(out, field))
        if a.shape != (N,):
            raise TaskError(
                f"task {task.name!r}: rollout_costs returned {field} of shape {a.shape}, expected ({N},)",
                task=task.name,
            )
        arrays[field] = a
    costs = arrays["costs"].astype(np.float64)
    diverged = arrays["diverged"].astype(bool) | ~np.isfinite(costs)
    late = np.where(diverged, np.inf, arrays["late_costs"].astype(np.float64))
    return RolloutCosts(np.where(diverged, np.inf, costs), diverged, late, out.horizon)


class TaskSet(Sequence[Task]):
    """An ordered collection of tasks sharing ``(d, k)``, with sampling weights ``p``.

    Parameters
    ----------
    tasks : iterable of Task or LQRSystem
        At least one; an ``LQRSystem`` is wrapped by :func:`as_task` (an unnamed one is named
        ``"S{i}"``). Names must be unique.
    weights : array_like, optional
        Nonnegative sampling weights, normalized to sum 1 (default: equal).
    name : str, optional

    Examples
    --------
    >>> T = TaskSet([LQRSystem([[0.5]], [[1.0]]), LQRSystem([[0.7]], [[1.0]])])
    >>> len(T), T.d, T.k, T.names, T.models() is not None
    (2, 1, 1, ['S0', 'S1'], True)
    """

    def __init__(
        self, tasks: Iterable[Task | LQRSystem], weights: ArrayLike | None = None, *, name: str | None = None
    ) -> None:
        items: list[Task] = []
        for i, t in enumerate(tasks):
            if isinstance(t, LQRSystem) and t.name is None:
                t = t.replace(name=f"S{i}")
            try:
                items.append(as_task(t))
            except TypeError as exc:
                where = f"task set {name!r}" if name is not None else "task set"
                raise TypeError(f"{where}: item {i}: {exc}") from None
        if not items:
            raise ValidationError(f"task set {name!r} is empty; expected at least one task")
        d, k = items[0].d, items[0].k
        for t in items[1:]:
            if (t.d, t.k) != (d, k):
                raise ShapeError(
                    f"task {t.name!r} has (d, k) = ({t.d}, {t.k}) but task {items[0].name!r} has ({d}, {k}); "
                    "a set needs one common state and input dimension"
                )
        names = [t.name for t in items]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValidationError(f"task set {name!r}: duplicate task names {dup}")
        if weights is None:
            w = np.full(len(items), 1.0 / len(items))
        else:
            w = np.array(weights, dtype=np.float64).reshape(-1)
            if w.shape != (len(items),):
                raise ShapeError(f"task set {name!r}: {w.size} weights for {len(items)} tasks")
            if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
                raise ValidationError(
                    f"task set {name!r}: weights must be finite, nonnegative and not all zero, "
                    f"got {w.tolist()}"
                )
            w = w / w.sum()
        w.setflags(write=False)
        self._tasks: tuple[Task, ...] = tuple(items)
        self.weights: NDArray[np.float64] = w
        self.name = name

    @classmethod
    def from_systems(cls, systems: SystemSet) -> TaskSet:
        """The tasks of a :class:`~lqr_meta_analysis.systems.SystemSet` (same names, weights, name)."""
        return cls(list(systems), systems.weights, name=systems.name)

    @property
    def d(self) -> int:
        """Common state dimension."""
        return self._tasks[0].d

    @property
    def k(self) -> int:
        """Common input dimension."""
        return self._tasks[0].k

    @property
    def names(self) -> list[str]:
        return [t.name for t in self._tasks]

    def models(self) -> SystemSet | None:
        """The :class:`~lqr_meta_analysis.systems.SystemSet` of every task's model (same names and
        weights), or None if some task has no model."""
        models = [task_model(t) for t in self._tasks]
        if any(m is None for m in models):
            return None
        named = [
            m if m.name == t.name else m.replace(name=t.name)
            for m, t in zip(cast("list[LQRSystem]", models), self._tasks, strict=True)
        ]
        return SystemSet(named, self.weights, name=self.name)

    @overload
    def __getitem__(self, i: int) -> Task: ...
    @overload
    def __getitem__(self, i: slice) -> TaskSet: ...
    def __getitem__(self, i: int | slice) -> Task | TaskSet:
        if isinstance(i, slice):
            return TaskSet(self._tasks[i], self.weights[i], name=self.name)
        return self._tasks[i]

    def __len__(self) -> int:
        return len(self._tasks)

    def __iter__(self) -> Iterator[Task]:
        return iter(self._tasks)

    def __repr__(self) -> str:
        return f"TaskSet(name={self.name!r}, n={len(self)}, d={self.d}, k={self.k})"


def as_task_set(tasks: object) -> TaskSet:
    """Accept a :class:`TaskSet`, a :class:`~lqr_meta_analysis.systems.SystemSet`, one task or
    ``LQRSystem``, or an iterable of tasks / systems.

    Raises
    ------
    TypeError
        If ``tasks`` is none of these (the message names what was given).
    ShapeError, ValidationError
        Empty, mixed ``(d, k)`` or duplicate names.
    """
    if isinstance(tasks, TaskSet):
        return tasks
    if isinstance(tasks, SystemSet):
        return TaskSet.from_systems(tasks)
    if isinstance(tasks, LQRSystem) or isinstance(tasks, Task):
        return TaskSet([tasks])
    if isinstance(tasks, str | bytes) or not isinstance(tasks, Iterable):
        raise TypeError(
            "expected a sequence of tasks (or LQRSystems, a SystemSet or a TaskSet), "
            f"got {type(tasks).__name__}"
        )
    return TaskSet(cast("Iterable[Task | LQRSystem]", tasks))
