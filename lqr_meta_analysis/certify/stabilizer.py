"""Assumption 1.1 of the paper (Section V): is there a common stabilizer ``K`` with
``max_i rho(A_i - B_i K) < 1``?

:func:`certify_common_stabilizer` is a loop over :data:`STAGES`, one stage per method, cheapest
first; each attempt is recorded as a :class:`~._result.MethodOutcome`:

``pbh``
    Per-system PBH stabilizability; an uncontrollable mode with ``|lambda| >= 1`` refutes
    (certificate: ``lambda`` and a left vector ``w`` with ``w^H A = lambda w^H``, ``w^H B = 0``).
``zero_gain``
    The cheapest witness: ``K = 0`` re-checked (a witness exactly when every ``A_i`` is Schur).
``slab_lp`` (``d = 1``) and ``jury_lp`` (``d = 2, k = 1``)
    Exact LPs (:mod:`._lp`): infeasible -> refuted with Motzkin multipliers verified in exact
    rational arithmetic; feasible -> a witness (minimax for the slabs, Chebyshev center of the
    Jury polytope). At the precision limit (the float LP undecided, or its witness failing the
    numpy re-check: a common stabilizing set thinner than the tolerances) the LP is kept for the
    exact step below.
``necessary_lp``
    Affine necessary conditions (``|tr(A_i - B_i K)| < d``; Jury's for ``k = 1``); refutes only.
``coeff_hull``
    The Fam-Meditch coefficient-space conditions (:mod:`._coeff`): the closed-loop characteristic
    coefficients of every system lie in the open simplex spanned by ``(z-1)^j (z+1)^(d-j)``. An
    exact strict LP in ``vec(K)`` for ``k = 1`` (implies the trace test, strictly stronger for
    ``d >= 3``), in the lifted monomials of ``vec(K)`` for ``k >= 2``; refutes only, with exact
    Motzkin multipliers. For ``k = 1`` at the precision limit (float LP undecided) the LP is
    kept for the exact step below.
``given_gain``
    The user's gain, re-checked.
``search``
    Nonsmooth BFGS on ``max_i rho(A_i - B_i K)`` from several starts (:mod:`._search`). In the
    automatic strategy, once a cheaper stage has a witness, only a bounded effort is spent on the
    margin (``margin_effort="bounded"``: BFGS from each witness for at most
    :data:`~._search.MARGIN_ITERATIONS` iterations, no random starts); the message says what it
    gained and what the full search (``margin_effort="full"``) would add.
``moment_sdp`` (``k <= 2``, ``d <= 8``; ``k = 3``, ``d <= 4``)
    The moment relaxation of "every ``A_i - B_i K`` is Schur" (:mod:`._moment`: Schur-Cohn
    matrices, hull rows and their products in the Pluecker coordinates of ``[I | K]``, cvxpy +
    Clarabel), only where no witness was found: ``t* < 0`` refutes with a Positivstellensatz
    identity re-checked in exact rational arithmetic; a rank-one moment matrix proposes a gain,
    and otherwise the BFGS search is restarted from the first moments (a gain near the
    relaxation's optimum); if neither decides, it is retried with all cross-system products,
    and then split into a tree of half-spaces (:func:`._moment.branch_tree`: at the first moment
    of ``z_0 = K[0, 0]``, then each feasible half on its coordinate of largest variance, at most
    :data:`MAX_BRANCH_NODES` relaxations; refuted if every leaf is, each with its own exact
    identity).
``shor_sdp`` (``k = 1``, ``3 <= d <= 12``)
    The first-order (Shor) relaxation of the Schur-Cohn QMI at any ``d`` (:mod:`._shor`): the
    fixed (uncontrollable) factor of each closed-loop polynomial divided out exactly, a scaled
    basis (frequency scaling, a congruence of the Schur-Cohn matrices, affine coordinates around the
    search's best gain), hull rows and their products within each system, then across systems;
    only where no witness was found. ``t* < 0`` refutes with a Positivstellensatz identity
    re-checked in exact rational arithmetic; otherwise the BFGS search is restarted from the first
    moments.
``cqlf_lmi`` and ``dilated_lmi``
    Sufficient LMIs (:mod:`._lmi`, cvxpy + Clarabel). With ``methods=None`` they run only when no
    witness was found by the cheaper methods (both can fail when a stabilizer exists, the search
    cannot be refuted by them either way).
``wide_search``
    The last resort, only where nothing decided: the multi-start search again with
    :data:`WIDE_STARTS` starts whose random ones are spread :data:`WIDE_SPREADS` times wider
    (the first search mostly starts at LQR gains and misses stabilizing sets far from them),
    at most :data:`WIDE_EVALUATIONS` evaluations of ``max rho`` (a work budget: the same gains on
    any machine), and within what is left of the time budget when one is given.

*The precision limit.* When every stage has run and none found a floating-point witness, the LPs
kept by ``slab_lp``, ``jury_lp`` and ``coeff_hull`` are solved by an exact simplex
(:func:`~._lp.solve_strict_exact`), in that order, until one decides; its attempt is updated:
``t* <= 0`` refutes with exact multipliers; ``t* > 0`` gives an exact rational interior point,
the witness if the exact Schur-Cohn test of every closed loop proves it stabilizing
(:func:`~.proof.prove_schur_stabilizer`; always for the slab and Jury rows, which are exact).
This proves sets whose common stabilizing set is thinner than the LP tolerances and the numpy
margins (e.g. two ``d = 2, k = 1`` systems whose sets overlap on a width ``2^-40``), and changes
nothing where a floating-point witness exists.

Every floating-point witness is re-checked by :func:`~.verify.verify_common_stabilizer`
(eigenvalues, Cholesky of ``P_i - m ||P_i|| I`` and ``P_i - A_K^T P_i A_K - m ||P_i|| I``). A gain with every
``rho < 1`` that fails this re-check is ill-conditioned (a minimizer of ``max rho`` typically
has a defective closed loop, where ``||P_i||`` is beyond ``1/m``): it is moved to a
better-conditioned gain nearby (:func:`~._search.condition_witness`, descent on
``log sum_i tr P_i``), which is re-checked instead; the ``search`` stage also tries its other
runs' stabilizing gains. For the chosen witness the
best certified common contraction factor is found per system, exactly: for any
``gamma > rho(A_Ki)`` the scaled Stein equation ``P_i = (A_Ki/gamma)^T P_i (A_Ki/gamma) + I``
has a solution with ``A_Ki^T P_i A_Ki = gamma^2 (P_i - I) < gamma^2 P_i``; ``gamma`` is lowered
towards ``max_i rho(A_Ki)`` while the Cholesky re-check of ``gamma^2 P_i - A_Ki^T P_i A_Ki``
succeeds. (With per-system ``P_i`` and ``K`` fixed, the infimum of certifiable ``gamma`` is
exactly ``max_i rho(A_Ki)``, so no LMI is needed for the decay margin.) An exact rational
witness (``Candidate.K_exact``) is certified by the exact Schur-Cohn test instead, which is
stronger than the numpy re-check (still reported: the eigenvalues of its float rounding); it
carries no ``P_i`` and no decay rate, and is chosen only when no floating-point witness exists.

Extension points
----------------
*A new method* is one stage function ``stage(ctx: StageContext) -> StageOutcome`` and one
:class:`Stage` entry in :data:`STAGES` at its place in the cost order (:data:`METHODS` is derived
from it). A stage reads the run state from ``ctx`` (systems, the given gain, ``rng``, ``margin``,
the time left, the attempts and witnesses so far) and returns its verdict: a witness gain goes
through :meth:`StageContext.propose` (the numpy re-check decides ``"certified"``), a refutation is
a :class:`Refutation` with its certificate (the loop then stops and marks the rest skipped).
``Stage(..., only_without_witness=True)`` makes the automatic strategy skip a stage once a
witness exists (as for the LMIs). A new kind of refutation certificate joins the union type of
:attr:`Refutation.certificate` and the branch of :meth:`Refutation.to_dict`.

*A post-verdict step* takes the :class:`StabilizerCertificate` that :func:`_verdict` (or
:func:`_refuted`) builds from the finished run and returns it with more evidence
(``dataclasses.replace``), as :func:`_with_proof` does.

The exact step
--------------
A certified or refuted verdict is then proved in exact rational arithmetic (:mod:`.proof`,
:mod:`.certificate`): the claim becomes the evidence block of an ``lqr-meta/certificate`` and is
accepted by the independent checker :mod:`lqr_meta_analysis.certify.standalone` (``proof.verdict ==
"proved"``), or the verdict stays floating-point with the reason (``"certified"`` /
``"numerical"``). The ``pbh`` stage settles every flagged mode exactly before it refutes: a mode
that is uncontrollable in exact arithmetic but inside the unit disk (a float PBH test with its
tolerance calls ``|lambda| = 1 - 1e-12`` unstable) does not refute.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_gain
from .._core.values import to_jsonable
from ..systems import SystemSet, as_system_set
from ._coeff import MAX_MONOMIALS, coeff_hull_system
from ._lp import (
    MotzkinCertificate,
    StrictSystem,
    jury2_system,
    necessary_system,
    slab_system,
    solve_strict,
    solve_strict_exact,
)
from ._moment import BranchCertificate, MomentCertificate
from ._pbh import PBHResult, pbh_test
from ._result import STATUSES, MethodOutcome
from ._search import (
    MARGIN_ITERATIONS,
    SearchResult,
    condition_witness,
    improve_margin,
    search_common_stabilizer,
)
from ._shor import ShorCertificate, shor_relaxation
from .certificate import Proof, prove_verdict, unproved
from .proof import PROOF_BUDGET, FracMatrix, prove_schur_stabilizer, prove_uncontrollable_mode
from .verify import Verification, lyapunov_certificates, verify_common_stabilizer

__all__ = [
    "MARGIN_EFFORTS",
    "METHODS",
    "STAGES",
    "Candidate",
    "DecayCertificate",
    "Refutation",
    "StabilizerCertificate",
    "Stage",
    "StageContext",
    "StageOutcome",
    "certified_decay_rate",
    "certify_common_stabilizer",
    "lyapunov_evidence",
]

#: Values of ``margin_effort`` (see :func:`certify_common_stabilizer`).
MARGIN_EFFORTS = ("bounded", "full")
#: Fractions of the gap ``1 - max rho`` tried (in order) when lowering the certified decay rate.
DECAY_STEPS = (0.5, 0.2, 0.1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6)


# --------------------------------------------------------------------------------------------
# result values


@dataclass(frozen=True)
class Refutation:
    """A certificate that no common stabilizer exists.

    Attributes
    ----------
    method : str
        The method that refuted (``"pbh"``, an LP method or ``"moment_sdp"``).
    explanation : str
        The certificate in words.
    certificate : PBHResult, MotzkinCertificate or MomentCertificate
        An uncontrollable mode with ``|lambda| >= 1`` of one system, exact Motzkin multipliers
        of an infeasible system of strict linear inequalities in ``vec(K)`` (or, for
        ``coeff_hull`` with ``k >= 2``, in its lifted monomials), or a Positivstellensatz identity.
    t : float or None
        For an LP refutation, the LP optimum ``t*`` (``<= 0``, or None if the primal LP failed);
        for ``moment_sdp`` the relaxation's ``t* < 0``.
    """

    method: str
    explanation: str
    certificate: PBHResult | MotzkinCertificate | MomentCertificate | BranchCertificate | ShorCertificate
    t: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The ``refutation`` object of the check schema: method, explanation and the numbers."""
        out: dict[str, Any] = {"method": self.method, "explanation": self.explanation}
        if isinstance(self.certificate, PBHResult):
            out.update(self.certificate.certificate())
        else:
            out["t"] = self.t
            out.update(self.certificate.to_dict())
            out["explanation"] = self.explanation
        return to_jsonable(out)


