"""Exact and necessary-condition linear programs for a common stabilizer.

Each builder returns a :class:`StrictSystem` ``G x < c`` in exact rational arithmetic whose
variable is ``x = vec(K)`` (row-major ``K.ravel()``):

* :func:`slab_system` (``d = 1``): ``|a_i - b_i x| < 1`` for every system; **exact**, the
  intersection of slabs is the set of common stabilizers.
* :func:`jury2_system` (``d = 2, k = 1``): the Jury (Schur-Cohn) conditions of the closed-loop
  characteristic polynomial ``z^2 - tau z + delta`` with ``tau = tr A - K b`` and
  ``delta = det(A - b K) = det A - K adj(A) b`` (matrix determinant lemma), both affine in
  ``K``: ``|delta| < 1``, ``1 - tau + delta > 0``, ``1 + tau + delta > 0``; **exact**.
* :func:`necessary_system` (any ``d, k``): ``|tr(A_i - B_i K)| < d`` (since ``|tr M| <= d rho(M)``);
  for ``k = 1`` also ``|det(A - bK)| < 1``, ``det(I - A + bK) > 0`` and ``det(I + A - bK) > 0``
  (the Jury necessary conditions ``|p(0)| < 1``, ``p(1) > 0``, ``(-1)^d p(-1) > 0``), all affine
  in ``K``. Only **necessary**: infeasibility refutes, feasibility proves nothing.

A strict system is infeasible iff (Motzkin's transposition theorem) there are multipliers
``y >= 0``, ``y != 0`` with ``G^T y = 0`` and ``c^T y <= 0``: adding the inequalities with
weights ``y`` gives ``0 < c^T y <= 0``. :func:`solve_strict` finds ``y`` by LP (HiGHS) and
:func:`verify_motzkin` re-derives it exactly in rational arithmetic on the LP's support.

At the precision limit (a feasible set thinner than the LP tolerances, ``t*`` near 0) the
float LP decides nothing; :func:`solve_strict_exact` then solves the same LP by an exact simplex
in rationals: ``t* > 0`` with an exact rational interior point ``x`` (``G x < c`` exactly), or
``t* <= 0`` with exact Motzkin multipliers.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._rational import (
    affine_det_coefficients,
    exact_simplex,
    frac_matrix,
    nullspace,
    pivot_columns,
    solve_linear,
)

__all__ = [
    "LPResult",
    "MotzkinCertificate",
    "StrictSystem",
    "slab_system",
    "jury2_system",
    "necessary_system",
    "solve_strict",
    "verify_motzkin",
    "ExactLP",
    "solve_strict_exact",
]

#: Largest d for which the k = 1 determinant conditions are added to the necessary LP
#: (exact rational determinants cost O(d^4) here).
MAX_DET_DIM = 12
#: LP optimum t above which the strict system is declared feasible.
FEAS_TOL = 1e-9


@dataclass
class StrictSystem:
    """Strict linear inequalities ``G x < c`` (exact rationals) with a label per row."""

    G: list[list[Fraction]]
    c: list[Fraction]
    labels: list[str]
    n: int

    def add(self, g: list[Fraction], c: Fraction, label: str) -> None:
        self.G.append(list(g))
        self.c.append(c)
        self.labels.append(label)

    def floats(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        G = np.array([[float(v) for v in row] for row in self.G], dtype=np.float64).reshape(-1, self.n)
        return G, np.array([float(v) for v in self.c], dtype=np.float64)


def slab_system(systems) -> StrictSystem:
    """``d = 1``: ``b_i x < 1 + a_i`` and ``-b_i x < 1 - a_i`` (``|a_i - b_i K| < 1``)."""
    k = systems.k
    st = StrictSystem([], [], [], k)
    for s in systems:
        a = Fraction(float(s.A[0, 0]))
        b = [Fraction(float(v)) for v in s.B[0]]
        st.add(b, 1 + a, f"{s.label}: a - b K > -1")
        st.add([-v for v in b], 1 - a, f"{s.label}: a - b K < 1")
    return st


def jury2_system(systems) -> StrictSystem:
    """``d = 2, k = 1``: the four Jury inequalities per system, affine in ``K`` (1 x 2)."""
    st = StrictSystem([], [], [], 2)
    for s in systems:
        A = frac_matrix(s.A)
        b = [Fraction(float(v)) for v in s.B[:, 0]]
        tr = A[0][0] + A[1][1]
        det = A[0][0] * A[1][1] - A[0][1] * A[1][0]
        h = [A[1][1] * b[0] - A[0][1] * b[1], -A[1][0] * b[0] + A[0][0] * b[1]]  # adj(A) b
        # tau = tr - b.x ; delta = det - h.x
        st.add([-v for v in h], 1 - det, f"{s.label}: det(A - bK) < 1")
        st.add(list(h), 1 + det, f"{s.label}: det(A - bK) > -1")
        st.add([h[0] - b[0], h[1] - b[1]], 1 - tr + det, f"{s.label}: 1 - tr + det > 0")
        st.add([h[0] + b[0], h[1] + b[1]], 1 + tr + det, f"{s.label}: 1 + tr + det > 0")
    return st


def necessary_system(systems, *, max_det_dim: int = MAX_DET_DIM) -> StrictSystem:
    """Necessary conditions affine in ``vec(K)``: trace for all ``(d, k)``; Jury's for ``k = 1``."""
    d, k = systems.d, systems.k
    st = StrictSystem([], [], [], k * d)
    for s in systems:
        A = frac_matrix(s.A)
        tr = sum(A[i][i] for i in range(d))
        g = [Fraction(float(v)) for v in s.B.T.ravel()]  # tr(B K) = <B^T, K>_F
        st.add(g, d + tr, f"{s.label}: tr(A - BK) > -d")
        st.add([-v for v in g], d - tr, f"{s.label}: tr(A - BK) < d")
        if k == 1 and 1 < d <= max_det_dim:
            b = [Fraction(float(v)) for v in s.B[:, 0]]
            I = [[Fraction(int(i == j)) for j in range(d)] for i in range(d)]
            # det(A - b x^T) = f0 + g.x : |.| < 1
            f0, gd = affine_det_coefficients(A, b, -1)
            st.add(gd, 1 - f0, f"{s.label}: det(A - bK) < 1")
            st.add([-v for v in gd], 1 + f0, f"{s.label}: det(A - bK) > -1")
            ImA = [[I[i][j] - A[i][j] for j in range(d)] for i in range(d)]
            f1, g1 = affine_det_coefficients(ImA, b, +1)  # det(I - A + b x^T) > 0
            st.add([-v for v in g1], f1, f"{s.label}: det(I - A + bK) > 0")
            IpA = [[I[i][j] + A[i][j] for j in range(d)] for i in range(d)]
            f2, g2 = affine_det_coefficients(IpA, b, -1)  # det(I + A - b x^T) > 0
            st.add([-v for v in g2], f2, f"{s.label}: det(I + A - bK) > 0")
    return st


