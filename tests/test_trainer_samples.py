"""``adaptive_samples``: the outer sample size ``D`` grows during training by the norm test of
Byrd, Chin, Nocedal, Wu (2012, eq. (3.9), (3.12)), from the estimate's own variance."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lqr_meta_analysis.cli import build_parser
from lqr_meta_analysis.cli._train import _config
from lqr_meta_analysis.errors import ValidationError
from lqr_meta_analysis.learning import trainer
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.estimators import MetaGradientEstimate, estimate_meta_gradient
from lqr_meta_analysis.learning.hessian_free import hf_rollouts_per_task
from lqr_meta_analysis.learning.steps import grow_sample_size, rollouts_per_iteration
from lqr_meta_analysis.learning.trainer import TrainState, iteration_rng, meta_step, train
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks import as_task_set

SCALAR = [LQRSystem([[0.9]], [[1.0]], name="a"), LQRSystem([[0.8]], [[1.0]], name="b")]
#: Faster loops: ZO steps of 0.05 from K = 0 stay well inside the stabilizing set.
FAST = [LQRSystem([[0.5]], [[1.0]], name="a"), LQRSystem([[0.6]], [[1.0]], name="b")]
#: (d, k) = (2, 1): an orthogonal frame is 2 directions.
PAIR = [
    LQRSystem([[0.9, 0.1], [0.0, 0.8]], [[0.0], [1.0]], name="p"),
    LQRSystem([[0.85, 0.1], [0.0, 0.7]], [[0.0], [1.0]], name="q"),
]


def _fake_estimator(seen: list[int], *, g: float = -0.5, v: float = 3.1):
    """An Algorithm 2 estimate with a known law: gradient ``g`` (``1 x 1``), per-sample variance
    ``v``, so ``tr Var = v / D``; ``D (M + 1)`` rollouts per system; ``seen`` collects each ``D``."""

    def fake(tasks, K, *, eta, options, rng):
        D, b = options.num_meta_samples, len(tasks)
        seen.append(D)
        return MetaGradientEstimate(
            gradient=np.array([[g]]), per_system=np.full((b, 1, 1), g), batch=tuple(tasks.names),
            batch_weights=np.full(b, 1.0 / b), rollouts=b * D * (options.num_inner_samples + 1), diverged=0,
            inner_diverged=0, outer_diverged=0, used=b * D, trace_variance=v / D, per_sample_trace_variance=v,
        )  # fmt: skip

    return fake


#: Fake-estimator runs: D_0 = 10, steps small enough to stay stabilizing, no cost-jump probe.
FAKE = TrainConfig(method="zo", alpha=0.01, eta=0.0, num_meta_samples=10, num_inner_samples=1, iterations=4,
                   adaptive_samples=True, record_exact=False, final_check="none", probe_horizon=20,
                   probe_rollouts=2, cost_jump_factor=0.0)  # fmt: skip


def test_the_sample_size_is_eq_3_12s_closed_form_on_a_known_variance(monkeypatch) -> None:
    """``||g|| = 0.5``, ``v = 3.1``, ``theta = 0.5``: ``D_1 = ceil(3.1 / (0.25 x 0.25)) = 50``; there the
    test passes (``3.1 / 50 = 0.062 <= 0.0625``), so ``D`` stays 50."""
    seen: list[int] = []
    monkeypatch.setattr(trainer, "estimate_meta_gradient", _fake_estimator(seen))
    res = train(SCALAR, FAKE, progress=False)
    assert seen == [10, 50, 50, 50]
    rows = res.history
    assert [r["meta_samples"] for r in rows] == seen
    assert [r["next_meta_samples"] for r in rows] == [50, 50, 50, 50]
    assert rows[0]["norm_test_ratio"] == pytest.approx((3.1 / 10) / (0.25 * 0.25), rel=1e-12)
    assert rows[1]["norm_test_ratio"] == pytest.approx((3.1 / 50) / (0.25 * 0.25), rel=1e-12)
    assert rows[1]["norm_test_ratio"] < 1
    # the rollouts: the estimate at D_n plus one probe of the accepted candidate per system
    assert all(r["backtracks"] == 0 for r in rows)
    assert [r["rollouts"] for r in rows] == [2 * D * 2 + 2 * 2 for D in seen]


def test_without_growth_the_sample_size_stays(monkeypatch) -> None:
    """The same run with ``adaptive_samples`` off estimates with ``D = 10`` every iteration (the
    growth above is the option's doing) and writes no sample-size keys."""
    seen: list[int] = []
    monkeypatch.setattr(trainer, "estimate_meta_gradient", _fake_estimator(seen))
    res = train(SCALAR, FAKE.replace(adaptive_samples=False), progress=False)
    assert seen == [10] * 4
    assert not any("meta_samples" in r for r in res.history)


def test_the_sample_size_never_shrinks_and_respects_the_cap(monkeypatch) -> None:
    """``D`` grows towards 50 but is capped at 30; with a smaller variance later (``v`` falling) it
    does not shrink either."""
    seen: list[int] = []
    monkeypatch.setattr(trainer, "estimate_meta_gradient", _fake_estimator(seen))
    res = train(SCALAR, FAKE.replace(max_meta_samples=30), progress=False)
    assert seen == [10, 30, 30, 30]
    assert all(r["norm_test_ratio"] > 1 for r in res.history)  # the test fails, the cap holds

    quiet: list[int] = []
    monkeypatch.setattr(trainer, "estimate_meta_gradient", _fake_estimator(quiet, v=1e-4))
    state, row = meta_step(as_task_set(SCALAR), TrainState(K=np.zeros((1, 1)), num_meta_samples=40),
                           FAKE, iteration_rng(0, 0))
    assert quiet == [40] and row["next_meta_samples"] == 40 == state.num_meta_samples
    # the default cap is MAX_SAMPLE_GROWTH (10) times the configured D
    assert FAKE.sample_cap() == 100 and FAKE.replace(max_meta_samples=30).sample_cap() == 30


def test_the_trainer_uses_the_estimates_own_variance() -> None:
    """Algorithm 2 (two-point): ``D_1`` and the ratio are those of eq. (3.9), (3.12) with the
    variance the estimate reports, recomputed here from the same stream; the row's rollouts count
    the queries at ``D_0``."""
    T = as_task_set(SCALAR)
    cfg = TrainConfig(method="zo2", alpha=0.05, eta=1e-3, num_meta_samples=8, num_inner_samples=2, radius=0.1,
                      adaptive_samples=True, record_exact=False, probe_horizon=50, cost_jump_factor=0.0)
    state, row = meta_step(T, TrainState(K=np.zeros((1, 1))), cfg, iteration_rng(0, 0))
    est = estimate_meta_gradient(T, np.zeros((1, 1)), eta=cfg.eta, options=cfg.estimator_options(),
                                 rng=iteration_rng(0, 0).spawn(2)[0])
    g, V, v = float(np.linalg.norm(est.gradient)), est.trace_variance, est.per_sample_trace_variance
    assert math.isfinite(V) and V > 0
    theta2g2 = 0.25 * g * g
    assert row["norm_test_ratio"] == pytest.approx(V / theta2g2, rel=1e-12)
    expected = min(80, max(8, math.ceil(v / theta2g2)))
    assert row["next_meta_samples"] == expected == state.num_meta_samples
    probes = (row["backtracks"] + 1) * cfg.probe_rollouts * len(T)
    assert row["rollouts"] == rollouts_per_iteration(cfg.estimator_options(), len(T)) + probes


def test_hessian_free_sizes_keep_whole_frames_and_count_their_rollouts() -> None:
    """``zo_hf`` with orthogonal frames of ``d k = 2``: every ``D_n`` is a multiple of 2, never falls,
    is at most the cap, and each row's rollouts are ``hf_rollouts_per_task`` at its ``D_n``."""
    T = as_task_set(PAIR)
    cfg = TrainConfig(method="zo_hf", directions="orthogonal", common_noise=4, alpha=0.02, eta=1e-3,
                      num_meta_samples=4, num_inner_samples=4, radius=0.05, iterations=5,
                      adaptive_samples=True, max_meta_samples=41, record_exact=False, final_check="none",
                      probe_horizon=50, cost_jump_factor=0.0, seed=1)  # fmt: skip
    res = train(PAIR, cfg, progress=False)
    Ds = [r["meta_samples"] for r in res.history]
    assert len(Ds) == 5 and Ds[0] == 4
    assert all(D % 2 == 0 and D <= 40 for D in Ds) and Ds == sorted(Ds)
    assert Ds[1:] == [r["next_meta_samples"] for r in res.history[:-1]]
    assert max(Ds) > 4  # the estimate near the optimum is noisy at D = 4: it grows
    for r in res.history:
        est = hf_rollouts_per_task(cfg.replace(num_meta_samples=r["meta_samples"]).estimator_options(), 1, 2)
        assert r["rollouts"] == len(T) * est + (r["backtracks"] + 1) * cfg.probe_rollouts * len(T)


def test_resume_continues_the_sample_sizes_and_the_same_seed_repeats(tmp_path) -> None:
    cfg = TrainConfig(method="zo2", alpha=0.05, eta=1e-3, num_meta_samples=4, num_inner_samples=2, radius=0.1,
                      iterations=4, adaptive_samples=True, checkpoint_every=2, final_check="none",
                      probe_horizon=50, seed=3)  # fmt: skip
    train(FAST, cfg, out_dir=tmp_path, progress=False)
    resumed = train(FAST, cfg.replace(iterations=7), out_dir=tmp_path, resume=True, progress=False)
    fresh = train(FAST, cfg.replace(iterations=7), progress=False)
    again = train(FAST, cfg.replace(iterations=7), progress=False)
    sizes = [r["meta_samples"] for r in fresh.history]
    assert fresh.iterations == 7 and sizes[4] > sizes[0]  # D grew before the resume point
    assert [r["meta_samples"] for r in resumed.history] == sizes == [r["meta_samples"] for r in again.history]
    assert np.array_equal(resumed.K, fresh.K) and np.array_equal(again.K, fresh.K)
    rows = [json.loads(x) for x in (tmp_path / "history.jsonl").read_text().splitlines()]
    assert [r["next_meta_samples"] for r in rows] == [r["next_meta_samples"] for r in fresh.history]


def test_grow_sample_size_rounds_to_blocks_and_keeps_d_without_a_variance() -> None:
    # v / (theta^2 g^2) = 10 / (0.81 x 1) = 12.3 -> 13 -> two frames of 8 = 16
    assert grow_sample_size(8, 10 / 8, 10.0, 1.0, theta=0.9, maximum=100, block=8) == (16, pytest.approx(
        (10 / 8) / 0.81))
    assert grow_sample_size(8, math.nan, math.nan, 1.0, theta=0.5, maximum=100)[0] == 8
    assert grow_sample_size(8, 1.0, math.nan, 0.0, theta=0.5, maximum=100) == (100, math.inf)
    with pytest.raises(ValidationError, match="theta"):
        grow_sample_size(8, 1.0, 8.0, 1.0, theta=1.0, maximum=100)


def test_config_validates_the_growth_and_the_cli_sets_it() -> None:
    with pytest.raises(ValidationError, match="adaptive_samples.*'maml'"):
        TrainConfig(method="maml", adaptive_samples=True)
    with pytest.raises(ValidationError, match="norm_test_theta"):
        TrainConfig(norm_test_theta=0.0)
    with pytest.raises(ValidationError, match="max_meta_samples"):
        TrainConfig(num_meta_samples=100, max_meta_samples=99)
    assert not TrainConfig().adaptive_samples  # the paper's fixed D by default
    argv = ["train", "paper-2x2", "--out", "x", "--method", "zo2", "--adaptive-samples"]
    args = build_parser().parse_args(argv)
    assert _config(args).adaptive_samples


def test_the_stationary_hessian_free_estimate_is_wired_through_the_config() -> None:
    """``TrainConfig(stationary=True)`` (method ``zo_hf``): the trainer's direction is
    ``estimate_meta_gradient_hf(..., stationary=True)`` from the same stream, not the plain one, and
    the row's rollouts count the control variate's centre rollouts."""
    from lqr_meta_analysis.learning.hessian_free import estimate_meta_gradient_hf

    T = as_task_set(PAIR)
    cfg = TrainConfig(method="zo_hf", directions="orthogonal", common_noise=2, alpha=0.02, eta=1e-3,
                      num_meta_samples=4, num_inner_samples=4, radius=0.05, stationary=True,
                      record_exact=False, probe_horizon=50, cost_jump_factor=0.0)  # fmt: skip
    _, row = meta_step(T, TrainState(K=np.zeros((1, 2))), cfg, iteration_rng(0, 0))
    rng = iteration_rng(0, 0).spawn(2)[0]
    opts = cfg.estimator_options()
    est = estimate_meta_gradient_hf(T, np.zeros((1, 2)), eta=cfg.eta, options=opts, rng=rng, stationary=True)
    plain = estimate_meta_gradient_hf(T, np.zeros((1, 2)), eta=cfg.eta, options=opts,
                                      rng=iteration_rng(0, 0).spawn(2)[0], stationary=False)
    assert row["grad_norm"] == float(np.linalg.norm(est.gradient)) != float(np.linalg.norm(plain.gradient))
    per_task = hf_rollouts_per_task(opts, 1, 2, stationary=True)
    assert per_task > hf_rollouts_per_task(opts, 1, 2, stationary=False)
    assert row["rollouts"] == len(T) * per_task + (row["backtracks"] + 1) * cfg.probe_rollouts * len(T)
