"""The exact methods take only steps that descend (Armijo backtracking on the exact L or J), and
a run never returns a gain worse than K0 without saying so (issue 19, "Steps that descend")."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from lqr_meta_analysis import maml
from lqr_meta_analysis.generate import similar_systems
from lqr_meta_analysis.learning import trainer
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.diagnostics import exact_diagnostics, exact_reference
from lqr_meta_analysis.learning.trainer import (
    ARMIJO_C,
    TrainState,
    _outcome_summary,
    iteration_rng,
    meta_step,
    train,
)
from lqr_meta_analysis.systems import LQRSystem, SystemSet
from lqr_meta_analysis.tasks.task_set import as_task_set

# --------------------------------------------------------------------------- the measured case
#: A generated 2x2 set (5 systems, spread 0.25; seed 54 gives L(0) = 3.1831 at eta = 6.6e-6, the
#: issue's "3.18"). With check's alpha = 0.274 the fixed-step exact MAML of 0.2.0 raised L: row
#: 1 has L = 4.79, row 7 L = 10.18, and after 60 iterations L = 4.98 > L(K0).
MEASURED = similar_systems(2, 2, 5, spread=0.25, rng=54)
ETA, ALPHA = 6.6e-6, 0.274
L0 = 3.1830727528862157


Run = tuple[list[np.ndarray], list[dict[str, Any]], TrainState]


def _run(config: TrainConfig, systems: SystemSet = MEASURED) -> Run:
    """``meta_step`` looped by hand, as ``train`` does: the iterates ``K_n`` and the rows."""
    tasks, ref = as_task_set(systems), exact_reference(as_task_set(systems))
    state = TrainState(K=np.zeros((systems.k, systems.d)))
    Ks, rows = [state.K], []
    while state.stop_reason is None and state.iteration < config.iterations:
        rng = iteration_rng(config.seed, state.iteration)
        state, row = meta_step(tasks, state, config, rng, reference=ref)
        rows.append(row)
        if state.stop_reason is None:
            Ks.append(state.K)
    return Ks, rows, state


def test_measured_case_l_never_increases_and_ends_below_l0() -> None:
    assert maml.meta_objective(MEASURED, np.zeros((2, 2)), ETA) == pytest.approx(L0, rel=1e-12)
    res = train(MEASURED, TrainConfig(method="maml", alpha=ALPHA, eta=ETA, iterations=60), progress=False)
    L = [row["meta_objective"] for row in res.history] + [res.final["meta_objective"]]
    assert L[0] == pytest.approx(L0, rel=1e-12)
    assert all(b <= a for a, b in zip(L, L[1:], strict=False)), L
    # it reaches the minimum (2.20777, the value alpha / 10 approaches) instead of 4.98
    assert res.final["meta_objective"] < 2.2078 < L0
    assert res.stop_reason == "converged"
    assert res.objective == {
        "name": "meta_objective",
        "initial": L[0],
        "final": res.final["meta_objective"],
        "worse_than_initial": False,
    }
    assert "worse than K0" not in res.message
    # the first iterations had to backtrack beyond what stability asks (0.2.0: 2, 2, 0)
    assert [row["backtracks"] for row in res.history[:3]] == [3, 1, 1]


def test_measured_case_without_armijo_is_the_ascent_of_0_2(monkeypatch: pytest.MonkeyPatch) -> None:
    """The case is a real test: with the condition dropped (c = -inf: any stabilizing step
    passes) the run is the fixed-step one that raises L."""
    monkeypatch.setattr(trainer, "ARMIJO_C", -math.inf)
    res = train(MEASURED, TrainConfig(method="maml", alpha=ALPHA, eta=ETA, iterations=60), progress=False)
    L = [row["meta_objective"] for row in res.history]
    assert L[1] == pytest.approx(4.7932, abs=1e-4) and max(L) > 10
    assert res.final["meta_objective"] == pytest.approx(4.9787, abs=1e-4)
    # ... and the result says the gain is worse than K0, with both values
    assert res.objective["worse_than_initial"] is True
    assert "the returned gain is worse than K0" in res.message
    assert f"{res.final['meta_objective']:.6g}" in res.message and f"{L0:.6g}" in res.message
    assert "worse than K0" in repr(res)


def test_every_accepted_step_satisfies_armijo_with_the_recorded_numbers() -> None:
    cfg = TrainConfig(method="maml", alpha=ALPHA, eta=ETA, iterations=40)
    Ks, rows, _ = _run(cfg)
    S = MEASURED
    ref = exact_reference(as_task_set(S))
    assert ref is not None
    halved = 0
    for n, row in enumerate(rows[:-1]):
        s, g = row["step_size"], row["grad_norm"]
        assert s == ALPHA / 2 ** row["backtracks"]
        # the inequality itself, in the numbers of the history (G = grad L for maml)
        assert rows[n + 1]["meta_objective"] <= row["meta_objective"] - ARMIJO_C * s * g**2
        if row["backtracks"]:
            # the largest such step: the one before it (2 s) destabilizes or fails the test
            G = exact_diagnostics(S, Ks[n], ETA, ref.J_star).meta_gradient
            assert G is not None
            prev = exact_diagnostics(S, Ks[n] - 2 * s * G, ETA, ref.J_star)
            assert not prev.meta_objective <= row["meta_objective"] - ARMIJO_C * 2 * s * g**2
            halved += 1
    assert halved >= 10


def test_full_steps_that_pass_are_plain_gradient_descent() -> None:
    """At alpha / 10 every full step passes: the iterates are K - alpha grad L bit for bit."""
    cfg = TrainConfig(method="maml", alpha=ALPHA / 10, eta=ETA, iterations=30)
    Ks, rows, _ = _run(cfg)
    ref = exact_reference(as_task_set(MEASURED))
    assert ref is not None
    assert all(row["backtracks"] == 0 and row["step_size"] == ALPHA / 10 for row in rows)
    for K, K_next in zip(Ks, Ks[1:], strict=False):
        G = exact_diagnostics(MEASURED, K, ETA, ref.J_star).meta_gradient
        assert G is not None
        assert np.array_equal(K_next, K - (ALPHA / 10) * G)


# --------------------------------------------------------------------------- closed form, scalar
#: x+ = a x + b u + w, Q = R = Psi = 1: J(K) = (1 + K^2) / (1 - (a - b K)^2), stable for
#: -0.5 < K < 1.5. From K = 0: J = 4/3, J'(0) = -16/9.
A, B = 0.5, 1.0
SCALAR = SystemSet([LQRSystem([[A]], [[B]], name="s")])
G0 = 16 / 9  # -J'(0)


def _t_max(c: float) -> float:
    """The largest step t with J(t G0) <= J(0) - c t G0^2 (the Armijo test of ``baseline`` on
    one system): with x = t G0, (1 + x^2) <= (4/3 - c G0 x)(0.75 + x - x^2) is, divided by x,
    the quadratic -c G0 x^2 + (7/3 + c G0) x + (0.75 c G0 - 4/3) <= 0."""
    qa, qb, qc = -c * G0, 7 / 3 + c * G0, 0.75 * c * G0 - 4 / 3
    x = (-qb + math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa) if c else -qc / qb
    return x / G0


def test_closed_form_of_the_scalar_case() -> None:
    assert _t_max(0.0) == pytest.approx(9 / 28, rel=1e-15)  # x = 4/7
    t = _t_max(ARMIJO_C)
    J = lambda K: (1 + K * K) / (1 - (A - B * K) ** 2)  # noqa: E731
    assert J(t * G0) == pytest.approx(4 / 3 - ARMIJO_C * t * G0**2, rel=1e-13)
    assert 0.99 * _t_max(0.0) < t < _t_max(0.0)


@pytest.mark.parametrize("alpha", [0.3, 0.5, 0.8, 2.0])
def test_a_too_large_step_is_halved_the_closed_form_number_of_times(alpha: float) -> None:
    """``baseline`` on one scalar system: the halvings are ceil(log2(alpha / t_max)), t_max the
    Armijo limit in closed form; 2.0 also destabilizes (twice) before Armijo decides."""
    res = train(SCALAR, TrainConfig(method="baseline", alpha=alpha, iterations=1), progress=False)
    expected = max(0, math.ceil(math.log2(alpha / _t_max(ARMIJO_C))))
    row = res.history[0]
    assert row["backtracks"] == expected and row["step_size"] == alpha / 2**expected
    assert res.K[0, 0] == pytest.approx(alpha / 2**expected * G0, rel=1e-12)
    assert expected == {0.3: 0, 0.5: 1, 0.8: 2, 2.0: 3}[alpha]


def test_the_constant_is_c_not_zero() -> None:
    """A step just above t_max(c) (and below t_max(0) = 9/28) is halved once more: a test with
    simple decrease (c = 0) would accept it."""
    alpha = 2 * _t_max(ARMIJO_C) * (1 + 1e-6)
    assert alpha / 2 < _t_max(0.0)
    res = train(SCALAR, TrainConfig(method="baseline", alpha=alpha, iterations=1), progress=False)
    assert res.history[0]["backtracks"] == 2


def test_without_the_condition_the_scalar_step_is_not_halved(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(trainer, "ARMIJO_C", -math.inf)
    res = train(SCALAR, TrainConfig(method="baseline", alpha=0.8, iterations=1), progress=False)
    assert res.history[0]["backtracks"] == 0  # a stabilizing ascent step: J(1.42) = 15


# --------------------------------------------------------------------------- no descent possible
def test_no_sufficient_decrease_stops_with_no_descent_and_keeps_k() -> None:
    cfg = TrainConfig(method="baseline", alpha=0.8, iterations=5, max_backtracks=1)
    res = train(SCALAR, cfg, progress=False)
    assert res.stop_reason == "no_descent" and res.iterations == 0
    assert np.array_equal(res.K, np.zeros((1, 1)))
    row = res.history[0]
    assert (row["step_size"], row["backtracks"]) == (0.0, 1) and len(res.history) == 1
    assert "Armijo" in res.message and "stopped after 1 step halvings" in res.message
    assert "a = 0.8:" in res.message and "a = 0.4:" in res.message
    assert res.objective["final"] == res.objective["initial"]
    assert res.objective["worse_than_initial"] is False


def test_an_adapted_gain_that_is_not_stabilizing_fails_the_test() -> None:
    """maml, eta = 0.3 on the scalar system: the full step a = 0.5 lands on K = 1.32, stabilizing
    (rho 0.82) but with an adapted gain K - eta J'(K) = -13.7 that is not: L is undefined there,
    so the step fails the test and is halved (a stability-only rule accepted it)."""
    cfg = TrainConfig(method="maml", alpha=0.5, eta=0.3, iterations=1, max_backtracks=0)
    _, rows, state = _run(cfg, SCALAR)
    K1 = np.array([[0.5 * rows[0]["grad_norm"]]])  # grad L(0) < 0
    ref = exact_reference(as_task_set(SCALAR))
    assert ref is not None
    at = exact_diagnostics(SCALAR, K1, 0.3, ref.J_star)
    assert at.max_rho < 1 and not at.stable
    assert state.stop_reason == "no_descent" and "undefined (adapted gain not stabilizing)" in state.message
    _, rows, state = _run(cfg.replace(max_backtracks=5), SCALAR)
    assert state.stop_reason is None and rows[0]["backtracks"] == 1


def test_fomaml_direction_that_does_not_descend_l_stops_at_once() -> None:
    """One scalar system, eta = 0.3 at K = 0: grad L = (1 - eta J'') J'(K') with eta J''(0) = 3.3,
    so the first-order direction J'(K') = +1.15 points against grad L = -2.64."""
    assert maml.meta_gradient(SCALAR, [[0.0]], 0.3)[0, 0] < 0 < maml.meta_gradient(
        SCALAR, [[0.0]], 0.3, first_order=True
    )[0, 0]
    res = train(SCALAR, TrainConfig(method="fomaml", alpha=0.01, eta=0.3, iterations=5), progress=False)
    assert res.stop_reason == "no_descent" and res.iterations == 0
    assert "not a descent direction of L(K)" in res.message
    assert np.array_equal(res.K, np.zeros((1, 1)))
    assert (res.history[0]["step_size"], res.history[0]["backtracks"]) == (0.0, 0)


def test_a_destabilizing_step_is_still_diverged() -> None:
    cfg = TrainConfig(method="baseline", alpha=2.0, iterations=1, max_backtracks=1)
    res = train(SCALAR, cfg, progress=False)
    assert res.stop_reason == "diverged" and "destabilizes system(s) s" in res.message


# --------------------------------------------------------------------------- saying it, model-free
def test_a_model_free_run_that_ends_above_l0_says_so(tmp_path: Path) -> None:
    """ZO started at the minimizer of L: any move raises L, and the result says so."""
    eta = 1e-3
    K_star = minimize_scalar(
        lambda k: maml.meta_objective(SCALAR, [[k]], eta), bracket=(0.0, 0.3, 0.6), tol=1e-12
    ).x
    cfg = TrainConfig(
        method="zo", alpha=1e-2, eta=eta, iterations=3, num_meta_samples=5, num_inner_samples=5, seed=3
    )
    res = train(SCALAR, cfg, K0=[[K_star]], out_dir=tmp_path / "run", progress=False)
    obj = res.objective
    assert obj["name"] == "meta_objective" and obj["worse_than_initial"] is True
    assert obj["initial"] == res.history[0]["meta_objective"] and obj["final"] == res.final["meta_objective"]
    assert obj["final"] > obj["initial"]
    assert "the returned gain is worse than K0: the final L(K)" in res.message
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["objective"] == obj and "worse than K0" in summary["message"]
    assert _outcome_summary(res)["objective"] == obj


def test_without_models_there_is_no_objective_to_compare() -> None:
    from lqr_meta_analysis.tasks.adapters import StepFunctionTask

    task = StepFunctionTask(lambda x, u, rng: 0.5 * x + u, d=1, k=1, name="f", Psi=[[1.0]])
    cfg = TrainConfig(method="zo", alpha=1e-3, iterations=1, num_meta_samples=2, num_inner_samples=2,
                      probe_rollouts=2, probe_horizon=20)
    res = train([task], cfg, progress=False)
    assert res.final == {} and res.objective == {} and _outcome_summary(res)["objective"] == {}