@dataclass(frozen=True)
class StabilizerCertificate:
    """Verdict on Assumption 1.1 with its evidence.

    Attributes
    ----------
    status : str
        ``"certified"``, ``"refuted"`` or ``"inconclusive"``.
    method : str or None
        Method that decided (produced the witness or the refutation).
    message : str
    margin : float
        Relative margin of the Cholesky re-checks.
    attempts : tuple of MethodOutcome
        Every method of :data:`METHODS` selected, in the order run.
    K : ndarray or None
        Certified common stabilizer (``u = -K x``).
    rho : tuple of float or None
        ``rho(A_i - B_i K)`` per system.
    max_rho : float or None
    P : tuple of ndarray or None
        Per-system Lyapunov matrices with ``P_i > 0``, ``P_i - A_Ki^T P_i A_Ki > 0`` and
        ``A_Ki^T P_i A_Ki <= decay_rate^2 P_i`` (re-checked in numpy with ``margin``).
    decay_rate : float or None
        Certified common contraction factor ``gamma < 1`` (so ``rho(A_Ki) <= gamma`` for all i).
    refutation : Refutation or None
    verification : Verification or None
        :func:`verify_common_stabilizer` of ``(K, P)``.
    proof : Proof or None
        The exact step (:mod:`.certificate`): ``proof.verdict`` is ``"proved"`` when the
        independent checker :mod:`lqr_meta_analysis.certify.standalone` accepts the claim in exact
        rational arithmetic, else ``"certified"`` (a stabilizer) or ``"numerical"`` (a
        refutation) with ``proof.reason`` (skipped, time budget used up, an inequality that
        failed). None when inconclusive.
    K_exact : tuple of tuple of Fraction or None
        An exact rational witness (an interior point of an exact LP) certified by the exact
        Schur-Cohn test; then ``K`` is its float rounding, ``P`` and ``decay_rate`` are None and
        ``verification`` (the numpy re-check of ``K``) may fail its Cholesky margins.
    """

    status: str
    method: str | None
    message: str
    margin: float
    attempts: tuple[MethodOutcome, ...]
    K: NDArray[np.float64] | None = None
    rho: tuple[float, ...] | None = None
    max_rho: float | None = None
    P: tuple[NDArray[np.float64], ...] | None = None
    decay_rate: float | None = None
    refutation: Refutation | None = None
    verification: Verification | None = None
    proof: Proof | None = None
    K_exact: FracMatrix | None = None

    @property
    def proved(self) -> bool:
        """The verdict is proved in exact arithmetic (see ``proof``)."""
        return self.proof is not None and self.proof.proved

    @property
    def exact_witness(self) -> bool:
        """Certified by an exact rational witness whose exact proof passed (``K_exact``): the
        numpy re-check of its float rounding does not decide it."""
        return self.status == "certified" and self.K_exact is not None and self.proved

    def to_dict(self) -> dict:
        out = {
            "status": self.status, "method": self.method, "message": self.message,
            "K": to_jsonable(self.K), "rho": to_jsonable(self.rho), "max_rho": to_jsonable(self.max_rho),
            "P": to_jsonable(self.P), "decay_rate": to_jsonable(self.decay_rate),
            "margin": self.margin, "refutation": to_jsonable(self.refutation),
            "attempts": [a.to_dict() for a in self.attempts],
            "verification": to_jsonable(self.verification),
            "proof": to_jsonable(self.proof),
        }
        if self.K_exact is not None:
            out["K_exact"] = [[str(x) for x in r] for r in self.K_exact]
        return out


