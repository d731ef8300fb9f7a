"""Costs without a model: the cost ratio ``J_i(K) / J_i*`` on an identified model, with bounds
over its whole ellipsoid (robust guaranteed-cost and Riccati dissipation inequalities with the
S-procedure, :func:`~lqr_meta_analysis.certify.ellipsoid.robust_cost_scale`), and the
sufficient-decrease test of a model-free step on the identified models
(:func:`identified_descent`).

Not in the paper (its cost ratio, Section V, needs the true models).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_gain, as_matrix
from .._core.values import to_jsonable
from ..errors import NotStabilizableError, NotStabilizingError
from ..lqr import evaluate, optimal_gain
from ..maml import meta_gradient, meta_objective
from ..systems import LQRSystem, SystemSet

__all__ = ["CostRatio", "IdentifiedDescent", "identified_cost_ratio", "identified_descent"]


@dataclass(frozen=True)
class CostRatio:
    """``J_i(K) / J_i*`` on an identified model, with bounds over its ellipsoid.

    Attributes
    ----------
    task : str
    ratio : float
        ``J_hat(K) / J_hat*`` on the identified model (noise covariance ``Psi_hat``); NaN if
        ``K`` does not stabilize it.
    upper : float
        ``>= J(K) / J*`` for every ``[A, B]`` of the ellipsoid with that noise covariance
        (``inf``: not proved; for another ``Psi`` the same factor multiplies the identified
        model's ratio at that ``Psi``).
    upper_any_noise : float
        ``>= J(K) / J*`` for every ``[A, B]`` of the ellipsoid and every noise covariance.
    lower : float
        ``<= J(K) / J*`` for every ``[A, B]`` of the ellipsoid with ``Psi_hat`` (at least 1).
    cost, cost_upper : float
        ``J_hat(K)`` and its bound over the ellipsoid.
    optimal_cost, optimal_lower : float
        ``J_hat*`` and a lower bound of ``J*`` over the ellipsoid (at ``Psi_hat``).

    ``cost_upper / cost`` and ``optimal_lower / optimal_cost`` are the factors ``s_up`` and
    ``s_lo*`` of :func:`identified_cost_ratio`, which hold for any noise covariance.
    """

    task: str
    ratio: float
    upper: float = math.inf
    upper_any_noise: float = math.inf
    lower: float = 1.0
    cost: float = math.nan
    cost_upper: float = math.inf
    optimal_cost: float = math.nan
    optimal_lower: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {k: to_jsonable(getattr(self, k)) for k in self.__dataclass_fields__}


def identified_cost_ratio(
    model: LQRSystem, model_set: Any, K: ArrayLike, *, bounds: bool = True
) -> CostRatio:
    r"""``J(K) / J*`` on an identified model, with bounds that hold on its whole ellipsoid.

    With ``P_hat_K`` (Prop. 1 of the paper: ``J(K) = tr(P_K Psi)``) and ``P_hat*`` (DARE,
    Section III-A) of the identified model and the factors of
    :func:`~lqr_meta_analysis.certify.ellipsoid.robust_cost_scale`, for every ``Theta = [A, B]``
    of the set

    .. math:: P_K(\Theta) \preceq s_{up} \widehat P_K, \qquad
              P^*(\Theta) \succeq s_{lo}^* \widehat P^*, \qquad
              P_K(\Theta) \succeq s_{lo} \widehat P_K, \qquad
              P^*(\Theta) \preceq P_{\widehat K^*}(\Theta) \preceq s_{up}^* \widehat P^*,

    hence, for any noise covariance ``Psi``, ``J(K) / J* <= (s_up / s_lo*) tr(P_hat_K Psi) /
    tr(P_hat* Psi)`` (``upper`` at ``Psi_hat``; ``upper_any_noise`` with the largest generalized
    eigenvalue of ``(P_hat_K, P_hat*)``), and ``>= (s_lo / s_up*)`` times the same ratio
    (``lower``, with ``J(K) >= J*``). The upper factor's LMI also proves that ``K`` stabilizes
    every model of the set. ``Q`` and ``R`` are the model's (the fitted stage cost).

    Parameters
    ----------
    model : LQRSystem
        The identified model (``A_hat``, ``B_hat``, ``Q``, ``R``, ``Psi_hat``).
    model_set : ModelSet
        Its ellipsoid (:func:`~lqr_meta_analysis.certify.ellipsoid.model_set_from_identification`).
    K : array_like, shape (k, d)
    bounds : bool, optional
        Run the four scale searches (else only ``ratio``, ``cost``, ``optimal_cost``).

    Returns
    -------
    CostRatio
    """
    from ..certify.ellipsoid import robust_cost_scale

    K = as_gain(K, model.k, model.d, system=model.name)
    try:
        cl = evaluate(model, K)
        K_star, P_star = optimal_gain(model)
    except (NotStabilizingError, NotStabilizableError):
        return CostRatio(model.label, math.nan)
    J_star = float(np.sum(P_star * model.Psi))
    out = CostRatio(model.label, cl.cost / J_star, cost=cl.cost, optimal_cost=J_star)
    if not bounds:
        return out
    n = model.d + model.k
    H = scipy.linalg.block_diag(model.Q, model.R)
    V = np.vstack([np.eye(model.d), -K])
    s_up = robust_cost_scale(model_set, cl.P, V, H, bound="upper")
    s_lo_star = robust_cost_scale(model_set, P_star, np.eye(n), H, bound="lower")
    out = replace(out, cost_upper=s_up * cl.cost, optimal_lower=s_lo_star * J_star)
    if not (math.isfinite(s_up) and s_lo_star > 0):
        return out
    factor = s_up / s_lo_star
    try:
        gen = float(scipy.linalg.eigvalsh(cl.P, P_star)[-1])
    except np.linalg.LinAlgError:  # P_hat* singular
        gen = math.inf
    s_lo = robust_cost_scale(model_set, cl.P, V, H, bound="lower")
    s_up_star = robust_cost_scale(model_set, P_star, np.vstack([np.eye(model.d), -K_star]), H, bound="upper")
    lower = max(1.0, s_lo / s_up_star * out.ratio) if math.isfinite(s_up_star) else 1.0
    return replace(out, upper=factor * out.ratio, upper_any_noise=factor * gen, lower=lower)


@dataclass(frozen=True)
class IdentifiedDescent:
    """What :func:`identified_descent` found along ``-G``.

    Attributes
    ----------
    step : float
        The step with sufficient decrease of ``L_hat`` (the first ``alpha 2^-j``, or the best
        expansion ``alpha 2^j``); 0 if none.
    halvings : int
        Halvings tried (``j`` of the accepted step, or all of them; 0 after an expansion).
    doublings : int
        Doublings of ``alpha`` that kept the sufficient decrease and lowered ``L_hat`` further.
    objective : float
        ``L_hat(K)``.
    candidate : float
        ``L_hat(K - a G)`` at the accepted (or the last tried) step; NaN where undefined (a gain
        or an adapted gain not stabilizing a model) or not tried.
    slope : float
        ``<G, grad L_hat(K)>``: ``G`` is a descent direction of ``L_hat`` when it is positive.
    """

    step: float
    halvings: int
    objective: float
    candidate: float
    slope: float
    doublings: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {k: to_jsonable(getattr(self, k)) for k in self.__dataclass_fields__}


def identified_descent(
    models: SystemSet, K: ArrayLike, G: ArrayLike, *, eta: float, alpha: float, halvings: int, c: float,
    maximum: float | None = None,
) -> IdentifiedDescent:
    r"""The Armijo line search of a step along ``-G`` on identified models: the first
    ``a = alpha 2^-j`` (``0 <= j <= halvings``) with

    .. math:: \widehat{\mathcal L}(K - a G) \le \widehat{\mathcal L}(K)
              - c\, a \langle G, \nabla \widehat{\mathcal L}(K) \rangle,

    ``L_hat`` the meta-objective (eq. (obj), exact inner gradient on the models,
    :func:`~lqr_meta_analysis.maml.meta_objective`; ``sum_i p_i J_i`` at ``eta = 0``) of the
    models. ``G`` is the model-free estimate: only the test uses the models. When
    ``<G, grad L_hat(K)> <= 0`` no step is tried (``G`` is no descent direction of ``L_hat``).
    With ``maximum``, when ``alpha`` itself passes, ``a`` doubles while ``2 a <= maximum`` (the
    trust region's cap) and ``2 a`` passes and lowers ``L_hat`` further (forward tracking: a
    step rule from the estimate's noise, such as the variance-aware step, is conservative where
    the curvature along ``-G`` is below the ``ell`` it assumed).

    Parameters
    ----------
    models : SystemSet
        The identified models with their fitted costs and noise
        (:func:`~lqr_meta_analysis.learning.ledger.ledger_cost_models`).
    K, G : array_like, shape (k, d)
        The iterate and the direction.
    eta, alpha, c : float
        The inner step, the first step tried, the Armijo constant.
    halvings : int
        The most halvings of ``a``.
    maximum : float, optional
        The largest step of the expansion (None: no expansion).

    Returns
    -------
    IdentifiedDescent
        ``step = 0``: no tried step passes (or ``K`` does not stabilize a model).
    """
    K = as_gain(K, models.k, models.d)
    G = as_matrix(G, "step direction G", shape=(models.k, models.d))
    try:
        f0 = meta_objective(models, K, eta)
        slope = float(np.sum(G * meta_gradient(models, K, eta)))
    except NotStabilizingError:
        return IdentifiedDescent(0.0, 0, math.nan, math.nan, math.nan)
    f, a = math.nan, float(alpha)
    for j in range(int(halvings) + 1 if slope > 0 else 0):
        try:
            f = meta_objective(models, K - a * G, eta)
        except NotStabilizingError:
            f = math.nan
        if f <= f0 - c * a * slope:  # NaN fails
            out = IdentifiedDescent(a, j, f0, f, slope)
            return out if j else _expand(models, K, G, eta, c, maximum, out)
        a *= 0.5
    return IdentifiedDescent(0.0, int(halvings) if slope > 0 else 0, f0, f, slope)


def _expand(
    models: SystemSet, K: NDArray[np.float64], G: NDArray[np.float64], eta: float, c: float,
    maximum: float | None, best: IdentifiedDescent,
) -> IdentifiedDescent:
    """The forward tracking of :func:`identified_descent` from the accepted ``best``."""
    while maximum is not None and 2.0 * best.step <= maximum:
        a = 2.0 * best.step
        try:
            f = meta_objective(models, K - a * G, eta)
        except NotStabilizingError:
            break
        if not (f <= best.objective - c * a * best.slope and f < best.candidate):
            break
        best = replace(best, step=a, candidate=f, doublings=best.doublings + 1)
    return best
