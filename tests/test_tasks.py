"""The task protocol (lqr_meta_analysis.tasks): LQRSystem fast path, contract checks, model lookup."""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import examples
from lqr_meta_analysis.errors import ShapeError, TaskError, ValidationError
from lqr_meta_analysis.learning.estimators import estimate_gradient, estimate_meta_gradient, query_costs
from lqr_meta_analysis.lqr import expected_rollout_cost
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks import simulator as simulate
from lqr_meta_analysis.tasks.loop import closed_loop_costs, quadratic_cost
from lqr_meta_analysis.tasks.protocol import SupportsTrajectories, Task
from lqr_meta_analysis.tasks.task_set import (
    LQRTask,
    TaskSet,
    as_task,
    as_task_set,
    has_model,
    run_rollouts,
    task_model,
)

#: Agreement of a Monte Carlo mean with its exact value, in standard errors.
N_SE = 4.0


class LinearTask:
    """A model-free task: x' = A x + B u + N(0, I) noise, simulated by a numpy step function."""

    def __init__(self, system: LQRSystem, name: str = "lin") -> None:
        self._s = system
        self.name, self.d, self.k = name, system.d, system.k

    def rollout_costs(self, K, *, horizon, rng, divergence_bound=simulate.DIVERGENCE_BOUND):
        rng = np.random.default_rng(rng)
        s = self._s
        x0 = rng.standard_normal((K.shape[0], s.d))

        def step(x, u):
            return x @ s.A.T + u @ s.B.T + rng.standard_normal(x.shape)

        return closed_loop_costs(
            step, quadratic_cost(s.Q, s.R), x0, K, horizon=horizon, divergence_bound=divergence_bound
        )


class RaisingTask(LinearTask):
    def rollout_costs(self, K, *, horizon, rng, divergence_bound=simulate.DIVERGENCE_BOUND):
        raise ZeroDivisionError("simulator blew up")


def test_lqr_system_is_a_task_on_the_kernel_bit_for_bit() -> None:
    s = examples.load("paper-2x2")[0]
    task = as_task(s)
    assert isinstance(task, LQRTask) and isinstance(task, Task) and isinstance(task, SupportsTrajectories)
    assert task_model(task) is s and has_model(s) and (task.name, task.d, task.k) == ("S0", 2, 2)
    K = np.zeros((300, 2, 2))
    a = run_rollouts(task, K, horizon=30, rng=5)
    b = simulate.rollout_costs(s, K, horizon=30, rng=5)
    assert np.array_equal(a.costs, b.costs) and np.array_equal(a.late_costs, b.late_costs)


def test_model_free_task_rollout_mean_matches_the_exact_finite_horizon_cost() -> None:
    """N = 20000 rollouts; the mean is within N_SE standard errors of lqr.expected_rollout_cost."""
    s = LQRSystem([[0.9, 0.2], [0.0, 0.7]], [[1.0], [0.5]], name="s")
    K = np.array([[0.3, 0.1]])
    task = LinearTask(s)
    assert isinstance(task, Task) and not has_model(task)
    out = run_rollouts(task, np.broadcast_to(K, (20000, 1, 2)), horizon=25, rng=1)
    se = out.costs.std(ddof=1) / np.sqrt(out.costs.size)
    assert abs(out.costs.mean() - expected_rollout_cost(s, K, 25)) < N_SE * se


def test_closed_loop_flags_divergence_like_the_kernel() -> None:
    s = LQRSystem([[1.5]], [[1.0]], name="u")
    out = run_rollouts(LinearTask(s), np.zeros((8, 1, 1)), horizon=200, rng=0, divergence_bound=1e6)
    ref = simulate.rollout_costs(s, np.zeros((8, 1, 1)), horizon=200, rng=0, divergence_bound=1e6)
    assert out.diverged.all() and ref.diverged.all() and np.isinf(out.costs).all()


