"""Hessian-free zeroth-order MAML: the meta-gradient of eq. (refinedgrad) from rollouts.

Not the paper's Algorithm 2 (:func:`~lqr_meta_analysis.learning.estimators.estimate_meta_gradient`,
which perturbs the *adapted cost* ``K -> J_i(K - eta grad_hat J_i(K))`` as a whole): this
estimator follows the exact formula term by term, as HF-MAML (Fallah, Mokhtari and Ozdaglar
2020) does with stochastic gradients and ES-MAML (Song et al. 2020) with zeroth-order ones.
For each task ``i`` of the batch, with zeroth-order gradients ``grad_hat`` (Algorithm 1 with
the options' variant, directions and common noise):

1. ``g_i = grad_hat J_i(K)`` (``M`` directions);
2. the adapted gain ``K'_i = K - eta g_i`` (eq. (onestepinalgo)) and
   ``g'_i = grad_hat J_i(K'_i)`` (``D`` directions);
3. the Hessian-vector product by a central difference of gradients along ``v = g'_i / ||g'_i||``,

   .. math:: \\widehat{H_i g'_i} = \\|g'_i\\|\\,
             \\frac{\\widehat\\nabla J_i(K + \\delta v) - \\widehat\\nabla J_i(K - \\delta v)}{2\\delta},

   both sides with the *same* ``M`` directions and (``common_noise``) the same noise paths, so
   that the difference is that of one smooth function and its noise cancels to ``O(delta)``;

then

.. math:: \\widehat\\nabla\\mathcal L(K) = \\sum_i w_i \\big(g'_i - \\eta\\, \\widehat{H_i g'_i}\\big),

eq. (refinedgrad) with estimated terms. The three parts use independent directions and
independent noise (each its own ``G`` paths), so that their errors do not correlate: ``g'_i``
given ``K'_i``, and the Hessian-vector product given ``g'_i``, are then conditionally unbiased
for their smoothed targets.

Bias (for the exact meta-gradient ``sum_i p_i (I - eta H_i(K)) grad J_i(K - eta grad J_i(K))``):

* smoothing: every zeroth-order gradient has mean ``grad J_r`` (eq. (steinidtty)), and
  ``grad J_r - grad J = O(r^2 ||nabla^3 grad J||)`` (the odd part of ``J`` around ``K``);
  with orthogonal full frames and the two-point variant the estimate of a cost with no noise
  *is* ``grad J`` up to that ``O(r^2)`` term for every draw;
* finite difference: the central difference of ``grad J_r`` is ``nabla^2 J_r v + O(delta^2)``
  (``O(delta)`` would be a one-sided difference), multiplied by ``eta ||g'||``;
* the inner noise: ``K'_i`` is random, and ``E grad J(K - eta g_hat) - grad J(K - eta g) =
  O(eta^2 ||nabla^3 J|| tr Cov g_hat)`` (second order; Algorithm 2 has the same);
* the finite horizon ``l`` (``rollout`` and ``expected`` oracles): every cost is that of a
  trajectory of length ``l``, whose gradient differs from the ergodic one by the transient
  (measured: 16-25 % of ``||grad||`` at ``l = 50``, ``K = 0`` on the bundled and generated
  sets with ``rho(A) <= 0.9``; experiments/bench_meta_estimators.py). Only a longer horizon
  removes it.

With the ``ergodic`` oracle, two-point and full frames only the first three remain
(test_hessian_free.py, ``paper-2x2``, ``r = delta = 1e-3``: relative error ``3e-5`` at
``eta = 1.7e-5`` and ``7e-4`` at ``eta = 1e-3``, where the Hessian term is 2.6 times
``||grad L||``; a quarter of that at half ``r`` and ``delta``). With rollouts, at ``lqr-meta
check``'s ``(r, eta)`` and ``K = 0``, the error is the finite-horizon bias plus the spread of
single-path gradients averaged over the frames (each frame on its own path): measured on
``paper-20x10`` with 3000 rollouts per system (``M = 2 dk``), median 0.2 over 30 seeds, of
which 0.17 is the ``l = 50`` bias (experiments/bench_meta_estimators.py).

The rollout count is exact and closed-form (:func:`hf_rollouts_per_task`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_gain
from ..errors import ValidationError
from ..systems import LQRSystem, SystemSet
from ..tasks.protocol import Task
from ..tasks.task_set import TaskSet, as_task, as_task_set
from .estimators import (
    GradientEstimate,
    MetaGradientEstimate,
    _batch,
    _check_tasks,
    _combine,
    _inner_terms,
    _mean_variance,
    _MetaTerm,
    _weighted_mean,
    sample_directions,
)
from .options import EstimatorOptions

__all__ = [
    "HF_DEFAULTS",
    "estimate_meta_gradient_hf",
    "estimate_hessian_vector_product",
    "hf_rollouts_per_task",
]

#: The options :func:`estimate_meta_gradient_hf` starts from when called with keywords: the
#: low-variance gradient (baseline, orthogonal frames, each frame on its own noise path, up to
#: 1000 frames). Measured (experiments/bench_meta_estimators.py): one path for all frames
#: leaves that path's own gradient error, 0.6 of ``||grad L||`` at (20, 10), whatever ``D``.
HF_DEFAULTS: dict[str, object] = {
    "variant": "baseline_subtracted",
    "directions": "orthogonal",
    "common_noise": 1000,
}


def _options(options: EstimatorOptions | None, keywords: dict[str, object], name: str) -> EstimatorOptions:
    """``options``, or :data:`HF_DEFAULTS` updated with ``keywords`` (EstimatorOptions fields)."""
    if options is None:
        try:
            return EstimatorOptions(**{**HF_DEFAULTS, **keywords})  # type: ignore[arg-type]
        except TypeError as exc:
            raise ValidationError(f"{name}: {exc} (keywords are EstimatorOptions fields)") from None
    if not isinstance(options, EstimatorOptions):
        raise ValidationError(f"options must be an EstimatorOptions, got {type(options).__name__}")
    if keywords:
        raise ValidationError(
            f"{name}: pass the estimator options either as keywords or as options=, not both "
            f"(got options= and {', '.join(keywords)})"
        )
    return options


def _frame(options: EstimatorOptions, k: int, d: int) -> int:
    """Directions per block: a full orthogonal frame (``dk``), else 1."""
    return k * d if options.directions == "orthogonal" else 1


def _queries(n: int, options: EstimatorOptions, frame: int) -> int:
    """Cost queries of one zeroth-order gradient with ``n`` directions in blocks of ``frame``."""
    if options.variant == "two_point":
        return 2 * n
    if options.variant == "baseline_subtracted":
        return n + min(max(options.common_noise, 1), -(-n // frame))
    return n


def hf_rollouts_per_task(options: EstimatorOptions, k: int, d: int) -> int:
    """Cost queries of :func:`estimate_meta_gradient_hf` per batch member at ``K`` of shape
    ``(k, d)``: ``3 q(M) + q(D)`` with ``q(n) = n`` (one-point), ``2 n`` (two-point),
    ``n + min(G, ceil(n / f))`` (baseline: one centre query per noise path,
    ``G = max(common_noise, 1)``, ``f = dk`` for orthogonal frames, else 1). Not in the paper
    (the count of this estimator's queries).

    Examples
    --------
    >>> hf_rollouts_per_task(EstimatorOptions(num_meta_samples=8, num_inner_samples=4,
    ...                                       variant="two_point"), 2, 2)
    40
    """
    frame = _frame(options, k, d)
    return 3 * _queries(options.num_inner_samples, options, frame) + _queries(
        options.num_meta_samples, options, frame
    )


def _terms(
    system: Task,
    rows: NDArray[np.float64],
    V: NDArray[np.float64],
    options: EstimatorOptions,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.int64], int, int]:
    """Zeroth-order gradient terms at each of ``rows`` (n, k, d) with the same directions ``V``
    (N, k, d) and, with ``common_noise`` ``G``, the same noise paths of ``rng``: block ``b``
    of directions (a full orthogonal frame, or one direction) on path ``b mod G``.
    Returns (coefficients (n, N), ok (n, N), the independent group of each direction (its
    path, or its block without common noise), rollouts, diverged)."""
    G = options.common_noise
    block = np.arange(V.shape[0]) // _frame(options, V.shape[1], V.shape[2])
    groups = block % G if G else block
    paths = (np.zeros(rows.shape[0], dtype=np.int64), groups) if G else None
    Vr = np.broadcast_to(V, (rows.shape[0], *V.shape))
    coef, ok, n, nd = _inner_terms(system, rows, Vr, options=options, paths=paths, rng=rng)
    return coef, ok, groups, n, nd


@dataclass(frozen=True, eq=False)
class _Part:
    """One zeroth-order gradient (or Hessian-vector product) of :func:`_hf_one`: its value, the
    surviving directions, its estimated ``tr Var`` (:func:`~lqr_meta_analysis.learning.
    estimators._mean_variance` over the independent groups), rollouts and diverged queries."""

    value: NDArray[np.float64]
    count: int
    variance: float
    rollouts: int
    diverged: int


def _gradient(
    system: Task, K: NDArray[np.float64], n: int, options: EstimatorOptions, rng: np.random.Generator
) -> _Part:
    """A zeroth-order gradient at ``K`` with ``n`` directions."""
    rng_v, rng_j = rng.spawn(2)
    V = sample_directions(1, n, system.k, system.d, options.radius, rng_v, options.directions)[0]
    coef, ok, groups, q, nd = _terms(system, K[None], V, options, rng_j)
    g, count = _weighted_mean(coef[0], ok[0], V)
    return _Part(g, int(count), _mean_variance(coef[0], ok[0], V, groups), q, nd)


def _hvp(
    system: Task,
    K: NDArray[np.float64],
    W: NDArray[np.float64],
    options: EstimatorOptions,
    rng: np.random.Generator,
) -> _Part:
    """The central-difference estimate of ``nabla^2 J(K) W``: coefficients
    ``||W|| (c_+ - c_-) / (2 delta)`` of the directions that survive on both sides."""
    rng_v, rng_j = rng.spawn(2)
    delta = options.hvp_step if options.hvp_step is not None else options.radius
    norm = float(np.linalg.norm(W))
    v = W / norm if norm > 0 else np.zeros_like(W)
    V = sample_directions(
        1, options.num_inner_samples, system.k, system.d, options.radius, rng_v, options.directions
    )[0]
    coef, ok, groups, q, nd = _terms(system, np.stack([K + delta * v, K - delta * v]), V, options, rng_j)
    both = ok[0] & ok[1]
    diff = np.where(both, coef[0] - coef[1], 0.0) * (norm / (2 * delta))
    hv, count = _weighted_mean(diff, both, V)
    return _Part(hv, int(count), _mean_variance(diff, both, V, groups), q, nd)


def estimate_hessian_vector_product(
    system: Task | LQRSystem,
    K: ArrayLike,
    W: ArrayLike,
    *,
    options: EstimatorOptions | None = None,
    rng: np.random.Generator | int | None = None,
    **keywords: object,
) -> GradientEstimate:
    """Zeroth-order ``nabla^2 J(K) W`` from rollouts: the central difference of two
    zeroth-order gradients at ``K +- delta W / ||W||`` with common directions and noise, times
    ``||W||`` (module docstring; ``delta = hvp_step``, default ``radius``).

    Parameters
    ----------
    system : Task or LQRSystem
    K, W : array_like, shape (k, d)
    options : EstimatorOptions, optional
        ``num_inner_samples`` directions per side; the variant, directions, common noise,
        radius, horizon and oracle of the gradients. Or the same as keywords (defaults
        :data:`HF_DEFAULTS`).
    rng : Generator, int or None

    Returns
    -------
    GradientEstimate
        ``gradient`` is the product; 0 if no direction survived on both sides.

    References
    ----------
    The Hessian-vector product of eq. (refinedgrad); exact value
    :func:`lqr_meta_analysis.lqr.hessian_vector_product`.
    """
    rng = np.random.default_rng(rng)
    system = as_task(system)
    K = as_gain(K, system.k, system.d, system=system.name)
    W = as_gain(W, system.k, system.d, system=system.name)
    opts = _options(options, keywords, "estimate_hessian_vector_product")
    _check_tasks([system], opts)
    part = _hvp(system, K, W, opts, rng)
    return GradientEstimate(part.value, part.rollouts, part.diverged)


def _hf_one(
    system: Task, K: NDArray[np.float64], *, eta: float, options: EstimatorOptions, rng: np.random.Generator
) -> _MetaTerm:
    """One batch member's term ``g'_i - eta H_i g'_i`` (module docstring) and its variance
    ``tr Var g'_i + eta^2 tr Var (H_i g'_i)`` (independent parts; the noise of ``g_i`` carried
    into ``g'_i`` through ``K'_i``, ``-eta H (g_hat_i - g_i)`` to first order, is not included)."""
    rng_g, rng_a, rng_h = rng.spawn(3)
    g = _gradient(system, K, options.num_inner_samples, options, rng_g)
    ga = _gradient(system, K - eta * g.value, options.num_meta_samples, options, rng_a)  # K'_i
    hv = _hvp(system, K, ga.value, options, rng_h)
    used = ga.count if min(g.count, ga.count, hv.count) > 0 else 0
    variance = ga.variance + (eta**2 * hv.variance if eta > 0 else 0.0)
    term = ga.value - eta * hv.value if used else np.zeros_like(K)
    rollouts = g.rollouts + ga.rollouts + hv.rollouts
    per_sample = options.num_meta_samples * variance
    return _MetaTerm(term, rollouts, g.diverged, ga.diverged + hv.diverged, used, variance, per_sample)


def estimate_meta_gradient_hf(
    systems: TaskSet | SystemSet | Sequence[Task | LQRSystem] | Task | LQRSystem,
    K: ArrayLike,
    *,
    eta: float,
    options: EstimatorOptions | None = None,
    rng: np.random.Generator | int | None = None,
    **keywords: object,
) -> MetaGradientEstimate:
    """Hessian-free zeroth-order MAML meta-gradient (module docstring; not Algorithm 2).

    .. math:: \\widehat\\nabla\\mathcal L(K) = \\sum_i w_i \\big(I - \\eta \\widehat{H_i}\\big)
              \\widehat\\nabla J_i\\big(K - \\eta \\widehat\\nabla J_i(K)\\big)

    Parameters
    ----------
    systems : TaskSet, SystemSet, a task or LQRSystem, or a sequence of them
        As in :func:`~lqr_meta_analysis.learning.estimators.estimate_meta_gradient` (weights
        ``p``; ``batch_size`` draws with replacement).
    K : array_like, shape (k, d)
    eta : float
        Inner step size (finite, >= 0).
    options : EstimatorOptions, optional
        ``num_meta_samples`` ``D``: directions of ``g'_i``; ``num_inner_samples`` ``M``:
        directions of ``g_i`` and of each side of the Hessian-vector product;
        ``variant``, ``directions``, ``common_noise`` (``G`` paths per part: block ``b`` of
        directions, a full orthogonal frame or one direction, on path ``b mod G``), ``radius``,
        ``horizon``, ``oracle``, ``precision``, ``divergence_bound``, ``batch_size``,
        ``hvp_step`` (``delta``, default ``radius``).
        ``clip`` and ``paired_inner`` are not used. With orthogonal directions, ``D`` and
        ``M`` multiples of ``dk`` make full frames.
    rng : Generator, int or None
        Each batch member gets an independent child stream.
    **keywords
        Instead of ``options``: EstimatorOptions fields, starting from :data:`HF_DEFAULTS`.

    Returns
    -------
    MetaGradientEstimate
        ``rollouts = b * hf_rollouts_per_task(options, k, d)``; ``inner_diverged`` counts the
        queries of ``g_i``, ``outer_diverged`` the others; ``used`` the surviving directions of
        the ``g'_i`` (a member whose ``g_i``, ``g'_i`` or Hessian-vector product has no
        surviving direction contributes 0 and none); ``trace_variance``
        ``sum_i w_i^2 (tr Var g'_i + eta^2 tr Var H_i g'_i)``, each part's variance estimated
        from its independent groups of directions (a noise path with ``common_noise``, else a
        frame or a direction; NaN with fewer than 2 groups); the first-order noise
        ``eta H_i (g_hat_i - g_i)`` carried through ``K'_i`` is not included; and
        ``per_sample_trace_variance = D * trace_variance`` (one direction of ``g'`` with ``M``
        scaled with ``D``).

    Raises
    ------
    ValidationError
        For a negative or non-finite ``eta``, an invalid option, or a task the oracle or the
        common noise cannot serve.

    References
    ----------
    Eq. (refinedgrad) of the paper; A. Fallah, A. Mokhtari, A. Ozdaglar, "On the convergence
    theory of gradient-based model-agnostic meta-learning algorithms", AISTATS 2020 (HF-MAML);
    X. Song et al., "ES-MAML: simple Hessian-free meta learning", ICLR 2020.
    """
    rng = np.random.default_rng(rng)
    S = as_task_set(systems)
    K = as_gain(K, S.k, S.d)
    eta = float(eta)
    if not (math.isfinite(eta) and eta >= 0):
        raise ValidationError(f"inner step eta must be finite and >= 0, got {eta!r}")
    opts = _options(options, keywords, "estimate_meta_gradient_hf")
    _check_tasks(S, opts)
    members, weights, children = _batch(S, opts.batch_size, rng)
    terms = [_hf_one(S[i], K, eta=eta, options=opts, rng=c) for i, c in zip(members, children, strict=True)]
    return _combine(S, members, weights, terms)
