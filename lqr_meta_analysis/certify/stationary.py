"""Assumption 1.2 of the paper (Section V): a stationary point of the meta-objective inside the
intersection of the stabilizing sets.

:func:`check_stationary_point` runs exact meta-gradient descent on

.. math:: \\mathcal{L}(K) = \\sum_i p_i J_i\\big(K - \\eta \\nabla J_i(K)\\big)

(eq. (obj); gradient eq. (refinedgrad), :func:`lqr_meta_analysis.maml.meta_gradient`) from a
certified common stabilizer. Each step is ``K + a D`` along a truncated Newton direction ``D``:
conjugate gradients on ``H D = -grad L(K)`` with ``H = sum_i p_i nabla^2 J_i(K'_i)`` (exact
Hessian-vector products at the adapted gains ``K'_i``; ``H`` is the Hessian of ``L`` up to
``O(eta)``), stopped at a relative residual ``min(0.1, sqrt(||grad L||_F))``, at negative
curvature or after ``CG_MAX_ITER`` products per system. ``D = -grad L`` (with a Barzilai-Borwein
step) when CG gives no descent direction. Armijo backtracking on ``L`` from ``a = 1`` (``L``,
``grad L`` and the adapted closed loops of a trial in one pass, the numbers of
:func:`~lqr_meta_analysis.maml.meta_objective` and ``meta_gradient``; once the decrease falls
below the rounding level of ``L``, a step is accepted if it decreases ``||grad L||_F``); a trial
at which ``K`` or some adapted gain ``K - eta grad J_i(K)`` is not stabilizing is rejected (the objective is
undefined there) and the step halved, so every accepted iterate and every adapted gain is
stabilizing. The result is a *numerical* certificate (``||grad L||_F <= tol`` at a gain re-checked
to be stabilizing, with stabilizing adapted gains), not a proof of exact stationarity.

The budget is work: at most ``max_iter`` iterations, so the same input gives the same result on
any machine. The descent also stops early when it cannot pay: once :data:`EARLY_FRACTION` of
the iterations are used, the rate so far (the smallest ``||grad L||_F`` against ``log`` of the
iterations) is extrapolated (:func:`projected_work`), and if reaching ``tol`` would take more
than :data:`EARLY_FACTOR` times the iterations left, it stops and says so. A wall-clock cap
(``time_budget``) only when the caller gives one; the same early stop then also applies to its
seconds. :attr:`StationaryPointResult.stopped_by` says what ended the descent.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_gain
from .._core.values import fields_jsonable
from ..errors import NotStabilizingError
from ..lqr import evaluate, hessian_vector_product
from ..systems import as_system_set
from .lemma1 import _meta_point, _meta_point_or_raise, _MetaPoint
from .verify import verify_common_stabilizer

__all__ = ["STOPS", "StationaryPointResult", "check_stationary_point", "projected_work"]

#: Share of a budget (iterations, or the caller's seconds) after which the early stop may
#: trigger, and the factor by which the projected work to ``tol`` must exceed the budget left.
EARLY_FRACTION = 0.25
EARLY_FACTOR = 2.0
#: What ends the descent (:attr:`StationaryPointResult.stopped_by`): ``||grad L||_F <= tol``,
#: the iteration budget (used up, or projected not to reach ``tol``), the caller's wall-clock cap
#: (likewise), a failed line search, or a start where the meta-objective is undefined.
STOPS = ("converged", "iterations", "time_limit", "line_search", "not_stabilizing")


def projected_work(g0: float, g_best: float, tol: float, spent: float) -> float:
    """Work (iterations or seconds, as ``spent``) more to reach ``||grad L||_F <= tol`` at the
    log-linear rate so far, ``log(g0 / g_best) / spent`` (``inf`` without progress).
    Not in the paper."""
    if not (g_best < g0 and spent > 0):
        return float("inf")
    return float(np.log(g_best / tol) / (np.log(g0 / g_best) / spent))

#: Armijo sufficient-decrease constant.
ARMIJO_C = 1e-4
#: Relative size of objective changes treated as rounding; below it the line search accepts a
#: step if it decreases ||grad L||_F instead (Armijo cannot resolve decreases below eps * |L|).
ROUNDING_RTOL = 1e-13
#: Conjugate-gradient iterations (Hessian-vector products per system) per Newton direction.
CG_MAX_ITER = 40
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
    stopped_by : str
        What ended the descent, an entry of :data:`STOPS`.
    max_iter : int
        The iteration budget.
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
    stopped_by: str = "converged"
    max_iter: int | None = None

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


def _newton_direction(S, at: _MetaPoint) -> NDArray[np.float64] | None:
    """Truncated-CG solution of ``H D = -G`` (module docstring; ``G = grad L`` and the adapted
    closed loops of ``H`` from the meta point ``at``); None if no descent direction."""
    G = at.g

    def H(V: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.zeros_like(V)
        for s, cl, p in zip(S, at.adapted, S.weights, strict=True):
            out += p * hessian_vector_product(s, cl.K, V, at=cl)
        return out

    gn = float(np.linalg.norm(G))
    tol = min(0.1, gn**0.5) * gn
    D = np.zeros_like(G)
    r = -G
    q = r.copy()
    rr = float(np.sum(r * r))
    for _ in range(CG_MAX_ITER):
        Hq = H(q)
        curv = float(np.sum(q * Hq))
        if not curv > 0:  # negative curvature: keep what CG has (steepest descent if nothing)
            break
        alpha = rr / curv
        D = D + alpha * q
        r = r - alpha * Hq
        rr_new = float(np.sum(r * r))
        if rr_new**0.5 <= tol:
            break
        q = r + (rr_new / rr) * q
        rr = rr_new
    return D if float(np.sum(D * G)) < 0 else None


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
    max_iter : int, optional
        The work budget: iterations, after which the descent stops (status inconclusive unless
        already stationary); it may stop earlier when the projected iterations to ``tol`` are
        far beyond it (module docstring).
    rng : Generator, int or None
        Accepted for interface uniformity; the method is deterministic.
    time_budget : float, optional
        A wall-clock cap in seconds (default None: none), with the same early stop.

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
    if not (np.isfinite(eta) and eta >= 0):
        raise ValueError(f"inner step eta must be finite and >= 0, got {eta!r}")
    tol = float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be finite and > 0, got {tol!r}")
    if int(max_iter) < 0:
        raise ValueError(f"max_iter must be >= 0, got {max_iter!r}")

    def result(status, message, K, L, G, it, L0, g0, hist, stopped_by, rechecked=None):
        # rechecked: (max rho, adapted max rho) at K when the caller re-checked K already
        gn = None if G is None else float(np.linalg.norm(G))
        mr = am = None
        if rechecked is not None:
            mr, am = rechecked
        elif K is not None:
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
            stopped_by=stopped_by, max_iter=int(max_iter),
        )

    try:
        at = _meta_point_or_raise(S, K, eta)  # L, grad L and the adapted closed loops, one pass
    except NotStabilizingError as exc:
        return result("inconclusive", f"cannot start: {exc}", K, None, None, 0, None, None, [],
                      "not_stabilizing")
    L, G = at.L, at.g
    L0, g0 = L, float(np.linalg.norm(G))
    hist = [{"iteration": 0, "objective": L, "grad_norm": g0, "step": 0.0}]
    a = min(1.0, 0.1 / max(g0, 1e-300))
    it = 0
    reason = None
    stopped_by = "converged"
    g_best = g0
    while True:
        gn = float(np.linalg.norm(G))
        g_best = min(g_best, gn)
        if gn <= tol:
            break
        if it >= max_iter:
            reason, stopped_by = f"max_iter = {max_iter} reached", "iterations"
            break
        rate = f"at the rate so far (||grad L||_F {g0:.3g} -> {g_best:.3g}) reaching tol would take"
        if it > EARLY_FRACTION * max_iter:
            need = projected_work(g0, g_best, tol, it)
            if need > EARLY_FACTOR * (max_iter - it):
                reason = (f"stopped after {it} of the {max_iter} iterations: {rate} about {need:.3g} "
                          "iterations more")
                stopped_by = "iterations"
                break
        elapsed = time.perf_counter() - t0
        if time_budget is not None and elapsed > time_budget:
            reason, stopped_by = f"time limit {time_budget:g} s used up", "time_limit"
            break
        if time_budget is not None and elapsed > EARLY_FRACTION * time_budget:
            need = projected_work(g0, g_best, tol, elapsed)
            if need > EARLY_FACTOR * (time_budget - elapsed):
                reason = (f"stopped after {elapsed:.2g} s of the {time_budget:g} s time limit: {rate} "
                          f"about {need:.2g} s more")
                stopped_by = "time_limit"
                break
        accepted = False
        D = _newton_direction(S, at)
        newton = D is not None
        if D is None:
            D = -G
        a_try = 1.0 if newton else a
        slope = float(np.sum(D * G))  # < 0: a descent direction
        for _ in range(MAX_BACKTRACK):
            Kt = K + a_try * D
            trial = _meta_point(S, Kt, eta)
            if trial is None:  # K or an adapted gain is not stabilizing: L is undefined there
                a_try *= 0.5
                continue
            Lt = trial.L
            if Lt <= L + ARMIJO_C * a_try * slope and Lt < L:
                accepted = True
                break
            # the decrease is below the resolution of L: accept if the gradient norm drops
            if abs(Lt - L) <= ROUNDING_RTOL * abs(L) and np.linalg.norm(trial.g) < gn:
                accepted = True
                break
            a_try *= 0.5
        if not accepted:
            reason = (f"line search failed at iteration {it + 1} (no decrease along the "
                      f"{'Newton' if newton else 'steepest-descent'} direction with step >= {a_try:.3g})")
            stopped_by = "line_search"
            break
        assert trial is not None  # accepted
        Gt = trial.g
        s, y = (Kt - K).ravel(), (Gt - G).ravel()
        sy = float(s @ y)
        a_used = a_try
        a = float(s @ s) / sy if sy > 0 else 2.0 * a
        K, L, G, at = Kt, Lt, Gt, trial
        it += 1
        hist.append({"iteration": it, "objective": L, "grad_norm": float(np.linalg.norm(G)), "step": a_used})
    gn = float(np.linalg.norm(G))
    chk = verify_common_stabilizer(S, K)
    arho, aok = _adapted_rho(S, K, eta)
    if reason is None and chk.ok and all(aok):
        msg = (f"numerically stationary: ||grad L||_F = {gn:.3g} <= tol = {tol:g} after {it} iterations "
               f"of exact meta-gradient (truncated Newton) descent (L: {L0:.6g} -> {L:.6g}); "
               f"max rho = {chk.max_rho:.6g}, "
               f"adapted gains max rho = {max(arho):.6g} (re-checked in numpy). A numerical certificate, "
               "not a proof.")
        return result("certified", msg, K, L, G, it, L0, g0, hist, stopped_by, (chk.max_rho, max(arho)))
    if reason is None:
        bad = [f"adapted gain of system {s.label!r} not certified stable"
               for s, ok in zip(S, aok, strict=True) if not ok]
        reason = "re-check failed: " + "; ".join([*chk.reasons, *bad])
    msg = f"not certified stationary: {reason}; ||grad L||_F = {gn:.3g} (tol {tol:g}) after {it} iterations"
    return result("inconclusive", msg, K, L, G, it, L0, g0, hist, stopped_by, (chk.max_rho, max(arho)))
