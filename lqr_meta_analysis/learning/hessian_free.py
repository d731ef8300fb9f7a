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

eq. (refinedgrad) with estimated terms. The three parts use independent noise (each its own
``G`` paths) and independently signed frames (below), so that their errors do not correlate:
``g'_i`` given ``K'_i``, and the Hessian-vector product given ``g'_i``, are then conditionally
unbiased for their smoothed targets.

Frames (orthogonal directions). A batch member draws *one* Haar frame ``Q`` of ``dk``
directions (the QR of a Gaussian matrix, :func:`~lqr_meta_analysis.learning.estimators.
sample_directions`); frame ``b`` of every part is ``Q diag(s_b)`` with independent Rademacher
signs ``s_b``. ``Q diag(s)`` is Haar (right-invariance), so every direction is uniform on the
sphere and every frame orthonormal: the mean and the exact recovery of the linear part are
those of independent frames. Their variance is too, to the order that matters: in a frame's
baseline term ``(dk / r^2)(J(K + U) - J(K)) U`` the linear part is exact whatever the frame,
the curvature term ``(1/2) U^T H U U`` is odd in the sign of ``U``, so that it is uncorrelated
across frames as it is with independent frames; only the ``O(r^2)`` third-order term is shared
by the frames of one member. The point is the cost: a Haar frame is an ``O((dk)^3)`` QR, as
much work per direction as a rollout at (20, 10) (``(8/3)(dk)^2`` flops against ``4 l d^2``),
and one per member replaces one per ``dk`` directions; the per-frame sums of the terms are then
one ``(frames, dk) x (dk, dk)`` product. (Not the law of ``directions="orthogonal"`` of
Algorithm 2, whose frames are independent.)

Stationary estimate (``stationary=True``). Two measured facts at (20, 10), ``K = 0``, on
``paper-20x10`` and a generated (20, 10) set not in the benchmark (experiments/
bench_meta_estimators.py): (1) the ``l = 50`` bias of the rollout gradient is a shrinkage,
``grad J_l = (1 - tau / l) grad J`` up to 1 % (``tau`` 8-11 steps; half at ``l = 100``), of
which the late window ``t > l // 2`` (the task's ``late_costs``) keeps 0.6 %; (2) the spread of
one path's gradient is 85 % along ``grad J``, a random scale set by the path's energy: the
late cost of the path's centre ``K`` explains 72 % of its variance. So ``g'_i`` is taken from
the late-window costs of the same rollouts (no transient bias), and the path-to-path scale is
removed with a regression control variate: with ``g_p`` the mean term of path ``p`` (``n_p``
surviving directions) and ``x_p`` its centre's late cost,

.. math:: \\hat g = \\bar g - \\hat\\beta\\,(\\bar x - \\bar x_{\\mathrm{ext}}),\\qquad
          \\hat\\beta = \\frac{\\sum_p n_p (g_p - \\bar g)(x_p - \\bar x)}{\\sum_p n_p (x_p - \\bar x)^2},

``bar`` the ``n_p``-weighted means and ``bar x_ext`` the mean late cost of ``m`` more rollouts
at ``K'_i`` on independent noise. Their number: for ``P`` paths of ``f + 1`` rollouts and a
control mean at one rollout per sample, the variance ``(1 - R^2) s^2 / P + R^2 s^2 / m`` at a
fixed budget ``(f + 1) P + m`` is least at ``m / P = sqrt(f + 1) R / sqrt(1 - R^2)``; with
``R^2 = 1/2`` (the measured 0.7 gives 1.5 times that) ``m = ceil(sqrt(f + 1) P)``: 156 for
the ``P = 11`` paths of 3000 rollouts per system at (20, 10). The regression estimator is
consistent (bias ``O(1 / P)``), and its ``tr Var`` is the cluster estimate of the residuals
plus ``||beta||^2 Var(bar x_ext)``.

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
  sets with ``rho(A) <= 0.9``; experiments/bench_meta_estimators.py). A longer horizon or
  the late window (``stationary=True``) removes it.

