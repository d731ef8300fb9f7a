"""Tests of the trainer (Algorithm 3), its configuration and the reference methods."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lqr_meta_analysis import examples, lqr, maml
from lqr_meta_analysis.errors import NotStabilizingError, ValidationError
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.evaluate import evaluate_adaptation
from lqr_meta_analysis.learning.trainer import probe_stability, train
from lqr_meta_analysis.systems import LQRSystem, SystemSet

SMALL = {"num_meta_samples": 10, "num_inner_samples": 10, "probe_rollouts": 4, "probe_horizon": 100}


def test_config_toml_round_trip(tmp_path: Path) -> None:
    cfg = TrainConfig(method="zo2", alpha=2.5e-4, batch_size=3, oracle="expected", seed=7)
    path = tmp_path / "c.toml"
    path.write_text(cfg.to_toml())
    assert TrainConfig.from_toml(path) == cfg
    path.write_text(TrainConfig().to_toml())
    assert TrainConfig.from_toml(path).batch_size is None


def test_config_paper_defaults() -> None:
    c = TrainConfig()
    assert (c.alpha, c.eta, c.num_meta_samples, c.num_inner_samples, c.radius, c.horizon, c.batch_size) == (
        1e-3,
        1e-5,
        100,
        100,
        0.05,
        50,
        None,
    )


def test_config_unknown_key_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("alpha = 1e-3\nlearning_rate = 2\n")
    with pytest.raises(ValidationError, match=r"unknown keys \['learning_rate'\]"):
        TrainConfig.from_toml(path)


def test_config_invalid_value_is_rejected() -> None:
    with pytest.raises(ValidationError, match="method = 'sgd', expected one of"):
        TrainConfig(method="sgd")


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("alpha", 0.0, "a finite number > 0"),
        ("radius", -0.1, "a finite number > 0"),
        ("eta", float("nan"), "a finite number >= 0"),
        ("eta", -1e-9, "a finite number >= 0"),
        ("iterations", 0, "a positive integer"),
        ("horizon", True, "a positive integer"),
        ("max_backtracks", -1, "an integer >= 0"),
        ("batch_size", 0, "a positive integer or absent"),
    ],
)
def test_config_numeric_bounds_are_enforced(field: str, value: object, expected: str) -> None:
    """Each boundary of the documented ranges (open at 0 for alpha and r, closed for eta)."""
    with pytest.raises(ValidationError, match=rf"config: {field} = .*expected {expected}"):
        TrainConfig(**{field: value})


def test_config_closed_bounds_accept_zero() -> None:
    c = TrainConfig(eta=0.0, tolerance=0.0, max_backtracks=0, seed=0)
    assert (c.eta, c.tolerance, c.max_backtracks, c.seed) == (0.0, 0.0, 0, 0)


def test_zo_training_lowers_the_cost_ratio_on_paper_2x2() -> None:
    """Paper hyperparameters (alpha = 1e-3, eta = 1e-5, D = M = 100, r = 0.05, l = 50, all 5
    systems), rollout oracle, 4 iterations: the exact average cost ratio decreases (0.695 at
    K = 0; the exact gradient step alone lowers it by ~0.1 per iteration here)."""
    S = examples.load("paper-2x2")
    res = train(S, TrainConfig(iterations=4, seed=0), progress=False)
    first = res.history[0]["cost_ratio"]
    assert res.stop_reason == "max_iterations"
    assert res.final["cost_ratio"] < first - 0.1
    assert all(r["rollouts"] >= 5 * (100 * 100 + 100) for r in res.history)


def test_exact_maml_reaches_a_stationary_point() -> None:
    S = examples.load("paper-2x2")
    res = train(
        S, TrainConfig(method="maml", alpha=0.05, iterations=1000, record_exact=False), progress=False
    )
    assert res.stop_reason == "converged"
    assert np.linalg.norm(maml.meta_gradient(S, res.K, 1e-5)) < 1e-6
    assert res.final["max_rho"] < 1


def test_exact_methods_follow_their_exact_directions() -> None:
    """One step of each reference equals ``K0 - alpha * direction`` computed independently; the
    recorded cosine of the maml direction with the exact meta-gradient is 1."""
    S = examples.load("paper-2x2")
    K0 = np.zeros((2, 2))
    alpha, eta = 0.01, 0.005
    G_base = sum(p * lqr.gradient(s, K0) for s, p in zip(S, S.weights, strict=True))
    for method, G in (
        ("maml", maml.meta_gradient(S, K0, eta)),
        ("fomaml", maml.meta_gradient(S, K0, eta, first_order=True)),
        ("baseline", G_base),
    ):
        res = train(S, TrainConfig(method=method, alpha=alpha, eta=eta, iterations=1), progress=False)
        np.testing.assert_allclose(res.K, K0 - alpha * G, rtol=1e-12, atol=1e-15)
        if method == "maml":
            assert res.history[0]["cosine"] == pytest.approx(1.0, abs=1e-12)


def test_history_row_diagnostics_are_the_exact_quantities_at_the_iterate() -> None:
    """Row 0 describes K0 = 0 (fomaml, eta = 0.005): each diagnostic recomputed from maml / lqr
    / numpy eigenvalues; the cosine is that of the FOMAML direction with the exact grad L."""
    S = examples.load("paper-2x2")
    K0 = np.zeros((2, 2))
    eta = 0.005
    res = train(S, TrainConfig(method="fomaml", alpha=0.01, eta=eta, iterations=1), progress=False)
    row = res.history[0]
    G = maml.meta_gradient(S, K0, eta)
    G_fo = maml.meta_gradient(S, K0, eta, first_order=True)
    Js = maml.optimal_costs(S)
    J_ad = np.array([lqr.cost(s, maml.adapted_gain(s, K0, eta)) for s in S])
    assert row["cost_ratio"] == pytest.approx(maml.average_cost_ratio(S, K0), rel=1e-12)
    assert row["adapted_cost_ratio"] == pytest.approx(S.weights @ (J_ad - Js) / (S.weights @ Js), rel=1e-12)
    assert row["meta_objective"] == pytest.approx(maml.meta_objective(S, K0, eta), rel=1e-12)
    assert row["exact_grad_norm"] == pytest.approx(np.linalg.norm(G), rel=1e-12)
    assert row["max_rho"] == pytest.approx(max(max(abs(np.linalg.eigvals(s.A))) for s in S), rel=1e-12)
    cos = np.sum(G * G_fo) / (np.linalg.norm(G) * np.linalg.norm(G_fo))
    assert row["cosine"] == pytest.approx(cos, abs=1e-12) and row["cosine"] < 1 - 1e-9
    assert row["grad_norm"] == pytest.approx(np.linalg.norm(G_fo), rel=1e-12)


def test_resume_reaches_the_same_gain_bit_for_bit(tmp_path: Path) -> None:
    S = examples.load("paper-2x2")
    cfg = TrainConfig(iterations=6, checkpoint_every=2, seed=11, **SMALL)
    full = train(S, cfg, out_dir=tmp_path / "a", progress=False)
    train(S, cfg.replace(iterations=3), out_dir=tmp_path / "b", progress=False)
    ck = json.loads((tmp_path / "b" / "checkpoint.json").read_text())
    assert ck["iteration"] == 3
    resumed = train(S, cfg, out_dir=tmp_path / "b", resume=True, progress=False)
    assert np.array_equal(full.K, resumed.K)
    assert [r["grad_norm"] for r in full.history] == [r["grad_norm"] for r in resumed.history]
    lines = (tmp_path / "b" / "history.jsonl").read_text().splitlines()
    assert [json.loads(x)["iteration"] for x in lines] == list(range(6))


def test_checkpoint_is_written_every_checkpoint_every_iterations_and_at_the_end(tmp_path: Path) -> None:
    """checkpoint_every = 2, 5 iterations: while row n is reported the checkpoint on disk holds
    the last multiple of 2 reached (none before 2), and the final one holds iteration 5."""
    seen = []

    def cb(row: dict) -> None:
        p = tmp_path / "checkpoint.json"
        seen.append((row["iteration"], json.loads(p.read_text())["iteration"] if p.exists() else None))

    cfg = TrainConfig(method="maml", alpha=0.01, iterations=5, checkpoint_every=2)
    train(examples.load("paper-2x2"), cfg, out_dir=tmp_path, progress=False, callback=cb)
    assert seen == [(n, 2 * (n // 2) if n >= 2 else None) for n in range(5)]
    assert json.loads((tmp_path / "checkpoint.json").read_text())["iteration"] == 5


def test_resume_with_a_different_config_is_rejected(tmp_path: Path) -> None:
    S = examples.load("paper-2x2")
    cfg = TrainConfig(iterations=1, **SMALL)
    train(S, cfg, out_dir=tmp_path, progress=False)
    with pytest.raises(ValidationError, match=r"differs from the checkpoint in \['alpha'\]"):
        train(S, cfg.replace(alpha=0.5), out_dir=tmp_path, resume=True, progress=False)


SCALAR = SystemSet([LQRSystem([[0.8]], [[1.0]], name="s")])
#: zo2 + ergodic oracle in 1-D is deterministic: the central difference of J at K = 0 is ~ -13.2,
#: so alpha = 0.3 jumps to K ~ 3.96 (a - b K ~ -3.2, unstable), then K ~ 1.98 (-1.18, unstable);
#: halving twice reaches K ~ 0.99 (a - b K ~ -0.19, stable).
DIVERGE = {
    "method": "zo2",
    "oracle": "ergodic",
    "alpha": 0.3,
    "iterations": 1,
    "num_meta_samples": 2,
    "num_inner_samples": 2,
    "probe_rollouts": 8,
    "probe_horizon": 200,
}


def test_divergence_backtracks_until_stable_from_rollouts() -> None:
    res = train(SCALAR, TrainConfig(**DIVERGE), progress=False)
    row = res.history[0]
    assert row["backtracks"] == 2
    assert row["step_size"] == pytest.approx(0.3 / 4)
    assert lqr.is_stabilizing(SCALAR[0], res.K)
    # the first candidate K0 - alpha G (G < 0 here) really was unstable
    assert not lqr.is_stabilizing(SCALAR[0], [[0.3 * row["grad_norm"]]])


def test_divergence_stop_branch_keeps_the_last_stable_iterate() -> None:
    res = train(SCALAR, TrainConfig(**DIVERGE, on_divergence="stop"), progress=False)
    assert res.stop_reason == "diverged"
    assert "destabilizes system(s) s" in res.message and "from rollouts" in res.message
    assert np.array_equal(res.K, np.zeros((1, 1)))


def test_backtracking_exhausted_stops() -> None:
    res = train(SCALAR, TrainConfig(**DIVERGE | {"max_backtracks": 0}), progress=False)
    assert res.stop_reason == "diverged" and "after 0 step halvings" in res.message


def test_probe_separates_stable_from_unstable() -> None:
    s = SCALAR
    assert probe_stability(s, np.array([[0.5]]), rng=0).stable
    pr = probe_stability(s, np.array([[-0.3]]), rng=0)  # a - b K = 1.1: grows like 1.1^t
    assert not pr.stable and pr.flagged == ("s",)


def test_probe_flags_geometric_growth_before_any_rollout_diverges() -> None:
    """a - b K = 1.02: over l = 200 steps the stage cost grows like 1.02^(2t) (~1e4 times the
    noise level at the end, far below the divergence bound 1e12), so only the growth test can
    flag it. The reported growth is the documented statistic, recomputed from the same rollouts
    (same child stream): mean second-half stage cost / mean first-half stage cost; its exact
    expectation ratio (``expected_costs``) is ~ 57 here, far above ``growth_factor`` = 10."""
    from lqr_meta_analysis.tasks.simulator import expected_costs, rollout_costs

    s = SCALAR[0]
    K = np.array([[-0.22]])
    pr = probe_stability(SCALAR, K, rollouts=16, horizon=200, rng=5)
    assert pr.diverged == (0,) and not pr.stable and pr.flagged == ("s",)
    child = np.random.default_rng(5).spawn(1)[0]
    out = rollout_costs(s, np.broadcast_to(K, (16, 1, 1)), horizon=200, rng=child)
    first = (out.costs * 200 - out.late_costs * 100) / 100
    assert pr.growth[0] == pytest.approx(out.late_costs.mean() / first.mean(), rel=1e-12)
    e = expected_costs(s, K, horizon=200)
    exact_ratio = e.late_costs[0] / ((e.costs[0] * 200 - e.late_costs[0] * 100) / 100)
    assert exact_ratio > 50 and pr.growth[0] > 10
    # a stable loop (a - b K = 0.3) is not flagged: its growth ratio is ~1
    ok = probe_stability(SCALAR, np.array([[0.5]]), rollouts=16, horizon=200, rng=5)
    assert ok.stable and ok.growth[0] < 2


def test_open_loop_unstable_without_gain_is_a_clear_error() -> None:
    S = SystemSet([LQRSystem([[1.2]], [[1.0]], name="u")])
    with pytest.raises(NotStabilizingError, match="pass an initial gain .*lqr-meta check"):
        train(S, TrainConfig(iterations=1), progress=False)


def test_nonstabilizing_initial_gain_is_rejected() -> None:
    with pytest.raises(NotStabilizingError, match="initial gain is not stabilizing"):
        train(SCALAR, TrainConfig(iterations=1), K0=[[-0.5]], progress=False)


def test_evaluate_adaptation_matches_manual_steps() -> None:
    S = examples.load("paper-2x2")
    K = np.full((2, 2), 0.05)
    eta = 0.02
    out = evaluate_adaptation(S, K, eta=eta, steps=(0, 1, 3))
    s = S[2]
    Ks = [K]
    for _ in range(3):
        Ks.append(Ks[-1] - eta * lqr.gradient(s, Ks[-1]))
    J = [lqr.cost(s, Ks[i]) for i in (0, 1, 3)]
    i = out.names.index(s.label)
    np.testing.assert_allclose(out.cost[i], J, rtol=1e-12)
    Js = lqr.optimal_cost(s)
    np.testing.assert_allclose(out.ratio[i], (np.array(J) - Js) / Js, rtol=1e-10)
    assert out.cost_ratio[0] == pytest.approx(maml.average_cost_ratio(S, K), rel=1e-12)
    assert out.cost_ratio[2] < out.cost_ratio[1] < out.cost_ratio[0]
    # to_dict() is the JSON object (schema of 0.1), the same numbers
    d = out.to_dict()
    assert list(d) == ["mode", "steps", "eta", "J_star", "per_system", "cost_ratio"] and d["mode"] == "exact"
    assert d["per_system"][s.label] == {"cost": out.cost[i].tolist(), "ratio": out.ratio[i].tolist()}
    assert d["cost_ratio"] == out.cost_ratio.tolist() and d["steps"] == [0, 1, 3]
    with pytest.warns(DeprecationWarning, match="use its attributes"):
        assert out["cost_ratio"] == d["cost_ratio"]


def test_all_samples_diverged_is_not_mistaken_for_convergence() -> None:
    """a = 0.9, K = 0, r = 0.05: every inner pair reaches K - 2r = -0.1 where a - bK = 1 (not
    stabilizing, flagged by the ergodic oracle), so no two-point sample survives."""
    S = SystemSet([LQRSystem([[0.9]], [[1.0]], name="edge")])
    res = train(S, TrainConfig(**DIVERGE | {"alpha": 1e-3}), progress=False)
    assert (
        res.stop_reason == "diverged"
        and "every rollout of the meta-gradient estimate diverged" in res.message
    )


def test_history_rows_have_exactly_the_documented_keys() -> None:
    from lqr_meta_analysis.learning.trainer import HISTORY_FIELDS

    res = train(examples.load("paper-2x2"), TrainConfig(iterations=1, **SMALL), progress=False)
    assert set(res.history[0]) == set(HISTORY_FIELDS)
    # estimator + the probes of the current and of the proposed iterate
    assert res.history[0]["rollouts"] == 5 * (10 * 10 + 10) + 2 * 5 * 4


def test_cost_jump_factor_is_off_or_at_least_one() -> None:
    from lqr_meta_analysis.errors import ValidationError

    assert TrainConfig(cost_jump_factor=0).cost_jump_factor == 0
    with pytest.raises(ValidationError, match="cost_jump_factor = 0.5, expected 0 .off. or a number >= 1"):
        TrainConfig(cost_jump_factor=0.5)
