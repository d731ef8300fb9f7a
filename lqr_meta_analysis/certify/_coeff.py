"""Coefficient-space necessary conditions for a common stabilizer (Fam & Meditch 1978).

Write the closed-loop characteristic polynomial of system ``i`` as

.. math:: p_i(z; K) = \\det(zI - A_i + B_i K) = z^d + c_{i,1}(K) z^{d-1} + \\dots + c_{i,d}(K).

**The simplex.** Every Schur-stable monic real polynomial of degree ``d`` has its coefficient
vector ``c = (c_1, ..., c_d)`` in the *open* simplex whose ``d + 1`` vertices are the coefficient
vectors of ``(z - 1)^j (z + 1)^{d - j}``, ``j = 0..d`` (A. T. Fam and J. S. Meditch, "A canonical
parameter space for linear systems design", IEEE Trans. Autom. Control 23 (1978) 454-458; the
simplex is the convex hull of the Schur region). Proof used here: the barycentric coordinates
``lambda_j(c)`` of ``c`` in that simplex satisfy

.. math:: (1 - w)^d\\, p\\Big(\\frac{1 + w}{1 - w}\\Big) = 2^d \\sum_{j=0}^{d} \\lambda_j(c)\\, w^j

(substitute ``z = (1 + w)/(1 - w)`` in ``(z-1)^j (z+1)^{d-j} = 2^d w^j / (1 - w)^d``), so they are
the coefficients of the Cayley (bilinear) transform of ``p``, which maps the open unit disc onto
the open left half-plane. ``p`` Schur-stable makes the transform Hurwitz-stable of full degree
``d`` (``p(-1) != 0``), and a real Hurwitz polynomial has all coefficients nonzero and of one sign;
they sum to ``p``'s leading coefficient 1, so **every** ``lambda_j(c) > 0``. Each ``lambda_j`` is
affine in ``c``, and ``lambda_0 > 0``, ``lambda_d > 0`` are ``p(1) > 0`` and ``(-1)^d p(-1) > 0``.

**Dependence on K.** ``B_i K = sum_a b_a kappa_a^T`` (columns ``b_a`` of ``B_i``, rows ``kappa_a``
of ``K``), and a determinant is affine in each rank-one term, so ``c_i(K)`` is *multi-affine in
the rows of K*: every monomial takes at most one entry from each row, and ``c_{i,j}`` has degree
``<= min(j, k)``. The coefficients are computed exactly (the float data are exact dyadic
rationals) by evaluating the exact characteristic polynomial at gains whose rows are ``0`` or unit
vectors and inverting by inclusion-exclusion (:func:`closed_loop_coefficients`).

For ``k = 1`` the conditions are affine in ``K``: :func:`coeff_hull_system` builds the strict LP of
:mod:`._lp` (infeasible -> refuted with exact Motzkin multipliers). It implies the trace test
(``lambda`` summed with weights ``d - 2j`` gives ``c_1 = -tr``) and is strictly stronger for
``d >= 3`` (tests build a set the trace test cannot refute). For ``k >= 2`` the rows are polynomial:
the LP treats their monomials as free variables (a relaxation; its Motzkin multipliers make
``sum y lambda_j(c_i(K))`` a constant ``<= 0`` identically in ``K``, which the standalone checker
re-checks), and the moment relaxation (:mod:`._moment`) uses them too.
"""

from __future__ import annotations

from fractions import Fraction
from itertools import product
from math import lcm

from ._lp import StrictSystem
from ._rational import FMatrix, frac_matrix

__all__ = [
    "Monomial",
    "Polynomial",
    "charpoly",
    "charpoly_int",
    "fam_meditch_vertices",
    "barycentric_matrix",
    "closed_loop_coefficients",
    "coeff_hull_polynomials",
    "coeff_hull_system",
    "MAX_MONOMIALS",
]

#: A monomial in ``x = vec(K) = K.ravel()`` (row-major): the sorted tuple of its variable indices
#: (each at most once: the polynomials here are multi-affine); ``()`` is the constant.
Monomial = tuple[int, ...]
#: A polynomial: monomial -> exact coefficient.
Polynomial = dict[Monomial, Fraction]

#: Largest number of multi-affine monomials ``(d + 1)^k`` for which the exact coefficients are built.
MAX_MONOMIALS = 4096


