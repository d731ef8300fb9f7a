"""Identify a set of black-box tasks from excited rollouts (``lqr-meta identify``).

Each task that can return trajectories (:class:`~lqr_meta_analysis.tasks.SupportsTrajectories`)
is rolled out ``rollouts`` times for ``horizon`` steps with ``u_t = -K x_t + s e_t``
(``e_t ~ N(0, I)``, ``K`` the excitation gain, default 0), and
:func:`lqr_meta_analysis.sysid.least_squares.identify` estimates ``[A, B]`` with its error bound, the noise
covariance estimated from the residuals. The set's confidence is joint: each of the ``n``
tasks is identified at ``1 - (1 - confidence) / n``, so all ``n`` bounds hold together with
probability at least ``confidence`` (union bound).

The identified model of a task is an :class:`~lqr_meta_analysis.systems.LQRSystem` with
``A, B`` the estimates, ``Psi`` the residual covariance, ``Sigma0`` the sample covariance of
the initial states, and ``Q, R`` fitted to the recorded stage costs
(:func:`~lqr_meta_analysis.sysid.least_squares.fit_quadratic_cost`). Where the fit is not exact (e.g.
the environment clips the inputs it charges), a warning gives its residual; where it fails
(no ``Q >= 0``, ``R > 0``) or a covariance is singular, a documented default is used and a
warning says so; a task whose residual diagnostics flag it
(e.g. strongly nonlinear at this excitation) gets a warning too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_gain
from ..errors import ShapeError, TaskError, ValidationError
from ..systems import LQRSystem, SystemSet
from ..tasks.protocol import SupportsTrajectories
from ..tasks.task_set import as_task_set
from .least_squares import (
    COST_FIT_RTOL,
    IdentificationRecord,
    QuadraticCostFit,
    fit_quadratic_cost,
    identify,
)

__all__ = [
    "COST_FIT_RTOL",
    "GROWTH_WARN",
    "IdentifiedSet",
    "excited_trajectories",
    "identify_tasks",
    "rollout_growth",
]
#: Relative jitter added to a singular residual covariance (a noiseless task).
COV_JITTER = 1e-9
#: A task whose median rollout has ``mean ||x_t||^2`` over its last quarter this many times that
#: over its first quarter grows under the excitation gain: the data are far from the operating
#: point (a nonlinear task then looks nonlinear), and the warning says to excite around a
#: stabilizing gain. A stable loop started at ``x_0 = 0`` reaches about 3x (``rho = 0.97``) to
#: 6x (``rho = 0.99``) as its variance builds up; the falling pendulums of
#: ``examples.pendulum:tasks`` under ``K = 0`` reach 85-200x in 20 steps.
GROWTH_WARN = 10.0


@dataclass(frozen=True, eq=False)
class IdentifiedSet:
    """The identified models of a task set, their error bounds and what went wrong.

    Attributes
    ----------
    models : SystemSet
        One identified :class:`~lqr_meta_analysis.systems.LQRSystem` per task (same names and
        weights).
    records : tuple of IdentificationRecord
        Per task: ``eps``, per-task confidence, samples, noise estimate, diagnostics.
    cost_fits : tuple of QuadraticCostFit
    confidence : float
        Joint confidence of all the bounds (union bound).
    warnings : tuple of str
        One line each, naming the task.
    config : dict
        ``rollouts``, ``horizon``, ``input_noise``, ``gain`` (the excitation gain).
    """

    models: SystemSet
    records: tuple[IdentificationRecord, ...]
    cost_fits: tuple[QuadraticCostFit, ...]
    confidence: float
    warnings: tuple[str, ...]
    config: dict[str, Any]


def excited_trajectories(
    task: Any, K: NDArray[np.float64], *, rollouts: int, horizon: int, input_noise: float,
    rng: np.random.Generator | int | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``x (N, L+1, d)``, ``u (N, L, k)`` and stage costs ``(N, L)`` of ``N = rollouts`` rollouts of
    ``task`` under ``u_t = -K x_t + s e_t`` (``s = input_noise``), shapes checked.

    Raises
    ------
    TaskError
        A task without ``rollout_trajectories``, one that raises, or returns wrong shapes.
    """
    if not isinstance(task, SupportsTrajectories):
        raise TaskError(
            f"task {task.name!r} ({type(task).__name__}) has no rollout_trajectories method, which "
            "identification needs (see lqr_meta_analysis.tasks.SupportsTrajectories)",
            task=task.name,
        )
    gains = np.broadcast_to(K, (rollouts, *K.shape)).copy()
    try:
        tr = task.rollout_trajectories(gains, horizon=horizon, rng=rng, input_noise=input_noise)
    except ValidationError:  # an adapter's own bad-data error (exit 65), as in tasks.run_rollouts
        raise
    except Exception as exc:  # noqa: BLE001 - a failure of user code is reported as the task's
        raise TaskError(
            f"task {task.name!r}: rollout_trajectories raised {type(exc).__name__}: {exc}", task=task.name
        ) from exc
    d, k = task.d, task.k
    x, u, g = (np.asarray(a, dtype=np.float64) for a in (tr.x, tr.u, tr.costs))
    expected = {"x": (rollouts, horizon + 1, d), "u": (rollouts, horizon, k), "costs": (rollouts, horizon)}
    for label, arr in (("x", x), ("u", u), ("costs", g)):
        if arr.shape != expected[label]:
            raise TaskError(
                f"task {task.name!r}: rollout_trajectories returned {label} of shape {arr.shape}, "
                f"expected {expected[label]}",
                task=task.name,
            )
    return x, u, g


