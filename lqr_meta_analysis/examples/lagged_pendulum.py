"""Inverted pendulums with an actuator lag and a saturating actuator: a nonlinear black-box family.

Each task is a torque-driven pendulum held upright (no cart), whose motor follows the command
through a first-order lag and saturates. The state is ``x = [theta, thetadot, tau]``
(``theta = 0`` upright; ``tau`` the torque the motor delivers), the input the commanded
torque ``u = -K x``, so ``d = 3``, ``k = 1``. One step of length :data:`DT` is

.. math::
    \\dot\\theta' &= \\dot\\theta + dt \\Big(\\frac{g}{l}\\sin\\theta - c\\,\\dot\\theta
                   + \\frac{\\tau}{m l^2}\\Big), \\qquad \\theta' = \\theta + dt\\,\\dot\\theta', \\\\
    \\tau' &= a\\,\\tau + (1 - a)\\,\\sigma(u), \\quad a = e^{-dt/T}, \\quad
              \\sigma(u) = u_{\\max} \\tanh(u / u_{\\max}),

(semi-implicit Euler for the pendulum, the exact zero-order-hold step of the lag ``T``), then
Gaussian process noise ``w_t ~ N(0, Psi)`` is added. The tasks are
:class:`~lqr_meta_analysis.tasks.adapters.step.StepFunctionTask` objects: rollouts only,
no model. Parameters (mass ``m``, length ``l``, damping rate ``c``, lag ``T``) are drawn
around one nominal pendulum, as in a "similar systems" family (:data:`RANGES`).

:func:`linearized` gives the exact Jacobians at the upright equilibrium ``x = 0, u = 0``
(``sin' = tanh' = 1`` there), **for evaluation only** (``J_i(K) / J_i^*`` of the
linearizations):

.. math::
    A = \\begin{bmatrix} 1 + \\alpha\\,dt^2 & dt (1 - c\\,dt) & \\beta\\,dt^2 \\\\
                         \\alpha\\,dt & 1 - c\\,dt & \\beta\\,dt \\\\ 0 & 0 & a \\end{bmatrix},
    \\quad B = \\begin{bmatrix} 0 \\\\ 0 \\\\ 1 - a \\end{bmatrix}, \\quad
    \\alpha = \\frac{g}{l},\\ \\beta = \\frac{1}{m l^2}.

:data:`K0` stabilizes every linearization (``rho`` 0.956-0.963, held-out ones included) at a
mean ``J/J*`` of 1.40 on the training ones (1.09-1.90): a start gain worth improving.
:data:`K_SLOW` is a gain just outside the stable set of the heaviest pendulum
(``rho = 1.0047``): a 50-step rollout probe passes it (``1.0047^50 = 1.26``, far below a
growth factor of 10), yet that pendulum falls over within 2000 steps. This is the
slow failure mode a model-free learner must not call stable.

Entry points for ``--tasks``: ``lqr_meta_analysis.examples.lagged_pendulum:tasks`` (five
training pendulums) and ``...:heldout`` (three more). For ``identify --excite-gain`` or
``train --gain``, write :data:`K0` to a file first (the open loop is unstable)::

    python -c "from lqr_meta_analysis.examples import lagged_pendulum as lp; \\
               from lqr_meta_analysis.io import save_gain; save_gain(lp.K0, 'k0.json')"
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..systems import SystemSet
from ..tasks.adapters.step import StepFunctionTask
from ._family import StepFamily

__all__ = [
    "DT",
    "U_MAX",
    "K0",
    "K_SLOW",
    "LaggedPendulum",
    "TRAIN",
    "HELDOUT",
    "family",
    "step",
    "linearized",
    "make_task",
    "tasks",
    "heldout",
]

#: Sampling period (s) and gravity (m/s^2).
DT = 0.02
G = 9.81
#: Actuator saturation (N m): the delivered torque command is ``U_MAX tanh(u / U_MAX)``.
U_MAX = 3.0
#: Parameter ranges of the family (uniform): mass (kg), length (m), damping rate (1/s), lag (s).
RANGES = {"m": (0.8, 1.2), "l": (0.8, 1.2), "c": (0.05, 0.2), "T": (0.05, 0.15)}
#: Stage cost ``x^T Q x + u^T R u``.
Q = np.diag([1.0, 0.1, 0.01])
R = np.array([[0.1]])
#: Process-noise standard deviations of (theta, thetadot, tau) per step; ``Psi = diag(.)^2``.
NOISE_STD = (0.001, 0.01, 0.01)
#: Initial-state standard deviations; ``Sigma0 = diag(.)^2``.
X0_STD = (0.005, 0.02, 0.005)


@dataclass(frozen=True)
class LaggedPendulum:
    """Mass ``m`` (kg), length ``l`` (m), damping rate ``c`` (1/s), actuator lag ``T`` (s), name."""

    m: float
    l: float  # noqa: E741 - the pendulum's length
    c: float
    T: float
    name: str


def family(n: int, *, seed: int, prefix: str = "LP") -> list[LaggedPendulum]:
    """``n`` pendulums with ``m, l, c, T`` drawn uniformly from :data:`RANGES` (rounded to 3 digits)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        m, l, c, T = (round(float(rng.uniform(*RANGES[key])), 3) for key in ("m", "l", "c", "T"))
        out.append(LaggedPendulum(m=m, l=l, c=c, T=T, name=f"{prefix}{seed}-{i}"))
    return out


