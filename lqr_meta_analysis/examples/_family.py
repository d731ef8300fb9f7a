"""A family of step-function tasks: one noiseless step ``step(p, x, u)`` and a list of ``p``.

The glue shared by :mod:`.lagged_pendulum` and :mod:`.magnetic_bearing`: each parameter set
``p`` (anything with a ``name``) becomes a
:class:`~lqr_meta_analysis.tasks.adapters.step.StepFunctionTask` with the family's stage cost
``Q, R``, process noise ``Psi = diag(noise_std)^2`` and initial state ``Sigma0 =
diag(x0_std)^2``, and its exact Jacobians at ``x = 0, u = 0`` an
:class:`~lqr_meta_analysis.systems.LQRSystem` with the same ``Q, R, Psi, Sigma0`` (for
evaluating a gain, ``J_i(K) / J_i^*``, not for training). Not in the paper.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from ..systems import LQRSystem, SystemSet
from ..tasks.adapters.step import StepFunctionTask

__all__ = ["StepFamily"]


class _Named(Protocol):
    @property
    def name(self) -> str: ...


P = TypeVar("P", bound=_Named)
Array = NDArray[np.float64]


@dataclass(frozen=True)
class StepFamily(Generic[P]):
    """Step-function tasks and their linearizations from parameter sets ``p`` (module docstring).

    Parameters
    ----------
    name : str
        The family's name; :meth:`linearized` is the set ``f"{name}-linearized"``.
    step : callable
        ``step(p, x, u) -> x_next``, noiseless, rows of ``x`` (N, d) and ``u`` (N, k).
    jacobians : callable
        ``jacobians(p) -> (A, B)``, the exact Jacobians of ``step(p, ., .)`` at ``x = 0, u = 0``.
    Q, R : ndarray
        Stage cost ``x^T Q x + u^T R u`` (``d = Q.shape[0]``, ``k = R.shape[0]``).
    noise_std, x0_std : tuple of float
        Standard deviations of the process noise per step and of the initial state.
    """

    name: str
    step: Callable[[P, Array, Array], Array]
    jacobians: Callable[[P], tuple[Array, Array]]
    Q: Array
    R: Array
    noise_std: tuple[float, ...]
    x0_std: tuple[float, ...]

    @property
    def Psi(self) -> Array:
        """Process-noise covariance ``diag(noise_std)^2``."""
        return np.diag(np.square(self.noise_std))

    @property
    def Sigma0(self) -> Array:
        """Initial-state covariance ``diag(x0_std)^2``."""
        return np.diag(np.square(self.x0_std))

    def task(self, p: P) -> StepFunctionTask:
        """Parameter set ``p`` as a step-function task with the family's noise, cost and initial state."""
        step = self.step
        return StepFunctionTask(
            lambda x, u, rng: step(p, x, u),
            d=self.Q.shape[0],
            k=self.R.shape[0],
            name=p.name,
            Q=self.Q,
            R=self.R,
            Psi=self.Psi,
            Sigma0=self.Sigma0,
        )

    def tasks(self, params: Iterable[P]) -> list[StepFunctionTask]:
        """:meth:`task` of every parameter set, in order."""
        return [self.task(p) for p in params]

    def linearized(self, params: Iterable[P]) -> SystemSet:
        """The exact Jacobians of ``params`` with the tasks' ``Q, R, Psi, Sigma0``."""
        systems = [
            LQRSystem(*self.jacobians(p), self.Q, self.R, self.Psi, self.Sigma0, name=p.name) for p in params
        ]
        return SystemSet(systems, name=f"{self.name}-linearized")
