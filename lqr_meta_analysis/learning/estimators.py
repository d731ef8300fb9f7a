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
    one trajectory of length ``l`` per query (:func:`~lqr_meta_analysis.tasks.run_rollouts`; the compiled
    kernel :func:`~lqr_meta_analysis.tasks.simulator.rollout_costs` for an ``LQRSystem``);
``"expected"``
    the exact mean of that trajectory cost (:func:`~lqr_meta_analysis.tasks.simulator.expected_costs`): no
    trajectory noise, still the finite-horizon bias;
``"ergodic"``
    the exact ergodic cost ``J`` (:func:`~lqr_meta_analysis.tasks.simulator.ergodic_costs`): only
    ZO smoothing and Monte Carlo error remain. Unstable queries are flagged ``diverged``.

``"expected"`` and ``"ergodic"`` need a task with a model (:func:`~lqr_meta_analysis.tasks.task_model`).

The options of both estimators are keywords, or one
:class:`~lqr_meta_analysis.learning.options.EstimatorOptions` value (``options=``), validated
once and passed down. Variance reduction (each option keeps the mean ``grad J_r``):

``baseline=True`` (the ``"baseline_subtracted"`` variant; one-point only)
    ``(dk / r^2) (J(K + U) - J(K)) U`` with one extra query at the centre ``K``. Unbiased
    because the centre's cost is independent of ``U`` and ``E U = 0``. With ``J`` smooth,
    ``J(K + U) - J(K) = <grad J, U> + O(r^2)``, so the term's second moment falls from
    ``(dk / r)^2 E J^2`` to about ``dk ||grad J||^2``: by the factor ``(J / (r ||grad J||))^2 dk``
    (the one-point noise of Fig. 1 is the ``J`` level multiplying a random direction).
``directions="antithetic"``
    the ``M`` directions come in pairs ``U, -U`` (each one still uniform on ``S_r``, so the
    mean is unchanged). For the one-point estimator a pair gives ``(dk / r^2) (J(K + U) -
    J(K - U)) U``: the two-point estimator at the same query budget (``M / 2`` pairs).
    Not combined with ``two_point`` (where ``U`` and ``-U`` give the same term).
``directions="orthogonal"``
    blocks of ``min(M, dk)`` orthonormal directions (the columns of the QR factor of a Gaussian
    ``dk x m`` matrix with the signs of ``diag R`` fixed: a Haar-random orthonormal frame,
    each column uniform on the sphere, so the mean is unchanged), scaled to radius ``r``. Over a
    full block ``sum_m U_m U_m^T = r^2 I``, so the linear part of ``J`` is recovered *exactly*
    by the two-point and baseline estimators, ``(dk / r^2) sum_m <g, U_m> U_m / dk = g``: only
    the curvature term and the noise of ``J_hat`` remain.
``common_noise=G`` (common random numbers, ``G >= 1`` paths; ``rollout`` oracle on a task
    that :class:`~lqr_meta_analysis.tasks.SupportsCommonNoise`, e.g. an ``LQRSystem``)
    the queries of one estimate share ``G`` noise paths (``x_0, w_0, w_1, ...``): direction
    ``m`` and everything differenced with it (its antithetic side ``K - U_m``, the centre's
    query of path ``m mod G``) use path ``m mod G``. In Algorithm 2 each outer sample's inner
    estimate has its own ``G`` paths (shared by both sides of an outer pair), and the outer
    queries ``G`` more, independent of the inner ones. Unbiased: for a fixed path ``w`` the
    rollout cost ``J_w`` is a function of ``K`` and Stein's identity holds for it,
    ``E_U[(dk / r^2) J_w(K + U) U] = grad (J_w)_r(K)``, and a centre query is independent of
    the ``U`` it is differenced with; averaging over ``w`` gives ``grad J_r`` (the inner paths
    being independent of the outer ones, the outer terms' means are those of the
    independent-noise estimator). In a difference the rollout noise cancels up to
    ``O(r ||grad_K J_w||)``; what remains is the spread of the path gradients ``grad J_w``,
    averaged over the ``G`` paths only (so ``G = 1`` is cheapest, a larger ``G`` averages that
    spread; ``G = M`` with ``two_point`` pairs each ``U_m, -U_m`` on its own path). Only
    ``G (D + 2)`` noise paths (at most) are drawn per system instead of ``D M + D`` (the noise is most of
    the cost of a rollout). Without a difference (plain one-point, i.i.d. directions) it does
    not reduce the variance. ``0`` (default): independent noise per query.
