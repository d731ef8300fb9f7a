"""Tests of ``steps = "auto"`` with method zo_hf (learning.steps.choose_steps, the zo_hf recipe)."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from lqr_meta_analysis.learning import TrainConfig
from lqr_meta_analysis.learning.config import MAX_SAMPLE_GROWTH
from lqr_meta_analysis.learning.hessian_free import hf_rollouts_per_task
from lqr_meta_analysis.learning.steps import (
    AUTO_GAMMA,
    HF_HVP_FRACTION,
    HORIZON_TOLERANCE,
    INNER_DISPLACEMENT,
    ProbeOptions,
    choose_horizon,
    choose_steps,
    horizon_bias_bound,
    variance_aware_step,
)
from lqr_meta_analysis.systems import LQRSystem, SystemSet

#: The frames of the budget before the split (ProbeOptions.hf_frames), the bench's ``zo_hf-vln``.
FRAMES = 8


@pytest.fixture(scope="module")
def scalar_set():
    """Three scalar plants, the slowest open loop rho = 0.9 (K0 = 0): the rule's horizon is 96 > 50."""
    return SystemSet([LQRSystem([[a]], [[1.0]], name=f"a{a}") for a in (0.9, 0.8, 0.7)])


def _cfg(**changes):
    return TrainConfig(method="zo_hf", directions="orthogonal", common_noise=1000, steps="auto").replace(
        **changes)


@pytest.fixture(scope="module")
def hf_choice(scalar_set):
    return choose_steps(scalar_set, [[0.0]], _cfg(), rng=0)


def test_zo_hf_auto_horizon_is_the_closed_form(scalar_set, hf_choice):
    """horizon_tolerance = 0 in the config: zo_hf takes HORIZON_TOLERANCE, l = ceil((1 + rho^2) /
    (tol (1 - rho^2))) at the slowest loop of the models identified around K0 (choose_horizon's, the
    same stream), rho close to the true 0.9; zo2 keeps the configured horizon at tolerance 0."""
    K0 = [[0.0]]
    hc = choose_horizon(scalar_set, K0, _cfg(), tolerance=HORIZON_TOLERANCE, rng=0)
    assert hc.models == "identified" and hc.max_rho == pytest.approx(0.9, abs=0.02)
    l = math.ceil(horizon_bias_bound(hc.max_rho, 1) / HORIZON_TOLERANCE)
    assert hf_choice.horizon == hc.horizon == l > 50
    assert horizon_bias_bound(hc.max_rho, l) <= HORIZON_TOLERANCE < horizon_bias_bound(hc.max_rho, l - 1)
    assert abs(l - 96) <= 15  # the true rho's horizon (1.81 / (0.1 x 0.19) = 95.3)
    assert f"horizon_tolerance {HORIZON_TOLERANCE:g}" in hf_choice.why["horizon"]
    zo2 = choose_steps(scalar_set, K0, TrainConfig(method="zo2", num_meta_samples=20, num_inner_samples=5),
                       rng=0)
    assert zo2.horizon == 50 and "horizon_tolerance = 0" in zo2.why["horizon"]
    tight = choose_steps(scalar_set, K0, _cfg(horizon_tolerance=0.05), rng=0)  # the config's tolerance wins
    assert tight.horizon == math.ceil(horizon_bias_bound(hc.max_rho, 1) / 0.05)


def test_zo_hf_auto_split_of_the_frames_budget(hf_choice):
    """D = M = 8 frames before the split; M the fewest frames (>= 2) whose inner noise moves an adapted
    gain by <= 0.1 r, D the most within the budget's queries (hf_sample_sizes' rule); the rollouts
    counted are the identification's, the split's probe and the probe at the split."""
    ch = hf_choice
    base = _cfg(radius=ch.radius, eta=ch.eta, horizon=ch.horizon, hvp_step=ch.hvp_step).estimator_options()
    cost = lambda D, M: hf_rollouts_per_task(  # noqa: E731
        dataclasses.replace(base, num_meta_samples=D, num_inner_samples=M), 1, 1)
    budget = cost(FRAMES, FRAMES)
    D, M, v_in = ch.num_meta_samples, ch.num_inner_samples, ch.inner_trace_variance
    need = ch.eta**2 * v_in / (INNER_DISPLACEMENT * ch.radius) ** 2
    assert M == min(FRAMES, max(2, math.ceil(need)))
    assert cost(D, M) <= budget < cost(D + 1, M) and D > FRAMES
    assert ch.rollouts_per_iteration == 3 * cost(D, M)  # three tasks
    identify = ProbeOptions().identify_rollouts * 3
    spent = ch.probe_rollouts - identify - 3 * budget  # the split's probe costs the budget per task
    assert spent in (3 * cost(D, M), 6 * cost(D, M))  # one probe at the split, or two pooled
    assert "hf_sample_sizes" in ch.why["num_meta_samples"]
    assert f"M = {M}, D = {D}" in ch.why["num_inner_samples"]


def test_zo_hf_auto_steps_and_switches(scalar_set, hf_choice):
    """r, eta and the descent step are check's on the identified models (as for zo2); alpha at K0 the
    smaller of it and the variance-aware step at the probe; hvp_step r / 4 unless configured;
    applied: variance_step and adaptive_samples on; JSON, deterministic."""
    ch = hf_choice
    assert ch.models == "identified" and "identified" in ch.why["radius"] and "identified" in ch.why["eta"]
    alpha_var = variance_aware_step(ch.smoothness, ch.grad_norm, ch.trace_variance, gamma=AUTO_GAMMA)
    assert ch.alpha == pytest.approx(min(ch.descent_alpha, alpha_var), rel=1e-12)
    assert ch.descent_alpha <= AUTO_GAMMA / ch.smoothness * (1 + 1e-12)
    assert ch.trace_variance == pytest.approx(ch.per_sample_trace_variance / ch.num_meta_samples, rel=1e-12)
    assert ch.hvp_step == pytest.approx(HF_HVP_FRACTION * ch.radius, rel=1e-15)
    assert set(ch.why) == {"models", "radius", "eta", "alpha", "num_meta_samples", "num_inner_samples",
                           "trust_fraction", "horizon", "hvp_step", "variance_step", "adaptive_samples"}
    assert all("\n" not in line for line in ch.why.values())
    cfg = ch.apply(_cfg(seed=3))
    assert (cfg.alpha, cfg.eta, cfg.radius, cfg.num_meta_samples, cfg.num_inner_samples, cfg.horizon,
            cfg.hvp_step, cfg.variance_step, cfg.adaptive_samples, cfg.seed) == (
        ch.descent_alpha, ch.eta, ch.radius, ch.num_meta_samples, ch.num_inner_samples, ch.horizon,
        ch.hvp_step, True, True, 3)
    assert cfg.sample_cap() == MAX_SAMPLE_GROWTH * ch.num_meta_samples
    json.dumps(ch.to_dict(), allow_nan=False)
    assert choose_steps(scalar_set, [[0.0]], _cfg(), rng=0).to_dict() == ch.to_dict()
    kept = choose_steps(scalar_set, [[0.0]], _cfg(hvp_step=0.002), rng=0)
    assert kept.hvp_step == 0.002 and "kept from the config" in kept.why["hvp_step"]

