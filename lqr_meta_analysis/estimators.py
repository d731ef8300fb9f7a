"""Zeroth-order gradient and meta-gradient estimators (Algorithms 1 and 2 of the paper).

Smoothing (eq. (steinidtty)): for ``U`` uniform on the Frobenius sphere ``S_r`` of radius ``r``
in ``R^{k x d}`` (dimension ``n = d k``),

.. math:: \\nabla J_r(K) = \\frac{dk}{r^2}\\, \\mathbb{E}_{U \\sim S_r}[J(K + U)\\, U],
          \\qquad J_r(K) = \\mathbb{E}_{V \\sim \\mathrm{Ball}_r} J(K + V),

so the one-point estimator is unbiased for the gradient of the *smoothed* cost ``J_r``.
The two-point (antithetic) estimator ``(dk / (2 r^2)) (J(K+U) - J(K-U)) U`` has the same mean
(``U`` and ``-U`` are equally likely) and a far smaller variance near a smooth ``J``.

Every estimator takes any task (:mod:`~lqr_meta_analysis.tasks`: an ``LQRSystem``, a
python-control model, a Gymnasium environment, a step function); the meta-gradient takes any
sequence of them. Cost oracles (``oracle=``) separate the three error sources of the model-free
estimate:

``"rollout"`` (default, model-free, any task)
    one trajectory of length ``l`` per query (:func:`~.tasks.rollout_costs`; the compiled
    kernel :func:`~.simulate.rollout_costs` for an ``LQRSystem``);
``"expected"``
    the exact mean of that trajectory cost (:func:`~.simulate.expected_costs`): no
    trajectory noise, still the finite-horizon bias;
``"ergodic"``
    the exact ergodic cost ``J`` (:func:`~.simulate.ergodic_costs`): only ZO smoothing and
    Monte Carlo error remain. Unstable queries are flagged ``diverged``.

``"expected"`` and ``"ergodic"`` need a task with a model (:func:`~.tasks.task_model`).

Diverged queries (a rollout whose stage cost exceeded the divergence bound, or an unstable
gain under ``ergodic``) are *excluded* from the averages (the mean is over the surviving
samples; for the two-point estimator a pair is excluded if either side diverged) and counted
in the result, so a caller (the trainer) can react; they never poison the estimate with
``inf`` or NaN.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validation import as_gain
from .errors import ValidationError
from .simulate import DIVERGENCE_BOUND, RolloutCosts, ergodic_costs, expected_costs
from .systems import LQRSystem, SystemSet
from .tasks import Task, TaskSet, as_task, as_task_set, rollout_costs, task_model

__all__ = [
    "ORACLES",
    "GradientEstimate",
    "MetaGradientEstimate",
    "sample_sphere",
    "query_costs",
    "estimate_gradient",
    "estimate_meta_gradient",
]

ORACLES = ("rollout", "expected", "ergodic")
#: Upper bound on the number of doubles in one chunk of inner perturbations.
_INNER_CHUNK_DOUBLES = 2**21


def _positive_int(value: int, name: str) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _positive_float(value: float, name: str) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def _check_oracle(oracle: str, tasks: Sequence[Task] = ()) -> str:
    if oracle not in ORACLES:
        raise ValueError(f"oracle must be one of {', '.join(map(repr, ORACLES))}, got {oracle!r}")
    if oracle != "rollout":
        for t in tasks:
            if task_model(t) is None:
                raise ValidationError(
                    f"task {t.name!r} has no model: the {oracle!r} oracle needs one (an LQRSystem); "
                    "use oracle='rollout'"
                )
    return oracle


def sample_sphere(
    n: int, k: int, d: int, radius: float, rng: np.random.Generator | int | None = None
) -> NDArray[np.float64]:
    """``n`` matrices uniform on the Frobenius sphere ``{U in R^{k x d}: ||U||_F = radius}``.

    Normalized Gaussian matrices (rotation invariance gives the uniform law).

    Examples
    --------
    >>> U = sample_sphere(3, 2, 2, 0.05, rng=0)
    >>> np.allclose(np.linalg.norm(U.reshape(3, -1), axis=1), 0.05)
    True
    """
    rng = np.random.default_rng(rng)
    G = rng.standard_normal((int(n), int(k), int(d)))
    norms = np.sqrt(np.einsum("nij,nij->n", G, G))
    norms[norms == 0.0] = 1.0  # probability zero
    return G * (float(radius) / norms)[:, None, None]


def query_costs(
    system: Task | LQRSystem,
    K: NDArray[np.float64],
    *,
    oracle: str,
    horizon: int,
    rng: np.random.Generator | int | None = None,
    divergence_bound: float = DIVERGENCE_BOUND,
) -> RolloutCosts:
    """Cost of each gain in ``K`` (shape ``(N, k, d)``) from the chosen oracle.

    ``"rollout"`` works on any task; ``"expected"`` and ``"ergodic"`` need its model and raise
    :class:`~lqr_meta_analysis.errors.ValidationError` without one.
    """
    if oracle == "rollout":
        return rollout_costs(system, K, horizon=horizon, rng=rng, divergence_bound=divergence_bound)
    _check_oracle(oracle, [as_task(system)])
    model = cast("LQRSystem", task_model(system))
    if oracle == "expected":
        return expected_costs(model, K, horizon=horizon, divergence_bound=divergence_bound)
    return ergodic_costs(model, K)


def _weighted_mean(
    weights: NDArray[np.float64], ok: NDArray[np.bool_], U: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Per leading row: ``mean_{m: ok} weights[.., m] U[.., m]`` (zero where no sample survives)."""
    w = np.where(ok, weights, 0.0)
    count = ok.sum(axis=-1)
    total = np.einsum("...m,...mij->...ij", w, U)
    return total / np.maximum(count, 1)[..., None, None], count


