"""A task from a Gymnasium environment (optional extra ``gym``; gymnasium is imported lazily)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..._core.validation import as_matrix
from ...errors import ValidationError
from .._loop_kernels import linear_policy
from ..loop import quadratic_cost
from ..protocol import DIVERGENCE_BOUND, RngLike, RolloutCosts, Trajectories, check_gains, check_horizon

__all__ = ["GymTask", "set_classic_control_state"]


def _initial_rng(seed: int) -> np.random.Generator:
    """The generator of ``initial_state`` on a replayed path: a child of ``seed``, independent of
    ``np.random.default_rng(seed)``, the environment's own ``np_random`` after ``reset(seed=seed)``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))


def set_classic_control_state(env: Any, states: NDArray[np.float64]) -> NDArray[np.float64]:
    """Put each (sub-)environment in the state ``states[i]`` and return the observations.

    For the Gymnasium classic-control environments (and any environment keeping its state in
    ``env.unwrapped.state``): assigns ``unwrapped.state`` and returns ``unwrapped._get_obs()``
    where it exists, else the state itself. A vector environment must be a ``SyncVectorEnv``
    (its ``envs``); for others pass your own ``set_state``.
    """
    if hasattr(env, "num_envs"):
        if not hasattr(env, "envs"):
            raise ValidationError(
                f"cannot set the state of a {type(env).__name__}: pass set_state=... (or use SyncVectorEnv)"
            )
        envs = list(env.envs)
    else:
        envs = [env]
    obs = []
    for e, s in zip(envs, states, strict=True):
        u = e.unwrapped
        u.state = np.array(s, dtype=np.float64)
        obs.append(np.asarray(u._get_obs() if hasattr(u, "_get_obs") else u.state, dtype=np.float64))
    return np.stack(obs)


