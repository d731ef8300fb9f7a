"""Assumption 1.1 of the paper (Section V): is there a common stabilizer ``K`` with
``max_i rho(A_i - B_i K) < 1``?

:func:`certify_common_stabilizer` runs, cheapest first, and records every method
(:class:`~._result.MethodOutcome`):

``pbh``
    Per-system PBH stabilizability; an uncontrollable mode with ``|lambda| >= 1`` refutes
    (certificate: ``lambda`` and a left vector ``w`` with ``w^H A = lambda w^H``, ``w^H B = 0``).
``slab_lp`` (``d = 1``) and ``jury_lp`` (``d = 2, k = 1``)
    Exact LPs (:mod:`._lp`): infeasible -> refuted with Motzkin multipliers verified in exact
    rational arithmetic; feasible -> a witness (minimax for the slabs, Chebyshev center of the
    Jury polytope).
``necessary_lp``
    Affine necessary conditions (``|tr(A_i - B_i K)| < d``; Jury's for ``k = 1``); refutes only.
``given_gain``
    The user's gain, re-checked.
``search``
    Nonsmooth BFGS on ``max_i rho(A_i - B_i K)`` from several starts (:mod:`._search`).
``cqlf_lmi`` and ``dilated_lmi``
    Sufficient LMIs (:mod:`._lmi`, cvxpy + Clarabel). With ``methods=None`` they run only when no
    witness was found by the cheaper methods (both can fail when a stabilizer exists, the search
    cannot be refuted by them either way).

Every witness is re-checked by :func:`~.verify.verify_common_stabilizer` (eigenvalues, Cholesky
of ``P_i - m ||P_i|| I`` and ``P_i - A_K^T P_i A_K - m ||P_i|| I``). For the chosen witness the
best certified common contraction factor is found per system, exactly: for any
``gamma > rho(A_Ki)`` the scaled Stein equation ``P_i = (A_Ki/gamma)^T P_i (A_Ki/gamma) + I``
has a solution with ``A_Ki^T P_i A_Ki = gamma^2 (P_i - I) < gamma^2 P_i``; ``gamma`` is lowered
towards ``max_i rho(A_Ki)`` while the Cholesky re-check of ``gamma^2 P_i - A_Ki^T P_i A_Ki``
succeeds. (With per-system ``P_i`` and ``K`` fixed, the infimum of certifiable ``gamma`` is
exactly ``max_i rho(A_Ki)``, so no LMI is needed for the decay margin.)
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_gain
from ..systems import as_system_set
from ._lp import jury2_system, necessary_system, slab_system, solve_strict
from ._pbh import pbh_test
from ._result import MethodOutcome, to_jsonable
from ._search import search_common_stabilizer
from .verify import lyapunov_certificates, verify_common_stabilizer

__all__ = ["StabilizerCertificate", "certify_common_stabilizer", "METHODS", "certified_decay_rate"]

METHODS = ("pbh", "slab_lp", "jury_lp", "necessary_lp", "given_gain", "search", "cqlf_lmi", "dilated_lmi")

#: Fractions of the gap ``1 - max rho`` tried (in order) when lowering the certified decay rate.
DECAY_STEPS = (0.5, 0.2, 0.1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6)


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
    margin : float
        Relative margin of the Cholesky re-checks.
    refutation : dict or None
        ``{"method", "explanation", ...}`` with the certificate's numbers.
    attempts : tuple of MethodOutcome
    verification : dict or None
        Output of :func:`verify_common_stabilizer` for ``(K, P)``.
    """

    status: str
    method: str | None
    message: str
    K: NDArray[np.float64] | None
    rho: tuple[float, ...] | None
    max_rho: float | None
    P: tuple[NDArray[np.float64], ...] | None
    decay_rate: float | None
    margin: float
    refutation: dict | None
    attempts: tuple[MethodOutcome, ...]
    verification: dict | None = None

    def to_dict(self) -> dict:
        return {
            "status": self.status, "method": self.method, "message": self.message,
            "K": to_jsonable(self.K), "rho": to_jsonable(self.rho), "max_rho": to_jsonable(self.max_rho),
            "P": to_jsonable(self.P), "decay_rate": to_jsonable(self.decay_rate),
            "margin": self.margin, "refutation": to_jsonable(self.refutation),
            "attempts": [a.to_dict() for a in self.attempts],
            "verification": to_jsonable(self.verification),
        }


