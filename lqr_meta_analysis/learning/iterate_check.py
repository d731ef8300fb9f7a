r"""Every accepted iterate of a model-free run certified from data, with the cost ratio beside it.

A rollout probe cannot see an instability slower than its horizon (``1.004^50 = 1.22``).
:func:`check_iterate` turns the probe into data: it rolls out ``probe_rollouts`` trajectories
of ``probe_horizon`` steps per task at the candidate ``K_{n+1}`` with a small excitation
``u = -K x + s e`` (``s = check_input_noise``), adds them to a :class:`DataLedger` holding the
data of the run's earlier checks, identifies every task from all of it
(:mod:`~lqr_meta_analysis.sysid.least_squares`: least squares with the self-normalized bound),
and certifies ``K_{n+1}`` for every linear model of each task's error ellipsoid
(:mod:`~lqr_meta_analysis.certify.ellipsoid`: the robust LMI ``M(K, Y, mu) > 0`` with ``Y``
the identified closed loop's Lyapunov solution and ``mu`` by a 1-D search, the SDP for ``Y``
when that fails on a small task; re-checked in numpy, and proved in exact arithmetic up to the
size :data:`SMALL_LMI`) at the per-check failure probability

.. math:: \delta_n = \frac{1 - c}{(n + 1)(n + 2)}, \qquad \sum_{n \ge 0} \delta_n = 1 - c

(``c = check_confidence``; each of the ``m`` tasks at ``delta_n / m``). The growth, divergence
and cost-jump tests of the trainer's probe run on the same trajectories (a nonlinear task's
loop can fail with bounded cost); a gain the small-gain test refutes
(:func:`~lqr_meta_analysis.certify.robust.robust_margins`) is reported as refuted.

**Why reusing the data that chose the step keeps the stated confidence.** The ledger holds
every transition the run's checks collected, in order, each rollout cut at a stopping time
(its first stage cost above a bound fixed before the check). Every regressor
``z_t = [x_t; u_t]`` is fixed before ``w_t`` is drawn: ``x_t`` is the past, ``u_t = -K x_t +
s e_t`` with ``K`` chosen from past data and ``e_t`` independent of ``w_t``, and whether the
transition is kept depends on ``g_0 .. g_t`` only. So ``S_j = sum_t w_{t,j} z_t`` is a
martingale for the run's filtration whatever rule chose the gains (the estimate, the step, the
backtracking, the acceptance), and the self-normalized bound of Abbasi-Yadkori, Pal &
Szepesvari (2011, Theorem 1) holds for such adaptively collected data: at check ``n`` the true
``[A_i, B_i]`` lies in task ``i``'s ellipsoid with probability at least ``1 - delta_n / m``.
"Every model of the set is stabilized by ``K``" is a deterministic statement about the set and
``K``, true or false for any ``K``, chosen from the same data or not; so a certified ``K``
stabilizes the true systems unless some ellipsoid misses its system, which happens at some
check of the run with probability at most ``sum_n delta_n = 1 - c``. **Every** check's data
must enter the ledger, accepted or not (:func:`commit` takes any check): keeping only the
accepted iterates' rollouts would select data after seeing their noise (a check accepts when
its noise makes the loop look stable), and the sum over the selected rollouts is no martingale.
The noise covariance is unknown: ``Psi_jj`` is replaced by its chi-square upper confidence limit
from the residuals (:func:`~lqr_meta_analysis.sysid.identify`), exact for a fixed design and the
usual large-sample approximation for dynamic data, so the stated confidence is approximate in
that sense (with a known ``Psi`` the ellipsoid bound would even hold at every check at once).

**Residual tests.** A task whose residuals on the check's own rollouts look nonlinear or
autocorrelated (:class:`~lqr_meta_analysis.sysid.ResidualDiagnostics`) is not certified (the
ellipsoid is then about the best linear fit, not the plant); like a task without trajectories
it can only pass the growing probe.

**Tasks without trajectories** get a probe whose horizon grows with its own growth estimate
(:func:`~lqr_meta_analysis.learning.growing_probe.growing_probe`); a gain that passes it is
"not certified: passed a probe of N rollouts x L steps", never stable.

**Diagnostics without a model**: the cost ratio on the identified models with bounds over their
ellipsoids (:func:`~lqr_meta_analysis.learning.cost_ratio.identified_cost_ratio`).

**Row-wise sets.** Each task is certified over its isotropic ellipsoid ``E W E^T <= gamma I``
and, when that fails, over the row-wise ones ``E W E^T <= diag(beta_j^2 / p_j)``
(:func:`~lqr_meta_analysis.certify.ellipsoid.identification_model_sets`):
every one of them contains the true ``[A_i, B_i]`` on the same event (the row bounds
``e_j^T W e_j <= beta_j^2``), so trying several costs no failure probability and the union
bound is unchanged.

**The final gain** (:func:`certify_final_gain`): the run's last check, from the ledger plus fresh
rollouts, at the rest of the budget ``sum_{m >= n} delta_m = (1 - c) / (n + 1)``
(:func:`remaining_delta`); no check may follow it.

The ledger: :mod:`~lqr_meta_analysis.learning.ledger`.

Not in the paper: Algorithm 3 assumes its iterates stay in the common stable set (Assumption 1);
this is how a model-free run can know it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .._core.linalg import spectral_radius_of
from .._core.validation import as_gain
from .._core.values import to_jsonable
from ..errors import ValidationError
from ..sysid.experiment import excited_trajectories
from ..sysid.least_squares import (
    COST_FIT_RTOL,
    IdentificationRecord,
    ResidualDiagnostics,
    fit_quadratic_cost,
    identify,
)
from ..systems import LQRSystem, SystemSet
from ..tasks.protocol import SupportsTrajectories
from ..tasks.task_set import as_task_set
from .config import TrainConfig
from .cost_ratio import CostRatio as CostRatio, identified_cost_ratio as identified_cost_ratio
from .growing_probe import (
    PROBE_HORIZON_FACTOR as PROBE_HORIZON_FACTOR,
    ROUND_GROWTH as ROUND_GROWTH,
    SETTLED_TOL as SETTLED_TOL,
    SETTLED_Z as SETTLED_Z,
    ProbeOutcome as ProbeOutcome,
    growing_probe as growing_probe,
)
from .ledger import (
    LEDGER_FORMAT as LEDGER_FORMAT,
    DataLedger as DataLedger,
    TaskData as TaskData,
    ledger_models as ledger_models,
    task_identification,
)

__all__ = [
    "FALLBACKS",
    "LEDGER_FORMAT",
    "PROBE_HORIZON_FACTOR",
    "ROUND_GROWTH",
    "SETTLED_TOL",
    "SETTLED_Z",
    "SMALL_LMI",
    "CostRatio",
    "DataLedger",
    "IterateCheck",
    "ProbeOutcome",
    "TaskData",
    "certify_final_gain",
    "check_iterate",
    "commit",
    "growing_probe",
    "identified_cost_ratio",
    "iterate_delta",
    "ledger_models",
    "remaining_delta",
]

#: What a check does with a task it cannot certify from data by nature (no trajectories, or
#: flagged nonlinear): ``"probe"`` accepts the gain when the growing probe passes (recorded "not
#: certified"), ``"reject"`` never accepts it.
FALLBACKS = ("probe", "reject")
#: Up to this size ``2d + n`` of the robust LMI, the SDP search for a Lyapunov matrix
#: (:func:`~lqr_meta_analysis.certify.ellipsoid.certify_gain_from_data`, after the Lyapunov-guided
#: one failed) and, by default, the exact proof are run; both take seconds at (20, 10).
SMALL_LMI = 24


def iterate_delta(n: int, confidence: float) -> float:
    """``delta_n = (1 - confidence) / ((n + 1)(n + 2))``: the failure probability of check ``n``;
    ``sum_{n >= 0} delta_n = 1 - confidence`` (module docstring).

    Not in the paper (a union bound over the iterations of Algorithm 3).

    Examples
    --------
    >>> round(iterate_delta(0, 0.95), 12), round(sum(iterate_delta(n, 0.95) for n in range(10**5)), 6)
    (0.025, 0.05)
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValidationError(f"check index n must be an integer >= 0, got {n!r}")
    if not 0 < confidence < 1:
        raise ValidationError(f"confidence must be in (0, 1), got {confidence!r}")
    return (1.0 - float(confidence)) / ((int(n) + 1) * (int(n) + 2))