class GymTask:
    """A Gymnasium environment (or vector environment) as a task, with the policy ``u = -K x``.

    Parameters
    ----------
    env : gymnasium.Env or gymnasium.vector.VectorEnv
        A vector environment runs ``num_envs`` rollouts at a time; a plain one, one.
    d, k : int
        Dimensions of the state ``x = obs_to_state(obs)`` and of ``u``.
    name : str
    obs_to_state : callable, optional
        ``obs_to_state(obs) -> x`` on a batch: ``obs`` of shape ``(n, *observation_shape)``
        (``n = 1`` for a plain environment) to ``(n, d)``. Default: the observation itself.
    action_map : callable, optional
        ``action_map(u) -> action`` on a batch ``(n, k)`` (e.g. clipping or scaling to the
        action space). Default: ``u`` as is. A plain environment gets ``action[0]``.
    Q, R : array_like, optional
        If either is given, the stage cost is ``x^T Q x + u^T R u`` (the other defaults to the
        identity), on ``x`` and the unmapped ``u``.
    cost : callable, optional
        ``cost(x, u) -> g`` on batches ``(n, d)``, ``(n, k)``. Without ``cost``, ``Q`` or
        ``R`` the stage cost is the negative reward of the step taken at ``x_t``.
    initial_state : callable, optional
        ``initial_state(rng, n) -> states`` of shape ``(n, m)``: the environments' internal
        states right after ``reset`` are replaced by these (by ``set_state``). Default: the
        environment's own reset distribution (seeded from ``rng``).
    set_state : callable, optional
        ``set_state(env, states) -> obs`` (batch); default :func:`set_classic_control_state`.

    Notes
    -----
    Each batch of rollouts resets the environment(s) with seeds drawn from ``rng``, so a rollout
    depends only on ``rng`` (and the environment). :meth:`common_noise_costs` replays seeds
    (common random numbers, the estimators' ``common_noise``). The rollout cost is Algorithm 1's
    ``(1/l) sum_{t=1}^{l} g_t`` with ``g_t`` the stage cost at ``x_t`` (the step at ``x_0`` is
    not counted; with the reward as cost this takes ``l + 1`` calls of ``env.step``). An episode
    that *terminates* before its last needed step is flagged diverged (e.g. a pole that fell);
    one that is *truncated* (a time limit shorter than the horizon) is an error. A stage cost
    above ``divergence_bound`` or not finite also flags the rollout. No model: model-free.

    Examples
    --------
    A linear environment, checked against the exact finite-horizon cost:

    >>> import gymnasium
    >>> from lqr_meta_analysis import LQRSystem, expected_rollout_cost
    >>> class Linear(gymnasium.Env):
    ...     observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    ...     action_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    ...     def reset(self, *, seed=None, options=None):
    ...         super().reset(seed=seed)
    ...         self.x = self.np_random.standard_normal(1)
    ...         return self.x.copy(), {}
    ...     def step(self, u):
    ...         reward = -float(self.x @ self.x + u @ u)
    ...         self.x = 0.8 * self.x + u + self.np_random.standard_normal(1)
    ...         return self.x.copy(), reward, False, False, {}
    >>> task = GymTask(Linear(), d=1, k=1, name="linear")
    >>> out = task.rollout_costs(np.full((1000, 1, 1), 0.3), horizon=10, rng=0)
    >>> exact = expected_rollout_cost(LQRSystem([[0.8]], [[1.0]]), [[0.3]], 10)
    >>> bool(abs(out.costs.mean() - exact) < 4 * out.costs.std() / np.sqrt(1000))
    True
    """

    def __init__(
        self,
        env: Any,
        *,
        d: int,
        k: int,
        name: str = "gym",
        obs_to_state: Callable[[Any], ArrayLike] | None = None,
        action_map: Callable[[NDArray[np.float64]], Any] | None = None,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        cost: Callable[[NDArray[np.float64], NDArray[np.float64]], ArrayLike] | None = None,
        initial_state: Callable[[np.random.Generator, int], ArrayLike] | None = None,
        set_state: Callable[[Any, NDArray[np.float64]], ArrayLike] | None = None,
    ) -> None:
        for label, v in (("d", d), ("k", k)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValidationError(f"task {name!r}: {label} must be a positive integer, got {v!r}")
        self.env = env
        self.name, self.d, self.k = str(name), int(d), int(k)
        self.vector = hasattr(env, "num_envs")
        self.num_envs = int(env.num_envs) if self.vector else 1
        self._obs_to_state = obs_to_state
        self._action_map = action_map
        self._initial_state = initial_state
        self._set_state = set_state if set_state is not None else set_classic_control_state
        if cost is not None:
            self._cost: Callable[[NDArray[np.float64], NDArray[np.float64]], ArrayLike] | None = cost
        elif Q is not None or R is not None:
            Qm = as_matrix(np.eye(d) if Q is None else Q, "Q", system=name, shape=(d, d))
            Rm = as_matrix(np.eye(k) if R is None else R, "R", system=name, shape=(k, k))
            self._cost = quadratic_cost(Qm, Rm)
        else:
            self._cost = None  # negative reward

    def __repr__(self) -> str:
        return f"GymTask(name={self.name!r}, d={self.d}, k={self.k}, num_envs={self.num_envs})"

    # ------------------------------------------------------------------ env plumbing
    def _state(self, obs: Any) -> NDArray[np.float64]:
        o = np.asarray(obs, dtype=np.float64)
        if not self.vector:
            o = o[None]
        x = o if self._obs_to_state is None else np.asarray(self._obs_to_state(o), dtype=np.float64)
        if x.shape != (self.num_envs, self.d):
            raise ValidationError(
                f"task {self.name!r}: the state from the observation has shape {x.shape}, "
                f"expected ({self.num_envs}, {self.d})"
            )
        return x

    def _reset(self, rng: np.random.Generator, seeds: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
        """Reset with ``seeds`` (one per environment; drawn from ``rng`` when ``None``)."""
        replay = seeds is not None
        if seeds is None:
            seeds = rng.integers(0, 2**31 - 1, size=self.num_envs)
        if self.vector:
            obs, _ = self.env.reset(seed=[int(s) for s in seeds])
        else:
            obs, _ = self.env.reset(seed=int(seeds[0]))
        if self._initial_state is not None:
            if replay:  # each environment's initial state from its own seed (a stream apart from
                # the environment's np_random, which Gymnasium seeds with default_rng(seed) itself)
                states = np.concatenate(
                    [np.asarray(self._initial_state(_initial_rng(int(s)), 1), dtype=np.float64)
                     for s in seeds]
                )
            else:
                states = np.asarray(self._initial_state(rng, self.num_envs), dtype=np.float64)
            obs = self._set_state(self.env, states)
            if not self.vector:
                obs = np.asarray(obs)[0]
        return self._state(obs)

    def _step(self, u: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], Any, Any]:
        a = u if self._action_map is None else self._action_map(u)
        if self.vector:
            obs, r, term, trunc, _ = self.env.step(a)
        else:
            obs, r, term, trunc, _ = self.env.step(np.asarray(a)[0])
        n = self.num_envs
        return (
            self._state(obs),
            np.asarray(r, dtype=np.float64).reshape(n),
            np.asarray(term, dtype=bool).reshape(n),
            np.asarray(trunc, dtype=bool).reshape(n),
        )

    def _batch(
        self,
        K: NDArray[np.float64],
        horizon: int,
        rng: np.random.Generator,
        *,
        record: bool,
        input_noise: float,
        seeds: NDArray[np.int64] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
        """One batch of ``num_envs`` rollouts: stage costs ``G (n, l+1)``, ``ended (n,)`` (terminated
        before the last needed step), states ``X (n, l+1, d)``, inputs ``U (n, l, k)``; NaN where
        not computed or after an episode ended.

        ``record``: ``g_0 .. g_{l-1}`` and ``l`` steps; otherwise ``g_1 .. g_l`` (``l + 1`` steps
        with the reward as cost, since the reward of step ``t`` is ``g_t``).
        """
        l = horizon
        n = self.num_envs
        reward_cost = self._cost is None
        n_steps = l + 1 if reward_cost and not record else l
        G = np.full((n, l + 1), np.nan)
        X = np.full((n, l + 1, self.d), np.nan)
        U = np.full((n, l, self.k), np.nan)
        ended = np.zeros(n, dtype=bool)
        x = self._reset(rng, seeds)
        with np.errstate(over="ignore", invalid="ignore"):
            for t in range(l + 1):
                live = ~ended
                u = linear_policy(K, x)
                if input_noise and t < l:
                    u = u + input_noise * rng.standard_normal(u.shape)
                X[live, t] = x[live]
                if t < l:
                    U[live, t] = u[live]
                if not reward_cost and (t < l if record else t >= 1):
                    g = np.asarray(self._cost(x, u), dtype=np.float64).reshape(n)  # type: ignore[misc]
                    G[live, t] = g[live]
                if t >= n_steps:
                    break
                x, r, term, trunc = self._step(u)
                if reward_cost:
                    G[live, t] = -r[live]
                if t < n_steps - 1:
                    cut = trunc & ~term & live
                    if cut.any():
                        raise ValidationError(
                            f"task {self.name!r}: the environment truncated an episode after {t + 1} steps, "
                            f"but a rollout of horizon {l} needs {n_steps} steps (raise the time limit, "
                            "e.g. gymnasium.make(..., max_episode_steps=...))"
                        )
                    ended |= term
                    if ended.all():
                        break
        return G, ended, X, U

    # ------------------------------------------------------------------ protocol
    def rollout_costs(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        """Algorithm 1's rollout costs, ``num_envs`` rollouts per batch (class notes)."""
        return self._costs(K, horizon, rng, divergence_bound, None)

    def common_noise_costs(
        self,
        K: NDArray[np.float64],
        *,
        paths: NDArray[np.int64],
        horizon: int,
        rng: RngLike = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        """``rollout_costs`` where rollouts with equal ``paths[n]`` reset with the same seed.

        Common random numbers by replay: path ``p`` resets its environment with a seed drawn
        once per call for ``p`` (and, with ``initial_state``, draws its initial state from a
        child stream of that seed, independent of the environment's own draws). Rollouts on one
        path then share ``x_0`` and the noise exactly when the environment's randomness comes
        only from its ``np_random`` seeded by ``reset(seed=...)``, as the Gymnasium API asks; an
        environment with other sources of randomness gets correlated instead of common noise
        (each rollout's cost keeps its distribution, so the estimators stay unbiased either
        way). Not in the paper.
        """
        rng = np.random.default_rng(rng)
        paths = np.asarray(paths, dtype=np.int64).reshape(-1)
        if paths.size and paths.min() < 0:
            raise ValueError(f"task {self.name!r}: noise paths must be >= 0, got {int(paths.min())}")
        n_paths = int(paths.max()) + 1 if paths.size else 0
        path_seeds = rng.integers(0, 2**31 - 1, size=n_paths)
        return self._costs(K, horizon, rng, divergence_bound, path_seeds[paths])

    def _costs(
        self,
        K: NDArray[np.float64],
        horizon: int,
        rng: RngLike,
        divergence_bound: float,
        seeds: NDArray[np.int64] | None,
    ) -> RolloutCosts:
        rng = np.random.default_rng(rng)
        K = check_gains(K, self.k, self.d, name=self.name)
        l = check_horizon(horizon)
        N = K.shape[0]
        if seeds is not None and seeds.shape != (N,):
            raise ValueError(f"task {self.name!r}: {seeds.shape[0]} noise paths for {N} gains")
        half = l // 2
        costs = np.empty(N)
        late = np.empty(N)
        diverged = np.empty(N, dtype=bool)
        bound = float(divergence_bound)
        for lo in range(0, N, self.num_envs):
            Kb = K[lo : lo + self.num_envs]
            m = Kb.shape[0]
            sb = None if seeds is None else seeds[lo : lo + self.num_envs]
            if m < self.num_envs:
                Kb = np.concatenate([Kb, np.zeros((self.num_envs - m, self.k, self.d))])
                if sb is not None:
                    sb = np.concatenate([sb, np.zeros(self.num_envs - m, dtype=sb.dtype)])
            G, ended, _, _ = self._batch(Kb, l, rng, record=False, input_noise=0.0, seeds=sb)
            g = G[:m, 1:]
            with np.errstate(invalid="ignore"):
                bad = ended[:m] | ~np.all(g <= bound, axis=1)
            costs[lo : lo + m] = np.where(bad, np.inf, np.where(bad[:, None], 0.0, g).sum(axis=1) / l)
            tail = np.where(bad[:, None], 0.0, g[:, half:]).sum(axis=1) / (l - half)
            late[lo : lo + m] = np.where(bad, np.inf, tail)
            diverged[lo : lo + m] = bad
        return RolloutCosts(costs, diverged, late, l)

    def rollout_trajectories(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike = None,
        input_noise: float = 0.0,
    ) -> Trajectories:
        """States, inputs (``u_t = -K x_t + input_noise e_t``) and stage costs ``g_0 .. g_{l-1}``.

        Entries after an episode terminated are NaN.
        """
        rng = np.random.default_rng(rng)
        K = check_gains(K, self.k, self.d, name=self.name)
        l = check_horizon(horizon)
        N = K.shape[0]
        X = np.empty((N, l + 1, self.d))
        U = np.empty((N, l, self.k))
        G = np.empty((N, l))
        for lo in range(0, N, self.num_envs):
            Kb = K[lo : lo + self.num_envs]
            m = Kb.shape[0]
            if m < self.num_envs:
                Kb = np.concatenate([Kb, np.zeros((self.num_envs - m, self.k, self.d))])
            g, _, x, u = self._batch(Kb, l, rng, record=True, input_noise=float(input_noise))
            X[lo : lo + m] = x[:m]
            U[lo : lo + m] = u[:m]
            G[lo : lo + m] = g[:m, :l]
        return Trajectories(X, U, G)
