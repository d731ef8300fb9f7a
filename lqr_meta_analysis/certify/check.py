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
   ``eta`` and meta step ``alpha`` with the reason.
4. Unless ``quick``, a short counterexample search for the Lemma 3/4 bounds.

The verdict is the status of Assumption 1.1 only, the part of Assumption 1 that can be proved
or refuted with a certificate. Assumption 1.2 is reported (``stationary_point``) but does not
change the verdict: a numerically found stationary point is evidence, not a certificate.

For a refuted or inconclusive verdict there is no witness: every entry that needs one is
``None`` together with a ``*_reason`` string, and the message says what was tried and what the
user could change.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._display import NotebookDisplay
from .._linalg import spectral_radius_of
from .._validation import as_gain
from ..lqr import evaluate, optimal_gain
from ..systems import LQRSystem, SystemSet, as_system_set
from ._result import to_jsonable

if TYPE_CHECKING:
    from .lemma1 import StepRadii

__all__ = ["CheckResult", "check_meta_learnability", "FORMAT", "VERSION", "VERDICTS"]

#: ``"format"`` and ``"version"`` of the JSON written by :meth:`CheckResult.to_dict`.
FORMAT = "lqr-meta/check"
VERSION = 1
#: Possible verdicts (the exit status of ``lqr-meta check`` is their index).
VERDICTS = ("certified", "refuted", "inconclusive")

_NO_WITNESS = "no certified common stabilizer (verdict {verdict}), so there is no witness gain to evaluate at"


@dataclass(frozen=True, eq=False, repr=False)
class CheckResult(NotebookDisplay):
    """Everything ``lqr-meta check`` reports; :meth:`to_dict` is the ``lqr-meta/check`` JSON.

    Attributes
    ----------
    verdict : str
        ``"certified"``, ``"refuted"`` or ``"inconclusive"`` (Assumption 1.1).
    decided_by : str
        The method that decided the verdict (a name of ``certify.stabilizer.METHODS``);
        ``"numpy_recheck"`` when a claimed certificate failed the independent re-check;
        ``"none"`` when no method decided (inconclusive).
    message : str
        One paragraph for a person: what was found, and for refuted / inconclusive what was tried
        and what could be changed.
    systems : SystemSet
    eta : float
        The inner step the set-level checks used.
    witness_gain : ndarray or None
        A certified common stabilizer ``K`` (shape ``(k, d)``).
    stabilizer : object
        The :class:`~lqr_meta_analysis.certify.stabilizer.StabilizerCertificate`.
    candidate_gain : dict or None
        The numpy check of a user-given gain (``None`` when none was given).
    per_system : tuple of dict
        One JSON-able entry per system (schema ``systems[i]``).
    lemma1, lemma4, stationary_point, counterexample_search, recommended : dict or None
        JSON-able set-level entries (schema fields of the same names).
    verification : dict or None
        :func:`~lqr_meta_analysis.certify.verify.verify_common_stabilizer` of the witness (numpy).
    reasons : dict
        Why an entry is ``None`` (key: the entry's name).
    timings : dict
        Seconds per stage.
    """

    verdict: str
    decided_by: str
    message: str
    systems: SystemSet
    eta: float
    witness_gain: NDArray[np.float64] | None
    stabilizer: Any
    candidate_gain: dict | None
    per_system: tuple[dict, ...]
    lemma1: dict | None
    lemma4: dict | None
    stationary_point: dict | None
    counterexample_search: dict | None
    recommended: dict
    verification: dict | None = None
    reasons: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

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
        attempts = getattr(cert, "attempts", ()) or ()
        out: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "verdict": self.verdict,
            "decided_by": self.decided_by,
            "message": self.message,
            "inputs": base_inputs,
            "witness_gain": self.witness_gain,
            "max_spectral_radius": _max_rho(self) if self.witness_gain is not None else None,
            "decay_rate": getattr(cert, "decay_rate", None) if self.verdict == "certified" else None,
            "stability_margin": None if self.witness_gain is None else 1.0 - _max_rho(self),  # type: ignore[operator]
            "lyapunov_margin": getattr(cert, "margin", None),
            "candidate_gain": self.candidate_gain,
            "verification": self.verification,
            "systems": list(self.per_system),
            "methods": [a.to_dict() if hasattr(a, "to_dict") else a for a in attempts],
            "refutation": getattr(cert, "refutation", None),
            "stationary_point": self.stationary_point,
            "lemma1": self.lemma1,
            "lemma4": self.lemma4,
            "counterexample_search": self.counterexample_search,
            "recommended": self.recommended,
            "reasons": dict(self.reasons),
            "timings": dict(self.timings),
            "provenance": provenance,
        }
        return to_jsonable(out)


