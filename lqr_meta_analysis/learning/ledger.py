"""The data of a model-free run's iterate checks: per task, the QR factor of its transitions.

A :class:`DataLedger` holds, per task, the upper triangular factor of ``[Z, Y]`` (rows
``z_t = [x_t; u_t]``, ``y_t = x_{t+1}``) of every transition the run's checks collected, so that
identification from all of them (:func:`task_identification`, the least-squares bound of
:func:`~lqr_meta_analysis.sysid.identification_from_statistics`) costs ``(2d + k)^2`` numbers a
task, whatever the number of transitions, and a checkpoint can store it. Why every check's data
must enter it: :mod:`lqr_meta_analysis.learning.iterate_check`.

Not in the paper (the iterates of Algorithm 3 certified from data).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .._core.values import to_jsonable
from ..errors import FileFormatError, ValidationError
from ..sysid.least_squares import Identification, ResidualDiagnostics, identification_from_statistics
from ..systems import LQRSystem, SystemSet
from ..tasks.task_set import as_task_set

__all__ = [
    "LEDGER_FORMAT",
    "DataLedger",
    "TaskData",
    "ledger_cost_models",
    "ledger_models",
    "task_identification",
]

#: ``format`` of :meth:`DataLedger.to_dict`.
LEDGER_FORMAT = "lqr-meta-data-ledger"


@dataclass(frozen=True, eq=False)
class TaskData:
    """Sufficient statistics of one task's transitions: the triangular factor of ``[Z, Y]``.

    Attributes
    ----------
    factor : ndarray, shape (n + d, n + d)
        Upper triangular ``F`` with ``F^T F = [Z, Y]^T [Z, Y]`` (rows ``z_t = [x_t; u_t]``,
        ``y_t = x_{t+1}``, ``n = d + k``), kept by QR updates: the Gram matrix
        ``G = F_zz^T F_zz``, the estimate ``Theta_hat^T = F_zz^{-1} F_zy`` and the residual sums of
        squares ``F_yy^T F_yy``, without the cancellation of accumulated ``sum y y^T``.
    transitions, rollouts : int
    """

    factor: NDArray[np.float64]
    transitions: int
    rollouts: int

    def add(self, Z: NDArray[np.float64], Y: NDArray[np.float64], rollouts: int) -> TaskData:
        """These statistics with the rows ``[Z, Y]`` of ``rollouts`` more rollouts added."""
        return TaskData(_qr_factor(np.vstack([self.factor, np.hstack([Z, Y])])),
                        self.transitions + Z.shape[0], self.rollouts + rollouts)

    def to_dict(self) -> dict[str, Any]:
        return {"factor": to_jsonable(self.factor), "transitions": self.transitions,
                "rollouts": self.rollouts}


def _qr_factor(M: NDArray[np.float64]) -> NDArray[np.float64]:
    R = cast("NDArray[np.float64]", np.linalg.qr(M, mode="r"))
    n = M.shape[1]
    return np.vstack([R, np.zeros((n - R.shape[0], n))]) if R.shape[0] < n else R


def _square(value: Any, size: int, name: str, what: str) -> NDArray[np.float64]:
    M = np.asarray(value, dtype=np.float64)
    if M.shape != (size, size):
        raise FileFormatError(
            f"data ledger: task {name!r} has a {what} of shape {M.shape}, expected ({size}, {size})"
        )
    return M


@dataclass(frozen=True, eq=False)
class DataLedger:
    """The data of a run's checks, per task (module docstring: every check's data, in order).

    Attributes
    ----------
    names : tuple of str
        The tasks, in the order of the task set.
    d, k : int
    data : tuple of TaskData or None
        None for a task with no data yet (or without trajectories).
    reference_cost : tuple of float
        Mean stage cost of each task's check rollouts at the last *accepted* iterate (the
        cost-jump reference; NaN before the first).
    stage_cost : tuple of ndarray or None
        Per task, the fitted ``H = diag(Q, R)`` of its stage cost ``z^T H z`` (None: not fitted
        yet, or not of that form); re-fitted only when a check's rollouts leave it.
    next_check : int
        The smallest check index :func:`check_iterate` may use (each index once: union bound).
    checks : int
        Checks recorded.
    """

    names: tuple[str, ...]
    d: int
    k: int
    data: tuple[TaskData | None, ...]
    reference_cost: tuple[float, ...]
    stage_cost: tuple[NDArray[np.float64] | None, ...]
    next_check: int = 0
    checks: int = 0

    @classmethod
    def empty(cls, tasks: object) -> DataLedger:
        """A ledger without data for ``tasks`` (what :func:`~lqr_meta_analysis.tasks.as_task_set` takes)."""
        T = as_task_set(tasks)
        return cls(tuple(T.names), T.d, T.k, (None,) * len(T), (math.nan,) * len(T), (None,) * len(T))

    @property
    def transitions(self) -> tuple[int, ...]:
        return tuple(0 if t is None else t.transitions for t in self.data)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (a checkpoint entry): ``(n + d)^2`` numbers per task."""
        return {
            "format": LEDGER_FORMAT,
            "version": 1,
            "names": list(self.names),
            "d": self.d,
            "k": self.k,
            "tasks": [None if t is None else t.to_dict() for t in self.data],
            "reference_cost": to_jsonable(list(self.reference_cost)),
            "stage_cost": [None if H is None else to_jsonable(H) for H in self.stage_cost],
            "next_check": self.next_check,
            "checks": self.checks,
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> DataLedger:
        """Inverse of :meth:`to_dict` (floats round-trip exactly through JSON).

        Raises
        ------
        FileFormatError
            Not a ledger, or a task's factor of the wrong shape.
        """
        if not isinstance(doc, dict) or doc.get("format") != LEDGER_FORMAT or doc.get("version") != 1:
            raise FileFormatError(f"data ledger: expected format {LEDGER_FORMAT!r} version 1")
        try:
            d, k, names = int(doc["d"]), int(doc["k"]), tuple(str(s) for s in doc["names"])
            data = tuple(
                None if t is None else TaskData(_square(t["factor"], 2 * d + k, name, "factor"),
                                                int(t["transitions"]), int(t["rollouts"]))
                for name, t in zip(names, doc["tasks"], strict=True)
            )
            H = tuple(None if h is None else _square(h, d + k, name, "stage cost")
                      for name, h in zip(names, doc["stage_cost"], strict=True))
            ref = tuple(math.nan if c is None else float(c) for c in doc["reference_cost"])
            return cls(names, d, k, data, ref, H, int(doc["next_check"]), int(doc["checks"]))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, FileFormatError):
                raise
            raise FileFormatError(f"data ledger: missing or malformed field ({exc})") from None


