"""The meta-learner, Algorithm 3 of the paper, with exact reference trainers beside it.

Algorithm 3 iterates ``K_{n+1} = K_n - alpha grad_hat L(K_n)`` with the Algorithm 2 estimate.
The paper prints the loop condition as ``while ||grad_hat L(K)|| <= epsilon``, which would stop
at once (or never start) for any sensible ``epsilon``; we implement the evident intent,
**``while ||grad_hat L(K_n)|| > epsilon``** (and at most ``iterations`` iterations); for an
estimate that reports its variance, ``while ||grad_hat L(K_n)|| + sqrt(tr Var) > epsilon``
(a noise-dominated estimate of small norm does not stop the run).

The tasks are any sequence of :mod:`~lqr_meta_analysis.tasks` (``LQRSystem``, a python-control
model, a Gymnasium environment, a step function: :mod:`lqr_meta_analysis.tasks.adapters`).

Methods (``TrainConfig.method``), all on one interface:

``zo``
    Algorithm 2, one-point, model-free (only rollouts decide the iterates);
``zo2``
    Algorithm 2 with the two-point (antithetic) estimators;
``maml``
    exact meta-gradient :func:`~lqr_meta_analysis.maml.meta_gradient`;
``fomaml``
    exact first-order MAML (Hessian term dropped);
``baseline``
    exact gradient descent on ``sum_i p_i J_i(K)`` (no adaptation);
``authors``
    the update of the authors' public code (clipped perturbed-point ZO gradients of two sampled
    systems, :func:`~lqr_meta_analysis.learning.authors.estimate_authors_direction`).

The exact methods need every task's model (:func:`~lqr_meta_analysis.tasks.task_model`).

Structure: :func:`meta_step` is one iteration, a pure function of the state, the tasks and the
iteration's generator, returning the next :class:`TrainState` and the history row;
:func:`train` loops it and hands rows and states to a
:class:`~lqr_meta_analysis.learning.run_folder.RunFolder` (files, checkpoints, progress).

Reliability: before accepting ``K_{n+1}`` the ZO methods run a *model-free* stability probe
(:func:`probe_stability`: rollouts only), which flags a task whose rollouts diverge or grow,
or (``cost_jump_factor``) whose mean probe cost jumps against the current iterate's, as a
nonlinear task's bounded cost does when its loop fails. If it flags a task, ``on_divergence="backtrack"``
halves the step (up to ``max_backtracks`` times, then stops) and ``"stop"`` stops at once; the
reason is in :attr:`TrainResult.stop_reason` / ``message``. With ``adapted_probe`` (and
``eta > 0``) a candidate must also keep every task's estimated adapted gain stabilizing
(:func:`probe_adapted`): ``L`` is defined only there. The exact methods check
``rho(A_i - B_i K) < 1`` (they are model-based anyway).

Descent (exact methods): a stabilizing candidate ``K_+ = K_n - a G`` is accepted only with
sufficient decrease of the exact objective ``f`` the method descends, the Armijo condition
``f(K_+) <= f(K_n) - c a <G, grad f(K_n)>`` with ``c =`` :data:`ARMIJO_C`; otherwise ``a`` is
halved (the same ``max_backtracks`` halvings as for stability, whatever ``on_divergence``).
``f`` is ``L`` (:func:`~lqr_meta_analysis.maml.meta_objective`, undefined, i.e. failing, when an
adapted gain is not stabilizing) for ``maml`` and ``fomaml``, and ``sum_i p_i J_i`` for
``baseline`` (tested on its affine image, the cost ratio, with ``grad f / sum_i p_i J_i*``:
the same condition, in the numbers of the history). The ``fomaml`` direction is not ``grad L``:
where ``<G, grad L(K_n)> <= 0`` it is no descent direction and the run stops at once. A run in
which no tried step passes stops with ``"no_descent"`` and keeps ``K_n``: no ascent step is
ever taken, so an exact run never ends above its initial objective. With full steps that
pass, the iterates are those of plain gradient descent. The ZO methods have no exact objective
and keep the probe rule above; :attr:`TrainResult.objective` (and the message) says when a run
ends with its objective above the initial one (exact diagnostics needed to know it).

Descent (ZO methods, ``iterate_check = "data"``): the data of the run's checks identify every
task (:func:`~lqr_meta_analysis.learning.ledger.ledger_cost_models`: least-squares ``A, B``,
the fitted stage cost, the residual covariance), and before any candidate is rolled out the
step along the estimate ``G`` must pass the Armijo test on ``L_hat``, the objective ``L`` of
those models (:func:`~lqr_meta_analysis.learning.cost_ratio.identified_descent`: halving from
the first ``a``, or, when that passes and the trust region gives a cap, doubling up to the cap
while ``L_hat`` keeps falling). The estimate still chooses the direction; the models only
accept, shorten or lengthen the step. Where no tried step passes (``G`` ascends ``L_hat``, or
every step raises it) the iteration takes a zero step, ``K_{n+1} = K_n``, without rollouts or
a check (the next iteration draws a new estimate). The data check then certifies the
candidate (halving it otherwise, as above). Without identified costs for every task (a stage
cost that is not quadratic) the test does not run. The rows record ``L_hat`` at ``K_n`` and at
``K_{n+1}`` (:data:`DATA_FIELDS`).

Sample size (``adaptive_samples``, methods ``zo``, ``zo2``, ``zo_hf``): the number of outer
samples ``D_n`` of iteration ``n`` is part of the state. After the estimate of iteration ``n``
the norm test of Byrd, Chin, Nocedal, Wu (2012, eq. (3.9)) is checked with the estimate's own
variance, ``tr Var(g_hat_n) <= theta^2 ||g_hat_n||^2``, and ``D_{n+1}`` is the size eq. (3.12)
asks for, never below ``D_n``, in whole direction sets, capped
(:func:`~lqr_meta_analysis.learning.steps.grow_sample_size`); the row records ``D_n``, the
test's ratio and ``D_{n+1}`` (:data:`SAMPLE_FIELDS`), and its ``rollouts`` the queries at
``D_n``. A resumed run takes ``D`` from the last row before its checkpoint.

History: see :data:`HISTORY_FIELDS`. The exact diagnostics (:data:`EXACT_FIELDS`, never used
by the ZO iterates) are recorded when every task has a model and ``record_exact`` is on; for
model-free tasks (or ``record_exact = false``) those keys are absent from the rows, not filled in.

Reproducibility: iteration ``n`` draws from ``SeedSequence(seed, spawn_key=(n,))`` only, so a
run resumed from a checkpoint reaches the same ``K`` bit for bit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.display import NotebookDisplay
from .._core.linalg import spectral_radius_of
from .._core.validation import as_gain
from .._core.values import to_jsonable
from ..errors import NotStabilizingError, ValidationError
from ..systems import LQRSystem, SystemSet
from ..tasks.parallel import RolloutPool, distribute
from ..tasks.protocol import SupportsTrajectories, Task
from ..tasks.task_set import TaskSet, as_task_set, run_rollouts, task_model
from .authors import estimate_authors_direction
from .config import MODEL_FREE_METHODS, TrainConfig
from .cost_ratio import IdentifiedDescent, identified_descent
from .diagnostics import (
    EXACT_FIELDS,
    SUMMARY_FIELDS,
    ExactDiagnostics,
    ExactReference,
    exact_diagnostics,
    exact_reference,
)
from .estimators import estimate_gradient, estimate_meta_gradient
from .hessian_free import estimate_meta_gradient_hf
from .iterate_check import (
    DataLedger,
    IterateCheck,
    certify_final_gain,
    check_iterate,
    commit,
    ledger_models,
)
from .ledger import ledger_cost_models
from .run_folder import CHECKPOINT_FORMAT, SUMMARY_FORMAT, RunFolder
from .stability import CHECK_KEY, StabilityRecord, check_final_gain
from .steps import apply_choice, choose_steps, grow_sample_size, trust_step

__all__ = [
    "HISTORY_FIELDS",
    "CHECKPOINT_FORMAT",
    "SUMMARY_FORMAT",
    "TrainResult",
    "TrainState",
    "StabilityProbe",
    "initial_gain",
    "probe_stability",
    "meta_step",
    "iteration_rng",
    "ARMIJO_C",
    "DATA_FIELDS",
    "SAMPLE_FIELDS",
    "train",
    "run_summary",
]


#: Keys of each history row (one per iteration, describing the iterate ``K_n`` and the step).
HISTORY_FIELDS = (
    "iteration",  # n
    *EXACT_FIELDS,
    "grad_norm",  # ||direction used|| (estimated for zo/zo2)
    "step_size",  # alpha actually used (after backtracking), 0 if no step
    "backtracks",
    "rollouts",  # rollouts this iteration (estimator + probes)
    "diverged",  # diverged rollouts inside the estimator
    "seconds",  # wall time of the iteration (estimate + probe + step), diagnostics excluded
    "diagnostic_seconds",  # wall time of the exact diagnostics of the row (0 without them)
)

#: Keys added to a row by ``iterate_check = "data"`` (model-free methods), about the accepted
#: ``K_{n+1}``: the status of its data check (``"certified"``, or ``"not_certified"`` when it
#: was accepted on the growing probe for tasks without trajectories) and its confidence
#: ``1 - delta_n``; the mean over the tasks of ``J_i(K_{n+1}) / J_i*`` on the identified models
#: and its lower and upper bounds over their error ellipsoids (None where not computed); the
#: mean stage cost of the check's excited rollouts (``probe_cost``). ``trust_step`` (the step
#: cap of the trust region) is added when ``trust_region > 0`` and models are known. The
#: descent test on the ledger's models (module docstring) adds ``identified_objective``
#: (``L_hat(K_n)``) and ``identified_objective_next`` (``L_hat`` at the step taken, the same
#: models; NaN where undefined) to the rows where it ran.
DATA_FIELDS = (
    "certificate",
    "certificate_confidence",
    "identified_ratio",
    "identified_ratio_lower",
    "identified_ratio_upper",
    "probe_cost",
    "identified_objective",
    "identified_objective_next",
)

#: Keys added to a row by ``adaptive_samples``: ``D_n``, the ratio of the norm test
#: ``tr Var(g_hat_n) / (theta^2 ||g_hat_n||^2)`` (``<= 1``: it passes; None without a variance)
#: and ``D_{n+1}`` (module docstring).
SAMPLE_FIELDS = ("meta_samples", "norm_test_ratio", "next_meta_samples")

#: The constant ``c`` of the Armijo sufficient-decrease test of the exact methods
#: (module docstring): a step ``a`` along ``-G`` is accepted when
#: ``f(K - a G) <= f(K) - ARMIJO_C * a * <G, grad f(K)>``.
ARMIJO_C = 1e-4

#: Stream of the model-free check of the initial gain (iterations use keys (n,), n < 2**32).
_INITIAL_PROBE_KEY = 2**32


#: Stream of the data check of ``K0`` (``iterate_check = "data"``, check 0 of the run).
_LEDGER_KEY = 2**32 + 3
#: Stream of the probe of ``steps = "auto"`` (:func:`~lqr_meta_analysis.learning.steps.choose_steps`).
_STEPS_KEY = 2**32 + 2


def _key_rng(seed: int, key: int) -> np.random.Generator:
    """The stream ``SeedSequence(seed, spawn_key=(key,))`` of a stage outside the iterations."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(key,)))


