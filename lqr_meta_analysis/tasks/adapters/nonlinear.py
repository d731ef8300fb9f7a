"""A task from a python-control ``NonlinearIOSystem`` (continuous time discretized by RK4)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import ValidationError
from .step import StepFunctionTask

__all__ = ["nonlinear_task", "rk4_step"]


def rk4_step(
    f: Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]],
    x: NDArray[np.float64],
    u: NDArray[np.float64],
    h: float,
) -> NDArray[np.float64]:
    """One classical Runge-Kutta step of ``dx/dt = f(x, u)`` of length ``h``, ``u`` held constant.

    .. math:: k_1 = f(x, u),\\ k_2 = f(x + \\tfrac h2 k_1, u),\\ k_3 = f(x + \\tfrac h2 k_2, u),\\
              k_4 = f(x + h k_3, u),\\quad x^+ = x + \\tfrac h6 (k_1 + 2k_2 + 2k_3 + k_4).

    For a linear ``f = A x + B u`` this is ``x^+ = T_4(hA) x + h S_4(hA) B u`` with the Taylor
    polynomials ``T_4(M) = sum_{j<=4} M^j / j!`` and ``S_4(M) = sum_{j<=3} M^j / (j+1)!``.
    """
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def nonlinear_task(
    sys: Any,
    *,
    dt: float | None = None,
    substeps: int = 1,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    Psi: ArrayLike | None = None,
    Sigma0: ArrayLike | None = None,
    initial_state: Callable[[np.random.Generator, int], ArrayLike] | None = None,
    vectorized: bool = False,
    params: dict[str, Any] | None = None,
    name: str | None = None,
) -> StepFunctionTask:
    """A task from a ``control.NonlinearIOSystem`` with Gaussian process noise and a quadratic cost.

    Discretization (continuous-time ``sys``, ``dt = 0``): a sampling period ``dt`` with the
    input held constant over it (zero-order hold on ``u``), integrated by ``substeps`` steps of
    the classical fourth-order Runge-Kutta method (:func:`rk4_step`, step ``dt / substeps``),
    then the noise is added:

    .. math:: x_{t+1} = \\Phi_{dt}(x_t, u_t) + w_t, \\quad w_t \\sim N(0, \\Psi),
              \\quad u_t = -K x_t,

    with ``Phi`` the RK4 approximation of the flow (local error ``O((dt/substeps)^5)``). A
    discrete-time ``sys`` (``dt > 0``) is used as is: ``x_{t+1} = updfcn(t, x_t, u_t) + w_t``.
    The state is ``sys``'s state (outputs are not used): write the model in deviations from
    the equilibrium to be stabilized, so that ``x = 0, u = 0`` is that equilibrium.

    Parameters
    ----------
    sys : control.NonlinearIOSystem
    dt : float
        Sampling period (required for continuous time; must equal ``sys.dt`` if given for a
        discrete-time system).
    substeps : int
        RK4 steps per period.
    Q, R : array_like, optional
        Stage cost ``x^T Q x + u^T R u`` (default identities).
    Psi : array_like, optional
        Process-noise covariance (default identity).
    Sigma0 : array_like, optional
        ``x_0 ~ N(0, Sigma0)`` (default identity), unless ``initial_state`` is given.
    initial_state : callable, optional
        ``initial_state(rng, N) -> (N, d)``.
    vectorized : bool
        ``sys.updfcn`` accepts ``x`` of shape ``(d, N)`` and ``u`` ``(k, N)`` (columns are
        rollouts) and returns ``(d, N)``; elementwise numpy code such as
        ``[x[1], -np.sin(x[0]) + u[0]]`` usually does. Default False: one call per rollout.
    params : dict, optional
        Passed to ``updfcn`` (default: ``sys.params``).
    name : str, optional
        Default ``sys.name``.

    Returns
    -------
    StepFunctionTask
        Model-free (no exact diagnostics), even for a linear ``sys``.

    Examples
    --------
    A damped linear oscillator, whose RK4 discretization is the linear system
    ``(T_4(h A_c), h S_4(h A_c) B_c)`` (:func:`rk4_step`):

    >>> import math, control
    >>> from lqr_meta_analysis import LQRSystem, expected_rollout_cost
    >>> Ac, Bc = np.array([[0.0, 1.0], [-1.0, -0.5]]), np.array([[0.0], [1.0]])
    >>> sys = control.nlsys(lambda t, x, u, p: Ac @ x + Bc @ u, None, states=2, inputs=1)
    >>> task = nonlinear_task(sys, dt=0.1, Psi=0.01 * np.eye(2), vectorized=True, name="osc")
    >>> M = 0.1 * Ac
    >>> Ad = sum(np.linalg.matrix_power(M, j) / math.factorial(j) for j in range(5))
    >>> Bd = 0.1 * sum(np.linalg.matrix_power(M, j) / math.factorial(j + 1) for j in range(4)) @ Bc
    >>> exact = expected_rollout_cost(LQRSystem(Ad, Bd, Psi=0.01 * np.eye(2)), np.zeros((1, 2)), 30)
    >>> out = task.rollout_costs(np.zeros((20000, 1, 2)), horizon=30, rng=0)
    >>> bool(abs(out.costs.mean() - exact) < 4 * out.costs.std() / np.sqrt(20000))
    True
    """
    import control

    if not isinstance(sys, control.NonlinearIOSystem):
        raise ValidationError(f"expected a control.NonlinearIOSystem, got {type(sys).__name__}")
    label = name if name is not None else str(sys.name)
    d, k = int(sys.nstates), int(sys.ninputs)
    p = dict(sys.params if params is None else params)
    upd = sys.updfcn
    if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
        raise ValidationError(f"task {label!r}: substeps must be a positive integer, got {substeps!r}")
    if sys.isctime(strict=True):
        if dt is None or not (np.isfinite(dt) and dt > 0):
            raise ValidationError(
                f"task {label!r}: a continuous-time system needs a sampling period dt > 0, got {dt!r}"
            )
    elif sys.isdtime(strict=True):
        if dt is not None and sys.dt is not True and dt != sys.dt:
            raise ValidationError(
                f"task {label!r}: dt = {dt!r} but the discrete-time system has dt = {sys.dt!r}"
            )
    else:
        raise ValidationError(f"task {label!r}: the system's timebase is unspecified (dt = {sys.dt!r})")
    discrete = sys.isdtime(strict=True)
    h = 0.0 if discrete or dt is None else float(dt) / int(substeps)

    if vectorized:

        def f(x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.asarray(upd(0.0, x.T, u.T, p), dtype=np.float64).reshape(d, -1).T

    else:

        def f(x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.stack(
                [np.asarray(upd(0.0, x[i], u[i], p), dtype=np.float64).reshape(d) for i in range(len(x))]
            )

    def step(x: NDArray[np.float64], u: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        if discrete:
            return f(x, u)
        for _ in range(int(substeps)):
            x = rk4_step(f, x, u, h)
        return x

    return StepFunctionTask(
        step,
        d=d,
        k=k,
        name=label,
        Q=Q,
        R=R,
        Psi=np.eye(d) if Psi is None else Psi,
        Sigma0=Sigma0,
        initial_state=initial_state,
        vectorized=True,
    )
