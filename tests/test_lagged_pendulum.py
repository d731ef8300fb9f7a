"""The lagged, saturating pendulum family: exact Jacobians, the start gain, the slow failure mode."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from lqr_meta_analysis import cost, optimal_cost, spectral_radius
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.examples import lagged_pendulum as lp
from lqr_meta_analysis.io import load_systems, save_gain
from lqr_meta_analysis.learning.trainer import probe_stability
from lqr_meta_analysis.tasks.adapters import StepFunctionTask

#: Central differences of a smooth step with h = 1e-6: truncation ~h^2 |f'''| <= 1e-10, rounding
#: ~eps/h ~ 1e-10; 1e-8 leaves a factor 100.
FD_TOL = 1e-8
ENTRY = "lqr_meta_analysis.examples.lagged_pendulum"


def _jacobian(p: lp.LaggedPendulum, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of the noiseless step at x = 0, u = 0."""
    z = np.zeros(4)
    cols = []
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        plus, minus = z + e, z - e
        f = lp.step(p, np.stack([plus[:3], minus[:3]]), np.stack([plus[3:], minus[3:]]))
        cols.append((f[0] - f[1]) / (2 * h))
    J = np.stack(cols, axis=1)
    return J[:, :3], J[:, 3:]


@pytest.mark.parametrize("p", lp.TRAIN + lp.HELDOUT, ids=lambda p: p.name)
def test_linearization_is_the_jacobian_of_the_step(p):
    S = lp.linearized([p])
    A, B = _jacobian(p)
    np.testing.assert_allclose(S[0].A, A, rtol=0, atol=FD_TOL)
    np.testing.assert_allclose(S[0].B, B, rtol=0, atol=FD_TOL)
    np.testing.assert_array_equal(lp.step(p, np.zeros((1, 3)), np.zeros((1, 1))), np.zeros((1, 3)))


def test_linearization_sees_the_change_of_a_parameter():
    """The Jacobian test is not vacuous: a pendulum 10 % longer has a different Jacobian."""
    p = lp.TRAIN[0]
    A_long, _ = _jacobian(replace(p, l=1.1 * p.l))
    assert np.max(np.abs(lp.linearized([p])[0].A - A_long)) > 100 * FD_TOL


def test_actuator_saturates():
    """Whatever the command, the delivered torque moves towards at most +-U_MAX."""
    p = lp.TRAIN[0]
    x = np.zeros((2, 3))
    nxt = lp.step(p, x, np.array([[1e6], [-1e6]]))
    a = np.exp(-lp.DT / p.T)
    np.testing.assert_allclose(nxt[:, 2], [(1 - a) * lp.U_MAX, -(1 - a) * lp.U_MAX], rtol=1e-15)


def test_family_is_seeded_and_within_its_ranges():
    assert lp.family(5, seed=5) == lp.TRAIN
    assert lp.family(5, seed=7) != lp.TRAIN
    names = [p.name for p in lp.TRAIN + lp.HELDOUT]
    assert len(set(names)) == len(names) == 8
    for p in lp.TRAIN + lp.HELDOUT:
        for key, (lo, hi) in lp.RANGES.items():
            assert lo <= getattr(p, key) <= hi


def test_tasks_are_step_function_tasks():
    for make, params in ((lp.tasks, lp.TRAIN), (lp.heldout, lp.HELDOUT)):
        T = make()
        assert all(isinstance(t, StepFunctionTask) and (t.d, t.k) == (3, 1) for t in T)
        assert [t.name for t in T] == [p.name for p in params]
    S = lp.linearized()
    assert (S.d, S.k, len(S)) == (3, 1, 5) and list(S.names) == [p.name for p in lp.TRAIN]


def test_same_seed_same_rollouts():
    t = lp.tasks()[1]
    K = np.broadcast_to(lp.K0, (4, 1, 3))
    a = t.rollout_costs(K, horizon=30, rng=3).costs
    np.testing.assert_array_equal(a, t.rollout_costs(K, horizon=30, rng=3).costs)
    assert not np.array_equal(a, t.rollout_costs(K, horizon=30, rng=4).costs)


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
