"""A start worth taking: the best certified common gain for cost (``recommended_start`` of a check).

The witness of :func:`~.stabilizer.certify_common_stabilizer` maximizes a stability margin, so
its cost ratios ``J_i(K) / J_i*`` can be large (58-75 on a wind-turbine family). A check
therefore also recommends where to *start training*: among the certified common stabilizers
it has, the one with the lowest mean cost ratio

.. math:: \\bar r(K) = \\sum_i p_i \\, J_i(K) / J_i^*

(the weighted mean of the ratios of Section VI's metric; ties broken by the meta-objective
``L(K)`` of eq. (obj)). The candidates are

* the **witness** itself (already certified, and proved when the check's exact step proved it);
* the **stationary point of L** found by the Assumption 1.2 stage
  (:func:`~.stationary.check_stationary_point`; its last iterate when the descent stopped early);
* a **cost descent**: :data:`COST_DESCENT_ITERATIONS` truncated-Newton iterations with Armijo
  backtracking on ``\\bar r`` from the better of the two, with exact gradients and Hessian-vector
  products. ``\\bar r(K) = c\\, \\mathcal{L}_w(K)`` is the meta-objective at ``eta = 0`` of the
  same systems with weights ``w_i \\propto p_i / J_i^*`` (``c = \\sum_i p_i / J_i^*``), so the
  descent is :func:`~.stationary.check_stationary_point` on that set: every trial gain is
  stabilizing or rejected.

A candidate becomes the recommendation only when it is certified the way the witness is: the
common contraction factor and Lyapunov matrices of :func:`~.stabilizer.certified_decay_rate`
(or the plain Stein certificate), re-checked in numpy by :func:`~.verify.verify_common_stabilizer`,
and, when the witness is proved exactly, proved by
:func:`~.proof.prove_common_stabilizer` (the recommended gain is then the rounded gain that was
proved, exactly representable in float64, and re-checked in numpy again). Candidates are tried
best first; a failed re-check or proof moves on to the next, and the witness is always last in
line, so the recommended start never has a higher mean cost ratio than the witness.

The stage is deterministic and bounded by work, not seconds: at most
:data:`COST_DESCENT_ITERATIONS` Newton iterations (each at most ``CG_MAX_ITER`` Hessian-vector
products per system and ``MAX_BACKTRACK`` trial evaluations, :mod:`.stationary`), one exact proof
per candidate (at most three precisions each) and one run of
:func:`~.lemma1.safe_step_sizes` at the recommended start (reused from the check when the
witness is recommended; at another start without the real stability radius, which the steps do
not use, so ``steps.per_system[i].real_stability_radius`` is NaN there).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._core.values import fields_jsonable
from ..errors import NotStabilizingError
from ..lqr import evaluate
from ..maml import meta_gradient, meta_objective, optimal_costs
from ..systems import SystemSet, as_system_set
from .certificate import Proof
from .lemma1 import StepSizeRecommendation, safe_step_sizes, step_radii
from .proof import prove_common_stabilizer
from .stabilizer import StabilizerCertificate, lyapunov_evidence
from .stationary import StationaryPointResult, check_stationary_point
from .verify import verify_common_stabilizer

__all__ = ["COST_DESCENT_ITERATIONS", "SOURCES", "StartCandidate", "StartRecommendation", "recommend_start"]

#: Truncated-Newton iterations of the cost descent (the work bound of this stage).
COST_DESCENT_ITERATIONS = 30
#: The cost descent stops once ``||grad r(K)||_F`` is this fraction of its value at the start.
COST_DESCENT_RTOL = 1e-6
#: Where a candidate comes from, in the order they are built.
SOURCES = ("witness", "stationary_point", "cost_descent")


@dataclass(frozen=True)
class StartCandidate:
    """One candidate start (schema ``recommended_start.candidates[j]``).

    Attributes
    ----------
    source : str
        One of :data:`SOURCES`.
    status : str
        ``"recommended"``, ``"certified"`` (passed but ranked below the recommendation),
        ``"not tried"`` (ranked below the recommendation, so not proved), ``"rejected"`` (a
        re-check, the proof or ``L`` failed: ``reason`` says which) or ``"unavailable"``.
    reason : str
    gain : ndarray or None
    cost_ratios : tuple of float or None
        ``J_i(K) / J_i*`` per system.
    mean_cost_ratio : float or None
        ``sum_i p_i J_i(K) / J_i*``.
    objective : float or None
        ``L(K)`` at the check's ``eta`` (None where an adapted gain is not stabilizing).
    max_rho : float or None
    """

    source: str
    status: str
    reason: str
    gain: NDArray[np.float64] | None = None
    cost_ratios: tuple[float, ...] | None = None
    mean_cost_ratio: float | None = None
    objective: float | None = None
    max_rho: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return fields_jsonable(self)


@dataclass(frozen=True)
class StartRecommendation:
    """The recommended start of training (schema ``recommended_start``).

    Attributes
    ----------
    source : str
        Which candidate (:data:`SOURCES`) was recommended.
    gain : ndarray, shape (k, d)
        ``K_start``; when ``proof.verdict == "proved"`` exactly the gain that was proved.
    cost_ratios : tuple of float
        ``J_i(K_start) / J_i*`` per system, in system order.
    mean_cost_ratio : float
        ``sum_i p_i J_i(K_start) / J_i*``.
    witness_mean_cost_ratio : float
        The same at the witness.
    objective, witness_objective : float or None
        ``L`` at ``K_start`` and at the witness (eq. (obj), the check's ``eta``).
    max_rho : float
        ``max_i rho(A_i - B_i K_start)`` (numpy re-check).
    decay_rate : float or None
        Certified common contraction factor at ``K_start``.
    proof : Proof
        How ``K_start`` is certified: ``"proved"`` (exact rational arithmetic, the witness's
        machinery) or ``"certified"`` (numpy re-check with margin), with the reason.
    steps : StepSizeRecommendation or None
        :func:`~.lemma1.safe_step_sizes` at ``K_start`` (None: ``reasons["steps"]``).
    why : str
    candidates : tuple of StartCandidate
    work : dict
        ``cost_descent_iterations`` (and its bound ``cost_descent_max_iterations``),
        ``proofs`` (exact proofs attempted), ``step_size_runs`` (0 when the witness's steps
        were reused).
    reasons : dict
    """

    source: str
    gain: NDArray[np.float64]
    cost_ratios: tuple[float, ...]
    mean_cost_ratio: float
    witness_mean_cost_ratio: float
    objective: float | None
    witness_objective: float | None
    max_rho: float
    decay_rate: float | None
    proof: Proof
    steps: StepSizeRecommendation | None
    why: str
    candidates: tuple[StartCandidate, ...]
    work: Mapping[str, int] = field(default_factory=dict)
    reasons: Mapping[str, str] = field(default_factory=dict)

    @property
    def proved(self) -> bool:
        return self.proof.proved

    def to_dict(self) -> dict[str, Any]:
        return fields_jsonable(self)


@dataclass(frozen=True)
class _Scored:
    """A stabilizing candidate gain with its cost ratios and ``L``."""

    source: str
    K: NDArray[np.float64]
    ratios: tuple[float, ...]
    mean: float
    L: float | None
    max_rho: float

    def key(self) -> tuple[float, float]:
        return (self.mean, math.inf if self.L is None else self.L)

    def candidate(self, status: str, reason: str) -> StartCandidate:
        return StartCandidate(source=self.source, status=status, reason=reason, gain=self.K,
                              cost_ratios=self.ratios, mean_cost_ratio=self.mean, objective=self.L,
                              max_rho=self.max_rho)


def _score(S: SystemSet, source: str, K: NDArray[np.float64], J_star: NDArray[np.float64],
           eta: float) -> _Scored:
    """Cost ratios, their weighted mean and ``L(K)``; raises NotStabilizingError."""
    cls = [evaluate(s, K) for s in S]
    ratios = np.array([cl.cost for cl in cls]) / J_star
    try:
        L: float | None = meta_objective(S, K, eta)
    except NotStabilizingError:  # an adapted gain is not stabilizing: L is undefined there
        L = None
    return _Scored(source, K, tuple(float(x) for x in ratios), float(S.weights @ ratios), L,
                   max(cl.rho for cl in cls))


def _cost_descent(
    S: SystemSet, K0: NDArray[np.float64], J_star: NDArray[np.float64]
) -> StationaryPointResult:
    """Truncated-Newton descent on ``sum_i p_i J_i(K) / J_i*`` from ``K0`` (module docstring)."""
    S_w = SystemSet(list(S), weights=S.weights / J_star, name=S.name)
    g0 = float(np.linalg.norm(meta_gradient(S_w, K0, 0.0)))
    tol = max(COST_DESCENT_RTOL * g0, np.finfo(np.float64).tiny)
    return check_stationary_point(S_w, K0, 0.0, tol=tol, max_iter=COST_DESCENT_ITERATIONS)


def _certify(
    S: SystemSet, K: NDArray[np.float64], *, margin: float, exact: bool
) -> tuple[NDArray[np.float64] | None, Proof | None, float | None, str]:
    """Certify ``K`` as the witness is certified: ``(K_certified, proof, gamma, reason)``, with
    ``K_certified`` None when the numpy re-check or the exact proof fails."""
    P, gamma, chk = lyapunov_evidence(S, K, margin=margin)  # as the witness (stabilizer._verdict)
    if P is None or not chk.ok:
        return None, None, None, "numpy re-check failed: " + ("; ".join(chk.reasons) or "not stabilizing")
    if not exact:
        reason = (f"re-checked in numpy: Lyapunov matrices P_i with Cholesky margin {margin:g}"
                  + (f", common contraction gamma = {gamma:.6g}" if gamma is not None else ""))
        return K, Proof("certified", reason, "common_stabilizer", None, 0.0), gamma, reason
    # the exact step of the witness; its attempts (at most three precisions) bound the work
    ex = prove_common_stabilizer(S, K, P, gamma, time_budget=math.inf)
    if not ex.proved or ex.K is None:
        return None, None, None, f"not proved exactly: {ex.reason}"
    K_exact = np.array([[float(x) for x in row] for row in ex.K])  # dyadic: exact in float64
    chk = verify_common_stabilizer(S, K_exact, margin=margin)
    if not chk.ok:
        return None, None, None, "the proved gain failed the numpy re-check: " + "; ".join(chk.reasons)
    proof = Proof("proved", ex.reason, "common_stabilizer", ex.stabilizer_block(), ex.seconds, ex)
    return K_exact, proof, None if ex.gamma is None else float(ex.gamma), ex.reason


def recommend_start(
    systems,
    witness: StabilizerCertificate,
    *,
    eta: float,
    stationary: StationaryPointResult | None = None,
    steps: StepSizeRecommendation | None = None,
    rng: np.random.Generator | int | None = None,
) -> StartRecommendation:
    """The certified common gain with the lowest mean cost ratio, and the steps there.

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    witness : StabilizerCertificate
        A certified verdict (``status == "certified"``, with ``K`` and ``P``); its ``proof``
        says whether candidates must be proved exactly.
    eta : float
        Inner step of ``L`` (eq. (obj)) for the tie-break and for the steps at the start.
    stationary : StationaryPointResult, optional
        The Assumption 1.2 stage of the check; its ``K`` is a candidate.
    steps : StepSizeRecommendation, optional
        :func:`~.lemma1.safe_step_sizes` at the witness, reused when the witness is recommended.
    rng : Generator, int or None
        Accepted for a uniform interface; the stage is deterministic.

    Returns
    -------
    StartRecommendation
        The witness when no other candidate has a lower mean cost ratio and passes its
        certification; ``candidates`` says what each candidate was and why it was not taken.

    Raises
    ------
    ValueError
        The witness is not a certified common stabilizer, or ``eta`` is not finite and >= 0.

    References
    ----------
    Pan & Zhu, Section VI (the cost-ratio metric), eq. (obj) (``L``), Assumption 1.1 (a common
    stabilizer) and Lemma 1 (the steps). Choosing the start by cost is not in the paper.

    Examples
    --------
    Three copies of one system: the stationary point of ``L`` and the minimizer of the mean cost
    ratio are the LQR gain ``K*`` (mean ratio 1).

    >>> from lqr_meta_analysis import LQRSystem, SystemSet
    >>> from lqr_meta_analysis.certify import certify_common_stabilizer
    >>> s = LQRSystem([[0.9, 0.2], [0.0, 0.7]], [[1.0], [0.5]])
    >>> S = SystemSet([s.replace(name=n) for n in "abc"])
    >>> start = recommend_start(S, certify_common_stabilizer(S, rng=0), eta=1e-3)
    >>> start.source, round(start.mean_cost_ratio, 9), start.proof.verdict
    ('cost_descent', 1.0, 'proved')
    """
    np.random.default_rng(rng)  # deterministic; rng accepted for a uniform interface
    S = as_system_set(systems)
    eta = float(eta)
    if not (np.isfinite(eta) and eta >= 0):
        raise ValueError(f"inner step eta must be finite and >= 0, got {eta!r}")
    if witness.status != "certified" or witness.K is None:
        raise ValueError(f"witness: expected a certified common stabilizer, got status {witness.status!r}")
    J_star = optimal_costs(S)
    W = _score(S, "witness", np.asarray(witness.K, dtype=np.float64), J_star, eta)
    exact = witness.proof is not None and witness.proof.proved
    margin = float(witness.margin)
    unscored: dict[str, StartCandidate] = {}
    scored: list[_Scored] = [W]

    def add(source: str, K: NDArray[np.float64] | None, why_none: str) -> None:
        if K is None:
            unscored[source] = StartCandidate(source, "unavailable", why_none)
            return
        try:
            c = _score(S, source, K, J_star, eta)
        except NotStabilizingError as exc:
            unscored[source] = StartCandidate(source, "rejected", f"not stabilizing: {exc}", gain=K)
            return
        if c.L is None and W.L is not None:
            unscored[source] = c.candidate("rejected", f"L is undefined at eta = {eta:g} (an adapted gain "
                                                       "K - eta grad J_i(K) is not stabilizing)")
            return
        scored.append(c)

    if stationary is None:
        add("stationary_point", None, "the Assumption 1.2 stage did not run")
    else:
        add("stationary_point", stationary.K, f"the Assumption 1.2 stage has no gain: {stationary.message}")
    start = min(scored, key=_Scored.key)
    descent = _cost_descent(S, start.K, J_star)
    iterations = descent.iterations
    add("cost_descent", descent.K if iterations > 0 else None,
        f"no descent step from the {start.source}: {descent.message}")

    ranked = sorted(scored, key=_Scored.key)
    notes: dict[str, StartCandidate] = {}
    chosen: tuple[_Scored, Proof, float | None] | None = None
    proofs = 0
    for c in ranked:
        if chosen is not None:
            notes[c.source] = c.candidate("not tried" if c.source != "witness" else "certified",
                                          f"mean cost ratio {c.mean:.6g} is not the lowest")
            continue
        if c.source == "witness":
            unproved = f"the witness of {witness.method}, re-checked in numpy (no exact step was run)"
            proof = witness.proof or Proof("certified", unproved, "common_stabilizer", None, 0.0)
            chosen = (c, proof, witness.decay_rate)
            continue
        proofs += int(exact)
        K_cert, proof_c, gamma, reason = _certify(S, c.K, margin=margin, exact=exact)
        if K_cert is None or proof_c is None:
            notes[c.source] = c.candidate("rejected", reason)
            continue
        c = _score(S, c.source, K_cert, J_star, eta)  # at the proved (rounded) gain
        if c.key() > W.key():
            notes[c.source] = c.candidate("rejected", "after rounding to the proved gain its mean cost "
                                                      "ratio is above the witness's")
            continue
        chosen = (c, proof_c, gamma)
    assert chosen is not None  # the witness is always ranked
    best, proof, gamma = chosen
    notes[best.source] = best.candidate("recommended", proof.reason)

    reasons: dict[str, str] = {}
    rec = steps if best.source == "witness" else None
    runs = 0
    if rec is None:
        runs = 1
        try:
            # the radii the steps need, without the real stability radius (only reported there)
            radii = [step_radii(s, best.K, direction=-evaluate(s, best.K).gradient, real=False) for s in S]
            rec = safe_step_sizes(S, best.K, eta=eta, radii=radii)
        except ValueError as exc:  # NotStabilizingError, an undefined bound
            reasons["steps"] = f"{type(exc).__name__}: {exc}"
    candidates = tuple(notes.get(src) or unscored[src] for src in SOURCES if src in notes or src in unscored)
    how = "proved in exact rational arithmetic" if proof.proved else "certified by the numpy re-check"
    L_txt = "undefined" if best.L is None else f"{best.L:.6g}"
    WL_txt = "undefined" if W.L is None else f"{W.L:.6g}"
    why = (f"the {best.source.replace('_', ' ')} has the lowest mean J_i(K)/J_i* of the certified candidates "
           f"({best.mean:.6g}, against {W.mean:.6g} at the witness; L = {L_txt} against {WL_txt}), and it "
           f"stabilizes every system (max rho = {best.max_rho:.6g}, {how})")
    if best.source == "stationary_point" and stationary is not None and stationary.status != "certified":
        why += "; it is the last iterate of the Assumption 1.2 descent, not certified stationary"
    if best.source == "witness":
        why = (f"the witness: no other candidate has a lower mean J_i(K)/J_i* ({W.mean:.6g}) and passes the "
               "witness's certification")
    return StartRecommendation(
        source=best.source, gain=best.K, cost_ratios=best.ratios, mean_cost_ratio=best.mean,
        witness_mean_cost_ratio=W.mean, objective=best.L, witness_objective=W.L, max_rho=best.max_rho,
        decay_rate=gamma, proof=proof, steps=rec, why=why, candidates=candidates,
        work={"cost_descent_iterations": iterations, "cost_descent_max_iterations": COST_DESCENT_ITERATIONS,
              "proofs": proofs, "step_size_runs": runs},
        reasons=reasons,
    )