def _max_rho(result: CheckResult) -> float | None:
    rhos: list[Any] = [e.get("rho_at_witness") for e in result.per_system]
    rhos = [r for r in rhos if r is not None]
    return max(rhos) if rhos else None


# --------------------------------------------------------------------------------------------
# stages


class _Clock:
    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    def run(self, name: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        try:
            return fn()
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def _guard(fn: Callable[[], Any]) -> tuple[Any, str | None]:
    """Run a secondary analysis; a ValueError (not stabilizing, undefined bound, bad data)
    becomes a reason string instead of aborting the whole check."""
    try:
        return fn(), None
    except ValueError as exc:  # NotStabilizingError, ValidationError, LinAlgError
        return None, f"{type(exc).__name__}: {exc}"


def _as_dict(obj: Any) -> Any:
    if obj is None:
        return None
    if hasattr(obj, "to_dict"):
        return obj.to_dict()
    return to_jsonable(obj)


def _check_candidate(S: SystemSet, K: NDArray[np.float64]) -> dict[str, Any]:
    """Numpy check of a user-given gain: ``rho(A_i - B_i K)`` for every system, and the
    independent Lyapunov re-check of :func:`verify_common_stabilizer`."""
    from .verify import verify_common_stabilizer

    v = verify_common_stabilizer(S, K)
    rho = [row["rho"] for row in v["per_system"]]
    failing = [row["name"] for row in v["per_system"] if not row["rho"] < 1.0]
    return {
        "gain": K,
        "rho": rho,
        "max_rho": max(rho),
        "stabilizing_all": not failing,
        "failing_systems": failing,
        "verification": v,
        "message": (
            f"the given gain stabilizes all {len(S)} systems (max rho = {max(rho):.6g})"
            if not failing
            else f"the given gain does not stabilize {', '.join(map(str, failing))} "
            f"(max rho = {max(rho):.6g} >= 1); the search for a common stabilizer went on (starting from it)"
        ),
    }


def _system_entry(
    S: SystemSet, i: int, K: NDArray[np.float64] | None, check: dict | None, reason: str | None
) -> dict[str, Any]:
    from . import lemma1 as _lemma1
    from ._pbh import pbh_test
    from .hessian_bounds import lemma3_check

    s = S[i]
    entry: dict[str, Any] = {
        "name": s.label,
        "weight": float(S.weights[i]),
        "open_loop_rho": spectral_radius_of(s.A),
        "stabilizable": bool(pbh_test(s)["stabilizable"]),
    }
    reasons: dict[str, str] = {}
    try:
        K_star, P_star = optimal_gain(s)
        entry["optimal_cost"] = float(np.sum(P_star * s.Psi))
        entry["optimal_gain"] = K_star
        entry["optimal_rho"] = spectral_radius_of(s.A - s.B @ K_star)
    except ValueError as exc:
        entry["optimal_cost"] = entry["optimal_gain"] = entry["optimal_rho"] = None
        reasons["optimal_cost"] = f"{type(exc).__name__}: {exc}"
    keys = (
        "rho_at_witness",
        "closed_loop_eigenvalues",
        "lyapunov_eig_min",
        "lyapunov_eig_max",
        "lyapunov_decrease_eig_min",
        "decay_rate",
        "lyapunov_source",
        "lyapunov_matrix",
        "cost_at_witness",
        "gradient_norm_at_witness",
        "lemma1",
        "lemma3",
    )
    if K is None:
        for key in keys:
            entry[key] = None
        reasons["witness"] = reason or "no witness gain"
    else:
        entry["rho_at_witness"] = spectral_radius_of(s.A - s.B @ K)
        ev = np.linalg.eigvals(s.A - s.B @ K)
        entry["closed_loop_eigenvalues"] = [[float(z.real), float(z.imag)] for z in ev]
        row = check["per_system"][i]  # type: ignore[index]
        entry["lyapunov_eig_min"], entry["lyapunov_eig_max"] = row["P_eig_min"], row["P_eig_max"]
        entry["lyapunov_decrease_eig_min"] = row["decrease_eig_min"]
        entry["decay_rate"] = row["decay_rate"]
        entry["lyapunov_source"] = check["P_source"]  # type: ignore[index]
        Ps = check.get("_P")  # type: ignore[union-attr]
        entry["lyapunov_matrix"] = Ps[i] if Ps is not None else None
        cl = evaluate(s, K)
        entry["cost_at_witness"] = cl.cost
        entry["gradient_norm_at_witness"] = float(np.linalg.norm(cl.gradient))
        # directional radius along the inner gradient step -grad J_i(K): t* = largest stable eta
        radii, why = _guard(lambda: _lemma1.step_radii(s, K, direction=-cl.gradient))
        entry["lemma1"] = _as_dict(radii)
        entry["_step_radii"] = radii  # handed to safe_step_sizes, removed before the result
        if why:
            reasons["lemma1"] = why
        lemma3, why = _guard(lambda: _as_dict(lemma3_check(s, K)))
        entry["lemma3"] = lemma3
        if why:
            reasons["lemma3"] = why
    entry["reasons"] = reasons
    return entry


def _verify_witness(S: SystemSet, K: NDArray[np.float64], cert: Any) -> dict[str, Any]:
    """Independent numpy re-check of the certified witness with the certificate's own ``P_i``
    (or, when it carries none or they fail, with ``P_i`` solving ``P = A_K^T P A_K + I``)."""
    from .verify import verify_common_stabilizer

    P = getattr(cert, "P", None)
    margin = getattr(cert, "margin", None)
    margin = 1e-9 if margin is None else float(margin)
    gamma = getattr(cert, "decay_rate", None)
    try:
        v = verify_common_stabilizer(S, K, P, margin=margin, gamma=gamma)
        v["P_source"] = "certificate" if P is not None else "stein"
        v["_P"] = None if P is None else [np.asarray(M, dtype=np.float64) for M in P]
    except ValueError as exc:  # malformed P from the certificate
        v = {"ok": False, "reasons": [f"{type(exc).__name__}: {exc}"], "per_system": []}
    if not v["ok"] and P is not None:
        v2 = verify_common_stabilizer(S, K, None, margin=margin)
        v2["P_source"] = "stein"
        v2["certificate_P_reasons"] = v["reasons"]
        v2["_P"] = None
        v = v2
    return v


def _set_lemma1(per_system: Sequence[dict]) -> dict[str, Any]:
    """Set-level Lemma 1: the smallest radius of each kind over the systems."""
    out: dict[str, Any] = {}
    for kind in ("paper_radius", "small_gain_radius", "real_stability_radius", "directional_radius"):
        vals: list[Any] = [(e["lemma1"] or {}).get(kind) for e in per_system]
        vals = [v for v in vals if v is not None]
        out[kind] = min(vals) if vals else None
        if vals:
            argmin = min(
                (e for e in per_system if (e["lemma1"] or {}).get(kind) is not None),
                key=lambda e: e["lemma1"][kind],
            )
            out[f"{kind}_system"] = argmin["name"]
    real, paper = out.get("real_stability_radius"), out.get("paper_radius")
    out["paper_over_real"] = paper / real if paper is not None and real else None
    small = out.get("small_gain_radius")
    out["small_gain_over_real"] = small / real if small is not None and real else None
    return out


def _message(
    verdict: str, cert: Any, S: SystemSet, candidate: dict | None, max_rho: float | None
) -> str:
    base = str(getattr(cert, "message", "") or "").strip().rstrip(".")
    attempts = getattr(cert, "attempts", ()) or ()
    tried = ", ".join(f"{a.method} ({a.status})" for a in attempts if a.status != "skipped")
    cand = ""
    if candidate is not None and not candidate["stabilizing_all"]:
        cand = f" Note: {candidate['message']}."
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
        f"stabilizer (tried: {tried or 'nothing'}).{cand} What you could change: pass a candidate "
        "--gain, use fewer systems or a smaller spread between them, or rerun without --quick / "
        "without --methods / with more --search-starts."
    )


