"""Active magnetic bearings with a coil lag and a saturating amplifier: a nonlinear black-box family.

Each task is one axis of a rotor levitated between two opposing electromagnets (differential
driving: bias current ``i_0`` plus and minus the control current), sampled at
:data:`DT` = 10 ms. The state is ``x = [y, v, i]``: the rotor's displacement ``y`` in units of
the nominal air gap ``g_0``, its velocity ``v`` in units of ``g_0`` :data:`W_N` per second, and
the control current ``i`` in units of ``i_0``; the input ``u = -K x`` is the amplifier's
command, so ``d = 3``, ``k = 1``. Between samples the plant is integrated by :data:`SUBSTEPS`
semi-implicit Euler substeps of length ``h = DT / SUBSTEPS``, the command held:

.. math::
    v' &= v + h \\Big(\\frac{\\omega^2}{4 \\omega_N} \\varphi(y, i) - c\\,v\\Big), \\qquad
    y' = y + h\\,\\omega_N\\,v', \\qquad
    i' = a\\,i + (1 - a)\\,\\sigma(g u), \\quad a = e^{-h/T}, \\\\
    \\varphi(y, i) &= \\frac{(1 + i)^2}{(1 - y)^2} - \\frac{(1 - i)^2}{(1 + y)^2}, \\qquad
    \\sigma(s) = i_{\\max} \\tanh(s / i_{\\max}),

(the force of the two magnets over the rotor's mass; ``omega`` the open-loop unstable rate,
``c`` a damping rate, ``T`` the coil's time constant, ``g`` the amplifier's gain, the exact
zero-order-hold step of the lag). ``phi`` is odd, ``phi(-y, -i) = -phi(y, i)``, and
``phi = 4 (y + i) + 8 y^3 + 12 i y^2 + 4 i^2 y + ...``: the force is linear to within 1 % for
``|y|, |i| <= 0.05`` and stiffens towards the magnets (``phi(y, 0) / 4y`` is 1.085 at
``y = 0.2``, 1.78 at ``y = 0.5``); the amplifier saturates for ``|g u| >~ 0.3``. A
retainer bearing stops the rotor at ``|y| =`` :data:`Y_TOUCHDOWN` (inelastic: the velocity is
set to 0). After each sample Gaussian process noise ``w_t ~ N(0, Psi)`` is added. The tasks are
:class:`~lqr_meta_analysis.tasks.adapters.step.StepFunctionTask` objects: rollouts only, no
model. Parameters (``omega``, ``c``, ``T``, ``g``) are drawn around one nominal bearing, as in
a "similar systems" family (:data:`RANGES`).

:func:`linearized` gives the exact Jacobians of the sampled map at ``x = 0, u = 0``, **for
evaluation only** (``J_i(K) / J_i^*`` of the linearizations). With ``J_x, J_u`` those of one
substep (``phi_y = phi_i = 4``, ``sigma' = 1`` at 0),

.. math::
    J_x = \\begin{bmatrix} 1 + \\omega^2 h^2 & \\omega_N h (1 - c h) & \\omega^2 h^2 \\\\
                          \\omega^2 h / \\omega_N & 1 - c h & \\omega^2 h / \\omega_N \\\\
                          0 & 0 & a \\end{bmatrix}, \\quad
    J_u = \\begin{bmatrix} 0 \\\\ 0 \\\\ (1 - a) g \\end{bmatrix}, \\qquad
    A = J_x^{n}, \\quad B = \\sum_{j=0}^{n-1} J_x^j J_u

(``n = SUBSTEPS``; every substep of the equilibrium stays at 0, so the chain rule gives these
products).

:data:`K0` stabilizes every linearization (``rho`` 0.80-0.90, held-out ones included) at a
mean ``J/J*`` of 1.44 on the training ones (1.17-1.82): a cautious start gain (about 0.68 times
the mean of the LQR gains) worth improving; the best common gain has a mean ratio of 1.025. Its
closed loops are well damped, which is what lets
:func:`~lqr_meta_analysis.learning.iterate_check.check_iterate` certify it from 16 rollouts x
200 steps per task (from the second check on at the default ``check_input_noise = 0.1``, from
the first at 0.2), unlike :mod:`.lagged_pendulum`, whose 20 ms closed loops have poles near the
unit circle. :data:`K_SLOW` is a gain just outside the stable set of the bearing with the
weakest amplifier (``rho = 1.0041`` on ``TRAIN[0]``, a real pole: the rotor drifts; ``rho <=
0.984`` on the others): a 16 x 50-step rollout probe passes it (``1.0041^50 = 1.23``, below a
growth factor of 10), yet that rotor touches down on its retainer bearing within 80-400 steps,
the drift sped up by the stiffening force. This is the slow failure mode a model-free learner
must not call stable.

Entry points for ``--tasks``: ``lqr_meta_analysis.examples.magnetic_bearing:tasks`` (five
training bearings) and ``...:heldout`` (three more). The open loop is unstable: for ``train
--gain`` write :data:`K0` to a file first::

    python -c "from lqr_meta_analysis.examples import magnetic_bearing as mb; \\
               from lqr_meta_analysis.io import save_gain; save_gain(mb.K0, 'k0.json')"

The excitation of ``lqr-meta identify`` and of ``steps = "auto"`` (``input_noise = 1``, a
command of ``g u ~ 0.03`` bias currents) keeps the rotor near the centre, where the residual
tests see a linear plant.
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
    "SUBSTEPS",
    "W_N",
    "I_MAX",
    "Y_TOUCHDOWN",
    "RANGES",
    "K0",
    "K_SLOW",
    "MagneticBearing",
    "TRAIN",
    "HELDOUT",
    "family",
    "step",
    "linearized",
    "make_task",
    "tasks",
    "heldout",
]

#: Sampling period (s) and integration substeps per sample.
DT = 0.01
SUBSTEPS = 5
#: Velocity unit: ``g_0 W_N`` per second (rad/s; the nominal ``omega``).
W_N = 40.0
#: Amplifier saturation, in units of the bias current: the delivered command is ``I_MAX tanh(g u / I_MAX)``.
I_MAX = 0.8
#: The retainer bearing's clearance, in units of the air gap.
Y_TOUCHDOWN = 0.5
#: Parameter ranges of the family (uniform): open-loop unstable rate ``omega`` (rad/s), damping
#: rate ``c`` (1/s), coil time constant ``T`` (s), amplifier gain ``g`` (bias currents per unit command).
RANGES = {"omega": (36.0, 44.0), "c": (1.0, 4.0), "T": (0.008, 0.015), "g": (0.03, 0.037)}
#: Stage cost ``x^T Q x + u^T R u``.
Q = np.eye(3)
R = np.array([[1e-3]])
#: Process-noise standard deviations of (y, v, i) per sample; ``Psi = diag(.)^2``.
NOISE_STD = (0.002, 0.002, 0.002)
#: Initial-state standard deviations; ``Sigma0 = diag(.)^2``.
X0_STD = (0.005, 0.005, 0.005)


@dataclass(frozen=True)
class MagneticBearing:
    """Open-loop unstable rate ``omega`` (rad/s), damping rate ``c`` (1/s), coil time constant
    ``T`` (s), amplifier gain ``g``, name."""

    omega: float
    c: float
    T: float
    g: float
    name: str


def family(n: int, *, seed: int, prefix: str = "MB") -> list[MagneticBearing]:
    """``n`` bearings with ``omega, c, T, g`` drawn uniformly from :data:`RANGES` (rounded to 4 digits)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        omega, c, T, g = (float(f"{rng.uniform(*RANGES[key]):.4g}") for key in ("omega", "c", "T", "g"))
        out.append(MagneticBearing(omega=omega, c=c, T=T, g=g, name=f"{prefix}{seed}-{i}"))
    return out