def _zo_average(
    c: float,
    U: NDArray[np.float64],
    J: NDArray[np.float64],
    ok: NDArray[np.bool_],
    J_minus: NDArray[np.float64] | None = None,
    ok_minus: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The ZO average over the surviving samples: one-point ``c J U``, or two-point
    ``(c / 2) (J - J_minus) U`` (a pair survives if both sides do). Returns (mean, count)."""
    if J_minus is None:
        return _weighted_mean(c * np.where(ok, J, 0.0), ok, U)
    assert ok_minus is not None, "two-point average: J_minus and ok_minus are given together"
    ok = ok & ok_minus
    diff = np.where(ok, J, 0.0) - np.where(ok, J_minus, 0.0)  # no inf - inf for diverged pairs
    return _weighted_mean(0.5 * c * diff, ok, U)


@dataclass(frozen=True, eq=False)
class GradientEstimate:
    """Result of :func:`estimate_gradient`.

    Attributes
    ----------
    gradient : ndarray, shape (k, d)
    rollouts : int
        Number of cost queries (trajectories for the ``rollout`` oracle).
    diverged : int
        Queries flagged diverged (excluded from the mean).
    """

    gradient: NDArray[np.float64]
    rollouts: int
    diverged: int


def _inner_gradients(
    system: Task,
    Kh: NDArray[np.float64],
    V: NDArray[np.float64],
    *,
    radius: float,
    oracle: str,
    horizon: int,
    two_point: bool,
    rng: np.random.Generator,
    divergence_bound: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64], int, int]:
    """Algorithm 1 at every row of ``Kh`` (shape (D, k, d)) with perturbations ``V`` (D, M, k, d).

    All ``D * M`` (``2 D M`` two-point) queries go to the oracle in one batched call.
    Returns (gradients (D, k, d), surviving counts (D,), rollouts, diverged).
    """
    Dn, M, k, d = V.shape
    c = d * k / radius**2
    if two_point:
        gains = np.concatenate([Kh[:, None] + V, Kh[:, None] - V], axis=1).reshape(-1, k, d)
    else:
        gains = (Kh[:, None] + V).reshape(-1, k, d)
    out = query_costs(
        system, gains, oracle=oracle, horizon=horizon, rng=rng, divergence_bound=divergence_bound
    )
    sides = 2 if two_point else 1
    J = out.costs.reshape(Dn, sides, M)
    ok = ~out.diverged.reshape(Dn, sides, M)
    g, count = _zo_average(c, V, J[:, 0], ok[:, 0], *((J[:, 1], ok[:, 1]) if two_point else ()))
    return g, count, gains.shape[0], out.n_diverged


def estimate_gradient(
    system: Task | LQRSystem,
    K: ArrayLike,
    *,
    num_samples: int = 100,
    radius: float = 0.05,
    horizon: int = 50,
    oracle: str = "rollout",
    two_point: bool = False,
    rng: np.random.Generator | int | None = None,
    divergence_bound: float = DIVERGENCE_BOUND,
) -> GradientEstimate:
    """Algorithm 1 (Gradient Estimation): ``(dk / r^2) (1/M) sum_m J_hat_m U_m``.

    Parameters
    ----------
    system : Task or LQRSystem
        Any task (:mod:`~lqr_meta_analysis.tasks`).
    K : array_like, shape (k, d)
    num_samples : int
        ``M``, the number of perturbations (trajectories).
    radius : float
        ``r``, the smoothing radius.
    horizon : int
        ``l``, the roll-out length (ignored by the ``ergodic`` oracle).
    oracle : {"rollout", "expected", "ergodic"}
        See the module docstring.
    two_point : bool
        Antithetic estimator ``(dk / (2 r^2)) (1/M) sum_m (J(K+U_m) - J(K-U_m)) U_m``
        (``2 M`` queries).
    rng : Generator, int or None

    Returns
    -------
    GradientEstimate
        Its mean is ``grad J_r(K)`` for the ``ergodic`` oracle, ``grad`` of the smoothed
        finite-horizon mean cost for ``rollout`` and ``expected``.

    References
    ----------
    Algorithm 1 and eq. (steinidtty) of the paper (after Fazel et al. 2018).
    """
    rng = np.random.default_rng(rng)
    system = as_task(system)
    K = as_gain(K, system.k, system.d, system=system.name)
    M = _positive_int(num_samples, "num_samples")
    r = _positive_float(radius, "radius")
    _check_oracle(oracle, [system])
    rng_u, rng_j = rng.spawn(2)
    V = sample_sphere(M, system.k, system.d, r, rng_u)[None]
    g, _, n, nd = _inner_gradients(
        system,
        K[None],
        V,
        radius=r,
        oracle=oracle,
        horizon=horizon,
        two_point=two_point,
        rng=rng_j,
        divergence_bound=divergence_bound,
    )
    return GradientEstimate(g[0], n, nd)


@dataclass(frozen=True, eq=False)
class MetaGradientEstimate:
    """Result of :func:`estimate_meta_gradient`.

    Attributes
    ----------
    gradient : ndarray, shape (k, d)
        The meta-gradient estimate.
    per_system : ndarray, shape (b, k, d)
        Each batch member's term ``(dk/r^2) (1/D) sum_d J_hat_i(K_d^i) U_d``.
    batch : tuple of str
        Names of the systems in the batch (repeats possible when sampled).
    batch_weights : ndarray, shape (b,)
        The weights of the batch average.
    rollouts : int
        Total cost queries (``b (D M + D)`` one-point, ``b (4 D M + 2 D)`` two-point).
    diverged : int
        Diverged queries (inner plus outer), excluded from the averages.
    inner_diverged, outer_diverged : int
    used : int
        Outer samples (pairs, two-point) that entered the averages; 0 means every sample
        diverged and ``gradient`` is 0 by convention (a caller must not read it as stationary).
    """

    gradient: NDArray[np.float64]
    per_system: NDArray[np.float64]
    batch: tuple[str, ...]
    batch_weights: NDArray[np.float64]
    rollouts: int
    diverged: int
    inner_diverged: int
    outer_diverged: int
    used: int


def _meta_one(
    system: Task,
    K: NDArray[np.float64],
    *,
    eta: float,
    D: int,
    M: int,
    r: float,
    horizon: int,
    oracle: str,
    two_point: bool,
    rng: np.random.Generator,
    divergence_bound: float,
) -> tuple[NDArray[np.float64], int, int, int, int]:
    k, d = system.k, system.d
    c = d * k / r**2
    rng_u, rng_out, rng_chunks = rng.spawn(3)
    U = sample_sphere(D, k, d, r, rng_u)
    Kh = np.concatenate([K + U, K - U]) if two_point else K + U  # the perturbed policies K_d
    Dh = Kh.shape[0]
    # chunks of meta-samples of a size fixed by (M, k, d, two_point) only: reproducible
    per = M * k * d * (2 if two_point else 1)
    step = max(1, _INNER_CHUNK_DOUBLES // per)
    entropy = [int(x) for x in rng_chunks.integers(0, 2**63, size=4, dtype=np.int64)]
    adapted = np.empty_like(Kh)
    inner_ok = np.empty(Dh, dtype=bool)
    rollouts = inner_div = 0
    for ci, lo in enumerate(range(0, Dh, step)):
        crng = np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(ci,)))
        rng_v, rng_j = crng.spawn(2)
        Kc = Kh[lo : lo + step]
        V = sample_sphere(Kc.shape[0] * M, k, d, r, rng_v).reshape(Kc.shape[0], M, k, d)
        g, count, n, nd = _inner_gradients(
            system,
            Kc,
            V,
            radius=r,
            oracle=oracle,
            horizon=horizon,
            two_point=two_point,
            rng=rng_j,
            divergence_bound=divergence_bound,
        )
        adapted[lo : lo + step] = Kc - eta * g  # eq. (onestepinalgo)
        inner_ok[lo : lo + step] = count > 0
        rollouts += n
        inner_div += nd
    out = query_costs(
        system, adapted, oracle=oracle, horizon=horizon, rng=rng_out, divergence_bound=divergence_bound
    )
    rollouts += Dh
    ok = inner_ok & ~out.diverged
    if two_point:
        G, used = _zo_average(c, U, out.costs[:D], ok[:D], out.costs[D:], ok[D:])
    else:
        G, used = _zo_average(c, U, out.costs, ok)
    return G, rollouts, inner_div, out.n_diverged, int(used)


def estimate_meta_gradient(
    systems: TaskSet | SystemSet | Sequence[Task | LQRSystem] | Task | LQRSystem,
    K: ArrayLike,
    *,
    eta: float,
    num_meta_samples: int = 100,
    num_inner_samples: int = 100,
    radius: float = 0.05,
    horizon: int = 50,
    batch_size: int | None = None,
    oracle: str = "rollout",
    two_point: bool = False,
    rng: np.random.Generator | int | None = None,
    divergence_bound: float = DIVERGENCE_BOUND,
) -> MetaGradientEstimate:
    """Algorithm 2 (Meta-Gradient Estimation), as written in the paper.

    For each system ``i`` of the batch ``S_n``: draw ``D`` perturbations ``U_d ~ Unif(S_r)``;
    at each ``K_d = K + U_d`` run Algorithm 1 with ``M`` fresh perturbations
    (:func:`estimate_gradient`, all ``D M`` queries of a system in one batched call); take one
    inner step ``K_d^i = K_d - eta grad_hat J_i(K_d)`` (eq. (onestepinalgo)); query one cost
    ``J_hat_i(K_d^i)`` of the adapted gain; then

    .. math:: \\widehat\\nabla\\mathcal L(K) = \\sum_{i \\in S_n} w_i\\, \\frac{1}{D}
              \\sum_{d=1}^{D} \\frac{dk}{r^2}\\, \\widehat J_i(K_d^i)\\, U_d .

    Parameters
    ----------
    systems : TaskSet, SystemSet, a task or LQRSystem, or a sequence of them
        The meta-environment (:func:`~lqr_meta_analysis.tasks.as_task_set`); the set's
        ``weights`` are the distribution ``p`` (equal for a plain sequence).
    K : array_like, shape (k, d)
    eta : float
        Inner step size.
    num_meta_samples : int
        ``D``.
    num_inner_samples : int
        ``M``.
    radius, horizon : float, int
        ``r`` and ``l`` (both used inside and outside).
    batch_size : int or None
        ``None`` (default): the batch is *every* system once, averaged with the weights ``p``
        (the paper's ``1/|S_n|`` for equal weights, and the exact expectation over ``p``).
        An integer ``b``: ``b`` systems drawn i.i.d. *with replacement* from ``p`` and averaged
        with equal weights ``1/b`` (an unbiased estimate of the expectation over ``p``).
    oracle : {"rollout", "expected", "ergodic"}
        Cost oracle for every query, inner and outer (module docstring).
    two_point : bool
        Antithetic variant at both levels: the inner estimates are two-point, and the outer
        average is ``(dk / (2 r^2)) (J_i((K+U_d)^i) - J_i((K-U_d)^i)) U_d``.
    rng : Generator, int or None
        Each batch member gets an independent child stream (``rng.spawn``).
    divergence_bound : float
        See :func:`~lqr_meta_analysis.simulate.rollout_costs`.

    Returns
    -------
    MetaGradientEstimate

    Notes
    -----
    With ``eta = 0`` the estimate reduces to the one-point estimate of ``grad E_i J_i``; its
    mean is ``grad`` of the smoothed ``L`` only up to the (second-order in ``eta``) effect of
    the inner estimator's noise, which is what Algorithm 2 computes.

    References
    ----------
    Algorithm 2 and the smoothed meta-gradient formula above it (Section III-D).
    """
    rng = np.random.default_rng(rng)
    S = as_task_set(systems)
    K = as_gain(K, S.k, S.d)
    eta = float(eta)
    if not (np.isfinite(eta) and eta >= 0):
        raise ValueError(f"inner step eta must be finite and >= 0, got {eta!r}")
    D = _positive_int(num_meta_samples, "num_meta_samples")
    M = _positive_int(num_inner_samples, "num_inner_samples")
    r = _positive_float(radius, "radius")
    _check_oracle(oracle, S)
    if batch_size is None:
        members = list(range(len(S)))
        weights = np.asarray(S.weights, dtype=np.float64)
    else:
        b = _positive_int(batch_size, "batch_size")
        members = [int(i) for i in rng.choice(len(S), size=b, replace=True, p=S.weights)]
        weights = np.full(b, 1.0 / b)
    children = rng.spawn(len(members))
    per = np.empty((len(members), S.k, S.d))
    rollouts = inner_div = outer_div = used = 0
    for j, (i, child) in enumerate(zip(members, children, strict=True)):
        G, n, nd_in, nd_out, u = _meta_one(
            S[i],
            K,
            eta=eta,
            D=D,
            M=M,
            r=r,
            horizon=horizon,
            oracle=oracle,
            two_point=two_point,
            rng=child,
            divergence_bound=divergence_bound,
        )
        per[j] = G
        rollouts += n
        inner_div += nd_in
        outer_div += nd_out
        used += u
    grad = np.einsum("b,bij->ij", weights, per)
    return MetaGradientEstimate(
        gradient=grad,
        per_system=per,
        batch=tuple(S[i].name for i in members),
        batch_weights=weights,
        rollouts=rollouts,
        diverged=inner_div + outer_div,
        inner_diverged=inner_div,
        outer_diverged=outer_div,
        used=used,
    )
