"""Adapters (lqr_meta_analysis.tasks.adapters) against the exact LQR answer on linear cases.

Two checks per adapter:
- rollout cost means within N_SE standard errors of ``lqr.expected_rollout_cost`` (N rollouts
  stated per test; the standard error is the sample one);
- the same short training run (same seed) lands within Monte Carlo error of the built-in
  ``LQRSystem`` path: the final gain of the adapter run is within N_SE spreads of the mean of
  R_SEEDS built-in runs (spread = sample std * sqrt(1 + 1 / R_SEEDS), per entry).
"""

from __future__ import annotations

import doctest
import math
import subprocess
import sys

import numpy as np
import pytest

from lqr_meta_analysis.errors import ValidationError
from lqr_meta_analysis.learning import run_folder
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.trainer import train
from lqr_meta_analysis.lqr import expected_rollout_cost
from lqr_meta_analysis.systems import LQRSystem, SystemSet
from lqr_meta_analysis.tasks import adapters, task_set as tasks
from lqr_meta_analysis.tasks.task_set import has_model, run_rollouts

control = pytest.importorskip("control")

N_SE = 4.0
R_SEEDS = 8
A = np.array([[0.9, 0.2], [0.0, 0.7]])
B = np.array([[1.0], [0.5]])
K = np.array([[0.3, 0.1]])


def _agrees(task, system: LQRSystem, *, n: int = 20000, horizon: int = 25, gain=K) -> None:
    out = run_rollouts(task, np.broadcast_to(gain, (n,) + gain.shape), horizon=horizon, rng=1)
    assert not out.diverged.any()
    se = out.costs.std(ddof=1) / math.sqrt(n)
    exact = expected_rollout_cost(system, gain, horizon)
    assert abs(out.costs.mean() - exact) < N_SE * se, (out.costs.mean(), exact, se)


def _linear_step(Ad, Bd):
    return lambda x, u, rng: x @ Ad.T + u @ Bd.T


def _rk4_model(Ac, Bc, h):
    """The exact discrete-time model of one RK4 step of dx/dt = Ac x + Bc u (u held)."""
    M = h * Ac
    Ad = sum(np.linalg.matrix_power(M, j) / math.factorial(j) for j in range(5))
    Bd = h * sum(np.linalg.matrix_power(M, j) / math.factorial(j + 1) for j in range(4)) @ Bc
    return Ad, Bd


# ---------------------------------------------------------------- rollout means (N = 20000)
@pytest.mark.parametrize("vectorized", [True, False])
def test_step_function_matches_the_exact_cost(vectorized: bool) -> None:
    Psi = np.array([[0.5, 0.1], [0.1, 0.3]])
    s = LQRSystem(A, B, R=[[2.0]], Psi=Psi, Sigma0=0.5 * np.eye(2), name="s")
    if vectorized:
        step = _linear_step(A, B)
    else:
        step = lambda x, u, rng: A @ x + B @ u  # noqa: E731
    task = adapters.StepFunctionTask(
        step, d=2, k=1, R=[[2.0]], Psi=Psi, Sigma0=0.5 * np.eye(2), vectorized=vectorized, name="s"
    )
    assert not has_model(task)
    _agrees(task, s, n=20000 if vectorized else 2000)


def test_step_function_with_own_noise_cost_and_initial_state() -> None:
    """Noise drawn inside the step, a user cost 2 x'x + u'u and x_0 ~ N(0, 4 I) from a sampler."""
    s = LQRSystem(A, B, Q=2 * np.eye(2), Sigma0=4 * np.eye(2), name="s")
    task = adapters.StepFunctionTask(
        lambda x, u, rng: x @ A.T + u @ B.T + rng.standard_normal(x.shape),
        d=2,
        k=1,
        cost=lambda x, u: 2 * np.sum(x * x, axis=1) + np.sum(u * u, axis=1),
        initial_state=lambda rng, n: 2.0 * rng.standard_normal((n, 2)),
    )
    _agrees(task, s)


