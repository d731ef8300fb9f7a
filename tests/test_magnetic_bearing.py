"""The magnetic-bearing family: exact Jacobians, the start gain, the slow failure mode, the data check."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from lqr_meta_analysis import cost, optimal_cost, spectral_radius
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.examples import magnetic_bearing as mb
from lqr_meta_analysis.io import save_gain
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.iterate_check import DataLedger, check_iterate
from lqr_meta_analysis.learning.trainer import probe_stability
from lqr_meta_analysis.tasks import as_task_set
from lqr_meta_analysis.tasks.adapters import StepFunctionTask

#: Central differences of the smooth sampled map with h = 1e-6: truncation ~h^2 |f'''| (measured
#: 7e-9 at h = 1e-4 and 7e-11 at 1e-5: the h^2 law of an exact Jacobian) plus rounding ~eps/h
#: ~ 1e-10; 1e-8 leaves a factor 100.
FD_TOL = 1e-8
ENTRY = "lqr_meta_analysis.examples.magnetic_bearing"
#: The data check's excitation on this family (the benchmark's choice, made on seed 0).
CHECK = TrainConfig(check_input_noise=0.2)


def _jacobian(p: mb.MagneticBearing, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of the noiseless sampled map at x = 0, u = 0."""
    cols = []
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        f = mb.step(p, np.stack([e[:3], -e[:3]]), np.stack([e[3:], -e[3:]]))
        cols.append((f[0] - f[1]) / (2 * h))
    J = np.stack(cols, axis=1)
    return J[:, :3], J[:, 3:]


@pytest.mark.parametrize("p", mb.TRAIN + mb.HELDOUT, ids=lambda p: p.name)
def test_linearization_is_the_jacobian_of_the_sampled_map(p):
    S = mb.linearized([p])
    A, B = _jacobian(p)
    np.testing.assert_allclose(S[0].A, A, rtol=0, atol=FD_TOL)
    np.testing.assert_allclose(S[0].B, B, rtol=0, atol=FD_TOL)
    np.testing.assert_array_equal(mb.step(p, np.zeros((1, 3)), np.zeros((1, 1))), np.zeros((1, 3)))


@pytest.mark.parametrize("key", sorted(mb.RANGES))
def test_linearization_sees_the_change_of_each_parameter(key):
    """The Jacobian test is not vacuous: each parameter 10 % larger changes the Jacobian."""
    p = mb.TRAIN[0]
    A, B = _jacobian(replace(p, **{key: 1.1 * getattr(p, key)}))
    S = mb.linearized([p])[0]
    assert max(np.max(np.abs(S.A - A)), np.max(np.abs(S.B - B))) > 100 * FD_TOL


def test_the_force_is_odd_and_stiffens_away_from_the_centre():
    """phi(-y, -i) = -phi(y, i) makes the whole map odd (no quadratic term for the residual tests to
    see); a displaced rotor is pulled harder than the linearization says."""
    p = mb.TRAIN[1]
    x = np.array([[0.03, -0.02, 0.01], [0.2, 0.1, -0.3], [0.3, 0.0, 0.0]])
    u = np.array([[3.0], [-20.0], [0.0]])
    np.testing.assert_array_equal(mb.step(p, -x, -u), -mb.step(p, x, u))
    A = mb.linearized([p])[0].A
    v_lin = (A @ x[2])[1]
    assert mb.step(p, x[2:], u[2:])[0, 1] > 1.2 * v_lin > 0


def test_amplifier_saturates_and_retainer_bearing_stops_the_rotor():
    """Whatever the command, the current moves towards at most +-I_MAX: after one sample from
    i = 0 it is (1 - a^n) I_MAX (a = exp(-h / T), n substeps). A rotor flying outwards stops at
    the retainer (|y| = Y_TOUCHDOWN, v = 0)."""
    p = mb.TRAIN[0]
    nxt = mb.step(p, np.zeros((2, 3)), np.array([[1e6], [-1e6]]))
    a_n = np.exp(-mb.DT / p.T)
    np.testing.assert_allclose(nxt[:, 2], [(1 - a_n) * mb.I_MAX, -(1 - a_n) * mb.I_MAX], rtol=1e-12)
    down = mb.step(p, np.array([[0.45, 1.0, 0.0], [-0.45, -1.0, 0.0]]), np.zeros((2, 1)))
    np.testing.assert_array_equal(down[:, :2], [[mb.Y_TOUCHDOWN, 0.0], [-mb.Y_TOUCHDOWN, 0.0]])


def test_family_is_seeded_and_within_its_ranges():
    assert mb.family(5, seed=11) == mb.TRAIN
    assert mb.family(5, seed=13) != mb.TRAIN
    names = [p.name for p in mb.TRAIN + mb.HELDOUT]
    assert len(set(names)) == len(names) == 8
    for p in mb.TRAIN + mb.HELDOUT:
        for key, (lo, hi) in mb.RANGES.items():
            assert lo <= getattr(p, key) <= hi


def test_tasks_are_step_function_tasks():
    for make, params in ((mb.tasks, mb.TRAIN), (mb.heldout, mb.HELDOUT)):
        T = make()
        assert all(isinstance(t, StepFunctionTask) and (t.d, t.k) == (3, 1) for t in T)
        assert [t.name for t in T] == [p.name for p in params]
    S = mb.linearized()
    assert (S.d, S.k, len(S)) == (3, 1, 5) and list(S.names) == [p.name for p in mb.TRAIN]


