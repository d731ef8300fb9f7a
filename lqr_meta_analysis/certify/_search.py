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
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

__all__ = ["SearchRun", "SearchResult", "max_rho_and_gradient", "bfgs_max_rho", "search_common_stabilizer"]

#: BFGS stops when the best value improved by less than STALL_RTOL (relative) in STALL_ITERS iterations.
STALL_ITERS = 25
STALL_RTOL = 1e-6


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
    deadline: float = np.inf, tol: float = 1e-10,
) -> tuple[NDArray[np.float64], float, int]:
    """BFGS with weak Wolfe line search on ``f`` from ``K0``; returns ``(K_best, f_best, iterations)``."""
    shape = K0.shape
    x = K0.ravel().copy()

    def fg(z):
        f, G = max_rho_and_gradient(As, Bs, z.reshape(shape))
        return f, G.ravel()

    f, g = fg(x)
    best_x, best_f = x.copy(), f
    n = x.size
    H = np.eye(n)
    c1, c2 = 1e-4, 0.9
    it = 0
    trace = [best_f]
    for it in range(1, max_iter + 1):  # noqa: B007
        if best_f < target or time.perf_counter() > deadline:
            break
        if len(trace) > STALL_ITERS and trace[-STALL_ITERS - 1] - best_f <= STALL_RTOL * abs(best_f):
            break
        d = -H @ g
        gd = float(g @ d)
        if not gd < 0:
            H = np.eye(n)
            d = -g
            gd = -float(g @ g)
            if gd == 0:
                break
        t, lo, hi = 1.0, 0.0, np.inf
        found = False
        for _ in range(40):
            xt = x + t * d
            ft, gt = fg(xt)
            if ft < best_f:
                best_x, best_f = xt.copy(), ft
            if ft > f + c1 * t * gd:
                hi = t
            elif float(gt @ d) < c2 * gd:
                lo = t
            else:
                found = True
                break
            t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * lo
            if np.isfinite(hi) and hi - lo < 1e-14 * max(1.0, hi):
                break
        if not found:
            break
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
            break
    return best_x.reshape(shape), best_f, it


def _starts(systems, gains, n_starts: int, rng: np.random.Generator) -> list[tuple[str, NDArray]]:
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
    while len(starts) < n_starts:
        starts.append((f"random[{len(starts)}]", base + scale * rng.standard_normal((k, d))))
    return starts[: max(n_starts, 1 + len(gains))]


@dataclass(frozen=True)
class SearchRun:
    """One start of :func:`search_common_stabilizer`: its label, ``max rho`` before and after,
    BFGS iterations and whether it was among the polished starts."""

    start: str
    initial: float
    final: float
    iterations: int
    polished: bool

    def to_dict(self) -> dict[str, Any]:
        return {"start": self.start, "initial": self.initial, "final": self.final,
                "iterations": self.iterations, "polished": self.polished}


@dataclass(frozen=True)
class SearchResult:
    """Best gain ``K`` found, its ``max_rho`` (not yet re-checked) and every run."""

    K: NDArray[np.float64]
    max_rho: float
    runs: tuple[SearchRun, ...]


def search_common_stabilizer(
    systems, *, gains=(), n_starts: int = 8, rng=None, max_iter: int = 200, screen_iter: int = 30,
    n_polish: int = 2, target: float = -np.inf, time_budget: float | None = None,
) -> SearchResult:
    """Run :func:`bfgs_max_rho` from ``n_starts`` gains (zero, given gains, LQR gains of the mean
    system and of each system, then random perturbations); return the best gain found.

    Two phases: every start gets ``screen_iter`` BFGS iterations; the ``n_polish`` best are then
    continued for up to ``max_iter`` more (fresh BFGS from their best point).

    Returns
    -------
    SearchResult
        ``K`` (best gain), ``max_rho`` and one :class:`SearchRun` per start.
    """
    rng = np.random.default_rng(rng)
    As = [np.asarray(s.A) for s in systems]
    Bs = [np.asarray(s.B) for s in systems]
    deadline = np.inf if time_budget is None else time.perf_counter() + time_budget
    runs: list[SearchRun] = []
    found: list[tuple[float, int, NDArray[np.float64]]] = []
    for label, K0 in _starts(systems, list(gains), n_starts, rng):
        f0, _ = _max_rho(As, Bs, K0)
        K, f, it = bfgs_max_rho(As, Bs, K0, max_iter=screen_iter, target=target, deadline=deadline)
        runs.append(SearchRun(start=label, initial=f0, final=f, iterations=it, polished=False))
        found.append((f, len(runs) - 1, K))
        if f < target or time.perf_counter() > deadline:
            break
    found.sort(key=lambda r: r[0])
    for f, j, K in found[:n_polish]:
        if f < target or time.perf_counter() > deadline:
            break
        K2, f2, it2 = bfgs_max_rho(As, Bs, K, max_iter=max_iter, target=target, deadline=deadline)
        runs[j] = replace(runs[j], final=min(f, f2), iterations=runs[j].iterations + it2, polished=True)
        if f2 < f:
            found.append((f2, j, K2))
    f, _, K = min(found, key=lambda r: r[0])
    return SearchResult(K=K, max_rho=f, runs=tuple(runs))