@dataclass(frozen=True)
class DecayCertificate:
    """A certified common contraction factor: ``gamma`` with the Lyapunov matrices ``P`` and
    their numpy re-check (:func:`certified_decay_rate`)."""

    gamma: float
    P: tuple[NDArray[np.float64], ...]
    verification: Verification


def certified_decay_rate(systems, K: ArrayLike, *, margin: float = 1e-9) -> DecayCertificate | None:
    """Smallest ``gamma`` on the grid ``max rho + f (1 - max rho)``, ``f`` in ``DECAY_STEPS``,
    certified by scaled Stein solutions and the Cholesky re-check; None if ``max rho >= 1`` or
    even ``f = 0.5`` fails.

    Paper: Assumption 1 (a common stabilizer); ``gamma < 1`` certifies every ``rho(A_i - B_i K) <=
    gamma``.
    """
    S = as_system_set(systems)
    K = as_gain(K, S.k, S.d)
    A_Ks = [s.A - s.B @ K for s in S]
    r = max(float(np.max(np.abs(np.linalg.eigvals(F)))) for F in A_Ks)
    if not r < 1:
        return None
    best = None
    for f in DECAY_STEPS:
        gamma = r + f * (1.0 - r)
        P = lyapunov_certificates(A_Ks, gamma=gamma)
        if P is None:
            break
        chk = verify_common_stabilizer(S, K, P, margin=margin, gamma=gamma)
        if not chk.ok:
            break
        best = DecayCertificate(gamma=gamma, P=tuple(P), verification=chk)
    return best


def lyapunov_evidence(
    systems, K: ArrayLike, *, margin: float = 1e-9
) -> tuple[tuple[NDArray[np.float64], ...] | None, float | None, Verification]:
    """``(P, gamma, verification)`` of a gain: the Lyapunov matrices and contraction factor of
    :func:`certified_decay_rate`, else the plain Stein certificate (``gamma`` None, ``P_i`` solving
    ``P = A_Ki^T P A_Ki + I``, re-checked by :func:`~.verify.verify_common_stabilizer`). ``P`` is
    None when some ``rho(A_i - B_i K) >= 1``; ``verification.ok`` says whether the re-check passed.

    Paper: Assumption 1 (a common stabilizer, with its Lyapunov certificates).
    """
    S = as_system_set(systems)
    K = as_gain(K, S.k, S.d)
    dec = certified_decay_rate(S, K, margin=margin)
    if dec is not None:
        return dec.P, dec.gamma, dec.verification
    P = lyapunov_certificates([s.A - s.B @ K for s in S])
    return (None if P is None else tuple(P)), None, verify_common_stabilizer(S, K, margin=margin)


# --------------------------------------------------------------------------------------------
# stages


@dataclass(frozen=True)
class Candidate:
    """A witness gain that passed the numpy re-check, with the method that found it; or an
    exact rational witness ``K_exact`` that passed the exact Schur-Cohn test (``K`` its float
    rounding, ``max_rho`` the numpy value there)."""

    method: str
    K: NDArray[np.float64]
    max_rho: float
    K_exact: FracMatrix | None = None


@dataclass(frozen=True)
class StageOutcome:
    """What one stage found: its verdict, a one-line message, JSON-able evidence, and the
    witness (``status == "certified"``) or the refutation (``status == "refuted"``)."""

    status: str
    message: str
    evidence: Mapping[str, Any] = field(default_factory=dict)
    candidate: Candidate | None = None
    refutation: Refutation | None = None

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"stage status {self.status!r} not in {STATUSES}")
        if (self.status == "certified") != (self.candidate is not None):
            raise ValueError("a stage is 'certified' exactly when it returns a candidate")
        if (self.status == "refuted") != (self.refutation is not None):
            raise ValueError("a stage is 'refuted' exactly when it returns a refutation")


@dataclass
class StageContext:
    """The run state handed to every stage (read it; the loop appends attempts and witnesses).

    Attributes
    ----------
    systems : SystemSet
    gain : ndarray or None
        The user's candidate gain.
    rng : Generator
    margin : float
        Relative Cholesky margin of the re-checks.
    search_starts : int
    time_budget : float or None
        Seconds for the whole run (see :meth:`remaining`).
    auto : bool
        The automatic strategy (``methods=None``).
    margin_effort : str
        ``"bounded"`` or ``"full"``: the search's effort once a witness exists (automatic strategy).
    attempts : list of MethodOutcome
        The attempts so far.
    candidates : list of Candidate
        The re-checked witnesses so far.
    exact_lps : list of (method, StrictSystem)
        LPs that floating point left undecided, for the exact step at the precision limit.
    """

    systems: SystemSet
    gain: NDArray[np.float64] | None
    rng: np.random.Generator
    margin: float
    search_starts: int
    time_budget: float | None
    auto: bool
    margin_effort: str = "bounded"
    attempts: list[MethodOutcome] = field(default_factory=list)
    candidates: list[Candidate] = field(default_factory=list)
    exact_lps: list[tuple[str, StrictSystem]] = field(default_factory=list)
    t0: float = field(default_factory=time.perf_counter)

    def remaining(self) -> float | None:
        """Seconds left of ``time_budget`` (None: no budget)."""
        if self.time_budget is None:
            return None
        return max(self.time_budget - (time.perf_counter() - self.t0), 0.0)

    def propose(self, method: str, K: NDArray[np.float64], what: str) -> StageOutcome:
        """The outcome for a proposed witness ``K``: ``"certified"`` with a :class:`Candidate`
        if :func:`verify_common_stabilizer` accepts it, else ``"inconclusive"`` with the reasons."""
        chk = verify_common_stabilizer(self.systems, K, margin=self.margin)
        ev = {"K": K, "max_rho": chk.max_rho, "rho": list(chk.rho)}
        if chk.ok:
            return StageOutcome(
                status="certified",
                message=f"{what}: max rho = {chk.max_rho:.6g} < 1, Lyapunov re-check passed",
                evidence=ev,
                candidate=Candidate(method=method, K=K, max_rho=chk.max_rho),
            )
        failed = f"re-check failed ({'; '.join(chk.reasons[:2])})"
        if chk.max_rho < 1:
            # stabilizing but ill-conditioned (typically a defective closed loop at a minimizer
            # of max rho): move to a better-conditioned gain nearby and re-check that instead
            K2, _, _ = condition_witness(self.systems, K)
            chk2 = verify_common_stabilizer(self.systems, K2, margin=self.margin)
            if chk2.ok:
                return StageOutcome(
                    status="certified",
                    message=(f"{what}: max rho = {chk.max_rho:.6g} < 1 but {failed}; the conditioned "
                             f"gain nearby (descent on log sum_i tr P_i) has max rho = {chk2.max_rho:.6g} "
                             "< 1, Lyapunov re-check passed"),
                    evidence={"K": K2, "max_rho": chk2.max_rho, "rho": list(chk2.rho),
                              "unconditioned": ev},
                    candidate=Candidate(method=method, K=K2, max_rho=chk2.max_rho),
                )
            failed += ", also after conditioning"
        return StageOutcome(status="inconclusive", message=f"{what}: {failed}", evidence=ev)


