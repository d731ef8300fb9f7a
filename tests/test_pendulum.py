"""The Gymnasium pendulum family (lqr_meta_analysis.examples.pendulum) against Gymnasium itself."""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import lqr_meta_analysis as lm  # noqa: E402
from lqr_meta_analysis.examples import pendulum as pd, pendulum_study as st  # noqa: E402
from lqr_meta_analysis.sysid.experiment import identify_tasks  # noqa: E402

P = pd.TRAIN[0]
K_GOOD = np.array([[18.0, 5.0]])


def test_linearization_is_the_jacobian_of_env_step():
    """Central differences of Gymnasium's own Pendulum-v1 step at upright (no noise wrapper)."""
    env = gymnasium.make("Pendulum-v1", g=P.g).unwrapped
    env.m, env.l = P.m, P.l
    env.reset(seed=0)

    def step(z):
        env.state = np.array(z[:2], dtype=np.float64)
        env.step(np.array([z[2]]))
        return np.array(env.state)

    h = 1e-6
    J = np.column_stack([(step(h * e) - step(-h * e)) / (2 * h) for e in np.eye(3)])
    s = pd.linearized(P)
    np.testing.assert_allclose(J, np.hstack([s.A, s.B]), atol=1e-8)


def test_reset_and_process_noise_statistics():
    """theta_0 and one step's noise have the stated standard deviations (n = 400: the sample
    standard deviation is within 4 x 3.5% of the truth)."""
    env = pd.NearUpright(P)
    x0, w = [], []
    for seed in range(400):
        env.reset(seed=seed)
        u = env.unwrapped
        x0.append(np.array(u.state))
        u.state = np.zeros(2)
        env.step(np.zeros(1, dtype=np.float32))  # from rest at upright: the deterministic step stays at 0
        w.append(np.array(u.state))
    x0, w = np.array(x0), np.array(w)
    np.testing.assert_allclose(x0.std(axis=0), [pd.THETA0_STD, pd.OMEGA0_STD], rtol=0.14)
    np.testing.assert_allclose(w.std(axis=0), pd.NOISE_STD, rtol=0.14)


def test_stage_cost_is_the_negative_reward():
    task = pd.make_task(P, num_envs=4)
    tr = task.rollout_trajectories(np.repeat(K_GOOD[None], 4, axis=0), horizon=30, rng=0)
    x, u = tr.x[:, :-1], np.clip(tr.u, -pd.MAX_TORQUE, pd.MAX_TORQUE)
    g = x[..., 0] ** 2 + 0.1 * x[..., 1] ** 2 + 0.001 * u[..., 0] ** 2
    np.testing.assert_allclose(tr.costs, g, rtol=1e-5, atol=1e-9)  # float32 observations


def test_identified_pendulum_bound_covers_the_jacobian():
    """Closed-loop excitation around a stabilizing gain: the bound covers the Jacobian, no flag."""
    task = pd.make_task(P, num_envs=50)
    ident = identify_tasks([task], rollouts=100, horizon=100, input_noise=0.5, gain=K_GOOD, rng=0)
    (m,), (rec,) = ident.models, ident.records
    s = pd.linearized(P)
    assert np.linalg.norm(np.hstack([m.A - s.A, m.B - s.B]), 2) <= rec.eps
    assert rec.diagnostics is not None and not rec.diagnostics.flagged
    # the env charges the clipped torque (0.2% of these steps clip): a near but inexact fit, said so
    np.testing.assert_allclose(np.diag(m.Q), [1.0, 0.1], rtol=2e-2)
    np.testing.assert_allclose(m.R, [[0.001]], rtol=5e-2)
    assert any("relative residual" in w for w in ident.warnings)


def test_falling_pendulum_is_flagged_nonlinear():
    """No feedback for 60 steps: the pendulum falls, the residuals are far from linear-Gaussian."""
    task = pd.make_task(P, num_envs=20)
    ident = identify_tasks([task], rollouts=20, horizon=60, input_noise=0.5, rng=0)
    assert ident.records[0].diagnostics.flagged
    assert any("P1-0" in w and "does not hold" in w for w in ident.warnings)


def test_train_iterates_match_train():
    tasks = [pd.make_task(p, num_envs=4) for p in pd.TRAIN[:2]]
    cfg = lm.TrainConfig(
        method="zo2", iterations=2, alpha=2e4, eta=10.0, radius=0.5, num_meta_samples=2,
        num_inner_samples=1, horizon=10, tolerance=1e-12, probe_rollouts=4, probe_horizon=20, seed=3,
    )
    Ks, rows, _ = st.train_iterates(tasks, cfg, np.array([[20.0, 4.0]]))
    res = lm.train(tasks, cfg, K0=np.array([[20.0, 4.0]]), progress=False)
    np.testing.assert_array_equal(Ks[-1], res.K)
    assert len(rows) == len(res.history)


def test_chattering_limit_cycle_is_not_balanced():
    """The shortest held-out pendulum under a high gain: linearized loop unstable (an eigenvalue
    near -1.15), the torque saturates every other step, the angle stays small: not balanced."""
    p = pd.HELDOUT[2]
    K = np.array([[20.5, 5.8]])
    assert lm.spectral_radius(pd.linearized(p), K) > 1.1
    out = st.simulate_policy(pd.make_task(p, num_envs=8), K, rollouts=8, horizon=200, rng=0)
    assert out["never_fell"] and not out["settled"] and not out["balanced"]
    assert out["clipped_fraction_last_quarter"] > 0.3


def test_simulation_tells_falling_from_balanced():
    task = pd.make_task(P, num_envs=8)
    good = st.simulate_policy(task, K_GOOD, rollouts=8, horizon=100, rng=0)
    bad = st.simulate_policy(task, [[2.0, 0.5]], rollouts=8, horizon=100, rng=0)
    assert good["balanced"] and good["max_abs_theta"] < 0.2 and good["clipped_fraction"] == 0.0
    assert not bad["balanced"] and bad["max_abs_theta"] >= st.FALL_ANGLE


def test_missing_gymnasium_says_how_to_install(monkeypatch):
    """Without Gymnasium the pendulum tasks fail with an ImportError naming the extra to install."""
    import sys

    from lqr_meta_analysis.examples import pendulum as pd

    monkeypatch.setitem(sys.modules, "gymnasium", None)  # makes `import gymnasium` raise
    with pytest.raises(ImportError, match=r"lqr-meta-analysis\[gym\]"):
        pd.make_task(pd.HELDOUT[0])