def test_nonlinear_io_system_rk4_matches_its_exact_discretization() -> None:
    Ac = np.array([[0.0, 1.0], [-2.0, -0.4]])
    Bc = np.array([[0.0], [1.0]])
    h = 0.2
    Ad, Bd = _rk4_model(Ac, Bc, h)
    s = LQRSystem(Ad, Bd, Psi=0.05 * np.eye(2), name="osc")
    sys_ = control.nlsys(lambda t, x, u, p: Ac @ x + Bc @ u, None, states=2, inputs=1, name="osc")
    vec = adapters.nonlinear_task(sys_, dt=h, Psi=0.05 * np.eye(2), vectorized=True)
    assert vec.name == "osc" and (vec.d, vec.k) == (2, 1)
    _agrees(vec, s, horizon=30)
    loop = adapters.nonlinear_task(sys_, dt=h, Psi=0.05 * np.eye(2))
    _agrees(loop, s, n=1000, horizon=30)
    # two substeps of h/2 is a different (more accurate) map, close to the exact ZOH one
    two = adapters.nonlinear_task(sys_, dt=h, substeps=2, Psi=0.05 * np.eye(2), vectorized=True)
    Ad2, Bd2 = _rk4_model(Ac, Bc, h / 2)
    _agrees(two, LQRSystem(Ad2 @ Ad2, Ad2 @ Bd2 + Bd2, Psi=0.05 * np.eye(2)), horizon=30)


def test_discrete_time_nonlinear_system_is_used_as_is() -> None:
    sys_ = control.nlsys(lambda t, x, u, p: A @ x + B @ u, None, states=2, inputs=1, dt=1)
    _agrees(adapters.nonlinear_task(sys_, vectorized=True), LQRSystem(A, B))


def test_nonlinear_adapter_rejects_bad_input() -> None:
    ct = control.nlsys(lambda t, x, u, p: -x + u, None, states=1, inputs=1, name="ct")
    with pytest.raises(ValidationError, match="task 'ct': a continuous-time system needs a sampling period"):
        adapters.nonlinear_task(ct)
    with pytest.raises(ValidationError, match="substeps must be a positive integer"):
        adapters.nonlinear_task(ct, dt=0.1, substeps=0)
    with pytest.raises(ValidationError, match="expected a control.NonlinearIOSystem, got function"):
        adapters.nonlinear_task(lambda t, x, u, p: x)


def test_statespace_task_has_a_model_and_follows_python_control() -> None:
    """Rollout means against the exact cost, and one trajectory re-simulated by
    control.forced_response from the same x_0 and the noise recovered from it (rtol 1e-10)."""
    ss = control.ss(A, B, np.eye(2), np.zeros((2, 1)), dt=0.1, name="plant")
    task = adapters.statespace_task(ss, R=[[2.0]], Psi=0.3 * np.eye(2))
    assert task.name == "plant" and has_model(task)
    _agrees(task, LQRSystem(A, B, R=[[2.0]], Psi=0.3 * np.eye(2)))
    tr = task.rollout_trajectories(K[None], horizon=40, rng=2)
    x, u = tr.x[0], tr.u[0]
    w = x[1:] - x[:-1] @ A.T - u @ B.T
    cl = control.ss(A - B @ K, np.eye(2), np.eye(2), np.zeros((2, 2)), dt=0.1)
    resp = control.forced_response(cl, T=np.arange(41) * 0.1, U=np.vstack([w, np.zeros((1, 2))]).T, X0=x[0])
    np.testing.assert_allclose(resp.states.T, x, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="continuous-time"):
        adapters.statespace_task(control.ss(A, B, np.eye(2), 0))


# ---------------------------------------------------------------- Gymnasium
gymnasium = pytest.importorskip("gymnasium")


