"""The estimators' *scale*, not only their direction: with exact costs and many samples the
norm ratio of each estimate to the exact smoothed gradient (meta-gradient) is close to 1.

Targets. Stein's identity (eq. (steinidtty)) says the mean of every estimator option is
``grad J_r(K) = E_{V ~ Ball_r} grad J(K + V)``; the target is that ball average of *exact*
gradients (:func:`lqr.gradient` for the ergodic cost, central finite differences of the exact
``expected_costs`` for the finite-horizon mean; :func:`maml.meta_gradient` for Algorithm 2) over
``N_BALL`` ball points. Its own Monte Carlo error is below 1e-3 relative: ``grad J`` varies by
``||Hess J|| r`` over the ball, a few per cent of ``||grad J||`` here, over ``sqrt(N_BALL)``.

Tolerance (variance bound). Each test averages ``B = 10`` independent estimates ``g_b``
(independent seeds, each with ``M`` or ``D`` samples). With ``C`` their covariance,
``E ||g_bar - g||^2 = tr C / B``, so by Chebyshev ``||g_bar - g|| > z sqrt(tr C / B)`` has
probability ``<= 1 / z^2``. ``tr C`` is estimated from the ``B`` estimates (its relative
error is about ``sqrt(2 / (B - 1)) = 0.47``), so the tolerance on ``| ||g_bar|| / ||g|| - 1 |
<= ||g_bar - g|| / ||g||`` is ``Z_SIGMA (1 + 0.47 * 2) sqrt(tr C_hat / B) / ||g||`` with
``Z_SIGMA = 4``. This works for every option, including the ones whose terms are not
independent (orthogonal blocks, common random numbers). Each test also asserts that its
tolerance is below ``(1 - 1/(dk)) / 2``, so replacing the factor ``d k / r^2`` by ``1 / r^2``
(ratio ``1 / (dk)``) fails it. The seeds are fixed: the tests are deterministic.

Systems: ``TWO_BY_ONE`` (d = 2, k = 1) at ``K = 0`` (close to the stability boundary, a large
gradient), member ``S2`` of ``paper-2x2`` (d = k = 2) at ``K = 0``, and ``QUIET`` (d = 2, k = 1,
``Q = 1e-3 I``: a cost that is small where its gradient is not, so that the one-point terms have
a moderate variance) for Algorithm 2, where the inner queries reach ``2 r`` from ``K``.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest

from lqr_meta_analysis import examples, lqr, maml
from lqr_meta_analysis.learning.estimators import estimate_gradient, estimate_meta_gradient, sample_sphere
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks.simulator import expected_costs

Z_SIGMA = 4.0
B = 10
N_BALL = 2000
R = 0.05
TWO_BY_ONE = LQRSystem([[0.9, 0.2], [0.0, 0.6]], [[1.0], [0.3]], name="two-by-one")
QUIET = LQRSystem([[0.5, 0.2], [0.0, 0.4]], [[1.0], [0.3]], Q=1e-3 * np.eye(2), name="quiet")
K_QUIET = np.array([[0.15, 0.1]])

#: Estimator options (keyword arguments) and the sample counts (M for Algorithm 1, D for
#: Algorithm 2 per estimate) the scale tests run with.
OPTIONS: dict[str, tuple[dict[str, Any], int, int]] = {
    "one-point": ({}, 20_000, 8_000),
    "two-point": ({"two_point": True}, 2_000, 1_000),
    "baseline": ({"baseline": True}, 2_000, 1_000),
    "antithetic": ({"directions": "antithetic"}, 4_000, 2_000),
    "orthogonal": ({"directions": "orthogonal"}, 20_000, 8_000),
    "orthogonal-two-point": ({"directions": "orthogonal", "two_point": True}, 2_000, 1_000),
    "orthogonal-baseline": ({"directions": "orthogonal", "baseline": True}, 2_000, 1_000),
    "baseline-float32": ({"baseline": True, "precision": "float32"}, 2_000, 1_000),
}
#: Common random numbers (rollout oracle): the options whose differences cancel the noise.
CRN_OPTIONS = ("two-point", "baseline", "antithetic", "orthogonal-baseline", "baseline-float32")


def _ball(n: int, k: int, d: int, r: float, rng: int) -> np.ndarray:
    gen = np.random.default_rng(rng)
    U = sample_sphere(n, k, d, 1.0, gen)
    return U * (r * gen.random(n) ** (1.0 / (k * d)))[:, None, None]


def _fd_gradient(s: LQRSystem, K: np.ndarray, horizon: int, h: float = 1e-6) -> np.ndarray:
    """Central differences of the exact finite-horizon mean cost at each gain of ``K`` (N, k, d)."""
    N, k, d = K.shape
    E = np.eye(k * d).reshape(k * d, k, d) * h
    plus = (K[:, None] + E[None]).reshape(-1, k, d)
    minus = (K[:, None] - E[None]).reshape(-1, k, d)
    Jp = expected_costs(s, plus, horizon=horizon).costs.reshape(N, k * d)
    Jm = expected_costs(s, minus, horizon=horizon).costs.reshape(N, k * d)
    return ((Jp - Jm) / (2 * h)).reshape(N, k, d)


@functools.cache
def smoothed_gradient(s: LQRSystem, oracle: str, horizon: int = 50) -> np.ndarray:
    """``E_{V ~ Ball_r} grad J(V)`` (at ``K = 0``) over ``N_BALL`` ball points (exact gradients)."""
    Kb = _ball(N_BALL, s.k, s.d, R, rng=123)
    if oracle == "ergodic":
        return np.mean([lqr.gradient(s, Kv) for Kv in Kb], axis=0)
    return _fd_gradient(s, Kb, horizon).mean(axis=0)


@functools.cache
def smoothed_meta_gradient(eta: float) -> np.ndarray:
    """``E_{V ~ Ball_r} grad L(K_QUIET + V)`` for ``QUIET`` over ``N_BALL`` ball points."""
    Kb = K_QUIET[None] + _ball(N_BALL, QUIET.k, QUIET.d, R, rng=321)
    return np.mean([maml.meta_gradient([QUIET], Kv, eta) for Kv in Kb], axis=0)


def check_scale(estimates: list[np.ndarray], target: np.ndarray, n: int) -> None:
    """The module docstring's test on ``B`` independent estimates."""
    G = np.stack(estimates)
    g_bar = G.mean(axis=0)
    tr_cov = float(np.sum(G.var(axis=0, ddof=1)))
    tol = Z_SIGMA * (1 + 2 * np.sqrt(2 / (len(G) - 1))) * np.sqrt(tr_cov / len(G)) / np.linalg.norm(target)
    assert tol < 0.5 * (1 - 1 / n), f"tolerance {tol:.3f}: the test could not tell a missing factor dk"
    ratio = float(np.linalg.norm(g_bar) / np.linalg.norm(target))
    assert abs(ratio - 1) < tol, f"norm ratio {ratio:.4f}, tolerance {tol:.4f}"
    err = float(np.linalg.norm(g_bar - target) / np.linalg.norm(target))
    assert err < tol, f"relative error {err:.4f}, tolerance {tol:.4f}"


