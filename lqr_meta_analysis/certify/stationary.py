"""Assumption 1.2 of the paper (Section V): a stationary point of the meta-objective inside the
intersection of the stabilizing sets.

:func:`check_stationary_point` runs exact meta-gradient descent on

.. math:: \\mathcal{L}(K) = \\sum_i p_i J_i\\big(K - \\eta \\nabla J_i(K)\\big)

(eq. (obj); gradient eq. (refinedgrad), :func:`lqr_meta_analysis.maml.meta_gradient`) from a
certified common stabilizer. Each step is ``K - a grad L(K)`` with a Barzilai-Borwein initial step
and Armijo backtracking on :func:`~lqr_meta_analysis.maml.meta_objective` (once the decrease falls
below the rounding level of ``L``, a step is accepted if it decreases ``||grad L||_F``); a trial
at which ``K`` or some adapted gain ``K - eta grad J_i(K)`` is not stabilizing is rejected (the objective is
undefined there) and the step halved, so every accepted iterate and every adapted gain is
stabilizing. The result is a *numerical* certificate (``||grad L||_F <= tol`` at a gain re-checked
to be stabilizing, with stabilizing adapted gains), not a proof of exact stationarity.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_gain
from .._values import fields_jsonable
from ..errors import NotStabilizingError
from ..lqr import evaluate
from ..maml import meta_gradient, meta_objective
from ..systems import as_system_set
from .verify import verify_common_stabilizer

__all__ = ["StationaryPointResult", "check_stationary_point"]

#: Armijo sufficient-decrease constant.
ARMIJO_C = 1e-4
#: Relative size of objective changes treated as rounding; below it the line search accepts a
#: step if it decreases ||grad L||_F instead (Armijo cannot resolve decreases below eps * |L|).
ROUNDING_RTOL = 1e-13
#: Maximal number of step halvings per iteration.
MAX_BACKTRACK = 60


@dataclass(frozen=True)
class StationaryPointResult:
    """Outcome of the search for a stationary point of the meta-objective (Assumption 1.2).

    Attributes
    ----------
    status : str
        ``"certified"`` (numerically stationary, all re-checks passed) or ``"inconclusive"``.
    message : str
    K : ndarray or None
        Last accepted iterate (the stationary point when certified).
    grad_norm : float or None
        ``||grad L(K)||_F`` at ``K``.
    objective : float or None
        ``L(K)``.
    max_rho, stability_margin : float or None
        ``max_i rho(A_i - B_i K)`` and ``1 - max_rho``.
    adapted_max_rho, adapted_stability_margin : float or None
        The same for the adapted gains ``K - eta grad J_i(K)`` (each in its own system).
    iterations : int
    eta, tol : float
    initial_objective, initial_grad_norm : float or None
    history : tuple of dict
        Per accepted iteration: ``iteration``, ``objective``, ``grad_norm``, ``step``.
    seconds : float
    """

    status: str
    message: str
    K: NDArray[np.float64] | None
    grad_norm: float | None
    objective: float | None
    max_rho: float | None
    stability_margin: float | None
    adapted_max_rho: float | None
    adapted_stability_margin: float | None
    iterations: int
    eta: float
    tol: float
    initial_objective: float | None
    initial_grad_norm: float | None
    history: tuple[dict, ...]
    seconds: float

    def to_dict(self) -> dict:
        return fields_jsonable(self)


def _adapted_rho(S, K, eta) -> tuple[list[float], list[bool]]:
    rhos, oks = [], []
    for i, s in enumerate(S):
        Kp = K - eta * evaluate(s, K).gradient
        chk = verify_common_stabilizer(S[i:i + 1], Kp)
        rhos.append(chk.max_rho)
        oks.append(chk.ok)
    return rhos, oks


def check_stationary_point(
    systems,
    K0: ArrayLike,
    eta: float,
    *,
    tol: float = 1e-6,
    max_iter: int = 2000,
    rng: np.random.Generator | int | None = None,
    time_budget: float | None = None,
) -> StationaryPointResult:
    """Exact meta-gradient descent from ``K0`` until ``||grad L||_F <= tol`` (Assumption 1.2).

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    K0 : array_like, shape (k, d)
        Starting gain, typically the witness of
        :func:`~lqr_meta_analysis.certify.certify_common_stabilizer`.
    eta : float
        Inner step size of the meta-objective.
    tol : float, optional
        Stationarity tolerance on ``||grad L(K)||_F`` (the paper's epsilon-stationarity).
    max_iter : int, optional
    rng : Generator, int or None
        Accepted for interface uniformity; the method is deterministic.
    time_budget : float, optional
        Seconds after which the descent stops (status inconclusive unless already stationary).

    Returns
    -------
    StationaryPointResult
        ``"certified"`` only if the final ``K`` has ``||grad L||_F <= tol``, and ``K`` and every
        adapted gain pass :func:`verify_common_stabilizer`; otherwise ``"inconclusive"`` and why.
    """
    np.random.default_rng(rng)  # deterministic; rng accepted for a uniform interface
    t0 = time.perf_counter()
    S = as_system_set(systems)
    K = as_gain(K0, S.k, S.d)
    eta = float(eta)
    tol = float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be finite and > 0, got {tol!r}")
    if int(max_iter) < 0:
        raise ValueError(f"max_iter must be >= 0, got {max_iter!r}")

    def result(status, message, K, L, G, it, L0, g0, hist):
        gn = None if G is None else float(np.linalg.norm(G))
        mr = am = None
        if K is not None:
            try:
                mr = verify_common_stabilizer(S, K).max_rho
                am = max(_adapted_rho(S, K, eta)[0])
            except NotStabilizingError:
                pass
        return StationaryPointResult(
            status=status, message=message, K=K, grad_norm=gn, objective=L, max_rho=mr,
            stability_margin=None if mr is None else 1 - mr, adapted_max_rho=am,
            adapted_stability_margin=None if am is None else 1 - am, iterations=it, eta=eta, tol=tol,
            initial_objective=L0, initial_grad_norm=g0, history=tuple(hist), seconds=time.perf_counter() - t0,
        )

    try:
        L = meta_objective(S, K, eta)
    except NotStabilizingError as exc:
        return result("inconclusive", f"cannot start: {exc}", K, None, None, 0, None, None, [])
    G = meta_gradient(S, K, eta)
    L0, g0 = L, float(np.linalg.norm(G))
    hist = [{"iteration": 0, "objective": L, "grad_norm": g0, "step": 0.0}]
    a = min(1.0, 0.1 / max(g0, 1e-300))
    it = 0
    reason = None
    while True:
        gn = float(np.linalg.norm(G))
        if gn <= tol:
            break
        if it >= max_iter:
            reason = f"max_iter = {max_iter} reached"
            break
        if time_budget is not None and time.perf_counter() - t0 > time_budget:
            reason = f"time budget {time_budget:g} s used up"
            break
        accepted = False
        Gt = None
        for _ in range(MAX_BACKTRACK):
            Kt = K - a * G
            try:
                Lt = meta_objective(S, Kt, eta)
            except NotStabilizingError:
                a *= 0.5
                continue
            if Lt <= L - ARMIJO_C * a * gn * gn and Lt < L:
                accepted = True
                break
            if abs(Lt - L) <= ROUNDING_RTOL * abs(L):
                # the decrease is below the resolution of L: accept if the gradient norm drops
                Gt = meta_gradient(S, Kt, eta)
                if np.linalg.norm(Gt) < gn:
                    accepted = True
                    break
                Gt = None
            a *= 0.5
        if not accepted:
            reason = (f"line search failed at iteration {it + 1} "
                      f"(no decrease along -grad L with step >= {a:.3g})")
            break
        if Gt is None:
            Gt = meta_gradient(S, Kt, eta)
        s, y = (Kt - K).ravel(), (Gt - G).ravel()
        sy = float(s @ y)
        a_used = a
        a = float(s @ s) / sy if sy > 0 else 2.0 * a
        K, L, G = Kt, Lt, Gt
        it += 1
        hist.append({"iteration": it, "objective": L, "grad_norm": float(np.linalg.norm(G)), "step": a_used})
    gn = float(np.linalg.norm(G))
    chk = verify_common_stabilizer(S, K)
    arho, aok = _adapted_rho(S, K, eta)
    if reason is None and chk.ok and all(aok):
        msg = (f"numerically stationary: ||grad L||_F = {gn:.3g} <= tol = {tol:g} after {it} iterations "
               f"of exact meta-gradient descent (L: {L0:.6g} -> {L:.6g}); max rho = {chk.max_rho:.6g}, "
               f"adapted gains max rho = {max(arho):.6g} (re-checked in numpy). A numerical certificate, "
               "not a proof.")
        return result("certified", msg, K, L, G, it, L0, g0, hist)
    if reason is None:
        bad = [f"adapted gain of system {s.label!r} not certified stable"
               for s, ok in zip(S, aok, strict=True) if not ok]
        reason = "re-check failed: " + "; ".join([*chk.reasons, *bad])
    msg = f"not certified stationary: {reason}; ||grad L||_F = {gn:.3g} (tol {tol:g}) after {it} iterations"
    return result("inconclusive", msg, K, L, G, it, L0, g0, hist)