def _probe_rng(seed: int) -> np.random.Generator:
    return _key_rng(seed, _INITIAL_PROBE_KEY)


def initial_gain(
    systems: TaskSet | SystemSet | Sequence[Task | LQRSystem],
    K0: ArrayLike | None = None,
    *,
    config: TrainConfig | None = None,
) -> NDArray[np.float64]:
    """``K0`` if given, else ``0``, checked to stabilize every task.

    With every task's model the check is exact (``rho(A_i - B_i K0) < 1``; without ``K0``
    every ``A_i`` must be stable). For model-free tasks it is :func:`probe_stability` with the
    probe settings of ``config`` and the stream ``SeedSequence(seed, spawn_key=(2**32,))``.

    Paper: the initial ``K_0`` of Algorithm 3, which must lie in the common stable set (Assumption 1).

    Raises
    ------
    NotStabilizingError
        If the gain is not stabilizing for some task (the message says to pass a gain or run
        ``lqr-meta check``).
    """
    T = as_task_set(systems)
    models = T.models()
    if models is None:
        cfg = config if config is not None else TrainConfig()
        K = as_gain(K0, T.k, T.d) if K0 is not None else np.zeros((T.k, T.d))
        pr = probe_stability(
            T,
            K,
            rollouts=cfg.probe_rollouts,
            horizon=cfg.probe_horizon,
            growth_factor=cfg.growth_factor,
            divergence_bound=cfg.divergence_bound,
            rng=_probe_rng(cfg.seed),
        )
        if not pr.stable:
            which = "the initial gain" if K0 is not None else "K = 0"
            raise NotStabilizingError(
                f"task {pr.flagged[0]!r}: {which} is not stabilizing (detected from rollouts: "
                f"growth {pr.growth[T.names.index(pr.flagged[0])]:.3g}, diverged "
                f"{pr.diverged[T.names.index(pr.flagged[0])]} of {cfg.probe_rollouts}); pass a stabilizing "
                "initial gain (K0 / --gain FILE)",
                system=pr.flagged[0],
            )
        return K
    S = models
    if K0 is not None:
        K = as_gain(K0, S.k, S.d)
        for s in S:
            rho = spectral_radius_of(s.A - s.B @ K)
            if not rho < 1.0:
                raise NotStabilizingError(
                    f"system {s.label!r}: the initial gain is not stabilizing, "
                    f"rho(A - B K0) = {rho:.6g} >= 1",
                    system=s.name,
                    rho=rho,
                )
        return K
    for s in S:
        rho = spectral_radius_of(s.A)
        if not rho < 1.0:
            raise NotStabilizingError(
                f"system {s.label!r} is open-loop unstable (rho(A) = {rho:.6g}), so K = 0 is not a "
                "feasible start: pass an initial gain (K0 / --gain FILE) or run `lqr-meta check` "
                "to find a common stabilizer",
                system=s.name,
                rho=rho,
            )
    return np.zeros((S.k, S.d))


@dataclass(frozen=True, eq=False)
class StabilityProbe:
    """Result of :func:`probe_stability`: ``stable`` and, per task, the evidence."""

    stable: bool
    flagged: tuple[str, ...]
    growth: tuple[float, ...]
    diverged: tuple[int, ...]
    rollouts: int
    mean_cost: tuple[float, ...] = ()