def _q(v: Fraction) -> str:
    return f"{v.numerator}/{v.denominator}"


@dataclass(frozen=True)
class MotzkinCertificate:
    """Exact proof that strict rows ``G_j x < c_j`` (``j`` in ``row_index``) have no common
    solution: ``y >= 0``, ``y != 0``, ``sum_j y_j G_j = 0`` and ``sum_j y_j c_j <= 0``.

    Attributes
    ----------
    rows : tuple of str
        The inequalities in words.
    row_index : tuple of int
        Their indices in the :class:`StrictSystem`.
    multipliers : tuple of Fraction
        ``y`` (exact, nonnegative, largest entry 1).
    G_rows : tuple of tuple of Fraction
        The rows ``G_j`` (exact).
    c : tuple of Fraction
        The right-hand sides ``c_j`` (exact).
    combined_rhs : Fraction
        ``sum_j y_j c_j <= 0``.
    """

    rows: tuple[str, ...]
    row_index: tuple[int, ...]
    multipliers: tuple[Fraction, ...]
    G_rows: tuple[tuple[Fraction, ...], ...]
    c: tuple[Fraction, ...]
    combined_rhs: Fraction

    @property
    def explanation(self) -> str:
        return (
            "sum_j y_j (G_j x) = 0 for every x while strictness requires it to be < sum_j y_j c_j = "
            f"{float(self.combined_rhs):.6g} <= 0 (exact rational arithmetic)"
        )

    def to_dict(self) -> dict[str, Any]:
        """Floats and exact ``"p/q"`` strings (the ``refutation`` fields of the check schema)."""
        return {
            "rows": list(self.rows),
            "row_index": list(self.row_index),
            "multipliers": [_q(v) for v in self.multipliers],
            "multipliers_float": [float(v) for v in self.multipliers],
            "G_rows": [[float(v) for v in row] for row in self.G_rows],
            "c": [float(v) for v in self.c],
            "G_rows_exact": [[_q(v) for v in row] for row in self.G_rows],
            "c_exact": [_q(v) for v in self.c],
            "combined_rhs": float(self.combined_rhs),
            "combined_rhs_exact": _q(self.combined_rhs),
            "explanation": self.explanation,
        }


