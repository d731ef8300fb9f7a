"""Variance-reduction options of the ZO estimators: common random numbers in the simulator,
direction sets, option checks, and the variance actually saved (scale and unbiasedness against
exact smoothed gradients are in test_estimator_scale.py)."""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import examples, lqr, maml
from lqr_meta_analysis.errors import ValidationError
from lqr_meta_analysis.learning.estimators import estimate_gradient, estimate_meta_gradient, sample_directions
from lqr_meta_analysis.learning.options import EstimatorOptions
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks.protocol import RolloutCosts
from lqr_meta_analysis.tasks.simulator import rollout_costs

SCALAR = LQRSystem([[0.8]], [[1.0]], [[2.0]], [[0.5]], [[1.0]], [[1.0]], name="scalar")


def test_rollouts_on_one_path_see_the_same_noise() -> None:
    """Equal gains on equal paths give equal costs; ``paths = arange`` is the default stream
    bit for bit; a gain change on a shared path changes the cost smoothly (no fresh noise)."""
    s = examples.load("paper-2x2")[0]
    K = np.zeros((6, 2, 2))
    K[3:] = 0.01
    out = rollout_costs(s, K, horizon=30, rng=4, paths=np.array([0, 0, 1, 0, 0, 1]))
    assert out.costs[0] == out.costs[1] and out.costs[3] == out.costs[4]
    assert out.costs[0] != out.costs[2]
    assert abs(out.costs[3] - out.costs[0]) < 0.05 * out.costs[0]  # same path, nearby gain
    free = rollout_costs(s, K, horizon=30, rng=4)
    same = rollout_costs(s, K, horizon=30, rng=4, paths=np.arange(6))
    assert np.array_equal(free.costs, same.costs)
    # path p is rollout p's noise of the default stream
    two = rollout_costs(s, np.zeros((2, 2, 2)), horizon=30, rng=4, paths=np.array([1, 1]))
    assert two.costs[0] == free.costs[1] == two.costs[1]
    with pytest.raises(ValueError, match="paths must be 6 nonnegative integers"):
        rollout_costs(s, K, horizon=30, rng=4, paths=np.array([0, -1, 0, 0, 0, 0]))


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_common_noise_is_the_same_in_both_backends(backend: str) -> None:
    s = examples.load("paper-2x2")[1]
    K = 0.02 * np.random.default_rng(0).standard_normal((40, 2, 2))
    paths = np.arange(40) % 3
    ref = rollout_costs(s, K, horizon=25, rng=9, paths=paths, backend="numba")
    out = rollout_costs(s, K, horizon=25, rng=9, paths=paths, backend=backend)
    np.testing.assert_allclose(out.costs, ref.costs, rtol=1e-12)


def test_orthogonal_and_antithetic_direction_sets() -> None:
    r = 0.07
    U = sample_directions(3, 10, 2, 2, r, rng=1, directions="orthogonal").reshape(3, 10, 4)
    for block in (U[:, :4], U[:, 4:8], U[:, 8:]):
        gram = np.einsum("smi,sni->smn", block, block)
        np.testing.assert_allclose(
            gram, r**2 * np.broadcast_to(np.eye(block.shape[1]), gram.shape), atol=1e-15
        )
    A = sample_directions(2, 5, 2, 3, r, rng=2, directions="antithetic")
    np.testing.assert_array_equal(A[:, 3:5], -A[:, 0:2])
    np.testing.assert_allclose(np.linalg.norm(A.reshape(2, 5, -1), axis=-1), r, rtol=1e-14)


def test_orthogonal_directions_are_marginally_uniform() -> None:
    """Each direction of a Haar frame is uniform on the sphere: ``E U_ij^2 = r^2 / n`` with the
    Beta(1/2, (n-1)/2) standard error of the sphere test in test_estimators.py (5 sigma)."""
    n_sets, k, d, r = 20_000, 2, 3, 1.0
    U = sample_directions(n_sets, 3, k, d, r, rng=3, directions="orthogonal")[:, 2]
    n = k * d
    se = np.sqrt(2 * (n - 1) / (n**2 * (n + 2)) / n_sets)
    assert np.all(np.abs((U**2).mean(axis=0) - 1 / n) < 5 * se)


def test_one_dimensional_antithetic_one_point_is_the_central_difference() -> None:
    """In 1-D an antithetic pair is ``{+r, -r}``, so the one-point estimate with the ergodic
    oracle *equals* ``(J(K + r) - J(K - r)) / (2 r)`` for every draw (M even)."""
    r, K = 0.05, 0.3
    est = estimate_gradient(
        SCALAR, [[K]], num_samples=6, radius=r, oracle="ergodic", directions="antithetic", rng=0
    )
    expected = (lqr.cost(SCALAR, [[K + r]]) - lqr.cost(SCALAR, [[K - r]])) / (2 * r)
    assert est.gradient[0, 0] == pytest.approx(expected, rel=1e-12)


