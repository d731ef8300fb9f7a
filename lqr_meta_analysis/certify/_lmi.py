"""LMI sufficient conditions for a common stabilizer (cvxpy + Clarabel; imported lazily).

Both conditions are only *sufficient*: infeasibility never refutes Assumption 1.

* Common quadratic Lyapunov function (one ``P = Y^{-1}`` for all systems), in the usual
  ``Y = P^{-1}``, ``L = K Y`` parametrization (Schur complement of
  ``(A_i - B_i K) Y (A_i - B_i K)^T < Y``):

  .. math:: \\begin{bmatrix} Y & (A_i Y - B_i L)^T \\\\ A_i Y - B_i L & Y \\end{bmatrix} \\succ 0.

* The dilated LMI of de Oliveira, Bernussou & Geromel, "A new discrete-time robust stability
  condition", Systems & Control Letters 37 (1999) 261-265, Thm. 1 with a per-system ``P_i``:

  .. math:: \\begin{bmatrix} P_i & A_i G - B_i L \\\\ (A_i G - B_i L)^T & G + G^T - P_i \\end{bmatrix}
            \\succ 0, \\qquad K = L G^{-1}.

  Since ``G^T P_i^{-1} G \\succeq G + G^T - P_i``, it implies ``A_K P_i A_K^T \\prec P_i``, i.e.
  ``A_K^T P_i^{-1} A_K \\prec P_i^{-1}``: the numpy re-check uses ``P_i^{-1}``.

Strictness is a normalized margin: maximize ``t`` subject to ``LMI - t I \\succeq 0`` and
``Y \\preceq I`` (resp. ``P_i \\preceq I``), with norm caps on ``L`` and ``G`` to keep the
problem bounded. ``t* > 0`` with status ``optimal`` proposes ``K``; the proposal is certified only
if :func:`~lqr_meta_analysis.certify.verify.verify_common_stabilizer` accepts the solver's own
Lyapunov matrices.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .verify import Verification, verify_common_stabilizer

__all__ = ["LMIResult", "cqlf_lmi", "dilated_lmi", "CAP"]

#: Norm cap on ``L`` and ``G`` (times ``1 + max ||A_i||``), to keep the SDP bounded.
CAP = 1e3


@dataclass(frozen=True)
class LMIResult:
    """Result of :func:`cqlf_lmi` / :func:`dilated_lmi`.

    Attributes
    ----------
    status : str
        ``"certified"`` (the proposal passed :func:`verify_common_stabilizer` with the solver's
        own Lyapunov matrices) or ``"inconclusive"``.
    message : str
    solver, solver_status : str
    t : float or None
        Optimal margin ``t*``.
    K : ndarray or None
        Proposed gain.
    P : tuple of ndarray or None
        Per-system Lyapunov matrices of the proposal.
    warnings : tuple of str
        Warnings raised during the solve.
    verification : Verification or None
        The numpy re-check of ``(K, P)``.
    """

    status: str
    message: str
    solver: str
    solver_status: str
    t: float | None = None
    K: NDArray[np.float64] | None = None
    P: tuple[NDArray[np.float64], ...] | None = None
    warnings: tuple[str, ...] = ()
    verification: Verification | None = None

    def evidence(self) -> dict[str, Any]:
        """The JSON-able evidence of the ``methods`` entry."""
        return {"solver": self.solver, "solver_status": self.solver_status, "t": self.t, "K": self.K,
                "warnings": list(self.warnings)}


def _sym(M):
    return 0.5 * (M + M.T)


def _value(var: Any) -> NDArray[Any]:
    """The value of a cvxpy variable after a solve with status ``"optimal"`` (cvxpy then sets
    every variable's value; :func:`_finish` calls ``extract`` only in that case). A missing value
    raises LinAlgError, which :func:`_finish` reports as inconclusive (never certified)."""
    value = var.value
    if value is None:
        raise np.linalg.LinAlgError("cvxpy variable has no value after the solve")
    return value


def _solve(prob) -> tuple[str, list[str]]:
    import cvxpy as cp

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as exc:
            return f"solver error: {exc}", [str(w.message) for w in caught]
    return str(prob.status), [str(w.message) for w in caught]


def cqlf_lmi(systems, *, margin: float = 1e-9, gamma: float = 1.0) -> LMIResult:
    """Common quadratic Lyapunov LMI (one ``P``); ``gamma < 1`` certifies ``rho <= gamma`` for all.

    ``LMIResult.P`` is the common ``Y^{-1}`` repeated per system.
    """
    import cvxpy as cp

    d, k = systems.d, systems.k
    Y = cp.Variable((d, d), symmetric=True)
    L = cp.Variable((k, d))
    t = cp.Variable()
    cap = CAP * (1.0 + max(np.linalg.norm(s.A, 2) for s in systems))
    cons = [Y << np.eye(d), cp.norm(L, "fro") <= cap]
    for s in systems:
        X = (s.A @ Y - s.B @ L) / gamma
        cons.append(_sym(cp.bmat([[Y, X.T], [X, Y]])) - t * np.eye(2 * d) >> 0)
    prob = cp.Problem(cp.Maximize(t), cons)
    status, warns = _solve(prob)
    return _finish(systems, status, warns, t, lambda: (_value(L) @ np.linalg.inv(_value(Y)),
                                                       [np.linalg.inv(_sym(_value(Y)))] * len(systems)),
                   margin=margin, gamma=gamma, what="common quadratic Lyapunov LMI")


def dilated_lmi(systems, *, margin: float = 1e-9, gamma: float = 1.0) -> LMIResult:
    """Dilated LMI of de Oliveira, Bernussou & Geromel (1999) with per-system ``P_i``."""
    import cvxpy as cp

    d, k = systems.d, systems.k
    G = cp.Variable((d, d))
    L = cp.Variable((k, d))
    t = cp.Variable()
    Ps = [cp.Variable((d, d), symmetric=True) for _ in systems]
    cap = CAP * (1.0 + max(np.linalg.norm(s.A, 2) for s in systems))
    cons = [cp.norm(L, "fro") <= cap, cp.norm(G, "fro") <= cap]
    for s, P in zip(systems, Ps, strict=True):
        X = (s.A @ G - s.B @ L) / gamma
        cons += [P << np.eye(d), _sym(cp.bmat([[P, X], [X.T, G + G.T - P]])) - t * np.eye(2 * d) >> 0]
    prob = cp.Problem(cp.Maximize(t), cons)
    status, warns = _solve(prob)
    return _finish(systems, status, warns, t, lambda: (_value(L) @ np.linalg.inv(_value(G)),
                                                       [np.linalg.inv(_sym(_value(P))) for P in Ps]),
                   margin=margin, gamma=gamma, what="dilated LMI (de Oliveira et al. 1999)")


def _finish(systems, status, warns, t, extract, *, margin, gamma, what) -> LMIResult:
    def inconclusive(message: str, tv: float | None = None) -> LMIResult:
        return LMIResult(status="inconclusive", message=message, solver="CLARABEL", solver_status=status,
                         t=tv, warnings=tuple(warns))

    if status != "optimal" or t.value is None:
        return inconclusive(f"{what}: Clarabel returned status {status!r}"
                            + (f" ({'; '.join(warns)})" if warns else "")
                            + "; sufficient condition not established (this does not refute)")
    tv = float(t.value)
    if not tv > 0:
        return inconclusive(f"{what}: infeasible with a positive margin (t* = {tv:.3g} <= 0, Clarabel "
                            f"status {status!r}); a sufficient condition fails, which does not refute", tv)
    try:
        K, P = extract()
    except np.linalg.LinAlgError as exc:
        return inconclusive(f"{what}: t* = {tv:.3g} but the solution is singular ({exc}); inconclusive", tv)
    chk = verify_common_stabilizer(systems, K, P, margin=margin, gamma=gamma if gamma < 1 else None)
    if chk.ok:
        message = (f"{what}: t* = {tv:.3g} > 0 (Clarabel status {status!r}) and the numpy re-check "
                   f"of K and the Lyapunov matrices passed; max rho = {chk.max_rho:.6g}")
    else:
        message = (f"{what}: t* = {tv:.3g} (Clarabel status {status!r}) but the numpy "
                   "re-check failed: " + "; ".join(chk.reasons[:3]))
    return LMIResult(status="certified" if chk.ok else "inconclusive", message=message, solver="CLARABEL",
                     solver_status=status, t=tv, K=K, P=tuple(P), warnings=tuple(warns), verification=chk)
