"""The model-free descent rule of ``iterate_check = "data"``: a step along the ZO estimate is
taken only with sufficient decrease of ``L`` on the models identified from the run's data
(learning/cost_ratio.py::identified_descent, learning/ledger.py::ledger_cost_models, the
trainer's ``_accept_step``), checked against closed forms of the scalar LQR."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.cost_ratio import identified_descent
from lqr_meta_analysis.learning.iterate_check import DataLedger, check_iterate, commit
from lqr_meta_analysis.learning.ledger import ledger_cost_models
from lqr_meta_analysis.learning.trainer import ARMIJO_C, TrainState, _accept_step, iteration_rng, meta_step
from lqr_meta_analysis.systems import LQRSystem, SystemSet
from lqr_meta_analysis.tasks import as_task_set

#: x+ = 1.2 x + u + w, Q = R = 1, Psi = 0.01; K0 = 0.5 gives a_cl = 0.7.
A, B, PSI = 1.2, 1.0, 0.01
PLANT = LQRSystem([[A]], [[B]], [[1.0]], [[1.0]], [[PSI]], name="slow")
K0 = np.array([[0.5]])


def J(K: float) -> float:
    """The scalar ergodic cost in closed form (Prop. 1: ``J = P_K Psi``,
    ``P_K = (q + r K^2) / (1 - a_cl^2)``)."""
    a_cl = A - B * K
    return PSI * (1.0 + K**2) / (1.0 - a_cl**2) if abs(a_cl) < 1 else math.nan


def dJ(K: float) -> float:
    a_cl, den = A - B * K, 1.0 - (A - B * K) ** 2
    return PSI * (2.0 * K * den - (1.0 + K**2) * 2.0 * a_cl * B) / den**2


def test_the_step_is_the_first_halving_with_sufficient_decrease() -> None:
    """G = grad J(K0) = -0.0477; from alpha = 100 the candidates K0 + 4.77, + 2.38 are not
    stabilizing, + 1.19 raises J (a_cl = -0.49), + 0.60 is the first with Armijo decrease."""
    S = SystemSet([PLANT])
    G = np.array([[dJ(0.5)]])
    out = identified_descent(S, K0, G, eta=0.0, alpha=100.0, halvings=6, c=ARMIJO_C)
    a, expected = 100.0, None
    for j in range(7):  # the Armijo rule in closed form
        f = J(0.5 - a * G[0, 0])
        if f <= J(0.5) - ARMIJO_C * a * G[0, 0] ** 2:  # NaN fails
            expected = (j, a)
            break
        a /= 2
    assert expected == (3, 12.5)
    assert (out.halvings, out.step) == expected
    assert out.objective == pytest.approx(J(0.5), rel=1e-10)
    assert out.candidate == pytest.approx(J(0.5 - 12.5 * G[0, 0]), rel=1e-10)
    assert out.slope == pytest.approx(G[0, 0] ** 2, rel=1e-10)


def test_a_decrease_below_the_armijo_line_is_refused() -> None:
    """With c = 0.5 from alpha = 12.5: K0 + 0.60 and K0 + 0.30 lower J, but by less than
    c a <G, grad J>; K0 + 0.15 is the first step on the Armijo line's side (a plain decrease test
    would take j = 0, half the constant j = 1)."""
    S, g = SystemSet([PLANT]), dJ(0.5)
    for a in (12.5, 6.25):
        assert J(0.5) - 0.5 * a * g**2 < J(0.5 - a * g) < J(0.5)
    assert J(0.5 - 3.125 * g) <= J(0.5) - 0.5 * 3.125 * g**2
    out = identified_descent(S, K0, np.array([[g]]), eta=0.0, alpha=12.5, halvings=4, c=0.5)
    assert (out.halvings, out.step) == (2, 3.125)


def test_a_passing_first_step_doubles_while_l_hat_falls_up_to_the_cap() -> None:
    """From alpha = 1 (K0 + 0.048) the doublings lower J until a_cl passes its minimum; the cap of
    the trust region stops them earlier; without a cap there is no expansion."""
    S, g = SystemSet([PLANT]), dJ(0.5)
    G = np.array([[g]])

    def expected(cap: float) -> float:
        a = 1.0
        while 2 * a <= cap and J(0.5 - 2 * a * g) < J(0.5 - a * g) and (
                J(0.5 - 2 * a * g) <= J(0.5) - ARMIJO_C * 2 * a * g**2):
            a *= 2
        return a

    assert expected(1e3) == 8.0 and expected(5.0) == 4.0
    for cap in (1e3, 5.0):
        out = identified_descent(S, K0, G, eta=0.0, alpha=1.0, halvings=3, c=ARMIJO_C, maximum=cap)
        assert out.step == expected(cap) and out.doublings == math.log2(expected(cap))
        assert out.candidate == pytest.approx(J(0.5 - out.step * g), rel=1e-10)
    assert identified_descent(S, K0, G, eta=0.0, alpha=1.0, halvings=3, c=ARMIJO_C).step == 1.0


def test_an_ascent_direction_gets_no_step() -> None:
    S = SystemSet([PLANT])
    out = identified_descent(S, K0, np.array([[1.0]]), eta=0.0, alpha=0.1, halvings=4, c=ARMIJO_C)
    assert out.step == 0.0 and out.slope == pytest.approx(dJ(0.5), rel=1e-10) and out.slope < 0
    assert math.isnan(out.candidate)  # no candidate was evaluated


def _ledger(T, cfg) -> DataLedger:
    """The ledger after check 0 at K0 (as ``train`` starts it)."""
    empty = DataLedger.empty(T)
    return commit(empty, check_iterate(T, K0, 0, empty, cfg, rng=1))


CFG = TrainConfig(method="zo", alpha=0.1, iterate_check="data", iterate_fallback="reject", max_backtracks=3,
                  probe_horizon=50, cost_jump_factor=0.0, check_input_noise=0.3, record_exact=False)


def test_the_ledger_models_carry_the_fitted_cost_and_noise() -> None:
    """Identified from check 0 (100 x 50 transitions): Q, R exact (the stage cost is quadratic), and
    ``A, B, Psi`` close to the plant's, so ``L_hat(K0)`` is close to the closed-form ``J(K0)``."""
    T = as_task_set([PLANT])
    ledger = _ledger(T, CFG)
    S = ledger_cost_models(ledger, T.weights)
    assert S is not None
    m = S[0]
    assert m.Q[0, 0] == pytest.approx(1.0, rel=1e-9) and m.R[0, 0] == pytest.approx(1.0, rel=1e-9)
    assert abs(m.A[0, 0] - A) < 0.02 and abs(m.B[0, 0] - B) < 0.05
    assert m.Psi[0, 0] == pytest.approx(PSI, rel=0.1)
    assert identified_descent(S, K0, np.array([[1.0]]), eta=0.0, alpha=0.1, halvings=0,
                              c=ARMIJO_C).objective == pytest.approx(J(0.5), rel=0.1)
    assert ledger_cost_models(replace(ledger, stage_cost=(None,)), T.weights) is None


