"""The meta-learnability checker behind ``lqr-meta check`` (Assumption 1, Lemmas 1, 3, 4).

:func:`check_meta_learnability` composes the certificates of :mod:`lqr_meta_analysis.certify`
into one :class:`CheckResult`, whose :meth:`CheckResult.to_dict` is the ``lqr-meta/check``
JSON, version 1 (documented field by field in ``docs/check-schema.md``):

1. **Assumption 1.1** (common stabilizer): a candidate ``gain``, if given, is checked first in
   numpy; then :func:`~lqr_meta_analysis.certify.stabilizer.certify_common_stabilizer` decides
   (the candidate is handed to it: re-checked as ``given_gain`` and used as a start of the local
   search, also when it fails). Its status is the verdict.
2. Per system: open-loop ``rho(A_i)``, stabilizability (PBH rank test), ``J_i*`` and ``K_i*``
   (DARE), and at the witness ``K``: ``rho(A_i - B_i K)``, the eigenvalue range of the
   certifying Lyapunov matrix ``P_i``, ``J_i(K)``, the Lemma 1 radii and the Lemma 3 check.
3. For the set, at the witness: Lemma 1 (the smallest radii), Lemma 4 at the given ``eta``,
   **Assumption 1.2** (a stationary point of the meta-objective inside the intersection, found by
   exact meta-gradient descent from the witness), and the recommended ZO radius ``r``, inner step
   ``eta`` and meta step ``alpha`` with the reason; and where to start training: the certified
   common gain with the lowest mean cost ratio, with its proof and the steps there
   (:func:`~lqr_meta_analysis.certify.start_gain.recommend_start`, the ``recommended_start`` entry).
4. When the given ``gain`` stabilizes every system (training would start there): the Lemma 1
   radii, Lemma 3, Lemma 4 and the recommended steps at that gain too (:class:`GainEvaluation`,
   the ``at_gain`` entry), beside the witness values.
5. Unless switched off (:attr:`CheckOptions.counterexamples`, off in the ``quick`` preset), a
   short counterexample search for the Lemma 3/4 bounds.

How hard each stage tries is one :class:`~lqr_meta_analysis.certify.options.CheckOptions` value
(``CheckOptions()`` a full check, ``CheckOptions.quick()`` the ``--quick`` preset), passed down
to the stages.

The verdict is the status of Assumption 1.1 only, the part of Assumption 1 that can be proved
or refuted with a certificate. Assumption 1.2 is reported (``stationary_point``) but does not
change the verdict: a numerically found stationary point is evidence, not a certificate.

For a refuted or inconclusive verdict there is no witness: every entry that needs one is
``None`` together with a ``*_reason`` string, and the message says what was tried and what the
user could change.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.display import NotebookDisplay
from .._core.linalg import spectral_radius_of
from .._core.validation import as_gain
from .._core.values import fields_jsonable, ratio, to_jsonable
from ..lqr import ClosedLoop, evaluate, optimal_gain
from ..systems import LQRSystem, SystemSet, as_system_set
from .certificate import Proof
from .hessian_bounds import CounterexampleSearch, Lemma3Check, Lemma4Check
from .lemma1 import StepRadii, StepSizeRecommendation
from .options import CheckOptions
from .proof import PROOF_BUDGET
from .stabilizer import StabilizerCertificate
from .start_gain import StartRecommendation, recommend_start
from .stationary import StationaryPointResult
from .verify import Verification

__all__ = [
    "CandidateGain",
    "CheckOptions",
    "CheckResult",
    "GainEvaluation",
    "GainSystemCheck",
    "Recommended",
    "SetLemma1",
    "SystemCheck",
    "WitnessVerification",
    "check_meta_learnability",
    "FORMAT",
    "VERSION",
    "VERDICTS",
]

#: ``"format"`` and ``"version"`` of the JSON written by :meth:`CheckResult.to_dict`.
FORMAT = "lqr-meta/check"
VERSION = 1
#: Possible verdicts (the exit status of ``lqr-meta check`` is their index).
VERDICTS = ("certified", "refuted", "inconclusive")
#: The kinds of Lemma 1 radius summarized over the set (:class:`SetLemma1`).
RADIUS_KINDS = ("paper_radius", "small_gain_radius", "real_stability_radius", "directional_radius")

_NO_WITNESS = "no certified common stabilizer (verdict {verdict}), so there is no witness gain to evaluate at"

_T = TypeVar("_T")


# --------------------------------------------------------------------------------------------
# result values


@dataclass(frozen=True)
class CandidateGain:
    """The numpy check of a user-given gain (schema ``candidate_gain``).

    Attributes
    ----------
    gain : ndarray, shape (k, d)
    verification : Verification
        :func:`~lqr_meta_analysis.certify.verify.verify_common_stabilizer` with Stein-equation
        Lyapunov matrices.
    message : str
    """

    gain: NDArray[np.float64]
    verification: Verification
    message: str

    @property
    def rho(self) -> tuple[float, ...]:
        return self.verification.rho

    @property
    def max_rho(self) -> float:
        return max(self.rho)

    @property
    def failing_systems(self) -> tuple[str, ...]:
        """Names of the systems with ``rho(A_i - B_i K) >= 1``."""
        return tuple(r.name for r in self.verification.per_system if not r.rho < 1.0)

    @property
    def stabilizing_all(self) -> bool:
        return not self.failing_systems

    def to_dict(self) -> dict[str, Any]:
        return to_jsonable({
            "gain": self.gain,
            "rho": self.rho,
            "max_rho": self.max_rho,
            "stabilizing_all": self.stabilizing_all,
            "failing_systems": self.failing_systems,
            "verification": self.verification,
            "message": self.message,
        })


@dataclass(frozen=True)
class WitnessVerification:
    """The independent numpy re-check of the witness (schema ``verification``).

    Attributes
    ----------
    verification : Verification
    P_source : str
        ``"certificate"`` (the certificate's ``P_i`` passed) or ``"stein"`` (``P_i`` solving
        ``P = A_K^T P A_K + I``).
    P : tuple of ndarray or None
        The ``P_i`` that were checked when they are the certificate's.
    certificate_P_reasons : tuple of str or None
        Why the certificate's own ``P_i`` were not used.
    """

    verification: Verification
    P_source: str
    P: tuple[NDArray[np.float64], ...] | None = None
    certificate_P_reasons: tuple[str, ...] | None = None

    @property
    def ok(self) -> bool:
        return self.verification.ok

    @property
    def reasons(self) -> tuple[str, ...]:
        return self.verification.reasons

    def to_dict(self) -> dict[str, Any]:
        out = {**self.verification.to_dict(), "P_source": self.P_source}
        if self.certificate_P_reasons is not None:
            out["certificate_P_reasons"] = list(self.certificate_P_reasons)
        return out


@dataclass(frozen=True)
class SystemCheck:
    """One system of a check (schema ``systems[i]``); the ``*_at_witness`` and Lyapunov fields
    are None when there is no witness (``reasons["witness"]`` says why)."""

    name: str
    weight: float
    open_loop_rho: float
    stabilizable: bool
    optimal_cost: float | None
    optimal_gain: NDArray[np.float64] | None
    optimal_rho: float | None
    rho_at_witness: float | None = None
    closed_loop_eigenvalues: tuple[complex, ...] | None = None
    lyapunov_eig_min: float | None = None
    lyapunov_eig_max: float | None = None
    lyapunov_decrease_eig_min: float | None = None
    decay_rate: float | None = None
    lyapunov_source: str | None = None
    lyapunov_matrix: NDArray[np.float64] | None = None
    cost_at_witness: float | None = None
    gradient_norm_at_witness: float | None = None
    lemma1: StepRadii | None = None
    lemma3: Lemma3Check | None = None
    reasons: Mapping[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return fields_jsonable(self)


@dataclass(frozen=True)
class SetLemma1:
    """Set-level Lemma 1 at a gain (schema ``lemma1``): the smallest radius of each kind of
    :data:`RADIUS_KINDS` over the systems (``radii``), the system attaining it (``argmin``),
    two ratios of the minima (NaN where undefined) and the recommended steps."""

    radii: Mapping[str, float | None]
    argmin: Mapping[str, str]
    paper_over_real: float
    small_gain_over_real: float
    step_sizes: StepSizeRecommendation | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for kind in RADIUS_KINDS:
            out[kind] = self.radii.get(kind)
            if kind in self.argmin:
                out[f"{kind}_system"] = self.argmin[kind]
        out["paper_over_real"] = self.paper_over_real
        out["small_gain_over_real"] = self.small_gain_over_real
        if self.step_sizes is not None:
            out["step_sizes"] = self.step_sizes
        return to_jsonable(out)


@dataclass(frozen=True)
class Recommended:
    """Recommended ZO radius ``r``, inner step ``eta`` and meta step ``alpha`` with the reason
    (schema ``recommended``; all None with the reason when they could not be computed).

    ``eta`` and ``alpha`` are descent steps below the stability limits ``eta_limit`` and
    ``alpha_limit`` (:func:`~lqr_meta_analysis.certify.lemma1.safe_step_sizes`); ``eta_rule`` and
    ``alpha_rule`` say which bound gave each (``"descent"``, ``"stability"`` or ``"none"``)."""

    r: float | None = None
    eta: float | None = None
    alpha: float | None = None
    why: str | None = None
    eta_limit: float | None = None
    alpha_limit: float | None = None
    eta_rule: str | None = None
    alpha_rule: str | None = None

    @classmethod
    def of(cls, rec: StepSizeRecommendation) -> Recommended:
        return cls(r=rec.r, eta=rec.eta, alpha=rec.alpha, why=rec.why, eta_limit=rec.eta_max,
                   alpha_limit=rec.alpha_max, eta_rule=rec.eta_rule, alpha_rule=rec.alpha_rule)

    def to_dict(self) -> dict[str, Any]:
        return fields_jsonable(self)


@dataclass(frozen=True)
class GainSystemCheck:
    """One system at the user's gain (schema ``at_gain.systems[i]``): ``rho(A_i - B_i K)``,
    ``J_i(K)``, ``||grad J_i(K)||_F``, the Lemma 1 radii along ``-grad J_i(K)`` and Lemma 3."""

    name: str
    rho: float
    cost: float
    gradient_norm: float
    lemma1: StepRadii | None
    lemma3: Lemma3Check | None
    reasons: Mapping[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return fields_jsonable(self)


@dataclass(frozen=True)
class GainEvaluation:
    """Lemma 1 radii, Lemmas 3-4 and the recommended ``r``, ``eta``, ``alpha`` at the user's gain
    (schema ``at_gain``), where training would start; computed when that gain stabilizes every
    system.

    Attributes
    ----------
    gain : ndarray, shape (k, d)
    systems : tuple of GainSystemCheck
    lemma1 : SetLemma1
    lemma4 : Lemma4Check or None
    recommended : Recommended
    reasons : dict
        Why an entry is None.
    """

    gain: NDArray[np.float64]
    systems: tuple[GainSystemCheck, ...]
    lemma1: SetLemma1
    lemma4: Lemma4Check | None
    recommended: Recommended
    reasons: Mapping[str, str] = field(default_factory=dict)

    @property
    def max_rho(self) -> float:
        return max(e.rho for e in self.systems)

    def to_dict(self) -> dict[str, Any]:
        return to_jsonable({
            "gain": self.gain,
            "max_rho": self.max_rho,
            "systems": self.systems,
            "lemma1": self.lemma1,
            "lemma4": self.lemma4,
            "recommended": self.recommended,
            "reasons": dict(self.reasons),
        })


@dataclass(frozen=True, eq=False, repr=False)
class CheckResult(NotebookDisplay):
    """Everything ``lqr-meta check`` reports; :meth:`to_dict` is the ``lqr-meta/check`` JSON.

    Attributes
    ----------
    verdict : str
        ``"certified"``, ``"refuted"`` or ``"inconclusive"`` (Assumption 1.1).
    decided_by : str
        The method that decided the verdict (a name of ``certify.stabilizer.METHODS``): for a
        certified verdict the first method whose witness passed the re-check; ``"numpy_recheck"``
        when a claimed certificate failed the independent re-check; ``"none"`` when no method
        decided (inconclusive).
    witness_method : str or None
        Certified only: the method of the witness reported (``witness_gain``); it differs from
        ``decided_by`` when a later stage improved the margin (the bounded margin step of
        ``search``, for example).
    message : str
        One paragraph for a person: what was found, and for refuted / inconclusive what was tried
        and what could be changed.
    systems : SystemSet
    eta : float
        The inner step the set-level checks used.
    witness_gain : ndarray or None
        A certified common stabilizer ``K`` (shape ``(k, d)``).
    stabilizer : StabilizerCertificate
    candidate_gain : CandidateGain or None
        The numpy check of a user-given gain (``None`` when none was given).
    at_gain : GainEvaluation or None
        Lemmas 1, 3, 4 and the recommended steps at the user's gain when it stabilizes every
        system (else None, ``reasons["at_gain"]`` says why).
    per_system : tuple of SystemCheck
    lemma1 : SetLemma1 or None
    lemma4 : Lemma4Check or None
    stationary_point : StationaryPointResult or None
    counterexample_search : CounterexampleSearch or None
    counterexample_scope : str or None
        What the short counterexample search covered.
    recommended : Recommended
    recommended_start : StartRecommendation or None
        Where to start training: the certified common gain with the lowest mean
        ``J_i(K) / J_i*`` (the witness when none beats it), its proof and the steps there.
    verification : WitnessVerification or None
        The numpy re-check of the witness.
    reasons : dict
        Why an entry is ``None`` (key: the entry's name).
    timings : dict
        Seconds per stage.
    limits : dict
        What stopped each budgeted stage (``stabilizer``, ``proof``, ``stationary_point``):
        ``"done"`` / ``"converged"`` (its work finished), ``"iterations"``, ``"evaluations"``,
        ``"line_search"``, ``"not_stabilizing"`` or ``"time_limit"`` (schema ``limits``).
    """

    verdict: str
    decided_by: str
    message: str
    systems: SystemSet
    eta: float
    witness_gain: NDArray[np.float64] | None
    stabilizer: StabilizerCertificate
    candidate_gain: CandidateGain | None
    per_system: tuple[SystemCheck, ...]
    recommended: Recommended
    lemma1: SetLemma1 | None = None
    lemma4: Lemma4Check | None = None
    stationary_point: StationaryPointResult | None = None
    counterexample_search: CounterexampleSearch | None = None
    counterexample_scope: str | None = None
    verification: WitnessVerification | None = None
    at_gain: GainEvaluation | None = None
    reasons: Mapping[str, str] = field(default_factory=dict)
    timings: Mapping[str, float] = field(default_factory=dict)
    limits: Mapping[str, str] = field(default_factory=dict)
    witness_method: str | None = None
    recommended_start: StartRecommendation | None = None

    def __repr__(self) -> str:
        S, K = self.systems, self.witness_gain
        rho = "None" if K is None else f"{max(spectral_radius_of(s.A - s.B @ K) for s in S):.6g}"
        return (
            f"CheckResult(verdict={self.verdict!r}, decided_by={self.decided_by!r}, "
            f"systems={S.name!r} (n={len(S)}, d={S.d}, k={S.k}), max_rho={rho})"
        )

    @property
    def exit_status(self) -> int:
        """0 certified, 1 refuted, 2 inconclusive (the ``lqr-meta check`` exit status)."""
        return VERDICTS.index(self.verdict)

    @property
    def proof(self) -> Proof | None:
        """The exact step of the verdict (``proof.verdict``: ``"proved"``, ``"certified"`` or
        ``"numerical"``, with ``proof.reason``); None when inconclusive."""
        return self.stabilizer.proof if self.verdict != "inconclusive" else None

    @property
    def max_rho(self) -> float | None:
        """``max_i rho(A_i - B_i K)`` at the witness (None without one)."""
        rhos = [e.rho_at_witness for e in self.per_system if e.rho_at_witness is not None]
        return max(rhos) if rhos and self.witness_gain is not None else None

    def to_dict(
        self, *, inputs: dict | None = None, provenance: dict | None | bool = True
    ) -> dict[str, Any]:
        """The ``lqr-meta/check`` JSON (version 1) as a dict of plain JSON values.

        Parameters
        ----------
        inputs : dict, optional
            Overrides for the ``"inputs"`` entry (the CLI passes the file name, its sha256 and
            the gain file). Default: the set's name and the sha256 of its canonical JSON.
        provenance : dict or bool, optional
            The ``"provenance"`` entry: a dict (the CLI passes
            :func:`lqr_meta_analysis.provenance.collect` with the exact command line), ``True``
            (default: collected now, with ``sys.argv`` as the command) or ``False`` (``null``).
        """
        from ..provenance import collect, sha256_systems

        if provenance is True:
            provenance = collect()
        elif provenance is False:
            provenance = None

        S = self.systems
        base_inputs: dict[str, Any] = {
            "systems": S.name if S.name is not None else "<in-memory system set>",
            "sha256": sha256_systems(S),
            "n_systems": len(S),
            "d": S.d,
            "k": S.k,
            "eta": self.eta,
            "gain_file": None,
        }
        if inputs:
            base_inputs.update(inputs)
        cert = self.stabilizer
        max_rho = self.max_rho
        counter = None
        if self.counterexample_search is not None:
            counter = {"scope": self.counterexample_scope, **self.counterexample_search.to_dict()}
        out: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "verdict": self.verdict,
            "proof": self.proof,
            "decided_by": self.decided_by,
            "witness_method": self.witness_method,
            "message": self.message,
            "inputs": base_inputs,
            "witness_gain": self.witness_gain,
            "max_spectral_radius": max_rho,
            "decay_rate": cert.decay_rate if self.verdict == "certified" else None,
            "stability_margin": None if max_rho is None else 1.0 - max_rho,
            "lyapunov_margin": cert.margin,
            "candidate_gain": self.candidate_gain,
            "verification": self.verification,
            "systems": list(self.per_system),
            "methods": [a.to_dict() for a in cert.attempts],
            "refutation": cert.refutation,
            "stationary_point": self.stationary_point,
            "lemma1": self.lemma1,
            "lemma4": self.lemma4,
            "counterexample_search": counter,
            "recommended": self.recommended,
            "recommended_start": self.recommended_start,
            "at_gain": self.at_gain,
            "reasons": dict(self.reasons),
            "timings": dict(self.timings),
            "limits": dict(self.limits),
            "provenance": provenance,
        }
        return to_jsonable(out)


# --------------------------------------------------------------------------------------------
# stages


class _Clock:
    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    def run(self, name: str, fn: Callable[[], _T]) -> _T:
        t0 = time.perf_counter()
        try:
            return fn()
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def _limits(cert: StabilizerCertificate, stationary_point: StationaryPointResult | None) -> dict[str, str]:
    """What stopped each budgeted stage that ran (schema ``limits``). The stabilizer:
    ``"time_limit"`` if the time limit stopped one of its searches or skipped a method,
    ``"evaluations"`` if a search used up its cap on evaluations, else ``"done"``; the exact proof
    (:attr:`~.certificate.Proof.stopped_by`) and the stationary-point descent
    (:attr:`~.stationary.StationaryPointResult.stopped_by`) say it themselves."""
    stops = set()
    for a in cert.attempts:
        stops.add(a.evidence.get("stopped_by"))
        stops.update(getattr(r, "stopped", None) for r in a.evidence.get("runs", ()))
        if a.status == "skipped" and "time budget" in a.message:
            stops.add("time_limit")
    out = {"stabilizer": next((s for s in ("time_limit", "evaluations") if s in stops), "done")}
    if cert.proof is not None:
        out["proof"] = cert.proof.stopped_by
    if stationary_point is not None:
        out["stationary_point"] = stationary_point.stopped_by
    return out


def _guard(fn: Callable[[], _T]) -> tuple[_T | None, str | None]:
    """Run a secondary analysis; a ValueError (not stabilizing, undefined bound, bad data)
    becomes a reason string instead of aborting the whole check."""
    try:
        return fn(), None
    except ValueError as exc:  # NotStabilizingError, ValidationError, LinAlgError
        return None, f"{type(exc).__name__}: {exc}"


def _check_candidate(S: SystemSet, K: NDArray[np.float64]) -> CandidateGain:
    """Numpy check of a user-given gain: ``rho(A_i - B_i K)`` for every system, and the
    independent Lyapunov re-check of :func:`verify_common_stabilizer`."""
    from .verify import verify_common_stabilizer

    v = verify_common_stabilizer(S, K)
    max_rho = v.max_rho
    failing = [row.name for row in v.per_system if not row.rho < 1.0]
    message = (
        f"the given gain stabilizes all {len(S)} systems (max rho = {max_rho:.6g})"
        if not failing
        else f"the given gain does not stabilize {', '.join(map(str, failing))} "
        f"(max rho = {max_rho:.6g} >= 1); the search for a common stabilizer went on (starting from it)"
    )
    return CandidateGain(gain=K, verification=v, message=message)


def _radii_and_lemma3(
    s: LQRSystem, K: NDArray[np.float64], reasons: dict[str, str]
) -> tuple[ClosedLoop, StepRadii | None, Lemma3Check | None]:
    """The closed loop of a stabilizing ``K``, its Lemma 1 radii along the inner gradient step
    ``-grad J_i(K)`` (so ``t*`` is the largest stable ``eta``) and Lemma 3; a failure of either
    analysis becomes ``reasons["lemma1"]`` / ``reasons["lemma3"]``."""
    from .hessian_bounds import lemma3_check
    from .lemma1 import step_radii

    cl = evaluate(s, K)
    radii, why = _guard(lambda: step_radii(s, K, direction=-cl.gradient))
    if why:
        reasons["lemma1"] = why
    lemma3, why = _guard(lambda: lemma3_check(s, K))
    if why:
        reasons["lemma3"] = why
    return cl, radii, lemma3


def _system_entry(
    S: SystemSet, i: int, K: NDArray[np.float64] | None, check: WitnessVerification | None, reason: str | None
) -> SystemCheck:
    from ._pbh import pbh_test

    s = S[i]
    reasons: dict[str, str] = {}
    optimal_cost = optimal_rho = None
    K_star = None
    try:
        K_star, P_star = optimal_gain(s)
        optimal_cost = float(np.sum(P_star * s.Psi))
        optimal_rho = spectral_radius_of(s.A - s.B @ K_star)
    except ValueError as exc:
        reasons["optimal_cost"] = f"{type(exc).__name__}: {exc}"
    base = SystemCheck(
        name=s.label,
        weight=float(S.weights[i]),
        open_loop_rho=spectral_radius_of(s.A),
        stabilizable=bool(pbh_test(s).stabilizable),
        optimal_cost=optimal_cost,
        optimal_gain=K_star,
        optimal_rho=optimal_rho,
    )
    if K is None or check is None:
        reasons["witness"] = reason or "no witness gain"
        return replace(base, reasons=reasons)
    A_K = s.A - s.B @ K
    row = check.verification.per_system[i]
    cl, radii, lemma3 = _radii_and_lemma3(s, K, reasons)
    return replace(
        base,
        rho_at_witness=spectral_radius_of(A_K),
        closed_loop_eigenvalues=tuple(complex(z) for z in np.linalg.eigvals(A_K)),
        lyapunov_eig_min=row.P_eig_min,
        lyapunov_eig_max=row.P_eig_max,
        lyapunov_decrease_eig_min=row.decrease_eig_min,
        decay_rate=row.decay_rate,
        lyapunov_source=check.P_source,
        lyapunov_matrix=check.P[i] if check.P is not None else None,
        cost_at_witness=cl.cost,
        gradient_norm_at_witness=float(np.linalg.norm(cl.gradient)),
        lemma1=radii,
        lemma3=lemma3,
        reasons=reasons,
    )


def _verify_witness(S: SystemSet, K: NDArray[np.float64], cert: StabilizerCertificate) -> WitnessVerification:
    """Independent numpy re-check of the certified witness with the certificate's own ``P_i``
    (or, when it carries none or they fail, with ``P_i`` solving ``P = A_K^T P A_K + I``)."""
    from .verify import verify_common_stabilizer

    P, margin, gamma = cert.P, float(cert.margin), cert.decay_rate
    if P is None:
        return WitnessVerification(verification=verify_common_stabilizer(S, K, None, margin=margin),
                                   P_source="stein")
    try:
        v = verify_common_stabilizer(S, K, P, margin=margin, gamma=gamma)
        if v.ok:
            Ps = tuple(np.asarray(M, dtype=np.float64) for M in P)
            return WitnessVerification(verification=v, P_source="certificate", P=Ps)
        failed = v.reasons
    except ValueError as exc:  # malformed P from the certificate
        failed = (f"{type(exc).__name__}: {exc}",)
    return WitnessVerification(verification=verify_common_stabilizer(S, K, None, margin=margin),
                               P_source="stein", certificate_P_reasons=failed)


def _set_lemma1(per_system: Sequence[tuple[str, StepRadii | None]]) -> SetLemma1:
    """Set-level Lemma 1: the smallest radius of each kind over the ``(name, radii)`` pairs."""
    radii: dict[str, float | None] = {}
    argmin: dict[str, str] = {}
    for kind in RADIUS_KINDS:
        vals = [(float(getattr(r, kind)), name) for name, r in per_system
                if r is not None and np.isfinite(getattr(r, kind))]
        radii[kind] = min(v for v, _ in vals) if vals else None
        if vals:
            argmin[kind] = min(vals, key=lambda p: p[0])[1]
    real = radii["real_stability_radius"]
    return SetLemma1(
        radii=radii,
        argmin=argmin,
        paper_over_real=ratio(radii["paper_radius"], real),
        small_gain_over_real=ratio(radii["small_gain_radius"], real),
    )


def _message(verdict: str, cert: StabilizerCertificate, S: SystemSet, candidate: CandidateGain | None) -> str:
    base = cert.message.strip().rstrip(".")
    tried = ", ".join(f"{a.method} ({a.status})" for a in cert.attempts if a.status != "skipped")
    cand = ""
    if candidate is not None and not candidate.stabilizing_all:
        cand = f" Note: {candidate.message}."
    if verdict == "certified":
        return f"Assumption 1.1 holds for all {len(S)} systems: {base}.{cand}"
    if verdict == "refuted":
        return (
            f"Assumption 1.1 fails: no gain stabilizes all {len(S)} systems, so MAML cannot even be "
            f"initialized ({base}).{cand} What you could change: drop the systems named in the "
            "certificate, or use systems closer to each other (a smaller spread)."
        )
    return (
        f"Assumption 1.1 is undecided for {len(S)} systems: no method certified or refuted a common "
        f"stabilizer (tried: {tried or 'nothing'}).{_undecided_why(cert, S)}{cand} What you could change: "
        "pass a candidate --gain, use fewer systems or a smaller spread between them, or rerun without "
        "--quick / without --methods / with more --search-starts."
    )


#: The SDP relaxations that can refute; each is skipped beyond its size ("implemented for ...").
_SDP_RELAXATIONS = ("moment_sdp", "shor_sdp")


def _undecided_why(cert: StabilizerCertificate, S: SystemSet) -> str:
    """What an undecided verdict rests on: the searches' best max rho, and whether an SDP relaxation
    that could refute ran at this size."""
    best = [float(a.evidence["best_max_rho"]) for a in cert.attempts
            if a.evidence.get("best_max_rho") is not None]
    out = f" The searches' best gain has max rho = {min(best):.4g}." if best else ""
    sized_out = [a for a in cert.attempts if a.method in _SDP_RELAXATIONS and a.status == "skipped"
                 and a.message.startswith("implemented for")]
    if len(sized_out) == len(_SDP_RELAXATIONS):
        lps = any(a.method in ("necessary_lp", "coeff_hull") and a.status != "skipped" for a in cert.attempts)
        lp_note = " and the LP ones found no contradiction" if lps else ""
        out += (f" Neither SDP relaxation runs at (d, k) = ({S.d}, {S.k}) (moment_sdp and shor_sdp are "
                f"size-limited; see their messages){lp_note}, so this verdict says that no common "
                "stabilizer was found, not that none exists.")
    return out


#: The short counterexample search of a full check: random instances only, at the set's (d, k)
#: capped at ``COUNTEREXAMPLE_MAX_DIM`` (a full search is :func:`search_counterexamples` itself).
COUNTEREXAMPLE_RANDOM = 10
COUNTEREXAMPLE_MAX_DIM = 4


def _short_search(
    S: SystemSet, rng: np.random.Generator
) -> tuple[CounterexampleSearch | None, str, str | None]:
    from .hessian_bounds import search_counterexamples

    size = (min(S.d, COUNTEREXAMPLE_MAX_DIM), min(S.k, COUNTEREXAMPLE_MAX_DIM))
    n = COUNTEREXAMPLE_RANDOM
    seed = int(rng.integers(2**31))  # an int, so the search records it and can be rerun alone
    out, why = _guard(lambda: search_counterexamples(sizes=(size,), n_random=n, n_local=0, rng=seed))
    return out, f"short: {n} random systems of (d, k) = {size}, no local phase", why


def _steps_and_lemma4(
    S: SystemSet,
    K: NDArray[np.float64],
    eta: float,
    per_system: Sequence[tuple[str, StepRadii | None]],
    clock: _Clock,
    reasons: dict[str, str],
) -> tuple[SetLemma1, Recommended, Lemma4Check | None]:
    """Set-level Lemma 1 with the recommended steps (timed as ``recommended``) and Lemma 4 at
    ``eta`` (timed as ``lemma4``) at ``K``, from the per-system ``(name, StepRadii)``."""
    from .hessian_bounds import lemma4_check
    from .lemma1 import safe_step_sizes

    lemma1 = _set_lemma1(per_system)
    # the per-system StepRadii were computed along -grad J_i(K), as safe_step_sizes needs them
    radii = [r for _, r in per_system]
    pre = [r for r in radii if r is not None] if all(r is not None for r in radii) else None
    rec, why = clock.run("recommended", lambda: _guard(lambda: safe_step_sizes(S, K, eta=eta, radii=pre)))
    if rec is not None:
        lemma1 = replace(lemma1, step_sizes=rec)
        recommended = Recommended.of(rec)
    else:
        recommended = Recommended(why=str(why))
        reasons["recommended"] = str(why)
    lemma4, why = clock.run("lemma4", lambda: _guard(lambda: lemma4_check(S, K, eta)))
    if why:
        reasons["lemma4"] = why
    return lemma1, recommended, lemma4


def _at_witness(
    S: SystemSet,
    K: NDArray[np.float64],
    eta: float,
    per_system: Sequence[SystemCheck],
    clock: _Clock,
    reasons: dict[str, str],
    options: CheckOptions,
    rng: np.random.Generator,
) -> tuple[SetLemma1, Lemma4Check | None, StationaryPointResult | None, Recommended]:
    """Set-level Lemma 1 with the recommended steps, Lemma 4 and (``options.stationary``)
    Assumption 1.2 at ``K``."""
    lemma1, recommended, lemma4 = _steps_and_lemma4(
        S, K, eta, [(e.name, e.lemma1) for e in per_system], clock, reasons
    )
    stationary_point = None
    if options.stationary:
        from .stationary import check_stationary_point

        stationary_point, why = clock.run(
            "stationary_point", lambda: _guard(
                lambda: check_stationary_point(S, K, eta, rng=rng, max_iter=options.stationary_iterations,
                                               time_budget=options.time_limit)
            ),
        )
        if why:
            reasons["stationary_point"] = why
    else:
        reasons["stationary_point"] = "skipped (stationary=False)"
    return lemma1, lemma4, stationary_point, recommended


def _at_gain(S: SystemSet, K: NDArray[np.float64], eta: float) -> GainEvaluation:
    """Lemmas 1, 3, 4 and the recommended steps at the user's (stabilizing) gain ``K``."""
    reasons: dict[str, str] = {}
    systems = []
    for s in S:
        sys_reasons: dict[str, str] = {}
        cl, radii, lemma3 = _radii_and_lemma3(s, K, sys_reasons)
        systems.append(GainSystemCheck(
            name=s.label, rho=cl.rho, cost=cl.cost, gradient_norm=float(np.linalg.norm(cl.gradient)),
            lemma1=radii, lemma3=lemma3, reasons=sys_reasons,
        ))
    lemma1, recommended, lemma4 = _steps_and_lemma4(
        S, K, eta, [(e.name, e.lemma1) for e in systems], _Clock(), reasons
    )
    return GainEvaluation(gain=K, systems=tuple(systems), lemma1=lemma1, lemma4=lemma4,
                          recommended=recommended, reasons=reasons)


# --------------------------------------------------------------------------------------------


def check_meta_learnability(
    systems: SystemSet | LQRSystem | Sequence[LQRSystem],
    *,
    gain: ArrayLike | None = None,
    eta: float = 1e-5,
    rng: np.random.Generator | int | None = None,
    options: CheckOptions | None = None,
    quick: bool = False,
    methods: Sequence[str] | None = None,
    search_starts: int | None = None,
    time_limit: float | None = None,
    margin: float = 1e-9,
    stationary: bool = True,
    stationary_iterations: int | None = None,
    counterexamples: bool | None = None,
    prove: bool = True,
    margin_effort: str = "bounded",
) -> CheckResult:
    """Check whether ``systems`` is meta-learnable by MAML (Assumption 1) and with which steps.

    Parameters
    ----------
    systems : SystemSet, LQRSystem or sequence of LQRSystem
    gain : array_like, shape (k, d), optional
        A candidate common stabilizer. It is checked first (numpy, ``rho(A_i - B_i K) < 1``);
        if it fails for some system this is recorded in ``candidate_gain`` and the search for a
        stabilizer goes on, starting from it (not an error).
    eta : float, optional
        Inner step of the MAML objective (eq. (obj)) for Lemma 4 and Assumption 1.2.
    rng : Generator, int or None
        Seed of the local search and the counterexample search.
    options : CheckOptions, optional
        How the check runs, as one value (``CheckOptions.quick()`` for the quick preset); give
        either ``options`` or the keywords below, which stand for
        :meth:`CheckOptions.from_keywords` of them (the default: ``CheckOptions()``).
    quick : bool, optional
        Fewer search starts and no counterexample search (``counterexample_search`` is ``None``
        with the reason): :meth:`CheckOptions.quick`.
    methods : sequence of str, optional
        Restrict :func:`certify_common_stabilizer` to these methods (its names).
    search_starts, margin, margin_effort :
        Passed to :func:`certify_common_stabilizer` (``margin_effort="bounded"``: once a cheap
        witness such as ``K = 0`` is certified, only a bounded BFGS effort goes into lowering its
        ``max rho``; ``"full"``: the multi-start search).
    time_limit : float, optional
        A wall-clock cap in seconds on each long stage (:attr:`CheckOptions.time_limit`); by
        default none: every budget is work, so the result does not depend on the machine.
    stationary : bool, optional
        Run the Assumption 1.2 check (exact meta-gradient descent from the witness).
    stationary_iterations : int, optional
        Iterations of that descent (default 50, quick 25); when used up, or projected not to
        suffice, its status is inconclusive unless already stationary.
    counterexamples : bool, optional
        Run the Lemma 3/4 counterexample search; default ``not quick``.
    prove : bool, optional
        Prove the verdict in exact rational arithmetic (default True; ``result.proof``).

    Returns
    -------
    CheckResult

    Raises
    ------
    ValueError
        Invalid systems, a gain of the wrong shape, a negative ``eta`` or an invalid option
        (:class:`~lqr_meta_analysis.errors.ValidationError`).
    TypeError
        Both ``options`` and some of the option keywords given.

    References
    ----------
    Pan & Zhu, Assumption 1 (Section IV), Lemma 1 (feasible step sizes), Lemmas 3-4.
    """
    from .stabilizer import certify_common_stabilizer

    keywords = CheckOptions.from_keywords(
        quick=quick, methods=methods, search_starts=search_starts, time_limit=time_limit, margin=margin,
        stationary=stationary, stationary_iterations=stationary_iterations, counterexamples=counterexamples,
        prove=prove, margin_effort=margin_effort,
    )
    if options is None:
        options = keywords
    elif keywords != CheckOptions():
        raise TypeError("check_meta_learnability: give options= or the option keywords, not both")
    rng = np.random.default_rng(rng)
    rng_search, rng_stationary, rng_counter = rng.spawn(3)
    S = as_system_set(systems)
    eta = float(eta)
    if not (np.isfinite(eta) and eta >= 0):
        raise ValueError(f"inner step eta must be finite and >= 0, got {eta!r}")
    opts = options
    clock = _Clock()
    reasons: dict[str, str] = {}

    candidate = None
    K_given = None
    if gain is not None:
        K_given = as_gain(gain, S.k, S.d, system="--gain")
        given = K_given
        candidate = clock.run("candidate_gain", lambda: _check_candidate(S, given))

    # K_given is handed over even if it fails: the stabilizer re-checks it ("given_gain") and
    # starts the local search from it, so a nearly stabilizing guess still helps.
    cert = clock.run("stabilizer", lambda: certify_common_stabilizer(
        S, gain=K_given, methods=opts.methods, rng=rng_search, margin=opts.margin,
        search_starts=opts.search_starts, time_budget=opts.time_limit, prove=opts.prove,
        proof_budget=PROOF_BUDGET if opts.time_limit is None else opts.time_limit,
        margin_effort=opts.margin_effort,
    ))

    verdict = cert.status
    if verdict not in VERDICTS:
        raise RuntimeError(f"certify_common_stabilizer returned status {verdict!r}")
    K = None
    verification = None
    recheck_failed = None
    if verdict == "certified" and cert.K is not None:
        witness = as_gain(cert.K, S.k, S.d, system="witness")
        K = witness
        verification = clock.run("verification", lambda: _verify_witness(S, witness, cert))
        if not verification.ok and not cert.exact_witness:
            # Never trust a certificate blindly: a witness failing the numpy re-check is no witness.
            # An exact rational witness was proved by the exact Schur-Cohn test instead; its float
            # rounding may fail the numpy margins (a set narrower than they are).
            recheck_failed = "; ".join(verification.reasons) or "re-check failed"
            verdict, K = "inconclusive", None
    no_witness = None if K is not None else _NO_WITNESS.format(verdict=verdict)

    per_system = tuple(
        clock.run("per_system", partial(_system_entry, S, i, K, verification, no_witness))
        for i in range(len(S))
    )
    lemma1 = lemma4 = stationary_point = recommended_start = None
    recommended = Recommended(why=no_witness)
    if K is None:
        for key in ("lemma1", "lemma4", "stationary_point", "recommended", "recommended_start"):
            reasons[key] = str(no_witness)
    else:
        lemma1, lemma4, stationary_point, recommended = _at_witness(
            S, K, eta, per_system, clock, reasons, opts, rng_stationary
        )
        sp, witness_steps = stationary_point, lemma1.step_sizes
        recommended_start, why = clock.run("recommended_start", lambda: _guard(lambda: recommend_start(
            S, cert, eta=eta, stationary=sp, steps=witness_steps)))
        if why:
            reasons["recommended_start"] = why

    at_gain = None
    if candidate is None:
        reasons["at_gain"] = "no gain given"
    elif not candidate.stabilizing_all:
        reasons["at_gain"] = (f"the given gain does not stabilize {', '.join(candidate.failing_systems)} "
                              f"(max rho = {candidate.max_rho:.6g}): evaluated at the witness only")
    else:
        at_gain = clock.run("at_gain", partial(_at_gain, S, candidate.gain, eta))

    counter, scope = None, None
    if opts.counterexamples:
        counter, scope, why = clock.run("counterexample_search", lambda: _short_search(S, rng_counter))
        if why:
            reasons["counterexample_search"] = why
    else:
        reasons["counterexample_search"] = (
            "skipped (--quick)" if opts.preset == "quick" else "skipped (counterexamples=False)"
        )

    decided_by = cert.method or "none"
    witness_method = None
    if verdict == "certified":  # the first stage whose witness passed the re-check decided
        witness_method = cert.method
        decided_by = next((a.method for a in cert.attempts if a.status == "certified"), decided_by)
    if verdict == "inconclusive":
        reasons["proof"] = "the verdict is inconclusive: there is no claim to prove"
    message = _message(verdict, cert, S, candidate)
    if recheck_failed is not None:
        decided_by = "numpy_recheck"
        message = (
            f"{cert.method} claimed a common stabilizer, but it failed the independent numpy re-check "
            f"({recheck_failed}), so it is not accepted. " + message
        )
        reasons["witness"] = f"certificate rejected by the numpy re-check: {recheck_failed}"
    return CheckResult(
        verdict=verdict,
        decided_by=decided_by,
        witness_method=witness_method,
        message=message,
        verification=verification,
        systems=S,
        eta=eta,
        witness_gain=K,
        stabilizer=cert,
        candidate_gain=candidate,
        per_system=per_system,
        lemma1=lemma1,
        lemma4=lemma4,
        stationary_point=stationary_point,
        counterexample_search=counter,
        counterexample_scope=scope,
        recommended=recommended,
        recommended_start=recommended_start,
        at_gain=at_gain,
        reasons=reasons,
        timings=clock.timings,
        limits=_limits(cert, stationary_point),
    )
