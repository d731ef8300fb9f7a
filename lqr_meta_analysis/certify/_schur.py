"""Exact sparse polynomials in ``x = vec(K)`` and the Schur-Cohn matrix of a characteristic polynomial.

A polynomial is a dict ``{exponent tuple (length n): Fraction}``. For
``p(z) = a_0 + a_1 z + ... + a_d z^d`` let ``T_1`` (resp. ``T_2``) be the ``d x d`` lower-triangular
Toeplitz matrix with first column ``(a_d, a_{d-1}, ..., a_1)`` (resp. ``(a_0, a_1, ..., a_{d-1})``).
The Schur-Cohn matrix

.. math:: H(p) = T_1 T_1^T - T_2 T_2^T

is positive definite iff every root of ``p`` lies in the open unit disc (Schur-Cohn-Jury; used for
fixed-order controller design by D. Henrion, M. Sebek and V. Kucera, "Positive polynomials and
robust stabilization with fixed-order controllers", IEEE Trans. Autom. Control 48 (2003)
1178-1186). Its entries are quadratic in the coefficients, so for a closed-loop polynomial whose
coefficients have degree ``<= k`` in ``vec(K)``, ``H`` has degree ``<= 2k``.
"""

from __future__ import annotations

from fractions import Fraction
from math import lcm

__all__ = ["XPoly", "from_monomials", "padd", "pmul", "pscale", "degree", "schur_cohn_matrix"]

XPoly = dict[tuple[int, ...], Fraction]


def from_monomials(p: dict[tuple[int, ...], Fraction], n: int) -> XPoly:
    """Convert ``{sorted variable indices: coefficient}`` (multi-affine) to exponent tuples."""
    out: XPoly = {}
    for mono, v in p.items():
        e = [0] * n
        for i in mono:
            e[i] += 1
        out[tuple(e)] = out.get(tuple(e), Fraction(0)) + v
    return {m: v for m, v in out.items() if v}


def padd(p: XPoly, q: XPoly, s: int = 1) -> XPoly:
    out = dict(p)
    for m, v in q.items():
        out[m] = out.get(m, Fraction(0)) + s * v
    return {m: v for m, v in out.items() if v}


def _integers(p: XPoly) -> tuple[int, dict[tuple[int, ...], int]]:
    """``(L, {e: L * p[e]})`` with ``L`` the least common denominator."""
    L = lcm(*(v.denominator for v in p.values())) if p else 1
    return L, {e: v.numerator * (L // v.denominator) for e, v in p.items()}


def pmul(p: XPoly, q: XPoly) -> XPoly:
    """Exact product (integer arithmetic on common denominators)."""
    Lp, pi = _integers(p)
    Lq, qi = _integers(q)
    out: dict[tuple[int, ...], int] = {}
    for m1, v1 in pi.items():
        for m2, v2 in qi.items():
            m = tuple(a + b for a, b in zip(m1, m2, strict=True))
            out[m] = out.get(m, 0) + v1 * v2
    L = Lp * Lq
    return {m: Fraction(v, L) for m, v in out.items() if v}


def pscale(p: XPoly, s: Fraction) -> XPoly:
    return {m: s * v for m, v in p.items() if s * v}


def degree(p: XPoly) -> int:
    return max((sum(m) for m in p), default=0)


def schur_cohn_matrix(a: list[XPoly]) -> list[list[XPoly]]:
    """``H = T_1 T_1^T - T_2 T_2^T`` (module docstring) for polynomial coefficients
    ``a = [a_0, ..., a_d]`` (ascending powers of ``z``), entrywise polynomials in ``x``."""
    d = len(a) - 1
    T1 = [[a[d - (i - j)] if i >= j else {} for j in range(d)] for i in range(d)]
    T2 = [[a[i - j] if i >= j else {} for j in range(d)] for i in range(d)]
    H: list[list[XPoly]] = [[{} for _ in range(d)] for _ in range(d)]
    for i in range(d):
        for j in range(i, d):
            h: XPoly = {}
            for l in range(d):
                h = padd(h, pmul(T1[i][l], T1[j][l]))
                h = padd(h, pmul(T2[i][l], T2[j][l]), -1)
            H[i][j] = H[j][i] = h
    return H
