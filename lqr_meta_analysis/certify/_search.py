"""Nonsmooth local search for a common stabilizer: minimize ``max_i rho(A_i - B_i K)``.

HIFOO-style (Burke, Henrion, Lewis & Overton 2006; Lewis & Overton, "Nonsmooth optimization via
quasi-Newton methods", Math. Program. 141, 2013): BFGS with the weak Wolfe line search applied
directly to the nonsmooth function

.. math:: f(K) = \\max_i \\rho(A_i - B_i K),

from several starting gains. Where the active eigenvalue ``lambda`` (of system ``i``) is simple,
with right / left eigenvectors ``v`` / ``u`` (``u^H A_K = lambda u^H``),

.. math:: d|\\lambda| = \\operatorname{Re}\\Big(
          \\frac{\\bar\\lambda\\, u^H (dA_K) v}{|\\lambda|\\, u^H v}\\Big),
          \\qquad dA_K = -B_i\\, dK,

so ``grad f(K) = -Re(c B_i^T conj(u) v^T)`` with ``c = conj(lambda) / (|lambda| u^H v)``.
The search only proposes gains: every result is re-checked by :mod:`.verify`.

Its budgets are work, so the same input gives the same gains on any machine: starts, BFGS
iterations per start and (optionally) a cap on evaluations of ``f``; a wall-clock cap
(``time_budget``) only when the caller gives one. Each run and the search say what stopped them
(:data:`STOPS`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from .._core.linalg import SteinSolver, spectral_radius_of

__all__ = [
    "STOPS", "BFGSResult", "SearchRun", "SearchResult", "max_rho_and_gradient", "bfgs_max_rho",
    "search_common_stabilizer", "improve_margin", "condition_witness",
]

#: BFGS stops when the best value improved by less than STALL_RTOL (relative) in STALL_ITERS iterations.
STALL_ITERS = 25
STALL_RTOL = 1e-6
#: Why a BFGS run stops: the target value reached, its iterations, no progress over
#: STALL_ITERS iterations, a step below the tolerance, no Wolfe point on the line, a zero
#: gradient, the cap on evaluations of f, or the caller's wall-clock cap. A search ends after
#: its ``"starts"`` (every start screened, the best polished) unless the target, the cap on
#: evaluations or the wall-clock cap stops it first.
STOPS = ("target", "iterations", "stall", "step", "line_search", "gradient", "evaluations", "time_limit",
         "starts")


class BFGSResult(NamedTuple):
    """Outcome of :func:`bfgs_max_rho`: best point, its value, iterations, evaluations of ``f``
    and what stopped the run (an entry of :data:`STOPS`)."""

    K: NDArray[np.float64]
    f: float
    iterations: int
    evaluations: int
    stopped: str


def _max_rho(As, Bs, K) -> tuple[float, int]:
    vals = [float(np.max(np.abs(np.linalg.eigvals(A - B @ K)))) for A, B in zip(As, Bs, strict=True)]
    i = int(np.argmax(vals))
    return vals[i], i


def max_rho_and_gradient(As, Bs, K: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
    """``f(K) = max_i rho(A_i - B_i K)`` and its gradient at the active eigenvalue (see module doc)."""
    f, i = _max_rho(As, Bs, K)
    M = As[i] - Bs[i] @ K
    lam, vl, vr = scipy.linalg.eig(M, left=True, right=True)
    j = int(np.argmax(np.abs(lam)))
    l, u, v = lam[j], vl[:, j], vr[:, j]
    uv = np.vdot(u, v)  # u^H v
    mod = abs(l)
    if mod == 0 or abs(uv) < 1e-300:
        return f, np.zeros_like(K)
    c = np.conj(l) / (mod * uv)
    G = -np.real(c * np.outer(Bs[i].T @ np.conj(u), v))
    return float(mod), G


def bfgs_max_rho(
    As, Bs, K0: NDArray[np.float64], *, max_iter: int = 200, target: float = -np.inf,
    deadline: float = np.inf, tol: float = 1e-10, max_evaluations: float = np.inf,
) -> BFGSResult:
    """BFGS with weak Wolfe line search on ``f`` from ``K0`` for at most ``max_iter`` iterations
    and ``max_evaluations`` evaluations of ``f`` (``deadline``: a ``time.perf_counter()`` value,
    the caller's wall-clock cap)."""
    shape = K0.shape

    def fg(z):
        f, G = max_rho_and_gradient(As, Bs, z.reshape(shape))
        return f, G.ravel()

    x, f, it, evals, stopped = _bfgs(fg, K0.ravel(), max_iter=max_iter, target=target, deadline=deadline,
                                     tol=tol, max_evals=max_evaluations)
    return BFGSResult(x.reshape(shape), f, it, evals, stopped)


def _bfgs(
    fg, x0: NDArray[np.float64], *, max_iter: int, target: float, deadline: float, tol: float,
    max_step: float = np.inf, armijo_fallback: bool = False, max_evals: float = np.inf,
):
    """BFGS with the weak Wolfe line search on ``fg(x) -> (f, grad)`` (``f = inf`` is allowed:
    the step is shortened; each line search starts at a step of length at most ``max_step``;
    with ``armijo_fallback`` a line search that finds no Wolfe point takes its last sufficient-
    decrease step instead of stopping); at most ``max_evals`` calls of ``fg`` (a line search under
    way finishes first). Returns ``(x_best, f_best, iterations, evaluations, stopped)``, ``stopped``
    an entry of :data:`STOPS`."""
    x = x0.copy()
    f, g = fg(x)
    evals = 1
    best_x, best_f = x.copy(), f
    n = x.size
    H = np.eye(n)
    c1, c2 = 1e-4, 0.9
    it = 0
    trace = [best_f]
    stopped = "iterations"
    for it in range(1, max_iter + 1):  # noqa: B007
        if best_f < target:
            stopped = "target"
        elif evals >= max_evals:
            stopped = "evaluations"
        elif time.perf_counter() > deadline:
            stopped = "time_limit"
        elif len(trace) > STALL_ITERS and trace[-STALL_ITERS - 1] - best_f <= STALL_RTOL * abs(best_f):
            stopped = "stall"
        if stopped != "iterations":
            break
        d = -H @ g
        gd = float(g @ d)
        if not gd < 0:
            H = np.eye(n)
            d = -g
            gd = -float(g @ g)
            if gd == 0:
                stopped = "gradient"
                break
        t, lo, hi = min(1.0, max_step / float(np.linalg.norm(d))), 0.0, np.inf
        found = False
        armijo: tuple[Any, Any, Any] | None = None
        for _ in range(60 if armijo_fallback else 40):
            xt = x + t * d
            ft, gt = fg(xt)
            evals += 1
            if ft < best_f:
                best_x, best_f = xt.copy(), ft
            if ft > f + c1 * t * gd:
                hi = t
            elif float(gt @ d) < c2 * gd:
                lo = t
                armijo = (xt, ft, gt)
            else:
                found = True
                break
            t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * lo
            # the interval is too short: in t, or (fallback mode) in step length relative to x
            scale = float(np.linalg.norm(d)) / max(1.0, float(np.linalg.norm(x))) if armijo_fallback else 1.0
            if np.isfinite(hi) and (hi - lo) * scale < 1e-14 * max(1.0, hi * scale):
                break
        if not found:
            if not (armijo_fallback and armijo is not None):
                stopped = "line_search"
                break
            xt, ft, gt = armijo
        s, yv = xt - x, gt - g
        sy = float(s @ yv)
        x, f, g = xt, ft, gt
        if sy > 1e-16 * np.linalg.norm(s) * np.linalg.norm(yv):
            if it == 1:
                H = (sy / float(yv @ yv)) * np.eye(n)
            rho = 1.0 / sy
            Hy = H @ yv
            H = (H - rho * (np.outer(s, Hy) + np.outer(Hy, s))
                 + (rho * rho * float(yv @ Hy) + rho) * np.outer(s, s))
        trace.append(best_f)
        if np.linalg.norm(s) < tol * max(1.0, float(np.linalg.norm(x))):
            stopped = "step"
            break
    return best_x, best_f, it, evals, stopped


def _starts(
    systems, gains, n_starts: int, rng: np.random.Generator, spreads: tuple[float, ...] = (1.0,)
) -> list[tuple[str, NDArray]]:
    from ..lqr import optimal_gain

    k, d = systems.k, systems.d
    starts: list[tuple[str, NDArray]] = [("zero", np.zeros((k, d)))]
    starts += [(f"given[{j}]", np.asarray(G, dtype=np.float64)) for j, G in enumerate(gains)]
    lqr = []
    try:
        from ..systems import LQRSystem

        mean = LQRSystem(np.mean([s.A for s in systems], axis=0), np.mean([s.B for s in systems], axis=0))
        lqr.append(("lqr(mean system)", optimal_gain(mean)[0]))
    except (ValueError, np.linalg.LinAlgError):
        pass
    for s in systems:
        try:
            lqr.append((f"lqr({s.label})", optimal_gain(s)[0]))
        except (ValueError, np.linalg.LinAlgError):
            pass
    starts += lqr
    base = lqr[0][1] if lqr else np.zeros((k, d))
    scale = max(np.linalg.norm(base) / np.sqrt(k * d), 0.1)
    j = 0
    while len(starts) < n_starts:
        spread = spreads[j % len(spreads)]
        starts.append((f"random[{len(starts)}]", base + spread * scale * rng.standard_normal((k, d))))
        j += 1
    return starts[: max(n_starts, 1 + len(gains))]


@dataclass(frozen=True)
class SearchRun:
    """One start of :func:`search_common_stabilizer`: its label, ``max rho`` before and after,
    BFGS iterations, whether it was among the polished starts, and what stopped its last BFGS
    run (an entry of :data:`STOPS`)."""

    start: str
    initial: float
    final: float
    iterations: int
    polished: bool
    stopped: str = "iterations"

    def to_dict(self) -> dict[str, Any]:
        return {"start": self.start, "initial": self.initial, "final": self.final,
                "iterations": self.iterations, "polished": self.polished, "stopped": self.stopped}


@dataclass(frozen=True)
class SearchResult:
    """Best gain ``K`` found, its ``max_rho`` (not yet re-checked), every run, the best
    gain of each other run with ``max_rho < 1`` (best first), should ``K`` fail the re-check,
    what ended the search (``stopped_by``: ``"starts"``, ``"target"``, ``"evaluations"`` or
    ``"time_limit"``) and the evaluations of ``f`` it made."""

    K: NDArray[np.float64]
    max_rho: float
    runs: tuple[SearchRun, ...]
    alternatives: tuple[NDArray[np.float64], ...] = ()
    stopped_by: str = "starts"
    evaluations: int = 0


def search_common_stabilizer(
    systems, *, gains=(), n_starts: int = 8, rng=None, max_iter: int = 200, screen_iter: int = 30,
    n_polish: int = 2, target: float = -np.inf, time_budget: float | None = None,
    spreads: tuple[float, ...] = (1.0,), max_evaluations: int | None = None,
) -> SearchResult:
    """Run :func:`bfgs_max_rho` from ``n_starts`` gains (zero, given gains, LQR gains of the mean
    system and of each system, then random perturbations of the mean system's LQR gain, the
    ``j``-th with standard deviation ``spreads[j % len(spreads)]`` times its RMS entry); return
    the best gain found.

    Two phases: every start gets ``screen_iter`` BFGS iterations; the ``n_polish`` best are then
    continued for up to ``max_iter`` more (fresh BFGS from their best point).

    Parameters
    ----------
    max_evaluations : int, optional
        Work cap: evaluations of ``f`` and its gradient over the whole search (None: the starts
        and iterations bound the work). Stopping on it is deterministic.
    time_budget : float, optional
        Wall-clock cap in seconds (None, the default: none), only when the caller asks.

    Returns
    -------
    SearchResult
        ``K`` (best gain), ``max_rho``, one :class:`SearchRun` per start run and ``stopped_by``.
    """
    rng = np.random.default_rng(rng)
    As = [np.asarray(s.A) for s in systems]
    Bs = [np.asarray(s.B) for s in systems]
    deadline = np.inf if time_budget is None else time.perf_counter() + time_budget
    cap = np.inf if max_evaluations is None else int(max_evaluations)
    evals = 0
    stopped_by = "starts"
    runs: list[SearchRun] = []
    found: list[tuple[float, int, NDArray[np.float64]]] = []
    for label, K0 in _starts(systems, list(gains), n_starts, rng, spreads):
        f0, _ = _max_rho(As, Bs, K0)
        K, f, it, n, stop = bfgs_max_rho(As, Bs, K0, max_iter=screen_iter, target=target, deadline=deadline,
                                         max_evaluations=cap - evals)
        evals += n
        runs.append(SearchRun(start=label, initial=f0, final=f, iterations=it, polished=False, stopped=stop))
        found.append((f, len(runs) - 1, K))
        stopped_by = _search_stop(f, target, evals, cap, deadline)
        if stopped_by != "starts":
            break
    found.sort(key=lambda r: r[0])
    for f, j, K in found[:n_polish]:
        if stopped_by != "starts":
            break
        K2, f2, it2, n, stop = bfgs_max_rho(As, Bs, K, max_iter=max_iter, target=target, deadline=deadline,
                                            max_evaluations=cap - evals)
        evals += n
        runs[j] = replace(runs[j], final=min(f, f2), iterations=runs[j].iterations + it2, polished=True,
                          stopped=stop)
        if f2 < f:
            found.append((f2, j, K2))
        stopped_by = _search_stop(min(f, f2), target, evals, cap, deadline)
    found.sort(key=lambda r: r[0])
    f, j0, K = found[0]
    best_of_run: dict[int, NDArray[np.float64]] = {}
    for fj, j, Kj in found:  # best first: each other run's best stabilizing gain
        if fj < 1 and j != j0:
            best_of_run.setdefault(j, Kj)
    return SearchResult(K=K, max_rho=f, runs=tuple(runs), alternatives=tuple(best_of_run.values()),
                        stopped_by=stopped_by, evaluations=evals)


def _search_stop(f: float, target: float, evals: int, cap: float, deadline: float) -> str:
    """What ends the search after a run: ``"target"``, ``"evaluations"``, ``"time_limit"``, or
    ``"starts"`` (nothing: go on with the starts)."""
    if f < target:
        return "target"
    if evals >= cap:
        return "evaluations"
    if time.perf_counter() > deadline:
        return "time_limit"
    return "starts"


#: BFGS iterations per witness of :func:`improve_margin` (the bounded margin effort of ``check``).
MARGIN_ITERATIONS = 20


def improve_margin(systems, gains, *, max_iter: int = MARGIN_ITERATIONS) -> SearchResult:
    """Bounded effort on the margin of a set that already has witnesses: :func:`bfgs_max_rho`
    from each of ``gains`` for at most ``max_iter`` iterations (deterministic: no random starts,
    no time budget). Returns the best gain seen (at worst a start itself) and one run per start.
    """
    As = [np.asarray(s.A) for s in systems]
    Bs = [np.asarray(s.B) for s in systems]
    runs: list[SearchRun] = []
    found: list[tuple[float, NDArray[np.float64]]] = []
    for j, K0 in enumerate(gains):
        K0 = np.asarray(K0, dtype=np.float64)
        f0, _ = _max_rho(As, Bs, K0)
        K, f, it, _, stop = bfgs_max_rho(As, Bs, K0, max_iter=max_iter)
        runs.append(SearchRun(start=f"witness[{j}]", initial=f0, final=f, iterations=it, polished=False,
                              stopped=stop))
        found.append((f0, K0) if f0 <= f else (f, K))
    f, K = min(found, key=lambda r: r[0])
    return SearchResult(K=K, max_rho=f, runs=tuple(runs))


#: BFGS iterations of :func:`condition_witness`.
CONDITION_ITERATIONS = 60


def _log_trace_P(As, Bs, K: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
    """``log sum_i tr P_i`` with ``P_i = A_Ki^T P_i A_Ki + I`` and its gradient in ``K``
    (``inf`` unless every ``A_Ki`` is Schur). With ``Sigma_i = A_Ki Sigma_i A_Ki^T + I``,
    ``d tr P_i / dK = -2 B_i^T P_i A_Ki Sigma_i`` (the LQR gradient with ``Q = Psi = I``, ``R = 0``)."""
    total, G = 0.0, np.zeros_like(K)
    for A, B in zip(As, Bs, strict=True):
        AK = A - B @ K
        if not spectral_radius_of(AK) < 1:
            return np.inf, G
        I = np.eye(AK.shape[0])
        stein = SteinSolver(AK)  # one factorization for both equations
        P, Sig = stein.solve(I, transpose=True), stein.solve(I)
        total += float(np.trace(P))
        G += -2.0 * B.T @ P @ AK @ Sig
    if not (np.isfinite(total) and total > 0):
        return np.inf, G
    return float(np.log(total)), G / total


def condition_witness(systems, K: NDArray[np.float64], *, max_iter: int = CONDITION_ITERATIONS):
    """A better-conditioned common stabilizer near ``K``: BFGS on ``log sum_i tr P_i(K)``
    (:func:`_log_trace_P`) from ``K``, which must stabilize every system.

    Minimizing ``max_i rho`` drives eigenvalues together (a nonsmooth minimizer is typically
    defective), where ``P_i`` solving ``P_i - A_Ki^T P_i A_Ki = I`` is huge and the relative
    Lyapunov re-check fails although ``rho < 1``; ``tr P_i`` is finite exactly on the stabilizing
    set, grows without bound towards its boundary and is large at such nearly defective points,
    so its descent moves to a gain the re-check accepts (at a slightly larger max rho).
    Returns ``(K, max_rho, sum_i tr P_i)``. Not in the paper.
    """
    As = [np.asarray(s.A) for s in systems]
    Bs = [np.asarray(s.B) for s in systems]
    K = np.asarray(K, dtype=np.float64)
    shape = K.shape

    def fg(z):
        f, G = _log_trace_P(As, Bs, z.reshape(shape))
        return f, G.ravel()

    x, f, *_ = _bfgs(fg, K.ravel(), max_iter=max_iter, target=-np.inf, deadline=np.inf, tol=1e-12,
                     max_step=0.1 * (1.0 + float(np.linalg.norm(K))), armijo_fallback=True)
    K2 = x.reshape(shape)
    return K2, _max_rho(As, Bs, K2)[0], float(np.exp(f))