def probe_stability(
    systems: TaskSet | SystemSet | Sequence[Task | LQRSystem],
    K: NDArray[np.float64],
    *,
    rollouts: int = 16,
    horizon: int = 200,
    growth_factor: float = 10.0,
    divergence_bound: float = 1e12,
    rng: np.random.Generator | int | None = None,
) -> StabilityProbe:
    """Model-free stability check of ``K`` on every task from rollouts alone.

    A task is flagged when a rollout diverged (stage cost above ``divergence_bound``) or the
    mean stage cost over the second half of the rollouts exceeds ``growth_factor`` times the
    mean over the first half (geometric growth). For a stable closed loop the ratio tends to
    ``<= Tr(Q_K Sigma_K) / Tr(Q_K Sigma_transient)``, close to 1 once mixed; an unstable one
    with ``rho > 1`` grows like ``rho^horizon``. A barely unstable gain
    (``rho^horizon < growth_factor``) is not detectable from rollouts of this length.

    Paper: keeps the iterates of Algorithm 3 in the common stable set of Assumption 1 (the probe itself
    is not in the paper).
    """
    rng = np.random.default_rng(rng)
    T = as_task_set(systems)
    flagged, growth, ndiv, mean = [], [], [], []
    half = horizon // 2
    for task, child in zip(T, rng.spawn(len(T)), strict=True):
        out = run_rollouts(
            task,
            np.broadcast_to(K, (rollouts,) + K.shape),
            horizon=horizon,
            rng=child,
            divergence_bound=divergence_bound,
        )
        nd = out.n_diverged
        if nd:
            g = float("inf")
        else:
            second = out.late_costs * (horizon - half)
            first = out.costs * horizon - second
            g = float(np.mean(second) / (horizon - half) / max(float(np.mean(first) / half), 1e-300))
        growth.append(g)
        ndiv.append(nd)
        mean.append(float(np.mean(out.costs)) if not nd else float("inf"))
        if nd or not g <= growth_factor:
            flagged.append(task.name)
    return StabilityProbe(not flagged, tuple(flagged), tuple(growth), tuple(ndiv), rollouts * len(T),
                          tuple(mean))


def probe_adapted(
    tasks: TaskSet,
    K: NDArray[np.float64],
    cfg: TrainConfig,
    rng: np.random.Generator,
    *,
    inner_factor: int = 4,
) -> tuple[list[str], int]:
    """``adapted_probe``: the tasks whose adapted gain, with a low-variance inner estimate, fails
    the stability probe, and the rollouts spent.

    The meta-objective ``L(K) = sum_i p_i J_i(K - eta grad J_i(K))`` (eq. (obj)) is defined only
    where every adapted gain is stabilizing, a subset of the common stable set that shrinks as
    ``eta`` grows. A step can stay stabilizing for every task and still leave it; the probe of
    ``K`` alone cannot see that, and the estimator's inner rollouts there blow up (the estimate
    of the next iteration is then noise of norm ``1e9`` and more).

    What it tests: whether ``L`` is defined at ``K``, through each task's adapted gain
    ``K - eta g_bar_i``, ``g_bar_i`` an inner estimate
    (:func:`~lqr_meta_analysis.learning.estimators.estimate_gradient`, the run's estimator options)
    with ``inner_factor`` times ``num_inner_samples`` directions: its variance is
    ``1 / inner_factor`` of one inner estimate of the method, so a noisy estimate that happens to
    fail does not refuse a ``K`` where the adapted gains stabilize. Then :func:`probe_stability`
    at ``K - eta g_bar_i``; a diverged inner query (``K`` within ``radius`` of the task's
    stability boundary) flags the task too. It is not the exact adapted gain: ``g_bar_i`` keeps
    the smoothing bias of radius ``radius`` and ``1 / sqrt(inner_factor)`` of the noise, and the
    probe misses an instability too slow to show within ``probe_horizon`` steps. Measured on
    paper-2x2 at half the exact eta limit (``zo_hf``, 32 directions, ``r = 0.036``, 10 streams
    per point, on the ray ``K0 + t grad L``): where the exact adapted gains have ``rho <= 0.73``,
    one inner estimate flags 6/10, ``inner_factor = 4`` 1/10; where one has ``rho = 1.34``,
    8/10 and 7/10.
    """
    flagged, spent = [], 0
    options = cfg.estimator_options()
    options = replace(options, num_inner_samples=inner_factor * options.num_inner_samples)
    for task, (r_g, r_p) in zip(tasks, (s.spawn(2) for s in rng.spawn(len(tasks))), strict=True):
        est = estimate_gradient(task, K, options=options, rng=r_g)
        pr = probe_stability([task], K - cfg.eta * est.gradient, rollouts=cfg.probe_rollouts,
                             horizon=cfg.probe_horizon, growth_factor=cfg.growth_factor,
                             divergence_bound=cfg.divergence_bound, rng=r_p)
        spent += est.rollouts + pr.rollouts
        if est.diverged or not pr.stable:
            flagged.append(f"{task.name} (adapted gain)")
    return flagged, spent


@dataclass(frozen=True, eq=False, repr=False)
class TrainResult(NotebookDisplay):
    """Result of :func:`train`.

    Attributes
    ----------
    K : ndarray, shape (k, d)
        The final iterate.
    history : list of dict
        One row per iteration with the keys :data:`HISTORY_FIELDS` (without
        :data:`EXACT_FIELDS` for model-free tasks).
    stop_reason : str
        ``"max_iterations"``, ``"converged"`` (gradient norm <= tolerance), ``"diverged"`` or
        ``"no_descent"`` (exact methods: no tried step passed the Armijo test, or the
        ``fomaml`` direction is not a descent direction of ``L``; ``K`` is the last iterate).
    message : str
        Ends with a warning when the final objective is above the initial one (``objective``).
    iterations : int
        Number of completed iterations (including resumed ones).
    final : dict
        Exact diagnostics at the final ``K`` (JSON-able); empty for model-free tasks.
    objective : dict
        The exact objective of the method at ``K_0`` and at the final ``K``: ``name`` (the
        history key: ``"meta_objective"``, ``L``, or ``"cost_ratio"`` for ``baseline``, the
        cost ratio being an affine image of ``sum_i p_i J_i``), ``initial``, ``final`` (NaN
        where undefined) and ``worse_than_initial`` (``final > initial``, or final undefined;
        None when the initial value is unknown: a resumed run without ``record_exact``).
        Empty for model-free tasks (no exact objective to compare).
    stability : dict
        :class:`~lqr_meta_analysis.learning.stability.StabilityRecord` of the final ``K``
        (JSON-able): exact with models; without them certified or refuted from data, or "not
        certified" with the probe it passed (``TrainConfig.final_check``).
    steps : dict
        What ``steps = "auto"`` chose and why
        (:meth:`~lqr_meta_analysis.learning.steps.StepChoice.to_dict`); empty otherwise.
    """

    K: NDArray[np.float64]
    history: list[dict[str, Any]]
    stop_reason: str
    message: str
    iterations: int
    final: dict[str, Any] = field(default_factory=dict)
    objective: dict[str, Any] = field(default_factory=dict)
    stability: dict[str, Any] = field(default_factory=dict)
    steps: dict[str, Any] = field(default_factory=dict)

    def __repr__(self) -> str:
        first = self.history[0].get("cost_ratio") if self.history else None
        last = self.final.get("cost_ratio")
        ratio = " -> ".join("None" if x is None else f"{x:.6g}" for x in (first, last))
        worse = ", worse than K0" if self.objective.get("worse_than_initial") else ""
        return (
            f"TrainResult(stop_reason={self.stop_reason!r}, iterations={self.iterations}, "
            f"cost_ratio {ratio}{worse}, K shape {tuple(np.shape(self.K))})"
        )