TRAIN = family(5, seed=11)
HELDOUT = family(3, seed=12)

#: Start gain: stabilizes every linearization of :data:`TRAIN` and :data:`HELDOUT`.
K0 = np.array([[61.0, 57.0, 20.0]])
#: Just outside the stable set of ``TRAIN[0]`` (``rho = 1.0058``, a real pole); stable on the others.
K_SLOW = np.array([[43.0, 30.0, 10.0]])


def step(p: MagneticBearing, x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """One noiseless sample of bearing ``p`` (module docstring), rows of ``x`` (N, 3), ``u`` (N, 1)."""
    h = DT / SUBSTEPS
    a = np.exp(-h / p.T)
    y, v, i = x[:, 0], x[:, 1], x[:, 2]
    drive = (1.0 - a) * I_MAX * np.tanh(p.g * u[:, 0] / I_MAX)
    force = p.omega**2 / (4.0 * W_N)
    for _ in range(SUBSTEPS):
        phi = (1.0 + i) ** 2 / (1.0 - y) ** 2 - (1.0 - i) ** 2 / (1.0 + y) ** 2
        v = v + h * (force * phi - p.c * v)
        y = y + h * W_N * v
        i = a * i + drive
        down = np.abs(y) >= Y_TOUCHDOWN
        if down.any():  # the retainer bearing: an inelastic stop
            y = np.where(down, np.sign(y) * Y_TOUCHDOWN, y)
            v = np.where(down, 0.0, v)
    return np.stack([y, v, i], axis=1)


def _jacobians(p: MagneticBearing) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    h = DT / SUBSTEPS
    a, w2 = np.exp(-h / p.T), p.omega**2
    Jx = np.array(
        [
            [1.0 + w2 * h * h, W_N * h * (1.0 - p.c * h), w2 * h * h],
            [w2 * h / W_N, 1.0 - p.c * h, w2 * h / W_N],
            [0.0, 0.0, a],
        ]
    )
    Ju = np.array([[0.0], [0.0], [(1.0 - a) * p.g]])
    A, B = np.eye(3), np.zeros((3, 1))
    for _ in range(SUBSTEPS):  # B = sum_j Jx^j Ju, A = Jx^n
        B = B + A @ Ju
        A = Jx @ A
    return A, B


_FAMILY = StepFamily("magnetic-bearing", step, _jacobians, Q, R, noise_std=NOISE_STD, x0_std=X0_STD)


def linearized(params: Sequence[MagneticBearing] | None = None) -> SystemSet:
    """The exact Jacobians at the centre of ``params`` (default :data:`TRAIN`), with the tasks'
    Q, R, Psi, Sigma0: for evaluating a gain (``J_i(K) / J_i^*``), not for training."""
    return _FAMILY.linearized(TRAIN if params is None else params)


def make_task(p: MagneticBearing) -> StepFunctionTask:
    """Bearing ``p`` as a step-function task with the family's noise, cost and initial state."""
    return _FAMILY.task(p)


def tasks() -> list[StepFunctionTask]:
    """The training family (``--tasks lqr_meta_analysis.examples.magnetic_bearing:tasks``)."""
    return _FAMILY.tasks(TRAIN)


def heldout() -> list[StepFunctionTask]:
    """Bearings not used in training (``--tasks lqr_meta_analysis.examples.magnetic_bearing:heldout``)."""
    return _FAMILY.tasks(HELDOUT)