#: The short counterexample search of a full check: random instances only, at the set's (d, k)
#: capped at ``COUNTEREXAMPLE_MAX_DIM`` (a full search is :func:`search_counterexamples` itself).
COUNTEREXAMPLE_RANDOM = 10
COUNTEREXAMPLE_MAX_DIM = 4


def _short_search(S: SystemSet, rng: np.random.Generator) -> tuple[Any, str | None]:
    from .hessian_bounds import search_counterexamples

    size = (min(S.d, COUNTEREXAMPLE_MAX_DIM), min(S.k, COUNTEREXAMPLE_MAX_DIM))
    n = COUNTEREXAMPLE_RANDOM
    seed = int(rng.integers(2**31))  # an int, so the search records it and can be rerun alone
    out, why = _guard(
        lambda: _as_dict(search_counterexamples(sizes=(size,), n_random=n, n_local=0, rng=seed))
    )
    if out is not None:
        out = {"scope": f"short: {n} random systems of (d, k) = {size}, no local phase", **out}
    return out, why


def _at_witness(
    S: SystemSet,
    K: NDArray[np.float64],
    eta: float,
    per_system: Sequence[dict],
    clock: _Clock,
    reasons: dict[str, str],
    *,
    stationary: bool,
    stationary_budget: float | None,
    rng: np.random.Generator,
) -> tuple[dict, Any, Any, dict]:
    """Set-level Lemma 1 with the recommended steps, Lemma 4 and Assumption 1.2 at ``K``."""
    from .hessian_bounds import lemma4_check
    from .lemma1 import safe_step_sizes

    lemma1 = _set_lemma1(per_system)
    recommended: dict[str, Any] = {"r": None, "eta": None, "alpha": None, "why": None}
    # the per-system StepRadii were computed along -grad J_i(K), as safe_step_sizes needs them
    radii = [e.get("_step_radii") for e in per_system]
    # every entry checked to be a StepRadii (not None) in the same expression
    pre = cast("list[StepRadii]", radii) if all(r is not None for r in radii) else None
    rec, why = clock.run(
        "recommended", lambda: _guard(lambda: _as_dict(safe_step_sizes(S, K, eta=eta, radii=pre)))
    )
    if rec is not None:
        lemma1["step_sizes"] = rec
        recommended = {key: rec.get(key) for key in ("r", "eta", "alpha", "why")}
    else:
        recommended["why"] = reasons["recommended"] = str(why)
    lemma4, why = clock.run("lemma4", lambda: _guard(lambda: _as_dict(lemma4_check(S, K, eta))))
    if why:
        reasons["lemma4"] = why
    stationary_point = None
    if stationary:
        from .stationary import check_stationary_point

        stationary_point, why = clock.run(
            "stationary_point", lambda: _guard(
                lambda: _as_dict(check_stationary_point(S, K, eta, rng=rng, time_budget=stationary_budget))
            ),
        )
        if why:
            reasons["stationary_point"] = why
    else:
        reasons["stationary_point"] = "skipped (stationary=False)"
    return lemma1, lemma4, stationary_point, recommended


