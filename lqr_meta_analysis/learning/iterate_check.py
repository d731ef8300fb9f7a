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
(:func:`growing_probe`): rounds of rollouts, each at least twice as long as the last; a
per-step rate ``rho_hat`` from how the mean stage cost changes between rounds, and a next
horizon of at least ``log(growth_factor) / |log rho_hat|`` (``~ c / |1 - rho_hat|``: a slow
instability must show within it), until the cost has settled within :data:`SETTLED_TOL` at
:data:`SETTLED_Z` standard errors (pass), grown by ``growth_factor`` (fail), or the horizon
would pass :data:`PROBE_HORIZON_FACTOR` times ``probe_horizon`` (fail). A gain that passes is
"not certified: passed a probe of N rollouts x L steps", never stable.

**Diagnostics without a model** (:func:`identified_cost_ratio`): ``J_i(K) / J_i*`` on the
identified model with bounds over its whole ellipsoid (robust guaranteed-cost and Riccati
dissipation inequalities with the S-procedure,
:func:`~lqr_meta_analysis.certify.ellipsoid.robust_cost_scale`).

Not in the paper: Algorithm 3 assumes its iterates stay in the common stable set (Assumption 1);
this is how a model-free run can know it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.stats
from numpy.typing import ArrayLike, NDArray

from .._core.linalg import spectral_radius_of
from .._core.validation import as_gain
from .._core.values import to_jsonable
from ..errors import FileFormatError, NotStabilizableError, NotStabilizingError, ValidationError
from ..lqr import evaluate, optimal_gain
from ..sysid.experiment import COST_FIT_RTOL, _trajectories
from ..sysid.least_squares import (
    IdentificationRecord,
    ResidualDiagnostics,
    fit_quadratic_cost,
    identification_bound,
    identify,
    row_bounds,
)
from ..systems import LQRSystem, SystemSet
from ..tasks.protocol import SupportsTrajectories
from ..tasks.task_set import as_task_set, run_rollouts
from .config import TrainConfig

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
    "check_iterate",
    "commit",
    "growing_probe",
    "identified_cost_ratio",
    "iterate_delta",
    "ledger_models",
]

#: What a check does with a task it cannot certify from data by nature (no trajectories, or
#: flagged nonlinear): ``"probe"`` accepts the gain when the growing probe passes (recorded "not
#: certified"), ``"reject"`` never accepts it.
FALLBACKS = ("probe", "reject")
#: ``format`` of :meth:`DataLedger.to_dict`.
LEDGER_FORMAT = "lqr-meta-data-ledger"
#: The growing probe stops at this many times ``probe_horizon``.
PROBE_HORIZON_FACTOR = 16
#: The growing probe passes when ``|log r| <= log(1 + SETTLED_TOL)`` holds at ``SETTLED_Z``
#: standard errors (``r``: ratio of the second-half mean stage costs of successive rounds).
SETTLED_TOL = 0.25
SETTLED_Z = 3.0
#: A round of the growing probe is at most this many times longer than the last.
ROUND_GROWTH = 4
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


# ----------------------------------------------------------------------------- the ledger
@dataclass(frozen=True, eq=False)
class TaskData:
    """Sufficient statistics of one task's transitions: the triangular factor of ``[Z, Y]``.

    Attributes
    ----------
    factor : ndarray, shape (n + d, n + d)
        Upper triangular ``F`` with ``F^T F = [Z, Y]^T [Z, Y]`` (rows ``z_t = [x_t; u_t]``,
        ``y_t = x_{t+1}``, ``n = d + k``), kept by QR updates: the Gram matrix
        ``G = F_zz^T F_zz``, the estimate ``Theta_hat^T = F_zz^{-1} F_zy`` and the residual sums of
        squares ``F_yy^T F_yy``, without the cancellation of accumulated ``sum y y^T``.
    transitions, rollouts : int
    """

    factor: NDArray[np.float64]
    transitions: int
    rollouts: int

    def add(self, Z: NDArray[np.float64], Y: NDArray[np.float64], rollouts: int) -> TaskData:
        """These statistics with the rows ``[Z, Y]`` of ``rollouts`` more rollouts added."""
        return TaskData(_qr_factor(np.vstack([self.factor, np.hstack([Z, Y])])),
                        self.transitions + Z.shape[0], self.rollouts + rollouts)

    def to_dict(self) -> dict[str, Any]:
        return {"factor": to_jsonable(self.factor), "transitions": self.transitions,
                "rollouts": self.rollouts}