class LinearEnv(gymnasium.Env):
    """x' = A x + B u + N(0, I); reward -(x'x + u'u) of the step taken at x; x_0 ~ N(0, I)."""

    def __init__(self, A=A, B=B, terminate_above=np.inf, time_limit=10**9):
        self.A, self.B, self.limit, self.time_limit = (
            np.asarray(A),
            np.asarray(B),
            terminate_above,
            time_limit,
        )
        d, k = self.B.shape
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (d,), np.float64)
        self.action_space = gymnasium.spaces.Box(-np.inf, np.inf, (k,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.standard_normal(self.A.shape[0])
        self.t = 0
        return self.state.copy(), {}

    def step(self, u):
        x = self.state
        reward = -float(x @ x + u @ u)
        self.state = self.A @ x + self.B @ u + self.np_random.standard_normal(self.A.shape[0])
        self.t += 1
        term = bool(np.abs(self.state).max() > self.limit)
        return self.state.copy(), reward, term, self.t >= self.time_limit, {}


def test_gym_env_reward_matches_the_exact_cost() -> None:
    task = adapters.GymTask(LinearEnv(), d=2, k=1, name="env")
    _agrees(task, LQRSystem(A, B), n=1000)


def test_gym_vector_env_with_quadratic_cost_and_initial_states() -> None:
    """SyncVectorEnv of 16, cost x' 2I x + u'u, x_0 ~ N(0, 0.25 I) set through set_state."""
    env = gymnasium.vector.SyncVectorEnv([LinearEnv for _ in range(16)])

    def set_state(env, states):
        for e, s in zip(env.envs, states, strict=True):
            e.unwrapped.state = s.copy()
        return np.array(states)

    task = adapters.GymTask(
        env,
        d=2,
        k=1,
        Q=2 * np.eye(2),
        initial_state=lambda rng, n: 0.5 * rng.standard_normal((n, 2)),
        set_state=set_state,
        name="venv",
    )
    assert task.num_envs == 16
    _agrees(task, LQRSystem(A, B, Q=2 * np.eye(2), Sigma0=0.25 * np.eye(2)), n=2000)
    tr = task.rollout_trajectories(np.broadcast_to(K, (20, 1, 2)), horizon=5, rng=0, input_noise=0.1)
    assert tr.x.shape == (20, 6, 2) and np.isfinite(tr.x).all()
    g = 2 * np.sum(tr.x[:, :-1] ** 2, axis=2) + tr.u[..., 0] ** 2
    np.testing.assert_allclose(tr.costs, g)


def test_gym_default_state_setter_on_a_classic_control_env() -> None:
    """Pendulum-v1 put at th = pi/2, thdot = 0 by set_classic_control_state: obs (cos, sin, thdot)."""
    env = gymnasium.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    obs = adapters.set_classic_control_state(env, np.array([[np.pi / 2, 0.0]]))
    np.testing.assert_allclose(obs[0], [0.0, 1.0, 0.0], atol=1e-7)


def test_gym_termination_flags_divergence_and_truncation_is_an_error() -> None:
    unstable = adapters.GymTask(LinearEnv(A=1.5 * np.eye(2), terminate_above=50.0), d=2, k=1, name="u")
    out = run_rollouts(unstable, np.zeros((4, 1, 2)), horizon=100, rng=0)
    assert out.diverged.all()
    short = adapters.GymTask(LinearEnv(time_limit=10), d=2, k=1, name="short")
    with pytest.raises(
        ValidationError, match="task 'short': the environment truncated an episode after 10 steps.*needs 21"
    ):
        run_rollouts(short, np.zeros((1, 1, 2)), horizon=20, rng=0)


def test_gym_common_noise_replays_paths_and_stays_unbiased() -> None:
    """Common random numbers by reset seeds: equal paths replay x_0 and the noise exactly (plain
    and vector env with ``initial_state``), distinct paths keep the exact mean, and a pair
    difference J(K + U) - J(K - U) on common paths has a fraction of the independent variance."""
    plain = adapters.GymTask(LinearEnv(), d=2, k=1, name="env")
    venv = adapters.GymTask(
        gymnasium.vector.SyncVectorEnv([LinearEnv for _ in range(8)]), d=2, k=1, name="venv",
        initial_state=lambda rng, n: rng.standard_normal((n, 2)),
    )
    assert isinstance(plain, tasks.SupportsCommonNoise)
    for task in (plain, venv):
        paths = np.array([0, 1, 0, 2, 1, 0, 2, 3, 3, 0, 1])  # crosses the 8-env batches
        out = task.common_noise_costs(np.broadcast_to(K, (11, 1, 2)), paths=paths, horizon=15, rng=3)
        for p in range(4):
            np.testing.assert_array_equal(out.costs[paths == p], out.costs[paths == p][0])
        assert len(set(out.costs.tolist())) == 4
    n = 2000
    out = venv.common_noise_costs(np.broadcast_to(K, (n, 1, 2)), paths=np.arange(n), horizon=25, rng=1)
    exact = expected_rollout_cost(LQRSystem(A, B), K, 25)
    assert abs(out.costs.mean() - exact) < N_SE * out.costs.std(ddof=1) / math.sqrt(n)
    dK = np.array([[0.05, -0.05]])
    pair = np.concatenate([np.broadcast_to(K + dK, (400, 1, 2)), np.broadcast_to(K - dK, (400, 1, 2))])
    common = venv.common_noise_costs(pair, paths=np.tile(np.arange(400), 2), horizon=25, rng=2).costs
    indep = venv.rollout_costs(pair, horizon=25, rng=2).costs
    ratio = np.var(common[:400] - common[400:]) / np.var(indep[:400] - indep[400:])
    assert ratio < 0.05, ratio


class QuietResetEnv(LinearEnv):
    """x_0 = 0 at reset (no draws), then N(0, I) noise: initial_state supplies x_0."""

    def reset(self, *, seed=None, options=None):
        gymnasium.Env.reset(self, seed=seed)
        self.state, self.t = np.zeros(self.A.shape[0]), 0
        return self.state.copy(), {}


def test_gym_common_noise_initial_states_are_independent_of_the_env_noise() -> None:
    """Review finding: initial_state's generator on a replayed path was default_rng(seed), which is
    the environment's own np_random after reset(seed), so x_0 repeated the first step noise (mean
    cost 1.87 vs exact 1.41 here). With a separate child stream the mean is exact again."""
    task = adapters.GymTask(gymnasium.vector.SyncVectorEnv([QuietResetEnv for _ in range(50)]), d=2, k=1,
                            name="quiet", initial_state=lambda rng, n: rng.standard_normal((n, 2)))
    n = 4000
    out = task.common_noise_costs(np.broadcast_to(K, (n, 1, 2)), paths=np.arange(n), horizon=3, rng=0)
    exact = expected_rollout_cost(LQRSystem(A, B), K, 3)
    assert abs(out.costs.mean() - exact) < N_SE * out.costs.std(ddof=1) / math.sqrt(n)


# ---------------------------------------------------------------- training agreement
#: Scalar systems close to the stability boundary: |dJ/dK| / J ~ 10 at K = 0, so the one-point
#: estimate's signal-to-noise ratio per sample is ~ r |dJ/dK| / J ~ 2 and three iterations move
#: K by ~ 7 spreads (asserted, so the agreement is not a trivial one).
SYSTEMS = [LQRSystem([[0.9]], [[1.0]], name="P0"), LQRSystem([[0.85]], [[0.8]], name="P1")]
TRAIN = TrainConfig(
    iterations=3,
    alpha=0.002,
    num_meta_samples=20,
    num_inner_samples=5,
    radius=0.2,
    horizon=20,
    probe_rollouts=4,
    probe_horizon=40,
    seed=0,
)


@pytest.fixture(scope="module")
def builtin_spread() -> tuple[np.ndarray, np.ndarray]:
    """Mean and spread of the final gain over R_SEEDS built-in runs (seeds 1 .. R_SEEDS)."""
    Ks = np.array(
        [train(SystemSet(SYSTEMS), TRAIN.replace(seed=s), progress=False).K for s in range(1, R_SEEDS + 1)]
    )
    return Ks.mean(axis=0), Ks.std(axis=0, ddof=1) * math.sqrt(1 + 1 / R_SEEDS)


def _trains_like_builtin(task_list, spread) -> None:
    mean, sd = spread
    res = train(task_list, TRAIN, progress=False)
    assert res.iterations == 3 and "cost_ratio" not in res.history[0]
    assert np.all(np.abs(res.K - mean) < N_SE * sd), (res.K, mean, sd)
    # and the run moved the gain by more than the spread (not a trivial agreement)
    assert np.linalg.norm(mean) > 3 * np.linalg.norm(sd)


def test_training_on_step_function_tasks_agrees_with_the_builtin_path(builtin_spread) -> None:
    ts = [
        adapters.StepFunctionTask(_linear_step(s.A, s.B), d=1, k=1, Psi=np.eye(1), name=s.name)
        for s in SYSTEMS
    ]
    _trains_like_builtin(ts, builtin_spread)


def test_training_on_gym_tasks_agrees_with_the_builtin_path(builtin_spread) -> None:
    ts = [
        adapters.GymTask(
            gymnasium.vector.SyncVectorEnv([lambda s=s: LinearEnv(s.A, s.B) for _ in range(25)]),
            d=1,
            k=1,
            name=s.name,
        )
        for s in SYSTEMS
    ]
    _trains_like_builtin(ts, builtin_spread)


def test_training_on_nonlinear_io_tasks_agrees_with_the_builtin_path() -> None:
    """Continuous-time models dx/dt = a x + b u, dt = 0.5, against the built-in path on their
    exact RK4 discretizations (a_d ~ 0.905, 0.861)."""
    Acs = [np.array([[-0.2]]), np.array([[-0.3]])]
    Bc = np.array([[2.0]])
    models = [LQRSystem(*_rk4_model(Ac, Bc, 0.5), name=f"N{i}") for i, Ac in enumerate(Acs)]
    Ks = np.array(
        [train(SystemSet(models), TRAIN.replace(seed=s), progress=False).K for s in range(1, R_SEEDS + 1)]
    )
    spread = (Ks.mean(axis=0), Ks.std(axis=0, ddof=1) * math.sqrt(1 + 1 / R_SEEDS))
    ts = [
        adapters.nonlinear_task(
            control.nlsys(lambda t, x, u, p, Ac=Ac: Ac @ x + Bc @ u, None, states=1, inputs=1),
            dt=0.5,
            vectorized=True,
            name=f"N{i}",
        )
        for i, Ac in enumerate(Acs)
    ]
    _trains_like_builtin(ts, spread)


def test_training_on_statespace_tasks_is_the_builtin_run_bit_for_bit() -> None:
    ts = [adapters.statespace_task(control.ss(s.A, s.B, np.eye(1), 0, dt=1), name=s.name) for s in SYSTEMS]
    a = train(ts, TRAIN, progress=False)
    b = train(SystemSet(SYSTEMS), TRAIN, progress=False)
    assert np.array_equal(a.K, b.K) and a.history[0]["cost_ratio"] == b.history[0]["cost_ratio"]


# ---------------------------------------------------------------- docs and layering
@pytest.mark.parametrize(
    "module",
    [tasks, run_folder, adapters.step, adapters.statespace, adapters.nonlinear, adapters.gym],
    ids=lambda m: m.__name__,
)
def test_docstring_examples_run(module) -> None:
    failed, attempted = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)[:2]
    assert attempted > 0 and failed == 0


def test_adapters_import_neither_control_nor_gymnasium() -> None:
    code = (
        "import sys, lqr_meta_analysis.tasks.adapters; "
        "print(sorted(m for m in ('control', 'gymnasium') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
