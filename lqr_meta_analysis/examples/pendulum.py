"""A family of Gymnasium pendulums balanced upright: a real external task set (needs gymnasium).

Each task is Gymnasium's ``Pendulum-v1`` with its mass ``m``, length ``l`` and gravity ``g``
changed, rolled out only through ``env.step`` (:class:`~lqr_meta_analysis.tasks.adapters.gym.GymTask`
on a ``SyncVectorEnv``), with the linear policy ``u = -K x`` on the state
``x = [theta, thetadot]`` (``theta = 0`` upright) recovered from the observation
``[cos theta, sin theta, thetadot]`` as ``theta = atan2(sin, cos)``. The stage cost is the
environment's negative reward ``theta^2 + 0.1 thetadot^2 + 0.001 u^2`` (angle wrapped to
``[-pi, pi)``; ``u`` after clipping).

What this family adds to ``Pendulum-v1``, and why (:class:`NearUpright`):

* the reset puts the pendulum near the upright equilibrium, ``theta_0 ~ N(0, THETA0_STD^2)``,
  ``thetadot_0 ~ N(0, OMEGA0_STD^2)`` (the environment's own reset is uniform over all angles,
  a swing-up problem no linear policy solves);
* Gaussian process noise ``w_t ~ N(0, diag(NOISE_STD)^2)`` is added to the state after each
  step (``Pendulum-v1`` is deterministic; the ergodic LQR setting of the paper, and the
  identification bound, assume noise), drawn from the environment's seeded ``np_random``;
* the time limit is raised to :data:`MAX_EPISODE_STEPS` so that long identification rollouts
  are not truncated.

Left as they are, and handled honestly: the torque is clipped by the environment to
``[-max_torque, max_torque] = [-2, 2]`` and the speed to ``[-8, 8]``; the step is Gymnasium's
semi-implicit Euler with ``dt = 0.05``,

.. math:: \\dot\\theta' = \\dot\\theta + \\Big(\\frac{3g}{2l}\\sin\\theta + \\frac{3}{ml^2}u\\Big) dt,
          \\qquad \\theta' = \\theta + \\dot\\theta' dt.

:func:`linearized` is its exact Jacobian at the upright equilibrium (no clipping active),

.. math:: A = \\begin{bmatrix} 1 + a\\,dt^2 & dt \\\\ a\\,dt & 1 \\end{bmatrix}, \\quad
          B = \\begin{bmatrix} b\\,dt^2 \\\\ b\\,dt \\end{bmatrix}, \\quad
          a = \\frac{3g}{2l},\\ b = \\frac{3}{ml^2},

with the cost's ``Q = diag(1, 0.1)``, ``R = 0.001`` and the noise ``Psi``: the model the
per-task LQR baseline and the "checked by the linearized models" criterion use. A policy
whose closed-loop Jacobian is Schur stable makes the upright equilibrium locally
asymptotically stable for the noiseless pendulum (Lyapunov's indirect method); the
clipping only limits the region of attraction, which the simulations measure.

Entry points for ``--tasks``: ``lqr_meta_analysis.examples.pendulum:tasks`` (the training
family) and ``...:heldout`` (pendulums not seen in training).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..systems import LQRSystem, SystemSet

__all__ = [
    "DT",
    "PendulumParams",
    "NearUpright",
    "family",
    "heldout",
    "linearized",
    "linearized_set",
    "make_task",
    "obs_to_state",
    "tasks",
]

#: Gymnasium's Pendulum-v1 time step and torque limit.
DT = 0.05
MAX_TORQUE = 2.0
#: Initial-state spread around upright (rad, rad/s).
THETA0_STD = 0.02
OMEGA0_STD = 0.05
#: Process-noise standard deviations added to (theta, thetadot) after each step.
NOISE_STD = (0.005, 0.02)
#: Time limit of the environments (steps).
MAX_EPISODE_STEPS = 100_000
#: Parameter ranges of the family: m, l, g uniform on these intervals.
RANGES = {"m": (0.7, 1.3), "l": (0.7, 1.3), "g": (9.0, 11.0)}
#: Environments stepped in lockstep per task (SyncVectorEnv).
NUM_ENVS = 50
#: Stage cost of Pendulum-v1's reward near upright.
Q = np.diag([1.0, 0.1])
R = np.array([[0.001]])


@dataclass(frozen=True)
class PendulumParams:
    """Mass ``m`` (kg), length ``l`` (m), gravity ``g`` (m/s^2) and a name."""

    m: float
    l: float  # noqa: E741 - the pendulum's length, as in Gymnasium
    g: float
    name: str


def family(n: int, *, seed: int) -> list[PendulumParams]:
    """``n`` pendulums with ``m, l, g`` drawn uniformly from :data:`RANGES`."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        m, l, g = (float(rng.uniform(*RANGES[key])) for key in ("m", "l", "g"))
        out.append(PendulumParams(m=round(m, 3), l=round(l, 3), g=round(g, 3), name=f"P{seed}-{i}"))
    return out