@dataclass(frozen=True, eq=False)
class TrainState:
    """What one :func:`meta_step` takes and returns.

    Attributes
    ----------
    K : ndarray, shape (k, d)
        The iterate ``K_n``.
    iteration : int
        ``n``, the number of accepted steps so far.
    stop_reason : str or None
        None while the run goes on; ``"converged"``, ``"diverged"``, ``"no_descent"`` or
        ``"not_certified"`` once a step stops it (``train`` adds ``"max_iterations"``).
    message : str
    ledger : DataLedger or None
        ``iterate_check = "data"``: the data of every check of the run so far
        (:class:`~lqr_meta_analysis.learning.iterate_check.DataLedger`, checkpointed).
    num_meta_samples : int or None
        ``adaptive_samples``: ``D_n``, the outer samples of the next estimate (None: the
        config's ``num_meta_samples``, ``D_0``).
    """

    K: NDArray[np.float64]
    iteration: int = 0
    stop_reason: str | None = None
    message: str = ""
    ledger: DataLedger | None = None
    num_meta_samples: int | None = None


def iteration_rng(seed: int, n: int) -> np.random.Generator:
    """The generator of iteration ``n``: ``SeedSequence(seed, spawn_key=(n,))`` (resumable).

    Not in the paper: the random stream of iteration ``n`` of Algorithm 3.
    """
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(n,)))


def _variance_scale(cfg: TrainConfig, gnorm: float, variance: float) -> float | None:
    """``variance_step``: the factor ``(||g_hat||^2 - V)_+ / ||g_hat||^2`` of the step (None when
    off or ``V`` is unknown)."""
    if not (cfg.variance_step and cfg.method in MODEL_FREE_METHODS and math.isfinite(variance)):
        return None
    return max(gnorm**2 - variance, 0.0) / gnorm**2


def _standard_error(trace_variance: float) -> float:
    """``sqrt(tr Var g_hat)``, 0 when unknown (exact methods): the ``while ||grad L(K_n)|| > epsilon``
    of Algorithm 3 on an estimate stops only when ``||g_hat|| + sqrt(tr Var)`` is at most
    ``epsilon`` (``E ||g_hat - g||^2 = tr Var``): a noise-dominated estimate of small norm says
    nothing about ``||g||``."""
    return math.sqrt(trace_variance) if math.isfinite(trace_variance) and trace_variance > 0 else 0.0


def _data_fields(check: IterateCheck) -> dict[str, Any]:
    """The :data:`DATA_FIELDS` of a history row from the data check of the accepted ``K_{n+1}``."""
    ratios = [r for r in check.cost_ratio if r is not None]

    def mean(name: str) -> float | None:
        values = [float(getattr(r, name)) for r in ratios]
        return float(np.mean(values)) if len(ratios) == len(check.cost_ratio) and values else None

    costs = [c for c in check.mean_cost if math.isfinite(c)]
    return {
        "certificate": check.status,
        "certificate_confidence": check.confidence,
        "identified_ratio": mean("ratio"),
        "identified_ratio_lower": mean("lower"),
        "identified_ratio_upper": mean("upper"),
        "probe_cost": float(np.mean(costs)) if costs else None,
    }


@dataclass(frozen=True, eq=False)
class _Direction:
    """The update direction of one iteration (:func:`_direction`).

    Attributes
    ----------
    gradient : ndarray, shape (k, d)
        ``grad_hat L(K_n)`` of Algorithm 3 (or the exact direction of a reference method).
    rollouts, diverged : int
        Cost queries of the estimate and those that diverged (0 for the exact methods).
    usable : bool
        False if every sample diverged (ZO) or an adapted gain is not stabilizing (exact).
    trace_variance : float
        ``tr Var`` of the estimate from its own samples (NaN: not known, or exact).
    per_sample_trace_variance : float
        ``tr Var`` of one of its samples (NaN: not known, or exact).
    """

    gradient: NDArray[np.float64]
    rollouts: int
    diverged: int
    usable: bool
    trace_variance: float = float("nan")
    per_sample_trace_variance: float = float("nan")


def _direction(
    tasks: TaskSet,
    K: NDArray[np.float64],
    cfg: TrainConfig,
    rng: np.random.Generator,
    diag: ExactDiagnostics | None,
) -> _Direction:
    """The update direction of ``cfg.method`` at ``K``: Algorithm 2 for ``zo``/``zo2`` with
    :meth:`TrainConfig.estimator_options`, the authors' update, or the exact direction in ``diag``."""
    if cfg.method in MODEL_FREE_METHODS:
        if cfg.method == "authors":
            est = estimate_authors_direction(tasks, K, options=cfg.estimator_options(), rng=rng)
        elif cfg.method == "zo_hf":
            est = estimate_meta_gradient_hf(tasks, K, eta=cfg.eta, options=cfg.estimator_options(), rng=rng)
        else:
            est = estimate_meta_gradient(tasks, K, eta=cfg.eta, options=cfg.estimator_options(), rng=rng)
        variance = float(getattr(est, "trace_variance", float("nan")))
        per_sample = float(getattr(est, "per_sample_trace_variance", float("nan")))
        return _Direction(est.gradient, est.rollouts, est.diverged, est.used > 0, variance, per_sample)
    key = {"maml": "meta_gradient", "fomaml": "fo_gradient", "baseline": "mean_gradient"}[cfg.method]
    if diag is None:
        raise AssertionError("exact methods need the diagnostics")  # pragma: no cover
    G = getattr(diag, key)
    if G is None:  # an adapted gain K - eta grad J_i(K) is not stabilizing
        return _Direction(np.zeros_like(K), 0, 0, False)
    return _Direction(G, 0, 0, True)


@dataclass(frozen=True, eq=False)
class _Step:
    """The outcome of the backtracking of one iteration (:func:`_accept_step`).

    Attributes
    ----------
    K : ndarray or None
        The accepted ``K_{n+1} = K_n - step grad_hat L(K_n)`` (Algorithm 3), None if no step was
        (the run stops); ``K_n`` itself for the zero step of the identified descent test.
    step : float
        The accepted step size (0 if none).
    backtracks : int
        Step halvings tried.
    rollouts : int
        Rollouts of the stability probe.
    message : str
        Why no step was accepted ("" if one was).
    stop_reason : str
        The stop reason when no step was accepted: ``"diverged"`` (the last candidate tried
        destabilizes a task), ``"no_descent"`` (exact methods: it fails the Armijo test, or
        the direction is not a descent direction) or ``"not_certified"`` (``iterate_check =
        "data"``: no candidate was certified from data).
    ledger : DataLedger or None
        The ledger after this iteration's checks (every check enters it, accepted or not).
    check : IterateCheck or None
        The data check of the accepted candidate (``iterate_check = "data"``).
    trust : float or None
        The trust-region cap on the step (``trust_region > 0``; None when off or no models).
    descent : IdentifiedDescent or None
        ``iterate_check = "data"``: the Armijo test on the identified models (module docstring;
        None where it did not run). When it found no step, ``K`` is ``K_n`` and ``step`` 0.
    """

    K: NDArray[np.float64] | None
    step: float
    backtracks: int
    rollouts: int
    message: str
    stop_reason: str = "diverged"
    ledger: DataLedger | None = None
    check: IterateCheck | None = None
    trust: float | None = None
    descent: IdentifiedDescent | None = None


def _objective_key(method: str) -> str:
    """The history key of the exact objective ``method`` descends (module docstring)."""
    return "cost_ratio" if method == "baseline" else "meta_objective"