@dataclass(frozen=True)
class Stage:
    """One method of :func:`certify_common_stabilizer`.

    Attributes
    ----------
    method : str
        Its name (an entry of :data:`METHODS`, the ``method`` of its :class:`MethodOutcome`).
    run : callable
        ``run(ctx: StageContext) -> StageOutcome``.
    only_without_witness : bool
        In the automatic strategy, skipped once a witness exists.
    """

    method: str
    run: Callable[[StageContext], StageOutcome]
    only_without_witness: bool = False


def _pbh(ctx: StageContext) -> StageOutcome:
    """Float PBH on every system; a flagged mode is then settled exactly
    (:func:`~.proof.prove_uncontrollable_mode`): exactly stable uncontrollable modes do not refute."""
    res = [pbh_test(s) for s in ctx.systems]
    names = [s.label for s in ctx.systems]
    cleared = []
    for r in (r for r in res if not r.stabilizable):
        i = names.index(r.name)
        exact = prove_uncontrollable_mode(ctx.systems[i], i)
        if exact.status == "stable":
            cleared.append(exact.reason)
            continue
        expl = (f"system {r.name!r} is not stabilizable: eigenvalue {r.eigenvalue:.6g} (|lambda| = "
                f"{r.modulus:.6g} >= 1) has a left eigenvector w with "
                f"||w^H B|| = {r.residual_B:.3g} and ||w^H (A - lambda I)|| = {r.residual_A:.3g} "
                "(PBH), so lambda is an eigenvalue of A - B K for every K")
        return StageOutcome(status="refuted", message=expl, evidence={"systems": res},
                            refutation=Refutation(method="pbh", explanation=expl, certificate=r))
    message = "every system is stabilizable (PBH); necessary only"
    if cleared:
        message = ("PBH in floating point flagged a mode, but exactly: " + "; ".join(cleared)
                   + "; so PBH does not refute")
    return StageOutcome(status="inconclusive", evidence={"systems": res}, message=message)


def _lp_refutation(
    method: str, t: float | None, cert: MotzkinCertificate, subject: str, verdict: str, meaning: str = ""
) -> StageOutcome:
    """The outcome of an infeasible LP (its Motzkin certificate); ``meaning`` (if given) says
    why the rows are necessary and is prepended to the refutation's explanation."""
    expl = f"{subject} " + "; ".join(cert.rows) + f" {verdict}: " + cert.explanation
    refutation = Refutation(method=method, explanation=meaning + cert.explanation, certificate=cert, t=t)
    return StageOutcome(status="refuted", message=expl, refutation=refutation,
                        evidence={"t": t, **cert.to_dict()})


#: Said by an LP stage that keeps its LP for the exact step (module docstring, the precision limit).
KEPT = "; kept for the exact simplex if no floating-point witness is found"


def _exact_lp(ctx: StageContext, method: str, st: StrictSystem, *, chebyshev: bool) -> StageOutcome:
    out = solve_strict(st)
    if out.feasible is False and out.certificate is not None:
        return _lp_refutation(method, out.t, out.certificate, "the strict inequalities",
                              "have no common solution")
    if out.feasible is None or out.x is None:
        ctx.exact_lps.append((method, st))
        return StageOutcome(status="inconclusive", evidence=out.to_dict(),
                            message=f"LP undecided (t* = {out.t}, {out.lp_status}){KEPT}")
    x = out.x
    if chebyshev:
        cheb = solve_strict(st, chebyshev_box=1e3 * (1.0 + float(np.max(np.abs(x)))))
        if cheb.feasible and cheb.x is not None:
            x = cheb.x
    S = ctx.systems
    found = ctx.propose(method, x.reshape(S.k, S.d), f"exact LP feasible (t* = {out.t:.6g}); witness")
    if found.status != "certified":
        ctx.exact_lps.append((method, st))
        return replace(found, message=found.message + KEPT)
    return found


def _exact_point(ctx: StageContext, method: str, st: StrictSystem, floating: MethodOutcome) -> StageOutcome:
    """The precision limit: ``st`` solved by the exact simplex after the float LP and its
    witness (the attempt ``floating``) decided nothing. ``t* <= 0`` refutes with exact
    multipliers; ``t* > 0`` gives an exact rational interior point, a witness if the exact
    Schur-Cohn test proves it stabilizing (always for the slab and Jury rows, which are exact)."""
    exact = solve_strict_exact(st)
    t = f"{exact.t} ~ {float(exact.t):.6g}" if len(str(exact.t)) <= 40 else f"{float(exact.t):.6g}"
    what = f"{floating.message.removesuffix(KEPT)}; exact simplex in rationals: t* = {t}"
    evidence = {**floating.evidence, "exact_t": str(exact.t)}
    if exact.certificate is not None:
        return _lp_refutation(method, float(exact.t), exact.certificate,
                              f"{what} <= 0: the strict inequalities", "have no common solution")
    if exact.x is None:  # t* <= 0 without a certificate, or a vertex failing its re-check: never seen
        return StageOutcome(status="inconclusive", evidence=evidence,
                            message=f"{what}, but its exact re-check failed")
    S = ctx.systems
    K_exact: FracMatrix = tuple(tuple(exact.x[a * S.d:(a + 1) * S.d]) for a in range(S.k))
    proof = prove_schur_stabilizer(S, K_exact)
    K = np.array([[float(x) for x in r] for r in K_exact])
    evidence.update({"K": K, "K_exact": [[str(x) for x in r] for r in K_exact]})
    if not proof.proved:
        return StageOutcome(status="inconclusive", evidence=evidence,
                            message=f"{what} > 0; its exact interior point is no stabilizer ({proof.reason})")
    chk = verify_common_stabilizer(S, K, margin=ctx.margin)
    evidence.update({"max_rho": chk.max_rho, "rho": list(chk.rho)})
    numpy = "passes" if chk.ok else "fails: too close to the boundary for its Lyapunov margins"
    message = (f"{what} > 0: exact rational interior point K, every A_i - B_i K Schur stable by the exact "
               f"Schur-Cohn test; the numpy re-check of its float rounding (max rho = {chk.max_rho:.16g}) "
               f"{numpy}")
    return StageOutcome(status="certified", message=message, evidence=evidence,
                        candidate=Candidate(method=method, K=K, max_rho=chk.max_rho, K_exact=K_exact))