@dataclass(frozen=True)
class LPResult:
    """Result of :func:`solve_strict`.

    Attributes
    ----------
    feasible : bool or None
        True (a witness ``x``), False (an exact :class:`MotzkinCertificate`) or None (undecided).
    t : float or None
        LP optimum ``t*`` (None when the primal LP did not solve).
    x : ndarray or None
        A float witness when feasible.
    certificate : MotzkinCertificate or None
        When infeasible.
    lp_status, dual_lp_status : str or None
        HiGHS messages of the primal and (when it ran) the dual LP.
    """

    feasible: bool | None
    t: float | None
    x: NDArray[np.float64] | None
    certificate: MotzkinCertificate | None
    lp_status: str
    dual_lp_status: str | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"lp_status": self.lp_status, "t": self.t, "x": self.x,
                               "feasible": self.feasible, "certificate": self.certificate}
        if self.dual_lp_status is not None:
            out["dual_lp_status"] = self.dual_lp_status
        return out


def verify_motzkin(st: StrictSystem, y_float: NDArray[np.float64]) -> MotzkinCertificate | None:
    """Exact Motzkin certificate from LP multipliers, or None.

    On the support of ``y_float`` an exact basis ``N`` of ``{y : G_S^T y = 0}`` is computed in
    rationals; ``y = N alpha`` with ``alpha`` the float least-squares fit, rounded to rationals,
    so ``G^T y = 0`` holds exactly by construction. The certificate is accepted iff ``y >= 0``,
    ``y != 0`` and ``c^T y <= 0`` exactly.
    """
    y_float = np.asarray(y_float, dtype=np.float64)
    if not np.any(y_float > 0):
        return None
    support = [j for j in range(len(st.c)) if y_float[j] > 1e-10 * y_float.max()]
    rows = [[st.G[j][col] for j in support] for col in range(st.n)]  # G_S^T, n x |S|
    rows = [r for r in rows if any(v != 0 for v in r)]
    N = nullspace(rows, len(support))
    if not N:
        return None
    Nf = np.array([[float(v) for v in vec] for vec in N]).T  # |S| x m
    alpha, *_ = np.linalg.lstsq(Nf, y_float[support], rcond=None)
    alpha_q = [Fraction(float(a)) for a in alpha]
    y = [sum((a * vec[j] for a, vec in zip(alpha_q, N, strict=True)), Fraction(0))
         for j in range(len(support))]
    if len(N) == 1 and all(v <= 0 for v in y) and any(v < 0 for v in y):
        y = [-v for v in y]
    return _motzkin(st, support, y)