def _objective_label(method: str) -> str:
    return "the average cost ratio" if method == "baseline" else "L(K)"


def _armijo_slope(
    method: str, G: NDArray[np.float64], diag: ExactDiagnostics, reference: ExactReference
) -> float:
    """``<G, grad f(K)>`` of the Armijo test, ``f`` the objective of :func:`_objective_key`.

    ``maml``: ``G = grad L``, so ``||G||^2`` (as ``grad_norm ** 2`` of the row); ``baseline``:
    ``G = sum_i p_i grad J_i``, the cost ratio's gradient is ``G / sum_i p_i J_i*``;
    ``fomaml``: ``<G, grad L>`` (NaN if ``grad L`` is undefined)."""
    if method == "fomaml":
        Gx = diag.meta_gradient
        return float(np.sum(G * Gx)) if Gx is not None else float("nan")
    slope = float(np.linalg.norm(G)) ** 2
    if method == "baseline":
        slope /= float(reference.systems.weights @ reference.J_star)
    return slope


def _trust_cap(
    K: NDArray[np.float64],
    G: NDArray[np.float64],
    cfg: TrainConfig,
    reference: ExactReference | None,
    ledger: DataLedger | None,
) -> float | None:
    """The trust-region cap on the step along ``-G`` (``trust_region > 0``): a fraction of the
    distance to the boundary of the set stabilizing every model, the true ones for the exact
    methods, for the model-free ones those identified from the run's data (None without them)."""
    if not cfg.trust_region > 0:
        return None
    if cfg.method not in MODEL_FREE_METHODS:
        models = reference.systems if reference is not None else None
    else:
        models = ledger_models(ledger) if ledger is not None else None
    if models is None:
        return None
    return float(trust_step(models, K, G, fraction=cfg.trust_region).step)


def _accept_step(
    tasks: TaskSet,
    K: NDArray[np.float64],
    G: NDArray[np.float64],
    cfg: TrainConfig,
    rng: np.random.Generator,
    reference: ExactReference | None,
    n: int,
    *,
    diag: ExactDiagnostics | None = None,
    ledger: DataLedger | None = None,
) -> _Step:
    """Backtracking on ``K - a G``: the new ``K`` (or None), the step, the backtracks, the probe
    rollouts and the failure message.

    The first ``a`` is ``alpha``, capped by the trust region (``trust_region > 0``). The ZO
    methods check each candidate with the stream ``rng.spawn(...)[attempt]``: from data
    (``iterate_check = "data"``, :func:`~lqr_meta_analysis.learning.iterate_check.check_iterate`
    against ``ledger``) or with the rollout probe and, with ``cost_jump_factor > 0``, the
    current ``K`` probed once with the stream after those, flagging a task whose mean probe cost
    jumps by more than that factor. The exact methods accept a stabilizing candidate only if it
    passes the Armijo test (module docstring) against ``diag``, the exact diagnostics at ``K``
    (computed if not given)."""
    trust = _trust_cap(K, G, cfg, reference, ledger)
    a = cfg.alpha if trust is None or not trust > 0 else min(cfg.alpha, trust)
    rollouts = 0
    model_free = cfg.method in MODEL_FREE_METHODS
    by_data = model_free and cfg.iterate_check == "data"
    streams = rng.spawn(cfg.max_backtracks + 2) if model_free else []
    f0 = slope = float("nan")
    key, label = _objective_key(cfg.method), _objective_label(cfg.method)
    descent: list[str] = []  # the Armijo failures, for the message
    if not model_free:
        assert reference is not None, "exact methods have a reference"
        if diag is None:
            diag = exact_diagnostics(reference.systems, K, cfg.eta, reference.J_star)
        f0 = float(getattr(diag, key))
        slope = _armijo_slope(cfg.method, G, diag, reference)
        if not slope > 0:
            message = (
                f"iteration {n}: the {cfg.method} direction G is not a descent direction of {label} at K_n "
                f"(<G, grad> = {slope:.3g} <= 0); no step taken, K is the last iterate"
            )
            return _Step(None, 0.0, 0, 0, message, "no_descent", trust=trust)

    def probe(gain: NDArray[np.float64], stream: np.random.Generator) -> StabilityProbe:
        return probe_stability(tasks, gain, rollouts=cfg.probe_rollouts, horizon=cfg.probe_horizon,
                               growth_factor=cfg.growth_factor, divergence_bound=cfg.divergence_bound,
                               rng=stream)

    base = None
    if model_free and not by_data and cfg.cost_jump_factor > 0:
        base = probe(K, streams[-1])
        rollouts += base.rollouts
    check = ident = None
    models = ledger_cost_models(ledger, tasks.weights) if by_data and ledger is not None else None
    if models is not None:
        ident = identified_descent(models, K, G, eta=cfg.eta, alpha=a, halvings=cfg.max_backtracks,
                                   c=ARMIJO_C, maximum=trust)
        if not ident.step > 0:  # no identified decrease along -G: K_{n+1} = K_n, no rollouts spent
            return _Step(K, 0.0, ident.halvings, 0, "", ledger=ledger, trust=trust, descent=ident)
        a = ident.step
    for attempt in range(cfg.max_backtracks + 1):
        cand = K - a * G
        check_passed = False
        if by_data:
            assert ledger is not None, "iterate_check = 'data' keeps a ledger"
            check = check_iterate(tasks, cand, ledger.next_check, ledger, cfg, rng=streams[attempt],
                                  fallback=cfg.iterate_fallback)
            ledger = commit(ledger, check)
            rollouts += check.rollouts
            ok, who = check.accept, ", ".join(check.flagged)
            check_passed = check.accept
        elif model_free:
            pr = probe(cand, streams[attempt])
            rollouts += pr.rollouts
            bad = list(pr.flagged)
            if base is not None:
                bad += [f"{name} (probe cost {c / c0:.3g}x the current iterate's)" if c0 > 0 else name
                        for name, c, c0 in zip(tasks.names, pr.mean_cost, base.mean_cost, strict=True)
                        if name not in pr.flagged and c > cfg.cost_jump_factor * c0]
            ok, who = not bad, ", ".join(bad)
        else:
            assert reference is not None, "exact methods have a reference"
            bad = [s.label for s in reference.systems if not spectral_radius_of(s.A - s.B @ cand) < 1.0]
            ok, who = not bad, ", ".join(bad)
            if ok:
                f = float(getattr(exact_diagnostics(reference.systems, cand, cfg.eta, reference.J_star), key))
                bound = f0 - ARMIJO_C * a * slope
                if not f <= bound:  # NaN (an adapted gain not stabilizing) fails too
                    at = f"{f - f0:+.3g}" if math.isfinite(f) else "undefined (adapted gain not stabilizing)"
                    descent.append(f"a = {a:.3g}: {at} > {bound - f0:+.3g}")
                    if attempt == cfg.max_backtracks:
                        message = (
                            f"iteration {n}: no step K - a G decreases {label} = {f0:.6g} sufficiently "
                            f"(Armijo, c = {ARMIJO_C:g}; change of {label} vs -c a <G, grad>: "
                            f"{'; '.join(descent)}); stopped after {attempt} step halvings; "
                            "K is the last iterate (no ascent step taken)"
                        )
                        return _Step(None, 0.0, attempt, rollouts, message, "no_descent", trust=trust)
                    a *= 0.5
                    continue
        if ok and model_free and cfg.adapted_probe and cfg.eta > 0:
            adapted, spent = probe_adapted(tasks, cand, cfg, streams[attempt])
            rollouts += spent
            ok, who = not adapted, ", ".join(adapted)
        if ok:
            if models is not None and ident is not None and a != ident.step:  # L_hat at the certified step
                ident = identified_descent(models, K, G, eta=cfg.eta, alpha=a, halvings=0, c=ARMIJO_C)
            return _Step(cand, a, attempt, rollouts, "", ledger=ledger, check=check, trust=trust,
                         descent=ident)
        if cfg.on_divergence == "stop" or attempt == cfg.max_backtracks:
            how = "on_divergence='stop'" if cfg.on_divergence == "stop" else f"after {attempt} step halvings"
            if by_data and not check_passed:
                assert check is not None
                reason = "diverged" if check.status == "refuted" else "not_certified"
                message = (
                    f"iteration {n}: the step K - {a:.3g} grad is not certified from data "
                    f"({check.statement}); stopped {how}; K is the last accepted iterate"
                )
                return _Step(None, 0.0, attempt, rollouts, message, reason, ledger=ledger, trust=trust)
            failed = f" (larger steps fail the Armijo test: {'; '.join(descent)})" if descent else ""
            message = (
                f"iteration {n}: the step K - {a:.3g} grad destabilizes system(s) {who} "
                f"(detected {'from rollouts' if model_free else 'exactly'}){failed}; "
                f"stopped {how}; K is the last accepted iterate"
            )
            return _Step(None, 0.0, attempt, rollouts, message, ledger=ledger, trust=trust)
        a *= 0.5
    raise AssertionError("unreachable")  # pragma: no cover


