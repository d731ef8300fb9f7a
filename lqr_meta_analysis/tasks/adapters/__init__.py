"""Adapters: external systems as tasks (:mod:`lqr_meta_analysis.tasks`), one module each.

=====================================  ===========================================================
:func:`.statespace.statespace_task`    a discrete-time python-control ``StateSpace`` (has a model)
:func:`.nonlinear.nonlinear_task`      a python-control ``NonlinearIOSystem`` (RK4, zero-order hold)
:class:`.gym.GymTask`                  a Gymnasium environment or vector environment
:class:`.step.StepFunctionTask`        a plain Python step function, vectorized or not
=====================================  ===========================================================

python-control and gymnasium are imported inside the functions that need them, never by
``import lqr_meta_analysis`` or ``import lqr_meta_analysis.tasks.adapters``.
"""

from __future__ import annotations

from .gym import GymTask as GymTask, set_classic_control_state as set_classic_control_state
from .nonlinear import nonlinear_task as nonlinear_task, rk4_step as rk4_step
from .statespace import statespace_task as statespace_task
from .step import StepFunctionTask as StepFunctionTask

__all__ = [
    "GymTask",
    "StepFunctionTask",
    "nonlinear_task",
    "rk4_step",
    "set_classic_control_state",
    "statespace_task",
]