``paired_inner=True`` (Algorithm 2, two-point only)
    the inner estimates at both sides ``K + U_d`` and ``K - U_d`` of an outer pair use the same
    inner directions (and, with ``common_noise``, already the same paths): the inner noise,
    common to both sides to ``O(r)``, cancels in the outer difference. Unbiased (each side's
    inner estimate keeps its law). Measured (``D = 500``, ``M = 1``, common noise (10),
    orthogonal, 5 seeds): no change at ``lqr-meta check``'s recommended eta, where the inner
    level barely matters (``eta ||nabla^2 J|| < 0.04``); at 30 times that eta the median
    relative error falls from 1.54 to 0.51 on ``paper-20x10`` and from 0.78 to 0.69 on a
    generated (2, 2) set.

Every estimate carries its estimated variance (``trace_variance`` of
:class:`MetaGradientEstimate`); :mod:`~lqr_meta_analysis.learning.hessian_free` has a
model-free estimator of the exact MAML meta-gradient (eq. (refinedgrad)) that is not
Algorithm 2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_gain
from ..errors import ValidationError
from ..systems import LQRSystem, SystemSet
from ..tasks.protocol import DIVERGENCE_BOUND, RolloutCosts, SupportsCommonNoise, Task
from ..tasks.simulator import ergodic_costs, expected_costs
from ..tasks.task_set import TaskSet, as_task, as_task_set, run_rollouts, task_model
from .options import DIRECTIONS, ORACLES, EstimatorOptions, _resolve

__all__ = [
    "ORACLES",
    "DIRECTIONS",
    "GradientEstimate",
    "MetaGradientEstimate",
    "sample_sphere",
    "sample_directions",
    "query_costs",
    "estimate_gradient",
    "estimate_meta_gradient",
]

#: Upper bound on the number of doubles in one chunk of inner perturbations.
_INNER_CHUNK_DOUBLES = 2**21


def _check_oracle(oracle: str, tasks: Sequence[Task] = ()) -> None:
    """``oracle`` is one of :data:`ORACLES` and, unless ``"rollout"``, every task has a model."""
    if oracle not in ORACLES:
        raise ValidationError(f"oracle must be one of {', '.join(map(repr, ORACLES))}, got {oracle!r}")
    if oracle != "rollout":
        for t in tasks:
            if task_model(t) is None:
                raise ValidationError(
                    f"task {t.name!r} has no model: the {oracle!r} oracle needs one (an LQRSystem); "
                    "use oracle='rollout'"
                )


def _check_tasks(tasks: Sequence[Task], options: EstimatorOptions) -> None:
    """The checks of ``options`` that depend on the tasks: a model for the exact oracles, a
    replayable noise for common random numbers on the ``rollout`` oracle."""
    _check_oracle(options.oracle, tasks)
    if options.common_noise and options.oracle == "rollout":
        for t in tasks:
            if not isinstance(t, LQRSystem) and not isinstance(t, SupportsCommonNoise):
                raise ValidationError(
                    f"task {t.name!r} cannot replay its noise (no common_noise_costs): common random "
                    "numbers need a simulator; use common_noise=0"
                )