def _motzkin(st: StrictSystem, support: list[int], y: list[Fraction]) -> MotzkinCertificate | None:
    """The certificate of exact multipliers ``y`` on the rows ``support``, or None if they fail
    ``y >= 0``, ``y != 0``, ``sum_j y_j G_j = 0`` or ``sum_j y_j c_j <= 0``."""
    if any(v < 0 for v in y) or not any(v > 0 for v in y):
        return None
    cy = sum((yv * st.c[j] for yv, j in zip(y, support, strict=True)), Fraction(0))
    comb = [sum((yv * st.G[j][col] for yv, j in zip(y, support, strict=True)), Fraction(0))
            for col in range(st.n)]
    if any(v != 0 for v in comb) or cy > 0:
        return None
    scale = max(y)
    return MotzkinCertificate(
        rows=tuple(st.labels[j] for j in support),
        row_index=tuple(support),
        multipliers=tuple(v / scale for v in y),
        G_rows=tuple(tuple(st.G[j]) for j in support),
        c=tuple(st.c[j] for j in support),
        combined_rhs=cy / scale,
    )


def solve_strict(st: StrictSystem, *, chebyshev_box: float | None = None) -> LPResult:
    """Decide ``G x < c`` by LP: maximize ``t`` s.t. ``G x + t s <= c``, ``t <= 1``.

    With ``chebyshev_box=None``, ``s = 1`` (so for the slab system ``t* = 1 - min_K max_i
    |a_i - b_i K|``). With a number ``R``, ``s_j = ||G_j||`` and ``|x_j| <= R`` are added, so the
    optimal ``x`` is a Chebyshev center of the (boxed) polytope.

    Returns
    -------
    LPResult
        ``feasible`` (True / False / None if undecided), ``t``, ``x`` (float witness or None),
        ``certificate`` (from :func:`verify_motzkin`, or None), the LP statuses.
    """
    import scipy.optimize  # ~0.2 s to import: only when an LP is solved

    G, c = st.floats()
    m, n = G.shape
    if chebyshev_box is None:
        s = np.ones(m)
        G_ub, c_ub = G, c
    else:
        s = np.linalg.norm(G, axis=1)
        s[s == 0] = 1.0
        G_ub = np.vstack([G, np.eye(n), -np.eye(n)])
        c_ub = np.concatenate([c, np.full(2 * n, chebyshev_box)])
        s = np.concatenate([s, np.zeros(2 * n)])
    cost = np.zeros(n + 1)
    cost[-1] = -1.0
    res = scipy.optimize.linprog(
        cost, A_ub=np.hstack([G_ub, s[:, None]]), b_ub=c_ub,
        bounds=[(None, None)] * n + [(None, 1.0)], method="highs",
    )
    t: float | None = None
    if res.status == 0:
        t = float(res.x[-1])
        if t > FEAS_TOL:
            return LPResult(feasible=True, t=t, x=res.x[:n], certificate=None, lp_status=res.message)
    # Motzkin multipliers: min c^T y s.t. G^T y = 0, 1^T y = 1, y >= 0 (its optimum equals t*).
    dual = scipy.optimize.linprog(
        c, A_eq=np.vstack([G.T, np.ones((1, m))]), b_eq=np.concatenate([np.zeros(n), [1.0]]),
        bounds=[(0, None)] * m, method="highs",
    )
    cert = verify_motzkin(st, dual.x) if dual.status == 0 and dual.fun <= FEAS_TOL else None
    return LPResult(feasible=None if cert is None else False, t=t, x=None, certificate=cert,
                    lp_status=res.message, dual_lp_status=dual.message)


@dataclass(frozen=True)
class ExactLP:
    """Result of :func:`solve_strict_exact` (every number exact).

    Attributes
    ----------
    t : Fraction
        The exact optimum ``t* = max {t <= 1 : G x + t <= c}``.
    x : tuple of Fraction or None
        When ``t* > 0``: an optimal ``x``, re-checked to satisfy ``G x < c`` exactly.
    certificate : MotzkinCertificate or None
        When ``t* <= 0``: the optimal dual multipliers, re-checked exactly.
    """

    t: Fraction
    x: tuple[Fraction, ...] | None
    certificate: MotzkinCertificate | None

    @property
    def feasible(self) -> bool:
        return self.x is not None


