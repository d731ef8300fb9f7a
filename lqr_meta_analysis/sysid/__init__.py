"""System identification: least squares with a high-probability error bound, and the experiment
that excites a set of tasks and identifies each.

``least_squares`` is pure numerics on trajectories (:func:`identify`,
:func:`identification_bound`, the records stored in a systems file); ``experiment`` drives
tasks (:func:`identify_tasks`). The names of ``experiment`` are loaded on first use, so that
:mod:`lqr_meta_analysis.io`, which reads the identification records of a systems file, does not
import the task layer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .least_squares import (
    COST_FIT_RTOL as COST_FIT_RTOL,
    LAMBDA_GRID as LAMBDA_GRID,
    WARN_PVALUE as WARN_PVALUE,
    Identification as Identification,
    IdentificationRecord as IdentificationRecord,
    QuadraticCostFit as QuadraticCostFit,
    ResidualDiagnostics as ResidualDiagnostics,
    fit_quadratic_cost as fit_quadratic_cost,
    identification_bound as identification_bound,
    identification_from_statistics as identification_from_statistics,
    identify as identify,
)

if TYPE_CHECKING:
    from .experiment import IdentifiedSet, excited_trajectories, identify_tasks

__all__ = [
    "COST_FIT_RTOL",
    "IdentifiedSet",
    "excited_trajectories",
    "identify_tasks",
    "LAMBDA_GRID",
    "WARN_PVALUE",
    "Identification",
    "IdentificationRecord",
    "QuadraticCostFit",
    "ResidualDiagnostics",
    "fit_quadratic_cost",
    "identification_bound",
    "identification_from_statistics",
    "identify",
]


_EXPERIMENT = frozenset(("IdentifiedSet", "excited_trajectories", "identify_tasks"))


def __getattr__(name: str) -> Any:
    if name in _EXPERIMENT:
        from . import experiment

        return getattr(experiment, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