def sample_sphere(
    n: int, k: int, d: int, radius: float, rng: np.random.Generator | int | None = None
) -> NDArray[np.float64]:
    """``n`` matrices uniform on the Frobenius sphere ``{U in R^{k x d}: ||U||_F = radius}``.

    Normalized Gaussian matrices (rotation invariance gives the uniform law).

    Paper: ``U ~ Unif(S_r)`` of eq. (steinidtty), used by Algorithms 1 and 2.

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


def sample_directions(
    n_sets: int,
    M: int,
    k: int,
    d: int,
    radius: float,
    rng: np.random.Generator | int | None = None,
    directions: str = "iid",
) -> NDArray[np.float64]:
    """``n_sets`` sets of ``M`` directions on the Frobenius sphere of radius ``radius``, shape
    ``(n_sets, M, k, d)``: i.i.d. uniform, orthogonal blocks, or antithetic pairs (module
    docstring). Every direction is marginally uniform on the sphere.

    Paper: the perturbations ``U ~ Unif(S_r)`` of eq. (steinidtty) and Algorithms 1-2 (``iid``);
    the orthogonal and antithetic sets are not in the paper.

    Examples
    --------
    >>> U = sample_directions(1, 4, 2, 2, 0.1, rng=0, directions="orthogonal")[0].reshape(4, 4)
    >>> np.allclose(U @ U.T, 0.01 * np.eye(4))
    True
    """
    if directions not in DIRECTIONS:
        raise ValueError(f"directions must be one of {', '.join(map(repr, DIRECTIONS))}, got {directions!r}")
    rng = np.random.default_rng(rng)
    n = k * d
    if directions == "iid":
        return sample_sphere(n_sets * M, k, d, radius, rng).reshape(n_sets, M, k, d)
    if directions == "antithetic":
        half = sample_sphere(n_sets * ((M + 1) // 2), k, d, radius, rng).reshape(n_sets, -1, k, d)
        return np.concatenate([half, -half], axis=1)[:, :M]
    blocks = []
    for lo in range(0, M, n):
        m = min(n, M - lo)
        Qf, Rf = np.linalg.qr(rng.standard_normal((n_sets, n, m)))
        signs = np.sign(np.diagonal(Rf, axis1=-2, axis2=-1))
        signs[signs == 0] = 1.0
        blocks.append(np.swapaxes(Qf * signs[:, None, :], 1, 2))  # (n_sets, m, n), orthonormal rows
    return radius * np.concatenate(blocks, axis=1).reshape(n_sets, M, k, d)


def query_costs(
    system: Task | LQRSystem,
    K: NDArray[np.float64],
    *,
    oracle: str,
    horizon: int,
    rng: np.random.Generator | int | None = None,
    divergence_bound: float = DIVERGENCE_BOUND,
    paths: NDArray[np.int64] | None = None,
    precision: str = "float64",
) -> RolloutCosts:
    """Cost of each gain in ``K`` (shape ``(N, k, d)``) from the chosen oracle.

    ``"rollout"`` works on any task; ``"expected"`` and ``"ergodic"`` need its model and raise
    :class:`~lqr_meta_analysis.errors.ValidationError` without one. ``paths``: common random
    numbers for the rollout oracle (:func:`~lqr_meta_analysis.tasks.run_rollouts`); the exact oracles have no
    noise and ignore it. ``precision``: arithmetic of the compiled rollout kernel.

    Paper: the cost queries ``J_i(K + U)`` of Algorithms 1 and 2 (rollouts of length ``l``), or their
    exact means.
    """
    if oracle == "rollout":
        return run_rollouts(
            system,
            K,
            horizon=horizon,
            rng=rng,
            divergence_bound=divergence_bound,
            paths=paths,
            precision=precision,
        )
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


def _zo_terms(
    c: float,
    J: NDArray[np.float64],
    ok: NDArray[np.bool_],
    J_minus: NDArray[np.float64] | None = None,
    ok_minus: NDArray[np.bool_] | None = None,
    *,
    half: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The coefficient of each direction ``U_m`` in the ZO average and whether it survives:
    one-point ``c J``, two-point ``(c / 2) (J - J_minus)`` or, with ``half=False``, baseline
    ``c (J - J_minus)`` (``J_minus`` broadcast: the centre's cost). A difference survives if
    both sides do. Returns (coefficients, ok)."""
    if J_minus is None:
        return c * np.where(ok, J, 0.0), ok
    assert ok_minus is not None, "difference average: J_minus and ok_minus are given together"
    ok = ok & ok_minus
    diff = np.where(ok, J, 0.0) - np.where(ok, J_minus, 0.0)  # no inf - inf for diverged pairs
    return (0.5 if half else 1.0) * c * diff, ok