def meta_step(
    tasks: TaskSet,
    state: TrainState,
    config: TrainConfig,
    rng: np.random.Generator,
    *,
    reference: ExactReference | None = None,
) -> tuple[TrainState, dict[str, Any]]:
    """One iteration of Algorithm 3 (or of a reference method): ``state -> (next state, history row)``.

    Pure: the result depends only on the arguments (``rng`` is the iteration's generator,
    ``SeedSequence(seed, spawn_key=(n,))`` in :func:`train`), apart from the wall times in the
    row. The direction is estimated (``zo``, ``zo2``) or exact; a step is accepted after the
    stability check, for the exact methods the Armijo test, and backtracking (module
    docstring); a gradient norm ``<= tolerance`` stops with ``"converged"``, a destabilizing
    step or unusable direction with ``"diverged"``, an exact step without sufficient decrease
    with ``"no_descent"`` (``K`` unchanged). With ``adaptive_samples`` the estimate has
    ``state.num_meta_samples`` outer samples (``D_0 = num_meta_samples`` when None) and the next
    state carries ``D_{n+1}`` of the norm test (module docstring, :data:`SAMPLE_FIELDS`).

    Parameters
    ----------
    tasks : TaskSet
    state : TrainState
    config : TrainConfig
    rng : Generator
    reference : ExactReference, optional
        The models; required by the exact methods. With it (and ``config.record_exact``) the
        row holds the :data:`EXACT_FIELDS` at ``state.K``.

    Returns
    -------
    (TrainState, dict)
        The next state and the history row (keys :data:`HISTORY_FIELDS`).
    """
    cfg = config
    K, n = state.K, state.iteration
    if cfg.method not in MODEL_FREE_METHODS and reference is None:
        raise ValidationError(f"method {cfg.method!r} needs the model of every task")
    cap = cfg.sample_cap()  # of the configured D_0, before D_n replaces it
    if cfg.adaptive_samples and state.num_meta_samples is not None:
        cfg = cfg.replace(num_meta_samples=state.num_meta_samples)
    t_diag = time.perf_counter()
    diag = None
    if reference is not None and (cfg.record_exact or cfg.method not in MODEL_FREE_METHODS):
        diag = exact_diagnostics(reference.systems, K, cfg.eta, reference.J_star)
    t_diag = time.perf_counter() - t_diag if diag is not None else 0.0
    t0 = time.perf_counter()
    rng_est, rng_probe = rng.spawn(2)
    direction = _direction(tasks, K, cfg, rng_est, diag)
    G, rollouts, ndiv = direction.gradient, direction.rollouts, direction.diverged
    gnorm = float(np.linalg.norm(G))
    row: dict[str, Any] = {"iteration": n}
    if diag is not None and cfg.record_exact:
        row.update(diag.to_row(G))
    row["grad_norm"] = gnorm
    D_next = cfg.num_meta_samples
    if cfg.adaptive_samples and direction.usable:
        D_next, ratio = grow_sample_size(
            cfg.num_meta_samples, direction.trace_variance, direction.per_sample_trace_variance, gnorm,
            theta=cfg.norm_test_theta, maximum=cap, block=_sample_block(tasks, cfg),
        )  # fmt: skip
        row.update(meta_samples=cfg.num_meta_samples, norm_test_ratio=ratio, next_meta_samples=D_next)
    step, backtracks, nxt = 0.0, 0, state
    if not direction.usable:
        if cfg.method in MODEL_FREE_METHODS:
            message = (
                f"iteration {n}: every rollout of the meta-gradient estimate diverged near K_n "
                f"({ndiv} diverged); K_n is too close to the stability boundary for radius {cfg.radius:g}"
            )
        else:
            message = (
                f"iteration {n}: an adapted gain K_n - eta grad J_i(K_n) is not stabilizing "
                f"(eta = {cfg.eta:g}); the exact {cfg.method} direction is undefined"
            )
        nxt = replace(state, stop_reason="diverged", message=message)
    elif not gnorm + (se := _standard_error(direction.trace_variance)) > cfg.tolerance:  # Algorithm 3
        error = f" (with its standard error {se:.3g})" if se > 0 else ""
        message = f"gradient norm {gnorm:.3g}{error} <= tolerance {cfg.tolerance:g} at iteration {n}"
        nxt = replace(state, stop_reason="converged", message=message)
    elif (scale := _variance_scale(cfg, gnorm, direction.trace_variance)) == 0.0:
        row["variance_scale"] = 0.0  # the estimate is within its noise: a zero step, K_{n+1} = K_n
        nxt = replace(state, iteration=n + 1)  # (the next iteration draws from its own stream)
    else:
        if scale is not None:
            row["variance_scale"] = scale
            cfg = cfg.replace(alpha=cfg.alpha * scale)
        accepted = _accept_step(tasks, K, G, cfg, rng_probe, reference, n, diag=diag, ledger=state.ledger)
        step, backtracks, rollouts = accepted.step, accepted.backtracks, rollouts + accepted.rollouts
        if accepted.K is None:
            nxt = replace(state, stop_reason=accepted.stop_reason, message=accepted.message,
                          ledger=accepted.ledger)
        else:
            nxt = TrainState(K=accepted.K, iteration=n + 1, ledger=accepted.ledger)
        if accepted.trust is not None:
            row["trust_step"] = accepted.trust
        if accepted.check is not None:
            row.update(_data_fields(accepted.check))
        if (descent := accepted.descent) is not None:  # L_hat(K_{n+1}) on the models of the test
            row.update(identified_objective=descent.objective,
                       identified_objective_next=descent.candidate if step > 0 else descent.objective)
    row.update(
        step_size=step,
        backtracks=backtracks,
        rollouts=rollouts,
        diverged=ndiv,
        seconds=time.perf_counter() - t0,
        diagnostic_seconds=t_diag,
    )
    if cfg.adaptive_samples and nxt.stop_reason is None:
        nxt = replace(nxt, num_meta_samples=D_next)
    return nxt, row


