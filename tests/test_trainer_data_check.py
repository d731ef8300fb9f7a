"""The trainer's model-free rules of issue 19: iterates certified from data, the variance-aware
step, the trust region, ``steps = "auto"`` in a run folder."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.estimators import estimate_meta_gradient
from lqr_meta_analysis.learning.iterate_check import DataLedger, check_iterate, commit
from lqr_meta_analysis.learning.trainer import (
    TrainState,
    _accept_step,
    iteration_rng,
    meta_step,
    probe_stability,
    train,
)
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks import as_task_set

#: x+ = 1.2 x + u + w: K0 = 0.5 gives a_cl = 0.7; K0 - alpha G with G = 1 gives 0.7 + alpha.
PLANT = LQRSystem([[1.2]], [[1.0]], [[1.0]], [[1.0]], [[0.01]], name="slow")
K0 = np.array([[0.5]])
G = np.array([[1.0]])


def _ledger(T, cfg) -> DataLedger:
    """The ledger after check 0 at K0 (as ``train`` starts it)."""
    empty = DataLedger.empty(T)
    return commit(empty, check_iterate(T, K0, 0, empty, cfg, rng=1))


def test_a_slow_instability_passes_the_probe_and_the_data_check_rejects_it() -> None:
    """The full step lands on a_cl = 1.004: a 16 x 50-step probe accepts it (the trainer's old
    rule), the data check does not, and the halved step (a_cl = 0.852) is certified."""
    T = as_task_set([PLANT])
    cfg = TrainConfig(method="zo", alpha=0.304, probe_horizon=50, probe_rollouts=16, max_backtracks=3,
                      cost_jump_factor=0.0, check_input_noise=0.3)
    assert probe_stability(T, K0 - cfg.alpha * G, rollouts=16, horizon=50, rng=0).stable
    by_probe = _accept_step(T, K0, G, cfg, np.random.default_rng(5), None, 0)
    assert by_probe.backtracks == 0 and by_probe.K is not None
    assert abs(1.2 - by_probe.K[0, 0]) > 1  # the probe let a destabilizing gain through

    data_cfg = cfg.replace(iterate_check="data")
    # G ascends J, so the descent test on the ledger's models would refuse the step before any check
    # (test_blackbox_descent.py); without a fitted stage cost it does not run: the data check alone
    ledger = dataclasses.replace(_ledger(T, data_cfg), stage_cost=(None,))
    step = _accept_step(T, K0, G, data_cfg, np.random.default_rng(5), None, 0, ledger=ledger)
    assert step.K is not None and step.backtracks >= 1
    assert abs(1.2 - step.K[0, 0]) < 1  # what was accepted is stabilizing
    assert step.check is not None and step.check.status == "certified"
    assert step.check.confidence == pytest.approx(1 - 0.05 / ((step.check.n + 1) * (step.check.n + 2)))
    # every check entered the ledger, the rejected ones too (the union bound counts them)
    assert step.ledger is not None and step.ledger.checks == ledger.checks + step.backtracks + 1


def test_the_variance_scale_is_the_estimates_own_noise_to_signal() -> None:
    """``variance_step``: the step is ``alpha (||g||^2 - V) / ||g||^2`` with ``V`` the trace variance
    the estimate reports, recomputed here from the same stream."""
    S = [LQRSystem([[0.9]], [[1.0]], name="a"), LQRSystem([[0.8]], [[1.0]], name="b")]
    T = as_task_set(S)
    cfg = TrainConfig(method="zo2", alpha=0.05, eta=1e-3, num_meta_samples=20, num_inner_samples=2,
                      radius=0.1, variance_step=True, record_exact=False, probe_horizon=50)
    state, row = meta_step(T, TrainState(K=np.zeros((1, 1))), cfg, iteration_rng(0, 0))
    est = estimate_meta_gradient(T, np.zeros((1, 1)), eta=cfg.eta, options=cfg.estimator_options(),
                                 rng=iteration_rng(0, 0).spawn(2)[0])
    g2, V = float(np.sum(est.gradient**2)), est.trace_variance
    assert math.isfinite(V) and V > 0
    assert row["variance_scale"] == pytest.approx(max(g2 - V, 0.0) / g2, rel=1e-12)
    if row["backtracks"] == 0 and row["variance_scale"] > 0:
        assert row["step_size"] == pytest.approx(cfg.alpha * row["variance_scale"], rel=1e-12)


def test_the_trust_region_caps_the_first_step_at_its_fraction_of_the_boundary_distance() -> None:
    """Exact method on a scalar system: the stable set along -G ends at a_cl = -1, i.e. at
    ``t* = 1.7`` from a_cl = 0.7; with fraction 0.5 the first step tried is 0.85, whatever alpha."""
    T = as_task_set([PLANT])
    from lqr_meta_analysis.learning.diagnostics import exact_reference

    cfg = TrainConfig(method="baseline", alpha=10.0, trust_region=0.5, max_backtracks=0)
    step = _accept_step(T, K0, -G, cfg, np.random.default_rng(0), exact_reference(T), 0)
    assert step.trust == pytest.approx(0.5 * 1.7, rel=1e-6)


def test_steps_auto_writes_its_choice_and_a_resumed_run_keeps_it(tmp_path) -> None:
    S = [LQRSystem([[0.9]], [[1.0]], name="a"), LQRSystem([[0.8]], [[1.0]], name="b")]
    cfg = TrainConfig(method="zo2", steps="auto", iterations=2, seed=2, checkpoint_every=1,
                      final_check="none", probe_horizon=50)
    first = train(S, cfg, out_dir=tmp_path, progress=False)
    doc = json.loads((tmp_path / "steps.json").read_text())
    assert doc["format"] == "lqr-meta/steps" and doc["choice"]["alpha"] == first.steps["alpha"]
    written = TrainConfig.from_toml(tmp_path / "config.toml")
    assert written.alpha == first.steps["descent_alpha"] and written.variance_step
    resumed = train(S, cfg.replace(iterations=3), out_dir=tmp_path, resume=True, progress=False)
    fresh = train(S, cfg.replace(iterations=3), progress=False)
    assert np.array_equal(resumed.K, fresh.K)


def test_a_zero_variance_step_still_ends_the_iteration(monkeypatch) -> None:
    """Where ``||g_hat||^2 <= V`` the step is zero, ``K_{n+1} = K_n``, and the run goes on to the
    next iteration's stream (before the fix the same iteration repeated forever)."""
    from lqr_meta_analysis.learning import trainer

    monkeypatch.setattr(trainer, "_variance_scale", lambda cfg, g, v: 0.0)
    S = [LQRSystem([[0.9]], [[1.0]], name="a")]
    cfg = TrainConfig(method="zo2", iterations=3, variance_step=True, num_meta_samples=4, num_inner_samples=2,
                      final_check="none", record_exact=False, probe_horizon=50)
    res = train(S, cfg, progress=False)
    assert res.iterations == 3 and [r["iteration"] for r in res.history] == [0, 1, 2]
    assert all(r["variance_scale"] == 0.0 and r["step_size"] == 0.0 for r in res.history)
    assert np.array_equal(res.K, np.zeros((1, 1)))


def test_iterate_fallback_reaches_the_data_check(monkeypatch) -> None:
    """``iterate_fallback = "reject"``: the trainer asks the data check never to accept a task on the
    growing probe (the check's own behaviour is tested in test_iterate_check.py)."""
    from lqr_meta_analysis.learning import trainer

    seen = []

    def spy(*args, **kwargs):
        seen.append(kwargs["fallback"])
        return check_iterate(*args, **kwargs)

    monkeypatch.setattr(trainer, "check_iterate", spy)
    T = as_task_set([PLANT])
    cfg = TrainConfig(method="zo", alpha=0.1, iterate_check="data", iterate_fallback="reject",
                      max_backtracks=0, probe_horizon=50, check_input_noise=0.3)
    trainer._accept_step(T, K0, -G, cfg, np.random.default_rng(5), None, 0, ledger=_ledger(T, cfg))
    assert seen == ["reject"]  # (-G descends J: the descent test lets the step reach the check)
    with pytest.raises(Exception, match="iterate_fallback"):
        TrainConfig(iterate_fallback="maybe")