def _spd_or_default(M: NDArray[np.float64], default: NDArray[np.float64], what: str, warnings: list[str]):
    M = 0.5 * (M + M.T)
    w = np.linalg.eigvalsh(M)
    if w[0] > 1e-12 * max(w[-1], 0.0) and w[0] > 0:
        return M
    jittered = M + COV_JITTER * max(float(np.trace(M)), 1e-12) * np.eye(M.shape[0])
    if np.linalg.eigvalsh(jittered)[0] > 0 and float(np.trace(M)) > 0:
        warnings.append(f"{what} is singular; added {COV_JITTER:g} x trace to its diagonal")
        return jittered
    warnings.append(f"{what} is singular or zero; the identity is used")
    return default


def rollout_growth(x: NDArray[np.float64]) -> float:
    """Median over rollouts of ``mean ||x_t||^2`` over the last quarter of the rollout divided by
    that over its first quarter (``x_0`` excluded; ``inf`` for a non-finite state): about 1 for
    a stabilized rollout, large for one that diverges."""
    X = np.asarray(x, dtype=np.float64)[:, 1:]
    q = max(X.shape[1] // 4, 1)
    with np.errstate(over="ignore", invalid="ignore"):
        first = np.mean(np.sum(X[:, :q] ** 2, axis=2), axis=1)
        last = np.mean(np.sum(X[:, -q:] ** 2, axis=2), axis=1)
        ratio = np.where(np.isfinite(last), last / np.maximum(first, 1e-300), np.inf)
    return float(np.median(ratio))


def _growth_note(growth: float, K: NDArray[np.float64]) -> str:
    which = "K = 0" if not np.any(K) else "the excitation gain"
    return (
        f"the rollouts grow under {which} (median ||x||^2 x{growth:.3g} from the first to the last quarter "
        "of a rollout): the data are far from the operating point, where a nonlinear task looks nonlinear; "
        "pass a stabilizing --excite-gain FILE (e.g. the gain training would start from: `lqr-meta train` "
        "starts from --gain, else K = 0, and checks it with a rollout probe)"
    )


def identify_tasks(
    tasks: object,
    *,
    rollouts: int = 100,
    horizon: int = 20,
    input_noise: float = 1.0,
    confidence: float = 0.95,
    gain: ArrayLike | None = None,
    rng: np.random.Generator | int | None = None,
) -> IdentifiedSet:
    """Excite, roll out and identify every task (module docstring).

    Parameters
    ----------
    tasks : TaskSet, sequence of tasks, SystemSet, ...
        Anything :func:`~lqr_meta_analysis.tasks.as_task_set` accepts; every task must support
        ``rollout_trajectories``.
    rollouts, horizon : int
        ``N`` rollouts of ``L`` steps per task (``N L`` transitions).
    input_noise : float
        ``s`` > 0, the standard deviation of the excitation.
    confidence : float
        Joint confidence in (0, 1).
    gain : array_like, shape (k, d), optional
        Excitation gain ``K`` (default 0); an open-loop unstable task needs a stabilizing one
        for long horizons.
    rng : Generator, int or None
        Split into one independent stream per task.

    Raises
    ------
    TaskError
        A task without ``rollout_trajectories``, one that raises, or returns wrong shapes.
    ValidationError
        Bad parameters, or data that do not identify ``[A, B]`` (named by task).
    """
    T = as_task_set(tasks)
    for label, v in (("rollouts", rollouts), ("horizon", horizon)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise ValidationError(f"{label} must be a positive integer, got {v!r}")
    if not (np.isfinite(input_noise) and input_noise > 0):
        raise ValidationError(f"input_noise must be > 0 (the excitation), got {input_noise!r}")
    if not 0 < confidence < 1:
        raise ValidationError(f"confidence must be in (0, 1), got {confidence!r}")
    K = np.zeros((T.k, T.d)) if gain is None else as_gain(gain, T.k, T.d)
    per_task = 1.0 - (1.0 - confidence) / len(T)
    streams = np.random.default_rng(rng).spawn(len(T))
    models: list[LQRSystem] = []
    records: list[IdentificationRecord] = []
    fits: list[QuadraticCostFit] = []
    warnings: list[str] = []
    for task, stream in zip(T, streams, strict=True):
        x, u, g = excited_trajectories(
            task, K, rollouts=int(rollouts), horizon=int(horizon), input_noise=float(input_noise), rng=stream
        )
        growth = rollout_growth(x)
        try:
            ident = identify(x, u, confidence=per_task, name=task.name)
        except (ShapeError, ValidationError) as exc:
            hint = f" ({_growth_note(growth, K)})" if growth > GROWTH_WARN else ""
            raise type(exc)(f"task {task.name!r}: {exc}{hint}") from None
        notes: list[str] = []
        if growth > GROWTH_WARN:
            notes.append(_growth_note(growth, K))
        if ident.diagnostics.flagged:
            notes.append(ident.diagnostics.message)
        fit = fit_quadratic_cost(x[:, :-1].reshape(-1, task.d), u.reshape(-1, task.k), g.reshape(-1))
        if not fit.definite:
            notes.append(
                f"the stage costs are not x'Qx + u'Ru with Q >= 0, R > 0 (fit residual "
                f"{fit.relative_residual:.2g}); Q = I and R = I are used"
            )
            Q, R = np.eye(task.d), np.eye(task.k)
        else:
            if not fit.exact:
                notes.append(
                    f"the stage costs fit x'Qx + u'Ru only to a relative residual of "
                    f"{fit.relative_residual:.2g} (cross term {fit.cross_norm:.2g}; e.g. clipped inputs): "
                    "the fitted Q, R are used"
                )
            Q, R = fit.matrices()
        Psi = _spd_or_default(ident.noise_cov, np.eye(task.d), "the residual covariance (Psi)", notes)
        x0 = x[:, 0]
        S0 = np.cov(x0, rowvar=False).reshape(task.d, task.d) if x0.shape[0] > task.d else np.eye(task.d)
        Sigma0 = _spd_or_default(S0, np.eye(task.d), "the initial-state covariance (Sigma0)", notes)
        models.append(LQRSystem(ident.A, ident.B, Q, R, Psi, Sigma0, name=task.name))
        records.append(ident.record)
        fits.append(fit)
        warnings.extend(f"task {task.name!r}: {n}" for n in notes)
    return IdentifiedSet(
        models=SystemSet(models, T.weights, name=T.name),
        records=tuple(records),
        cost_fits=tuple(fits),
        confidence=float(confidence),
        warnings=tuple(warnings),
        config={
            "rollouts": int(rollouts),
            "horizon": int(horizon),
            "input_noise": float(input_noise),
            "gain": K,
        },
    )
