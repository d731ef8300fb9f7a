"""The update direction of the authors' public code, reproduced to compare with the paper's curves."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._core.validation import as_gain
from ..systems import LQRSystem, SystemSet
from ..tasks.protocol import DIVERGENCE_BOUND, Task
from ..tasks.task_set import TaskSet, as_task_set
from .estimators import MetaGradientEstimate, estimate_gradient, sample_sphere
from .options import EstimatorOptions, _resolve

__all__ = [
    "estimate_authors_direction",
]


def estimate_authors_direction(
    systems: TaskSet | SystemSet | Sequence[Task | LQRSystem] | Task | LQRSystem,
    K: ArrayLike,
    *,
    num_meta_samples: int = 100,
    num_inner_samples: int = 100,
    radius: float = 0.05,
    horizon: int = 50,
    clip: float | None = 10.0,
    rng: np.random.Generator | int | None = None,
    divergence_bound: float = DIVERGENCE_BOUND,
    options: EstimatorOptions | None = None,
) -> MetaGradientEstimate:
    """The update direction of the authors' public code (``legacy/mamllqr.py`` of
    github.com/UnionPan/mamllqr, commit 76b9137), which produced the published curves.

    Per iteration it samples ``floor(|S| / 2)`` systems uniformly *with replacement* (line 82,
    ``np.random.choice(envs_ind, int(args.system_n / 2))``); for each it draws ``D`` outer
    perturbations ``U_d`` and at each ``K + U_d`` a one-point Algorithm 1 estimate with ``M``
    inner perturbations (lines 98-115), *clipped to Frobenius norm* ``clip = 10`` (lines
    122-123; ``clip=None`` disables it). The step direction is ``meta_gradient2`` (lines 134-137):

    .. math:: \\frac{2}{|S|} \\sum_{b \\in \\text{batch}} \\frac{1}{D}\\,
              \\mathrm{clip}\\big(\\widehat\\nabla J_{i_b}(K + U_D)\\big),

    i.e. only the *last* outer sample's inner gradient enters (the statement sits after the
    ``d`` loop), scaled by ``1/D``. The ZO meta-gradient of Algorithm 2 (``meta_gradient``,
    lines 130-135) is computed but never used, and its factor ``dk / args.d * args.r**2`` is
    ``(dk / D) r^2``, not ``dk / (D r^2)``. So the published iterates are plain (clipped,
    perturbed-point) zeroth-order gradient descent on ``sum_i J_i`` with the effective step
    ``alpha (2 / |S|) / D``, not MAML.

    Only the estimate that moves ``K`` is computed here (the other ``D - 1`` outer samples, the
    adapted costs and Algorithm 2's unused meta-gradient do not change the iterate):
    ``floor(|S| / 2) M`` rollouts (the authors' code spends ``floor(|S| / 2) (D M + D)``).
    ``rollouts`` reports the former. Other differences of that code, kept as in this package:
    ``u = K x`` (sign convention), ``x_0 ~ U[0, 1)^d``, stage costs counted from ``x_0`` and
    rollouts stopped early once the state covariance settles (``legacy/dynamics.py``, lines
    64, 68-69, 134).

    Parameters
    ----------
    systems : TaskSet, SystemSet, a task or LQRSystem, or a sequence of them
    K : array_like, shape (k, d)
    num_meta_samples, num_inner_samples : int
        ``D`` (it only scales the step) and ``M``.
    radius, horizon : float, int
        ``r`` and ``l``.
    clip : float or None
        The Frobenius-norm clip of each inner gradient; ``None`` disables it.
    rng : Generator, int or None
    divergence_bound : float
        See :func:`~lqr_meta_analysis.tasks.simulator.rollout_costs`.
    options : EstimatorOptions, optional
        The options above as one value; the keywords then keep their defaults. Only those
        fields are used: the authors' code has one estimator (one-point, i.i.d. directions,
        rollouts in float64), whatever ``oracle``, ``variant``, ``directions``,
        ``common_noise``, ``precision`` and ``batch_size`` say.

    Returns
    -------
    MetaGradientEstimate
        ``gradient`` is the direction; ``per_system`` the clipped inner gradients, ``batch``
        the sampled systems, ``batch_weights`` ``2 / (|S| D)`` each.
    """
    rng = np.random.default_rng(rng)
    S = as_task_set(systems)
    K = as_gain(K, S.k, S.d)
    opts = _resolve(
        options,
        estimate_authors_direction,
        num_meta_samples=num_meta_samples,
        num_inner_samples=num_inner_samples,
        radius=radius,
        horizon=horizon,
        clip=clip,
        divergence_bound=divergence_bound,
    )
    D, M, r = opts.num_meta_samples, opts.num_inner_samples, opts.radius
    bound = np.inf if opts.clip is None else opts.clip
    # Algorithm 1 as in the authors' code, whatever else ``options`` says
    inner = EstimatorOptions(
        num_inner_samples=M, radius=r, horizon=opts.horizon, divergence_bound=opts.divergence_bound
    )
    b = len(S) // 2
    if b < 1:
        raise ValueError(f"the authors' procedure samples floor(|S| / 2) systems; |S| = {len(S)} gives none")
    members = [int(i) for i in rng.choice(len(S), size=b, replace=True)]
    per = np.empty((b, S.k, S.d))
    rollouts = diverged = used = 0
    for j, (i, child) in enumerate(zip(members, rng.spawn(b), strict=True)):
        rng_u, rng_g = child.spawn(2)
        U = sample_sphere(1, S.k, S.d, r, rng_u)[0]
        est = estimate_gradient(S[i], K + U, options=inner, rng=rng_g)
        g = est.gradient
        norm = float(np.linalg.norm(g))
        per[j] = g * (bound / norm) if norm >= bound else g
        rollouts += est.rollouts
        diverged += est.diverged
        used += int(est.diverged < M)
    weights = np.full(b, 2.0 / (len(S) * D))
    return MetaGradientEstimate(
        gradient=np.einsum("b,bij->ij", weights, per),
        per_system=per,
        batch=tuple(S[i].name for i in members),
        batch_weights=weights,
        rollouts=rollouts,
        diverged=diverged,
        inner_diverged=diverged,
        outer_diverged=0,
        used=used,
    )