def _mean_variance(
    weights: NDArray[np.float64], ok: NDArray[np.bool_], U: NDArray[np.float64], groups: NDArray[np.int64]
) -> float:
    """Estimated ``tr Var`` of the mean of the surviving terms ``t_m = weights[m] U[m]`` (U of
    shape (N, k, d)) when terms in different ``groups`` are independent (a cluster, or batch
    means, estimate): ``C / (C - 1) sum_c ||sum_{m in c} (t_m - t_bar)||_F^2 / n^2`` over the
    ``C`` groups with a surviving term. With every term its own group it is the sample
    covariance trace over ``n``. NaN if ``C < 2``."""
    t = weights[ok, None, None] * U[ok]
    n = t.shape[0]
    labels, index = np.unique(groups[ok], return_inverse=True)
    if labels.size < 2:
        return math.nan
    order = np.argsort(index, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(index[order]) != 0])
    sums = np.add.reduceat((t - t.sum(axis=0) / n)[order].reshape(n, -1), starts, axis=0)  # per group
    return labels.size / (labels.size - 1) * float(np.einsum("cj,cj->", sums, sums)) / n**2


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


def _inner_terms(
    system: Task,
    Kh: NDArray[np.float64],
    V: NDArray[np.float64],
    *,
    options: EstimatorOptions,
    paths: tuple[NDArray[np.int64], NDArray[np.int64]] | None,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], int, int]:
    """The terms of Algorithm 1 at every row of ``Kh`` (shape (D, k, d)) with perturbations ``V``
    (D, M, k, d): the coefficient of each ``V[i, m]`` and whether it survives (:func:`_zo_terms`).

    The variant, radius, oracle and rollout options are those of ``options`` (the sample
    counts are the shape of ``V``). All ``D * M`` (``2 D M`` two-point, ``D (M + G)`` baseline)
    queries go to the oracle in one batched call. ``paths = (base, of_direction)``: common
    noise, query ``m`` of row ``i`` (and the centre differenced with it) uses path
    ``base[i] P + of_direction[m]``, where ``of_direction`` takes the values ``0 .. P - 1``
    (``m mod G`` for ``G`` paths: ``P = min(G, M)``); the baseline has one centre query per
    path, ``P`` (one without common noise).
    Returns (coefficients (D, M), ok (D, M), rollouts, diverged).
    """
    Dn, M, k, d = V.shape
    c = d * k / options.radius**2
    two_point = options.variant == "two_point"
    baseline = options.variant == "baseline_subtracted"
    of_dir = np.zeros(M, dtype=np.int64) if paths is None else paths[1]
    n_centre = int(of_dir.max()) + 1  # the paths the directions use
    parts = [Kh[:, None] + V]
    if two_point:
        parts.append(Kh[:, None] - V)
    if baseline:
        parts.append(np.repeat(Kh[:, None], n_centre, axis=1))
    per_row = np.concatenate(parts, axis=1)
    q = per_row.shape[1]
    gains = per_row.reshape(-1, k, d)
    query_paths = None
    if paths is not None:
        local = np.concatenate(
            [of_dir] * (2 if two_point else 1) + ([np.arange(n_centre)] if baseline else [])
        )
        query_paths = (paths[0][:, None] * n_centre + local[None]).reshape(-1)  # only the used paths
    out = query_costs(
        system,
        gains,
        oracle=options.oracle,
        horizon=options.horizon,
        rng=rng,
        divergence_bound=options.divergence_bound,
        paths=query_paths,
        precision=options.precision,
    )
    J = out.costs.reshape(Dn, q)
    ok = ~out.diverged.reshape(Dn, q)
    if two_point:
        coef, ok = _zo_terms(c, J[:, :M], ok[:, :M], J[:, M:], ok[:, M:])
    elif baseline:
        centre = of_dir + M
        coef, ok = _zo_terms(c, J[:, :M], ok[:, :M], J[:, centre], ok[:, centre], half=False)
    else:
        coef, ok = _zo_terms(c, J, ok)
    return coef, ok, gains.shape[0], out.n_diverged


