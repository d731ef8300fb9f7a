"""A task from a discrete-time python-control ``StateSpace`` (imported lazily)."""

from __future__ import annotations

from typing import Any

from numpy.typing import ArrayLike

from ..task_set import LQRTask

__all__ = ["statespace_task"]


def statespace_task(
    ss: Any,
    *,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    Psi: ArrayLike | None = None,
    Sigma0: ArrayLike | None = None,
    name: str | None = None,
) -> LQRTask:
    """The task ``x_{t+1} = A x_t + B u_t + w_t``, ``w_t ~ N(0, Psi)``, of a discrete-time ``StateSpace``.

    A linear model is an :class:`~lqr_meta_analysis.systems.LQRSystem`
    (:func:`lqr_meta_analysis.io.from_statespace`: ``C`` and ``D`` are ignored, the policy is
    state feedback ``u = -K x``), so the task is an :class:`~lqr_meta_analysis.tasks.LQRTask`:
    rollouts on the compiled kernel, and a model for the exact oracles and diagnostics.

    Parameters
    ----------
    ss : control.StateSpace
        Discrete time (``dt > 0`` or ``True``); continuous time is rejected (discretize with
        ``control.sample_system`` first).
    Q, R : array_like, optional
        Stage cost ``x^T Q x + u^T R u`` (default identities).
    Psi, Sigma0 : array_like, optional
        Process-noise and initial-state covariances (default identities).
    name : str, optional
        Default: the ``StateSpace``'s own name.

    Raises
    ------
    ValueError
        Not a ``StateSpace``, continuous time, or invalid cost / covariance matrices.

    Examples
    --------
    >>> import control
    >>> ss = control.ss([[0.9, 0.2], [0.0, 0.7]], [[1.0], [0.5]], [[1.0, 0.0]], [[0.0]], dt=0.1)
    >>> task = statespace_task(ss, R=[[0.1]], name="plant")
    >>> task.name, task.d, task.k, float(task.model.R[0, 0])
    ('plant', 2, 1, 0.1)
    """
    from ...io import from_statespace

    label = name if name is not None else getattr(ss, "name", None)
    return LQRTask(from_statespace(ss, Q=Q, R=R, Psi=Psi, Sigma0=Sigma0, name=label))
