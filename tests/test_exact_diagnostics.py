"""``ExactDiagnostics``: the value ``exact_diagnostics`` returns equals the exact quantities of
:mod:`lqr_meta_analysis.maml` and :mod:`lqr_meta_analysis.lqr`; its dicts are the JSON of 0.1
(the history row, ``TrainResult.final``, the ``final`` entry of ``summary.json``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqr_meta_analysis import examples, lqr, maml
from lqr_meta_analysis._core.values import to_jsonable
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.diagnostics import EXACT_FIELDS, ExactDiagnostics, exact_diagnostics
from lqr_meta_analysis.learning.trainer import run_summary, train

#: The keys of the dict ``exact_diagnostics`` returned in 0.1, in order.
V0_1_KEYS = ["max_rho", "stable", "cost_ratio", "adapted_cost_ratio", "meta_objective", "meta_gradient",
             "fo_gradient", "mean_gradient"]


@pytest.mark.parametrize("eta", [1e-5, 0.005, 0.0])
def test_the_values_are_the_exact_maml_quantities(eta: float) -> None:
    S = examples.load("paper-2x2")
    K = np.array([[0.05, 0.02], [0.01, 0.03]])
    Js = maml.optimal_costs(S)
    d = exact_diagnostics(S, K, eta, Js)
    assert isinstance(d, ExactDiagnostics) and d.stable
    assert d.meta_objective == pytest.approx(maml.meta_objective(S, K, eta), rel=1e-12)
    assert d.cost_ratio == pytest.approx(maml.average_cost_ratio(S, K), rel=1e-12)
    J_ad = np.array([lqr.cost(s, maml.adapted_gain(s, K, eta)) for s in S])
    assert d.adapted_cost_ratio == pytest.approx(S.weights @ (J_ad - Js) / (S.weights @ Js), rel=1e-12)
    assert d.meta_gradient is not None and d.fo_gradient is not None and d.mean_gradient is not None
    np.testing.assert_allclose(d.meta_gradient, maml.meta_gradient(S, K, eta), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(d.fo_gradient, maml.meta_gradient(S, K, eta, first_order=True), rtol=1e-10,
                               atol=1e-14)
    mean = sum(p * lqr.gradient(s, K) for s, p in zip(S, S.weights, strict=True))
    np.testing.assert_allclose(d.mean_gradient, mean, rtol=1e-12)
    assert d.max_rho == pytest.approx(max(max(abs(np.linalg.eigvals(s.A - s.B @ K))) for s in S), rel=1e-12)
    assert d.exact_grad_norm == pytest.approx(np.linalg.norm(maml.meta_gradient(S, K, eta)), rel=1e-10)


def test_the_dicts_are_the_json_of_version_0_1() -> None:
    S = examples.load("paper-2x2")
    K = np.zeros((2, 2))
    d = exact_diagnostics(S, K, 1e-5, maml.optimal_costs(S))
    assert list(d.to_dict()) == V0_1_KEYS
    as_dict = d.to_dict()
    assert as_dict["meta_objective"] == d.meta_objective and as_dict["meta_gradient"] is d.meta_gradient
    # the history row: the EXACT_FIELDS, the cosine that of the direction used
    G = d.fo_gradient
    assert G is not None and d.meta_gradient is not None
    row = d.to_row(G)
    assert tuple(row) == EXACT_FIELDS
    cos = np.sum(G * d.meta_gradient) / (np.linalg.norm(G) * np.linalg.norm(d.meta_gradient))
    assert row["cosine"] == pytest.approx(cos, abs=1e-14) and row["exact_grad_norm"] == d.exact_grad_norm
    assert math.isnan(d.to_row(np.zeros_like(K))["cosine"])
    # TrainResult.final is to_jsonable of it; from_dict reads it back
    final = to_jsonable(d)
    assert final == to_jsonable(d.to_dict()) and list(final) == V0_1_KEYS
    back = ExactDiagnostics.from_dict(final)
    assert to_jsonable(back) == final and back.summary() == d.summary()
    with pytest.warns(DeprecationWarning, match=r"ExactDiagnostics\['stable'\]"):
        assert d["stable"] is True


def test_unstable_gains_give_nan_and_none() -> None:
    S = examples.load("paper-2x2")
    Js = maml.optimal_costs(S)
    far = exact_diagnostics(S, np.full((2, 2), 5.0), 1e-5, Js)
    assert far.max_rho >= 1 and not far.stable and far.mean_gradient is None and far.meta_gradient is None
    assert all(math.isnan(x) for x in (far.cost_ratio, far.adapted_cost_ratio, far.meta_objective))
    # K = 0 stabilizes, but the step eta = 50 leaves the stable set: no adapted quantities
    big = exact_diagnostics(S, np.zeros((2, 2)), 50.0, Js)
    assert big.max_rho < 1 and not big.stable
    assert big.cost_ratio == pytest.approx(maml.average_cost_ratio(S, np.zeros((2, 2))), rel=1e-12)
    assert big.mean_gradient is not None and big.meta_gradient is None and big.fo_gradient is None
    assert math.isnan(big.meta_objective) and math.isnan(big.exact_grad_norm)
    assert to_jsonable(big.summary()) == {"cost_ratio": big.cost_ratio, "adapted_cost_ratio": None,
                                          "meta_objective": None, "max_rho": big.max_rho, "stable": False,
                                          "exact_grad_norm": None}


def test_the_run_summary_final_is_the_diagnostics_at_the_final_gain() -> None:
    S = examples.load("paper-2x2")
    cfg = TrainConfig(method="maml", iterations=2, alpha=0.01)
    res = train(S, cfg, progress=False)
    d = exact_diagnostics(S, res.K, cfg.eta, maml.optimal_costs(S))
    assert res.final == to_jsonable(d)
    summary = run_summary(S, cfg, res, 0.0)
    assert summary["final"] == to_jsonable(d.summary())
    keys = ["cost_ratio", "adapted_cost_ratio", "meta_objective", "max_rho", "stable", "exact_grad_norm"]
    assert list(summary["final"]) == keys
    L = maml.meta_objective(S, res.K, cfg.eta)
    assert summary["final"]["meta_objective"] == pytest.approx(L, rel=1e-12)
    initial = ("cost_ratio", "adapted_cost_ratio", "meta_objective", "exact_grad_norm", "max_rho")
    assert summary["initial"] == {k: res.history[0][k] for k in initial}
