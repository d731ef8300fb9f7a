"""Exact, model-based diagnostics of a training iterate (cost ratio, meta-objective, exact meta-gradient).

They need every task's model; a model-free run has none and records only its rollout costs.
:func:`exact_diagnostics` returns an :class:`ExactDiagnostics` value; dicts are made from it
only for JSON (the :data:`EXACT_FIELDS` of a history row, :meth:`ExactDiagnostics.to_row`, and
the ``final`` entry of ``summary.json``, :meth:`ExactDiagnostics.summary`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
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
    "SUMMARY_FIELDS",
    "ExactDiagnostics",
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

#: Keys of the ``initial`` entry of ``summary.json`` (``final`` has them and ``stable``).
SUMMARY_FIELDS = ("cost_ratio", "adapted_cost_ratio", "meta_objective", "exact_grad_norm", "max_rho")

_NAN = math.nan


class _DeprecatedItems:
    """``value[key]`` for the dict these results were before 0.2.0: works one release, with a
    :class:`DeprecationWarning` (use the attributes; ``to_dict()`` for JSON)."""

    def to_dict(self) -> dict[str, Any]:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def __getitem__(self, key: str) -> Any:
        warnings.warn(
            f"{type(self).__name__}[{key!r}]: the result is a dataclass since 0.2.0 (item access is "
            "removed in 0.3.0); use its attributes, or .to_dict() for the JSON dict",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.to_dict()[key]


@dataclass(frozen=True, eq=False)
class ExactDiagnostics(_DeprecatedItems):
    """The exact quantities at a gain ``K`` (:func:`exact_diagnostics`).

    Attributes
    ----------
    max_rho : float
        ``max_i rho(A_i - B_i K)``.
    stable : bool
        ``K`` and every adapted gain ``K - eta grad J_i(K)`` stabilize their systems.
    cost_ratio : float
        ``sum_i p_i (J_i(K) - J_i*) / sum_i p_i J_i*`` (the paper's metric); NaN unless
        ``max_rho < 1``.
    adapted_cost_ratio : float
        The same at the adapted gains (one exact adaptation step); NaN unless ``stable``.
    meta_objective : float
        ``L(K) = sum_i p_i J_i(K - eta grad J_i(K))``; NaN unless ``stable``.
    meta_gradient : ndarray or None
        The exact ``grad L(K)`` (eq. (refinedgrad)); None unless ``stable``.
    fo_gradient : ndarray or None
        First-order MAML (the Hessian term dropped); None unless ``stable``.
    mean_gradient : ndarray or None
        ``sum_i p_i grad J_i(K)`` (no adaptation); None unless ``max_rho < 1``.
    """

    max_rho: float
    stable: bool = False
    cost_ratio: float = _NAN
    adapted_cost_ratio: float = _NAN
    meta_objective: float = _NAN
    meta_gradient: NDArray[np.float64] | None = None
    fo_gradient: NDArray[np.float64] | None = None
    mean_gradient: NDArray[np.float64] | None = None

    @property
    def exact_grad_norm(self) -> float:
        """``||grad L(K)||_F`` (NaN when the meta-gradient is undefined)."""
        G = self.meta_gradient
        return float(np.linalg.norm(G)) if G is not None else _NAN

    def to_dict(self) -> dict[str, Any]:
        """The fields by name, in order (arrays kept); ``to_jsonable`` of it is
        ``TrainResult.final``."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> ExactDiagnostics:
        """Inverse of ``to_jsonable(d.to_dict())`` (``TrainResult.final``): ``null`` numbers
        become NaN, nested lists arrays."""

        def num(key: str) -> float:
            x = doc.get(key)
            return _NAN if x is None else float(x)

        def arr(key: str) -> NDArray[np.float64] | None:
            x = doc.get(key)
            return None if x is None else np.asarray(x, dtype=np.float64)

        return cls(
            max_rho=num("max_rho"),
            stable=bool(doc.get("stable", False)),
            cost_ratio=num("cost_ratio"),
            adapted_cost_ratio=num("adapted_cost_ratio"),
            meta_objective=num("meta_objective"),
            meta_gradient=arr("meta_gradient"),
            fo_gradient=arr("fo_gradient"),
            mean_gradient=arr("mean_gradient"),
        )

    def to_row(self, direction: NDArray[np.float64]) -> dict[str, float]:
        """The :data:`EXACT_FIELDS` of a history row: the cosine is that between the
        ``direction`` used and the exact meta-gradient (NaN where undefined)."""
        Gx = self.meta_gradient
        gnorm = float(np.linalg.norm(direction))
        xnorm = self.exact_grad_norm
        cos = (
            float(np.sum(direction * Gx) / (gnorm * xnorm)) if Gx is not None and gnorm * xnorm > 0 else _NAN
        )
        return {
            "cost_ratio": self.cost_ratio,
            "adapted_cost_ratio": self.adapted_cost_ratio,
            "meta_objective": self.meta_objective,
            "exact_grad_norm": xnorm,
            "cosine": cos,
            "max_rho": self.max_rho,
        }

    def summary(self) -> dict[str, Any]:
        """The ``final`` entry of ``summary.json`` (NaN kept here; it is written as ``null``)."""
        return {
            "cost_ratio": self.cost_ratio,
            "adapted_cost_ratio": self.adapted_cost_ratio,
            "meta_objective": self.meta_objective,
            "max_rho": self.max_rho,
            "stable": self.stable,
            "exact_grad_norm": self.exact_grad_norm,
        }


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
) -> ExactDiagnostics:
    """Exact quantities at ``K`` in two Lyapunov evaluations per system.

    Returns an :class:`ExactDiagnostics`: ``cost_ratio``, ``adapted_cost_ratio``,
    ``meta_objective``, ``meta_gradient`` (exact, eq. (refinedgrad)), ``fo_gradient``
    (first-order MAML), ``mean_gradient`` (``sum_i p_i grad J_i(K)``), ``max_rho``, ``stable``
    (all systems, at ``K`` and at every adapted gain). Values are NaN (gradients None) where a
    gain is not stabilizing.
    """
    w = systems.weights
    rho = max(spectral_radius_of(s.A - s.B @ K) for s in systems)
    unstable = ExactDiagnostics(max_rho=rho)
    if not rho < 1.0:
        return unstable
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
    at_K = replace(unstable, cost_ratio=float(w @ (J - J_star)) / den, mean_gradient=Gmean)
    if not ok:
        return at_K
    return replace(
        at_K,
        stable=True,
        adapted_cost_ratio=float(w @ (Jad - J_star)) / den,
        meta_objective=float(w @ Jad),
        meta_gradient=G,
        fo_gradient=Gfo,
    )