def test_the_data_check_alone_would_take_an_ascent_step_and_the_descent_test_refuses_it() -> None:
    """G = +1 raises J (a_cl 0.7 -> 0.8): the data check certifies K0 - 0.1 G (it is stabilizing),
    so the old rule took it; the descent test on the ledger's models gives a zero step instead,
    with no rollouts and no check spent."""
    T = as_task_set([PLANT])
    ledger = _ledger(T, CFG)
    G = np.array([[1.0]])
    assert J(0.5 - 0.1) > J(0.5)
    alone = check_iterate(T, K0 - 0.1 * G, ledger.next_check, ledger, CFG, rng=2, fallback="reject")
    assert alone.accept and alone.status == "certified"
    step = _accept_step(T, K0, G, CFG, np.random.default_rng(5), None, 0, ledger=ledger)
    assert step.K is not None and np.array_equal(step.K, K0) and step.step == 0.0
    assert step.rollouts == 0 and step.check is None and step.ledger is ledger
    assert step.descent is not None and step.descent.slope < 0


def test_a_zero_step_ends_the_iteration_and_a_descent_step_lowers_l_hat(monkeypatch) -> None:
    """Through ``meta_step``: the row records ``L_hat`` at ``K_n`` and at ``K_{n+1}`` on the same
    models; an ascent estimate leaves ``K`` and goes on (iteration n + 1), a descent estimate lowers
    ``L_hat`` and its accepted iterate is certified."""
    from lqr_meta_analysis.learning import trainer

    T = as_task_set([PLANT])
    ledger = _ledger(T, CFG)
    for sign in (1.0, -1.0):
        direction = trainer._Direction(np.array([[sign]]), 0, 0, True)
        monkeypatch.setattr(trainer, "_direction", lambda *args, d=direction: d)
        nxt, row = meta_step(T, TrainState(K=K0, ledger=ledger), CFG, iteration_rng(0, 0))
        assert nxt.stop_reason is None and nxt.iteration == 1
        if sign > 0:
            assert row["step_size"] == 0.0 and np.array_equal(nxt.K, K0)
            assert row["identified_objective_next"] == row["identified_objective"]
        else:
            assert row["step_size"] == pytest.approx(0.1) and row["certificate"] == "certified"
            assert row["identified_objective_next"] < row["identified_objective"]
            assert J(0.6) < J(0.5)  # the truth agrees


def test_a_small_but_noisy_estimate_does_not_stop_the_run(monkeypatch) -> None:
    """``||g_hat|| = 5e-7 <= tolerance = 1e-6`` stops an estimate without noise ("converged"), not one
    with ``tr Var = (2e-6)^2``: the gradient may be ``2e-6`` and more."""
    from lqr_meta_analysis.learning import trainer

    T = as_task_set([PLANT])
    cfg = TrainConfig(method="zo", alpha=0.1, tolerance=1e-6, record_exact=False, probe_horizon=50)
    for variance, stopped in ((0.0, True), (4e-12, False)):
        direction = trainer._Direction(np.array([[-5e-7]]), 0, 0, True, variance)
        monkeypatch.setattr(trainer, "_direction", lambda *args, d=direction: d)
        nxt, row = meta_step(T, TrainState(K=K0), cfg, iteration_rng(0, 0))
        assert (nxt.stop_reason == "converged") is stopped, nxt.message
