"""Diagnostics without a model: the cost ratio ``J_i(K) / J_i*`` on an identified model, with
bounds over its whole ellipsoid (robust guaranteed-cost and Riccati dissipation inequalities with
the S-procedure, :func:`~lqr_meta_analysis.certify.ellipsoid.robust_cost_scale`).

Not in the paper (its cost ratio, Section V, needs the true models).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .._core.validation import as_gain
from .._core.values import to_jsonable
from ..errors import NotStabilizableError, NotStabilizingError
from ..lqr import evaluate, optimal_gain
from ..systems import LQRSystem

__all__ = ["CostRatio", "identified_cost_ratio"]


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