def _inner_gradients(
    system: Task,
    Kh: NDArray[np.float64],
    V: NDArray[np.float64],
    *,
    options: EstimatorOptions,
    paths: tuple[NDArray[np.int64], NDArray[np.int64]] | None,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.int64], int, int]:
    """Algorithm 1 at every row of ``Kh`` (:func:`_inner_terms`).
    Returns (gradients (D, k, d), surviving counts (D,), rollouts, diverged)."""
    coef, ok, n, nd = _inner_terms(system, Kh, V, options=options, paths=paths, rng=rng)
    g, count = _weighted_mean(coef, ok, V)
    return g, count, n, nd


def estimate_gradient(
    system: Task | LQRSystem,
    K: ArrayLike,
    *,
    num_samples: int = 100,
    radius: float = 0.05,
    horizon: int = 50,
    oracle: str = "rollout",
    two_point: bool = False,
    baseline: bool = False,
    directions: str = "iid",
    common_noise: int = 0,
    precision: str = "float64",
    rng: np.random.Generator | int | None = None,
    divergence_bound: float = DIVERGENCE_BOUND,
    options: EstimatorOptions | None = None,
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
        The two-point (antithetic) variant
        ``(dk / (2 r^2)) (1/M) sum_m (J(K+U_m) - J(K-U_m)) U_m`` (``2 M`` queries).
    baseline : bool
        The baseline-subtracted variant ``(dk / r^2) (1/M) sum_m (J(K+U_m) - J(K)) U_m``
        (``M + 1`` queries; module docstring). Not with ``two_point``.
    directions : {"iid", "orthogonal", "antithetic"}
        How the ``M`` directions are drawn (module docstring).
    common_noise : int
        ``G``: the queries of the estimate share ``G`` noise paths (module docstring); 0 (default)
        is independent noise per query.
    precision : {"float64", "float32"}
        Arithmetic of the compiled rollout kernel (``rollout`` oracle on an ``LQRSystem``).
    rng : Generator, int or None
    divergence_bound : float
        See :func:`~lqr_meta_analysis.tasks.simulator.rollout_costs`.
    options : EstimatorOptions, optional
        All the options above as one value (``num_inner_samples`` is ``M``; the sample counts
        of Algorithm 2 and ``clip`` are not used); the keywords then keep their defaults.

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
    opts = _resolve(
        options,
        estimate_gradient,
        num_samples=num_samples,
        radius=radius,
        horizon=horizon,
        oracle=oracle,
        two_point=two_point,
        baseline=baseline,
        directions=directions,
        common_noise=common_noise,
        precision=precision,
        divergence_bound=divergence_bound,
    )
    _check_tasks([system], opts)
    G = opts.common_noise
    rng_u, rng_j = rng.spawn(2)
    V = sample_directions(1, opts.num_inner_samples, system.k, system.d, opts.radius, rng_u, opts.directions)
    g, _, n, nd = _inner_gradients(
        system,
        K[None],
        V,
        options=opts,
        paths=(np.zeros(1, dtype=np.int64), np.arange(opts.num_inner_samples) % G) if G else None,
        rng=rng_j,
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
        Total cost queries (``b (D M + D)`` one-point, ``b (4 D M + 2 D)`` two-point,
        ``b ((D + 1) (M + min(G, M)) + D + min(G, D))`` baseline, ``G = max(common_noise, 1)``).
    diverged : int
        Diverged queries (inner plus outer), excluded from the averages.
    inner_diverged, outer_diverged : int
    used : int
        Outer samples (pairs, two-point) that entered the averages; 0 means every sample
        diverged and ``gradient`` is 0 by convention (a caller must not read it as stationary).
    trace_variance : float
        Estimated ``tr Var(gradient)`` from the estimate's own terms: ``sum_j w_j^2 s_j^2 / n_j``
        over the batch members ``j`` with weight ``w_j``, ``n_j`` surviving terms and ``s_j^2``
        the sample covariance trace of those terms (members are independent). NaN when a
        member has fewer than 2 surviving terms. Unbiased when the terms of a member are
        uncorrelated: i.i.d. directions and independent noise (one-point, two-point and
        baseline alike; the baseline's centre cost is independent of the directions). It
        ignores the dependence that the variance-reduction options create on purpose: an
        orthogonal frame's terms are negatively correlated (a full frame recovers the linear
        part of ``J`` exactly), which over-states the variance; terms sharing a common-noise
        path are positively correlated through that path's gradient, which the estimate misses.
    per_sample_trace_variance : float
        ``sum_j w_j^2 s_j^2``: the same for one term per member, i.e. the variance of one
        direction's term, which the norm test of Byrd et al. (2012, eq. 3.9) divides by the
        sample size.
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
    trace_variance: float = math.nan
    per_sample_trace_variance: float = math.nan


@dataclass(frozen=True, eq=False)
class _MetaTerm:
    """One batch member's term of a meta-gradient estimate (:func:`_meta_one`), with its
    estimated ``tr Var`` and that of one sample (NaN if fewer than 2 samples survive)."""

    gradient: NDArray[np.float64]
    rollouts: int
    inner_diverged: int
    outer_diverged: int
    used: int
    variance: float
    per_sample_variance: float


def _batch(
    S: TaskSet, batch_size: int | None, rng: np.random.Generator
) -> tuple[list[int], NDArray[np.float64], list[np.random.Generator]]:
    """The batch of a meta-gradient estimate: (members, weights, one child stream each).
    ``None``: every system once, weighted by ``p``; ``b``: ``b`` draws with replacement from
    ``p``, weighted ``1/b``."""
    if batch_size is None:
        members = list(range(len(S)))
        weights = np.asarray(S.weights, dtype=np.float64)
    else:
        members = [int(i) for i in rng.choice(len(S), size=batch_size, replace=True, p=S.weights)]
        weights = np.full(batch_size, 1.0 / batch_size)
    return members, weights, rng.spawn(len(members))


def _combine(
    S: TaskSet, members: list[int], weights: NDArray[np.float64], terms: list[_MetaTerm]
) -> MetaGradientEstimate:
    """The weighted batch average of the members' terms, with the counts and variances summed
    (members are independent: ``tr Var = sum_j w_j^2 tr Var_j``)."""
    w2 = weights**2
    return MetaGradientEstimate(
        gradient=np.einsum("b,bij->ij", weights, np.array([t.gradient for t in terms])),
        per_system=np.array([t.gradient for t in terms]),
        batch=tuple(S[i].name for i in members),
        batch_weights=weights,
        rollouts=sum(t.rollouts for t in terms),
        diverged=sum(t.inner_diverged + t.outer_diverged for t in terms),
        inner_diverged=sum(t.inner_diverged for t in terms),
        outer_diverged=sum(t.outer_diverged for t in terms),
        used=sum(t.used for t in terms),
        trace_variance=float(w2 @ [t.variance for t in terms]),
        per_sample_trace_variance=float(w2 @ [t.per_sample_variance for t in terms]),
    )


def _meta_one(
    system: Task,
    K: NDArray[np.float64],
    *,
    eta: float,
    options: EstimatorOptions,
    rng: np.random.Generator,
) -> _MetaTerm:
    """Algorithm 2 for one system of the batch: its term ``(dk / r^2) (1/D) sum_d J_hat(K_d^i) U_d``
    (or the two-point / baseline-subtracted variant of ``options``)."""
    k, d = system.k, system.d
    D, M, r = options.num_meta_samples, options.num_inner_samples, options.radius
    directions = options.directions
    two_point = options.variant == "two_point"
    baseline = options.variant == "baseline_subtracted"
    c = d * k / r**2
    rng_u, rng_out, rng_chunks = rng.spawn(3)
    U = sample_directions(1, D, k, d, r, rng_u, directions)[0]
    # the perturbed policies K_d (then K - U_d for two-point, the centre K for the baseline)
    rows = [K + U] + ([K - U] if two_point else []) + ([K[None]] if baseline else [])
    Kh = np.concatenate(rows)
    Dh = Kh.shape[0]
    # common noise: G inner paths per outer sample (shared by both sides of a pair) and the
    # centre's own, all drawn from one stream whatever the chunking
    G = options.common_noise
    row_paths = np.arange(Dh, dtype=np.int64) % D if two_point else np.arange(Dh, dtype=np.int64)
    # chunks of meta-samples of a size fixed by (M, k, d, two_point) only: reproducible;
    # paired_inner: a chunk holds pairs (rows lo..hi and D+lo..D+hi) with one draw of V per pair
    per = M * k * d * (2 if two_point else 1)
    pairs = 2 if options.paired_inner else 1
    step = max(1, _INNER_CHUNK_DOUBLES // per // pairs)  # draws of V per chunk
    if options.paired_inner:
        chunks = [np.r_[lo : min(lo + step, D), D + lo : D + min(lo + step, D)] for lo in range(0, D, step)]
    else:
        chunks = [np.arange(lo, min(lo + step, Dh)) for lo in range(0, Dh, step)]
    entropy = [int(x) for x in rng_chunks.integers(0, 2**63, size=4, dtype=np.int64)]
    adapted = np.empty_like(Kh)
    inner_ok = np.empty(Dh, dtype=bool)
    rollouts = inner_div = 0
    for ci, rows in enumerate(chunks):
        crng = np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(ci,)))
        rng_v, rng_j = crng.spawn(2)
        if G:
            rng_j = np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(2**32,)))
        Kc = Kh[rows]
        V = sample_directions(Kc.shape[0] // pairs, M, k, d, r, rng_v, directions)
        if pairs == 2:
            V = np.concatenate([V, V])
        g, count, n, nd = _inner_gradients(
            system,
            Kc,
            V,
            options=options,
            paths=(row_paths[rows], np.arange(M) % G) if G else None,
            rng=rng_j,
        )
        adapted[rows] = Kc - eta * g  # eq. (onestepinalgo)
        inner_ok[rows] = count > 0
        rollouts += n
        inner_div += nd
    # outer queries: the adapted gains, the baseline's adapted centre once per outer path
    n_centre = min(max(G, 1), D) if baseline else 0
    queries = (
        np.concatenate([adapted[: Dh - 1], np.repeat(adapted[-1:], n_centre, axis=0)])
        if baseline
        else adapted
    )
    outer_paths = None
    if G:
        outer_paths = np.concatenate(
            [np.arange(Dh - (1 if baseline else 0)) % D % G] + ([np.arange(n_centre)] if baseline else [])
        )
    out = query_costs(
        system,
        queries,
        oracle=options.oracle,
        horizon=options.horizon,
        rng=rng_out,
        divergence_bound=options.divergence_bound,
        paths=outer_paths,
        precision=options.precision,
    )
    rollouts += queries.shape[0]
    ok = ~out.diverged
    ok[: Dh - 1 if baseline else Dh] &= inner_ok[: Dh - 1 if baseline else Dh]
    if baseline:
        ok[D:] &= inner_ok[-1]
    if two_point:
        coef, ok = _zo_terms(c, out.costs[:D], ok[:D], out.costs[D:], ok[D:])
    elif baseline:
        centre = np.arange(D) % max(G, 1) + D
        coef, ok = _zo_terms(c, out.costs[:D], ok[:D], out.costs[centre], ok[centre], half=False)
    else:
        coef, ok = _zo_terms(c, out.costs, ok)
    grad, used = _weighted_mean(coef, ok, U)
    variance = _mean_variance(coef, ok, U, np.arange(D))
    return _MetaTerm(grad, rollouts, inner_div, out.n_diverged, int(used), variance, int(used) * variance)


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
    baseline: bool = False,
    directions: str = "iid",
    common_noise: int = 0,
    precision: str = "float64",
    rng: np.random.Generator | int | None = None,
    divergence_bound: float = DIVERGENCE_BOUND,
    options: EstimatorOptions | None = None,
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
        The two-point (antithetic) variant at both levels: the inner estimates are two-point,
        and the outer average is ``(dk / (2 r^2)) (J_i((K+U_d)^i) - J_i((K-U_d)^i)) U_d``.
    baseline : bool
        The baseline-subtracted variant at both levels (not with ``two_point``): the inner
        estimates are ``(dk / r^2) (J(K_d + V) - J(K_d)) V`` and the outer average is
        ``(dk / r^2) (J_i(K_d^i) - J_i(K^i)) U_d`` with ``K^i`` the centre ``K`` adapted by its
        own, independent inner estimate (an extra outer sample with ``U = 0``); unbiased since
        ``K^i`` is independent of ``U_d``. If the centre's query diverged no sample is used
        (``used = 0``).
    directions : {"iid", "orthogonal", "antithetic"}
        How the outer ``U_d`` and each outer sample's inner ``V`` are drawn (module docstring).
    common_noise : int
        ``G``, common random numbers (module docstring): ``G`` noise paths for the inner queries
        of each outer sample (and of its antithetic partner), ``G`` for the outer queries; only
        ``G (D + 2)`` paths are drawn per system. 0 (default): independent noise.
    precision : {"float64", "float32"}
        Arithmetic of the compiled rollout kernel (``rollout`` oracle on an ``LQRSystem``).
    rng : Generator, int or None
        Each batch member gets an independent child stream (``rng.spawn``).
    divergence_bound : float
        See :func:`~lqr_meta_analysis.tasks.simulator.rollout_costs`.
    options : EstimatorOptions, optional
        All the options above but ``eta`` and ``rng`` as one value (``clip`` is not used); the
        keywords then keep their defaults.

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
        raise ValidationError(f"inner step eta must be finite and >= 0, got {eta!r}")
    opts = _resolve(
        options,
        estimate_meta_gradient,
        num_meta_samples=num_meta_samples,
        num_inner_samples=num_inner_samples,
        radius=radius,
        horizon=horizon,
        batch_size=batch_size,
        oracle=oracle,
        two_point=two_point,
        baseline=baseline,
        directions=directions,
        common_noise=common_noise,
        precision=precision,
        divergence_bound=divergence_bound,
    )
    _check_tasks(S, opts)
    members, weights, children = _batch(S, opts.batch_size, rng)
    terms = [_meta_one(S[i], K, eta=eta, options=opts, rng=c) for i, c in zip(members, children, strict=True)]
    return _combine(S, members, weights, terms)
