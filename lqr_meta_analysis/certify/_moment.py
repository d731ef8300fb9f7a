"""Moment relaxation (Lasserre; Henrion & Lasserre) of the common-stabilizer problem for k <= 3.

**Coordinates.** For ``k = 1`` the closed-loop coefficients are affine in ``z = vec(K)``. For
``k = 2`` every coefficient of ``det(zI - A_i + B_i K)`` is an affine function
of ``z = (vec(K), mu)`` (:mod:`._coeff`; by Cauchy-Binet the determinant is linear in the minors of
``K``), where ``vec(K) = K.ravel()`` (row-major) and ``mu_{ab} = K[0, a] K[1, b] - K[0, b] K[1, a]``,
``a < b``, are the ``2 x 2`` minors: the Pluecker coordinates of ``[I_2 | K]``, which satisfy the
quadratic three-term Pluecker relations ``p_ij p_kl - p_ik p_jl + p_il p_jk = 0``. For ``k = 3``,
``z = (vec(K), the 2x2 minors of every row pair, the 3x3 minors)`` (:func:`minors`; ``nz = 83`` at
``d = 6``): the coefficients are again affine in ``z`` (Cauchy-Binet), and the relations are a basis
of all quadratic Pluecker relations of ``[I_3 | K]`` (:func:`_grassmann_relations`; they include
every Laplace expansion of a minor along a row).

**The polynomial problem.** A common stabilizer satisfies, for every system ``i``:

* ``lambda_{ij}(z) > 0``, ``j = 0..d``: the Fam-Meditch coefficient-hull conditions (affine in ``z``),
  hence the products ``lambda_{ij} lambda_{il} > 0`` (quadratic), and
* ``H_i(z) > 0``: the Schur-Cohn matrix of the closed-loop polynomial (:mod:`._schur`, quadratic in
  ``z``), which is *equivalent* to ``A_i - B_i K`` being Schur.

**Relaxation.** The moment matrix ``Y = [[1, z^T], [z, zz^T]]`` is replaced by any ``Y \\succeq 0``
with ``Y_00 = 1`` and the Pluecker relations holding linearly in ``Y`` (this is the order-2 moment
relaxation in ``vec(K)`` on the basis of the minors of ``K``, since those relations span all
quadratic relations among the Pluecker coordinates). Only the closure of the constraints is kept,
so every stabilizer gives a feasible ``Y`` and

.. math:: t^* = \\max t \\quad\\text{s.t.}\\quad Y \\succeq 0,\\; Y_{00} = 1,\\; \\rho_r(Y) = 0,\\;
          g_l(Y) \\ge t,\\; H_i(Y) - t I \\succeq 0

is ``>= 0`` whenever a stabilizer exists: **t* < 0 refutes** (``t* <= 1/(d+1)`` as the barycentric
coordinates sum to 1). Each constraint is divided by the power of two nearest its largest
coefficient (exact).

**Certificate (the dual).** Multipliers ``w_l >= 0``, ``Z_i \\succeq 0``, free ``nu_r``, a Gram
matrix ``Z_0 \\succeq 0`` and ``c < 0`` with the polynomial identity in ``z``

.. math:: (1, z)\\, Z_0\\, (1, z)^T + \\sum_l w_l\\, g_l(z) + \\sum_i \\langle Z_i, H_i(z) \\rangle
          + \\sum_r \\nu_r \\rho_r(z) = c

are impossible at the coordinates of any stabilizer (there ``rho_r = 0`` and the left side is
``>= 0``): a Positivstellensatz refutation. They come from a second SDP that fixes ``c = t*/2`` and
maximizes ``lambda_min(Z_0)``, and are re-checked without the solver by :func:`check_certificate`:

* *numeric*: ``w`` clipped at 0, ``Z_i`` projected onto the PSD cone; ``Z_0`` is then *determined*
  by the identity (each monomial ``z_a z_b`` is one Gram entry); accepted iff its smallest eigenvalue
  exceeds ``margin`` times its norm and the solver's ``Z_0`` agrees with it;
* *exact*: ``c``, ``w``, ``nu`` and ``Z_i = L_i L_i^T`` (``L_i`` the rounded scaled eigenvectors) are
  rational (so nonnegative / PSD exactly), ``Z_0`` is formed from the identity in exact arithmetic
  from the exact constraint polynomials, and the refutation is accepted iff every ``LDL^T`` pivot
  of ``Z_0`` is ``> 0`` (``Z_0`` positive definite), in the manner of Peyrl & Parrilo, "Computing
  sum of squares decompositions with rational coefficients", Theor. Comput. Sci. 409 (2008).

**A singular Gram matrix.** Every constraint but the Pluecker relations depends on ``z`` only
through the ``n d`` closed-loop coefficients. Where those do not span ``z`` (two systems at
``(d, k) = (3, 3)``: ``6 < 19``; five at ``(6, 3)``: ``30 < 83``), a PSD direction of ``Y`` in their
common kernel that the relations allow is a recession direction of the relaxation, so every
certificate's ``Z_0`` is singular on it and the exact check (pivots ``> 0``) fails: such a set ends
"inconclusive", never "refuted" (measured: ``(A, B), (A - 2.5 I, B)`` at ``(3, 3)``, which has no
common stabilizer, gives ``t* = -0.25`` but ``lambda_min(Z_0) ~ -1e-10``, also with one or two more
systems; with three more (``n d = 15 < 19``, the relations then exclude such directions)
``lambda_min(Z_0) = 9e-6`` and the exact check passes; tests/test_moment_k3.py). At ``(6, 3)`` with
five systems the relaxation is moreover feasible (``t* ~ +1e-5`` on the sets tried): no quadratic
Pluecker relation lies in the span of the coefficients, so order 2 does not couple the systems.

A feasible relaxation (``t* >= 0``) proves nothing; when ``Y`` is numerically rank one its first
row gives a candidate ``K`` that the caller re-checks with
:func:`~.verify.verify_common_stabilizer`.

**A branch tree.** A feasible relaxation can still be split: a half-space ``side (z_v - s) >= 0``
holds on its side at every stabilizer there, so it and its products with the hull rows are added
(:func:`relaxation_constraints`), and a relaxation of the half refuted with ``t* < 0`` proves that
no stabilizer lies in it. :func:`branch_tree` splits feasible halves again
(:func:`split_point`) within a work budget; the leaves are refuted each by its own certificate,
and at every internal node the two children are the two sides of one hyperplane
(:func:`tree_gap`), so the leaves cover every ``z`` (:class:`BranchCertificate`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from itertools import combinations, combinations_with_replacement
from math import lcm
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._coeff import Polynomial, closed_loop_coefficients, coeff_hull_polynomials
from ._lmi import _solve
from ._result import to_jsonable
from ._schur import XPoly, padd, pmul, pscale, schur_cohn_matrix

__all__ = [
    "ZConstraint",
    "MomentCertificate",
    "BranchCertificate",
    "relaxation_constraints",
    "tree_gap",
    "split_point",
    "BranchTree",
    "branch_tree",
    "MomentResult",
    "z_coordinates",
    "pluecker_relations",
    "stabilizer_constraints",
    "moment_relaxation",
    "check_certificate",
    "checker_piece",
    "RANK_TOL",
    "MARGIN",
    "PRODUCTS",
]

#: Second-largest / largest eigenvalue of ``Y`` below which it counts as rank one.
RANK_TOL = 1e-7
#: Relative margin of the numeric re-check: ``lambda_min(Z_0) > MARGIN * max(1, ||Z_0||_2)``.
MARGIN = 1e-9
#: Solver statuses whose ``t*`` is read (an inaccurate one refutes only with the exact re-check).
READ_STATUSES = ("optimal", "optimal_inaccurate")


@dataclass(frozen=True)
class ZConstraint:
    """``G(z) >= 0`` (PSD if ``m > 1``; ``= 0`` if ``kind == "pluecker"``): exact entries.

    ``source`` names it for the standalone checker, which rebuilds it from the data in
    ``vec(K)``: ``("hull", i, j)`` (``lambda_j`` of system ``i``), ``("product", (i, j), (i2,
    j2))``, ``("schur_cohn", i)``, ``("branch", l)``, ``("branch_hull", i, j, l)`` (the branch row
    of level ``l`` of the path, :func:`relaxation_constraints`, times a hull row; ``l`` omitted when
    0) or ``("pluecker",)``; the entries are the rebuilt polynomial divided by
    ``scale`` (a power of two, :func:`_normalized`).
    """

    label: str
    kind: str
    entries: tuple[tuple[XPoly, ...], ...]
    source: tuple = ()
    scale: Fraction = Fraction(1)

    @property
    def m(self) -> int:
        return len(self.entries)


def minors(d: int, k: int) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    """``(rows, cols)`` of every ``m x m`` minor of a ``k x d`` gain, ``2 <= m <= k``: by size, then
    rows, then columns (lexicographic); the order of the minors in ``z``."""
    return [(rows, cols) for m in range(2, k + 1) for rows in combinations(range(k), m)
            for cols in combinations(range(d), m)]


def z_coordinates(d: int, k: int = 2) -> tuple[int, list]:
    """``(nz, minors)``: ``z = (vec(K), the minors of K)`` (:func:`minors`), ``nz = k d + #minors``:
    ``nz = d`` for ``k = 1``, ``2 d + C(d, 2)`` for ``k = 2``, ``3 d + 3 C(d, 2) + C(d, 3)`` for
    ``k = 3``. For ``k <= 2`` the list holds the column pairs ``(a, b)`` of the minors (one row
    pair); for ``k >= 3`` their ``(rows, cols)``."""
    mins = minors(d, k)
    return k * d + len(mins), [cols for _, cols in mins] if k <= 2 else mins


def _unit(nz: int, *idx: int) -> tuple[int, ...]:
    e = [0] * nz
    for i in idx:
        e[i] += 1
    return tuple(e)


def _parity(seq: list[int]) -> int:
    """Sign of the permutation sorting ``seq`` (distinct entries)."""
    inv = sum(1 for i in range(len(seq)) for j in range(i + 1, len(seq)) if seq[i] > seq[j])
    return -1 if inv % 2 else 1


def to_z(p: Polynomial, d: int, k: int = 2) -> XPoly:
    """A polynomial in ``vec(K)`` (multi-affine in the rows, alternating in the columns) as an affine
    polynomial in ``z`` (Cauchy-Binet: ``p = sum alpha_{RC} det K[R, C]``).

    Raises
    ------
    ValueError
        If a monomial repeats a row or a column, or the coefficients of two monomials that differ by
        a permutation of their columns do not differ by its sign (they do for every closed-loop
        characteristic coefficient).
    """
    nz, _ = z_coordinates(d, k)
    index = {rc: k * d + n for n, rc in enumerate(minors(d, k))}
    out: XPoly = {}
    for mono, v in p.items():
        if len(mono) <= 1:
            e = _unit(nz, *mono)
            out[e] = out.get(e, Fraction(0)) + v
            continue
        rows, cols = tuple(x // d for x in mono), [x % d for x in mono]
        if len(set(rows)) < len(rows) or len(set(cols)) < len(cols):
            raise ValueError(f"coefficient of the monomial {mono} (a repeated row or column) is nonzero")
        base = tuple(sorted(r * d + c for r, c in zip(rows, sorted(cols), strict=True)))
        if p.get(base, Fraction(0)) != _parity(cols) * v:
            raise ValueError(f"coefficients of the monomials {mono} and {base} are not alternating")
        if base == mono:
            e = _unit(nz, index[rows, tuple(cols)])
            out[e] = out.get(e, Fraction(0)) + v
    return {e: v for e, v in out.items() if v}


def pluecker_relations(d: int, k: int = 2) -> list[ZConstraint]:
    """Quadratic relations among the Pluecker coordinates of ``[I_k | K]`` as polynomials in ``z``.

    ``k = 2``: the three-term relations ``p_ij p_kl - p_ik p_jl + p_il p_jk = 0`` (a basis of the
    quadratic ones). ``k >= 3``: :func:`_grassmann_relations`."""
    if k >= 3:
        return _grassmann_relations(d, k)
    nz, pairs = z_coordinates(d)

    def p(i: int, j: int) -> XPoly:  # Pluecker coordinate (columns i < j of [I_2 | K])
        if (i, j) == (0, 1):
            return {_unit(nz): Fraction(1)}
        if i == 0:
            return {_unit(nz, d + (j - 2)): Fraction(1)}  # K[1, j-2]
        if i == 1:
            return {_unit(nz, j - 2): Fraction(-1)}  # -K[0, j-2]
        return {_unit(nz, 2 * d + pairs.index((i - 2, j - 2))): Fraction(1)}

    out = []
    for i, j, k, l in combinations(range(d + 2), 4):
        rel = padd(padd(pmul(p(i, j), p(k, l)), pmul(p(i, k), p(j, l)), -1), pmul(p(i, l), p(j, k)))
        if rel:
            out.append(ZConstraint(f"Pluecker p{i}{j} p{k}{l} - p{i}{k} p{j}{l} + p{i}{l} p{j}{k} = 0",
                                   "pluecker", ((rel,),), ("pluecker",)))
    return out


#: Prime of the rank test of :func:`_grassmann_relations` (independent mod p implies over Q).
_PRIME = 2**61 - 1


def _grassmann_relations(d: int, k: int) -> list[ZConstraint]:
    """A basis (linearly independent over Q) of the quadratic Pluecker relations of ``[I_k | K]``.

    For column sets of ``[I_k | K]`` (``n = k + d`` columns), ``p_S = det [I_k | K]_S``; with
    ``c_1 < ... < c_m`` the identity columns of ``S`` and ``R`` the other rows,
    ``p_S = (-1)^{sum_i (c_i - i)} det K[R, S_K]`` (move rows ``c_i`` to the top), a coordinate of
    ``z`` or 1. The relations ``sum_l (-1)^l p_{I + j_l} p_{J - j_l} = 0`` for every ``(k-1)``-set
    ``I`` and ``(k+1)``-set ``J`` span the quadratic part of the Grassmannian's ideal, which
    (``p_{0..k-1} = 1`` is not a zero divisor) holds every polynomial of degree ``<= 2`` in ``z``
    vanishing at all ``K``: among them each Laplace expansion of a minor along a row. They are kept
    greedily when independent modulo :data:`_PRIME` (then independent over Q)."""
    nz, _ = z_coordinates(d, k)
    index = {rc: k * d + n for n, rc in enumerate(minors(d, k))}

    def coord(S: tuple[int, ...]) -> tuple[int, int]:  # p_S = sign * (1, z)[slot]
        ident = [c for c in S if c < k]
        cols = tuple(c - k for c in S if c >= k)
        rows = tuple(r for r in range(k) if r not in ident)
        sign = -1 if sum(c - i for i, c in enumerate(ident)) % 2 else 1
        if not rows:
            return sign, 0
        if len(rows) == 1:
            return sign, 1 + rows[0] * d + cols[0]
        return sign, 1 + index[rows, cols]

    def p(seq: list[int]) -> tuple[int, int] | None:  # p of an ordered column list (alternating)
        if len(set(seq)) < len(seq):
            return None
        s, slot = coord(tuple(sorted(seq)))
        return s * _parity(seq), slot

    out: list[ZConstraint] = []
    pivots: dict[tuple[int, int], dict[tuple[int, int], int]] = {}
    n = k + d
    for I in combinations(range(n), k - 1):
        for J in combinations(range(n), k + 1):
            rel: dict[tuple[int, int], int] = {}
            for l, j in enumerate(J):
                a, b = p([*I, j]), p([x for x in J if x != j])
                if a is None or b is None:
                    continue
                key = (min(a[1], b[1]), max(a[1], b[1]))
                rel[key] = rel.get(key, 0) + (-1) ** l * a[0] * b[0]
            rel = {e: v for e, v in rel.items() if v}
            if not rel:
                continue
            red = {e: v % _PRIME for e, v in rel.items()}
            while red:
                lead = max(red)
                if lead not in pivots:
                    inv = pow(red[lead], -1, _PRIME)
                    pivots[lead] = {e: v * inv % _PRIME for e, v in red.items()}
                    break
                f = red[lead]
                for e, v in pivots[lead].items():
                    red[e] = (red.get(e, 0) - f * v) % _PRIME
                red = {e: v for e, v in red.items() if v}
            if not red:
                continue
            poly: XPoly = {_exponent(nz, *slot): Fraction(v) for slot, v in rel.items()}
            out.append(ZConstraint(f"Pluecker relation I = {I}, J = {J}", "pluecker", ((poly,),),
                                   ("pluecker",)))
    return out


def _normalized(g: ZConstraint) -> ZConstraint:
    big = max(abs(v) for row in g.entries for p in row for v in p.values())
    s = Fraction(2) ** round(float(np.log2(float(big))))
    return ZConstraint(g.label, g.kind, tuple(tuple(pscale(p, 1 / s) for p in row) for row in g.entries),
                       g.source, g.scale * s)


def _vector(p: XPoly, nz: int) -> tuple[int, NDArray[np.object_]]:
    """``(L, v)`` with ``p = v . (1, z) / L`` and ``v`` integers, for ``p`` of degree ``<= 1``."""
    L = lcm(*(c.denominator for c in p.values())) if p else 1
    v = np.zeros(nz + 1, dtype=object)
    for e, c in p.items():
        if sum(e) > 1:
            raise ValueError("polynomial of degree > 1 in z")
        v[e.index(1) + 1 if any(e) else 0] = c.numerator * (L // c.denominator)
    return L, v


def _quadratic(M: NDArray[np.object_], L: int) -> XPoly:
    """The polynomial ``(1, z) M (1, z)^T / L`` (``M`` integer) in exponent form."""
    size = M.shape[0]
    S = M + M.T
    out: XPoly = {}
    for a in range(size):
        for b in range(a, size):
            v = M[a, a] if a == b else S[a, b]
            if v:
                out[_exponent(size - 1, a, b)] = Fraction(v, L)
    return out


def _affine_mul(p: XPoly, q: XPoly) -> XPoly:
    """``p q`` for ``p, q`` of degree ``<= 1`` in ``z`` (:func:`pmul`, in integer outer products)."""
    if not p or not q:
        return {}
    nz = len(next(iter(p)))
    (Lp, u), (Lq, v) = _vector(p, nz), _vector(q, nz)
    return _quadratic(np.outer(u, v), Lp * Lq)


def _schur_cohn_z(a: list[XPoly], nz: int) -> list[list[XPoly]]:
    """:func:`schur_cohn_matrix` of coefficients ``a_j`` of degree ``<= 1`` in ``z``: each entry is a
    quadratic form in ``(a_0, ..., a_d)`` (read off :func:`schur_cohn_matrix` in ``d + 1`` symbols),
    evaluated with integer outer products of the coefficient vectors."""
    d = len(a) - 1
    Q = schur_cohn_matrix([{tuple(int(i == j) for i in range(d + 1)): Fraction(1)} for j in range(d + 1)])
    vecs = [_vector(p, nz) for p in a]
    L = lcm(*(Lj for Lj, _ in vecs))
    w = [v * (L // Lj) for Lj, v in vecs]
    outer: dict[tuple[int, int], NDArray[np.object_]] = {}
    H: list[list[XPoly]] = [[{} for _ in range(d)] for _ in range(d)]
    for i in range(d):
        for j in range(i, d):
            M = np.zeros((len(w[0]), len(w[0])), dtype=object)
            for e, c in Q[i][j].items():
                jj = [x for x, n in enumerate(e) for _ in range(n)]
                if (jj[0], jj[1]) not in outer:
                    outer[jj[0], jj[1]] = np.outer(w[jj[0]], w[jj[1]])
                M = M + int(c) * outer[jj[0], jj[1]]
            H[i][j] = H[j][i] = _quadratic(M, L * L)
    return H


#: Which products of hull rows :func:`stabilizer_constraints` adds: within each system, or all pairs.
PRODUCTS = ("system", "all")


#: How many sets' constraints :func:`stabilizer_constraints` keeps (a branch tree rebuilds them for
#: every node, leaf piece and re-check; 4 s each at (5, 2) with all products).
CONSTRAINT_CACHE = 4
_constraint_cache: dict[tuple, list[ZConstraint]] = {}


def stabilizer_constraints(systems, products: str = "system", *, fresh: bool = False) -> list[ZConstraint]:
    """Hull rows (``"hull"``, system-major, ``j = 0..d``), their pairwise products (``"product"``,
    rows ``a <= b`` in that order; within each system for ``products="system"``, every pair for
    ``products="all"``), Schur-Cohn matrices (``"schur_cohn"``) and Pluecker relations,
    exact in ``z`` (normalized by powers of two). Needs ``k <= 3`` (for ``k = 1``, ``z = vec(K)``
    and there are no Pluecker relations). A pure function of the data: the last
    :data:`CONSTRAINT_CACHE` results are kept, keyed by the systems' exact bytes and labels;
    ``fresh=True`` rebuilds them (a re-check that trusts no object of the run)."""
    if fresh:
        return _stabilizer_constraints(systems, products)
    key = (products, *((s.label, s.A.shape, s.A.tobytes(), s.B.shape, s.B.tobytes()) for s in systems))
    if key not in _constraint_cache:
        if len(_constraint_cache) >= CONSTRAINT_CACHE:
            del _constraint_cache[next(iter(_constraint_cache))]
        _constraint_cache[key] = _stabilizer_constraints(systems, products)
    return list(_constraint_cache[key])


def _stabilizer_constraints(systems, products: str) -> list[ZConstraint]:
    k = systems.k
    if k > 3:
        raise ValueError(f"the moment relaxation is implemented for k <= 3, got k = {k}")
    d = systems.d
    nz, _ = z_coordinates(d, k)
    polys, labels = coeff_hull_polynomials(systems)
    zp = [to_z(p, d, k) for p in polys]
    if products not in PRODUCTS:
        raise ValueError(f"products must be one of {PRODUCTS}, got {products!r}")
    row = [divmod(a, d + 1) for a in range(len(zp))]  # (system, j), system-major
    out = [ZConstraint(lab, "hull", ((p,),), ("hull", *row[a]))
           for a, (p, lab) in enumerate(zip(zp, labels, strict=True))]
    for a, b in combinations_with_replacement(range(len(zp)), 2):
        if products == "all" or a // (d + 1) == b // (d + 1):
            out.append(ZConstraint(f"({labels[a]}) * ({labels[b]})", "product",
                                   ((_affine_mul(zp[a], zp[b]),),), ("product", row[a], row[b])))
    for i, s in enumerate(systems):
        C = closed_loop_coefficients(s.A, s.B)
        a_: list[XPoly] = [to_z({mono: v[d - j - 1] for mono, v in C.items() if v[d - j - 1]}, d, k)
                           for j in range(d)]  # a_j (coefficient of z^j) = c_{d-j}
        a_.append({_unit(nz): Fraction(1)})
        H = _schur_cohn_z(a_, nz)
        out.append(ZConstraint(f"{s.label}: Schur-Cohn matrix H(K) >= 0", "schur_cohn",
                               tuple(tuple(r) for r in H), ("schur_cohn", i)))
    if k >= 2:
        out += pluecker_relations(d, k)
    return [_normalized(g) for g in out]


#: A branch ``(v, s, side)``: the half-space ``side * (z_v - s) >= 0`` (``side`` = +1 or -1).
Branch = tuple[int, float, int]
#: The half-spaces from the root of a branch tree to a node, root first (``()``: all of z-space).
Path = tuple[Branch, ...]


def relaxation_constraints(systems, products: str = "system", path: Path = (), *,
                           fresh: bool = False) -> list[ZConstraint]:
    """:func:`stabilizer_constraints` (``fresh`` passed on), plus for each half-space ``(v, s, side)``
    of ``path`` (level ``l``) the affine row ``l(z) = side (z_v - s) >= 0`` and its products with the
    hull rows (kind ``"branch"``, sources ``("branch", l)`` and ``("branch_hull", i, j, l)``, ``l``
    omitted when 0), ``s`` read as the exact rational value of the float."""
    cons = stabilizer_constraints(systems, products, fresh=fresh)
    nz, _ = z_coordinates(systems.d, systems.k)
    hull = [g for g in cons if g.kind == "hull"]
    out = []
    for level, (v, s, side) in enumerate((int(v), Fraction(float(s)), side) for v, s, side in path):
        if side not in (1, -1) or not 0 <= v < nz:
            raise ValueError(f"branch {level}: coordinate in 0..{nz - 1} and side +1 or -1 expected, "
                             f"got ({v}, {side!r})")
        ell = {e: c for e, c in ((_unit(nz), -side * s), (_unit(nz, v), Fraction(side))) if c}
        label = f"branch: {'+' if side > 0 else '-'}(z_{v} - {float(s):.6g}) >= 0"
        tag = (level,) if level else ()
        out.append(ZConstraint(label, "branch", ((ell,),), ("branch", *tag)))
        out += [ZConstraint(f"({label}) * ({g.label})", "branch", ((_affine_mul(ell, g.entries[0][0]),),),
                            ("branch_hull", *g.source[1:], *tag), g.scale) for g in hull]
    return cons + [_normalized(g) for g in out]


def tree_gap(paths: list[Path], depth: int = 0) -> str | None:
    """None if ``paths`` (all sharing their first ``depth`` half-spaces) are the leaves of a complete
    binary tree below that node: at each internal node the two sides of one hyperplane
    ``z_v = s``, so the leaves cover it; else the first reason why not."""
    if len(paths) == 1 and len(paths[0]) == depth:
        return None
    if any(len(p) == depth for p in paths):
        return f"at depth {depth} a piece is repeated or has pieces below it"
    cuts = sorted({p[depth][:2] for p in paths})
    if len(cuts) > 1:
        return f"at depth {depth} the pieces split on different hyperplanes {cuts}"
    for side in (1, -1):
        below = [p for p in paths if p[depth][2] == side]
        gap = tree_gap(below, depth + 1) if below else (
            f"at depth {depth} no piece is on the side {side:+d} of z_{cuts[0][0]} = {cuts[0][1]}")
        if gap is not None:
            return gap
    return None


@lru_cache(maxsize=1 << 16)
def _exponent(nz: int, a: int, b: int) -> tuple[int, ...]:
    """The exponent of ``z_a z_b`` (``(1, z)`` indices, 0 the constant), inverse of :func:`_slot`."""
    return _unit(nz, *(x - 1 for x in (a, b) if x))


@lru_cache(maxsize=1 << 16)
def _slot(e: tuple[int, ...]) -> tuple[int, int]:
    """The Gram entry ``(a, b)``, ``a <= b``, of ``(1, z)`` whose product is the monomial ``e``."""
    idx = [i + 1 for i, x in enumerate(e) for _ in range(x)]
    if len(idx) > 2:
        raise ValueError("monomial of degree > 2 in z")
    idx = [0] * (2 - len(idx)) + idx
    return idx[0], idx[1]


def _linear_map(polys: list[XPoly], size: int):
    """Sparse ``A`` with ``(A vec(Y))_l = sum_e p_l[e] Y[slot(e)]`` (``vec`` column-major)."""
    import scipy.sparse as sp

    r_, c_, v_ = [], [], []
    for l, p in enumerate(polys):
        for e, v in p.items():
            a, b = _slot(e)
            r_.append(l)
            c_.append(b * size + a)
            v_.append(float(v))
    return sp.csr_matrix((v_, (r_, c_)), shape=(len(polys), size * size))


@dataclass(frozen=True)
class MomentCertificate:
    """A Positivstellensatz refutation (module docstring) with its re-checks.

    Attributes
    ----------
    c : float
        The identity's constant (``< 0``).
    w : ndarray
        Multipliers of the hull rows and their products, in :func:`stabilizer_constraints` order.
    nu : ndarray
        Multipliers of the Pluecker relations.
    Z : tuple of ndarray
        PSD multipliers of the Schur-Cohn matrices (one per system).
    Z0 : ndarray
        The solver's Gram matrix on ``(1, z)`` (the re-checks recompute it from the identity).
    labels : tuple of str
        Labels of the scalar rows, then of the Pluecker relations, then of the matrices.
    numeric : dict
        The numeric re-check (:func:`check_certificate`).
    exact : dict or None
        The exact rational re-check (None if not run).
    t : float
        The relaxation's optimum ``t*``.
    products : str
        The ``products`` argument of :func:`stabilizer_constraints` the multipliers refer to.
    path : tuple
        The half-spaces ``(v, s, side)`` of :func:`relaxation_constraints` this piece assumes (root
        first; empty for a refutation of all of ``z``-space).
    """

    c: float
    w: NDArray[np.float64]
    nu: NDArray[np.float64]
    Z: tuple[NDArray[np.float64], ...]
    Z0: NDArray[np.float64]
    labels: tuple[str, ...]
    numeric: dict
    exact: dict | None
    t: float
    products: str = "system"
    path: Path = ()

    @property
    def branch(self) -> Branch | None:
        """The last half-space of :attr:`path` (the one its sibling in the tree negates), or None."""
        return self.path[-1] if self.path else None

    @property
    def ok(self) -> bool:
        """Re-checked: exactly if the exact check ran, else numerically."""
        return bool(self.exact["ok"]) if self.exact is not None else bool(self.numeric["ok"])

    @property
    def explanation(self) -> str:
        how = ("in exact rational arithmetic" if self.exact is not None and self.exact["ok"]
               else f"numerically ({self.numeric['rule']})")
        return (f"(1, z) Z0 (1, z)^T + sum_l w_l g_l(z) + sum_i <Z_i, H_i(z)> + sum_r nu_r rho_r(z) = "
                f"{self.c:.6g} < 0 identically in z = (vec K, minors of K), where g_l are the "
                "coefficient-hull rows lambda_j(c_i(K)) and their products, H_i the Schur-Cohn matrices of "
                "the closed-loop characteristic polynomials (positive definite iff A_i - B_i K is Schur) "
                f"and rho_r the Pluecker relations of the minors; w >= 0, Z_i >= 0 and Z0 > 0 (lambda_min = "
                f"{self.numeric['lambda_min_Z0']:.3g}) checked {how}. At a common stabilizer every term on "
                "the left is >= 0, so none exists")

    def to_dict(self) -> dict[str, Any]:
        return to_jsonable({
            "kind": "positivstellensatz",
            "coordinates": "z = (K.ravel(), det K[R, C] for 2 <= |R| = |C| <= k, by size, rows R, columns C; "
                           "for k = 2 mu_ab = K[0,a] K[1,b] - K[0,b] K[1,a], a < b)",
            "c": self.c, "w": self.w, "nu": self.nu, "Z": self.Z, "Z0": self.Z0, "labels": self.labels,
            "numeric_check": self.numeric, "exact_check": self.exact, "t": self.t, "products": self.products,
            "branch": self.branch, "path": self.path, "explanation": self.explanation,
        })


@dataclass(frozen=True)
class BranchCertificate:
    """A refutation by a branch tree: the ``pieces`` are its leaves, each a :class:`MomentCertificate`
    of the half-spaces on its :attr:`~MomentCertificate.path`; at every internal node the two
    children are the two sides of one hyperplane ``z_v = s`` (:func:`tree_gap`), so the leaves cover
    all of ``z``-space. A single split is the tree of depth 1."""

    pieces: tuple[MomentCertificate, ...]

    @property
    def ok(self) -> bool:
        return tree_gap([p.path for p in self.pieces]) is None and all(p.ok for p in self.pieces)

    @property
    def explanation(self) -> str:
        cuts = sorted({(v, s) for p in self.pieces for v, s, _ in p.path})
        splits = ", ".join(f"z_{v} = {s:.6g}" for v, s in cuts)
        return (f"branch tree of {len(self.pieces)} leaves (depth {max(len(p.path) for p in self.pieces)}; "
                f"splits on {splits}) covering every z; each leaf has its own identity, with the "
                "half-spaces side (z_v - s) >= 0 of its path and their products with the hull rows among "
                "the rows g_l (c = "
                + ", ".join(f"{p.c:.3g}" for p in self.pieces) + "); the first leaf's: "
                + self.pieces[0].explanation)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "branch", "pieces": [p.to_dict() for p in self.pieces],
                "explanation": self.explanation}


@dataclass(frozen=True)
class MomentResult:
    """The moment relaxation of one set.

    Attributes
    ----------
    status : str
        ``"refuted"`` (``t* < 0`` and a certificate that re-checked), ``"candidate"`` (``t* >= 0``
        and ``Y`` rank one: ``K`` to re-check), ``"feasible"`` (``t* >= 0``: proves nothing),
        ``"inconclusive"`` (solver failure or inaccuracy, or a certificate that did not re-check).
    message : str
    seconds : float
    sizes : dict
        ``moment_matrix`` (``1 + nz``), ``scalar_constraints``, ``schur_cohn`` (their sizes),
        ``pluecker``.
    solver_status : str
        Clarabel's status of the relaxation, then of the certificate SDP (if solved).
    t : float or None
        Optimal margin ``t*``.
    K : ndarray or None
        The first-order moments as a gain whenever the relaxation is feasible: a candidate if ``Y``
        is rank one (status ``"candidate"``), else only a starting point for a local search.
    certificate : MomentCertificate or None
        The dual identity and its re-checks (also when they failed: then status is inconclusive).
    Y : ndarray or None
        The moment matrix whenever the relaxation is feasible (where to split it, not evidence).
    """

    status: str
    message: str
    seconds: float
    sizes: dict
    solver_status: str
    t: float | None = None
    K: NDArray[np.float64] | None = None
    certificate: MomentCertificate | None = None
    Y: NDArray[np.float64] | None = None

    def evidence(self) -> dict:
        """JSON-able record (the certificate's matrices included)."""
        return {k: to_jsonable(getattr(self, k)) for k in
                ("sizes", "solver_status", "t", "K", "certificate")}


def moment_relaxation(
    systems, *, exact: bool = True, products: str = "system", path: Path = (),
    constraints: list[ZConstraint] | None = None,
) -> MomentResult:
    """Solve the relaxation of the module docstring (cvxpy + Clarabel) and, if ``t* < 0``, the
    certificate SDP and its re-checks (the exact one if ``exact``). ``products`` and ``path``
    select the constraints (:func:`relaxation_constraints`; ``constraints`` overrides them).

    An inaccurate solve (``optimal_inaccurate``) refutes only if the exact re-check passes; any
    other solver status is inconclusive.
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    d, k = systems.d, systems.k
    nz, _ = z_coordinates(d, k)
    size = nz + 1
    cons = relaxation_constraints(systems, products, path) if constraints is None else constraints
    scal = [g for g in cons if g.m == 1 and g.kind != "pluecker"]
    mats = [g for g in cons if g.m > 1]
    plk = [g for g in cons if g.kind == "pluecker"]
    sizes = {"moment_matrix": size, "scalar_constraints": len(scal), "schur_cohn": [g.m for g in mats],
             "pluecker": len(plk), "products": products}
    GS = _linear_map([g.entries[0][0] for g in scal], size)
    GP = _linear_map([g.entries[0][0] for g in plk], size)
    GH = [[_linear_map([g.entries[p][q] for q in range(g.m)], size) for p in range(g.m)] for g in mats]
    Y = cp.Variable((size, size), symmetric=True)
    t = cp.Variable()
    vY = cp.vec(Y, order="F")

    def H_of(Gm):
        return cp.bmat([[cp.reshape(Gm[p] @ vY, (1, len(Gm)), order="C")] for p in range(len(Gm))])

    Hs = [H_of(Gm) for Gm in GH]
    cl = [Y[0, 0] == 1, Y >> 0, GS @ vY >= t] + ([GP @ vY == 0] if plk else [])
    cl += [0.5 * (H + H.T) - t * np.eye(H.shape[0]) >> 0 for H in Hs]
    status, _ = _solve(cp.Problem(cp.Maximize(t), cl))
    base: dict[str, Any] = {"sizes": sizes, "solver_status": status}
    if status not in READ_STATUSES or t.value is None:
        return MomentResult("inconclusive", f"moment relaxation: Clarabel status {status!r}",
                            time.perf_counter() - t0, **base)
    tv = float(t.value)
    if tv >= 0:
        Yv = np.asarray(Y.value, dtype=np.float64)
        Yv = 0.5 * (Yv + Yv.T)
        ev = np.linalg.eigvalsh(Yv)
        first = (Yv[0, 1: k * d + 1] / Yv[0, 0]).reshape(k, d)
        rank_one = bool(ev[-1] > 0 and ev[-2] <= RANK_TOL * ev[-1])
        msg = f"moment relaxation feasible, t* = {tv:.3g} >= 0 (Clarabel {status!r}): proves nothing"
        if rank_one:
            msg += "; moment matrix numerically rank one: candidate gain from its first row"
        return MomentResult("candidate" if rank_one else "feasible", msg, time.perf_counter() - t0,
                            t=tv, K=first, Y=Yv, **base)
    cert = _dual_certificate(cp, size, GS, GP, GH, tv)
    base["solver_status"] = f"{status}; certificate SDP: {cert['solver_status']}"
    if cert.get("Z0") is None:
        return MomentResult("inconclusive", f"moment relaxation: t* = {tv:.3g} < 0 but the certificate SDP "
                            f"returned {cert['solver_status']!r}", time.perf_counter() - t0, t=tv, **base)
    chk = check_certificate(cons, cert, exact=exact)
    labels = tuple(g.label for g in scal) + tuple(g.label for g in plk) + tuple(g.label for g in mats)
    certificate = MomentCertificate(c=cert["c"], w=cert["w"], nu=cert["nu"], Z=tuple(cert["Z"]),
                                    Z0=cert["Z0"], labels=labels, numeric=chk["numeric"],
                                    exact=chk["exact"], t=tv, products=products, path=path)
    if chk["exact"] is not None:
        ok = chk["exact"]["ok"]
        how = "exact rational re-check " + ("passed" if ok else "FAILED")
    else:
        ok = chk["numeric"]["ok"] and status == "optimal"
        how = "numeric re-check " + ("passed" if chk["numeric"]["ok"] else "FAILED") + " (exact not run)"
    msg = (f"moment relaxation: t* = {tv:.3g} < 0 (Clarabel {status!r}), so no gain satisfies the "
           f"closed-loop conditions; Positivstellensatz identity with c = {cert['c']:.3g}, "
           f"lambda_min(Z0) = {chk['numeric']['lambda_min_Z0']:.3g}: {how}")
    return MomentResult("refuted" if ok else "inconclusive", msg, time.perf_counter() - t0, t=tv,
                        certificate=certificate, **base)


def split_point(Y: NDArray[np.float64], depth: int) -> tuple[int, float]:
    """Where to split a feasible node of a branch tree: ``(v, Y_0v / Y_00)``, at the first moment of
    the node's own moment matrix ``Y``, on ``z_0 = K[0, 0]`` at the root (the single split that
    preceded the tree, whose certificates it therefore keeps) and below on the coordinate of ``z``
    with the largest variance ``Y_vv / Y_00 - (Y_0v / Y_00)^2`` (the direction in which ``Y`` is
    farthest from rank one). On the two (5, 2) sets that one split left undecided and the tree
    decides: 4 and 8 relaxations (always the largest variance: 6 and 4; always ``z_0``: 6, and
    nothing refuted in 12)."""
    z = Y[0, 1:] / Y[0, 0]
    v = int(np.argmax(np.diag(Y)[1:] / Y[0, 0] - z**2)) if depth else 0
    return v, float(z[v])


@dataclass(frozen=True)
class BranchTree:
    """A grown branch tree: the refutation if every leaf was refuted, and every node solved.

    Attributes
    ----------
    certificate : BranchCertificate or None
        The leaves' certificates if all of them re-checked (:func:`tree_gap` holds), else None.
    nodes : tuple of (Path, MomentResult)
        Every relaxation solved, in order (the root excluded).
    message : str
        How the tree ended: refuted, a node neither refuted nor splittable (``"candidate"`` or
        ``"inconclusive"``), or the work budget used up.
    """

    certificate: BranchCertificate | None
    nodes: tuple[tuple[Path, MomentResult], ...]
    message: str


def branch_tree(systems, root: MomentResult, *, max_nodes: int, products: str = "all") -> BranchTree:
    """Grow a tree of half-spaces from a feasible ``root`` (with its moment matrix) depth first:
    each feasible node is split at :func:`split_point` into its two sides, each side's relaxation
    (:func:`moment_relaxation` with the node's path) solved, a refuted side (exact re-check passed)
    is a leaf. Stops at the first side that is neither refuted nor feasible, or after ``max_nodes``
    relaxations (a work budget, never wall-clock)."""
    if root.Y is None or max_nodes < 1:
        raise ValueError(f"branch_tree needs a feasible root relaxation with its moment matrix Y and "
                         f"max_nodes >= 1, got max_nodes = {max_nodes}")
    open_: list[tuple[Path, NDArray[np.float64]]] = [((), root.Y)]
    nodes: list[tuple[Path, MomentResult]] = []
    leaves: list[MomentCertificate] = []
    while open_:
        path, Y = open_.pop()
        v, s = split_point(Y, len(path))
        for side in (1, -1):
            if len(nodes) == max_nodes:
                return BranchTree(None, tuple(nodes), f"work budget of {max_nodes} relaxations used up with "
                                  f"{len(leaves)} leaves refuted and {len(open_) + 1} nodes open")
            child = (*path, (v, s, side))
            res = moment_relaxation(systems, products=products, path=child)
            nodes.append((child, res))
            if res.status == "refuted" and res.certificate is not None:
                leaves.append(res.certificate)
            elif res.status == "feasible" and res.Y is not None:
                open_.append((child, res.Y))
            else:
                return BranchTree(None, tuple(nodes), f"half-space {len(nodes)} (depth {len(child)}, "
                                  f"{'+' if side > 0 else '-'}(z_{v} - {s:.6g}) >= 0): {res.message}")
    depth = max(len(c.path) for c in leaves)
    return BranchTree(BranchCertificate(tuple(leaves)), tuple(nodes),
                      f"branch tree of {len(leaves)} leaves (depth {depth}, {len(nodes)} relaxations): "
                      "every leaf refuted, exact rational re-checks passed")


def _dual_certificate(cp, size: int, GS, GP, GH, tv: float) -> dict:
    """Second SDP: ``c = t*/2`` fixed, maximize ``lambda_min(Z_0)`` (module docstring)."""
    c = tv / 2
    Z0 = cp.Variable((size, size), symmetric=True)
    s = cp.Variable()
    w = cp.Variable(GS.shape[0], nonneg=True)
    nu = cp.Variable(GP.shape[0]) if GP.shape[0] else None
    Zs = [cp.Variable((len(Gm), len(Gm)), symmetric=True) for Gm in GH]
    E = np.zeros((size, size))
    E[0, 0] = 1.0
    # identity as a symmetric matrix of Gram-entry coefficients: sym(Z0) + sym(adjoints) = c E
    lhs = cp.vec(Z0, order="F") + GS.T @ w + (GP.T @ nu if nu is not None else 0)
    trace = cp.sum(w)
    for Gm, Z in zip(GH, Zs, strict=True):
        for p in range(len(Gm)):
            lhs = lhs + Gm[p].T @ Z[p, :]
        trace = trace + cp.trace(Z)
    L = cp.reshape(lhs, (size, size), order="F")
    cons = [0.5 * (L + L.T) == c * E, trace == 1, Z0 - s * np.eye(size) >> 0, s <= 1]
    cons += [Z >> 0 for Z in Zs]
    status, _ = _solve(cp.Problem(cp.Maximize(s), cons))
    out: dict[str, Any] = {"solver_status": status, "c": c, "Z0": None}
    if status in READ_STATUSES and Z0.value is not None:
        out.update(Z0=0.5 * (Z0.value + Z0.value.T), s=float(s.value),
                   w=np.asarray(w.value, dtype=np.float64),
                   nu=np.asarray(nu.value, dtype=np.float64) if nu is not None else np.zeros(0),
                   Z=[0.5 * (Z.value + Z.value.T) for Z in Zs])
    return out


def _psd_factor(Z: NDArray[np.float64]) -> NDArray[np.float64]:
    lam, V = np.linalg.eigh(0.5 * (Z + Z.T))
    return V * np.sqrt(np.clip(lam, 0.0, None))


def _ldl_positive(M: list[list[Fraction]]) -> tuple[bool, int]:
    """Exact ``LDL^T`` without pivoting: (all pivots > 0, index of the first failing pivot or -1)."""
    A = [row[:] for row in M]
    n = len(A)
    for j in range(n):
        p = A[j][j]
        if p <= 0:
            return False, j
        for i in range(j + 1, n):
            f = A[i][j] / p
            if f:
                Ai, Aj = A[i], A[j]
                for col in range(j + 1, n):
                    Ai[col] -= f * Aj[col]
    return True, -1


def _identity_terms(cons: list[ZConstraint], w, nu, Zs) -> list[tuple[Any, XPoly]]:
    """``(multiplier, polynomial)`` pairs of the identity's multiplier terms."""
    scal = [g for g in cons if g.m == 1 and g.kind != "pluecker"]
    plk = [g for g in cons if g.kind == "pluecker"]
    mats = [g for g in cons if g.m > 1]
    terms = [(wl, g.entries[0][0]) for wl, g in zip(w, scal, strict=True)]
    terms += [(nl, g.entries[0][0]) for nl, g in zip(nu, plk, strict=True)]
    for Z, g in zip(Zs, mats, strict=True):
        terms += [(Z[p][q], g.entries[p][q]) for p in range(g.m) for q in range(g.m)]
    return [(m, poly) for m, poly in terms if m]


def _gram_float(cons, size, c, w, nu, Zs) -> NDArray[np.float64]:
    """``Z_0`` forced by the identity: entry ``(a, b)`` (and ``(b, a)``) of the monomial ``z_a z_b``
    gets ``c [a = b = 0] - (multiplier terms)`` (halved off the diagonal)."""
    G = np.zeros((size, size))
    G[0, 0] = c
    for mult, poly in _identity_terms(cons, w, nu, Zs):
        for e, v in poly.items():
            a, b = _slot(e)
            G[a, b] -= mult * float(v) / (1 if a == b else 2)
            if a != b:
                G[b, a] = G[a, b]
    return G


def _gram_exact(cons, size, c: Fraction, w, nu, Zs) -> list[list[Fraction]]:
    """:func:`_gram_float` in exact arithmetic: integer sums over one common denominator."""
    terms = _identity_terms(cons, w, nu, Zs)
    D = lcm(c.denominator, *(m.denominator * v.denominator for m, poly in terms for v in poly.values()))
    acc = [[0] * size for _ in range(size)]
    acc[0][0] = c.numerator * (D // c.denominator)
    for mult, poly in terms:
        for e, v in poly.items():
            a, b = _slot(e)
            acc[a][b] -= mult.numerator * v.numerator * (D // (mult.denominator * v.denominator))
    return [[Fraction(acc[a][b] if a == b else acc[min(a, b)][max(a, b)], D if a == b else 2 * D)
             for b in range(size)] for a in range(size)]


def _rational(cert: dict):
    """The certificate's multipliers as exact rationals: ``c``, ``w`` (clipped at 0), ``nu``, the
    factors ``L_i`` (rounded scaled eigenvectors of the PSD projection) and ``Z_i = L_i L_i^T``."""
    cq = Fraction(float(cert["c"]))
    wq = [Fraction(float(v)) for v in np.clip(np.asarray(cert["w"], dtype=np.float64), 0.0, None)]
    nq = [Fraction(float(v)) for v in np.asarray(cert["nu"], dtype=np.float64)]
    Lqs, Zqs = [], []
    for Z in cert["Z"]:
        Lq = [[Fraction(float(v)) for v in row] for row in _psd_factor(np.asarray(Z, dtype=np.float64))]
        m = len(Lq)
        Lqs.append(Lq)
        Zqs.append([[sum((Lq[p][j] * Lq[q][j] for j in range(m)), Fraction(0)) for q in range(m)]
                    for p in range(m)])
    return cq, wq, nq, Lqs, Zqs


def checker_piece(systems, cert: MomentCertificate) -> dict:
    """One piece of a ``moment`` refutation for the standalone checker
    (:func:`lqr_meta_analysis.certify.standalone.check_moment`; docs/certificate-schema.md).

    The constraints are rebuilt from the data; the exact multipliers of :func:`check_certificate`
    are divided by each constraint's ``scale``, so they weight the checker's own (unnormalized)
    polynomials in ``vec(K)``, and ``Z_0`` is the exact Gram matrix forced by the identity (the
    Pluecker terms vanish identically in ``vec(K)``, so they are not part of the piece). Its
    ``branch`` is None (no half-space), one half-space (a single split, the format before the tree)
    or the list of the path's half-spaces, root first."""
    cons = relaxation_constraints(systems, cert.products, cert.path)
    numbers = {"c": cert.c, "w": cert.w, "nu": cert.nu, "Z": cert.Z}
    cq, wq, nq, Lqs, Zqs = _rational(numbers)
    size = z_coordinates(systems.d, systems.k)[0] + 1
    Gq = _gram_exact(cons, size, cq, wq, nq, Zqs)
    scal = [g for g in cons if g.m == 1 and g.kind != "pluecker"]
    mats = [g for g in cons if g.m > 1]
    rows = [{"source": [list(x) if isinstance(x, tuple) else x for x in g.source],
             "multiplier": str(wl / g.scale)} for wl, g in zip(wq, scal, strict=True) if wl]
    schur = [{"system": int(g.source[1]), "factor": str(1 / g.scale), "L": [[str(x) for x in r] for r in L]}
             for L, g in zip(Lqs, mats, strict=True)]
    path = [{"coordinate": int(v), "at": str(Fraction(float(at))), "side": int(side)}
            for v, at, side in cert.path]
    return {"branch": path[0] if len(path) == 1 else path or None, "c": str(cq),
            "gram": [[str(x) for x in r] for r in Gq], "rows": rows,
            "schur_cohn": schur}


def check_certificate(cons: list[ZConstraint], cert: dict, *, exact: bool = True,
                      margin: float = MARGIN) -> dict:
    """Re-check a refutation certificate without the solver (module docstring).

    Parameters
    ----------
    cons : list of ZConstraint
        The exact constraints (:func:`stabilizer_constraints`), in the order the multipliers use.
    cert : dict
        ``c`` (< 0), ``w`` (one per hull/product row), ``nu`` (one per Pluecker relation), ``Z``
        (one matrix per Schur-Cohn constraint), ``Z0`` (the solver's Gram matrix, compared only).
    exact : bool
        Also run the exact rational check.
    margin : float
        Relative eigenvalue margin of the numeric check.

    Returns
    -------
    dict
        ``numeric``: ``ok``, ``lambda_min_Z0``, ``norm_Z0``, ``solver_Z0_difference``, ``rule``;
        ``exact``: None or ``ok``, ``first_bad_pivot``, ``c``, ``rule``.
    """
    size = np.asarray(cert["Z0"]).shape[0]
    c = float(cert["c"])
    w = np.clip(np.asarray(cert["w"], dtype=np.float64), 0.0, None)
    nu = np.asarray(cert["nu"], dtype=np.float64)
    Ls = [_psd_factor(np.asarray(Z, dtype=np.float64)) for Z in cert["Z"]]
    G = _gram_float(cons, size, c, w, nu, [L @ L.T for L in Ls])
    ev = np.linalg.eigvalsh(G)
    nrm = float(max(abs(ev[0]), abs(ev[-1])))
    numeric = {"ok": bool(c < 0 and ev[0] > margin * max(1.0, nrm)), "lambda_min_Z0": float(ev[0]),
               "norm_Z0": nrm, "solver_Z0_difference": float(np.max(np.abs(G - np.asarray(cert["Z0"])))),
               "rule": f"w clipped at 0, Z_i projected PSD; Z0 forced by the identity; lambda_min(Z0) > "
                       f"{margin:g} max(1, ||Z0||)"}
    out: dict[str, Any] = {"numeric": numeric, "exact": None}
    if not exact:
        return out
    cq, wq, nq, _, Zq = _rational(cert)
    Gq = _gram_exact(cons, size, cq, wq, nq, Zq)
    ok, bad = _ldl_positive(Gq)
    out["exact"] = {"ok": bool(ok and cq < 0), "first_bad_pivot": bad,
                    "c": f"{cq.numerator}/{cq.denominator}",
                    "rule": "c < 0, w >= 0, nu and Z_i = L_i L_i^T rational; Z0 forced by the identity "
                            "in exact arithmetic; every LDL^T pivot of Z0 > 0"}
    return out