def _slab_lp(ctx: StageContext) -> StageOutcome:
    S = ctx.systems
    if S.d != 1:
        return StageOutcome(status="skipped", message=f"exact LP needs d = 1; here (d, k) = ({S.d}, {S.k})")
    return _exact_lp(ctx, "slab_lp", slab_system(S), chebyshev=False)


def _jury_lp(ctx: StageContext) -> StageOutcome:
    S = ctx.systems
    if not (S.d == 2 and S.k == 1):
        return StageOutcome(status="skipped",
                            message=f"exact LP needs d = 2, k = 1; here (d, k) = ({S.d}, {S.k})")
    return _exact_lp(ctx, "jury_lp", jury2_system(S), chebyshev=True)


def _necessary_lp(ctx: StageContext) -> StageOutcome:
    st = necessary_system(ctx.systems)
    out = solve_strict(st)
    if out.feasible is False and out.certificate is not None:
        return _lp_refutation("necessary_lp", out.t, out.certificate, "necessary conditions",
                              "are incompatible")
    return StageOutcome(
        status="inconclusive",
        message=f"necessary conditions ({len(st.c)} affine inequalities) are satisfiable "
        f"(t* = {out.t}); they prove nothing",
        evidence={"t": out.t, "rows": st.labels},
    )


#: Largest d for the exact coefficient computation of ``coeff_hull`` (O((d+1)^k d^4) rationals).
MAX_COEFF_DIM = 12
#: Largest d of the moment relaxation (moment matrix 1 + d for k = 1, 1 + 2d + d(d-1)/2 for k = 2).
MAX_MOMENT_DIM = 8
#: Largest d of the moment relaxation for k = 3 (moment matrix 1 + 3d + 3 C(d, 2) + C(d, 3): 35 at
#: d = 4, 84 at d = 6, where one Clarabel solve alone exceeds the per-set budget).
MAX_MOMENT_DIM_K3 = 4
#: Work budget of ``moment_sdp``'s branch tree where the whole relaxation is feasible: at most this
#: many half-space relaxations (SDP solves; a refuted one adds its certificate SDP).
MAX_BRANCH_NODES = 10


def _coeff_hull(ctx: StageContext) -> StageOutcome:
    S = ctx.systems
    if S.d > MAX_COEFF_DIM or (S.d + 1) ** S.k > MAX_MONOMIALS:
        return StageOutcome(status="skipped",
                            message=f"(d, k) = ({S.d}, {S.k}): exact coefficients too costly (needs "
                            f"d <= {MAX_COEFF_DIM} and (d + 1)^k <= {MAX_MONOMIALS})")
    st, variables = coeff_hull_system(S)
    out = solve_strict(st)
    space = "vec(K)" if S.k == 1 else f"{len(variables)} lifted monomials of vec(K)"
    if out.feasible is False and out.certificate is not None:
        meaning = ("every common stabilizer K puts the closed-loop characteristic coefficients of each "
                   "system strictly inside the simplex spanned by (z-1)^j (z+1)^(d-j) (Fam & Meditch), i.e. "
                   f"all rows lambda_j(c_i(K)) > 0 hold, linear in {space}; but ")
        return _lp_refutation("coeff_hull", out.t, out.certificate,
                              f"coefficient-hull conditions (Fam-Meditch, linear in {space})",
                              "are incompatible", meaning)
    outcome = StageOutcome(
        status="inconclusive",
        message=f"coefficient-hull conditions ({len(st.c)} strict inequalities in {space}) are satisfiable "
        f"(t* = {out.t}); necessary only",
        evidence={"t": out.t, "rows": st.labels, "lp_status": out.lp_status},
    )
    if S.k == 1 and out.feasible is None:  # the precision limit
        ctx.exact_lps.append(("coeff_hull", st))
        return replace(outcome, message=f"coefficient-hull LP undecided in float (t* = {out.t}){KEPT}")
    return outcome


def _moment_sdp(ctx: StageContext) -> StageOutcome:
    S = ctx.systems
    if S.k > 3 or S.d > (MAX_MOMENT_DIM if S.k <= 2 else MAX_MOMENT_DIM_K3) or (S.k == 1 and S.d < 3):
        return StageOutcome(status="skipped",
                            message=f"implemented for k <= 2, d <= {MAX_MOMENT_DIM} (d >= 3 for k = 1, where "
                            f"jury_lp is exact below) and k = 3, d <= {MAX_MOMENT_DIM_K3}; "
                            f"here (d, k) = ({S.d}, {S.k})")
    from ._moment import branch_tree, moment_relaxation

    # the whole stage runs even when the time budget is used up: its size gate bounds its cost
    res = moment_relaxation(S)
    if res.status == "feasible" and res.K is not None:  # the first moments as a search start
        found = search_common_stabilizer(S, gains=[res.K], n_starts=2, rng=ctx.rng)
        if found.max_rho < 1:
            out = ctx.propose("moment_sdp", found.K, f"{res.message}; BFGS from its first moments")
            if out.candidate is not None:
                return StageOutcome(status=out.status, message=out.message, candidate=out.candidate,
                                    evidence={**res.evidence(), **out.evidence})
    levels: list[tuple[tuple, Any]] = [((), res)]
    if res.status in ("feasible", "inconclusive"):  # retry with all cross-system products
        res = moment_relaxation(S, products="all")
        levels.append(((), res))
    if len(levels) > 1:
        res = replace(res, seconds=sum(r.seconds for _, r in levels),
                      message=f"within-system products: {levels[0][1].message}; all products: {res.message}")
    split = None
    if res.status == "feasible" and res.Y is not None:  # a tree of half-spaces, each leaf refuted
        tree = branch_tree(S, res, max_nodes=MAX_BRANCH_NODES)
        levels += tree.nodes
        split, last, message = tree.certificate, tree.nodes[-1][1], f"{res.message}; {tree.message}"
        if split is not None:
            res = replace(res, status="refuted")
        elif last.status == "candidate":  # a half with a rank-one moment matrix: its gain is tried below
            res = last
        res = replace(res, seconds=sum(r.seconds for _, r in levels), message=message)
    per_level = [{"products": r.sizes.get("products"), "path": path, "status": r.status, "t": r.t,
                  "seconds": r.seconds, "solver_status": r.solver_status, "sizes": r.sizes}
                 for path, r in levels]
    evidence = {**res.evidence(), "levels": per_level}
    if split is not None:
        refutation = Refutation(method="moment_sdp", explanation=split.explanation, certificate=split,
                                t=res.t)
        return StageOutcome(status="refuted", message=res.message, evidence=evidence,
                            refutation=refutation)
    if res.status == "refuted" and res.certificate is not None:
        cert = res.certificate
        refutation = Refutation(method="moment_sdp", explanation=cert.explanation, certificate=cert, t=res.t)
        return StageOutcome(status="refuted", message=res.message, evidence=evidence, refutation=refutation)
    if res.status == "candidate" and res.K is not None:
        out = ctx.propose("moment_sdp", res.K, res.message)
        return StageOutcome(status=out.status, message=out.message, candidate=out.candidate,
                            evidence={**evidence, **out.evidence})
    return StageOutcome(status="inconclusive", message=res.message, evidence=evidence)