def charpoly(M: FMatrix) -> list[Fraction]:
    """Exact ``[1, c_1, ..., c_d]`` with ``det(zI - M) = z^d + c_1 z^{d-1} + ... + c_d``
    (Faddeev-LeVerrier recursion in rational arithmetic)."""
    d = len(M)
    c = [Fraction(1)]
    N = [[Fraction(int(i == j)) for j in range(d)] for i in range(d)]  # N_1 = I
    for m in range(1, d + 1):
        MN = [[sum((M[i][l] * N[l][j] for l in range(d)), Fraction(0)) for j in range(d)] for i in range(d)]
        cm = -sum((MN[i][i] for i in range(d)), Fraction(0)) / m
        c.append(cm)
        N = [[MN[i][j] + (cm if i == j else 0) for j in range(d)] for i in range(d)]
    return c


def charpoly_int(M: list[list[int]]) -> list[int]:
    """:func:`charpoly` of an integer matrix in integer arithmetic (the divisions by ``m`` of the
    Faddeev-LeVerrier recursion are exact: the coefficients are integers)."""
    d = len(M)
    c = [1]
    N = [[int(i == j) for j in range(d)] for i in range(d)]
    for m in range(1, d + 1):
        MN = [[sum(M[i][l] * N[l][j] for l in range(d)) for j in range(d)] for i in range(d)]
        tr = -sum(MN[i][i] for i in range(d))
        if tr % m:
            raise ArithmeticError("Faddeev-LeVerrier: inexact division")
        cm = tr // m
        c.append(cm)
        N = [[MN[i][j] + (cm if i == j else 0) for j in range(d)] for i in range(d)]
    return c


def _poly_mul(p: list[int], q: list[int]) -> list[int]:
    out = [0] * (len(p) + len(q) - 1)
    for i, a in enumerate(p):
        for j, b in enumerate(q):
            out[i + j] += a * b
    return out


def fam_meditch_vertices(d: int) -> list[list[int]]:
    """Coefficient vectors ``(c_1, ..., c_d)`` of ``(z - 1)^j (z + 1)^{d - j}``, ``j = 0..d``."""
    verts = []
    for j in range(d + 1):
        p = [1]
        for _ in range(j):
            p = _poly_mul(p, [1, -1])
        for _ in range(d - j):
            p = _poly_mul(p, [1, 1])
        verts.append(p[1:])
    return verts


def barycentric_matrix(d: int) -> tuple[list[Fraction], list[list[Fraction]]]:
    """Exact ``(u, W)`` with ``lambda(c) = u + W c`` the barycentric coordinates of ``c`` in the
    Fam-Meditch simplex (rows ``j = 0..d``): ``lambda_j(c) = 2^{-d} [w^j] (1 - w)^d p((1+w)/(1-w))``.

    Expanding ``(1 - w)^d p((1 + w)/(1 - w)) = sum_m a_m (1 + w)^{d-m} (1 - w)^m`` with
    ``a_0 = 1``, ``a_m = c_m`` gives the coefficients directly (no matrix inverse).
    """
    u = [Fraction(0)] * (d + 1)
    W = [[Fraction(0)] * d for _ in range(d + 1)]
    for m in range(d + 1):
        # coefficients of (1 + w)^(d - m) (1 - w)^m
        q = [1]
        for _ in range(d - m):
            q = _poly_mul(q, [1, 1])
        for _ in range(m):
            q = _poly_mul(q, [1, -1])
        for j, v in enumerate(q):
            if m == 0:
                u[j] = Fraction(v, 2**d)
            else:
                W[j][m - 1] = Fraction(v, 2**d)
    return u, W