def test_one_dimensional_baseline_mean_is_the_central_difference() -> None:
    """1-D, ergodic oracle: each baseline term is ``(J(K +- r) - J(K)) / (+- r)``, whose mean is
    ``(J(K + r) - J(K - r)) / (2 r)``; the estimate is the empirical mix of the two values, so
    with ``n_+`` plus-draws out of M it equals ``(n_+ a + (M - n_+) b) / M`` exactly."""
    r, K, M = 0.05, 0.3, 50
    J = lambda x: lqr.cost(SCALAR, [[x]])  # noqa: E731
    a, b = (J(K + r) - J(K)) / r, (J(K - r) - J(K)) / (-r)
    est = estimate_gradient(SCALAR, [[K]], num_samples=M, radius=r, oracle="ergodic", baseline=True, rng=5)
    n_plus = (est.gradient[0, 0] - b) / (a - b) * M
    assert n_plus == pytest.approx(round(n_plus), abs=1e-8) and 0 < round(n_plus) < M
    assert est.rollouts == M + 1


def test_incompatible_options_are_rejected() -> None:
    s = examples.load("paper-1x1")[0]
    with pytest.raises(ValueError, match="baseline=True"):
        estimate_gradient(s, [[0.0]], two_point=True, baseline=True)
    with pytest.raises(ValueError, match="antithetic"):
        estimate_meta_gradient(s, [[0.0]], eta=0.0, two_point=True, directions="antithetic")
    with pytest.raises(ValueError, match="directions must be one of"):
        estimate_gradient(s, [[0.0]], directions="sobol")
    with pytest.raises(ValueError, match="common_noise must be an integer"):
        estimate_gradient(s, [[0.0]], common_noise=-1)


class _Plant:
    """A model-free task without a replayable noise (a physical plant)."""

    name, d, k = "plant", 1, 1

    def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):  # type: ignore[no-untyped-def]
        return rollout_costs(SCALAR, K, horizon=horizon, rng=rng, divergence_bound=divergence_bound)


def test_common_noise_needs_a_task_that_can_replay_its_noise() -> None:
    with pytest.raises(ValidationError, match="'plant' cannot replay its noise"):
        estimate_gradient(_Plant(), [[0.0]], common_noise=1, num_samples=4, horizon=5)
    assert isinstance(estimate_gradient(_Plant(), [[0.0]], num_samples=4, horizon=5).gradient, np.ndarray)
    assert RolloutCosts  # the plant returns the package's result type


def test_baseline_and_common_noise_cut_the_meta_gradient_error_on_paper_2x2() -> None:
    """At the paper's (2, 2) setting (D = M = 100 scaled down to D = 50, M = 20, r = 0.05, l = 50,
    eta = 1e-5, rollouts) the relative error against the exact meta-gradient, averaged over 6
    seeds, falls by more than 3x with baseline + common noise (G = 10 paths). Measured: 1.78
    plain, 1.25 baseline alone, 0.70 with G = 1 (the spread of single-path gradients remains),
    0.33 with G = 10, 0.25 with the exact finite-horizon mean (no rollout noise at all); a 3x
    margin leaves room for 6-seed averages."""
    S = examples.load("paper-2x2")
    K = np.zeros((2, 2))
    G = maml.meta_gradient(S, K, 1e-5)

    def err(**opts: object) -> float:
        return float(
            np.mean(
                [
                    np.linalg.norm(
                        estimate_meta_gradient(
                            S, K, eta=1e-5, num_meta_samples=50, num_inner_samples=20, rng=b, **opts
                        ).gradient
                        - G
                    )
                    / np.linalg.norm(G)
                    for b in range(6)
                ]
            )
        )

    plain = err()
    reduced = err(baseline=True, common_noise=10)
    assert reduced < plain / 3, (plain, reduced)
    est = estimate_meta_gradient(
        S, K, eta=1e-5, num_meta_samples=50, num_inner_samples=20, baseline=True, rng=0
    )
    assert est.rollouts == 5 * ((50 + 1) * (20 + 1) + 50 + 1)