#: Largest d of the Shor stage (exact closed-loop coefficients and Schur-Cohn matrices in rationals).
MAX_SHOR_DIM = MAX_COEFF_DIM


def _shor_sdp(ctx: StageContext) -> StageOutcome:
    S = ctx.systems
    if S.k != 1 or not 3 <= S.d <= MAX_SHOR_DIM:
        return StageOutcome(status="skipped",
                            message=f"implemented for k = 1, 3 <= d <= {MAX_SHOR_DIM} (jury_lp is exact "
                            f"below); here (d, k) = ({S.d}, {S.k})")
    # the scaling's reference gain: the search's best (deterministic: a work budget), else K = 0
    ref = next((np.asarray(a.evidence["K"], dtype=np.float64) for a in reversed(ctx.attempts)
                if a.method == "search" and a.evidence.get("K") is not None), None)
    levels = []
    for products in ("system", "all"):  # within-system hull-row products, then all pairs
        res = shor_relaxation(S, K_ref=ref, products=products)
        levels.append(res)
        if res.status not in ("feasible", "inconclusive"):
            break
    if len(levels) > 1:
        res = replace(res, seconds=sum(r.seconds for r in levels),
                      message=f"within-system products: {levels[0].message}; all products: {res.message}")
    per_level = [{"products": r.basis.products, "status": r.status, "t": r.t, "seconds": r.seconds,
                  "solver_status": r.moment.solver_status, "sizes": r.moment.sizes} for r in levels]
    evidence = {**res.evidence(), "levels": per_level,
                "reference_gain": "search" if ref is not None else "zero"}
    if res.status == "refuted" and res.certificate is not None:
        cert = res.certificate
        refutation = Refutation(method="shor_sdp", explanation=cert.explanation, certificate=cert, t=res.t)
        return StageOutcome(status="refuted", message=res.message, evidence=evidence, refutation=refutation)
    if res.K is not None and res.status in ("candidate", "feasible"):  # the first moments as a start
        found = search_common_stabilizer(S, gains=[res.K], n_starts=2, rng=ctx.rng)
        if found.max_rho < 1:
            out = ctx.propose("shor_sdp", found.K, f"{res.message}; BFGS from its first moments")
            if out.candidate is not None:
                return StageOutcome(status=out.status, message=out.message, candidate=out.candidate,
                                    evidence={**evidence, **out.evidence})
    return StageOutcome(status="inconclusive", message=res.message, evidence=evidence)


def _given_gain(ctx: StageContext) -> StageOutcome:
    if ctx.gain is None:
        return StageOutcome(status="skipped", message="no gain given")
    return ctx.propose("given_gain", ctx.gain, "given gain")


def _zero_gain(ctx: StageContext) -> StageOutcome:
    S = ctx.systems
    return ctx.propose("zero_gain", np.zeros((S.k, S.d)), "K = 0 (open loop)")


def _margin(ctx: StageContext) -> StageOutcome:
    """Bounded effort on the margin of an existing witness (see the module docstring)."""
    start = min(ctx.candidates, key=lambda c: c.max_rho)
    found = improve_margin(ctx.systems, [c.K for c in ctx.candidates], max_iter=MARGIN_ITERATIONS)
    effort = (f"bounded margin effort: BFGS from the {len(ctx.candidates)} witness(es) for at most "
              f"{MARGIN_ITERATIONS} iterations")
    more = ("more effort (margin_effort='full', CLI --margin-effort full) runs the multi-start search "
            f"({ctx.search_starts} starts, up to 230 BFGS iterations each), which may lower max rho "
            "further (a smaller max rho gives a larger certified decay margin, not a different verdict)")
    if not found.max_rho < start.max_rho:
        return StageOutcome(status="inconclusive", evidence={"runs": found.runs, "effort": "bounded"},
                            message=f"{effort}: no lower max rho than {start.max_rho:.6g} "
                            f"(witness of {start.method}); {more}")
    out = ctx.propose("search", found.K, f"{effort}: max rho {start.max_rho:.6g} -> {found.max_rho:.6g}")
    return StageOutcome(status=out.status, message=f"{out.message}; {more}", candidate=out.candidate,
                        evidence={**out.evidence, "runs": found.runs, "effort": "bounded"})


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


#: Share of the remaining time budget the search may use (the rest is left to moment_sdp and the LMIs).
SEARCH_SHARE = 0.5


def _search(ctx: StageContext) -> StageOutcome:
    if ctx.auto and ctx.candidates and ctx.margin_effort == "bounded":
        return _margin(ctx)
    gains = ([ctx.gain] if ctx.gain is not None else []) + [c.K for c in ctx.candidates]
    left = ctx.remaining()
    found = search_common_stabilizer(ctx.systems, gains=gains, n_starts=ctx.search_starts, rng=ctx.rng,
                                     time_budget=None if left is None else SEARCH_SHARE * left)
    return _searched(ctx, "search", found, f"BFGS search ({len(found.runs)} starts)")


#: Other runs' stabilizing gains a search stage proposes when its best gain fails the re-check.
ALTERNATIVES = 3


def _searched(ctx: StageContext, method: str, found: SearchResult, what: str) -> StageOutcome:
    """The outcome of a search stage: its best gain proposed (then up to :data:`ALTERNATIVES`
    other runs' stabilizing gains, best first, while the re-check fails), or inconclusive with
    the best max rho."""
    if not found.max_rho < 1:
        return StageOutcome(status="inconclusive", message=f"{what}: best max rho = {found.max_rho:.6g} >= 1",
                            evidence={"runs": found.runs, "best_max_rho": found.max_rho, "K": found.K,
                                      "stopped_by": found.stopped_by, "evaluations": found.evaluations})
    out = ctx.propose(method, found.K, what)
    tried = 0
    for j, K in enumerate(found.alternatives[:ALTERNATIVES]):
        if out.status == "certified":
            break
        tried += 1
        alt = ctx.propose(method, K, f"{what}, the run with the {_ordinal(j + 2)} smallest max rho")
        if alt.status == "certified":
            out = alt
    if out.status != "certified" and tried:
        out = replace(out, message=f"{out.message}; the next {tried} runs' stabilizing gains failed it too")
    return StageOutcome(status=out.status, message=out.message, candidate=out.candidate,
                        evidence={**out.evidence, "runs": found.runs, "stopped_by": found.stopped_by,
                                  "evaluations": found.evaluations})