# --------------------------------------------------------------------------------------------


def check_meta_learnability(
    systems: SystemSet | LQRSystem | Sequence[LQRSystem],
    *,
    gain: ArrayLike | None = None,
    eta: float = 1e-5,
    rng: np.random.Generator | int | None = None,
    quick: bool = False,
    methods: Sequence[str] | None = None,
    search_starts: int | None = None,
    time_budget: float | None = None,
    margin: float = 1e-9,
    stationary: bool = True,
    stationary_budget: float | None = None,
    counterexamples: bool | None = None,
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
    quick : bool, optional
        Fewer search starts and no counterexample search (``counterexample_search`` is ``None``
        with the reason).
    methods : sequence of str, optional
        Restrict :func:`certify_common_stabilizer` to these methods (its names).
    search_starts, time_budget, margin :
        Passed to :func:`certify_common_stabilizer`.
    stationary : bool, optional
        Run the Assumption 1.2 check (exact meta-gradient descent from the witness).
    stationary_budget : float, optional
        Seconds for that descent (default 2, quick 0.5); when used up its status is
        inconclusive unless already stationary.
    counterexamples : bool, optional
        Run the Lemma 3/4 counterexample search; default ``not quick``.

    Returns
    -------
    CheckResult

    Raises
    ------
    ValueError
        Invalid systems, a gain of the wrong shape, or a negative ``eta``.

    References
    ----------
    Pan & Zhu, Assumption 1 (Section IV), Lemma 1 (feasible step sizes), Lemmas 3-4.
    """
    from .stabilizer import certify_common_stabilizer

    rng = np.random.default_rng(rng)
    rng_search, rng_stationary, rng_counter = rng.spawn(3)
    S = as_system_set(systems)
    eta = float(eta)
    if not (np.isfinite(eta) and eta >= 0):
        raise ValueError(f"inner step eta must be finite and >= 0, got {eta!r}")
    if counterexamples is None:
        counterexamples = not quick
    if search_starts is None:
        search_starts = 2 if quick else 8
    if stationary_budget is None:
        stationary_budget = 0.5 if quick else 2.0
    clock = _Clock()
    reasons: dict[str, str] = {}

    candidate = None
    K_given = None
    if gain is not None:
        K_given = as_gain(gain, S.k, S.d, system="--gain")
        candidate = clock.run("candidate_gain", lambda: _check_candidate(S, K_given))

    kwargs: dict[str, Any] = {"rng": rng_search, "margin": margin, "search_starts": search_starts}
    if methods is not None:
        kwargs["methods"] = tuple(methods)
    if time_budget is not None:
        kwargs["time_budget"] = time_budget
    if K_given is not None:
        # Handed over even if it fails: the stabilizer re-checks it ("given_gain") and starts the
        # local search from it, so a nearly stabilizing guess still helps.
        kwargs["gain"] = K_given
    cert = clock.run("stabilizer", lambda: certify_common_stabilizer(S, **kwargs))

    verdict = cert.status
    if verdict not in VERDICTS:
        raise RuntimeError(f"certify_common_stabilizer returned status {verdict!r}")
    K = None
    verification = None
    recheck_failed = None
    if verdict == "certified":
        witness = as_gain(cert.K, S.k, S.d, system="witness")
        K = witness
        verification = clock.run("verification", lambda: _verify_witness(S, witness, cert))
        if not verification["ok"]:
            # Never trust a certificate blindly: a witness failing the numpy re-check is no witness.
            recheck_failed = "; ".join(verification["reasons"]) or "re-check failed"
            verdict, K = "inconclusive", None
    no_witness = None if K is not None else _NO_WITNESS.format(verdict=verdict)

    per_system = tuple(
        clock.run("per_system", partial(_system_entry, S, i, K, verification, no_witness))
        for i in range(len(S))
    )
    max_rho = max(e["rho_at_witness"] for e in per_system) if K is not None else None
    lemma1 = lemma4 = stationary_point = None
    recommended: dict[str, Any] = {"r": None, "eta": None, "alpha": None, "why": no_witness}
    if K is None:
        for key in ("lemma1", "lemma4", "stationary_point", "recommended"):
            reasons[key] = no_witness  # type: ignore[assignment]
    else:
        lemma1, lemma4, stationary_point, recommended = _at_witness(
            S, K, eta, per_system, clock, reasons,
            stationary=stationary, stationary_budget=stationary_budget, rng=rng_stationary,
        )

    for e in per_system:  # the JSON-able "lemma1" entry of each system carries the same values
        e.pop("_step_radii", None)

    counter = None
    if counterexamples:
        counter, why = clock.run("counterexample_search", lambda: _short_search(S, rng_counter))
        if why:
            reasons["counterexample_search"] = why
    else:
        reasons["counterexample_search"] = "skipped (--quick)" if quick else "skipped (counterexamples=False)"

    decided_by = str(getattr(cert, "method", None) or "none")
    message = _message(verdict, cert, S, candidate, max_rho)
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
        message=message,
        verification={k_: v for k_, v in verification.items() if k_ != "_P"} if verification else None,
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
        recommended=recommended,
        reasons=reasons,
        timings=clock.timings,
    )