@pytest.mark.parametrize("option", list(OPTIONS))
@pytest.mark.parametrize(
    ("system", "oracle"),
    [(TWO_BY_ONE, "ergodic"), (examples.load("paper-2x2")[2], "ergodic"), (TWO_BY_ONE, "expected")],
    ids=["2x1-ergodic", "2x2-ergodic", "2x1-expected"],
)
def test_gradient_estimate_has_the_scale_of_the_smoothed_gradient(
    system: LQRSystem, oracle: str, option: str
) -> None:
    """Algorithm 1 at K = 0, r = 0.05, l = 50: ``||g_bar|| / ||grad J_r|| = 1`` and
    ``||g_bar - grad J_r|| / ||grad J_r||`` within the tolerance of the module docstring."""
    opts, M, _ = OPTIONS[option]
    K = np.zeros((system.k, system.d))
    estimates = [
        estimate_gradient(
            system, K, num_samples=M, radius=R, horizon=50, oracle=oracle, rng=b, **opts
        ).gradient
        for b in range(B)
    ]
    check_scale(estimates, smoothed_gradient(system, oracle), system.k * system.d)


@pytest.mark.parametrize("option", list(OPTIONS))
def test_meta_gradient_estimate_has_the_scale_of_the_exact_meta_gradient(option: str) -> None:
    """Algorithm 2 on the single system ``QUIET`` (ergodic oracle), eta = 0.03 (the adapted
    meta-gradient differs from the plain gradient by ~5 %), M = 5: the norm ratio of the
    estimate to ``E_{V ~ Ball_r} grad L(K + V)`` is 1 within the tolerance of the module
    docstring. The inner estimator's noise biases the mean at second order in eta (Notes of
    :func:`estimate_meta_gradient`); measured below 2 % here (1.7 % at D = 40 000 in one run)."""
    opts, _, D = OPTIONS[option]
    eta = 0.03
    estimates = [
        estimate_meta_gradient(
            QUIET,
            K_QUIET,
            eta=eta,
            num_meta_samples=D,
            num_inner_samples=5,
            radius=R,
            oracle="ergodic",
            rng=b,
            **opts,
        ).gradient
        for b in range(B)
    ]
    check_scale(estimates, smoothed_meta_gradient(eta), 2)