def _lmi(ctx: StageContext, method: str) -> StageOutcome:
    if ctx.remaining() == 0.0:
        return StageOutcome(status="skipped", message=f"time budget of {ctx.time_budget:g} s used up")
    from . import _lmi

    out = (_lmi.cqlf_lmi if method == "cqlf_lmi" else _lmi.dilated_lmi)(ctx.systems, margin=ctx.margin)
    candidate = None
    if out.status == "certified" and out.K is not None and out.verification is not None:
        candidate = Candidate(method=method, K=out.K, max_rho=out.verification.max_rho)
    return StageOutcome(status="certified" if candidate is not None else "inconclusive",
                        message=out.message, evidence=out.evidence(), candidate=candidate)


def _cqlf_lmi(ctx: StageContext) -> StageOutcome:
    return _lmi(ctx, "cqlf_lmi")


def _dilated_lmi(ctx: StageContext) -> StageOutcome:
    return _lmi(ctx, "dilated_lmi")


#: Starts of the ``wide_search`` stage and the spreads of its random starts (multiples of the
#: RMS entry of the mean system's LQR gain): wider than the first search's, which mostly starts
#: at the LQR gains. On the one (4, 2) set of the phase diagram the first search missed (best max
#: rho 1.052; a stabilizer with max rho 0.948 exists), 5-9 % of such starts reach max rho < 1
#: within the 30 screening iterations, against 0 of 150 at spread 1.
WIDE_STARTS = 96
WIDE_SPREADS = (1.0, 3.0, 10.0)
#: Evaluations of ``max rho`` and its gradient the ``wide_search`` stage may make, a work budget
#: (it replaces a 10 s wall-clock cap that, on a loaded machine, stopped the stage at (6, 3) and
#: changed its gains): all 96 starts with their screening and polishing took 9 800 - 11 400 at
#: every size measured from (4, 2) to (20, 10), about 10 s at (20, 10) on a quiet 2-core machine.
WIDE_EVALUATIONS = 12_000


def _wide_search(ctx: StageContext) -> StageOutcome:
    """Last resort when nothing decided: a longer multi-start search from wider random starts."""
    left = ctx.remaining()
    if left == 0.0:
        return StageOutcome(status="skipped", message=f"time budget of {ctx.time_budget:g} s used up")
    found = search_common_stabilizer(ctx.systems, n_starts=WIDE_STARTS, rng=ctx.rng, time_budget=left,
                                     spreads=WIDE_SPREADS, max_evaluations=WIDE_EVALUATIONS)
    spreads = "/".join(f"{x:g}" for x in WIDE_SPREADS)
    return _searched(ctx, "wide_search", found, f"wide search ({len(found.runs)} starts, random ones spread "
                     f"{spreads} x the LQR gain's RMS entry)")


#: The methods in the order they run (cheapest first); see "Extension points" above.
STAGES: tuple[Stage, ...] = (
    Stage("pbh", _pbh),
    Stage("zero_gain", _zero_gain),
    Stage("slab_lp", _slab_lp),
    Stage("jury_lp", _jury_lp),
    Stage("necessary_lp", _necessary_lp, only_without_witness=True),
    Stage("coeff_hull", _coeff_hull, only_without_witness=True),
    Stage("given_gain", _given_gain),
    Stage("search", _search),
    Stage("moment_sdp", _moment_sdp, only_without_witness=True),
    Stage("shor_sdp", _shor_sdp, only_without_witness=True),
    Stage("cqlf_lmi", _cqlf_lmi, only_without_witness=True),
    Stage("dilated_lmi", _dilated_lmi, only_without_witness=True),
    Stage("wide_search", _wide_search, only_without_witness=True),
)
#: Names of the methods, in the order of :data:`STAGES`.
METHODS = tuple(stage.method for stage in STAGES)


# --------------------------------------------------------------------------------------------
# the loop


def _refuted(
    ctx: StageContext, selected: frozenset[str], refutation: Refutation, message: str
) -> StabilizerCertificate:
    ran = {a.method for a in ctx.attempts}
    for m in (stage.method for stage in STAGES):
        if m in selected and m not in ran:
            ctx.attempts.append(MethodOutcome(method=m, status="skipped", seconds=0.0,
                                              message=f"not run: refuted by {refutation.method}"))
    return StabilizerCertificate(
        status="refuted", method=refutation.method, message=f"refuted by {refutation.method}: {message}",
        margin=ctx.margin, attempts=tuple(ctx.attempts), refutation=refutation,
    )


def _verdict(ctx: StageContext) -> StabilizerCertificate:
    """The certificate of a run that refuted nothing: the best witness with its certified decay
    rate and Lyapunov matrices, or inconclusive."""
    S, margin = ctx.systems, ctx.margin
    if not ctx.candidates:
        tried = ", ".join(f"{a.method}: {a.status}" for a in ctx.attempts)
        best = [a.evidence["best_max_rho"] for a in ctx.attempts
                if a.method in ("search", "wide_search") and a.evidence.get("best_max_rho") is not None]
        msg = "no common stabilizer found and no refutation certificate; tried " + tried
        if best:
            msg += f"; the searches' best max rho was {min(best):.6g}"
        return StabilizerCertificate(status="inconclusive", method=None, message=msg, margin=margin,
                                     attempts=tuple(ctx.attempts))
    best_candidate = min(ctx.candidates, key=lambda c: c.max_rho)
    if best_candidate.K_exact is not None:  # only when there is no floating-point witness
        return _exact_verdict(ctx, best_candidate)
    method, K = best_candidate.method, best_candidate.K
    P_or_none, gamma, chk = lyapunov_evidence(S, K, margin=margin)
    # None only if some rho(A_i - B_i K) >= 1, but every candidate passed the same eigenvalue
    # check in verify_common_stabilizer
    assert P_or_none is not None, "a verified candidate gain has rho < 1 for every system"
    P = P_or_none
    rho = chk.rho
    msg = (f"certified by {method}: K with max_i rho(A_i - B_i K) = {max(rho):.6g} < 1; per-system Lyapunov "
           f"matrices re-checked in numpy (Cholesky with relative margin {margin:g})")
    msg += (f"; certified common contraction factor gamma = {gamma:.6g}" if gamma is not None
            else "; no decay rate certified")
    first = ctx.candidates[0]
    if first.method != method:
        msg += (f"; first witness: {first.method} (max rho = {first.max_rho:.6g}), "
                f"the smaller max rho is from {method}")
    return StabilizerCertificate(
        status="certified", method=method, message=msg, margin=margin, attempts=tuple(ctx.attempts),
        K=K, rho=rho, max_rho=max(rho), P=P, decay_rate=gamma, verification=chk,
    )


def _precision_limit(ctx: StageContext) -> StageOutcome | None:
    """The exact step at the precision limit (module docstring): the kept LPs in order until one
    decides; its attempt is replaced by the decided one (time added). None if none decides."""
    for method, st in ctx.exact_lps:
        i = next(j for j, a in enumerate(ctx.attempts) if a.method == method)
        t, a = time.perf_counter(), ctx.attempts[i]
        out = _exact_point(ctx, method, st, a)
        seconds = a.seconds + time.perf_counter() - t
        ctx.attempts[i] = MethodOutcome(method=method, status=out.status, seconds=seconds,
                                        message=out.message, evidence=dict(out.evidence))
        if out.candidate is not None:
            ctx.candidates.append(out.candidate)
        if out.status in ("certified", "refuted"):
            return out
    return None


