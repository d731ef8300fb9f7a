"""The final gain of a model-free run: certified or refuted from data, never "stable" on a probe."""

from __future__ import annotations

import numpy as np

import lqr_meta_analysis as lm
from lqr_meta_analysis.learning.stability import check_final_gain
from lqr_meta_analysis.learning.trainer import probe_stability
from lqr_meta_analysis.tasks import as_task_set
from lqr_meta_analysis.tasks.adapters import StepFunctionTask

A = np.array([[1.02, 0.1], [0.0, 0.97]])
B = np.array([[0.0], [0.1]])
PSI = 1e-3 * np.eye(2)


def _task(name: str) -> StepFunctionTask:
    """A linear plant as a black box: only its step function (no model for the trainer)."""

    def step(x, u, rng):
        return x @ A.T + u @ B.T

    return StepFunctionTask(step, d=2, k=1, Q=np.eye(2), R=np.eye(1), Psi=PSI, Sigma0=PSI, name=name)


def _rho(K) -> float:
    return float(max(abs(np.linalg.eigvals(A - B @ np.atleast_2d(K)))))


# closed-loop poles {1.004, 0.9}: unstable, but x grows only 1.004^50 = 1.22 times in 50 steps
# (char. polynomial z^2 - (1.99 - 0.1 k2) z + 1.02 (0.97 - 0.1 k2) + 0.01 k1)
K_SLOW = np.array([[0.192, 0.86]])
# closed-loop poles {0.6, 0.7}
K_GOOD = np.array([[13.44, 6.9]])


def test_gains_are_what_the_tests_say():
    assert abs(_rho(K_SLOW) - 1.004) < 1e-9
    assert abs(_rho(K_GOOD) - 0.7) < 1e-9


def test_a_50_step_probe_passes_a_slowly_destabilizing_gain_the_data_check_does_not():
    T = as_task_set([_task("slow")])
    probe = probe_stability(T, K_SLOW, rollouts=16, horizon=50, rng=0)
    assert probe.stable  # the probe is blind to rho = 1.004 over 50 steps
    cfg = lm.TrainConfig(probe_horizon=50)
    rec = check_final_gain(T, K_SLOW, cfg, probe=probe, rng=1)
    assert rec.status in ("refuted", "not_certified"), rec.statement
    probed = "not certified: passed a probe of 16 rollouts x 50 steps"
    assert rec.statement.startswith(("refuted from data", probed))


def test_a_stabilizing_gain_is_certified_from_data_and_is_stable():
    T = as_task_set([_task("a"), _task("b")])
    rec = check_final_gain(T, K_GOOD, lm.TrainConfig(), rng=2)
    assert rec.status == "certified" and rec.method == "ellipsoid_analysis", rec.statement
    assert rec.confidence == 0.95 and "certified from data at confidence 0.95" in rec.statement
    assert rec.details["ellipsoid"]["proof"]["proved"]
    assert _rho(K_GOOD) < 1  # what the certificate claims, against the truth


def test_probe_only_and_models_are_labelled_honestly():
    T = as_task_set([_task("a")])
    rec = check_final_gain(T, K_GOOD, lm.TrainConfig(final_check="probe"), rng=0)
    assert rec.status == "not_certified" and rec.statement.startswith("not certified: passed a probe")
    exact = check_final_gain(as_task_set([lm.LQRSystem(A, B, Psi=PSI)]), K_SLOW, lm.TrainConfig())
    assert exact.status == "unstable" and exact.method == "exact"
    assert abs(exact.details["rho"][0] - _rho(K_SLOW)) < 1e-12


def test_train_records_the_final_check(tmp_path):
    cfg = lm.TrainConfig(method="zo", iterations=2, num_meta_samples=4, num_inner_samples=4, radius=0.05,
                         eta=1e-3, alpha=1e-4, probe_rollouts=4, check_rollouts=40)
    res = lm.train([_task("a"), _task("b")], cfg, K0=K_GOOD, out_dir=tmp_path / "run")
    assert res.stability["status"] == "certified"
    assert "final gain: certified from data at confidence 0.95" in res.message
    import json

    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stability"]["status"] == "certified"
    assert _rho(res.K) < 1