def _sample_block(tasks: TaskSet, cfg: TrainConfig) -> int:
    """The whole set of directions ``D`` grows by: a frame of ``d k`` orthogonal directions, an
    antithetic pair, or one direction."""
    return {"orthogonal": tasks.k * tasks.d, "antithetic": 2}.get(cfg.directions, 1)


def _resumed_samples(cfg: TrainConfig, history: list[dict[str, Any]], start: int) -> int | None:
    """``adaptive_samples``: ``D_start`` of a resumed run, the ``next_meta_samples`` of the history
    row of iteration ``start - 1`` (None: off, or ``start = 0``)."""
    if not cfg.adaptive_samples or start == 0:
        return None
    row = next((r for r in history if r.get("iteration") == start - 1), {})
    D = row.get("next_meta_samples")
    if isinstance(D, bool) or not isinstance(D, int) or D < 1:
        raise ValidationError(
            f"cannot resume adaptive_samples at iteration {start}: the history row of iteration "
            f"{start - 1} has no next_meta_samples (the sample size of the next estimate)"
        )
    return D


def train(
    systems: TaskSet | SystemSet | Sequence[Task | LQRSystem] | Task | LQRSystem,
    config: TrainConfig | None = None,
    *,
    K0: ArrayLike | None = None,
    out_dir: str | Path | None = None,
    resume: bool = False,
    progress: bool | None = None,
    callback: Callable[[dict[str, Any]], None] | None = None,
    command: str | None = None,
    inputs: dict[str, Any] | None = None,
) -> TrainResult:
    """Run Algorithm 3 (or a reference method) on any sequence of tasks.

    Parameters
    ----------
    systems : TaskSet, SystemSet, sequence of tasks / LQRSystems, or one of them
        The meta-environment (:func:`~lqr_meta_analysis.tasks.as_task_set`).
    config : TrainConfig, optional
        Default: the paper's hyperparameters.
    K0 : array_like, optional
        Initial gain; default ``0``, checked by :func:`initial_gain`.
    out_dir : path, optional
        Run folder (:mod:`~lqr_meta_analysis.learning.run_folder`): ``config.toml``, ``config.json``,
        ``history.jsonl`` and ``checkpoint.json`` (every ``checkpoint_every`` iterations and at
        the end), ``final_gain.json`` and ``summary.json`` (:data:`SUMMARY_FORMAT`). All writes
        are atomic.
    resume : bool
        Continue from ``out_dir/checkpoint.json`` (config must match except ``iterations`` /
        ``checkpoint_every``); the final ``K`` equals that of an uninterrupted run bit for bit.
    progress : bool, optional
        Show a tqdm bar with rate and ETA; default: only when stderr is a TTY.
    callback : callable, optional
        Called with each history row.
    command : str, optional
        Command line recorded in ``summary.json`` provenance (default: ``sys.argv``).
    inputs : dict, optional
        Facts about the inputs (file name, hash) recorded in ``summary.json`` provenance.

    Returns
    -------
    TrainResult

    Raises
    ------
    NotStabilizingError
        If the initial gain is not feasible (see :func:`initial_gain`).
    ValidationError
        An exact method or oracle on tasks without a model.
    FileNotFoundError
        If ``resume`` and there is no checkpoint.
    TaskError
        A task raised or broke the protocol (:func:`lqr_meta_analysis.tasks.run_rollouts`).

    References
    ----------
    Algorithm 3 (loop condition corrected, see the module docstring), Algorithm 2.
    """
    t_start = time.perf_counter()
    T = as_task_set(systems)
    cfg = config if config is not None else TrainConfig()
    args: dict[str, Any] = dict(K0=K0, out_dir=out_dir, resume=resume, progress=progress, callback=callback,
                                command=command, inputs=inputs, t_start=t_start)
    if cfg.scheduler is None:
        return _train(T, cfg, **args)
    with RolloutPool(cfg.scheduler) as pool:  # every rollout of the run in fixed chunks on the pool
        return _train(distribute(T, pool), cfg, **args)


def _train(
    T: TaskSet,
    cfg: TrainConfig,
    *,
    K0: ArrayLike | None,
    out_dir: str | Path | None,
    resume: bool,
    progress: bool | None,
    callback: Callable[[dict[str, Any]], None] | None,
    command: str | None,
    inputs: dict[str, Any] | None,
    t_start: float,
) -> TrainResult:
    """The body of :func:`train` on the (possibly distributed) task set ``T``."""
    reference = exact_reference(T)
    if reference is None:
        without = next(t.name for t in T if task_model(t) is None)
        if cfg.method not in MODEL_FREE_METHODS:
            raise ValidationError(
                f"method {cfg.method!r} needs the model of every task, but task {without!r} has none; "
                "use method 'zo' or 'zo2'"
            )
        if cfg.oracle != "rollout":
            raise ValidationError(
                f"oracle {cfg.oracle!r} needs the model of every task, but task {without!r} has none; "
                "use oracle 'rollout'"
            )
    steps: dict[str, Any] = {}
    by_data = cfg.method in MODEL_FREE_METHODS and cfg.iterate_check == "data"
    ledger = initial_check = None
    if resume:
        folder = RunFolder(out_dir, cfg, progress=progress)
        steps = folder.read_steps()
        if cfg.steps == "auto" and steps:  # the choice of the run being resumed
            cfg = apply_choice(cfg, steps)
            folder = RunFolder(out_dir, cfg, progress=progress)
        K, start = folder.read_checkpoint(T.k, T.d)
        if by_data:
            ledger = folder.read_ledger()
    else:
        K, start = initial_gain(T, K0, config=cfg), 0
        if cfg.steps == "auto":  # chosen once, from a probe at K0; the folder keeps the choice
            choice = choose_steps(T, K, cfg, rng=_key_rng(cfg.seed, _STEPS_KEY))
            cfg, steps = choice.apply(cfg), choice.to_dict()
        folder = RunFolder(out_dir, cfg, progress=progress)
        if steps:
            folder.write_steps(steps)
        if by_data:  # check 0 is K0's: its data start the ledger
            empty = DataLedger.empty(T)
            initial_check = check_iterate(T, K, 0, empty, cfg, rng=_key_rng(cfg.seed, _LEDGER_KEY))
            ledger = commit(empty, initial_check)
    folder.write_config()
    K_initial = K
    state = TrainState(K=K, iteration=start, ledger=ledger,
                       num_meta_samples=_resumed_samples(cfg, folder.history, start))
    with folder:
        while state.stop_reason is None and state.iteration < cfg.iterations:
            state, row = meta_step(
                T, state, cfg, iteration_rng(cfg.seed, state.iteration), reference=reference
            )
            folder.append(row)
            if callback is not None:
                callback(row)
            if state.stop_reason is None:
                folder.advance(state.K, state.iteration, ledger=state.ledger)
    if state.stop_reason is None:
        state = replace(
            state, stop_reason="max_iterations", message=f"reached the maximum of {cfg.iterations} iterations"
        )
    final: dict[str, Any] = {}
    objective: dict[str, Any] = {}
    message = state.message
    if initial_check is not None and not initial_check.accept:
        message += f"; the initial gain was not certified from data ({initial_check.statement})"
    if reference is not None:
        at_final = exact_diagnostics(reference.systems, state.K, cfg.eta, reference.J_star)
        final = to_jsonable(at_final)
        K0_known = K_initial if start == 0 else None
        objective = _objective_change(cfg, reference, folder.history, K0_known, at_final)
        if objective["worse_than_initial"]:
            message += "; " + _worse_message(cfg.method, objective)
    stability = _final_stability(T, state, cfg)
    if stability.method != "exact":
        message += f"; final gain: {stability.statement}"
    result = TrainResult(
        K=state.K,
        history=folder.history,
        stop_reason=str(state.stop_reason),
        message=message,
        iterations=state.iteration,
        final=final,
        objective=objective,
        stability=stability.to_dict(),
        steps=steps,
    )
    if folder.path is not None:
        summary = run_summary(T, cfg, result, time.perf_counter() - t_start, command=command, inputs=inputs)
        folder.write_final(state.K, state.iteration, summary, ledger=state.ledger)
    return result