def solve_strict_exact(st: StrictSystem) -> ExactLP:
    """Decide ``G x < c`` exactly: the LP of :func:`solve_strict` (``s = 1``) in rationals.

    Only the columns of ``G`` in a maximal independent set are kept (the others are 0 in ``x``:
    ``G x`` ranges over the same vectors; all of them when ``G`` has full column rank in floating
    point, which the nonsingular exact basis then confirms), so the dual LP
    ``min c^T y + u`` s.t. ``G^T y = 0``, ``1^T y + u = 1``, ``y, u >= 0`` has full row rank and
    is solved by :func:`~._rational.exact_simplex`. Its optimal basis gives the primal vertex
    ``(x, t*)`` (the basic rows hold with equality); dual optimality is primal feasibility, so
    ``G x + t* <= c`` and ``t* > 0`` give ``G x < c``, which is re-checked row by row. When
    ``t* <= 0`` (then ``u = 0``), ``y`` is a Motzkin certificate (re-checked as in
    :func:`verify_motzkin`). The optimal basis of the same LP in floating point
    (:func:`_float_basis`) is tried first; it is usually optimal, and then no pivot is made.
    """
    m = len(st.c)
    cost = list(st.c) + [Fraction(1)]
    full = m >= st.n and np.linalg.matrix_rank(st.floats()[0]) == st.n
    solved = None
    for rank in ("float", "exact") if full else ("exact",):  # the exact pivot columns only if needed
        keep = list(range(st.n)) if rank == "float" else pivot_columns(st.G, st.n) if m else []
        rows = [[st.G[j][col] for j in range(m)] + [Fraction(0)] for col in keep]  # G^T y = 0
        rows.append([Fraction(1)] * (m + 1))  # 1^T y + u = 1
        try:
            solved = exact_simplex(rows, [Fraction(0)] * len(keep) + [Fraction(1)], cost,
                                   basis=_float_basis(st, keep))
            break
        except ValueError:  # G is rank deficient after all: the exact pivot columns next
            continue
    if solved is None:  # impossible: the primal is feasible and bounded (t <= 1)
        raise ArithmeticError("solve_strict_exact: the dual LP has no optimum")
    y, basis = solved
    t = sum((yj * cj for yj, cj in zip(y, cost, strict=True)), Fraction(0))
    if t <= 0:
        support = [j for j in range(m) if y[j] != 0]
        return ExactLP(t=t, x=None, certificate=_motzkin(st, support, [y[j] for j in support]))
    # the primal vertex: [G_j, 1] (x_keep, t) = c_j on the basic rows (u basic: t = 1)
    M = [([st.G[j][col] for col in keep] if j < m else [Fraction(0)] * len(keep)) + [Fraction(1)]
         for j in basis]
    rhs = [st.c[j] if j < m else Fraction(1) for j in basis]
    z = solve_linear(M, rhs)
    x = [Fraction(0)] * st.n
    for col, v in zip(keep, z, strict=False):
        x[col] = v
    strict = all(sum((g * v for g, v in zip(G, x, strict=True)), Fraction(0)) < cj
                 for G, cj in zip(st.G, st.c, strict=True))
    return ExactLP(t=t, x=tuple(x) if strict else None, certificate=None)


def _float_basis(st: StrictSystem, keep: list[int]) -> list[int] | None:
    """A guess of the optimal basis of the dual LP of :func:`solve_strict_exact`: its ``n + 1`` rows
    (index ``m`` is ``t <= 1``) with the largest HiGHS dual values, then the smallest slacks,
    linearly independent in floating point; None if HiGHS fails."""
    import scipy.optimize

    G, c = st.floats()
    m, p = len(c), len(keep) + 1
    M = np.vstack([np.hstack([G[:, keep], np.ones((m, 1))]), np.eye(1, p, p - 1)])
    rhs = np.append(c, 1.0)
    res = scipy.optimize.linprog(-np.eye(1, p, p - 1)[0], A_ub=M, b_ub=rhs, bounds=[(None, None)] * p,
                                 method="highs")
    if res.status != 0:
        return None
    dual, slack = -res.ineqlin.marginals, rhs - M @ res.x
    chosen: list[int] = []
    for j in sorted(range(m + 1), key=lambda j: (-dual[j], slack[j])):
        if np.linalg.matrix_rank(M[chosen + [j]]) == len(chosen) + 1:
            chosen.append(j)
            if len(chosen) == p:
                return chosen
    return None
