"""The trainer on any sequence of tasks: meta_step, the run folder, model-free diagnostics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from lqr_meta_analysis import examples
from lqr_meta_analysis.errors import NotStabilizingError, ValidationError
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.diagnostics import EXACT_FIELDS, exact_reference
from lqr_meta_analysis.learning.evaluate import ExactAdaptation, RolloutAdaptation, evaluate_adaptation
from lqr_meta_analysis.learning.run_folder import RunFolder
from lqr_meta_analysis.learning.trainer import HISTORY_FIELDS, TrainState, iteration_rng, meta_step, train
from lqr_meta_analysis.lqr import expected_rollout_cost
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks.adapters import StepFunctionTask
from lqr_meta_analysis.tasks.task_set import as_task_set

SMALL = {"num_meta_samples": 10, "num_inner_samples": 10, "probe_rollouts": 4, "probe_horizon": 50}
N_SE = 4.0


def _step_task(s: LQRSystem) -> StepFunctionTask:
    A, B = s.A, s.B
    return StepFunctionTask(
        lambda x, u, rng: x @ A.T + u @ B.T, d=s.d, k=s.k, Q=s.Q, R=s.R, Psi=s.Psi, name=s.label
    )


def _strip(row: dict) -> dict:
    return {k: v for k, v in row.items() if "seconds" not in k}


def test_meta_step_is_a_pure_function_of_state_and_rng() -> None:
    """Same (tasks, state, config, rng seed) -> same next state and row (wall times aside); the
    input state is not modified; train is exactly the loop over meta_step."""
    T = as_task_set(examples.load("paper-2x2"))
    ref = exact_reference(T)
    cfg = TrainConfig(iterations=3, seed=5, **SMALL)
    s0 = TrainState(K=np.zeros((2, 2)))
    a, ra = meta_step(T, s0, cfg, iteration_rng(5, 0), reference=ref)
    b, rb = meta_step(T, s0, cfg, iteration_rng(5, 0), reference=ref)
    assert np.array_equal(a.K, b.K) and _strip(ra) == _strip(rb) and not s0.K.any()
    assert a.iteration == 1 and a.stop_reason is None and set(ra) == set(HISTORY_FIELDS)
    state, rows = s0, []
    while state.iteration < 3:
        state, row = meta_step(T, state, cfg, iteration_rng(5, state.iteration), reference=ref)
        rows.append(_strip(row))
    res = train(T, cfg, progress=False)
    assert np.array_equal(res.K, state.K) and [_strip(r) for r in res.history] == rows


def test_model_free_rows_have_no_exact_fields_and_summary_says_so(tmp_path: Path) -> None:
    S = examples.load("paper-1x1")
    tasks = [_step_task(s) for s in S]
    res = train(tasks, TrainConfig(iterations=2, **SMALL), out_dir=tmp_path, progress=False)
    assert [set(r) for r in res.history] == [set(HISTORY_FIELDS) - set(EXACT_FIELDS)] * 2
    assert res.final == {}
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["exact_diagnostics"] is False and summary["initial"] == {} == summary["final"]
    assert "sha256_canonical" not in summary["provenance"]["inputs"]
    # one model-free task is enough to drop them for the whole set (pooled quantities)
    mixed = train([S[0], tasks[1]], TrainConfig(iterations=1, **SMALL), progress=False)
    assert not set(EXACT_FIELDS) & set(mixed.history[0])
    # with models but record_exact = false they are absent too
    off = train(S, TrainConfig(iterations=1, record_exact=False, **SMALL), progress=False)
    assert not set(EXACT_FIELDS) & set(off.history[0])


def test_model_free_tasks_lower_the_exact_cost_ratio_of_their_models() -> None:
    """Scalar step-function tasks near the stability boundary (|dJ/dK| / J ~ 10, so the one-point
    estimate has a signal-to-noise ratio ~ 2 per sample): 3 iterations lower the exact cost ratio
    of the final gain, computed afterwards from the models the run never saw."""
    from lqr_meta_analysis.maml import average_cost_ratio
    from lqr_meta_analysis.systems import SystemSet

    S = SystemSet([LQRSystem([[0.9]], [[1.0]], name="P0"), LQRSystem([[0.85]], [[0.8]], name="P1")])
    cfg = TrainConfig(
        iterations=3,
        alpha=0.002,
        num_meta_samples=20,
        num_inner_samples=5,
        radius=0.2,
        horizon=20,
        probe_rollouts=4,
        probe_horizon=40,
    )
    res = train([_step_task(s) for s in S], cfg, progress=False)
    assert res.stop_reason == "max_iterations"
    assert average_cost_ratio(S, res.K) < 0.9 * average_cost_ratio(S, np.zeros((1, 1)))


def test_exact_methods_and_oracles_need_models() -> None:
    tasks = [_step_task(s) for s in examples.load("paper-1x1")]
    with pytest.raises(ValidationError, match="method 'fomaml' needs the model of every task, but task 'S0'"):
        train(tasks, TrainConfig(method="fomaml", iterations=1), progress=False)
    with pytest.raises(ValidationError, match="oracle 'ergodic' needs the model of every task"):
        train(tasks, TrainConfig(oracle="ergodic", iterations=1), progress=False)


def test_an_unstable_model_free_start_is_detected_from_rollouts() -> None:
    task = _step_task(LQRSystem([[1.3]], [[1.0]], name="u"))
    with pytest.raises(
        NotStabilizingError, match="task 'u': K = 0 is not stabilizing \\(detected from rollouts"
    ):
        train([task], TrainConfig(iterations=1, **SMALL), progress=False)
    res = train([task], TrainConfig(iterations=1, **SMALL), K0=[[0.8]], progress=False)
    assert res.iterations == 1


def test_evaluate_adaptation_from_rollouts() -> None:
    """Step 0 is the finite-horizon rollout cost: within N_SE standard errors (4000 rollouts) of
    lqr.expected_rollout_cost; three ZO steps (M = 200, radius 0.02 so that K + U stays stable)
    lower it on a system with a large gradient."""
    s = LQRSystem([[0.95]], [[1.0]], name="s")
    out = evaluate_adaptation(
        [_step_task(s)],
        [[0.0]],
        eta=5e-4,
        steps=(0, 3),
        num_samples=200,
        radius=0.02,
        eval_rollouts=4000,
        rng=0,
    )
    assert isinstance(out, RolloutAdaptation) and out.mode == "rollout" and out.names == ("s",)
    cost, se = out.cost[0], out.cost_se[0]
    assert abs(cost[0] - expected_rollout_cost(s, [[0.0]], 50)) < N_SE * se[0]
    assert cost[1] < cost[0] - N_SE * math.hypot(*se)
    assert out.mean_cost.tolist() == cost.tolist() and out.diverged.shape == (1, 2)
    d = out.to_dict()  # the JSON object (schema of 0.1): no J_star or ratio without a model
    assert list(d) == ["mode", "steps", "eta", "per_system", "mean_cost"] and d["mode"] == "rollout"
    div = out.diverged[0].tolist()
    assert d["per_system"] == {"s": {"cost": cost.tolist(), "cost_se": se.tolist(), "diverged": div}}
    exact = evaluate_adaptation([s], [[0.0]], eta=5e-4, steps=(0,))
    assert isinstance(exact, ExactAdaptation) and exact.mode == "exact" and "J_star" in exact.to_dict()
    with pytest.raises(ValidationError, match="mode 'exact' needs the model of every task"):
        evaluate_adaptation([_step_task(s)], [[0.0]], eta=1e-3, mode="exact")


def test_run_folder_round_trip_and_bad_checkpoint(tmp_path: Path) -> None:
    cfg = TrainConfig(iterations=4, checkpoint_every=2)
    folder = RunFolder(tmp_path, cfg, progress=False)
    folder.write_config()
    folder.append({"iteration": 0, "grad_norm": float("nan")})
    folder.append({"iteration": 1, "grad_norm": 1.0})
    folder.advance(np.ones((1, 2)), 1)  # not a multiple of 2: no checkpoint yet
    assert not (tmp_path / "checkpoint.json").exists()
    folder.advance(np.full((1, 2), 2.0), 2)
    again = RunFolder(tmp_path, cfg.replace(iterations=9), progress=False)
    K, start = again.read_checkpoint(1, 2)
    assert start == 2 and np.array_equal(K, [[2.0, 2.0]])
    assert again.history == [{"iteration": 0, "grad_norm": None}, {"iteration": 1, "grad_norm": 1.0}]
    with pytest.raises(ValidationError, match="shape"):
        again.read_checkpoint(2, 2)
    (tmp_path / "checkpoint.json").write_text("{")
    with pytest.raises(ValueError, match="checkpoint.json: not valid JSON"):
        again.read_checkpoint(1, 2)


def test_probe_flags_a_cost_jump_on_a_bounded_nonlinear_task() -> None:
    """x' = clip(1.2 x + u, -1, 1) + w: under K = -1 (a - bK = 2.2) the state saturates within a
    few steps, so the cost stays bounded and grows by ~1x between the probe's halves (the growth
    test passes it), while its mean cost is ~1e3 times that at K = 0.7 (a - bK = 0.5): the
    cost-jump test flags it, the step is halved until the iterate stabilizes (K = 0.275 after two
    halvings: -0.15 still fails), and without the test the full step is accepted."""
    from lqr_meta_analysis.learning.config import TrainConfig
    from lqr_meta_analysis.learning.trainer import _accept_step, probe_stability
    from lqr_meta_analysis.tasks.adapters import StepFunctionTask
    from lqr_meta_analysis.tasks.task_set import as_task_set

    task = StepFunctionTask(lambda x, u, rng: np.clip(1.2 * x + u, -1.0, 1.0), d=1, k=1, name="sat",
                            Psi=[[1e-4]], Sigma0=[[1e-4]])
    T = as_task_set([task])
    K, bad = np.array([[0.7]]), np.array([[-1.0]])
    blind = probe_stability(T, bad, rollouts=16, horizon=200, rng=0)
    assert blind.stable and blind.growth[0] < 2
    good = probe_stability(T, K, rollouts=16, horizon=200, rng=0)
    assert blind.mean_cost[0] > 1e3 * good.mean_cost[0]
    G = K - bad  # alpha = 1: the full step lands on `bad`
    cfg = TrainConfig(method="zo", alpha=1.0, max_backtracks=3)
    out = _accept_step(T, K, G, cfg, np.random.default_rng(1), None, 0)
    assert out.K is not None and out.backtracks == 2 and out.step == 0.25 and out.message == ""
    assert abs(1.2 - float(out.K[0, 0])) < 1
    assert out.rollouts == (1 + out.backtracks + 1) * cfg.probe_rollouts
    off = TrainConfig(method="zo", alpha=1.0, max_backtracks=3, cost_jump_factor=0.0)
    out = _accept_step(T, K, G, off, np.random.default_rng(1), None, 0)
    assert out.backtracks == 0 and np.array_equal(out.K, bad)