TRAIN = family(6, seed=1)
HELDOUT = family(4, seed=2)


def linearized(p: PendulumParams) -> LQRSystem:
    """The exact Jacobian of the Pendulum-v1 step at upright, with the family's Q, R, Psi, Sigma0."""
    a = 3.0 * p.g / (2.0 * p.l)
    b = 3.0 / (p.m * p.l**2)
    A = np.array([[1.0 + a * DT**2, DT], [a * DT, 1.0]])
    B = np.array([[b * DT**2], [b * DT]])
    Psi = np.diag(np.square(NOISE_STD))
    Sigma0 = np.diag([THETA0_STD**2, OMEGA0_STD**2])
    return LQRSystem(A, B, Q, R, Psi, Sigma0, name=p.name)


def linearized_set(params: list[PendulumParams]) -> SystemSet:
    return SystemSet([linearized(p) for p in params], name="pendulum-linearized")


def obs_to_state(obs: NDArray[Any]) -> NDArray[np.float64]:
    """``[cos theta, sin theta, thetadot]`` (batch) to ``[theta, thetadot]``."""
    o = np.asarray(obs, dtype=np.float64)
    return np.stack([np.arctan2(o[:, 1], o[:, 0]), o[:, 2]], axis=1)


def _gymnasium() -> Any:
    """The ``gymnasium`` module, or an ImportError that says how to install it."""
    try:
        import gymnasium
    except ModuleNotFoundError as exc:
        raise ImportError(
            "the pendulum examples need Gymnasium: pip install 'lqr-meta-analysis[gym]'"
        ) from exc
    return gymnasium


def _wrapper_class() -> Any:
    _gymnasium()  # a clear ImportError without it
    import gymnasium

    class _NearUpright(gymnasium.Wrapper):
        """Reset near upright, add Gaussian process noise after each step (module docstring)."""

        def reset(self, *, seed: int | None = None, options: dict | None = None):  # type: ignore[override]
            _, info = self.env.reset(seed=seed, options=options)
            env: Any = self.env.unwrapped
            z = env.np_random.standard_normal(2)
            env.state = np.array([THETA0_STD * z[0], OMEGA0_STD * z[1]])
            return env._get_obs(), info

        def step(self, action: Any):  # type: ignore[override]
            _, reward, terminated, truncated, info = self.env.step(action)
            env: Any = self.env.unwrapped
            env.state = env.state + np.asarray(NOISE_STD) * env.np_random.standard_normal(2)
            return env._get_obs(), reward, terminated, truncated, info

    return _NearUpright


def NearUpright(p: PendulumParams) -> Any:
    """One ``Pendulum-v1`` with the parameters ``p``, reset near upright, with process noise."""
    gymnasium = _gymnasium()

    env = gymnasium.make("Pendulum-v1", g=p.g, max_episode_steps=MAX_EPISODE_STEPS)
    pendulum: Any = env.unwrapped
    pendulum.m = p.m
    pendulum.l = p.l
    return _wrapper_class()(env)


def make_task(p: PendulumParams, *, num_envs: int = NUM_ENVS) -> Any:
    """The pendulum ``p`` as a task: :class:`~lqr_meta_analysis.tasks.adapters.gym.GymTask` on a
    ``SyncVectorEnv`` of ``num_envs`` copies; cost = the negative reward."""
    gymnasium = _gymnasium()

    from ..tasks.adapters.gym import GymTask

    env = gymnasium.vector.SyncVectorEnv([lambda: NearUpright(p) for _ in range(num_envs)])
    return GymTask(env, d=2, k=1, name=p.name, obs_to_state=obs_to_state)


def tasks() -> list[Any]:
    """The training family (``--tasks lqr_meta_analysis.examples.pendulum:tasks``)."""
    return [make_task(p) for p in TRAIN]


def heldout() -> list[Any]:
    """Pendulums not used in training (``--tasks lqr_meta_analysis.examples.pendulum:heldout``)."""
    return [make_task(p) for p in HELDOUT]
