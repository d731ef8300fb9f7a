"""Tasks: anything the model-free learner can roll out, and the simulators that roll them out.

======================  ======================================================================
module                  what it holds
======================  ======================================================================
``protocol``            the :class:`Task` protocol, its optional capabilities, ``RolloutCosts``
``task_set``            :class:`TaskSet`, :func:`as_task`, the validated boundary :func:`run_rollouts`
``simulator``           the compiled batched LQR simulator and the exact cost oracles
``loop``                the Python rollout loop of a user's step function
``adapters``            python-control, Gymnasium, step functions, nonlinear models
======================  ======================================================================

``tasks.rollout_costs`` (the validated boundary, renamed :func:`run_rollouts` in 0.2.0 so that
it is not confused with :func:`lqr_meta_analysis.rollout_costs`, the compiled LQR simulator)
still works for one release with a :class:`DeprecationWarning`.
"""

from __future__ import annotations

import warnings
from typing import Any

from .loop import (
    CostFunction as CostFunction,
    StepFunction as StepFunction,
    closed_loop_costs as closed_loop_costs,
    closed_loop_trajectories as closed_loop_trajectories,
    quadratic_cost as quadratic_cost,
)
from .protocol import (
    DIVERGENCE_BOUND as DIVERGENCE_BOUND,
    RolloutCosts as RolloutCosts,
    SupportsCommonNoise as SupportsCommonNoise,
    SupportsTrajectories as SupportsTrajectories,
    Task as Task,
    Trajectories as Trajectories,
    check_gains as check_gains,
    check_horizon as check_horizon,
)
from .task_set import (
    LQRTask as LQRTask,
    TaskSet as TaskSet,
    as_task as as_task,
    as_task_set as as_task_set,
    has_model as has_model,
    run_rollouts as run_rollouts,
    task_model as task_model,
)

__all__ = [
    "DIVERGENCE_BOUND",
    "RolloutCosts",
    "Task",
    "SupportsTrajectories",
    "SupportsCommonNoise",
    "Trajectories",
    "LQRTask",
    "TaskSet",
    "as_task",
    "as_task_set",
    "has_model",
    "task_model",
    "run_rollouts",
    "check_gains",
    "check_horizon",
    "closed_loop_costs",
    "closed_loop_trajectories",
    "quadratic_cost",
    "StepFunction",
    "CostFunction",
]


def __getattr__(name: str) -> Any:
    if name == "rollout_costs":
        warnings.warn(
            "lqr_meta_analysis.tasks.rollout_costs is deprecated since 0.2.0 and will be removed in 0.3.0; "
            "use lqr_meta_analysis.tasks.run_rollouts",
            DeprecationWarning,
            stacklevel=2,
        )
        return run_rollouts
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
