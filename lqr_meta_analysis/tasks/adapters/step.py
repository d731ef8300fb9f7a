"""A task from a plain Python step function ``x_{t+1} = step(x_t, u_t, rng)``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..._core.validation import as_matrix, check_definite, check_symmetric
from ...errors import ValidationError
from ..loop import CostFunction, closed_loop_costs, closed_loop_trajectories, quadratic_cost
from ..protocol import DIVERGENCE_BOUND, RngLike, RolloutCosts, Trajectories, check_gains

__all__ = ["StepFunctionTask"]


def _psd(M: ArrayLike, label: str, n: int, name: str, *, strict: bool) -> NDArray[np.float64]:
    A = as_matrix(M, label, system=name, shape=(n, n))
    check_symmetric(A, label, system=name)
    A = 0.5 * A + 0.5 * A.T
    check_definite(A, label, system=name, strict=strict)
    return A


class StepFunctionTask:
    """A task from a step function: ``x_{t+1} = step(x_t, u_t, rng) (+ w_t)``, ``u_t = -K x_t``.

    Parameters
    ----------
    step : callable
        ``step(x, u, rng) -> x_next``. With ``vectorized=True`` (default) ``x`` has shape
        ``(N, d)``, ``u`` ``(N, k)`` (one row per rollout) and the result ``(N, d)``; with
        ``vectorized=False`` it is called once per rollout with ``x`` of shape ``(d,)`` and
        ``u`` ``(k,)``. ``rng`` is the rollout batch's generator, for noise of the user's own.
    d, k : int
        State and input dimensions.
    name : str
    Q, R : array_like, optional
        Quadratic stage cost ``g = x^T Q x + u^T R u`` (default identities); ignored if ``cost``
        is given.
    cost : callable, optional
        ``cost(x, u) -> g`` (vectorized as ``step``: shape ``(N,)``, or a float per call).
    Psi : array_like, optional
        Covariance of Gaussian process noise ``w_t`` added after each step (default: none,
        the step function is the whole dynamics).
    Sigma0 : array_like, optional
        ``x_0 ~ N(0, Sigma0)`` (default identity), unless ``initial_state`` is given.
    initial_state : callable, optional
        ``initial_state(rng, N) -> x_0`` of shape ``(N, d)``.
    vectorized : bool

    Notes
    -----
    The rollout cost is Algorithm 1's ``(1/l) sum_{t=1}^{l} g(x_t, u_t)`` (``x_0`` not counted),
    computed by :func:`lqr_meta_analysis.tasks.closed_loop_costs`; random numbers are drawn
    from the ``rng`` passed to ``rollout_costs`` in this order: ``x_0``, then per step whatever
    ``step`` draws, then ``w_t``. The task has no model (exact oracles need one).

    Examples
    --------
    A linear system as a step function, checked against the exact finite-horizon cost:

    >>> from lqr_meta_analysis import LQRSystem, expected_rollout_cost
    >>> A, B = np.array([[0.9, 0.2], [0.0, 0.7]]), np.array([[1.0], [0.5]])
    >>> task = StepFunctionTask(lambda x, u, rng: x @ A.T + u @ B.T, d=2, k=1, Psi=np.eye(2), name="lin")
    >>> K = np.array([[0.3, 0.1]])
    >>> out = task.rollout_costs(np.broadcast_to(K, (20000, 1, 2)), horizon=25, rng=0)
    >>> exact = expected_rollout_cost(LQRSystem(A, B), K, 25)
    >>> bool(abs(out.costs.mean() - exact) < 4 * out.costs.std() / np.sqrt(20000))
    True
    """

    def __init__(
        self,
        step: Callable[..., Any],
        *,
        d: int,
        k: int,
        name: str = "step",
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        cost: Callable[..., Any] | None = None,
        Psi: ArrayLike | None = None,
        Sigma0: ArrayLike | None = None,
        initial_state: Callable[[np.random.Generator, int], ArrayLike] | None = None,
        vectorized: bool = True,
    ) -> None:
        for label, v in (("d", d), ("k", k)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValidationError(f"task {name!r}: {label} must be a positive integer, got {v!r}")
        if not callable(step):
            raise TypeError(f"task {name!r}: step must be callable, got {type(step).__name__}")
        self.name, self.d, self.k = str(name), int(d), int(k)
        self.vectorized = bool(vectorized)
        self._step = step
        self._cost = cost
        self.Q = _psd(np.eye(d) if Q is None else Q, "Q", d, name, strict=False)
        self.R = _psd(np.eye(k) if R is None else R, "R", k, name, strict=False)
        self._L = None if Psi is None else np.linalg.cholesky(_psd(Psi, "Psi", d, name, strict=True))
        # a diagonal noise factor scales the normals instead of a matrix product
        self._L_diag = (
            None
            if self._L is None or np.count_nonzero(self._L - np.diag(np.diag(self._L)))
            else np.diag(self._L).copy()
        )
        self._L0 = np.linalg.cholesky(
            _psd(np.eye(d) if Sigma0 is None else Sigma0, "Sigma0", d, name, strict=True)
        )
        self._initial_state = initial_state

    def __repr__(self) -> str:
        return f"StepFunctionTask(name={self.name!r}, d={self.d}, k={self.k})"

    # ------------------------------------------------------------------ pieces
    def _x0(self, rng: np.random.Generator, N: int) -> NDArray[np.float64]:
        if self._initial_state is None:
            return rng.standard_normal((N, self.d)) @ self._L0.T
        x0 = np.asarray(self._initial_state(rng, N), dtype=np.float64)
        if x0.shape != (N, self.d):
            raise ValidationError(
                f"task {self.name!r}: initial_state returned shape {x0.shape}, expected ({N}, {self.d})"
            )
        return x0

    def _stepper(self, rng: np.random.Generator) -> Callable[[NDArray[np.float64], NDArray[np.float64]], Any]:
        f, L = self._step, self._L

        def step(x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
            if self.vectorized:
                nxt = np.asarray(f(x, u, rng), dtype=np.float64)
            else:
                nxt = np.stack(
                    [np.asarray(f(x[i], u[i], rng), dtype=np.float64).reshape(-1) for i in range(len(x))]
                )
            if self._L_diag is not None:
                w = rng.standard_normal(nxt.shape)
                if np.any(self._L_diag != 1.0):
                    w *= self._L_diag
                nxt = nxt + w
            elif L is not None:
                nxt = nxt + rng.standard_normal(nxt.shape) @ L.T
            return nxt

        return step

    def _stage_cost(self) -> CostFunction:
        c = self._cost
        if c is None:
            return quadratic_cost(self.Q, self.R)
        if self.vectorized:
            return cast("CostFunction", c)
        return lambda x, u: np.array([float(c(x[i], u[i])) for i in range(len(x))])

    # ------------------------------------------------------------------ protocol
    def rollout_costs(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        """Algorithm 1's rollout costs (see the class notes)."""
        rng = np.random.default_rng(rng)
        K = check_gains(K, self.k, self.d, name=self.name)
        return closed_loop_costs(
            self._stepper(rng),
            self._stage_cost(),
            self._x0(rng, K.shape[0]),
            K,
            horizon=horizon,
            divergence_bound=divergence_bound,
        )

    def rollout_trajectories(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike = None,
        input_noise: float = 0.0,
    ) -> Trajectories:
        """States, inputs and stage costs with ``u_t = -K x_t + input_noise e_t``."""
        rng = np.random.default_rng(rng)
        K = check_gains(K, self.k, self.d, name=self.name)
        return closed_loop_trajectories(
            self._stepper(rng),
            self._stage_cost(),
            self._x0(rng, K.shape[0]),
            K,
            horizon=horizon,
            input_noise=input_noise,
            rng=rng,
        )