def closed_loop_coefficients(A, B) -> dict[Monomial, list[Fraction]]:
    """Exact ``c(K)`` of ``det(zI - A + B K) = z^d + sum_j c_j(K) z^{d-j}`` as
    ``{monomial: [coefficient of that monomial in c_1, ..., c_d]}`` (zero monomials dropped).

    ``c`` is multi-affine in the rows of ``K`` (module docstring), so it is determined by its values
    at the ``(d + 1)^k`` gains whose row ``a`` is ``0`` or a unit vector ``e_j``; the coefficient of
    ``prod_{a in T} K[a, j_a]`` is the inclusion-exclusion sum over subsets of ``T``.

    Raises
    ------
    ValueError
        If ``(d + 1)^k`` exceeds :data:`MAX_MONOMIALS`.
    """
    Af, Bf = frac_matrix(A), frac_matrix(B)
    d, k = len(Af), len(Bf[0])
    if (d + 1) ** k > MAX_MONOMIALS:
        raise ValueError(f"(d + 1)^k = {(d + 1) ** k} multi-affine monomials exceed {MAX_MONOMIALS}")
    # floats are dyadic: with D = 2^e a common denominator, N = D (A - B K) is an integer matrix and
    # c_m(A - B K) = c_m(N) / D^m, computed in integer arithmetic
    D = lcm(*(v.denominator for row in Af + Bf for v in row))
    An = [[int(v * D) for v in row] for row in Af]
    Bn = [[int(v * D) for v in row] for row in Bf]
    cache: dict[tuple[int, ...], list[int]] = {}

    def value(choice: tuple[int, ...]) -> list[int]:  # choice[a] = column j of the 1 in row a, or -1
        if choice not in cache:
            M = [row[:] for row in An]
            for a, j in enumerate(choice):
                if j >= 0:
                    for r in range(d):
                        M[r][j] -= Bn[r][a]  # D (A - B K) with K[a, j] = 1
            cache[choice] = charpoly_int(M)[1:]
        return cache[choice]

    out: dict[Monomial, list[Fraction]] = {}
    for choice in product(range(-1, d), repeat=k):
        active = [a for a in range(k) if choice[a] >= 0]
        coef = [0] * d
        for mask in range(1 << len(active)):
            sub = list(choice)
            drop = 0
            for b, a in enumerate(active):
                if not (mask >> b) & 1:
                    sub[a] = -1
                    drop += 1
            sign = -1 if drop % 2 else 1
            coef = [x + sign * y for x, y in zip(coef, value(tuple(sub)), strict=True)]
        if any(coef):
            mono = tuple(a * d + choice[a] for a in active)
            out[mono] = [Fraction(v, D ** (m + 1)) for m, v in enumerate(coef)]
    return out


def coeff_hull_polynomials(systems) -> tuple[list[Polynomial], list[str]]:
    """``lambda_j(c_i(K))`` for every system ``i`` and ``j = 0..d`` (system-major), with labels.

    Each is a polynomial in ``x = vec(K)`` (row-major) of degree ``<= k``; a common stabilizer
    makes all of them ``> 0`` (module docstring).
    """
    d = systems.d
    u, W = barycentric_matrix(d)
    polys: list[Polynomial] = []
    labels: list[str] = []
    for s in systems:
        C = closed_loop_coefficients(s.A, s.B)
        for j in range(d + 1):
            p: Polynomial = {}
            for mono, cvec in C.items():
                v = sum((W[j][m] * cvec[m] for m in range(d)), Fraction(0))
                if v:
                    p[mono] = v
            p[()] = p.get((), Fraction(0)) + u[j]
            polys.append({m: v for m, v in p.items() if v})
            labels.append(f"{s.label}: lambda_{j}(c(K)) > 0")
    return polys, labels


def coeff_hull_system(systems) -> tuple[StrictSystem, list[Monomial]]:
    """The Fam-Meditch conditions of every system as a strict LP ``G X < c`` of :mod:`._lp`.

    For ``k = 1`` the variables ``X`` are ``vec(K)`` itself (the conditions are affine in ``K``:
    the LP is exact). For ``k >= 2`` they are the *lifted* monomials: every non-constant monomial
    of ``vec(K)`` occurring in some row becomes an independent variable, a relaxation (a gain ``K``
    gives the point ``X = (K^alpha)``), so infeasibility still refutes.

    Convention (recomputed by independent checkers): rows are system-major, ``j = 0..d`` within a
    system (``(d + 1) n_systems`` rows); row ``(i, j)`` is ``lambda_j(c_i(K)) > 0`` written as
    ``G_row . X < c_row`` with ``c_row = lambda_j(c_i(0))`` (``c_i(0)`` the coefficients of
    ``det(zI - A_i)``) and ``G_row = -(coefficients of lambda_j(c_i(K)) on the variables)``, where
    ``lambda(c) = u + W c`` is :func:`barycentric_matrix`, ``c_i(K)`` the coefficients of
    ``det(zI - A_i + B_i K)`` (``z^d + c_1 z^{d-1} + ... + c_d``) and ``vec(K) = K.ravel()``.
    The variables are returned as monomials (tuples of ``vec`` indices): for ``k = 1`` all of
    ``(0,), ..., (d-1,)``; for ``k >= 2`` those occurring, sorted by degree then indices. Every
    number is the exact rational value of the float data.

    Returns
    -------
    (StrictSystem, list of Monomial)
    """
    polys, labels = coeff_hull_polynomials(systems)
    variables: list[Monomial]
    if systems.k == 1:
        variables = [(v,) for v in range(systems.d)]
    else:
        variables = sorted({m for p in polys for m in p if m}, key=lambda m: (len(m), m))
    st = StrictSystem([], [], [], len(variables))
    for p, lab in zip(polys, labels, strict=True):
        st.add([-p.get(v, Fraction(0)) for v in variables], p.get((), Fraction(0)), lab)
    return st, variables
