"""Learning: the zeroth-order estimators (Algorithms 1-2), the meta-learner (Algorithm 3) with its
exact reference methods, evaluation on held-out tasks, and the run folder.

======================  ======================================================================
module                  what it holds
======================  ======================================================================
``config``              :class:`TrainConfig`, the validated hyperparameters
``estimators``          :func:`estimate_gradient` (Alg. 1), :func:`estimate_meta_gradient` (Alg. 2)
``hessian_free``        :func:`estimate_meta_gradient_hf`, Hessian-free ZO MAML (not the paper's)
``authors``             the update of the authors' public code
``steps``               :func:`choose_steps` (``steps = "auto"``), the norm test, the trust region
``iterate_check``       :func:`check_iterate`: an iterate certified from the run's data
``trainer``             :func:`train` (Alg. 3), :func:`meta_step`, the stability probe
``diagnostics``         exact diagnostics of an iterate (needs the models)
``evaluate``            :func:`evaluate_adaptation` on held-out tasks
``run_folder``          :class:`RunFolder`: config, history, checkpoints, summary
======================  ======================================================================
"""

from __future__ import annotations

from .authors import estimate_authors_direction as estimate_authors_direction
from .config import METHODS as METHODS, MODEL_FREE_METHODS as MODEL_FREE_METHODS, TrainConfig as TrainConfig
from .diagnostics import (
    EXACT_FIELDS as EXACT_FIELDS,
    ExactDiagnostics as ExactDiagnostics,
    ExactReference as ExactReference,
    exact_diagnostics as exact_diagnostics,
    exact_reference as exact_reference,
)
from .estimators import (
    GradientEstimate as GradientEstimate,
    MetaGradientEstimate as MetaGradientEstimate,
    estimate_gradient as estimate_gradient,
    estimate_meta_gradient as estimate_meta_gradient,
    sample_sphere as sample_sphere,
)
from .evaluate import (
    AdaptationResult as AdaptationResult,
    ExactAdaptation as ExactAdaptation,
    RolloutAdaptation as RolloutAdaptation,
    evaluate_adaptation as evaluate_adaptation,
)
from .hessian_free import estimate_meta_gradient_hf as estimate_meta_gradient_hf
from .iterate_check import (
    DataLedger as DataLedger,
    IterateCheck as IterateCheck,
    check_iterate as check_iterate,
)
from .options import EstimatorOptions as EstimatorOptions
from .run_folder import RunContents as RunContents, RunFolder as RunFolder
from .steps import StepChoice as StepChoice, choose_steps as choose_steps, trust_step as trust_step
from .trainer import (
    HISTORY_FIELDS as HISTORY_FIELDS,
    TrainResult as TrainResult,
    TrainState as TrainState,
    initial_gain as initial_gain,
    iteration_rng as iteration_rng,
    meta_step as meta_step,
    train as train,
)

__all__ = [
    "METHODS",
    "MODEL_FREE_METHODS",
    "TrainConfig",
    "EXACT_FIELDS",
    "ExactDiagnostics",
    "ExactReference",
    "exact_diagnostics",
    "exact_reference",
    "GradientEstimate",
    "MetaGradientEstimate",
    "estimate_gradient",
    "estimate_meta_gradient",
    "estimate_meta_gradient_hf",
    "estimate_authors_direction",
    "sample_sphere",
    "AdaptationResult",
    "ExactAdaptation",
    "RolloutAdaptation",
    "evaluate_adaptation",
    "EstimatorOptions",
    "StepChoice",
    "choose_steps",
    "trust_step",
    "DataLedger",
    "IterateCheck",
    "check_iterate",
    "RunContents",
    "RunFolder",
    "HISTORY_FIELDS",
    "TrainResult",
    "TrainState",
    "initial_gain",
    "iteration_rng",
    "meta_step",
    "train",
]
