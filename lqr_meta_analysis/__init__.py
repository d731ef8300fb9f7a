"""lqr_meta_analysis: zeroth-order MAML for ergodic LQR, with exact references and certificates.

Reference: Y. Pan and Q. Zhu, "Model-Agnostic Zeroth-Order Policy Optimization for
Meta-Learning of Ergodic Linear Quadratic Regulators".

Importing the package loads numpy and scipy only; certificates (cvxpy) live in
:mod:`lqr_meta_analysis.certify` and plots in :mod:`lqr_meta_analysis.report`.

The folders say the role, and each imports only from its own layer or below:

======================================  ===============================================================
layer (bottom to top)                   modules
======================================  ===============================================================
plumbing                                ``errors``, ``_core/`` (atomic files, JSON values, validation)
model maths                             ``systems``, ``lqr``, ``maml``, ``generate``, ``io``,
                                        ``provenance``, ``sysid.least_squares``, ``examples``
tasks                                   ``tasks/`` (protocol, simulator, Python loop, ``adapters/``)
learning, identification, certificates  ``learning/``, ``sysid.experiment``, ``certify/``
orchestration and output                ``sweep``, ``report/``, ``cli/``
======================================  ===============================================================
"""

from __future__ import annotations

from . import _deprecated, errors as errors, examples as examples, tasks as tasks
from ._core import display as _display
from .errors import (
    DefinitenessError as DefinitenessError,
    FileFormatError as FileFormatError,
    NonFiniteError as NonFiniteError,
    NotStabilizableError as NotStabilizableError,
    NotStabilizingError as NotStabilizingError,
    ShapeError as ShapeError,
    SymmetryError as SymmetryError,
    TaskError as TaskError,
    ValidationError as ValidationError,
)
from .generate import perturbed_family as perturbed_family, similar_systems as similar_systems
from .io import (
    from_statespace as from_statespace,
    load_gain as load_gain,
    load_systems as load_systems,
    save_gain as save_gain,
    save_systems as save_systems,
    to_statespace as to_statespace,
)
from .learning.estimators import (
    estimate_gradient as estimate_gradient,
    estimate_meta_gradient as estimate_meta_gradient,
    sample_sphere as sample_sphere,
)
from .learning.evaluate import evaluate_adaptation as evaluate_adaptation
from .learning.trainer import TrainConfig as TrainConfig, train as train
from .lqr import (
    ClosedLoop as ClosedLoop,
    cost as cost,
    evaluate as evaluate,
    expected_rollout_cost as expected_rollout_cost,
    gradient as gradient,
    hessian as hessian,
    hessian_norm as hessian_norm,
    hessian_vector_product as hessian_vector_product,
    is_stabilizing as is_stabilizing,
    lyapunov as lyapunov,
    optimal_cost as optimal_cost,
    optimal_gain as optimal_gain,
    spectral_radius as spectral_radius,
)
from .maml import (
    adapted_gain as adapted_gain,
    average_cost_ratio as average_cost_ratio,
    meta_gradient as meta_gradient,
    meta_objective as meta_objective,
    optimal_costs as optimal_costs,
)
from .systems import LQRSystem as LQRSystem, SystemSet as SystemSet
from .tasks.protocol import Task as Task
from .tasks.simulator import rollout_costs as rollout_costs
from .tasks.task_set import TaskSet as TaskSet, as_task as as_task, as_task_set as as_task_set

__version__ = "0.2.0"


def _load_notebook_renderers() -> None:
    """Register the report layer's notebook renderers (jinja2; imported on first display only)."""
    from .report import _notebook  # noqa: F401


_display.add_loader(_load_notebook_renderers)
_deprecated.install()

__all__ = [
    "DefinitenessError",
    "FileFormatError",
    "NonFiniteError",
    "NotStabilizableError",
    "NotStabilizingError",
    "ShapeError",
    "SymmetryError",
    "TaskError",
    "ValidationError",
    "ClosedLoop",
    "TrainConfig",
    "estimate_gradient",
    "estimate_meta_gradient",
    "evaluate_adaptation",
    "rollout_costs",
    "sample_sphere",
    "train",
    "LQRSystem",
    "SystemSet",
    "Task",
    "TaskSet",
    "as_task",
    "as_task_set",
    "tasks",
    "adapted_gain",
    "average_cost_ratio",
    "cost",
    "errors",
    "examples",
    "from_statespace",
    "load_gain",
    "load_systems",
    "perturbed_family",
    "save_gain",
    "save_systems",
    "similar_systems",
    "to_statespace",
    "evaluate",
    "expected_rollout_cost",
    "gradient",
    "hessian",
    "hessian_norm",
    "hessian_vector_product",
    "is_stabilizing",
    "lyapunov",
    "meta_gradient",
    "meta_objective",
    "optimal_cost",
    "optimal_costs",
    "optimal_gain",
    "spectral_radius",
]
