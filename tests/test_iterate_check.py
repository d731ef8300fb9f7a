"""Every accepted iterate certified from data (learning/iterate_check.py), checked against the truth.

The tasks are linear systems whose models the check never sees (it only rolls them out), so
what it certifies, refutes or bounds can be compared with the exact quantities. Statistical
assertions hold with the failure probability the check states (<= 5 %); the seeds are fixed.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.linalg

import lqr_meta_analysis as lm
from lqr_meta_analysis.certify.ellipsoid import ModelSet, robust_cost_scale
from lqr_meta_analysis.errors import FileFormatError, ValidationError
from lqr_meta_analysis.learning.iterate_check import (
    DataLedger,
    check_iterate,
    commit,
    growing_probe,
    iterate_delta,
)
from lqr_meta_analysis.learning.trainer import probe_stability
from lqr_meta_analysis.lqr import cost, evaluate, optimal_cost, optimal_gain
from lqr_meta_analysis.tasks import as_task_set
from lqr_meta_analysis.tasks.adapters import StepFunctionTask
from lqr_meta_analysis.tasks.task_set import LQRTask

A = np.array([[1.02, 0.1], [0.0, 0.97]])
B = np.array([[0.0], [0.1]])
PSI = 1e-3 * np.eye(2)
# closed-loop poles {1.004, 0.9}: x grows only 1.004^50 = 1.22 times in 50 steps
K_SLOW = np.array([[0.192, 0.86]])
# closed-loop poles {0.6, 0.7}
K_GOOD = np.array([[13.44, 6.9]])
#: The cost search returns a factor within this fraction of |s - 1| of the optimum (SCALE_RTOL),
#: on the safe side.
SCALE_SLACK = 0.011


def _task(name: str = "slow") -> lm.LQRSystem:
    return lm.LQRSystem(A, B, Psi=PSI, Sigma0=PSI, name=name)


def _rho(K) -> float:
    return float(max(abs(np.linalg.eigvals(A - B @ np.atleast_2d(K)))))


class CostsOnly:
    """A task that returns rollout costs only (no trajectories to identify)."""

    def __init__(self, s: lm.LQRSystem) -> None:
        self._task, self.name, self.d, self.k = LQRTask(s), s.label, s.d, s.k

    def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):
        return self._task.rollout_costs(K, horizon=horizon, rng=rng, divergence_bound=divergence_bound)


def test_gains_are_what_the_tests_say():
    assert abs(_rho(K_SLOW) - 1.004) < 1e-9 and abs(_rho(K_GOOD) - 0.7) < 1e-9


def test_a_slow_instability_passes_the_50_step_probe_but_no_check_certifies_it():
    """rho(A - B K) = 1.004: the trainer's 16 x 50 probe passes the gain; eight checks of 16 x 50
    excited rollouts each (6400 transitions in the end) never certify or accept it."""
    T = as_task_set([_task()])
    assert probe_stability(T, K_SLOW, rollouts=16, horizon=50, rng=0).stable
    cfg = lm.TrainConfig(probe_rollouts=16, probe_horizon=50)
    ledger = DataLedger.empty(T)
    for n in range(8):
        check = check_iterate(T, K_SLOW, n, ledger, cfg, rng=n)
        assert check.status in ("not_certified", "refuted") and not check.accept, check.statement
        assert check.flagged == ("slow",) and check.statement.startswith(("not certified (check", "refuted"))
        ledger = commit(ledger, check)
    assert ledger.transitions == (8 * 16 * 50,) and ledger.checks == 8 and ledger.next_check == 8
    assert math.isnan(ledger.reference_cost[0])  # no accepted iterate: no cost-jump reference


def test_a_fast_instability_is_refuted_from_data():
    """x+ = 1.2 x + u + w under K = -0.1 (a - b K = 1.3): every model within eps of the identified
    one is unstable, so the gain destabilizes the true system with probability >= 1 - delta_0."""
    T = as_task_set([lm.LQRSystem([[1.2]], [[1.0]], Psi=[[0.01]], Sigma0=[[0.01]], name="u")])
    check = check_iterate(T, [[-0.1]], 0, DataLedger.empty(T), lm.TrainConfig(probe_horizon=50), rng=0)
    assert check.status == "refuted" and not check.accept
    assert check.confidence == 1 - iterate_delta(0, 0.95) == pytest.approx(0.975, rel=1e-15)
    assert check.statement.startswith("refuted from data at confidence 0.975")
    assert abs(check.rho[0] - 1.3) < 1e-3


def test_a_stabilizing_gain_is_certified_at_the_check_s_delta():
    """Check n = 3 of a run at confidence 0.95: delta_3 = 0.05 / 20, each of the two tasks at
    delta_3 / 2; the true systems lie in their ellipsoids (fails with probability <= delta_3)."""
    T = as_task_set([_task("a"), _task("b")])
    check = check_iterate(T, K_GOOD, 3, DataLedger.empty(T), lm.TrainConfig(), rng=2)
    assert check.status == "certified" and check.accept, check.statement
    assert check.confidence == pytest.approx(1 - 0.05 / 20, rel=1e-15)
    assert check.statement.startswith("certified from data at confidence 0.9975 (check 3, delta_n = 0.0025")
    assert check.proof == "proved exactly" and check.flagged == ()
    for m in check.model_sets:
        assert m.confidence == pytest.approx(1 - 0.05 / 20 / 2, rel=1e-15) and not m.flagged
        assert m.contains(A, B)
    assert all(abs(r - 0.7) < 0.1 for r in check.rho) and _rho(K_GOOD) < 1
    assert check.rollouts == 2 * 16 and check.horizon == (200, 200)
    json.dumps(check.to_dict())  # a history entry


def test_delta_n_sums_to_one_minus_confidence():
    """sum_{n < N} (1 - c) / ((n + 1)(n + 2)) = (1 - c)(1 - 1 / (N + 1)) (telescoping)."""
    for c in (0.9, 0.95, 0.999):
        for N in (1, 10, 1000):
            total = math.fsum(iterate_delta(n, c) for n in range(N))
            assert total == pytest.approx((1 - c) * (1 - 1 / (N + 1)), rel=1e-12) and total < 1 - c
    with pytest.raises(ValidationError, match="check index n must be an integer >= 0"):
        iterate_delta(-1, 0.95)
    T = as_task_set([_task()])
    cfg = lm.TrainConfig(probe_rollouts=4, probe_horizon=50)
    ledger = commit(DataLedger.empty(T), check_iterate(T, K_GOOD, 5, DataLedger.empty(T), cfg, rng=0))
    with pytest.raises(ValidationError, match="check index n = 5 was used already"):
        check_iterate(T, K_GOOD, 5, ledger, cfg, rng=1)


def test_the_ledger_grows_the_ellipsoid_shrinks_and_the_ledger_round_trips():
    """8 x 100 rollouts a check: the first check's 800 transitions do not certify the rho = 0.7
    gain, the pooled data of the later ones do; only accepted checks set the cost reference."""
    T = as_task_set([_task()])
    cfg = lm.TrainConfig(probe_rollouts=8, probe_horizon=100)
    ledger, radii, accepted, reference = DataLedger.empty(T), [], [], math.nan
    for n in range(5):
        check = check_iterate(T, K_GOOD, n, ledger, cfg, rng=10 + n)
        ledger = commit(ledger, check)
        assert ledger.transitions == ((n + 1) * 800,) and check.transitions == ledger.transitions
        accepted.append(check.accept)
        reference = check.mean_cost[0] if check.accept else reference
        assert np.array_equal(ledger.reference_cost, [reference], equal_nan=True)
        radii.append(check.model_sets[0].ball_radius())
    assert accepted == [False, True, True, True, True]
    assert all(b < a for a, b in zip(radii, radii[1:], strict=False)) and radii[-1] < 0.6 * radii[0]
    again = DataLedger.from_dict(json.loads(json.dumps(ledger.to_dict())))
    assert np.array_equal(again.data[0].factor, ledger.data[0].factor)
    assert again.reference_cost == ledger.reference_cost and np.array_equal(again.stage_cost[0],
                                                                           ledger.stage_cost[0])
    a = check_iterate(T, K_GOOD, 5, again, cfg, rng=99)
    b = check_iterate(T, K_GOOD, 5, ledger, cfg, rng=99)
    assert a.statement == b.statement and a.rho == b.rho  # same seed, same numbers
    with pytest.raises(FileFormatError, match="data ledger: expected format"):
        DataLedger.from_dict({"format": "other"})
    with pytest.raises(ValidationError, match="was made against a ledger with 5 checks"):
        commit(DataLedger.empty(T), a)


def test_a_nonlinear_task_flagged_by_the_residual_tests_is_not_certified():
    """x+ = 0.2 x + 0.3 sin(2 x) + B u + w, excited with s = 1: the residuals are explained by
    cubic terms, so no data certificate is claimed; it is accepted on the growing probe only with
    fallback = "probe", never with "reject"."""
    B0 = np.array([[1.0], [0.5]])
    nl = StepFunctionTask(lambda x, u, rng: 0.2 * x + 0.3 * np.sin(2 * x) + u @ B0.T, d=2, k=1,
                          Psi=1e-4 * np.eye(2), name="nl")
    T = as_task_set([nl])
    cfg = lm.TrainConfig(check_input_noise=1.0)
    strict = check_iterate(T, np.zeros((1, 2)), 0, DataLedger.empty(T), cfg, rng=0, fallback="reject")
    assert strict.status == "not_certified" and not strict.accept and strict.flagged == ("nl",)
    assert "nonlinear" in strict.statement and strict.statement.startswith("not certified (check 0)")
    lenient = check_iterate(T, np.zeros((1, 2)), 0, DataLedger.empty(T), cfg, rng=0)
    assert lenient.status == "not_certified" and lenient.accept
    assert lenient.statement.startswith("not certified: passed a probe of 16 rollouts x ")


def test_tasks_without_trajectories_get_a_probe_long_enough_for_a_slow_instability():
    """The 1.004 instability shows within the grown horizon (cost x10 in ~580 steps); the stable
    gain passes and is recorded as "not certified", never as stable."""
    task = CostsOnly(_task())
    cfg = lm.TrainConfig(probe_rollouts=16, probe_horizon=50)
    for seed in range(3):
        slow = growing_probe(task, K_SLOW, cfg, rng=seed)
        assert not slow.passed and slow.horizon > 50 and "grows" in slow.note
        good = growing_probe(task, K_GOOD, cfg, rng=seed)
        assert good.passed and good.horizon > 50
    T = as_task_set([task])
    check = check_iterate(T, K_GOOD, 0, DataLedger.empty(T), cfg, rng=0)
    assert check.status == "not_certified" and check.accept and math.isnan(check.rho[0])
    probed = f"not certified: passed a probe of 16 rollouts x {check.horizon[0]} steps"
    assert check.statement.startswith(probed)
    bad = check_iterate(T, K_SLOW, 0, DataLedger.empty(T), cfg, rng=0)
    assert not bad.accept and "failed the growing probe" in bad.statement


def test_the_cost_ratio_bounds_contain_the_truth():
    """A well-excited known system (s = 1): after three checks, the identified ratio is within 1 %
    of J(K) / J*, and the factors hold as matrix inequalities for the true system,
    P_K <= s_up P_hat_K and P* >= s_lo* P_hat* (fails with probability <= delta_2 = 0.05 / 12)."""
    S = lm.LQRSystem([[0.8, 0.2], [0.0, 0.7]], [[1.0], [0.5]], Psi=0.01 * np.eye(2), name="k")
    K = np.array([[0.3, 0.2]])
    true = cost(S, K) / optimal_cost(S)
    T = as_task_set([S])
    ledger = DataLedger.empty(T)
    for n in range(3):
        check = check_iterate(T, K, n, ledger, lm.TrainConfig(check_input_noise=1.0), rng=n)
        ledger = commit(ledger, check)
    assert check.status == "certified"
    cr, model = check.cost_ratio[0], check.models[0]
    assert cr.ratio == pytest.approx(true, rel=0.01)
    assert cr.lower <= true <= cr.upper <= cr.upper_any_noise < 1.5
    s_up, s_lo = cr.cost_upper / cr.cost, cr.optimal_lower / cr.optimal_cost
    assert 1 < s_up < 1.5 and 0.5 < s_lo < 1
    gap_up = s_up * evaluate(model, K).P - evaluate(S, K).P
    gap_lo = optimal_gain(S)[1] - s_lo * optimal_gain(model)[1]
    assert np.linalg.eigvalsh(gap_up)[0] > 0 and np.linalg.eigvalsh(gap_lo)[0] > 0


def test_robust_cost_scale_matches_the_closed_form_on_a_disk():
    """x+ = a x + b u with (a, b) in the disk of radius r around (0.5, 1), K = 0.2, Q = R = 1:
    P_K = 1.04 / (1 - a_K^2) is largest at a_K = 0.3 + 1.04^0.5 r and smallest at 0.3 - 1.04^0.5 r,
    and P* is smallest on the disk's boundary (sampled); the search returns factors on the safe
    side, within SCALE_SLACK of |s - 1|."""
    r = 0.1
    m = ModelSet("S", [[0.5, 1.0]], W=np.eye(2) / r**2, C=[[1.0]], confidence=0.99, source="identification")
    P_hat = 1.04 / (1 - 0.3**2)
    V, H = np.array([[1.0], [-0.2]]), np.eye(2)
    up = robust_cost_scale(m, [[P_hat]], V, H, bound="upper")
    lo = robust_cost_scale(m, [[P_hat]], V, H, bound="lower")
    exact_up = 1.04 / (1 - (0.3 + math.sqrt(1.04) * r) ** 2) / P_hat
    exact_lo = 1.04 / (1 - (0.3 - math.sqrt(1.04) * r) ** 2) / P_hat
    assert exact_up <= up <= 1 + (1 + SCALE_SLACK) * (exact_up - 1)
    assert 1 - (1 + SCALE_SLACK) * (1 - exact_lo) <= lo <= exact_lo
    P_star = scipy.linalg.solve_discrete_are([[0.5]], [[1.0]], [[1.0]], [[1.0]])
    t = np.linspace(0, 2 * math.pi, 100001)
    a, b = 0.5 + r * np.cos(t), 1.0 + r * np.sin(t)  # scalar DARE: b^2 p^2 + (1 - a^2 - b^2) p - 1 = 0
    c = 1 - a**2 - b**2
    P_min = float(np.min((-c + np.sqrt(c**2 + 4 * b**2)) / (2 * b**2)))
    riccati = robust_cost_scale(m, P_star, np.eye(2), H, bound="lower")
    exact = P_min / float(P_star[0, 0])
    assert 1 - (1 + SCALE_SLACK) * (1 - exact) - 1e-6 <= riccati <= exact + 1e-9
    with pytest.raises(ValidationError, match="bound must be 'upper' or 'lower'"):
        robust_cost_scale(m, [[P_hat]], V, H, bound="both")


def test_bad_input_is_named():
    T = as_task_set([_task()])
    cfg = lm.TrainConfig()
    other = DataLedger.empty(as_task_set([_task("other")]))
    with pytest.raises(ValidationError, match=r"data ledger: kept for tasks \['other'\]"):
        check_iterate(T, K_GOOD, 0, other, cfg, rng=0)
    with pytest.raises(ValidationError, match="fallback = 'maybe', expected one of"):
        check_iterate(T, K_GOOD, 0, DataLedger.empty(T), cfg, rng=0, fallback="maybe")
    with pytest.raises(ValidationError, match="gain"):
        check_iterate(T, np.zeros((2, 2)), 0, DataLedger.empty(T), cfg, rng=0)


def test_a_well_measured_row_lets_the_row_wise_set_certify():
    """The linearized lagged pendulum LP5-0 (``x_0 ~ N(0, Psi)``, ``Psi = diag(1e-6, 1e-4, 1e-4)``:
    the first row 100x better measured) at ``K0``, from 64 x 200 transitions: the isotropic set
    ``gamma I`` of the same identification does not certify ``K0`` (the SDP finds no Lyapunov
    matrix), the row-wise set does, with the same confidence. Checked against the truth: the set
    contains the true ``[A, B]`` (fails with probability <= delta_0 = 0.025), and every model on
    its boundary sampled (``Theta_hat + C^{1/2} F W^{-1/2}``, ``||F||_2 = 1``) is stabilized."""
    from lqr_meta_analysis.certify.ellipsoid import certify_gain_from_data, model_set_from_identification
    from lqr_meta_analysis.examples import lagged_pendulum as lp
    from lqr_meta_analysis.learning.ledger import task_identification

    s0 = lp.linearized()[0]
    Psi = np.diag(np.square(lp.NOISE_STD))
    s = lm.LQRSystem(s0.A, s0.B, s0.Q, s0.R, Psi, Psi, name="LP")
    T = as_task_set([s])
    ledger = DataLedger.empty(T)
    check = check_iterate(T, lp.K0, 0, ledger, lm.TrainConfig(probe_rollouts=64), rng=0)
    assert check.status == "certified", check.statement
    assert "row-wise sets for ['LP']" in check.statement and check.confidence == pytest.approx(0.975)
    rows = check.model_sets[0]
    assert rows.C[0, 0] < 0.05 * rows.C[1, 1] and rows.contains(s.A, s.B)
    ident = task_identification(commit(ledger, check).data[0], 3, confidence=1 - iterate_delta(0, 0.95))
    assert ident is not None and rows.confidence == ident.record.confidence
    iso = model_set_from_identification(ident.A, ident.B, ident.record, name="LP")
    np.testing.assert_allclose(rows.Theta_hat, iso.Theta_hat, rtol=1e-12)
    assert certify_gain_from_data([iso], lp.K0, prove=False).status == "inconclusive"
    rng = np.random.default_rng(1)
    Ci = scipy.linalg.sqrtm(rows.C).real
    Wi = np.linalg.inv(scipy.linalg.sqrtm(rows.W).real)
    for _ in range(200):
        F = rng.standard_normal((3, 4))
        Th = rows.Theta_hat + Ci @ (F / np.linalg.norm(F, 2)) @ Wi
        assert max(abs(np.linalg.eigvals(Th[:, :3] - Th[:, 3:] @ lp.K0))) < 1


def test_the_final_check_pools_the_ledger_at_the_rest_of_the_budget():
    """After checks 0 .. 2 the final check spends ``sum_{m >= 3} delta_m = 0.05 / 4`` (so all four
    fail together with probability <= 0.05) on the ledger's data plus 100 x 50 fresh transitions
    a task."""
    from lqr_meta_analysis.learning.iterate_check import certify_final_gain, remaining_delta

    T = as_task_set([_task("a"), _task("b")])
    ledger, cfg = DataLedger.empty(T), lm.TrainConfig()
    for n in range(3):
        ledger = commit(ledger, check_iterate(T, K_GOOD, n, ledger, cfg, rng=n))
    final = certify_final_gain(T, K_GOOD, ledger, cfg, rng=7)
    assert sum(iterate_delta(n, 0.95) for n in range(3)) + remaining_delta(3, 0.95) == pytest.approx(0.05)
    assert final.n == 3 and final.confidence == pytest.approx(1 - 0.05 / 4, rel=1e-15)
    assert final.status == "certified", final.statement
    assert final.transitions == (3 * 16 * 200 + 100 * 50,) * 2
    assert "(final check 3, delta = 0.0125: the rest of the run's budget;" in final.statement
    assert "100 rollouts x 50 steps per task this check" in final.statement
    assert all(m.contains(A, B) for m in final.model_sets)
    with pytest.raises(ValidationError, match="check index n must be an integer >= 0"):
        remaining_delta(-1, 0.95)
