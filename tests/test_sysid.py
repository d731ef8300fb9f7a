"""Identification of task sets (lqr_meta_analysis.sysid) and the systems-file record (io)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import lqr_meta_analysis as lm
from lqr_meta_analysis.errors import FileFormatError, TaskError, ValidationError
from lqr_meta_analysis.io import load_identified, load_systems, save_systems
from lqr_meta_analysis.sysid.experiment import identify_tasks
from lqr_meta_analysis.tasks.protocol import RolloutCosts


@pytest.fixture(scope="module")
def identified():
    return identify_tasks(lm.examples.load("paper-2x2"), rollouts=100, horizon=20, rng=0)


def test_identify_paper_set(identified):
    """Each bound holds, Q and R are recovered from the stage costs, the confidence is joint."""
    S = lm.examples.load("paper-2x2")
    assert identified.confidence == 0.95 and not identified.warnings
    for s, m, r in zip(S, identified.models, identified.records, strict=True):
        assert r.confidence == pytest.approx(0.99) and r.samples == 2000 and not r.noise_known
        err = np.linalg.norm(np.hstack([m.A - s.A, m.B - s.B]), 2)
        assert err <= r.eps
        np.testing.assert_allclose(m.Q, s.Q, atol=1e-10)
        np.testing.assert_allclose(m.R, s.R, atol=1e-10)
        # Psi from 2000 residuals: within ~6 standard errors (sqrt(2 / 2000) ~ 3% per entry)
        np.testing.assert_allclose(m.Psi, s.Psi, atol=0.2 * np.abs(s.Psi).max())


def test_record_round_trip(tmp_path, identified):
    p = tmp_path / "id.json"
    save_systems(identified.models, p, identification=identified.records)
    S, recs = load_identified(p)
    assert load_systems(p).names == S.names  # every other command reads the file
    for a, b in zip(identified.records, recs, strict=True):
        assert b is not None
        for key in ("eps", "confidence", "samples", "noise_known"):
            assert getattr(a, key) == getattr(b, key)
        np.testing.assert_array_equal(a.noise_cov, b.noise_cov)
        assert a.diagnostics is not None and b.diagnostics is not None
        for key in ("whiteness_pvalue", "nonlinearity_pvalue", "nonlinear_fraction"):
            assert getattr(a.diagnostics, key) == getattr(b.diagnostics, key)
        assert math.isnan(b.diagnostics.noise_ratio)  # null in the file
    with pytest.raises(FileFormatError, match="JSON systems files only"):
        save_systems(identified.models, tmp_path / "id.npz", identification=identified.records)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"eps": -1}, r"systems\[0\].identification.eps: must be finite and >= 0"),
        ({"confidence": 1.0}, "confidence: must be in"),
        ({"samples": 2.5}, "samples: expected a positive integer"),
        ({"extra": 1}, r"unknown keys \['extra'\]"),
        ({"noise_cov": [[1.0]]}, r"noise_cov: shape \(1, 1\), expected \(2, 2\)"),
        ({"diagnostics": {"flagged": False}}, "missing keys"),
    ],
)
def test_record_errors(tmp_path, identified, change, match):
    p = tmp_path / "id.json"
    save_systems(identified.models, p, identification=identified.records)
    doc = json.loads(p.read_text())
    doc["systems"][0]["identification"].update(change)
    p.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=match):
        load_systems(p)


class _CostsOnly:
    name, d, k = "opaque", 1, 1

    def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):
        n = K.shape[0]
        return RolloutCosts(np.zeros(n), np.zeros(n, bool), np.zeros(n), horizon)


class _Raises(_CostsOnly):
    name = "broken"

    def rollout_trajectories(self, K, *, horizon, rng, input_noise=0.0):
        raise RuntimeError("simulator crashed")


def test_task_errors():
    with pytest.raises(TaskError, match="'opaque'.*no rollout_trajectories"):
        identify_tasks([_CostsOnly()])
    with pytest.raises(TaskError, match="'broken': rollout_trajectories raised RuntimeError: simulator"):
        identify_tasks([_Raises()])
    with pytest.raises(ValidationError, match="input_noise must be > 0"):
        identify_tasks(lm.examples.load("paper-1x1"), input_noise=0.0)


def test_identified_set_certifies_robustly(identified):
    """The robust check on the identified set certifies (with the refinement: the nominal witness
    alone is not robust enough at 2000 samples), and its gain stabilizes the true set."""
    from lqr_meta_analysis.certify.robust import certify_robust_stabilizer

    recs = identified.records
    cert = certify_robust_stabilizer(
        identified.models, [r.eps for r in recs], [r.confidence for r in recs], rng=0
    )
    assert cert.status == "certified" and cert.confidence == pytest.approx(0.95)
    for s in lm.examples.load("paper-2x2"):
        assert np.max(np.abs(np.linalg.eigvals(s.A - s.B @ cert.K))) < 1


def test_identification_from_statistics_is_identify_s_tail():
    """From the sufficient statistics alone (a QR factor of ``[Z, Y]``, as the data ledger keeps
    them) the same estimate, bound, metric and row bounds as :func:`identify` on the
    trajectories; ``row_gamma`` sums to ``gamma`` and each is ``2 Psi_jj-bound x log term``."""
    from lqr_meta_analysis.sysid import identification_from_statistics, identify
    from lqr_meta_analysis.sysid.least_squares import row_bounds

    rng = np.random.default_rng(3)
    A, B = np.array([[0.9, 0.2], [0.0, 0.7]]), np.array([[0.0], [1.0]])
    x = np.zeros((5, 31, 2))
    u = rng.standard_normal((5, 30, 1))
    for t in range(30):
        x[:, t + 1] = x[:, t] @ A.T + u[:, t] @ B.T + rng.standard_normal((5, 2)) * [0.1, 0.01]
    ref = identify(x, u, confidence=0.9)
    Z = np.concatenate([x[:, :-1], u], axis=2).reshape(-1, 3)
    Y = x[:, 1:].reshape(-1, 2)
    F = np.linalg.qr(np.hstack([Z, Y]), mode="r")
    Theta = np.linalg.solve(F[:3, :3], F[:3, 3:]).T
    got = identification_from_statistics(Theta, F[:3, :3].T @ F[:3, :3], F[3:, 3:].T @ F[3:, 3:], 150,
                                         confidence=0.9)
    for a, b in ((got.A, ref.A), (got.B, ref.B), (got.record.metric, ref.record.metric),
                 (got.record.row_gamma, ref.record.row_gamma), (got.record.noise_cov, ref.record.noise_cov)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15)
    assert got.eps == pytest.approx(ref.eps, rel=1e-12) and got.lam == ref.lam
    assert ref.record.row_gamma.sum() == pytest.approx(ref.record.gamma, rel=1e-15)
    G = Z.T @ Z
    np.testing.assert_allclose(ref.record.row_gamma, row_bounds(G, ref.noise_bound, ref.lam, delta=0.05),
                               rtol=1e-9)
    assert ref.record.row_gamma[1] < 0.05 * ref.record.row_gamma[0]  # the second row: 10x less noise
    with pytest.raises(ValidationError, match="system 'S': 3 transitions for 3 unknowns"):
        identification_from_statistics(Theta, G, np.eye(2), 3, confidence=0.9, name="S")


def test_stage_cost_fit_properties():
    from lqr_meta_analysis.sysid import fit_quadratic_cost

    rng = np.random.default_rng(0)
    x, u = rng.standard_normal((40, 2)), rng.standard_normal((40, 1))
    fit = fit_quadratic_cost(x, u, x[:, 0] ** 2 + 0.5 * u[:, 0] ** 2)
    assert fit.exact and fit.definite
    Q, R = fit.matrices()
    np.testing.assert_allclose(Q, np.diag([1.0, 0.0]), atol=1e-12)
    assert np.linalg.eigvalsh(Q)[0] >= -1e-15 and R[0, 0] == pytest.approx(0.5)  # shifted to Q >= 0
    bad = fit_quadratic_cost(x, u, x[:, 0] ** 2 - u[:, 0] ** 2)
    assert not bad.definite
    clipped = fit_quadratic_cost(x, u, x[:, 0] ** 2 + np.minimum(u[:, 0] ** 2, 0.5))
    assert clipped.definite and not clipped.exact
