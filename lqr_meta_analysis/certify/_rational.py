"""Exact rational arithmetic for certificates (floats are exact dyadic rationals).

Every float input is converted with :class:`fractions.Fraction` (exact), so determinants,
affine coefficients and Farkas/Motzkin combinations computed here have no rounding error.
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction

import numpy as np
from numpy.typing import NDArray

__all__ = ["frac_matrix", "frac_det", "nullspace", "pivot_columns", "solve_linear", "affine_det_coefficients",
           "exact_simplex"]

FMatrix = list[list[Fraction]]


def frac_matrix(M: NDArray[np.float64]) -> FMatrix:
    """Exact rational copy of a float matrix."""
    return [[Fraction(float(x)) for x in row] for row in np.atleast_2d(M)]


def frac_det(M: FMatrix) -> Fraction:
    """Determinant by Gaussian elimination in exact arithmetic."""
    A = [row[:] for row in M]
    n = len(A)
    det = Fraction(1)
    for j in range(n):
        p = next((i for i in range(j, n) if A[i][j] != 0), None)
        if p is None:
            return Fraction(0)
        if p != j:
            A[j], A[p] = A[p], A[j]
            det = -det
        det *= A[j][j]
        inv = 1 / A[j][j]
        for i in range(j + 1, n):
            f = A[i][j] * inv
            if f:
                Ai, Aj = A[i], A[j]
                for c in range(j, n):
                    Ai[c] -= f * Aj[c]
    return det


def _eliminate(A: list[list[Fraction]], r: int, c: int) -> None:
    """Gauss-Jordan step in place: scale row ``r`` so ``A[r][c] = 1``, then clear column ``c``
    from every other row."""
    inv = 1 / A[r][c]
    A[r] = [x * inv for x in A[r]]
    for i in range(len(A)):
        if i != r and A[i][c] != 0:
            f = A[i][c]
            A[i] = [x - f * y for x, y in zip(A[i], A[r], strict=True)]


def _rref(M: Sequence[Sequence[Fraction]], ncols: int) -> tuple[list[list[Fraction]], list[int]]:
    """Reduced row echelon form of ``M`` (``ncols`` columns) and its pivot columns, exactly."""
    A = [list(r) for r in M]
    pivots: list[int] = []
    r = 0
    for c in range(ncols):
        if r == len(A):
            break
        p = next((i for i in range(r, len(A)) if A[i][c] != 0), None)
        if p is None:
            continue
        A[r], A[p] = A[p], A[r]
        _eliminate(A, r, c)
        pivots.append(c)
        r += 1
    return A, pivots


def nullspace(M: Sequence[Sequence[Fraction]], ncols: int) -> list[list[Fraction]]:
    """Exact basis of ``{y : M y = 0}`` (``M`` has ``ncols`` columns) by reduced row echelon form."""
    A, pivots = _rref(M, ncols)
    free = [c for c in range(ncols) if c not in pivots]
    basis = []
    for j in free:
        y = [Fraction(0)] * ncols
        y[j] = Fraction(1)
        for i, c in enumerate(pivots):
            y[c] = -A[i][j]
        basis.append(y)
    return basis


def pivot_columns(M: Sequence[Sequence[Fraction]], ncols: int) -> list[int]:
    """Indices of a maximal set of linearly independent columns of ``M`` (exact)."""
    return _rref(M, ncols)[1]


def solve_linear(M: Sequence[Sequence[Fraction]], rhs: Sequence[Fraction]) -> list[Fraction]:
    """``M^-1 rhs`` for a nonsingular square ``M`` (exact Gauss-Jordan)."""
    n = len(M)
    R, pivots = _rref([list(r) + [b] for r, b in zip(M, rhs, strict=True)], n)
    if len(pivots) != n:
        raise ZeroDivisionError("solve_linear: the matrix is singular")
    return [R[i][n] for i in range(n)]


def affine_det_coefficients(M0: FMatrix, b: list[Fraction], sign: int) -> tuple[Fraction, list[Fraction]]:
    """Exact ``(f0, g)`` with ``det(M0 + sign * b x^T) = f0 + g . x`` for all ``x``.

    The determinant of a rank-one update is affine in ``x`` (matrix determinant lemma,
    ``det(M + b x^T) = det M + x^T adj(M) b``); its coefficients are obtained exactly by
    evaluating at ``x = 0`` and ``x = e_j``.
    """
    n = len(M0)
    f0 = frac_det(M0)
    g = []
    for j in range(n):
        Mj = [row[:] for row in M0]
        for i in range(n):
            Mj[i][j] += sign * b[i]
        g.append(frac_det(Mj) - f0)
    return f0, g


def _pivot(T: FMatrix, basis: list[int], r: int, c: int) -> None:
    """Pivot the tableau ``T`` (rows ``[coefficients | rhs]``, last row the reduced costs) on ``(r, c)``."""
    _eliminate(T, r, c)
    basis[r] = c


def _bland(T: FMatrix, basis: list[int], columns: int) -> bool:
    """Primal simplex with Bland's rule on the first ``columns`` columns; False if unbounded."""
    while True:
        c = next((j for j in range(columns) if T[-1][j] < 0), None)
        if c is None:
            return True
        rows = [i for i in range(len(T) - 1) if T[i][c] > 0]
        if not rows:
            return False
        r = min(rows, key=lambda i: (T[i][-1] / T[i][c], basis[i]))
        _pivot(T, basis, r, c)


