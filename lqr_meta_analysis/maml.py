"""Exact MAML quantities over a set of systems (Section III-C, eq. (obj) and (refinedgrad)).

With the exact inner gradient, the meta-objective is

.. math:: \\mathcal{L}(K) = \\mathbb{E}_{i \\sim p}\\, J_i\\big(K - \\eta \\nabla J_i(K)\\big)

and its gradient (the paper's eq. (refinedgrad) with exact terms) is

.. math:: \\nabla \\mathcal{L}(K) = \\mathbb{E}_{i \\sim p}
          \\big(I - \\eta \\nabla^2 J_i(K)\\big) \\nabla J_i(K'_i),
          \\qquad K'_i = K - \\eta \\nabla J_i(K).

The Hessian is symmetric, so ``(I - eta H) g`` is one Hessian-vector product: no Hessian is
formed.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._core.validation import as_gain
from .lqr import ClosedLoop, _hvp, evaluate, optimal_cost
from .systems import LQRSystem, SystemSet, as_system_set

__all__ = [
    "adapted_gain",
    "meta_objective",
    "meta_gradient",
    "average_cost_ratio",
    "optimal_costs",
]

SystemsLike = SystemSet | Iterable[LQRSystem]

_ADAPTED = "adapted gain K - eta grad J(K)"


def _check_eta(eta: float) -> float:
    eta = float(eta)
    if not np.isfinite(eta) or eta < 0:
        raise ValueError(f"inner step eta must be finite and >= 0, got {eta!r}")
    return eta


def adapted_gain(system: LQRSystem, K: ArrayLike, eta: float) -> NDArray[np.float64]:
    """One exact inner step ``K - eta grad J(K)`` (eq. (onestepinalgo) with the exact gradient)."""
    at_K = evaluate(system, K)
    return at_K.K - _check_eta(eta) * at_K.gradient


def _adapt(system: LQRSystem, K: NDArray[np.float64], eta: float) -> tuple[ClosedLoop, ClosedLoop]:
    at_K = evaluate(system, K)
    return at_K, evaluate(system, K - eta * at_K.gradient, what=f"{_ADAPTED} (eta = {eta:g})")


def meta_objective(systems: SystemsLike, K: ArrayLike, eta: float) -> float:
    """``L(K) = sum_i p_i J_i(K - eta grad J_i(K))`` (eq. (obj), exact inner gradient).

    Raises
    ------
    NotStabilizingError
        If ``K`` or an adapted gain ``K - eta grad J_i(K)`` is not stabilizing for system ``i``;
        the message names the system and which gain.
    """
    S = as_system_set(systems)
    K = as_gain(K, S.k, S.d)
    eta = _check_eta(eta)
    return float(sum(p * _adapt(s, K, eta)[1].cost for s, p in zip(S, S.weights, strict=True)))


def meta_gradient(
    systems: SystemsLike, K: ArrayLike, eta: float, *, first_order: bool = False
) -> NDArray[np.float64]:
    """Exact meta-gradient, eq. (refinedgrad):

    .. math:: \\nabla \\mathcal{L}(K) = \\sum_i p_i \\big(I - \\eta \\nabla^2 J_i(K)\\big)
              \\nabla J_i(K - \\eta \\nabla J_i(K)).

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    K : array_like, shape (k, d)
    eta : float
        Inner step size.
    first_order : bool, optional
        Drop the Hessian term (first-order MAML): ``sum_i p_i grad J_i(K'_i)``.

    Raises
    ------
    NotStabilizingError
        As in :func:`meta_objective`.
    """
    S = as_system_set(systems)
    K = as_gain(K, S.k, S.d)
    eta = _check_eta(eta)
    G = np.zeros_like(K)
    for s, p in zip(S, S.weights, strict=True):
        at_K, at_adapted = _adapt(s, K, eta)
        g = at_adapted.gradient
        if not first_order and eta > 0:
            g = g - eta * _hvp(at_K, g)
        G += p * g
    return G


def optimal_costs(systems: SystemsLike) -> NDArray[np.float64]:
    """``[J_i*]`` for each system (DARE).

    Paper: Section III-A (DARE); the denominators of the metric of Section VI.
    """
    return np.array([optimal_cost(s) for s in as_system_set(systems)])


def average_cost_ratio(
    systems: SystemsLike, K: ArrayLike, *, J_star: ArrayLike | None = None
) -> float:
    """The paper's metric (Section VI): ``sum_i (J_i(K) - J_i*) / sum_i J_i*``.

    Weighted by ``p`` (``sum_i p_i (J_i(K) - J_i*) / sum_i p_i J_i*``), which is the paper's
    unweighted ratio for equal weights. ``J_star`` may pass precomputed optimal costs.

    Raises
    ------
    NotStabilizingError
        If ``K`` is not stabilizing for some system.
    """
    S = as_system_set(systems)
    K = as_gain(K, S.k, S.d)
    Js = optimal_costs(S) if J_star is None else np.asarray(J_star, dtype=np.float64)
    J = np.array([evaluate(s, K).cost for s in S])
    w = S.weights
    return float(w @ (J - Js) / (w @ Js))