@pytest.mark.parametrize("option", CRN_OPTIONS)
def test_common_noise_gradient_is_unbiased_for_the_smoothed_finite_horizon_gradient(option: str) -> None:
    """Algorithm 1 with rollouts and common random numbers (G = 200 noise paths shared by the
    M queries of an estimate, so the spread of the path gradients is averaged): the mean is
    ``grad`` of the smoothed finite-horizon mean cost (Stein's
    identity per noise path, module docstring of :mod:`~lqr_meta_analysis.learning.estimators`); the
    target is the ball average of exact finite-difference gradients of ``expected_costs``
    (l = 50), the tolerance that of the module docstring with B = 10 estimates of M samples."""
    opts, M, _ = OPTIONS[option]
    s = TWO_BY_ONE
    K = np.zeros((s.k, s.d))
    estimates = [
        estimate_gradient(
            s, K, num_samples=M, radius=R, horizon=50, oracle="rollout", common_noise=200, rng=b, **opts
        ).gradient
        for b in range(B)
    ]
    check_scale(estimates, smoothed_gradient(s, "expected"), s.k * s.d)


@pytest.mark.parametrize("option", CRN_OPTIONS)
def test_common_noise_meta_gradient_has_the_scale_of_the_exact_meta_gradient(option: str) -> None:
    """Algorithm 2 with rollouts (l = 400) and common random numbers (G = 1: one path per
    inner estimate, one for the outer queries) on ``QUIET``, eta = 0.03, M = 5: within the
    module docstring's tolerance of the ergodic target. The finite-horizon
    gradient differs from the ergodic one by O(1/l) (the transient from ``x_0``); asserted
    below 1 % at ``K``, far inside the tolerance."""
    opts, _, D = OPTIONS[option]
    eta, l = 0.03, 400
    fd = _fd_gradient(QUIET, K_QUIET[None], l)[0]
    assert np.linalg.norm(fd - lqr.gradient(QUIET, K_QUIET)) < 0.01 * np.linalg.norm(fd)
    estimates = [
        estimate_meta_gradient(
            QUIET,
            K_QUIET,
            eta=eta,
            num_meta_samples=D,
            num_inner_samples=5,
            radius=R,
            horizon=l,
            oracle="rollout",
            common_noise=1,
            rng=b,
            **opts,
        ).gradient
        for b in range(B)
    ]
    check_scale(estimates, smoothed_meta_gradient(eta), 2)
