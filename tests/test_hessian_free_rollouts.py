"""How the Hessian-free estimator's stationary part uses the compiled rollout kernel
(learning/hessian_free.py, tasks/_lqr_kernels.py): its queries are grouped by gain so that the
kernel sets each gain up once, which must change no number.

Exact tests (no tolerance): with common noise a rollout's cost depends only on its gain and its
noise path, so the same queries in another order give the same bits; the kernel's skipped setup
and its blocked matrix-vector product are checked against the per-rollout setup, the lane
kernel and the numpy backend (to rounding).
"""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import generate
from lqr_meta_analysis.learning import hessian_free as hf
from lqr_meta_analysis.learning.hessian_free import estimate_meta_gradient_hf
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks._lqr_kernels import HAVE_NUMBA
from lqr_meta_analysis.tasks.simulator import rollout_costs

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")


def _system(d: int, k: int, seed: int) -> LQRSystem:
    rng = np.random.default_rng(seed)
    A = 0.25 * rng.standard_normal((d, d))
    Q = np.eye(d) + 0.2 * np.ones((d, d))
    R = np.eye(k) + 0.1 * np.ones((k, k))
    Psi = np.eye(d) + 0.1 * np.ones((d, d))
    return LQRSystem(A, rng.standard_normal((d, k)), Q, R, Psi, 1.5 * np.eye(d))


@pytest.mark.parametrize("d", [6, 9])
def test_runs_of_equal_gains_give_the_bits_of_the_same_queries_shuffled(d: int) -> None:
    """Runs of equal consecutive gains (the kernel reuses the first one's matrices), some
    crossing the kernel's 64-rollout blocks, neighbours that differ in their last entry only,
    and a diverging gain inside a run: every rollout's cost, late cost and flag equal those of
    the same (gain, path) pairs in a random order (every setup done) and, to rounding, those of
    the numpy backend."""
    s, k = _system(d, 2, d), 2
    rng = np.random.default_rng(1)
    U = 0.1 * rng.standard_normal((30, k, d))
    U[1::2] = U[0::2]
    U[1::2, -1, -1] += 1e-9  # pairs of gains that differ in the last entry only
    U[5] = 40.0  # diverges
    runs = rng.integers(1, 90, size=30)  # up to 89 rollouts per gain: runs cross the blocks
    K = np.repeat(U, runs, axis=0)
    N = K.shape[0]
    paths = rng.integers(0, 40, size=N)
    sorted_ = rollout_costs(s, K, horizon=30, rng=3, paths=paths)
    perm = rng.permutation(N)
    shuffled = rollout_costs(s, K[perm], horizon=30, rng=3, paths=paths[perm])
    for a, b in zip(
        (sorted_.costs, sorted_.late_costs, sorted_.diverged),
        (shuffled.costs, shuffled.late_costs, shuffled.diverged),
        strict=True,
    ):
        assert np.array_equal(a[perm], b)
    assert np.array_equal(sorted_.diverged, np.repeat(np.arange(30) == 5, runs))
    numpy = rollout_costs(s, K, horizon=30, rng=3, paths=paths, backend="numpy")
    ok = ~sorted_.diverged
    np.testing.assert_allclose(sorted_.costs[ok], numpy.costs[ok], rtol=1e-11)
    np.testing.assert_allclose(sorted_.late_costs[ok], numpy.late_costs[ok], rtol=1e-11)


def test_stationary_estimate_does_not_depend_on_the_query_order(monkeypatch: pytest.MonkeyPatch) -> None:
    """The stationary part queries its directions grouped by gain; with every query batch
    shuffled before it reaches the simulator (so that the kernel sets up every rollout) the
    estimate has the same bits."""
    S = generate.similar_systems(6, 2, 2, spread=0.25, rng=4)
    K = np.zeros((2, 6))
    kw = {"num_meta_samples": 150, "num_inner_samples": 24, "radius": 0.05, "horizon": 30}
    plain = estimate_meta_gradient_hf(S, K, eta=1e-4, rng=7, stationary=True, **kw)
    query = hf.query_costs
    rng = np.random.default_rng(0)

    def shuffled(system, gains, *, paths=None, **options):  # type: ignore[no-untyped-def]
        perm = rng.permutation(gains.shape[0])
        out = query(system, gains[perm], paths=None if paths is None else paths[perm], **options)
        inv = np.argsort(perm)
        return type(out)(out.costs[inv], out.diverged[inv], out.late_costs[inv], out.horizon)

    monkeypatch.setattr(hf, "query_costs", shuffled)
    again = estimate_meta_gradient_hf(S, K, eta=1e-4, rng=7, stationary=True, **kw)
    assert np.array_equal(plain.gradient, again.gradient)
    assert np.isfinite(plain.trace_variance) and plain.trace_variance == again.trace_variance