def task_identification(
    data: TaskData, d: int, *, confidence: float, diagnostics: ResidualDiagnostics | None = None
) -> Identification | None:
    """``[A_hat, B_hat]`` and the bound of :func:`~lqr_meta_analysis.sysid.identify` (unknown noise:
    ``Psi_jj`` replaced by its chi-square upper limit, bound at ``delta / 2``) from a task's
    factor; None if the data do not identify the task (too few transitions, a direction of
    ``[x; u]`` not excited, or no finite bound).

    ``F = [[F_zz, F_zy], [0, F_yy]]``: ``G = F_zz^T F_zz``, ``Theta_hat^T = F_zz^{-1} F_zy``, residual
    sums of squares ``F_yy^T F_yy``.
    """
    F = data.factor
    n = F.shape[0] - d
    Fzz, Fzy, Fyy = F[:n, :n], F[:n, n:], F[n:, n:]
    if data.transitions <= n or not np.all(np.abs(np.diag(Fzz)) > 0):
        return None
    Theta = scipy.linalg.solve_triangular(Fzz, Fzy).T
    try:
        ident = identification_from_statistics(Theta, Fzz.T @ Fzz, Fyy.T @ Fyy, data.transitions,
                                               confidence=confidence, diagnostics=diagnostics)
    except ValidationError:
        return None
    return ident if math.isfinite(ident.lam) else None


def ledger_models(ledger: DataLedger) -> SystemSet | None:
    """The least-squares models ``[A_hat_i, B_hat_i]`` of the ledger's data (identity costs and
    noise: only ``A``, ``B`` are estimated), None unless every task has identifying data.

    A function of the ledger alone, so a resumed run sees the same models.
    """
    models = []
    for name, data in zip(ledger.names, ledger.data, strict=True):
        ident = None if data is None else task_identification(data, ledger.d, confidence=0.5)
        if ident is None:
            return None
        models.append(LQRSystem(ident.A, ident.B, np.eye(ledger.d), np.eye(ledger.k), np.eye(ledger.d),
                                name=name))
    return SystemSet(models)


def ledger_cost_models(ledger: DataLedger, weights: ArrayLike | None = None) -> SystemSet | None:
    """The ledger's least-squares models with what its data say about their cost: each task's
    fitted stage cost ``H = diag(Q, R)`` (:attr:`DataLedger.stage_cost`) and residual covariance
    ``Psi_hat`` (the models of :func:`~lqr_meta_analysis.learning.iterate_check.check_iterate`'s
    cost ratio), weighted by ``weights`` (the tasks' ``p``); None unless every task has
    identifying data, a fitted stage cost and a positive definite ``Psi_hat``.

    A function of the ledger alone (a resumed run sees the same models). Paper: the LQR
    ``(A_i, B_i, Q_i, R_i, Psi_i)`` of task ``i`` (Section III), estimated.
    """
    d, models = ledger.d, []
    for name, data, H in zip(ledger.names, ledger.data, ledger.stage_cost, strict=True):
        ident = None if data is None or H is None else task_identification(data, d, confidence=0.5)
        Psi = None if ident is None else ident.record.noise_cov
        if ident is None or H is None or Psi is None:
            return None
        Psi = 0.5 * (np.asarray(Psi) + np.asarray(Psi).T)
        if not np.linalg.eigvalsh(Psi)[0] > 0:
            return None
        models.append(LQRSystem(ident.A, ident.B, H[:d, :d], H[d:, d:], Psi, name=name))
    return SystemSet(models, weights)