def test_authors_direction_is_the_clipped_last_inner_gradient_scaled_by_2_over_S_D() -> None:
    """Rebuilt from the same streams: floor(5/2) = 2 systems drawn uniformly with replacement,
    each a one-point Algorithm 1 estimate at ``K + U`` clipped to norm ``clip``, weighted
    ``2 / (|S| D)`` (legacy/mamllqr.py lines 82, 122-123, 134-137)."""
    from lqr_meta_analysis.learning.authors import estimate_authors_direction
    from lqr_meta_analysis.learning.estimators import sample_sphere

    S = examples.load("paper-2x2")
    K = np.zeros((2, 2))
    D, M = 100, 30
    for clip in (1.0, None):
        est = estimate_authors_direction(S, K, num_meta_samples=D, num_inner_samples=M, clip=clip, rng=7)
        rng = np.random.default_rng(7)
        members = rng.choice(5, size=2, replace=True)
        expected = np.zeros((2, 2))
        for i, child in zip(members, rng.spawn(2), strict=True):
            rng_u, rng_g = child.spawn(2)
            U = sample_sphere(1, 2, 2, 0.05, rng_u)[0]
            g = estimate_gradient(S[int(i)], K + U, num_samples=M, rng=rng_g).gradient
            if clip is not None:
                assert np.linalg.norm(g) > clip  # the clip is active at this scale
                g = g * clip / np.linalg.norm(g)
            expected += 2 / (5 * D) * g
        np.testing.assert_allclose(est.gradient, expected, rtol=1e-12)
        assert est.batch == tuple(S[int(i)].label for i in members) and est.rollouts == 2 * M


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_float32_rollouts_are_unbiased_and_match_across_backends(backend: str) -> None:
    """float32 simulation: the mean of N = 20 000 rollout costs is within 5 standard errors of the
    exact ``expected_rollout_cost`` (float64), and the two backends agree to float32 rounding
    (relative 1e-5) on the same float32 noise."""
    s = examples.load("paper-2x2")[2]
    K = np.zeros((20_000, 2, 2))
    out = rollout_costs(s, K, horizon=30, rng=3, precision="float32", backend=backend)
    se = out.costs.std() / np.sqrt(K.shape[0])
    assert abs(out.costs.mean() - lqr.expected_rollout_cost(s, K[0], 30)) < 5 * se
    ref = rollout_costs(s, K[:200], horizon=30, rng=4, precision="float32", backend="numba")
    other = rollout_costs(s, K[:200], horizon=30, rng=4, precision="float32", backend=backend)
    np.testing.assert_allclose(other.costs, ref.costs, rtol=1e-5)
    with pytest.raises(ValueError, match="precision must be one of"):
        rollout_costs(s, K[:2], horizon=3, precision="float16")


def test_a_checkpoint_without_the_new_fields_resumes(tmp_path) -> None:
    """A run folder written before ``baseline``/``directions``/``common_noise``/``precision``/``clip``
    existed resumes (missing fields had their defaults); a changed field is still refused."""
    import json

    from lqr_meta_analysis.errors import ValidationError as VE
    from lqr_meta_analysis.learning.config import TrainConfig
    from lqr_meta_analysis.learning.trainer import train

    S = examples.load("paper-1x1")
    cfg = TrainConfig(iterations=2, num_meta_samples=4, num_inner_samples=4, horizon=10, checkpoint_every=1)
    train(S, cfg, out_dir=tmp_path, progress=False)
    ck = tmp_path / "checkpoint.json"
    doc = json.loads(ck.read_text())
    for key in ("baseline", "directions", "common_noise", "precision", "clip"):
        del doc["config"][key]
    ck.write_text(json.dumps(doc))
    assert train(S, cfg.replace(iterations=3), out_dir=tmp_path, resume=True, progress=False).iterations == 3
    with pytest.raises(VE, match=r"differs from the checkpoint in \['baseline'\]"):
        train(S, cfg.replace(iterations=4, baseline=True), out_dir=tmp_path, resume=True, progress=False)


@pytest.mark.parametrize("paired", [False, True])
def test_paired_inner_gives_both_sides_of_an_outer_pair_the_same_inner_directions(
    paired: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``paired_inner``: the inner estimates at ``K + U_d`` and ``K - U_d`` use one draw of
    ``V`` (and, with common noise, the same paths); without it the draws are independent."""
    from lqr_meta_analysis.learning import estimators

    seen: list[tuple[np.ndarray, np.ndarray]] = []
    inner = estimators._inner_gradients

    def spy(system, Kh, V, **kw):  # type: ignore[no-untyped-def]
        seen.append((Kh.copy(), V.copy()))
        return inner(system, Kh, V, **kw)

    monkeypatch.setattr(estimators, "_inner_gradients", spy)
    opts = EstimatorOptions(
        num_meta_samples=6, num_inner_samples=3, variant="two_point", common_noise=2, paired_inner=paired
    )
    estimate_meta_gradient(examples.load("paper-2x2")[0], np.zeros((2, 2)), eta=1e-4, options=opts, rng=3)
    ((Kh, V),) = seen
    np.testing.assert_allclose(Kh[:6] + Kh[6:], 0.0, atol=1e-15)  # rows K + U_d, then K - U_d
    assert np.array_equal(V[:6], V[6:]) == paired
