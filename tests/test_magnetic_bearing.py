"""The magnetic-bearing family: the force, the start gain, the slow failure mode, the data check (the
Jacobians, seeds and tasks with the other step family: tests/test_examples_step_families.py)."""

from __future__ import annotations

import json

import numpy as np

from lqr_meta_analysis import cost, optimal_cost, spectral_radius
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.examples import magnetic_bearing as mb
from lqr_meta_analysis.io import save_gain
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.iterate_check import DataLedger, check_iterate
from lqr_meta_analysis.learning.trainer import probe_stability
from lqr_meta_analysis.tasks import as_task_set

ENTRY = "lqr_meta_analysis.examples.magnetic_bearing"
#: The data check's excitation on this family (the benchmark's choice, made on seed 0).
CHECK = TrainConfig(check_input_noise=0.2)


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