def certified_decay_rate(systems, K: ArrayLike, *, margin: float = 1e-9) -> tuple[float, list, dict] | None:
    """Smallest ``gamma`` on the grid ``max rho + f (1 - max rho)``, ``f`` in ``DECAY_STEPS``,
    certified by scaled Stein solutions and the Cholesky re-check; None if ``max rho >= 1`` or
    even ``f = 0.5`` fails. Returns ``(gamma, P, verification)``.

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
        if not chk["ok"]:
            break
        best = (gamma, P, chk)
    return best


class _Run:
    def __init__(self, budget: float | None) -> None:
        self.attempts: list[MethodOutcome] = []
        self.t0 = time.perf_counter()
        self.budget = budget

    def remaining(self) -> float | None:
        return None if self.budget is None else max(self.budget - (time.perf_counter() - self.t0), 0.0)

    def record(self, method, status, t_start, message, evidence=None) -> MethodOutcome:
        m = MethodOutcome(method, status, time.perf_counter() - t_start, message, evidence or {})
        self.attempts.append(m)
        return m


def certify_common_stabilizer(
    systems,
    *,
    gain: ArrayLike | None = None,
    methods: tuple[str, ...] | list[str] | None = None,
    rng: np.random.Generator | int | None = None,
    margin: float = 1e-9,
    search_starts: int = 8,
    time_budget: float | None = None,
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
        Seconds; the search stops when it is used up and the LMIs are then skipped (an LP or
        LMI solve already started is not interrupted; at (d, k) = (20, 10) one LMI solve takes
        10-30 s on 2 cores).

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
    >>> c.status, c.method, c.refutation["multipliers"]
    ('refuted', 'slab_lp', ['1/4', '1/1'])
    """
    S = as_system_set(systems)
    rng = np.random.default_rng(rng)
    margin = float(margin)
    if not (np.isfinite(margin) and 0 <= margin < 1):
        raise ValueError(f"margin must be in [0, 1), got {margin!r}")
    if int(search_starts) < 1:
        raise ValueError(f"search_starts must be >= 1, got {search_starts!r}")
    auto = methods is None
    if methods is None:
        selected = set(METHODS)
    else:
        unknown = [m for m in methods if m not in METHODS]
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; valid choices are {list(METHODS)}")
        selected = set(methods)
    K_given = None if gain is None else as_gain(gain, S.k, S.d)
    run = _Run(time_budget)
    d, k = S.d, S.k
    candidates: list[tuple[str, NDArray[np.float64], float]] = []

    def refute(method, explanation, cert) -> StabilizerCertificate:
        ran = {a.method for a in run.attempts}
        for m in METHODS:
            if m in selected and m not in ran:
                run.record(m, "skipped", time.perf_counter(), f"not run: refuted by {method}")
        ref = {"method": method, "explanation": explanation, **cert}
        return StabilizerCertificate("refuted", method, f"refuted by {method}: {explanation}", None, None,
                                     None, None, None, margin, ref, tuple(run.attempts))

    def lp_refute(method, t_start, out, subject, verdict) -> StabilizerCertificate:
        """Record and return the refutation by an infeasible LP (its Motzkin certificate)."""
        cert = out["certificate"]
        expl = f"{subject} " + "; ".join(cert["rows"]) + f" {verdict}: " + cert["explanation"]
        run.record(method, "refuted", t_start, expl, {"t": out["t"], **cert})
        return refute(method, expl, {"t": out["t"], **cert})

    def add_candidate(method, K, t_start, what) -> bool:
        chk = verify_common_stabilizer(S, K, margin=margin)
        ev = {"K": K, "max_rho": chk["max_rho"], "rho": [r["rho"] for r in chk["per_system"]]}
        if chk["ok"]:
            candidates.append((method, K, chk["max_rho"]))
            run.record(method, "certified", t_start, f"{what}: max rho = {chk['max_rho']:.6g} < 1, "
                       "Lyapunov re-check passed", ev)
            return True
        run.record(method, "inconclusive", t_start,
                   f"{what}: re-check failed ({'; '.join(chk['reasons'][:2])})", ev)
        return False

    # 1. PBH
    if "pbh" in selected:
        t = time.perf_counter()
        res = [pbh_test(s) for s in S]
        bad = [r for r in res if not r["stabilizable"]]
        if bad:
            r = bad[0]
            lam = complex(*r["eigenvalue"])
            expl = (f"system {r['name']!r} is not stabilizable: eigenvalue {lam:.6g} (|lambda| = "
                    f"{r['modulus']:.6g} >= 1) has a left eigenvector w with "
                    f"||w^H B|| = {r['residual_B']:.3g} and ||w^H (A - lambda I)|| = {r['residual_A']:.3g} "
                    "(PBH), so lambda is an eigenvalue of A - B K for every K")
            run.record("pbh", "refuted", t, expl, {"systems": res})
            return refute("pbh", expl, {k_: v for k_, v in r.items() if k_ != "checked"})
        run.record("pbh", "inconclusive", t, "every system is stabilizable (PBH); necessary only",
                   {"systems": res})

    # 2. exact LPs
    exact_lps = (("slab_lp", d == 1, slab_system), ("jury_lp", d == 2 and k == 1, jury2_system))
    for name, applies, build in exact_lps:
        if name not in selected:
            continue
        t = time.perf_counter()
        if not applies:
            need = "d = 1" if name == "slab_lp" else "d = 2, k = 1"
            run.record(name, "skipped", t, f"exact LP needs {need}; here (d, k) = ({d}, {k})")
            continue
        st = build(S)
        out = solve_strict(st)
        if out["feasible"] is False:
            return lp_refute(name, t, out, "the strict inequalities", "have no common solution")
        if out["feasible"] is None:
            run.record(name, "inconclusive", t, f"LP undecided (t* = {out['t']}, {out['lp_status']})", out)
            continue
        x = out["x"]
        if name == "jury_lp":
            cheb = solve_strict(st, chebyshev_box=1e3 * (1.0 + float(np.max(np.abs(x)))))
            if cheb["feasible"]:
                x = cheb["x"]
        add_candidate(name, x.reshape(k, d), t, f"exact LP feasible (t* = {out['t']:.6g}); witness")

    # 3. necessary-condition LP
    if "necessary_lp" in selected:
        t = time.perf_counter()
        if auto and candidates:
            run.record("necessary_lp", "skipped", t, f"not needed: witness found by {candidates[0][0]}")
        else:
            st = necessary_system(S)
            out = solve_strict(st)
            if out["feasible"] is False:
                return lp_refute("necessary_lp", t, out, "necessary conditions", "are incompatible")
            run.record("necessary_lp", "inconclusive", t,
                       f"necessary conditions ({len(st.c)} affine inequalities) are satisfiable "
                       f"(t* = {out['t']}); they prove nothing", {"t": out["t"], "rows": st.labels})

    # 4. given gain
    if "given_gain" in selected:
        t = time.perf_counter()
        if K_given is None:
            run.record("given_gain", "skipped", t, "no gain given")
        else:
            add_candidate("given_gain", K_given, t, "given gain")

    # 5. nonsmooth local search
    if "search" in selected:
        t = time.perf_counter()
        gains = ([K_given] if K_given is not None else []) + [c[1] for c in candidates]
        found = search_common_stabilizer(S, gains=gains, n_starts=search_starts, rng=rng,
                                         time_budget=run.remaining())
        if found["K"] is not None and found["max_rho"] < 1:
            add_candidate("search", found["K"], t, f"BFGS search ({len(found['runs'])} starts)")
            run.attempts[-1].evidence["runs"] = found["runs"]
        else:
            run.record("search", "inconclusive", t,
                       f"BFGS search from {len(found['runs'])} starts: best max rho = "
                       f"{found['max_rho']:.6g} >= 1",
                       {"runs": found["runs"], "best_max_rho": found["max_rho"], "K": found["K"]})

    # 6. LMIs
    for name in ("cqlf_lmi", "dilated_lmi"):
        if name not in selected:
            continue
        t = time.perf_counter()
        if auto and candidates:
            run.record(name, "skipped", t, f"not needed: witness found by {candidates[0][0]}")
            continue
        if run.remaining() == 0.0:
            run.record(name, "skipped", t, f"time budget of {time_budget:g} s used up")
            continue
        from . import _lmi

        out = (_lmi.cqlf_lmi if name == "cqlf_lmi" else _lmi.dilated_lmi)(S, margin=margin)
        ev = {k_: out[k_] for k_ in ("solver", "solver_status", "t", "K", "warnings")}
        if out["status"] == "certified":
            candidates.append((name, out["K"], out["verification"]["max_rho"]))
        run.record(name, out["status"], t, out["message"], ev)

    if not candidates:
        tried = ", ".join(f"{a.method}: {a.status}" for a in run.attempts)
        best = [a.evidence.get("best_max_rho") for a in run.attempts if a.method == "search"]
        msg = "no common stabilizer found and no refutation certificate; tried " + tried
        if best and best[0] is not None:
            msg += f"; the search's best max rho was {best[0]:.6g}"
        return StabilizerCertificate("inconclusive", None, msg, None, None, None, None, None, margin, None,
                                     tuple(run.attempts))
    method, K, _ = min(candidates, key=lambda c: c[2])
    dec = certified_decay_rate(S, K, margin=margin)
    if dec is not None:
        gamma, P, chk = dec
    else:  # fall back on the plain Stein certificate without a decay rate
        gamma, chk = None, verify_common_stabilizer(S, K, margin=margin)
        P_or_none = lyapunov_certificates([s.A - s.B @ K for s in S])
        # None only if some rho(A_i - B_i K) >= 1, but every candidate passed the same eigenvalue
        # check in verify_common_stabilizer
        assert P_or_none is not None, "a verified candidate gain has rho < 1 for every system"
        P = P_or_none
    rho = tuple(r["rho"] for r in chk["per_system"])
    msg = (f"certified by {method}: K with max_i rho(A_i - B_i K) = {max(rho):.6g} < 1; per-system Lyapunov "
           f"matrices re-checked in numpy (Cholesky with relative margin {margin:g})")
    msg += (f"; certified common contraction factor gamma = {gamma:.6g}" if gamma is not None
            else "; no decay rate certified")
    return StabilizerCertificate("certified", method, msg, K, rho, max(rho), tuple(P), gamma, margin, None,
                                 tuple(run.attempts), chk)
