"""The lagged, saturating pendulum family: saturation, the start gain, the slow failure mode (the
Jacobians, seeds and tasks with the other step family: tests/test_examples_step_families.py)."""

from __future__ import annotations

import json

import numpy as np

from lqr_meta_analysis import cost, optimal_cost, spectral_radius
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.examples import lagged_pendulum as lp
from lqr_meta_analysis.io import load_systems, save_gain
from lqr_meta_analysis.learning.trainer import probe_stability

ENTRY = "lqr_meta_analysis.examples.lagged_pendulum"


def test_actuator_saturates():
    """Whatever the command, the delivered torque moves towards at most +-U_MAX."""
    p = lp.TRAIN[0]
    x = np.zeros((2, 3))
    nxt = lp.step(p, x, np.array([[1e6], [-1e6]]))
    a = np.exp(-lp.DT / p.T)
    np.testing.assert_allclose(nxt[:, 2], [(1 - a) * lp.U_MAX, -(1 - a) * lp.U_MAX], rtol=1e-15)


def test_start_gain_stabilizes_every_linearization_with_room_to_improve():
    """K0: rho in [0.95, 0.98] on the training and held-out linearizations, mean J/J* in
    [1.3, 1.5] on the training ones (1.396 today)."""
    for S in (lp.linearized(), lp.linearized(lp.HELDOUT)):
        rho = [spectral_radius(s, lp.K0) for s in S]
        assert 0.95 <= min(rho) and max(rho) <= 0.98, rho
    ratios = [cost(s, lp.K0) / optimal_cost(s) for s in lp.linearized()]
    assert 1.3 <= np.mean(ratios) <= 1.5 and min(ratios) > 1.0


def test_slow_instability_passes_a_short_probe_and_then_falls():
    """K_SLOW: rho in (1, 1.01) on TRAIN[0] only. A 16 x 50-step probe passes it on every task
    (1.0047^50 = 1.26, below the growth factor 10), but 16 rollouts of 2000 steps of that task
    fall over (|theta| > 1 rad), which K0's do not. Fixed seeds: deterministic."""
    rho = [spectral_radius(s, lp.K_SLOW) for s in lp.linearized()]
    assert 1.0 < rho[0] < 1.01 and max(rho[1:]) < 1.0, rho
    assert probe_stability(lp.tasks(), lp.K_SLOW, rollouts=16, horizon=50, rng=0).stable
    task = lp.tasks()[0]
    for K, falls in ((lp.K_SLOW, True), (lp.K0, False)):
        tr = task.rollout_trajectories(np.broadcast_to(K, (16, 1, 3)), horizon=2000, rng=1)
        assert bool(np.median(np.abs(tr.x[:, -1, 0])) > 1.0) is falls


def test_cli_identify_and_train_from_the_entry_point(tmp_path, monkeypatch, capsys):
    """``identify --tasks`` near upright (small excitation around K0): residuals look linear,
    every Jacobian lies inside its identified error ball (a 0.95-confidence claim, fixed seed)
    and within 20 % of ||[A, B]||_2 of the least-squares model (0.144 / 1.10 at most today);
    ``train --tasks`` runs two iterations from K0."""
    monkeypatch.chdir(tmp_path)
    save_gain(lp.K0, "k0.json")
    args = ["identify", "--tasks", f"{ENTRY}:tasks", "-o", "id.json", "--excite-gain", "k0.json"]
    assert main([*args, "--samples", "40", "--horizon", "50", "--input-noise", "0.1"]) == 0
    assert "FLAGGED" not in capsys.readouterr().out
    S_hat = load_systems("id.json")
    doc = json.loads((tmp_path / "id.json").read_text())
    for s_hat, s, item in zip(S_hat, lp.linearized(), doc["systems"], strict=True):
        err = np.linalg.norm(np.hstack([s_hat.A - s.A, s_hat.B - s.B]), 2)
        assert err <= item["identification"]["eps"]
        assert err <= 0.2 * np.linalg.norm(np.hstack([s.A, s.B]), 2)
    (tmp_path / "c.toml").write_text(
        "num_meta_samples = 10\nnum_inner_samples = 10\nprobe_rollouts = 4\nprobe_horizon = 50\n"
    )
    train = ["train", "--tasks", f"{ENTRY}:tasks", "--gain", "k0.json", "--config", "c.toml"]
    assert main([*train, "--iterations", "2", "--out", "run", "--no-progress"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["tasks"] == [p.name for p in lp.TRAIN]