def remaining_delta(n: int, confidence: float) -> float:
    """``sum_{m >= n} delta_m = (1 - confidence) / (n + 1)``: the failure probability left to a
    run's last check when checks ``0, ..., n - 1`` have been made (:func:`certify_final_gain`).

    Examples
    --------
    >>> spent = sum(iterate_delta(m, 0.95) for m in range(3))
    >>> round(remaining_delta(3, 0.95), 12), round(spent + remaining_delta(3, 0.95), 12)
    (0.0125, 0.05)
    """
    iterate_delta(n, confidence)  # validates
    return (1.0 - float(confidence)) / (int(n) + 1)


# ----------------------------------------------------------------------------- the check
@dataclass(frozen=True, eq=False)
class IterateCheck:
    """What :func:`check_iterate` found about one candidate gain.

    Attributes
    ----------
    status : str
        ``"certified"`` (from data, at ``confidence``), ``"refuted"`` (the small-gain test: ``K``
        destabilizes a true system with probability at least ``confidence``) or
        ``"not_certified"``.
    accept : bool
        Certified; or, with ``fallback = "probe"``, not certified only for tasks that cannot be
        certified from data (no trajectories, flagged by the residual tests) and that passed the
        growing probe, every other task certified.
    n : int
        The check's index (its ``delta_n``).
    confidence : float
        ``1 - delta_n``, the level of the check; for ``"refuted"`` the refuted task's
        ``1 - delta_n / m``.
    rollouts : int
        Rollouts run (trajectories and probe rounds).
    statement : str
        One line for the run's record.
    flagged : tuple of str
        Tasks not certified from data (a failed probe, residual test, identification or
        certificate; a refutation; no trajectories).
    notes : tuple of str
        One line per finding, naming the task.
    rho : tuple of float
        Per task, ``rho(A_hat - B_hat K)`` of the identified closed loop (NaN without data).
    growth, mean_cost : tuple of float
        Per task, the probe's growth and mean stage cost (of the excited rollouts, with data).
    horizon : tuple of int
        Per task, the rollout length used (the growing probe's last round, if it ran: the ``L``
        of "passed a probe of N rollouts x L steps").
    transitions : tuple of int
        Per task, the transitions identified from (the ledger's and this check's).
    cost_ratio : tuple of CostRatio or None
        :func:`identified_cost_ratio` per task with data and a quadratic stage cost (bounds when
        the check accepts and ``cost_bounds``).
    models : SystemSet or None
        The identified models (None unless every task has one).
    model_sets : tuple
        The tasks' :class:`~lqr_meta_analysis.certify.ellipsoid.ModelSet` (None without one).
    proof : str
        How the certificate was checked (exact proof, numpy re-check, or why it failed).
    """

    status: str
    accept: bool
    n: int
    confidence: float
    rollouts: int
    statement: str
    flagged: tuple[str, ...]
    notes: tuple[str, ...]
    rho: tuple[float, ...]
    growth: tuple[float, ...]
    mean_cost: tuple[float, ...]
    horizon: tuple[int, ...]
    transitions: tuple[int, ...]
    cost_ratio: tuple[CostRatio | None, ...] = ()
    models: SystemSet | None = None
    model_sets: tuple[Any, ...] = ()
    proof: str = ""
    _data: tuple[TaskData | None, ...] = field(default=(), repr=False)
    _stage_cost: tuple[NDArray[np.float64] | None, ...] = field(default=(), repr=False)
    _base_checks: int = field(default=0, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (a history entry; no matrices)."""
        keys = ("status", "accept", "n", "confidence", "rollouts", "statement", "flagged", "notes", "rho",
                "growth", "mean_cost", "horizon", "transitions", "cost_ratio", "proof")
        return {k: to_jsonable(getattr(self, k)) for k in keys}


@dataclass(eq=False)
class _Finding:
    """Per-task working state of :func:`check_iterate`: the evidence and three kinds of failure."""

    name: str
    data: TaskData | None = None
    growth: float = math.nan
    mean_cost: float = math.nan
    horizon: int = 0
    rollouts: int = 0
    hard: list[str] = field(default_factory=list)  # the probe failed: never accepted
    soft: str = ""  # not certifiable from data by nature: the fallback decides
    lacking: str = ""  # the data do not (yet) certify it: not accepted, more data may help
    model: LQRSystem | None = None
    model_set: Any = None  # the isotropic set; after _certify, the set that certified
    row_sets: list[Any] = field(default_factory=list)  # the row-wise sets (module docstring)
    record: IdentificationRecord | None = None
    stage_cost: NDArray[np.float64] | None = None

    @property
    def notes(self) -> list[str]:
        return [f"task {self.name!r}: {w}" for w in (*self.hard, self.soft, self.lacking) if w]


def check_iterate(
    tasks: object,
    K: ArrayLike,
    n: int,
    ledger: DataLedger,
    config: TrainConfig,
    *,
    rng: np.random.Generator | int | None,
    fallback: str = "probe",
    cost_bounds: bool = True,
    prove: bool | None = None,
) -> IterateCheck:
    """Check a candidate iterate ``K`` from data at failure probability ``delta_n`` (module docstring).

    Parameters
    ----------
    tasks : TaskSet or anything :func:`~lqr_meta_analysis.tasks.as_task_set` takes
    K : array_like, shape (k, d)
    n : int
        The check's index among the run's checks, ``>= ledger.next_check`` (every check of a
        run, a backtracking attempt too, needs its own index: ``delta_n`` is summed over them).
    ledger : DataLedger
        The data of the run's earlier checks (:meth:`DataLedger.empty` at the start).
    config : TrainConfig
        ``probe_rollouts``, ``probe_horizon``, ``check_input_noise``, ``check_confidence``,
        ``growth_factor``, ``divergence_bound``, ``cost_jump_factor``.
    rng : Generator, int or None
        One stream per task (``rng.spawn``).
    fallback : str
        :data:`FALLBACKS`: accept on the growing probe the tasks that cannot be certified from
        data (``"probe"``), or never (``"reject"``).
    cost_bounds : bool
        Bound the cost ratios over the ellipsoids when the check accepts (four scale searches a
        task, :func:`identified_cost_ratio`: ~10 ms each at (3, 1), ~60 ms at (20, 10)).
    prove : bool, optional
        Prove the certificate's LMIs in exact rational arithmetic (else the numpy re-check only);
        default: when the LMI's size ``2d + n`` is at most :data:`SMALL_LMI`.

    Returns
    -------
    IterateCheck
        Pass it to :func:`commit`, accepted or not, to add its data to the ledger.

    Raises
    ------
    ValidationError
        A ledger of other tasks, an index already used, a bad ``fallback``.
    TaskError
        A task raised or broke the protocol.
    """
    delta = iterate_delta(n, config.check_confidence)
    return _run_check(tasks, K, n, ledger, config, delta, (config.probe_rollouts, config.probe_horizon),
                      rng=rng, fallback=fallback, cost_bounds=cost_bounds, prove=prove)


def certify_final_gain(
    tasks: object,
    K: ArrayLike,
    ledger: DataLedger,
    config: TrainConfig,
    *,
    rng: np.random.Generator | int | None,
    fallback: str = "reject",
    cost_bounds: bool = True,
    prove: bool | None = None,
) -> IterateCheck:
    """The run's last check: ``K`` from the ledger's data plus fresh excited rollouts, at the rest of
    the confidence budget (module docstring).

    The check of :func:`check_iterate` with index ``n = ledger.next_check``, failure probability
    :func:`remaining_delta` ``(n, check_confidence) = sum_{m >= n} delta_m`` instead of
    ``delta_n`` (so the run's checks, this one included, fail together with probability at most
    ``1 - check_confidence``), and ``check_rollouts x check_horizon`` fresh rollouts a task. No
    check may follow it (the budget is spent): :func:`commit` of its result is for the record.

    Parameters
    ----------
    tasks, K, config, rng, cost_bounds, prove
        As in :func:`check_iterate`.
    ledger : DataLedger
        The run's ledger after its last check (every check committed).
    fallback : str
        :data:`FALLBACKS`; default ``"reject"``: a final gain is certified from data or not.

    Returns
    -------
    IterateCheck
        ``status == "certified"``: ``K`` stabilizes every true system with probability at least
        ``confidence = 1 - remaining_delta`` (and, with the run's earlier checks, jointly at
        ``check_confidence``).
    """
    delta = remaining_delta(ledger.next_check, config.check_confidence)
    return _run_check(tasks, K, ledger.next_check, ledger, config, delta,
                      (config.check_rollouts, config.check_horizon), rng=rng, fallback=fallback,
                      cost_bounds=cost_bounds, prove=prove, final=True)


def _run_check(
    tasks: object, K: ArrayLike, n: int, ledger: DataLedger, config: TrainConfig, delta: float,
    size: tuple[int, int], *, rng: np.random.Generator | int | None, fallback: str, cost_bounds: bool,
    prove: bool | None, final: bool = False,
) -> IterateCheck:
    """:func:`check_iterate` at failure probability ``delta`` with ``size = (rollouts, horizon)``
    (``final``: the statement names the budget as :func:`certify_final_gain`'s)."""
    T = as_task_set(tasks)
    K = as_gain(K, T.k, T.d)
    if fallback not in FALLBACKS:
        raise ValidationError(f"fallback = {fallback!r}, expected one of {FALLBACKS}")
    if (ledger.names, ledger.d, ledger.k) != (tuple(T.names), T.d, T.k):
        raise ValidationError(
            f"data ledger: kept for tasks {list(ledger.names)} ({ledger.d}, {ledger.k}), "
            f"but checking tasks {T.names} ({T.d}, {T.k})"
        )
    if n < ledger.next_check:
        raise ValidationError(
            f"check index n = {n} was used already (the ledger's next index is {ledger.next_check}): "
            "every check of a run needs its own n for the union bound"
        )
    per_task = 1.0 - delta / len(T)
    streams = np.random.default_rng(rng).spawn(len(T))
    found = [_examine(task, K, config, size, ledger, i, per_task, s)
             for i, (task, s) in enumerate(zip(T, streams, strict=True))]
    certifiable = [f for f in found if f.model_set is not None and not (f.hard or f.soft or f.lacking)]
    passed, how = _certify(certifiable, K, prove if prove is not None else 3 * T.d + T.k <= SMALL_LMI)
    for f, ok in zip(certifiable, passed, strict=True):
        if not ok:
            rho = spectral_radius_of(f.model.A - f.model.B @ K) if f.model is not None else math.nan
            f.lacking = (f"the data ({f.data.transitions if f.data else 0} transitions) do not certify it "
                         f"(identified closed loop rho = {rho:.4g}{'; ' + how if how else ''})")
    refuted = _refuted([f for f in found if f.model is not None and not f.soft], K)
    label = (f"final check {n}, delta = {delta:.3g}: the rest of the run's budget" if final
             else f"check {n}, delta_n = {delta:.3g}")
    status, accept, confidence, statement = _verdict(found, refuted, n, label, delta, per_task, how, config,
                                                     size, fallback)
    ratios = tuple(
        identified_cost_ratio(f.model, f.model_set, K,
                              bounds=cost_bounds and accept and not (f.hard or f.soft or f.lacking))
        if f.model is not None and f.model_set is not None and f.stage_cost is not None else None
        for f in found
    )
    models = [f.model for f in found if f.model is not None]
    flagged = [f.name for f in found if f.hard or f.soft or f.lacking] + [name for name, _ in refuted]
    return IterateCheck(
        status=status,
        accept=accept,
        n=int(n),
        confidence=confidence,
        rollouts=sum(f.rollouts for f in found),
        statement=statement,
        flagged=tuple(dict.fromkeys(flagged)),
        notes=tuple(w for f in found for w in f.notes) + tuple(f"task {r!r}: {why}" for r, why in refuted),
        rho=tuple(spectral_radius_of(f.model.A - f.model.B @ K) if f.model is not None else math.nan
                  for f in found),
        growth=tuple(f.growth for f in found),
        mean_cost=tuple(f.mean_cost for f in found),
        horizon=tuple(f.horizon for f in found),
        transitions=tuple(0 if f.data is None else f.data.transitions for f in found),
        cost_ratio=ratios,
        models=SystemSet(models, T.weights, name=T.name) if len(models) == len(T) else None,
        model_sets=tuple(f.model_set for f in found),
        proof=how,
        _data=tuple(f.data for f in found),
        _stage_cost=tuple(f.stage_cost for f in found),
        _base_checks=ledger.checks,
    )


def _verdict(
    found: list[_Finding], refuted: list[tuple[str, str]], n: int, label: str, delta: float,
    per_task: float, how: str, cfg: TrainConfig, size: tuple[int, int], fallback: str,
) -> tuple[str, bool, float, str]:
    """``(status, accept, confidence, statement)`` of :class:`IterateCheck` from the per-task findings."""
    if refuted:
        return "refuted", False, per_task, (
            f"refuted from data at confidence {per_task:.4g} (check {n}): {refuted[0][1]}"
        )
    bad = [f for f in found if f.hard or f.lacking]
    soft = [f for f in found if f.soft]
    if not bad and not soft:
        least = min(f.data.transitions for f in found if f.data is not None)
        return "certified", True, 1.0 - delta, (
            f"certified from data at confidence {1.0 - delta:.4g} ({label}; "
            f"ellipsoid LMI, {how}; {size[0]} rollouts x {size[1]} steps per task "
            f"this check, >= {least} transitions per task in all)"
        )
    if bad or fallback != "probe":
        notes = [w for f in found for w in f.notes]
        return "not_certified", False, 1.0 - delta, f"not certified (check {n}): " + "; ".join(notes)
    sizes = "; ".join(f"{cfg.probe_rollouts} rollouts x {h} steps" for h in sorted({f.horizon for f in soft}))
    others = (f"; the other tasks certified from data at confidence {1.0 - delta:.4g}"
              if len(soft) < len(found) else "")
    why = "; ".join(f"{f.name!r} {f.soft}" for f in soft)
    return "not_certified", True, 1.0 - delta, f"not certified: passed a probe of {sizes} ({why}){others}"


def commit(ledger: DataLedger, check: IterateCheck) -> DataLedger:
    """The ledger with ``check``'s data added: call it after **every** check, accepted or not
    (module docstring: selecting the data by the check's outcome would void the bound). An
    accepted check also becomes the cost-jump reference.

    Raises
    ------
    ValidationError
        ``check`` was not made against this ledger.
    """
    same = (check._base_checks, len(check._data)) == (ledger.checks, len(ledger.names))
    if not same or check.n < ledger.next_check:
        raise ValidationError(
            f"check {check.n} was made against a ledger with {check._base_checks} checks, not this one "
            f"({ledger.checks} checks, next index {ledger.next_check})"
        )
    ref = ledger.reference_cost
    if check.accept:
        ref = tuple(c if math.isfinite(c) else r for c, r in zip(check.mean_cost, ref, strict=True))
    data = tuple(new if new is not None else old for new, old in zip(check._data, ledger.data, strict=True))
    H = tuple(new if new is not None else old
              for new, old in zip(check._stage_cost, ledger.stage_cost, strict=True))
    return replace(ledger, data=data, reference_cost=ref, stage_cost=H, next_check=check.n + 1,
                   checks=ledger.checks + 1)


# ----------------------------------------------------------------------------- per task
def _examine(
    task: Any, K: NDArray[np.float64], cfg: TrainConfig, size: tuple[int, int], ledger: DataLedger,
    i: int, conf: float, rng: np.random.Generator,
) -> _Finding:
    """One task: excited rollouts (probe tests, ledger rows, residual tests, identification), or
    the growing probe for a task without trajectories or flagged by the residual tests."""
    f = _Finding(task.name)
    if not isinstance(task, SupportsTrajectories):
        f.soft = "returns no trajectories to identify"
        return _probe_fallback(f, task, K, cfg, rng)
    (N, L), d, k = size, task.d, task.k
    x, u, g = excited_trajectories(task, K, rollouts=N, horizon=L, input_noise=cfg.check_input_noise, rng=rng)
    f.rollouts, f.horizon = N, L
    ref = ledger.reference_cost[i]
    _probe_tests(f, g, cfg, ref)
    # the ledger's rows: each rollout cut before its first stage cost above the bound (a stopping time)
    bound = cfg.divergence_bound
    if cfg.cost_jump_factor > 0 and math.isfinite(ref):
        bound = min(bound, cfg.cost_jump_factor * ref)
    with np.errstate(invalid="ignore"):
        ok = np.logical_and.accumulate(np.isfinite(g) & (g <= bound), axis=1)
    Z, Y = np.concatenate([x[:, :-1], u], axis=2)[ok], x[:, 1:][ok]
    if not (np.all(np.isfinite(Z)) and np.all(np.isfinite(Y))):
        f.hard.append("non-finite states in the excited rollouts")
        return f
    base = ledger.data[i]
    f.data = (base if base is not None else TaskData(np.zeros((2 * d + k, 2 * d + k)), 0, 0)).add(Z, Y, N)
    full = ok.all(axis=1)
    diag = _diagnostics(x[full], u[full], conf, task.name)
    if diag is None or diag.flagged:
        f.soft = "the residual tests could not run" if diag is None else diag.message
    f.stage_cost = _stage_cost(Z, g[ok], ledger.stage_cost[i], d)
    ident = task_identification(f.data, d, confidence=conf, diagnostics=diag)
    if ident is None:
        f.lacking = "the data do not identify it (too few transitions, or a direction of [x; u] not excited)"
    else:
        from ..certify.ellipsoid import identification_model_sets

        f.record = ident.record
        Theta = np.hstack([ident.A, ident.B])
        H = f.stage_cost if f.stage_cost is not None else np.eye(d + k)
        Psi = cast("NDArray[np.float64]", f.record.noise_cov)
        Psi = 0.5 * (Psi + Psi.T)
        if not np.linalg.eigvalsh(Psi)[0] > 0:
            Psi, f.stage_cost = np.eye(d), None  # a noiseless task: no cost ratio
        f.model = LQRSystem(Theta[:, :d], Theta[:, d:], H[:d, :d], H[d:, d:], Psi, name=task.name)
        f.model_set, *f.row_sets = identification_model_sets(f.model.A, f.model.B, f.record, name=task.name)
    if f.soft and not f.hard:
        _probe_fallback(f, task, K, cfg, rng)
    return f


def _probe_tests(f: _Finding, g: NDArray[np.float64], cfg: TrainConfig, ref: float) -> None:
    """The trainer's probe tests (divergence, growth, cost jump) on the excited stage costs."""
    stage = g[:, 1:]  # t = 1 .. L-1, as the probe: the cost of x_0 is not counted
    N = stage.shape[0]
    with np.errstate(invalid="ignore"):
        diverged = ~np.all(np.isfinite(stage) & (stage <= cfg.divergence_bound), axis=1)
    if diverged.any():
        f.hard.append(f"{int(np.count_nonzero(diverged))} of {N} excited rollouts diverged")
        f.growth = f.mean_cost = math.inf
        return
    half = stage.shape[1] // 2
    f.mean_cost = float(np.mean(stage))
    f.growth = float(np.mean(stage[:, half:]) / max(float(np.mean(stage[:, :half])), 1e-300))
    if not f.growth <= cfg.growth_factor:
        f.hard.append(f"the excited rollouts' stage cost grows {f.growth:.3g}x (> {cfg.growth_factor:g})")
    if cfg.cost_jump_factor > 0 and math.isfinite(ref) and f.mean_cost > cfg.cost_jump_factor * ref:
        f.hard.append(f"mean stage cost {f.mean_cost / ref:.3g}x the current iterate's")


def _probe_fallback(
    f: _Finding, task: Any, K: NDArray[np.float64], cfg: TrainConfig, rng: np.random.Generator
) -> _Finding:
    pr = growing_probe(task, K, cfg, rng=rng.spawn(1)[0])
    f.rollouts += pr.rollouts
    f.horizon = pr.horizon
    if f.data is None:
        f.growth = pr.growth
    if not pr.passed:
        f.hard.append(f"failed the growing probe: {pr.note}")
    return f


def _diagnostics(
    x: NDArray[np.float64], u: NDArray[np.float64], conf: float, name: str
) -> ResidualDiagnostics | None:
    """The residual tests of :func:`~lqr_meta_analysis.sysid.identify` on this check's full rollouts."""
    if x.shape[0] == 0:
        return None
    try:
        return identify(x, u, confidence=conf, name=name).diagnostics
    except ValidationError:
        return None


def _stage_cost(
    Z: NDArray[np.float64], g: NDArray[np.float64], H: NDArray[np.float64] | None, d: int
) -> NDArray[np.float64] | None:
    """``H = [[Q, 0], [0, R]]`` with ``g_t = z_t^T H z_t`` on these rows (``Q >= 0``, ``R > 0``, no
    cross term, to :data:`~lqr_meta_analysis.sysid.COST_FIT_RTOL`): the ledger's ``H`` if it
    still fits, else a new fit (:func:`~lqr_meta_analysis.sysid.fit_quadratic_cost`); None if
    the stage cost is not of that form."""
    if Z.shape[0] == 0:
        return None
    norm = max(float(np.linalg.norm(g)), 1e-300)
    if H is not None and float(np.linalg.norm(np.einsum("ti,ij,tj->t", Z, H, Z) - g)) <= COST_FIT_RTOL * norm:
        return H
    fit = fit_quadratic_cost(Z[:, :d], Z[:, d:], g)
    return scipy.linalg.block_diag(*fit.matrices()) if fit.exact and fit.definite else None


# ----------------------------------------------------------------------------- certificate
def _certify(found: list[_Finding], K: NDArray[np.float64], prove: bool) -> tuple[list[bool], str]:
    """Per task whether the robust LMI holds at ``K`` over one of its sets (the isotropic one, then
    the row-wise ones; a Lyapunov-guided search on each, then the SDP on each for small tasks),
    and how it was checked (exact proof of all of them together). A task's ``model_set`` becomes
    the set that certified it."""
    from ..certify.ellipsoid import certify_gain_from_data, prove_data_certificate

    evidence: list[tuple[NDArray[np.float64], float] | None] = []
    rowwise = []
    for f in found:
        sets = [f.model_set, *f.row_sets]
        ev, chosen = None, f.model_set
        for m in sets:
            ev = _lyapunov_search(m, K)
            if ev is not None:
                chosen = m
                break
        for m in sets if ev is None and 3 * f.model_set.d + f.model_set.k <= SMALL_LMI else ():
            cert = certify_gain_from_data([m], K, prove=False)
            mg = cert.margins[0]
            if cert.status == "certified" and mg.Y is not None:
                ev, chosen = (mg.Y, mg.mu), m
                break
        if ev is not None and chosen is not f.model_set:
            f.model_set = chosen
            rowwise.append(f.name)
        evidence.append(ev)
    ok = [ev is not None for ev in evidence]
    if not found or not all(ok):
        return ok, ""
    rows = f"; row-wise sets for {rowwise}" if rowwise else ""
    if not prove:
        return ok, "re-checked in numpy" + rows
    proof = prove_data_certificate([f.model_set for f in found], K, [ev[0] for ev in evidence if ev],
                                   [ev[1] for ev in evidence if ev])
    if not proof.proved:
        return [False] * len(found), f"passed the numpy re-check but not the exact proof ({proof.reason})"
    return ok, "proved exactly" + rows


def _lyapunov_search(m: Any, K: NDArray[np.float64]) -> tuple[NDArray[np.float64], float] | None:
    """``(Y, mu)`` passing the numpy re-check of the robust LMI ``M(K, Y, mu) > 0``
    (:func:`~lqr_meta_analysis.certify.ellipsoid.robust_lmi_matrix`), with ``Y`` the identified
    closed loop's Lyapunov solution ``Y = A_K Y A_K^T + I`` and ``mu`` maximizing the concave
    ``lambda_min(M)`` on ``(0, lambda_min(Y) / lambda_max(C))``; None if none passes."""
    from ..certify.ellipsoid import recheck_margin, robust_lmi_matrix

    AK = m.A_hat - m.B_hat @ K
    if not spectral_radius_of(AK) < 1:
        return None
    Y = scipy.linalg.solve_discrete_lyapunov(AK, np.eye(m.d))
    Y = 0.5 * (Y + Y.T) / float(np.linalg.norm(Y, 2))
    c_max = float(np.linalg.eigvalsh(m.C)[-1])
    mu_max = float(np.linalg.eigvalsh(Y)[0]) / c_max if c_max > 0 else 1.0
    from scipy.optimize import minimize_scalar  # here, not at the top: ~0.3 s at start-up of every command

    res = minimize_scalar(
        lambda mu: -float(np.linalg.eigvalsh(robust_lmi_matrix(m, K, Y, mu))[0]),
        bounds=(0.0, mu_max), method="bounded", options={"xatol": 1e-9 * mu_max},
    )
    mu = float(res.x)
    return (Y, mu) if recheck_margin(robust_lmi_matrix(m, K, Y, mu)) > 0 else None


def _refuted(found: list[_Finding], K: NDArray[np.float64]) -> list[tuple[str, str]]:
    """Tasks whose identified closed loop is unstable and every model within ``eps`` too
    (:func:`~lqr_meta_analysis.certify.robust.robust_margins`)."""
    from ..certify.robust import robust_margins

    out = []
    for f in found:
        assert f.model is not None and f.record is not None
        rho = spectral_radius_of(f.model.A - f.model.B @ K)
        if not rho > 1:
            continue
        mg = robust_margins(SystemSet([f.model]), K, [f.record.eps], [f.record.confidence], [False])[0]
        if mg.refuted:
            out.append((f.name, f"the gain destabilizes every system within eps = {mg.eps:.3g} of the "
                                f"identified model of {f.name!r} (rho(A_hat - B_hat K) = {rho:.4g}, eps x "
                                f"circle gain = {mg.eps * mg.circle_gain:.3g} < 1)"))
    return out
