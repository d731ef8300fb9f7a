"""``adapted_probe``: a ZO step that keeps K stabilizing but leaves the domain of L is rejected.

Scalar plant x+ = 0.9 x + u + w, Q = R = 1: K is stabilizing iff -0.1 < K < 1.9, and
J'(K) < 0 on (-0.1, 0.55). With eta = 0.1, from K_n = 0.2 the full step K_n - 0.1 * 1.5 = 0.05
is stabilizing (rho 0.85) but its adapted gain 0.05 - 0.1 J'(0.05) = 2.23 is not (rho 1.33); the
halved step 0.125 has adapted gain ~1.06 (rho ~0.16). The gradient uses the ergodic oracle (the
closed-form smoothed cost), so the only randomness is the probe's.
"""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import LQRSystem, SystemSet
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.trainer import _accept_step, probe_adapted
from lqr_meta_analysis.lqr import is_stabilizing
from lqr_meta_analysis.maml import adapted_gain
from lqr_meta_analysis.tasks import as_task_set

S = SystemSet([LQRSystem([[0.9]], [[1.0]], name="scalar")])
T = as_task_set(S)
CFG = TrainConfig(method="zo", eta=0.1, alpha=0.1, radius=1e-3, num_inner_samples=2, num_meta_samples=2,
                  baseline=True, oracle="ergodic", probe_rollouts=8, probe_horizon=100)


def test_the_closed_form_case():
    s = S[0]
    assert is_stabilizing(s, np.array([[0.05]])) and not is_stabilizing(s, adapted_gain(s, [[0.05]], 0.1))
    assert is_stabilizing(s, adapted_gain(s, [[0.125]], 0.1))


@pytest.mark.parametrize("K, flagged", [(0.05, True), (0.125, False), (0.3, False)])
def test_probe_adapted_flags_exactly_the_unstable_adapted_gain(K, flagged):
    names, spent = probe_adapted(T, np.array([[K]]), CFG, np.random.default_rng(1))
    assert (names == ["scalar (adapted gain)"]) is flagged and (names == []) is not flagged
    assert spent == (4 * CFG.num_inner_samples + 1) + CFG.probe_rollouts  # baseline, 4 M directions: 4 M + 1


#: The rollout oracle with common noise (M = 2, r = 0.05) at K = 0.09, whose exact adapted gain
#: 1.42 is stabilizing (rho 0.52): one inner estimate of the method refuses it on 11 of these 40
#: streams, the 4x-lower-variance estimate of the probe on 4 (probed once to fix the streams).
NOISY = CFG.replace(oracle="rollout", radius=0.05, directions="orthogonal", common_noise=1000, horizon=50)


def test_the_low_variance_inner_estimate_refuses_a_defined_L_less_often():
    K = np.array([[0.09]])
    assert is_stabilizing(S[0], adapted_gain(S[0], K, NOISY.eta))
    refused = {f: sum(bool(probe_adapted(T, K, NOISY, np.random.default_rng(s), inner_factor=f)[0])
                      for s in range(40)) for f in (1, 4)}
    assert refused[1] >= 8 and 2 * refused[4] <= refused[1]


@pytest.mark.parametrize("adapted, expected", [(False, 0.05), (True, 0.125)])
def test_the_step_is_halved_only_with_the_adapted_probe(adapted, expected):
    cfg = CFG.replace(adapted_probe=adapted)
    step = _accept_step(T, np.array([[0.2]]), np.array([[1.5]]), cfg, np.random.default_rng(2), None, 0)
    assert step.K is not None and step.K[0, 0] == pytest.approx(expected, abs=1e-12)
    assert step.backtracks == (1 if adapted else 0)
    assert is_stabilizing(S[0], adapted_gain(S[0], step.K, 0.1)) is adapted
