"""Exact, model-based diagnostics of a training iterate (cost ratio, meta-objective, exact meta-gradient).

They need every task's model; a model-free run has none and records only its rollout costs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._core.linalg import spectral_radius_of
from ..errors import NotStabilizingError
from ..lqr import _hvp, evaluate
from ..maml import optimal_costs
from ..systems import SystemSet
from ..tasks.task_set import TaskSet

__all__ = [
    "EXACT_FIELDS",
    "ExactReference",
    "exact_reference",
    "exact_diagnostics",
]

#: The exact diagnostics of a row: present only when every task has a model (and
#: ``record_exact``), absent otherwise.
EXACT_FIELDS = (
    "cost_ratio",  # sum p_i (J_i(K_n) - J_i*) / sum p_i J_i*  (paper's metric)
    "adapted_cost_ratio",  # same at K_n - eta grad J_i(K_n) (one exact adaptation step)
    "meta_objective",  # L(K_n) = sum p_i J_i(K_n - eta grad J_i(K_n))
    "exact_grad_norm",  # ||grad L(K_n)|| (exact)
    "cosine",  # cos(direction, exact grad L)
    "max_rho",  # max_i rho(A_i - B_i K_n)
)


@dataclass(frozen=True, eq=False)
class ExactReference:
    """The models of a task set and their optimal costs ``J_i*``: what the exact diagnostics need."""

    systems: SystemSet
    J_star: NDArray[np.float64]


def exact_reference(tasks: TaskSet) -> ExactReference | None:
    """The :class:`ExactReference` of ``tasks``, or None if some task has no model.

    Paper: the optimal costs ``J_i(K^{i*})`` of the cost ratio of Section VI (Fig. 1).
    """
    models = tasks.models()
    return None if models is None else ExactReference(models, optimal_costs(models))


def exact_diagnostics(
    systems: SystemSet, K: NDArray[np.float64], eta: float, J_star: NDArray[np.float64]
) -> dict[str, Any]:
    """Exact quantities at ``K`` in two Lyapunov evaluations per system.

    Returns a dict with ``cost_ratio``, ``adapted_cost_ratio``, ``meta_objective``,
    ``meta_gradient`` (exact, eq. (refinedgrad)), ``fo_gradient`` (first-order MAML),
    ``mean_gradient`` (``sum_i p_i grad J_i(K)``), ``max_rho``, ``stable`` (all systems, at
    ``K`` and at every adapted gain). Values are NaN where a gain is not stabilizing.
    """
    w = systems.weights
    rho = max(spectral_radius_of(s.A - s.B @ K) for s in systems)
    nan = float("nan")
    out: dict[str, Any] = {
        "max_rho": rho,
        "stable": False,
        "cost_ratio": nan,
        "adapted_cost_ratio": nan,
        "meta_objective": nan,
        "meta_gradient": None,
        "fo_gradient": None,
        "mean_gradient": None,
    }
    if not rho < 1.0:
        return out
    J = np.empty(len(systems))
    Jad = np.empty(len(systems))
    G = np.zeros_like(K)
    Gfo = np.zeros_like(K)
    Gmean = np.zeros_like(K)
    ok = True
    for i, (s, p) in enumerate(zip(systems, w, strict=True)):
        cl = evaluate(s, K)
        J[i] = cl.cost
        Gmean += p * cl.gradient
        try:
            cla = evaluate(s, K - eta * cl.gradient)
        except NotStabilizingError:
            ok = False
            continue
        Jad[i] = cla.cost
        g = cla.gradient
        Gfo += p * g
        G += p * (g - eta * _hvp(cl, g) if eta > 0 else g)
    den = float(w @ J_star)
    out["cost_ratio"] = float(w @ (J - J_star)) / den
    out["mean_gradient"] = Gmean
    if ok:
        out.update(
            stable=True,
            adapted_cost_ratio=float(w @ (Jad - J_star)) / den,
            meta_objective=float(w @ Jad),
            meta_gradient=G,
            fo_gradient=Gfo,
        )
    return out


def _exact_row(diag: dict[str, Any], G: NDArray[np.float64]) -> dict[str, Any]:
    """The :data:`EXACT_FIELDS` of a row from the diagnostics and the direction used."""
    Gx = diag["meta_gradient"]
    gnorm = float(np.linalg.norm(G))
    xnorm = float(np.linalg.norm(Gx)) if Gx is not None else float("nan")
    cos = float(np.sum(G * Gx) / (gnorm * xnorm)) if Gx is not None and gnorm * xnorm > 0 else float("nan")
    return {
        "cost_ratio": diag["cost_ratio"],
        "adapted_cost_ratio": diag["adapted_cost_ratio"],
        "meta_objective": diag["meta_objective"],
        "exact_grad_norm": xnorm,
        "cosine": cos,
        "max_rho": diag["max_rho"],
    }