def _qr_factor(M: NDArray[np.float64]) -> NDArray[np.float64]:
    R = cast("NDArray[np.float64]", np.linalg.qr(M, mode="r"))
    n = M.shape[1]
    return np.vstack([R, np.zeros((n - R.shape[0], n))]) if R.shape[0] < n else R


def _square(value: Any, size: int, name: str, what: str) -> NDArray[np.float64]:
    M = np.asarray(value, dtype=np.float64)
    if M.shape != (size, size):
        raise FileFormatError(
            f"data ledger: task {name!r} has a {what} of shape {M.shape}, expected ({size}, {size})"
        )
    return M


@dataclass(frozen=True, eq=False)
class DataLedger:
    """The data of a run's checks, per task (module docstring: every check's data, in order).

    Attributes
    ----------
    names : tuple of str
        The tasks, in the order of the task set.
    d, k : int
    data : tuple of TaskData or None
        None for a task with no data yet (or without trajectories).
    reference_cost : tuple of float
        Mean stage cost of each task's check rollouts at the last *accepted* iterate (the
        cost-jump reference; NaN before the first).
    stage_cost : tuple of ndarray or None
        Per task, the fitted ``H = diag(Q, R)`` of its stage cost ``z^T H z`` (None: not fitted
        yet, or not of that form); re-fitted only when a check's rollouts leave it.
    next_check : int
        The smallest check index :func:`check_iterate` may use (each index once: union bound).
    checks : int
        Checks recorded.
    """

    names: tuple[str, ...]
    d: int
    k: int
    data: tuple[TaskData | None, ...]
    reference_cost: tuple[float, ...]
    stage_cost: tuple[NDArray[np.float64] | None, ...]
    next_check: int = 0
    checks: int = 0

    @classmethod
    def empty(cls, tasks: object) -> DataLedger:
        """A ledger without data for ``tasks`` (what :func:`~lqr_meta_analysis.tasks.as_task_set` takes)."""
        T = as_task_set(tasks)
        return cls(tuple(T.names), T.d, T.k, (None,) * len(T), (math.nan,) * len(T), (None,) * len(T))

    @property
    def transitions(self) -> tuple[int, ...]:
        return tuple(0 if t is None else t.transitions for t in self.data)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (a checkpoint entry): ``(n + d)^2`` numbers per task."""
        return {
            "format": LEDGER_FORMAT,
            "version": 1,
            "names": list(self.names),
            "d": self.d,
            "k": self.k,
            "tasks": [None if t is None else t.to_dict() for t in self.data],
            "reference_cost": to_jsonable(list(self.reference_cost)),
            "stage_cost": [None if H is None else to_jsonable(H) for H in self.stage_cost],
            "next_check": self.next_check,
            "checks": self.checks,
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> DataLedger:
        """Inverse of :meth:`to_dict` (floats round-trip exactly through JSON).

        Raises
        ------
        FileFormatError
            Not a ledger, or a task's factor of the wrong shape.
        """
        if not isinstance(doc, dict) or doc.get("format") != LEDGER_FORMAT or doc.get("version") != 1:
            raise FileFormatError(f"data ledger: expected format {LEDGER_FORMAT!r} version 1")
        try:
            d, k, names = int(doc["d"]), int(doc["k"]), tuple(str(s) for s in doc["names"])
            data = tuple(
                None if t is None else TaskData(_square(t["factor"], 2 * d + k, name, "factor"),
                                                int(t["transitions"]), int(t["rollouts"]))
                for name, t in zip(names, doc["tasks"], strict=True)
            )
            H = tuple(None if h is None else _square(h, d + k, name, "stage cost")
                      for name, h in zip(names, doc["stage_cost"], strict=True))
            ref = tuple(math.nan if c is None else float(c) for c in doc["reference_cost"])
            return cls(names, d, k, data, ref, H, int(doc["next_check"]), int(doc["checks"]))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, FileFormatError):
                raise
            raise FileFormatError(f"data ledger: missing or malformed field ({exc})") from None


# ----------------------------------------------------------------------------- cost diagnostics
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


# ----------------------------------------------------------------------------- the growing probe
@dataclass(frozen=True)
class ProbeOutcome:
    """Result of :func:`growing_probe` on one task.

    Attributes
    ----------
    passed : bool
    rollouts : int
        Rollouts run (all rounds).
    horizon : int
        Length of the last round's rollouts.
    growth : float
        Second-half over first-half mean stage cost in the last round (``inf`` if diverged).
    note : str
        Why it failed ("" if it passed).
    """

    passed: bool
    rollouts: int
    horizon: int
    growth: float
    note: str = ""


def growing_probe(
    task: Any, K: NDArray[np.float64], config: TrainConfig, *, rng: np.random.Generator | int | None
) -> ProbeOutcome:
    """A rollout probe of ``K`` whose horizon grows with its own growth estimate (module docstring).

    Rounds of ``probe_rollouts`` rollouts through :func:`~lqr_meta_analysis.tasks.run_rollouts`
    (any task), the first of ``probe_horizon`` steps. Round ``j`` fails on a diverged rollout or a
    growth ``g_j`` (mean stage cost over the second half over the first) above
    ``growth_factor``. From the second round on, ``r_j`` is the ratio of the second-half mean
    costs of rounds ``j`` and ``j - 1`` (windows after the first round's transient): the probe
    passes once ``|log r_j| + SETTLED_Z se(log r_j) <= log(1 + SETTLED_TOL)``. Else the next
    horizon is ``log(growth_factor) / |log rho_hat|`` (an instability at that rate grows the cost
    ``growth_factor`` times within it), kept between ``2 L`` and ``ROUND_GROWTH L``, with the
    per-step rate ``log rho_hat = (2/3) log r_j / (L_j - L_{j-1})`` (window centers ``3 L / 4``
    apart by ``3 (L_j - L_{j-1}) / 4``, cost ``~ rho^{2t}``; ``log g_0 / L_0`` after the first
    round). It fails when the horizon would pass :data:`PROBE_HORIZON_FACTOR` times
    ``probe_horizon``. Round ``j`` draws from ``rng.spawn(...)[j]``.

    Not in the paper (keeps the iterates of Algorithm 3 in the stable set of Assumption 1).
    """
    N, L = config.probe_rollouts, config.probe_horizon
    L_max = PROBE_HORIZON_FACTOR * L
    streams = np.random.default_rng(rng).spawn(2 + int(math.log2(PROBE_HORIZON_FACTOR)))
    tol = math.log1p(SETTLED_TOL)
    total, prev = 0, None
    for stream in streams:
        out = run_rollouts(task, np.broadcast_to(K, (N, *K.shape)), horizon=L, rng=stream,
                           divergence_bound=config.divergence_bound)
        total += N
        if out.n_diverged:
            return ProbeOutcome(False, total, L, math.inf,
                                f"{out.n_diverged} of {N} rollouts of {L} steps diverged")
        half = L // 2
        late = out.late_costs
        first = (L * out.costs - (L - half) * late) / half
        ml = max(float(np.mean(late)), 1e-300)
        g = ml / max(float(np.mean(first)), 1e-300)
        if not g <= config.growth_factor:
            return ProbeOutcome(False, total, L, g, f"the stage cost grows {g:.3g}x within {L} steps")
        rel_var = float(np.var(late, ddof=1)) / ml**2 / N if N > 1 else math.inf
        if prev is None:
            rate = abs(math.log(g)) / L
        else:
            L_prev, ml_prev, var_prev = prev
            lr = math.log(ml / ml_prev)
            if abs(lr) + SETTLED_Z * math.sqrt(rel_var + var_prev) <= tol:
                return ProbeOutcome(True, total, L, g)
            rate = 2.0 * abs(lr) / (3.0 * (L - L_prev))
        if L >= L_max:
            break
        prev = (L, ml, rel_var)
        need = math.ceil(math.log(config.growth_factor) / rate) if rate > 0 else L_max
        L = min(max(2 * L, min(need, ROUND_GROWTH * L)), L_max)
    return ProbeOutcome(False, total, L, g,
                        f"the stage cost did not settle within {L} steps (growth {g:.3g}x)")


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
    model_set: Any = None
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
    T = as_task_set(tasks)
    K = as_gain(K, T.k, T.d)
    if fallback not in FALLBACKS:
        raise ValidationError(f"fallback = {fallback!r}, expected one of {FALLBACKS}")
    if (ledger.names, ledger.d, ledger.k) != (tuple(T.names), T.d, T.k):
        raise ValidationError(
            f"data ledger: kept for tasks {list(ledger.names)} ({ledger.d}, {ledger.k}), "
            f"but checking tasks {T.names} ({T.d}, {T.k})"
        )
    delta = iterate_delta(n, config.check_confidence)
    if n < ledger.next_check:
        raise ValidationError(
            f"check index n = {n} was used already (the ledger's next index is {ledger.next_check}): "
            "every check of a run needs its own n for the union bound"
        )
    per_task = 1.0 - delta / len(T)
    streams = np.random.default_rng(rng).spawn(len(T))
    found = [_examine(task, K, config, ledger, i, per_task, s)
             for i, (task, s) in enumerate(zip(T, streams, strict=True))]
    certifiable = [f for f in found if f.model_set is not None and not (f.hard or f.soft or f.lacking)]
    passed, how = _certify(certifiable, K, prove if prove is not None else 3 * T.d + T.k <= SMALL_LMI)
    for f, ok in zip(certifiable, passed, strict=True):
        if not ok:
            rho = spectral_radius_of(f.model.A - f.model.B @ K) if f.model is not None else math.nan
            f.lacking = (f"the data ({f.data.transitions if f.data else 0} transitions) do not certify it "
                         f"(identified closed loop rho = {rho:.4g}{'; ' + how if how else ''})")
    refuted = _refuted([f for f in found if f.model is not None and not f.soft], K)
    status, accept, confidence, statement = _verdict(found, refuted, n, delta, per_task, how, config,
                                                     fallback)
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
    found: list[_Finding], refuted: list[tuple[str, str]], n: int, delta: float, per_task: float,
    how: str, cfg: TrainConfig, fallback: str,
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
            f"certified from data at confidence {1.0 - delta:.4g} (check {n}, delta_n = {delta:.3g}; "
            f"ellipsoid LMI, {how}; {cfg.probe_rollouts} rollouts x {cfg.probe_horizon} steps per task "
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


def ledger_models(ledger: DataLedger) -> SystemSet | None:
    """The least-squares models ``[A_hat_i, B_hat_i]`` of the ledger's data (identity costs and
    noise: only ``A``, ``B`` are estimated), None unless every task has identifying data.

    A function of the ledger alone, so a resumed run sees the same models.
    """
    models = []
    for name, data in zip(ledger.names, ledger.data, strict=True):
        pooled = None if data is None else _pooled_record(data, None, 0.5, ledger.d)
        if pooled is None:
            return None
        Theta, d = pooled[0], ledger.d
        A, B = Theta[:, :d], Theta[:, d:]
        models.append(LQRSystem(A, B, np.eye(d), np.eye(ledger.k), np.eye(d), name=name))
    return SystemSet(models)


# ----------------------------------------------------------------------------- per task
def _examine(
    task: Any, K: NDArray[np.float64], cfg: TrainConfig, ledger: DataLedger, i: int, conf: float,
    rng: np.random.Generator,
) -> _Finding:
    """One task: excited rollouts (probe tests, ledger rows, residual tests, identification), or
    the growing probe for a task without trajectories or flagged by the residual tests."""
    f = _Finding(task.name)
    if not isinstance(task, SupportsTrajectories):
        f.soft = "returns no trajectories to identify"
        return _probe_fallback(f, task, K, cfg, rng)
    N, L, d, k = cfg.probe_rollouts, cfg.probe_horizon, task.d, task.k
    x, u, g = _trajectories(task, K, rollouts=N, horizon=L, input_noise=cfg.check_input_noise, rng=rng)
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
    pooled = _pooled_record(f.data, diag, conf, d)
    if pooled is None:
        f.lacking = "the data do not identify it (too few transitions, or a direction of [x; u] not excited)"
    else:
        from ..certify.ellipsoid import model_set_from_identification

        Theta, f.record = pooled
        H = f.stage_cost if f.stage_cost is not None else np.eye(d + k)
        Psi = cast("NDArray[np.float64]", f.record.noise_cov)
        Psi = 0.5 * (Psi + Psi.T)
        if not np.linalg.eigvalsh(Psi)[0] > 0:
            Psi, f.stage_cost = np.eye(d), None  # a noiseless task: no cost ratio
        f.model = LQRSystem(Theta[:, :d], Theta[:, d:], H[:d, :d], H[d:, d:], Psi, name=task.name)
        f.model_set = model_set_from_identification(f.model.A, f.model.B, f.record, name=task.name)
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


def _pooled_record(
    data: TaskData, diag: ResidualDiagnostics | None, conf: float, d: int
) -> tuple[NDArray[np.float64], IdentificationRecord] | None:
    """``[A_hat, B_hat]`` and the bound of :func:`~lqr_meta_analysis.sysid.identify` (unknown noise:
    ``Psi_jj`` replaced by its chi-square upper limit, bound at ``delta / 2``) from the ledger's
    factor; None if the data do not identify the task."""
    F = data.factor
    n = F.shape[0] - d
    Fzz, Fzy, Fyy = F[:n, :n], F[:n, n:], F[n:, n:]
    G = Fzz.T @ Fzz
    w = np.linalg.eigvalsh(G)
    T = data.transitions
    if T <= n or not w[0] > 1e-12 * max(w[-1], 1e-300):
        return None
    RSS = Fyy.T @ Fyy
    delta = 1.0 - conf
    noise_diag = np.diag(RSS) / scipy.stats.chi2.ppf(delta / (2 * d), T - n)
    eps, lam = identification_bound(G, noise_diag, delta=delta / 2)
    if not math.isfinite(lam):
        return None
    metric = G @ np.linalg.solve(G + lam * np.eye(n), G)
    record = IdentificationRecord(
        eps=eps, confidence=conf, samples=T, noise_cov=RSS / (T - n), noise_known=False,
        gram_min_eig=float(w[0]), diagnostics=diag, metric=0.5 * (metric + metric.T),
        gamma=float(np.sum(row_bounds(G, noise_diag, lam, delta=delta / 2))),
    )
    return scipy.linalg.solve_triangular(Fzz, Fzy).T, record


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
    scale = max(float(np.linalg.norm(fit.Q, 2)), float(np.linalg.norm(fit.R, 2)), 1e-300)
    Q, R = 0.5 * (fit.Q + fit.Q.T), 0.5 * (fit.R + fit.R.T)
    q_min, r_min = float(np.linalg.eigvalsh(Q)[0]), float(np.linalg.eigvalsh(R)[0])
    if not (fit.relative_residual <= COST_FIT_RTOL and fit.cross_norm <= COST_FIT_RTOL * scale
            and q_min >= -COST_FIT_RTOL * scale and r_min > COST_FIT_RTOL * scale):
        return None
    return scipy.linalg.block_diag(Q + max(0.0, -q_min) * np.eye(d), R)


# ----------------------------------------------------------------------------- certificate
def _certify(found: list[_Finding], K: NDArray[np.float64], prove: bool) -> tuple[list[bool], str]:
    """Per task whether the robust LMI holds at ``K`` (a Lyapunov-guided search, then the SDP for
    small tasks), and how it was checked (exact proof of all of them together)."""
    from ..certify.ellipsoid import certify_gain_from_data, prove_data_certificate

    evidence: list[tuple[NDArray[np.float64], float] | None] = []
    for f in found:
        ev = _lyapunov_search(f.model_set, K)
        m = f.model_set
        if ev is None and 3 * m.d + m.k <= SMALL_LMI:
            cert = certify_gain_from_data([m], K, prove=False)
            mg = cert.margins[0]
            ev = (mg.Y, mg.mu) if cert.status == "certified" and mg.Y is not None else None
        evidence.append(ev)
    ok = [ev is not None for ev in evidence]
    if not found or not all(ok):
        return ok, ""
    if not prove:
        return ok, "re-checked in numpy"
    proof = prove_data_certificate([f.model_set for f in found], K, [ev[0] for ev in evidence if ev],
                                   [ev[1] for ev in evidence if ev])
    if not proof.proved:
        return [False] * len(found), f"passed the numpy re-check but not the exact proof ({proof.reason})"
    return ok, "proved exactly"


def _lyapunov_search(m: Any, K: NDArray[np.float64]) -> tuple[NDArray[np.float64], float] | None:
    """``(Y, mu)`` passing the numpy re-check of the robust LMI ``M(K, Y, mu) > 0``
    (:func:`~lqr_meta_analysis.certify.ellipsoid.robust_lmi_matrix`), with ``Y`` the identified
    closed loop's Lyapunov solution ``Y = A_K Y A_K^T + I`` and ``mu`` maximizing the concave
    ``lambda_min(M)`` on ``(0, lambda_min(Y) / lambda_max(C))``; None if none passes."""
    from ..certify.ellipsoid import _recheck, robust_lmi_matrix

    AK = m.A_hat - m.B_hat @ K
    if not spectral_radius_of(AK) < 1:
        return None
    Y = scipy.linalg.solve_discrete_lyapunov(AK, np.eye(m.d))
    Y = 0.5 * (Y + Y.T) / float(np.linalg.norm(Y, 2))
    c_max = float(np.linalg.eigvalsh(m.C)[-1])
    mu_max = float(np.linalg.eigvalsh(Y)[0]) / c_max if c_max > 0 else 1.0
    res = scipy.optimize.minimize_scalar(
        lambda mu: -float(np.linalg.eigvalsh(robust_lmi_matrix(m, K, Y, mu))[0]),
        bounds=(0.0, mu_max), method="bounded", options={"xatol": 1e-9 * mu_max},
    )
    mu = float(res.x)
    return (Y, mu) if _recheck(robust_lmi_matrix(m, K, Y, mu)) > 0 else None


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