def _exact_verdict(ctx: StageContext, best: Candidate) -> StabilizerCertificate:
    """The certificate of an exact rational witness (no floating-point witness was found)."""
    chk = verify_common_stabilizer(ctx.systems, best.K, margin=ctx.margin)
    msg = (f"certified by {best.method}: exact rational K with every A_i - B_i K Schur stable (exact "
           f"Schur-Cohn test); its float rounding has numpy max rho = {best.max_rho:.16g}, and the numpy "
           f"Lyapunov re-check {'passes' if chk.ok else 'fails'} (no P_i, no decay rate certified)")
    return StabilizerCertificate(
        status="certified", method=best.method, message=msg, margin=ctx.margin, attempts=tuple(ctx.attempts),
        K=best.K, rho=chk.rho, max_rho=chk.max_rho, verification=chk, K_exact=best.K_exact,
    )


def certify_common_stabilizer(
    systems,
    *,
    gain: ArrayLike | None = None,
    methods: tuple[str, ...] | list[str] | None = None,
    rng: np.random.Generator | int | None = None,
    margin: float = 1e-9,
    search_starts: int = 8,
    time_budget: float | None = None,
    prove: bool = True,
    proof_budget: float = PROOF_BUDGET,
    margin_effort: str = "bounded",
) -> StabilizerCertificate:
    """Certify or refute Assumption 1.1 (a common stabilizer of all systems), Section V.

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    gain : array_like, shape (k, d), optional
        A candidate gain to re-check (and to start the search from).
    methods : sequence of str, optional
        Subset of :data:`METHODS` to run, all of them, in the fixed order of :data:`METHODS`.
        Default ``None``: the automatic strategy (cheap first; LMIs only if no witness yet).
    rng : Generator, int or None
        Random starts of the search.
    margin : float, optional
        Relative Cholesky margin of the numpy re-checks.
    search_starts : int, optional
        Number of starting gains of the local search.
    time_budget : float, optional
        Seconds; the search may use :data:`SEARCH_SHARE` of what is left when it starts, and
        the LMIs are skipped once it is used up. ``moment_sdp`` always runs in full (two SDPs
        and a 2-start search at most; d <= 8 for k <= 2, d <= 4 for k = 3 bound its size). An
        LP, SDP or LMI solve already started is not interrupted (at (d, k) = (20, 10) one LMI
        solve takes 10-30 s on 2 cores).
    prove : bool, optional
        Prove the verdict in exact rational arithmetic (``proof``; default True). Otherwise
        ``proof.verdict`` is ``"certified"`` / ``"numerical"`` with the reason "skipped".
    proof_budget : float, optional
        Seconds for the exact step; when used up the verdict stays ``"certified"`` (the
        floating-point evidence) and ``proof.reason`` says so.
    margin_effort : {"bounded", "full"}, optional
        Automatic strategy only: once a cheaper stage has a witness, ``"bounded"`` (default)
        spends at most :data:`~._search.MARGIN_ITERATIONS` BFGS iterations per witness on
        lowering ``max rho``; ``"full"`` runs the multi-start search as when there is no witness.
        The verdict is the same either way (certified); only the witness and its margin differ.

    Returns
    -------
    StabilizerCertificate
        ``"refuted"`` only with a certificate (PBH or Motzkin); ``"certified"`` only with a gain and
        Lyapunov matrices that passed :func:`verify_common_stabilizer`; otherwise ``"inconclusive"``.

    Examples
    --------
    The paper's scalar counterexample (Section V): ``K`` would need to lie in
    ``(1/2, 1) \\cap (-2, 0)``.

    >>> from lqr_meta_analysis import LQRSystem
    >>> c = certify_common_stabilizer([LQRSystem([[3.0]], [[4.0]]), LQRSystem([[1.0]], [[-1.0]])])
    >>> c.status, c.method, [str(y) for y in c.refutation.certificate.multipliers]
    ('refuted', 'slab_lp', ['1/4', '1'])
    """
    S = as_system_set(systems)
    margin = float(margin)
    if not (np.isfinite(margin) and 0 <= margin < 1):
        raise ValueError(f"margin must be in [0, 1), got {margin!r}")
    if int(search_starts) < 1:
        raise ValueError(f"search_starts must be >= 1, got {search_starts!r}")
    if margin_effort not in MARGIN_EFFORTS:
        raise ValueError(f"margin_effort must be one of {list(MARGIN_EFFORTS)}, got {margin_effort!r}")
    names = [stage.method for stage in STAGES]
    if methods is not None:
        unknown = [m for m in methods if m not in names]
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; valid choices are {names}")
    selected = frozenset(names if methods is None else methods)
    ctx = StageContext(
        systems=S,
        gain=None if gain is None else as_gain(gain, S.k, S.d),
        rng=np.random.default_rng(rng),
        margin=margin,
        search_starts=int(search_starts),
        time_budget=time_budget,
        auto=methods is None,
        margin_effort=margin_effort,
    )
    for stage in STAGES:
        if stage.method not in selected:
            continue
        t = time.perf_counter()
        if ctx.auto and stage.only_without_witness and ctx.candidates:
            outcome = StageOutcome(status="skipped",
                                   message=f"not needed: witness found by {ctx.candidates[0].method}")
        else:
            outcome = stage.run(ctx)
        ctx.attempts.append(MethodOutcome(method=stage.method, status=outcome.status,
                                          seconds=time.perf_counter() - t, message=outcome.message,
                                          evidence=dict(outcome.evidence)))
        if outcome.refutation is not None:
            return _with_proof(S, _refuted(ctx, selected, outcome.refutation, outcome.message),
                               prove=prove, budget=proof_budget)
        if outcome.candidate is not None:
            ctx.candidates.append(outcome.candidate)
    if not ctx.candidates:
        exact = _precision_limit(ctx)
        if exact is not None and exact.refutation is not None:
            return _with_proof(S, _refuted(ctx, selected, exact.refutation, exact.message),
                               prove=prove, budget=proof_budget)
    return _with_proof(S, _verdict(ctx), prove=prove, budget=proof_budget)


def _with_proof(
    S: SystemSet, cert: StabilizerCertificate, *, prove: bool, budget: float
) -> StabilizerCertificate:
    """The post-verdict exact step: ``cert`` with its :class:`Proof` (unchanged if inconclusive)."""
    proof = prove_verdict(S, cert, time_budget=budget) if prove else unproved(cert, "exact step skipped")
    if proof is None:
        return cert
    if proof.proved:
        note = "; proved in exact rational arithmetic (independent checker certify/standalone.py)"
    else:
        note = f"; not proved exactly ({proof.reason}), so the verdict rests on floating point"
    return replace(cert, proof=proof, message=cert.message + note)