def test_trajectories_of_the_lqr_task_follow_the_model() -> None:
    """Residuals x_{t+1} - A x_t - B u_t have covariance Psi (N l = 40000 samples, 0.05 absolute)."""
    s = LQRSystem([[0.9, 0.2], [0.0, 0.7]], [[1.0], [0.5]], Psi=[[0.5, 0.1], [0.1, 0.3]], name="s")
    K = np.array([[0.3, 0.1]])
    tr = as_task(s).rollout_trajectories(np.broadcast_to(K, (2000, 1, 2)), horizon=20, rng=3, input_noise=0.5)
    assert tr.x.shape == (2000, 21, 2) and tr.u.shape == (2000, 20, 1) and tr.costs.shape == (2000, 20)
    W = tr.x[:, 1:] - tr.x[:, :-1] @ s.A.T - tr.u @ s.B.T
    assert np.allclose(np.cov(W.reshape(-1, 2).T), s.Psi, atol=0.05)
    E = (tr.u + tr.x[:, :-1] @ K.T).reshape(-1)  # the excitation
    assert abs(E.std() - 0.5) < 0.01
    g = np.einsum("nti,ij,ntj->nt", tr.x[:, :-1], s.Q, tr.x[:, :-1]) + tr.u[..., 0] ** 2
    assert np.allclose(tr.costs, g)


def test_exact_oracles_need_a_model() -> None:
    task = LinearTask(LQRSystem([[0.5]], [[1.0]]))
    with pytest.raises(ValidationError, match="task 'lin' has no model: the 'ergodic' oracle"):
        estimate_gradient(task, [[0.0]], oracle="ergodic", rng=0)
    with pytest.raises(ValidationError, match="'expected' oracle"):
        query_costs(task, np.zeros((2, 1, 1)), oracle="expected", horizon=5)
    est = estimate_meta_gradient([task], [[0.0]], eta=0.0, num_meta_samples=5, num_inner_samples=5, rng=0)
    assert est.batch == ("lin",) and np.all(np.isfinite(est.gradient))


def test_a_task_that_raises_becomes_a_task_error_naming_it() -> None:
    task = RaisingTask(LQRSystem([[0.5]], [[1.0]]), name="boom")
    with pytest.raises(TaskError, match="task 'boom': rollout_costs raised ZeroDivisionError: simulator"):
        run_rollouts(task, np.zeros((2, 1, 1)), horizon=5, rng=0)

    class Checked(LinearTask):  # an adapter's own validation error is bad data, passed unchanged
        def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):
            raise ValidationError("task 'chk': time limit too short")

    with pytest.raises(ValidationError, match="^task 'chk': time limit too short$"):
        run_rollouts(Checked(LQRSystem([[0.5]], [[1.0]]), name="chk"), np.zeros((2, 1, 1)), horizon=5, rng=0)


def test_a_task_returning_the_wrong_shape_is_a_task_error() -> None:
    class Short(LinearTask):
        def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):
            return simulate.RolloutCosts(np.zeros(1), np.zeros(1, bool), np.zeros(1), horizon)

    with pytest.raises(TaskError, match=r"costs of shape \(1,\), expected \(3,\)"):
        run_rollouts(Short(LQRSystem([[0.5]], [[1.0]])), np.zeros((3, 1, 1)), horizon=5, rng=0)


def test_nan_costs_are_flagged_diverged() -> None:
    class Nan(LinearTask):
        def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):
            c = np.array([1.0, np.nan])
            return simulate.RolloutCosts(c, np.zeros(2, bool), c.copy(), horizon)

    out = run_rollouts(Nan(LQRSystem([[0.5]], [[1.0]])), np.zeros((2, 1, 1)), horizon=5, rng=0)
    assert out.diverged.tolist() == [False, True] and out.costs[1] == np.inf


def test_task_set_validates_and_exposes_models() -> None:
    S = examples.load("paper-1x1")
    T = as_task_set(S)
    assert T.names == S.names and np.array_equal(T.weights, S.weights)
    models = T.models()
    assert models is not None and models[0] is S[0]
    mixed = TaskSet([S[0], LinearTask(S[1].replace(name="x"))])
    assert mixed.models() is None and mixed.names == ["S0", "lin"]
    with pytest.raises(ShapeError, match=r"task 'S0' has \(d, k\) = \(2, 2\) but task 'lin' has \(1, 1\)"):
        TaskSet([LinearTask(S[0]), examples.load("paper-2x2")[0]])
    with pytest.raises(ValidationError, match=r"duplicate task names \['lin'\]"):
        TaskSet([LinearTask(S[0]), LinearTask(S[1])])
    with pytest.raises(
        TypeError, match="item 1: expected a task .* got int without name, d, k, rollout_costs"
    ):
        TaskSet([S[0], 3])
    with pytest.raises(TypeError, match="got str"):
        as_task_set("paper-1x1")


def test_as_task_rejects_bad_dimensions() -> None:
    t = LinearTask(LQRSystem([[0.5]], [[1.0]]))
    t.d = 0
    with pytest.raises(ValidationError, match="task 'lin': d must be a positive integer, got 0"):
        as_task(t)
