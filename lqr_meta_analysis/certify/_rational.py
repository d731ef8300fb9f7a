"""Exact rational arithmetic for certificates (floats are exact dyadic rationals).

Every float input is converted with :class:`fractions.Fraction` (exact), so determinants,
affine coefficients and Farkas/Motzkin combinations computed here have no rounding error.
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction

import numpy as np
from numpy.typing import NDArray

__all__ = ["frac_matrix", "frac_det", "nullspace", "affine_det_coefficients"]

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


def nullspace(M: Sequence[Sequence[Fraction]], ncols: int) -> list[list[Fraction]]:
    """Exact basis of ``{y : M y = 0}`` (``M`` has ``ncols`` columns) by reduced row echelon form."""
    A = [list(r) for r in M]
    pivots: list[int] = []
    r = 0
    for c in range(ncols):
        p = next((i for i in range(r, len(A)) if A[i][c] != 0), None)
        if p is None:
            continue
        A[r], A[p] = A[p], A[r]
        inv = 1 / A[r][c]
        A[r] = [x * inv for x in A[r]]
        for i in range(len(A)):
            if i != r and A[i][c] != 0:
                f = A[i][c]
                A[i] = [x - f * y for x, y in zip(A[i], A[r], strict=True)]
        pivots.append(c)
        r += 1
        if r == len(A):
            break
    free = [c for c in range(ncols) if c not in pivots]
    basis = []
    for j in free:
        y = [Fraction(0)] * ncols
        y[j] = Fraction(1)
        for i, c in enumerate(pivots):
            y[c] = -A[i][j]
        basis.append(y)
    return basis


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