def _final_stability(T: TaskSet, state: TrainState, cfg: TrainConfig) -> StabilityRecord:
    """The final gain's record. With the run's data ledger (``iterate_check = "data"``,
    ``final_check = "data"``, every task with trajectories and without a model): the ledger plus
    ``check_rollouts x check_horizon`` fresh rollouts a task at the rest of the run's confidence
    budget (:func:`~lqr_meta_analysis.learning.iterate_check.certify_final_gain`); else
    :func:`~lqr_meta_analysis.learning.stability.check_final_gain`.

    A finished run that is resumed for more iterations spends the budget of its checks
    ``m >= n`` a second time (the first final check had it): the statements of the extended run
    and of the superseded final record then hold jointly at ``1 - 2 (1 - check_confidence)``."""
    rng = _key_rng(cfg.seed, CHECK_KEY)
    if (state.ledger is None or cfg.final_check != "data" or T.models() is not None
            or not all(isinstance(t, SupportsTrajectories) for t in T)):
        return check_final_gain(T, state.K, cfg, rng=rng)
    check = certify_final_gain(T, state.K, state.ledger, cfg, rng=rng)
    details = {"final_check": check.to_dict()}
    if check.status == "certified":
        return StabilityRecord("certified", "ellipsoid_analysis", check.statement, check.confidence, details)
    if check.status == "refuted":
        return StabilityRecord("refuted", "small_gain", check.statement, check.confidence, details)
    statement = f"not certified from data: {check.statement}"
    return StabilityRecord("not_certified", "ellipsoid_analysis", statement, None, details)


def _objective_change(
    cfg: TrainConfig,
    reference: ExactReference,
    history: list[dict[str, Any]],
    K0: NDArray[np.float64] | None,
    at_final: ExactDiagnostics,
) -> dict[str, Any]:
    """:attr:`TrainResult.objective`: the initial value from history row 0 (or, without it,
    from ``K0``, None on a resumed run), the final one from ``at_final``."""
    key = _objective_key(cfg.method)
    first = history[0] if history and history[0].get("iteration") == 0 else {}
    if key in first:
        x0 = first[key]
        initial = math.nan if x0 is None else float(x0)  # null in a resumed history
    elif K0 is not None:
        initial = float(getattr(exact_diagnostics(reference.systems, K0, cfg.eta, reference.J_star), key))
    else:
        initial = math.nan
    fin = float(getattr(at_final, key))
    worse = None if not math.isfinite(initial) else not fin <= initial
    return {"name": key, "initial": initial, "final": fin, "worse_than_initial": worse}


def _worse_message(method: str, objective: dict[str, Any]) -> str:
    label = _objective_label(method)
    fin, ini = objective["final"], objective["initial"]
    at = f"= {fin:.6g} is above" if math.isfinite(fin) else "is undefined (a gain is not stabilizing), vs"
    return f"the returned gain is worse than K0: the final {label} {at} the initial {ini:.6g}"


def _simulator_info() -> dict[str, Any]:
    from ..provenance import versions
    from ..tasks import _lqr_kernels as _kernels

    info: dict[str, Any] = {"backend": "numba" if _kernels.HAVE_NUMBA else "numpy"}
    info["numba"] = versions(["numba"]).get("numba")
    if _kernels.HAVE_NUMBA:
        import numba

        info["threads"] = numba.get_num_threads()
    return info


def run_summary(
    systems: TaskSet | SystemSet,
    cfg: TrainConfig,
    result: TrainResult,
    seconds: float,
    *,
    command: str | None = None,
    inputs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``summary.json`` document of a run (JSON-able; NaN written as None).

    ``initial`` and ``final`` hold the exact diagnostics at ``K_0`` and at the final ``K``;
    both are empty (``{}``) for model-free tasks (``exact_diagnostics`` is then false), as is
    ``objective`` (:attr:`TrainResult.objective`: the method's exact objective at both and
    whether the final gain is worse than ``K_0``). The
    canonical hash of the systems is recorded when every task has a model. The entries taken
    from ``result`` alone are :func:`_outcome_summary` (also what a notebook shows of a
    :class:`TrainResult`).

    Not in the paper: the record of a run of Algorithm 3.
    """
    from ..provenance import collect, sha256_systems

    T = as_task_set(systems)
    models = T.models()
    outcome = _outcome_summary(result, exact=models is not None)
    facts: dict[str, Any] = {"seed": cfg.seed}
    if models is not None:
        facts["sha256_canonical"] = sha256_systems(models)
    facts |= dict(inputs or {})
    return {
        "format": SUMMARY_FORMAT,
        "version": 1,
        "method": cfg.method,
        "stop_reason": outcome["stop_reason"],
        "message": outcome["message"],
        "iterations": outcome["iterations"],
        "seconds": seconds,
        "rollouts": outcome["rollouts"],
        "exact_diagnostics": outcome["exact_diagnostics"],
        "initial": outcome["initial"],
        "final": outcome["final"],
        "objective": outcome["objective"],
        "stability": outcome["stability"],
        "steps": outcome["steps"],
        "systems": T.name,
        "tasks": T.names,
        "n_systems": len(T),
        "d": T.d,
        "k": T.k,
        "final_gain": "final_gain.json",
        "config": cfg.to_dict(),
        "simulator": _simulator_info(),
        "provenance": collect(command=command, inputs=facts),
    }


def _outcome_summary(result: TrainResult, *, exact: bool | None = None) -> dict[str, Any]:
    """The entries of :func:`run_summary` that depend on ``result`` alone (JSON-able):
    ``stop_reason``, ``message``, ``iterations``, ``rollouts``, ``exact_diagnostics``, the
    exact diagnostics ``initial`` (from history row 0) and ``final``
    (:meth:`ExactDiagnostics.summary` of ``result.final``), both ``{}`` without models, and
    ``objective`` (:attr:`TrainResult.objective`, JSON-able), ``stability`` and ``steps``.

    ``exact``: whether every task has a model; default: whether ``result.final`` is non-empty
    (:func:`train` fills it exactly then).
    """
    if exact is None:
        exact = bool(result.final)
    hist = result.history
    first = hist[0] if hist else {}
    initial: dict[str, Any] = {}
    final: dict[str, Any] = {}
    if exact:
        initial = {k: to_jsonable(first.get(k)) for k in SUMMARY_FIELDS if k in first}
        final = to_jsonable(ExactDiagnostics.from_dict(result.final).summary())
    return {
        "stop_reason": result.stop_reason,
        "message": result.message,
        "iterations": result.iterations,
        "rollouts": int(sum(r.get("rollouts", 0) for r in hist)),
        "exact_diagnostics": exact,
        "initial": initial,
        "final": final,
        "objective": to_jsonable(result.objective),
        "stability": to_jsonable(result.stability),
        "steps": to_jsonable(result.steps),
    }