def _optimal_basis(
    A: Sequence[Sequence[Fraction]], b: Sequence[Fraction], c: Sequence[Fraction], basis: Sequence[int]
) -> list[Fraction] | None:
    """``y`` if the columns ``basis`` of ``A`` are an optimal basis (``y_B = A_B^-1 b >= 0`` and every
    reduced cost ``c_j - A_j^T A_B^-T c_B >= 0``), else None; exact."""
    p = len(A)
    AB = [[Fraction(A[i][j]) for j in basis] for i in range(p)]
    try:
        yB = solve_linear(AB, b)
        pi = solve_linear([list(col) for col in zip(*AB, strict=True)], [c[j] for j in basis])
    except ZeroDivisionError:
        return None
    if any(v < 0 for v in yB):
        return None
    if any(c[j] - sum((A[i][j] * pi[i] for i in range(p)), Fraction(0)) < 0 for j in range(len(c))):
        return None
    y = [Fraction(0)] * len(c)
    for j, v in zip(basis, yB, strict=True):
        y[j] = v
    return y


def exact_simplex(
    A: Sequence[Sequence[Fraction]], b: Sequence[Fraction], c: Sequence[Fraction],
    basis: Sequence[int] | None = None,
) -> tuple[list[Fraction], list[int]] | None:
    """Exact optimum of ``min c^T y`` s.t. ``A y = b``, ``y >= 0`` (two-phase simplex, Bland's rule).

    ``A`` (``p x m``) must have full row rank. Bland's rule cannot cycle, and every number is a
    :class:`~fractions.Fraction`, so the result is an exact optimal basic solution. A guessed
    ``basis`` (``p`` column indices, e.g. from a floating-point LP) is tested first by two exact
    ``p x p`` solves and one pricing pass; the tableau (whose rationals grow at every pivot) is
    used only when the guess is not optimal.

    Returns
    -------
    (y, basis) or None
        The optimal ``y`` and the indices of its ``p`` basic columns (``A[:, basis]`` is
        nonsingular); None if the problem is infeasible or unbounded.
    """
    if basis is not None and len(basis) == len(A):
        y0 = _optimal_basis(A, b, c, basis)
        if y0 is not None:
            return y0, list(basis)
    p, m = len(A), len(c)
    # phase 1: artificial columns m .. m + p - 1 (rows flipped so that b >= 0)
    T: FMatrix = []
    for i in range(p):
        s = -1 if b[i] < 0 else 1
        unit = [Fraction(int(j == i)) for j in range(p)]
        T.append([s * Fraction(x) for x in A[i]] + unit + [s * Fraction(b[i])])
    T.append([-sum((T[i][j] for i in range(p)), Fraction(0)) for j in range(m)] + [Fraction(0)] * p
             + [-sum((T[i][-1] for i in range(p)), Fraction(0))])
    basis = list(range(m, m + p))
    _bland(T, basis, m)
    if T[-1][-1] != 0:
        return None
    for r in range(p):  # drive the artificial columns (at level 0) out of the basis
        if basis[r] >= m:
            col = next((j for j in range(m) if T[r][j] != 0), None)
            if col is None:
                raise ValueError("exact_simplex: the equality constraints are linearly dependent")
            _pivot(T, basis, r, col)
    # phase 2: the artificial columns are dropped from the pricing
    T[-1] = [Fraction(x) for x in c] + [Fraction(0)] * (p + 1)
    for r, j in enumerate(basis):
        if T[-1][j] != 0:
            f = T[-1][j]
            T[-1] = [x - f * y for x, y in zip(T[-1], T[r], strict=True)]
    if not _bland(T, basis, m):
        return None
    y = [Fraction(0)] * m
    for r, j in enumerate(basis):
        y[j] = T[r][-1]
    return y, basis