With the ``ergodic`` oracle, two-point and full frames only the first three remain
(test_hessian_free.py, ``paper-2x2``, ``r = delta = 1e-3``: relative error ``3e-5`` at
``eta = 1.7e-5`` and ``7e-4`` at ``eta = 1e-3``, where the Hessian term is 2.6 times
``||grad L||``; a quarter of that at half ``r`` and ``delta``). With rollouts, at ``lqr-meta
check``'s ``(r, eta)`` and ``K = 0``, the error is the finite-horizon bias plus the spread of
single-path gradients averaged over the frames (each frame on its own path). Measured
(experiments/bench_meta_estimators.py: 8 seeds, 3000 rollouts per system, median relative
error on ``paper-20x10`` and three generated (20, 10) sets): 0.22 / 0.38 / 0.26 / 0.22 with
``M = 2 dk`` (0.17-0.21 of it the ``l = 50`` bias), 0.21 / 0.10 / 0.13 / 0.15 with
``stationary=True`` and ``M = dk`` (0.05-0.07 at 10000 rollouts per system). Cost: the
``D`` directions of the stationary part take only ``2 dk`` distinct gains ``K'_i +- Q_j``, and
are queried grouped by gain, so that the compiled kernel sets each up once (the order of
common-noise queries changes no number); one stationary estimate takes 0.14-0.15 s of CPU on
one thread against 0.36-0.38 s for Algorithm 2 at the same budget, 2.4-2.7 times less
(``bench_meta_estimators.py --focus``, load 8 on 2 cores; 0.20-0.21 s before the grouping and
the kernel's blocked products). The rollout kernel is most of it; Algorithm 2 also draws
independent noise for every query.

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
    query_costs,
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


def hf_rollouts_per_task(options: EstimatorOptions, k: int, d: int, *, stationary: bool | None = None) -> int:
    """Cost queries of :func:`estimate_meta_gradient_hf` per batch member at ``K`` of shape
    ``(k, d)``: ``3 q(M) + q(D)`` with ``q(n) = n`` (one-point), ``2 n`` (two-point),
    ``n + min(G, ceil(n / f))`` (baseline: one centre query per noise path,
    ``G = max(common_noise, 1)``, ``f = dk`` for orthogonal frames, else 1), plus
    ``ceil(sqrt(f + 1) min(G, ceil(D / f)))`` with ``stationary`` (the centre rollouts of the
    control mean; None: ``options.stationary``). Not in the paper (the count of this estimator's
    queries).

    Examples
    --------
    >>> hf_rollouts_per_task(EstimatorOptions(num_meta_samples=8, num_inner_samples=4,
    ...                                       variant="two_point"), 2, 2)
    40
    """
    frame = _frame(options, k, d)
    stationary = options.stationary if stationary is None else stationary
    return (
        3 * _queries(options.num_inner_samples, options, frame)
        + _queries(options.num_meta_samples, options, frame)
        + (
            _control_rollouts(min(options.common_noise, -(-options.num_meta_samples // frame)), frame)
            if stationary
            else 0
        )
    )


def _control_rollouts(paths: int, frame: int) -> int:
    """Centre rollouts of the control mean of ``stationary=True`` for ``paths`` noise paths of
    frames of ``frame`` directions: ``ceil(sqrt(frame + 1) paths)`` (module docstring)."""
    return math.ceil(math.sqrt(frame + 1) * paths)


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


def _directions(
    system: Task,
    n: int,
    options: EstimatorOptions,
    base: NDArray[np.float64] | None,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """``n`` directions of one part and, with a ``base`` frame (orthogonal directions), their
    signs: block ``b`` of ``dk`` directions is ``base`` with the signs ``signs[b]`` of its
    columns (independent Rademacher), the last block its first columns (module docstring,
    "Frames"). Without ``base``: :func:`~lqr_meta_analysis.learning.estimators.sample_directions`
    and no signs."""
    if base is None:
        V = sample_directions(1, n, system.k, system.d, options.radius, rng, options.directions)[0]
        return V, None
    signs = _signs(n, base.shape[0], rng)
    return (signs[:, :, None, None] * base[None]).reshape(-1, system.k, system.d)[:n], signs


def _signs(n: int, f: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """The independent Rademacher signs ``(ceil(n / f), f)`` of the frames of ``n`` directions
    built from a frame of ``f`` (:func:`_directions`)."""
    return rng.integers(0, 2, size=(-(-n // f), f)) * 2.0 - 1.0


def _base_frame(
    system: Task, options: EstimatorOptions, rng: np.random.Generator
) -> NDArray[np.float64] | None:
    """A batch member's Haar frame of ``dk`` directions of radius ``r`` (orthogonal directions),
    else None."""
    if options.directions != "orthogonal":
        return None
    n = system.k * system.d
    return sample_directions(1, n, system.k, system.d, options.radius, rng, "orthogonal")[0]


def _mean_and_variance(
    coef: NDArray[np.float64],
    ok: NDArray[np.bool_],
    V: NDArray[np.float64],
    groups: NDArray[np.int64],
    signs: NDArray[np.float64] | None,
    base: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], int, float]:
    """The mean of the surviving terms ``coef[m] V[m]``, their count and the estimated ``tr Var``
    of the mean (:func:`~lqr_meta_analysis.learning.estimators._mean_variance`, terms of
    different ``groups`` independent). With ``signs`` and ``base`` (``V`` built from them by
    :func:`_directions`) the same quantities from per-block sums ``(coef * signs) @ base``: one
    ``(blocks, dk) x (dk, dk)`` product instead of passes over the ``(n, k, d)`` terms."""
    if signs is None or base is None:
        mean, survivors = _weighted_mean(coef, ok, V)
        return mean, int(survivors), _mean_variance(coef, ok, V, groups)
    n, (B, f) = coef.shape[0], signs.shape
    w = np.zeros(B * f)
    w[:n] = np.where(ok, coef, 0.0)
    block_sums = (w.reshape(B, f) * signs) @ base.reshape(f, -1)  # sum_{m in block b} t_m
    count = int(ok.sum())
    total = block_sums.sum(axis=0)
    value = (total / max(count, 1)).reshape(base.shape[1:])
    block_groups = groups[::f] if groups.size else groups  # a block's directions share their group
    labels, index = np.unique(block_groups, return_inverse=True)
    per_block = np.add.reduceat(ok.astype(np.int64), np.arange(0, n, f))  # surviving terms per block
    alive = np.bincount(index, weights=per_block, minlength=labels.size) > 0
    C = int(alive.sum())
    if C < 2:
        return value, count, math.nan
    sums = np.zeros((labels.size, block_sums.shape[1]))
    np.add.at(sums, index, block_sums - per_block[:, None] * (total / count))
    return value, count, C / (C - 1) * float(np.einsum("cj,cj->", sums, sums)) / count**2


def _gradient(
    system: Task,
    K: NDArray[np.float64],
    n: int,
    options: EstimatorOptions,
    base: NDArray[np.float64] | None,
    rng: np.random.Generator,
) -> _Part:
    """A zeroth-order gradient at ``K`` with ``n`` directions (:func:`_directions`)."""
    rng_v, rng_j = rng.spawn(2)
    V, signs = _directions(system, n, options, base, rng_v)
    coef, ok, groups, q, nd = _terms(system, K[None], V, options, rng_j)
    g, count, variance = _mean_and_variance(coef[0], ok[0], V, groups, signs, base)
    return _Part(g, count, variance, q, nd)


def _stationary_gradient(
    system: Task,
    K: NDArray[np.float64],
    n: int,
    options: EstimatorOptions,
    base: NDArray[np.float64],
    rng: np.random.Generator,
) -> _Part:
    """The gradient of ``g'_i`` for ``stationary=True`` (module docstring, "Stationary
    estimate"): the baseline terms of the late-window costs, averaged per noise path, with the
    path's centre cost as a control variate whose mean comes from ``dk`` more centre rollouts
    on independent noise (:func:`_control_rollouts`)."""
    rng_v, rng_j = rng.spawn(2)
    f, dk = base.shape[0], system.k * system.d
    signs = _signs(n, f, rng_v)  # the directions signs[b, j] base[j] of _directions, not built
    groups = (np.arange(n) // f) % options.common_noise  # the noise path of each direction
    paths = int(groups.max()) + 1
    m = _control_rollouts(paths, f)
    q = n + paths + m
    # direction b f + j has gain K + signs[b, j] base[j], one of the 2 f gains K -+ base[j]: the
    # directions are queried grouped by gain (the kernel sets a gain up once for consecutive
    # rollouts), then the centre of each path and m centres on paths of their own, in one call;
    # each rollout's cost depends only on its gain and its path, so the order changes no number
    gain = (2 * np.arange(f) + (signs > 0)).ravel()[:n]
    order = np.concatenate([np.argsort(gain, kind="stable"), np.arange(n, q)])
    gains = np.empty((q, *K.shape))
    unique = K + np.stack([-base, base], axis=1).reshape(2 * f, *K.shape)  # gain 2 j + (sign > 0)
    np.take(unique, gain[order[:n]], axis=0, out=gains[:n], mode="clip")  # in range; "clip": no buffer
    gains[n:] = K
    out = query_costs(
        system,
        gains,
        oracle=options.oracle,
        horizon=options.horizon,
        rng=rng_j,
        divergence_bound=options.divergence_bound,
        paths=np.concatenate([groups, np.arange(paths + m)])[order],
        precision=options.precision,
    )
    nd = out.n_diverged
    late, diverged = np.empty(q), np.empty(q, dtype=bool)
    late[order], diverged[order] = out.late_costs, out.diverged
    centres, ext = late[n : n + paths], late[n + paths :]
    ok = ~diverged[:n] & ~diverged[n : n + paths][groups]
    coef = dk / options.radius**2 * (np.where(ok, late[:n], 0.0) - np.where(ok, centres[groups], 0.0))
    w = np.zeros(signs.size)
    w[:n] = coef
    block_sums = (w.reshape(signs.shape) * signs) @ base.reshape(f, -1)
    T = np.zeros((paths, block_sums.shape[1]))
    np.add.at(T, groups[::f], block_sums)  # sum of the terms of each path
    counts = np.bincount(groups, weights=ok, minlength=paths)
    count = int(counts.sum())
    if count == 0:
        return _Part(np.zeros_like(K), 0, math.nan, q, nd)
    g = T.sum(axis=0) / count
    live = counts > 0
    x = np.where(live, centres, 0.0)
    x_bar = float(counts @ x) / count
    dx = np.where(live, x - x_bar, 0.0)
    resid = T - counts[:, None] * g  # sum over each path of (t_m - g)
    sxx = float(counts @ dx**2)
    beta = (dx @ resid) / sxx if sxx > 0 else np.zeros_like(g)  # regression of path means on x
    ext_ok = ~diverged[n + paths :]
    C = int(live.sum())
    if ext_ok.sum() < 2 or C < 3:  # no control: the plain late-window mean
        return _Part(g.reshape(K.shape), count, _cluster_variance(resid, C, count, 0), q, nd)
    ext_mean = float(np.mean(ext[ext_ok]))
    ext_var = float(np.var(ext[ext_ok], ddof=1)) / int(ext_ok.sum())
    value = g - beta * (x_bar - ext_mean)
    resid = resid - np.outer(counts * dx, beta)
    variance = _cluster_variance(resid, C, count, 1) + float(beta @ beta) * ext_var
    return _Part(value.reshape(K.shape), count, variance, q, nd)


def _cluster_variance(resid: NDArray[np.float64], C: int, count: int, fitted: int) -> float:
    """``C / (C - 1 - fitted) sum_c ||r_c||^2 / count^2``: the cluster estimate of ``tr Var`` of
    a mean of ``count`` terms from the per-cluster residual sums ``r_c`` (``fitted`` regression
    coefficients estimated from the same clusters); NaN with too few clusters."""
    if C - 1 - fitted < 1:
        return math.nan
    return C / (C - 1 - fitted) * float(np.einsum("cj,cj->", resid, resid)) / count**2


def _hvp(
    system: Task,
    K: NDArray[np.float64],
    W: NDArray[np.float64],
    options: EstimatorOptions,
    base: NDArray[np.float64] | None,
    rng: np.random.Generator,
) -> _Part:
    """The central-difference estimate of ``nabla^2 J(K) W``: coefficients
    ``||W|| (c_+ - c_-) / (2 delta)`` of the directions that survive on both sides."""
    rng_v, rng_j = rng.spawn(2)
    delta = options.hvp_step if options.hvp_step is not None else options.radius
    norm = float(np.linalg.norm(W))
    v = W / norm if norm > 0 else np.zeros_like(W)
    V, signs = _directions(system, options.num_inner_samples, options, base, rng_v)
    coef, ok, groups, q, nd = _terms(system, np.stack([K + delta * v, K - delta * v]), V, options, rng_j)
    both = ok[0] & ok[1]
    diff = np.where(both, coef[0] - coef[1], 0.0) * (norm / (2 * delta))
    hv, count, variance = _mean_and_variance(diff, both, V, groups, signs, base)
    return _Part(hv, count, variance, q, nd)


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
    rng_b, rng_h = rng.spawn(2)
    part = _hvp(system, K, W, opts, _base_frame(system, opts, rng_b), rng_h)
    return GradientEstimate(part.value, part.rollouts, part.diverged)


def _hf_one(
    system: Task,
    K: NDArray[np.float64],
    *,
    eta: float,
    options: EstimatorOptions,
    stationary: bool,
    rng: np.random.Generator,
) -> _MetaTerm:
    """One batch member's term ``g'_i - eta H_i g'_i`` (module docstring) and its variance
    ``tr Var g'_i + eta^2 tr Var (H_i g'_i)`` (independent parts; the noise of ``g_i`` carried
    into ``g'_i`` through ``K'_i``, ``-eta H (g_hat_i - g_i)`` to first order, is not included);
    ``stationary``: ``g'_i`` by :func:`_stationary_gradient`."""
    rng_g, rng_a, rng_h, rng_b = rng.spawn(4)
    base = _base_frame(system, options, rng_b)
    g = _gradient(system, K, options.num_inner_samples, options, base, rng_g)
    Ka = K - eta * g.value  # K'_i
    if stationary:
        assert base is not None, "stationary=True needs orthogonal directions (checked)"
        ga = _stationary_gradient(system, Ka, options.num_meta_samples, options, base, rng_a)
    else:
        ga = _gradient(system, Ka, options.num_meta_samples, options, base, rng_a)
    hv = _hvp(system, K, ga.value, options, base, rng_h)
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
    stationary: bool | None = None,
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
    stationary : bool, optional
        Estimate ``g'_i`` from the late-window costs (``t > l // 2``: the start transient
        discarded, so that the target is the ergodic gradient) with each noise path's centre
        cost as a control variate (module docstring, "Stationary estimate"); ``ceil(sqrt(dk +
        1) P)`` more rollouts per member for ``P`` noise paths (:func:`hf_rollouts_per_task`).
        Needs the baseline variant, orthogonal directions and common noise. Default (None):
        ``options.stationary``.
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
    stationary = opts.stationary if stationary is None else bool(stationary)
    if stationary and not (
        opts.variant == "baseline_subtracted" and opts.directions == "orthogonal" and opts.common_noise
    ):
        raise ValidationError(
            "stationary=True needs variant='baseline_subtracted', directions='orthogonal' and "
            f"common_noise >= 1, got {opts.variant!r}, {opts.directions!r}, {opts.common_noise}"
        )
    members, weights, children = _batch(S, opts.batch_size, rng)
    terms = [
        _hf_one(S[i], K, eta=eta, options=opts, stationary=stationary, rng=c)
        for i, c in zip(members, children, strict=True)
    ]
    return _combine(S, members, weights, terms)