TRAIN = family(5, seed=5)
HELDOUT = family(3, seed=6)

#: Start gain: stabilizes every linearization of :data:`TRAIN` and :data:`HELDOUT`.
K0 = np.array([[31.0, 11.5, 0.3]])
#: Just outside the stable set of ``TRAIN[0]`` (``rho = 1.0047``); stable on the others.
K_SLOW = np.array([[15.0, 5.0, 0.3]])


def step(p: LaggedPendulum, x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """One noiseless step of pendulum ``p`` (module docstring), rows of ``x`` (N, 3), ``u`` (N, 1)."""
    theta, omega, tau = x[:, 0], x[:, 1], x[:, 2]
    a = np.exp(-DT / p.T)
    omega_next = omega + DT * (G / p.l * np.sin(theta) - p.c * omega + tau / (p.m * p.l**2))
    tau_next = a * tau + (1.0 - a) * U_MAX * np.tanh(u[:, 0] / U_MAX)
    return np.stack([theta + DT * omega_next, omega_next, tau_next], axis=1)


def _jacobians(p: LaggedPendulum) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    alpha, beta, a = G / p.l, 1.0 / (p.m * p.l**2), np.exp(-DT / p.T)
    A = np.array(
        [
            [1.0 + alpha * DT**2, DT * (1.0 - p.c * DT), beta * DT**2],
            [alpha * DT, 1.0 - p.c * DT, beta * DT],
            [0.0, 0.0, a],
        ]
    )
    B = np.array([[0.0], [0.0], [1.0 - a]])
    return A, B


_FAMILY = StepFamily("lagged-pendulum", step, _jacobians, Q, R, noise_std=NOISE_STD, x0_std=X0_STD)


def linearized(params: Sequence[LaggedPendulum] | None = None) -> SystemSet:
    """The exact Jacobians at upright of ``params`` (default :data:`TRAIN`), with the tasks' Q, R,
    Psi, Sigma0: for evaluating a gain (``J_i(K) / J_i^*``), not for training."""
    return _FAMILY.linearized(TRAIN if params is None else params)


def make_task(p: LaggedPendulum) -> StepFunctionTask:
    """Pendulum ``p`` as a step-function task with the family's noise, cost and initial state."""
    return _FAMILY.task(p)


def tasks() -> list[StepFunctionTask]:
    """The training family (``--tasks lqr_meta_analysis.examples.lagged_pendulum:tasks``)."""
    return _FAMILY.tasks(TRAIN)


def heldout() -> list[StepFunctionTask]:
    """Pendulums not used in training (``--tasks lqr_meta_analysis.examples.lagged_pendulum:heldout``)."""
    return _FAMILY.tasks(HELDOUT)
