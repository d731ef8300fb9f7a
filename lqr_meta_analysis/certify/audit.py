"""Audit of a policy ``K`` over a set of systems (issue 3: "Audit of a policy").

Per system: ``K*`` and ``J* = Tr(P* Psi)`` (DARE), a *certified lower bound* on ``J*`` from the
LQR SDP (:func:`riccati_lower_bound`), ``J(K)``, the exact suboptimality (Fazel et al. 2018,
Lemma 12, cost-difference lemma at ``K*`` where ``E_{K*} = 0``)

.. math:: J(K) - J^* = \\operatorname{Tr}\\big(\\Sigma_K (K - K^*)^T (R + B^T P^* B)(K - K^*)\\big),

the cost after one exact adaptation step ``J(K - eta grad J(K))`` and the stability margin
``1 - rho(A - B K)``; for the set, the paper's ratio (Section VI, :func:`maml.average_cost_ratio`)
before and after adaptation. A non-stabilizing ``K`` is reported per system (``status``), never
raised.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import lqr
from .._core.display import NotebookDisplay
from .._core.linalg import SteinSolver
from .._core.values import fields_jsonable, to_jsonable
from ..errors import NotStabilizableError, NotStabilizingError
from ..systems import LQRSystem, as_system_set

__all__ = [
    "FORMAT",
    "VERSION",
    "riccati_lower_bound",
    "LowerBound",
    "riccati_lower_bound_details",
    "PolicyAudit",
    "audit_policy",
]

#: ``"format"`` / ``"version"`` of the audit JSON (:meth:`PolicyAudit.to_document`).
FORMAT = "lqr-meta/audit"
VERSION = 1

#: Cholesky margin (relative to ``||M||_2``) for the rounded SDP certificate.
LMI_MARGIN = 1e-13


def _lmi(system: LQRSystem, P: np.ndarray) -> np.ndarray:
    A, B, Q, R = system.A, system.B, system.Q, system.R
    M = np.block([[Q + A.T @ P @ A - P, A.T @ P @ B], [B.T @ P @ A, R + B.T @ P @ B]])
    return 0.5 * (M + M.T)


def _feasible(system: LQRSystem, P: np.ndarray) -> bool:
    M = _lmi(system, P)
    n = M.shape[0]
    margin = LMI_MARGIN * max(1.0, float(np.linalg.norm(M, 2))) * n
    try:
        np.linalg.cholesky(M - margin * np.eye(n))
    except np.linalg.LinAlgError:
        return False
    return True


def _round(system: LQRSystem, P: np.ndarray) -> tuple[float, np.ndarray] | None:
    """Largest ``s`` in a geometric/bisection search with ``s P`` exactly feasible.

    ``M(s P) = s M(P) + (1 - s) blkdiag(Q, R)``: shrinking moves the LMI matrix toward
    ``blkdiag(Q, R) >> 0`` (when ``sigma_min(Q) > 0``), so a slightly infeasible ``P`` becomes
    feasible for ``s`` a little below 1.
    """
    P = 0.5 * (P + P.T)
    if _feasible(system, P):
        return 1.0, P
    lo = None
    for e in range(1, 17):
        s = 1.0 - 10.0 ** (-17 + e)
        if _feasible(system, s * P):
            lo = s
            break
    if lo is None:
        if _feasible(system, np.zeros_like(P)):
            return 0.0, np.zeros_like(P)
        return None
    hi = min(1.0, 1.0 - (1.0 - lo) / 10.0)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _feasible(system, mid * P):
            lo = mid
        else:
            hi = mid
    return lo, lo * P


def _round_shift(system: LQRSystem, P: np.ndarray) -> tuple[float, np.ndarray] | None:
    """Smallest ``delta`` (geometric search + bisection) with ``P - delta X`` exactly feasible.

    ``X`` solves ``X - A_*^T X A_* = I`` with ``A_* = A - B K*``. At ``P = P*`` the LMI matrix is
    singular with null space ``{(x, -K* x)}``, and on it the shift adds
    ``x^T (X - A_*^T X A_*) x = |x|^2 > 0``; this repairs feasibility also when ``Q`` is
    singular (where shrinking cannot). Returns ``(delta, P - delta X)``.
    """
    try:
        Ks, _ = lqr.optimal_gain(system)
    except NotStabilizableError:
        return None
    X = SteinSolver(system.A - system.B @ Ks).solve(np.eye(system.d), transpose=True)
    scale = max(float(np.linalg.norm(P, 2)), 1e-300) / float(np.linalg.norm(X, 2))
    P = 0.5 * (P + P.T)
    hi = None
    for e in range(-15, 1):
        delta = scale * 10.0**e
        if _feasible(system, P - delta * X):
            hi = delta
            break
    if hi is None:
        return None
    lo = hi / 10.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _feasible(system, P - mid * X):
            hi = mid
        else:
            lo = mid
    return hi, P - hi * X


@dataclass(frozen=True)
class LowerBound:
    """A certified lower bound ``Tr(P Psi) <= J*`` and where it came from.

    ``value`` is None if no candidate could be rounded to exact feasibility (then ``message``
    says why). ``certified`` means: ``M(P) - margin I`` passed Cholesky in numpy, with
    ``M(P) = [[Q + A^T P A - P, A^T P B], [B^T P A, R + B^T P B]]``.
    ``sdp_rounded_value`` is the certified bound from the SDP solution alone (None if its
    rounding failed); ``value`` is the best over the SDP and DARE candidates.
    """

    value: float | None
    source: str
    shrink: float | None
    solver_status: str
    sdp_value: float | None
    sdp_rounded_value: float | None
    message: str
    P: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {
            k: to_jsonable(getattr(self, k))
            for k in (
                "value",
                "source",
                "shrink",
                "solver_status",
                "sdp_value",
                "sdp_rounded_value",
                "message",
            )
        }


def riccati_lower_bound_details(system: LQRSystem) -> LowerBound:
    """Certified lower bound on ``J*`` from the LQR SDP dual (Balakrishnan & Vandenberghe 2003).

    Solve ``max Tr(P Psi)`` s.t. ``M(P) >> 0`` (``P`` symmetric) with cvxpy + Clarabel. Every
    feasible ``P`` satisfies ``P <= P*`` (a ``Q``-function argument: ``x^T P x <= x^T P* x``
    along optimal trajectories), hence ``Tr(P Psi) <= J*``. The solver's ``P`` (and, as a
    second candidate, the DARE's ``P*``, which is feasible only up to rounding) is *rounded* to
    exact feasibility by shrinking it (:func:`_round`) until ``M(P)`` passes a numpy Cholesky test
    with a margin; the best rounded candidate is returned.

    Paper: bounds ``J_i(K_i*)``, the denominators of the metric of Section VI (the SDP is not in the
    paper).
    """
    import cvxpy as cp

    d = system.d
    k = system.k
    P = cp.Variable((d, d), symmetric=True)
    A, B, Q, R = system.A, system.B, system.Q, system.R
    M = cp.bmat([[Q + A.T @ P @ A - P, A.T @ P @ B], [B.T @ P @ A, R + B.T @ P @ B]])
    prob = cp.Problem(cp.Maximize(cp.trace(P @ system.Psi)), [0.5 * (M + M.T) >> 0])
    status, sdp_value, cands = "not run", None, []
    try:
        with warnings.catch_warnings():  # an inaccurate solve is reported in `solver_status`
            warnings.simplefilter("ignore")
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10, max_iter=400)
        status = str(prob.status)
        if P.value is not None and prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            sdp_value = float(prob.value)
            cands.append(("sdp", np.asarray(P.value)))
    except cp.error.SolverError as exc:
        status = f"solver error: {exc}"
    try:
        _, Pstar = lqr.optimal_gain(system)
        cands.append(("dare", Pstar))
    except NotStabilizableError:
        pass
    best, sdp_rounded = None, None
    for name, Pc in cands:
        for how, rounder in (("shrink", _round), ("shift", _round_shift)):
            r = rounder(system, Pc)
            if r is None:
                continue
            s, Pr = r
            val = float(np.sum(Pr * system.Psi))
            if best is None or val > best[0]:
                best = (val, f"{name}/{how}", s, Pr)
            if name == "sdp" and (sdp_rounded is None or val > sdp_rounded):
                sdp_rounded = val
    del k
    if best is None:
        return LowerBound(
            None,
            "none",
            None,
            status,
            sdp_value,
            None,
            "no candidate P could be rounded to exact feasibility "
            "(sigma_min(Q) = 0 makes shrinking ineffective)",
        )
    val, name, s, Pr = best
    what = f"{s:.17g} x P" if name.endswith("shrink") else f"P - {s:.3g} X"
    return LowerBound(
        val,
        name,
        s,
        status,
        sdp_value,
        sdp_rounded,
        f"Tr(P Psi) with {what} ({name}); M(P) passed Cholesky with margin",
        Pr,
    )


def riccati_lower_bound(system: LQRSystem) -> float:
    """Certified lower bound on ``J*`` (see :func:`riccati_lower_bound_details`); NaN if none.

    Paper: bounds ``J_i(K_i*)`` (Section III-A), the denominators of the metric of Section VI.
    """
    v = riccati_lower_bound_details(system).value
    return float("nan") if v is None else v


@dataclass(frozen=True, repr=False)
class PolicyAudit(NotebookDisplay):
    """Audit of a gain over a set (see module docstring).

    Attributes
    ----------
    K : ndarray
    eta : float
    per_system : tuple of dict
        ``name, weight, status`` (``"ok"``, ``"not-stabilizing"``, ``"adapted-not-stabilizing"``,
        ``"not-stabilizable"``), ``K_star, J_star, J_star_lower_bound, lower_bound``,
        ``J, suboptimality, suboptimality_direct, J_adapted, rho, stability_margin``,
        ``rho_adapted``.
    ratio_before, ratio_after : float or None
        ``sum p_i (J_i - J_i*) / sum p_i J_i*`` at ``K`` and at the adapted gains ``K'_i``;
        None if some system is not stabilized.
    all_stabilizing : bool
    """

    K: np.ndarray
    eta: float
    per_system: tuple
    ratio_before: float | None
    ratio_after: float | None
    all_stabilizing: bool
    message: str

    @property
    def failing_systems(self) -> tuple[str, ...]:
        """Names of the systems that ``K`` does not stabilize."""
        return tuple(r["name"] for r in self.per_system if r["status"] == "not-stabilizing")

    @property
    def max_rho(self) -> float | None:
        """``max_i rho(A_i - B_i K)`` (None if no system has a finite value)."""
        rhos = [r["rho"] for r in self.per_system if r.get("rho") is not None and math.isfinite(r["rho"])]
        return max(rhos) if rhos else None

    def to_dict(self) -> dict:
        return fields_jsonable(self)

    def to_document(self, *, inputs: dict | None = None, provenance: dict | None | bool = True) -> dict:
        """The ``lqr-meta/audit`` JSON (version 1, docs/check-schema.md): ``format``,
        ``version``, ``inputs`` (the given entries and ``eta``), every field of :meth:`to_dict`,
        then ``failing_systems``, ``max_spectral_radius`` and ``provenance``.

        Parameters
        ----------
        inputs : dict, optional
            What was audited (the CLI passes the systems file, its sha256, the gain file, ...).
        provenance : dict or bool, optional
            A dict (e.g. :func:`lqr_meta_analysis.provenance.collect` with the command line),
            ``True`` (default: collected now) or ``False`` (``null``).
        """
        if provenance is True:
            from ..provenance import collect

            provenance = collect()
        elif provenance is False:
            provenance = None
        out: dict = {"format": FORMAT, "version": VERSION, "inputs": {**(inputs or {}), "eta": self.eta}}
        out.update(self.to_dict())
        out["failing_systems"] = list(self.failing_systems)
        out["max_spectral_radius"] = self.max_rho
        out["provenance"] = provenance
        return to_jsonable(out)

    def __repr__(self) -> str:
        def g(x: float | None) -> str:
            return "None" if x is None else f"{x:.6g}"

        return (
            f"PolicyAudit(n={len(self.per_system)}, all_stabilizing={self.all_stabilizing}, "
            f"ratio_before={g(self.ratio_before)}, ratio_after={g(self.ratio_after)}, eta={self.eta:g})"
        )


def exact_suboptimality(system: LQRSystem, K: ArrayLike, K_star, P_star) -> float:
    """``Tr(Sigma_K (K - K*)^T (R + B^T P* B)(K - K*))`` (Fazel et al. 2018, Lemma 12)."""
    cl = lqr.evaluate(system, K)
    D = cl.K - K_star
    return float(np.trace(cl.Sigma @ D.T @ (system.R + system.B.T @ P_star @ system.B) @ D))


def audit_policy(systems, K: ArrayLike, *, eta: float, lower_bounds: bool = True) -> PolicyAudit:
    """Audit ``K`` over ``systems`` with inner step ``eta``.

    Paper: the metric of Section VI at ``K`` and after the inner step of eq. (obj).

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    K : array_like, shape (k, d)
    eta : float
        Inner step of the one exact adaptation step ``K - eta grad J_i(K)``.
    lower_bounds : bool
        Compute the SDP lower bounds (needs cvxpy; the slowest part).
    """
    S = as_system_set(systems)
    eta = float(eta)
    if not math.isfinite(eta) or eta < 0:
        raise ValueError(f"inner step eta must be finite and >= 0, got {eta!r}")
    Kg = np.asarray(K, dtype=np.float64)
    rows = []
    for s, p in zip(S, S.weights, strict=False):
        row: dict = {"name": s.label, "weight": float(p), "status": "ok"}
        Ks: NDArray[np.float64] | None
        Ps: NDArray[np.float64] | None
        try:
            Ks, Ps = lqr.optimal_gain(s)
            row.update(K_star=Ks, J_star=float(np.sum(Ps * s.Psi)))
        except NotStabilizableError as exc:
            row.update(status="not-stabilizable", message=str(exc))
            Ks = Ps = None
        if lower_bounds and Ks is not None:
            lb = riccati_lower_bound_details(s)
            row.update(J_star_lower_bound=lb.value, lower_bound=lb.to_dict())
        row["rho"] = lqr.spectral_radius(s, Kg)
        row["stability_margin"] = 1.0 - row["rho"]
        try:
            cl = lqr.evaluate(s, Kg)
        except NotStabilizingError as exc:
            row.update(status="not-stabilizing", J=None, message=str(exc))
            rows.append(row)
            continue
        row["J"] = cl.cost
        if Ks is not None:
            row["suboptimality"] = exact_suboptimality(s, Kg, Ks, Ps)
            row["suboptimality_direct"] = cl.cost - row["J_star"]
        Ka = cl.K - eta * cl.gradient
        row["K_adapted"] = Ka
        row["rho_adapted"] = lqr.spectral_radius(s, Ka)
        try:
            row["J_adapted"] = lqr.evaluate(s, Ka).cost
        except NotStabilizingError as exc:
            row.update(status="adapted-not-stabilizing", J_adapted=None, message=str(exc))
        rows.append(row)
    ok_before = all(r.get("J") is not None and "J_star" in r for r in rows)
    ok_after = ok_before and all(r.get("J_adapted") is not None for r in rows)
    w = np.array([r["weight"] for r in rows])
    before = after = None
    if ok_before:
        Js = np.array([r["J_star"] for r in rows])
        before = float(w @ (np.array([r["J"] for r in rows]) - Js) / (w @ Js))
        if ok_after:
            after = float(w @ (np.array([r["J_adapted"] for r in rows]) - Js) / (w @ Js))
    bad = [r["name"] for r in rows if r["status"] != "ok"]
    msg = "all systems stabilized before and after adaptation" if not bad else f"problems at {bad}"
    return PolicyAudit(
        K=Kg, eta=eta, per_system=tuple(rows), ratio_before=before, ratio_after=after,
        all_stabilizing=all(r.get("J") is not None for r in rows), message=msg,
    )