def test_same_seed_same_rollouts():
    t = mb.tasks()[1]
    K = np.broadcast_to(mb.K0, (4, 1, 3))
    a = t.rollout_costs(K, horizon=30, rng=3).costs
    np.testing.assert_array_equal(a, t.rollout_costs(K, horizon=30, rng=3).costs)
    assert not np.array_equal(a, t.rollout_costs(K, horizon=30, rng=4).costs)


def test_start_gain_stabilizes_every_linearization_with_room_to_improve():
    """K0: rho in [0.8, 0.9] on the training and held-out linearizations (0.80-0.896 today),
    mean J/J* in [1.3, 1.6] on the training ones (1.443 today); open loops unstable."""
    for S in (mb.linearized(), mb.linearized(mb.HELDOUT)):
        rho = [spectral_radius(s, mb.K0) for s in S]
        assert 0.8 <= min(rho) and max(rho) <= 0.9, rho
        assert min(spectral_radius(s, np.zeros((1, 3))) for s in S) > 1.4
    ratios = [cost(s, mb.K0) / optimal_cost(s) for s in mb.linearized()]
    assert 1.3 <= np.mean(ratios) <= 1.6 and min(ratios) > 1.0


def test_slow_instability_passes_a_short_probe_and_then_touches_down():
    """K_SLOW: rho in (1, 1.01) on TRAIN[0] only (a real pole). A 16 x 50-step probe passes it on
    every task (1.0041^50 = 1.23, below the growth factor 10), but all 16 rollouts of 2000 steps
    of that task reach the retainer bearing, which none of K0's do. Fixed seeds: deterministic."""
    S = mb.linearized()
    rho = [spectral_radius(s, mb.K_SLOW) for s in S]
    assert 1.0 < rho[0] < 1.01 and max(rho[1:]) < 1.0, rho
    ev = np.linalg.eigvals(S[0].A - S[0].B @ mb.K_SLOW)
    assert abs(ev[np.argmax(np.abs(ev))].imag) == 0.0
    assert probe_stability(mb.tasks(), mb.K_SLOW, rollouts=16, horizon=50, rng=0).stable
    task = mb.tasks()[0]
    for K, falls in ((mb.K_SLOW, True), (mb.K0, False)):
        tr = task.rollout_trajectories(np.broadcast_to(K, (16, 1, 3)), horizon=2000, rng=1)
        touched = np.max(np.abs(tr.x[:, :, 0]), axis=1) >= mb.Y_TOUCHDOWN
        assert bool(np.all(touched)) is falls and bool(np.any(touched)) is falls


def test_the_data_check_rejects_the_slow_instability():
    """The done-when case: a destabilizing gain that the 50-step probe passes (previous test) is
    not accepted by check_iterate from 16 x 200 excited rollouts per task (the trainer's
    defaults): the drifting task is flagged. Fixed seed."""
    T = as_task_set(mb.tasks())
    slow = check_iterate(T, mb.K_SLOW, 0, DataLedger.empty(T), CHECK, rng=0, cost_bounds=False)
    assert not slow.accept and slow.status != "certified" and "MB11-0" in slow.flagged, slow.statement


def test_the_data_check_certifies_the_start_gain_with_the_truth_inside():
    """The positive control of the previous test: the same check certifies K0 (re-checked in numpy,
    proved exactly), and each true Jacobian lies in its certified ellipsoid (a claim at confidence
    1 - delta_0 / 5 per task; fixed seed)."""
    T = as_task_set(mb.tasks())
    good = check_iterate(T, mb.K0, 0, DataLedger.empty(T), CHECK, rng=0, cost_bounds=False)
    assert good.status == "certified" and good.accept and good.proof == "proved exactly", good.statement
    for m, s in zip(good.model_sets, mb.linearized(), strict=True):
        assert m.contains(s.A, s.B), m.name


def test_cli_train_with_auto_steps_certifies_the_first_iterate(tmp_path, monkeypatch):
    """``train --tasks ... --steps auto --iterate-check data`` from K0: one iteration, its iterate
    certified from data, steps.json written, and the new gain still stabilizes every
    linearization (exact check)."""
    monkeypatch.chdir(tmp_path)
    save_gain(mb.K0, "k0.json")
    (tmp_path / "c.toml").write_text('method = "zo2"\ncheck_input_noise = 0.2\nfinal_check = "none"\n')
    args = ["train", "--tasks", f"{ENTRY}:tasks", "--gain", "k0.json", "--config", "c.toml",
            "--steps", "auto", "--iterate-check", "data", "--iterations", "1", "--out", "run",
            "--no-progress"]
    assert main(args) == 0
    (row,) = [json.loads(line) for line in (tmp_path / "run" / "history.jsonl").read_text().splitlines()]
    assert row["certificate"] == "certified" and row["step_size"] > 0
    assert (tmp_path / "run" / "steps.json").is_file()
    K = np.array(json.loads((tmp_path / "run" / "final_gain.json").read_text())["K"])
    assert max(spectral_radius(s, K) for s in mb.linearized()) < 1.0
