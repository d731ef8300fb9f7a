"""First-order (Shor) relaxation of the Schur-Cohn QMI for ``k = 1`` at any ``d``, scaled.

**The QMI.** For one input, ``x = vec(K)`` (``d`` entries) enters the closed-loop characteristic
polynomial ``p_i(z; x) = det(zI - A_i + B_i K) = P_{i,0}(z) + sum_v x_v P_{i,v}(z)`` affinely
(:mod:`._coeff`). Its *fixed factor* ``f_i = gcd(P_{i,0}, ..., P_{i,d})`` (exact, over the
rationals) divides ``p_i`` for every gain: its roots are the eigenvalues no gain moves
(uncontrollable modes; three per plant in ``compleib-ac-transport3``, at ``z ~ 0.98-0.99``). When
``f_i`` is Schur (exact test) ``p_i`` is Schur iff ``g_i = p_i / f_i`` (degree ``m_i``) is; else
``g_i = p_i``. The Fam-Meditch barycentric coordinates ``lambda_{ij}(x)``, ``j = 0..m_i``, of
``g_i`` are affine in ``x`` and ``> 0`` at a stabilizer (necessary; those of ``g_i`` are stronger
than those of ``p_i``), and

.. math:: g_i(z; x) = \\sum_{j=0}^{m_i} \\lambda_{ij}(x)\\,(z - 1)^j (z + 1)^{m_i-j}

(the basis of the Fam-Meditch vertices). ``g_i`` is Schur iff its Schur-Cohn matrix ``H(g_i)``
(:mod:`._schur`) is positive definite: a quadratic matrix inequality in ``x``.

**Scaling (a change of polynomial basis and of coordinates).** Discretized continuous-time plants
have their closed-loop roots clustered at ``z = 1``: the Cayley images ``w = (z - 1)/(z + 1)`` of
the roots span orders of magnitude (``5e-4`` to ``5`` for ``compleib-ac-transport3``), and
``H(p_i)`` in the monomial basis has eigenvalues many orders below its norm (unscaled, the
relaxation of this set ends at ``t* = -8e-11`` and its certificate fails the exact check). Each of
the following keeps the set of stabilizers, so only the conditioning changes:

* *frequency scaling* ``sigma_i > 0`` per system (a power of two): ``g_i`` is replaced by
  ``g_{i,sigma}(z) = sum_j sigma_i^j lambda_{ij}(x) (z - 1)^j (z + 1)^{m_i-j}``, whose Cayley roots
  are those of ``g_i`` divided by ``sigma_i`` (``w -> w / sigma_i`` keeps the open left
  half-plane and the degree), so it is Schur iff ``g_i`` is; ``sigma_i`` is the geometric mean of
  ``|w|`` over the roots at the reference gain. Its barycentric coordinates
  ``sigma_i^j lambda_{ij}`` are the hull rows used here;
* a *congruence* ``H_i -> T_i^T H_i T_i``, ``T_i = V |Lambda|^{-1/2}`` from the eigenvalues of
  ``H(g_{i,sigma})`` at the reference gain (rounded to single-precision rationals), so the scaled
  matrix is ``diag(+-1)`` there. ``H \\succeq 0`` implies ``T^T H T \\succeq 0`` for *any* ``T``,
  so the scaled constraint is implied by stability whatever the rounding;
* *affine coordinates* ``x_v = x_{0,v} + s_v u_v`` for the *active* entries (the pivot columns of
  the exact Jacobian of all hull rows: every constraint depends on ``x`` only through them, so the
  others are fixed at ``x_0`` without loss of generality), ``x_0`` the reference gain, ``s_v > 0``
  powers of two of the size of its entries (the relaxation is invariant under this map: the
  moment matrix transforms by congruence);
* every constraint divided by the power of two nearest its largest coefficient (as in
  :mod:`._moment`).

These parameters form a :class:`ShorBasis`. The re-check (:func:`recheck_shor`) does not trust
them beyond what soundness needs: it recomputes the fixed factors and the active entries from the
data, requires ``sigma_i > 0`` and ``s_v > 0``, and rebuilds every constraint exactly.

**Relaxation.** In ``u``, with the hull rows ``g_l(u)``, their pairwise products (within each
system, ``products="system"``, or all pairs, ``"all"``) and ``H_i(u) = T_i^T H(g_{i,sigma}) T_i``,
this is the relaxation of :func:`~._moment.moment_relaxation` with ``k = 1``: the moment matrix
``Y = [[1, u^T], [u, U]]`` with ``U = u u^T`` relaxed to ``Y \\succeq 0`` (Shor's), of size
``1 + (number of active entries) <= 1 + d`` whatever ``d``,

.. math:: t^* = \\max t \\ \\text{s.t.}\\ Y \\succeq 0,\\ Y_{00} = 1,\\ g_l(Y) \\ge t,\\
          H_i(Y) - t I \\succeq 0 .

It keeps only the closure of the conditions, so a common stabilizer gives ``t* >= 0``; ``t* < 0``
refutes, but only through the dual (Positivstellensatz) identity of :mod:`._moment`,

.. math:: (1, u) Z_0 (1, u)^T + \\sum_l w_l g_l(u) + \\sum_i \\langle Z_i, H_i(u) \\rangle = c < 0,

re-checked in exact rational arithmetic. **Strictness margins**: the solver's ``t`` is a margin
only for the primal (its sign selects the dual); the refutation's strictness is ``c < 0`` and
``Z_0 \\succ 0`` with every exact ``LDL^T`` pivot ``> 0``, with no float tolerance, so the identity
excludes even the closure (no ``x`` with every ``H_i(x) \\succeq 0`` and every hull row ``>= 0``).
A feasible relaxation proves nothing; its first moments are a gain to try.

This decides Assumption 1.1 of the paper (a common stabilizer) in the negative only. References:
N. Z. Shor, "Quadratic optimization problems", Soviet J. Comput. Syst. Sci. 25 (1987) (the
lifting); D. Henrion, M. Sebek, V. Kucera, IEEE TAC 48 (2003) 1178-1186 (the Schur-Cohn QMI of a
fixed-order controller); A. T. Fam, J. S. Meditch, IEEE TAC 23 (1978) 454-458 (the hull rows).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from itertools import combinations_with_replacement
from math import lcm
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.values import to_jsonable
from ._coeff import barycentric_matrix, closed_loop_coefficients, fam_meditch_vertices
from ._moment import (
    PRODUCTS,
    MomentCertificate,
    MomentResult,
    ZConstraint,
    _gram_exact,
    _ldl_positive,
    _normalized,
    _rational,
    check_certificate,
    moment_relaxation,
)
from ._schur import XPoly, padd, pmul, pscale, schur_cohn_matrix

__all__ = [
    "ShorBasis",
    "ShorCertificate",
    "ShorResult",
    "reduced_loops",
    "active_coordinates",
    "shor_basis",
    "shor_constraints",
    "shor_relaxation",
    "recheck_shor",
    "checker_block",
]


#: Cayley roots' moduli are clipped to ``[1/ROOT_RANGE, ROOT_RANGE]`` before their geometric mean.
ROOT_RANGE = 1e6
#: Eigenvalues of ``H_i`` at the reference below this fraction of the largest are raised to it
#: before ``T_i = V |Lambda|^{-1/2}`` (bounds the condition number of the congruence).
CONGRUENCE_FLOOR = 1e-12


def _pow2(v: float) -> Fraction:
    """The power of two nearest ``v > 0`` (``1`` for ``v <= 0`` or not finite)."""
    if not np.isfinite(v) or v <= 0:
        return Fraction(1)
    return Fraction(2) ** round(float(np.log2(v)))


@dataclass(frozen=True)
class ShorBasis:
    """The scaling of :func:`shor_constraints` (module docstring); exact rationals.

    Attributes
    ----------
    x0 : tuple of Fraction
        Centre of the coordinates (``d`` entries): ``x_v = x0_v + s_v u_v`` for ``v`` in ``active``,
        ``x_v = x0_v`` otherwise.
    s : tuple of Fraction
        Positive coordinate scales (``d`` entries).
    active : tuple of int
        The entries of ``x`` kept as variables: pivot columns of the exact Jacobian of all hull rows
        (:func:`active_coordinates`), so fixing the others loses no generality.
    sigma : tuple of Fraction
        Positive frequency scale of each system.
    T : tuple of tuple of tuple of Fraction
        The ``m_i x m_i`` congruence of each system's Schur-Cohn matrix (``m_i`` the degree of
        ``g_i``).
    products : str
        ``"system"`` (hull-row products within each system) or ``"all"``.
    """

    x0: tuple[Fraction, ...]
    s: tuple[Fraction, ...]
    active: tuple[int, ...]
    sigma: tuple[Fraction, ...]
    T: tuple[tuple[tuple[Fraction, ...], ...], ...]
    products: str = "system"

    def to_dict(self) -> dict[str, Any]:
        return {"x0": [str(v) for v in self.x0], "s": [str(v) for v in self.s],
                "active": list(self.active), "sigma": [str(v) for v in self.sigma],
                "T": [[[str(v) for v in r] for r in Ti] for Ti in self.T], "products": self.products}


def _check_k1(systems) -> None:
    from ..errors import ValidationError

    if systems.k != 1:
        raise ValidationError(f"Shor relaxation: needs one input (k = 1), the system set has k = {systems.k}")


def _pdivmod(a: list[Fraction], b: list[Fraction]) -> tuple[list[Fraction], list[Fraction]]:
    """Exact division of polynomials (descending coefficient lists, ``b[0] != 0``)."""
    a, q = list(a), []
    while len(a) >= len(b):
        f = a[0] / b[0]
        q.append(f)
        a = [x - f * y for x, y in zip(a, b + [Fraction(0)] * (len(a) - len(b)), strict=True)][1:]
    return q, a


def _strip(a: list[Fraction]) -> list[Fraction]:
    return a[next((i for i, x in enumerate(a) if x), len(a)):]


def _monic_gcd(a: list[Fraction], b: list[Fraction]) -> list[Fraction]:
    a, b = _strip(a), _strip(b)
    while b:
        a, b = b, _strip(_pdivmod(a, b)[1])
    return [x / a[0] for x in a]


def _is_schur(f: list[Fraction]) -> bool:
    """Exact Schur-Cohn test of a monic polynomial (descending coefficients): ``H(f)`` positive
    definite by exact ``LDL^T`` (degree 0: trivially)."""
    if len(f) == 1:
        return True
    H = schur_cohn_matrix([{(): v} for v in reversed(f)])
    return _ldl_positive([[h.get((), Fraction(0)) for h in row] for row in H])[0]


def reduced_loops(systems) -> list[tuple[list[Fraction], list[dict]]]:
    """Per system ``(f_i, lambda_i)``: the fixed factor and the hull rows of the rest.

    ``p_i(z; x) = det(zI - A_i + B_i K) = P_0(z) + sum_v x_v P_v(z)`` (exact, :mod:`._coeff`);
    ``f_i = gcd(P_0, P_1, ..., P_d)`` (monic, exact Euclid over the rationals) divides ``p_i`` for
    every ``K``: its roots are the closed-loop eigenvalues no gain moves (uncontrollable modes).
    When ``f_i`` is Schur (exact test), ``p_i`` is Schur iff ``g_i = p_i / f_i`` is, and the
    returned rows are the Fam-Meditch barycentric coordinates ``lambda_{ij}(x)``, ``j = 0..m_i``, of
    ``g_i`` (degree ``m_i``; stronger than those of ``p_i``); otherwise ``f_i = [1]`` and they are
    those of ``p_i``. Rows are polynomials of degree ``<= 1`` in ``x``
    (:data:`~._coeff.Polynomial`)."""
    out = []
    for sys_ in systems:
        C = closed_loop_coefficients(sys_.A, sys_.B)
        P = {mono: [Fraction(int(not mono)), *c] for mono, c in C.items()}
        P.setdefault((), [Fraction(1)] + [Fraction(0)] * systems.d)
        f = [Fraction(1)]
        if len(P) > 1:
            f = P[()]
            for mono, q in P.items():
                if mono:
                    f = _monic_gcd(f, q)
            if not _is_schur(f):
                f = [Fraction(1)]
        m = systems.d - (len(f) - 1)
        G = {}
        for mono, q in P.items():
            quo, rem = _pdivmod(q, f)
            assert not any(rem), "the gcd divides every coefficient polynomial"
            G[mono] = [Fraction(0)] * (m + 1 - len(quo)) + quo
        u, W = barycentric_matrix(m)
        rows = []
        for j in range(m + 1):
            row = {mono: sum((W[j][r] * g[r + 1] for r in range(m)), Fraction(0)) for mono, g in G.items()}
            row[()] = row.get((), Fraction(0)) + u[j]
            rows.append({mono: v for mono, v in row.items() if v})
        out.append((f, rows))
    return out


def active_coordinates(systems, loops=None) -> tuple[int, ...]:
    """Pivot columns (exact, in order) of the Jacobian in ``x`` of every hull row of
    :func:`reduced_loops` (``loops``, computed if None): every row, hence every constraint, depends
    on ``x`` only through these entries (the others can be fixed without loss of generality)."""
    polys = [row for _, rows in (reduced_loops(systems) if loops is None else loops) for row in rows]
    basis: list[tuple[int, list[Fraction]]] = []  # (pivot row, reduced column)
    active = []
    for v in range(systems.d):
        col = [p.get((v,), Fraction(0)) for p in polys]
        for r, b in basis:
            if col[r]:
                f = col[r] / b[r]
                col = [x - f * y for x, y in zip(col, b, strict=True)]
        pivot = next((i for i, x in enumerate(col) if x), None)
        if pivot is not None:
            basis.append((pivot, col))
            active.append(v)
    return tuple(active)


def _affine_in_u(p: dict, x0, s, active) -> XPoly:
    """A polynomial of degree <= 1 in ``x`` (:data:`~._coeff.Polynomial`) as an ``XPoly`` in ``u``."""
    n = len(active)
    const = p.get((), Fraction(0)) + sum((p.get((v,), Fraction(0)) * x0[v] for v in range(len(x0))),
                                         Fraction(0))
    out: XPoly = {(0,) * n: const}
    for a, v in enumerate(active):
        c = p.get((v,), Fraction(0)) * s[v]
        if c:
            out[tuple(int(b == a) for b in range(n))] = c
    return {e: c for e, c in out.items() if c}


def _hull_and_schur(loops, x0, s, active, sigma, *, at_zero: bool = False):
    """Per system: the scaled hull rows ``sigma^j lambda_j(u)`` of :func:`reduced_loops` and
    ``H(g_sigma)(u)`` (no ``T``); with ``at_zero``, ``H`` only at ``u = 0`` (constant entries)."""
    out = []
    for (_, lam), sg in zip(loops, sigma, strict=True):
        m = len(lam) - 1
        verts = [[1, *v] for v in fam_meditch_vertices(m)]  # descending, (z-1)^j (z+1)^(m-j)
        rows = [pscale(_affine_in_u(lam[j], x0, s, active), sg ** j) for j in range(m + 1)]
        if at_zero:
            rows = [{e: v for e, v in row.items() if not any(e)} for row in rows]
        a: list[XPoly] = []  # ascending coefficients of g_sigma
        for r in range(m + 1):
            acc: XPoly = {}
            for j in range(m + 1):
                if verts[j][m - r]:
                    acc = padd(acc, pscale(rows[j], Fraction(verts[j][m - r])))
            a.append(acc)
        out.append((rows, schur_cohn_matrix(a) if m else []))
    return out


def _peval(p: dict, x: NDArray[np.float64]) -> float:
    """A polynomial of degree <= 1 in ``x`` (:data:`~._coeff.Polynomial`) at ``x``, in floats."""
    return float(sum(float(v) * (x[mono[0]] if mono else 1.0) for mono, v in p.items()))


def _value_at_zero(p: XPoly) -> float:
    return next((float(v) for e, v in p.items() if not any(e)), 0.0)


def shor_basis(systems, K_ref: ArrayLike | None = None, *, products: str = "system",
               loops=None) -> ShorBasis:
    """The scaling of the module docstring, read from the closed loops at ``K_ref`` (the zero gain
    if None): ``x0 = K_ref`` (its exact float values), ``s_v`` the power of two nearest
    ``|K_ref[v]|`` (``max |K_ref|`` if that is below ``1e-6 max |K_ref|``; 1 for ``K_ref = 0``),
    ``sigma_i`` the power of two nearest the geometric mean of the Cayley roots' moduli (clipped to
    ``[1e-6, 1e6]``, :data:`ROOT_RANGE`), ``T_i`` from the eigendecomposition of
    ``H(g_{i,sigma})(K_ref)`` (module docstring; eigenvalues floored at :data:`CONGRUENCE_FLOOR` times
    the largest). ``loops``: :func:`reduced_loops` of ``systems`` if already computed.

    Raises
    ------
    ValidationError
        If ``k != 1`` or ``K_ref`` is not a ``1 x d`` gain.
    """
    from .._core.validation import as_gain

    _check_k1(systems)
    if products not in PRODUCTS:
        from ..errors import ValidationError

        raise ValidationError(f"Shor relaxation: products must be one of {PRODUCTS}, got {products!r}")
    d = systems.d
    K = np.zeros((1, d)) if K_ref is None else as_gain(K_ref, systems.k, d)
    x = K.ravel()
    big = float(np.max(np.abs(x)))
    x0 = tuple(Fraction(float(v)) for v in x)
    s = tuple(_pow2(abs(v) if abs(v) > 1e-6 * big else big) for v in x)
    loops = reduced_loops(systems) if loops is None else loops
    sigma = []
    for _, lam in loops:  # the Cayley roots at K_ref: roots of sum_j lambda_j(x) w^j
        q = [_peval(row, x) for row in reversed(lam)]
        w = np.abs(np.roots(q)) if len(q) > 1 and any(q) else np.ones(1)
        w = np.clip(w, 1 / ROOT_RANGE, ROOT_RANGE)  # a root at w = 0 or infinity (|z| = 1) is not a scale
        sigma.append(_pow2(float(np.exp(np.mean(np.log(w))))) if w.size else Fraction(1))
    active = active_coordinates(systems, loops)
    T: list[tuple[tuple[Fraction, ...], ...]] = []
    for _, H in _hull_and_schur(loops, x0, s, active, sigma, at_zero=True):
        if not H:  # g_i of degree 0: no Schur-Cohn matrix
            T.append(())
            continue
        ev, V = np.linalg.eigh(np.array([[_value_at_zero(h) for h in row] for row in H]))
        big = float(np.max(np.abs(ev)))
        Tf = V / np.sqrt(np.clip(np.abs(ev), CONGRUENCE_FLOOR * big, None) if big > 0 else 1.0)
        T.append(tuple(tuple(Fraction(float(np.float32(v))) for v in row) for row in Tf))
    return ShorBasis(x0, s, active, tuple(sigma), tuple(T), products)


def _congruence(H: list[list[XPoly]], T) -> tuple[tuple[XPoly, ...], ...]:
    """``T^T H T`` entrywise, exact (integer arithmetic over common denominators)."""
    d = len(H)
    DH = lcm(*(v.denominator for row in H for p in row for v in p.values()))
    DT = lcm(*(v.denominator for row in T for v in row))
    Hi = [[{e: int(v * DH) for e, v in p.items()} for p in row] for row in H]
    Ti = [[int(v * DT) for v in row] for row in T]

    def comb(terms) -> dict[tuple[int, ...], int]:
        acc: dict[tuple[int, ...], int] = {}
        for c, p in terms:
            if c:
                for e, v in p.items():
                    acc[e] = acc.get(e, 0) + c * v
        return acc

    HT = [[comb((Ti[q][b], Hi[p][q]) for q in range(d)) for b in range(d)] for p in range(d)]
    M = {(a, b): comb((Ti[p][a], HT[p][b]) for p in range(d)) for a in range(d) for b in range(a, d)}
    den = DH * DT * DT
    return tuple(tuple({e: Fraction(v, den) for e, v in M[min(a, b), max(a, b)].items() if v}
                       for b in range(d)) for a in range(d))


def shor_constraints(systems, basis: ShorBasis, *, loops=None) -> list[ZConstraint]:
    """The scaled constraints in ``u`` (module docstring), in the order of
    :func:`~._moment.stabilizer_constraints`: hull rows (system-major, ``j = 0..d``), their
    products (rows ``a <= b``; within each system for ``products="system"``), then one Schur-Cohn
    matrix per system; exact, each normalized by a power of two. ``loops``: :func:`reduced_loops`
    of ``systems`` if already computed (the re-check recomputes it).

    Raises
    ------
    ValidationError
        If ``k != 1`` or the basis does not fit the data (lengths, active entries that are not the
        pivot columns, non-positive scales, unknown ``products``).
    """
    from ..errors import ValidationError

    _check_k1(systems)
    loops = reduced_loops(systems) if loops is None else loops
    d, n = systems.d, len(systems)
    if (len(basis.x0), len(basis.s), len(basis.sigma), len(basis.T)) != (d, d, n, n):
        raise ValidationError(f"Shor basis: expected x0 and s of length d = {d} and sigma, T for {n} systems")
    if basis.active != active_coordinates(systems, loops):
        raise ValidationError(f"Shor basis: active entries {basis.active} are not the pivot columns "
                              f"{active_coordinates(systems, loops)} of the data's hull rows")
    if any(basis.s[v] <= 0 for v in basis.active) or any(sg <= 0 for sg in basis.sigma):
        raise ValidationError("Shor basis: the scales s (active entries) and sigma must be positive")
    if basis.products not in PRODUCTS:
        raise ValidationError(f"Shor basis: products must be one of {PRODUCTS}, got {basis.products!r}")
    parts = _hull_and_schur(loops, basis.x0, basis.s, basis.active, basis.sigma)
    rows = [(i, j, p) for i, (hull, _) in enumerate(parts) for j, p in enumerate(hull)]
    labels = [f"{systems[i].label}: sigma^{j} lambda_{j}(g(K)) > 0" for i, j, _ in rows]
    out = [ZConstraint(lab, "hull", ((p,),), ("hull", i, j))
           for (i, j, p), lab in zip(rows, labels, strict=True)]
    for a, b in combinations_with_replacement(range(len(rows)), 2):
        if basis.products == "all" or rows[a][0] == rows[b][0]:
            out.append(ZConstraint(f"({labels[a]}) * ({labels[b]})", "product",
                                   ((pmul(rows[a][2], rows[b][2]),),), ("product", rows[a][:2], rows[b][:2])))
    for i, (_, H) in enumerate(parts):
        if H:
                out.append(ZConstraint(f"{systems[i].label}: T^T H(g_sigma)(K) T >= 0", "schur_cohn",
                                   _congruence(H, basis.T[i]), ("schur_cohn", i)))
    return [_normalized(g) for g in out]


@dataclass(frozen=True)
class _Coordinates:
    """What :func:`~._moment.moment_relaxation` reads of its set when given the constraints: the
    number of coordinates ``d`` (here ``len(active)``) and ``k = 1`` (moment matrix ``1 + d``)."""

    d: int
    k: int = 1


@dataclass(frozen=True)
class ShorCertificate:
    """A refutation by the scaled Shor relaxation: the basis of the constraints and the
    Positivstellensatz identity in ``u`` (a :class:`~._moment.MomentCertificate` whose ``w`` weight
    the hull rows and their products, ``Z`` the scaled Schur-Cohn matrices; no ``nu``)."""

    basis: ShorBasis
    identity: MomentCertificate

    @property
    def ok(self) -> bool:
        return self.identity.ok

    @property
    def explanation(self) -> str:
        idn = self.identity
        how = "in exact rational arithmetic" if idn.exact is not None and idn.exact["ok"] else "numerically"
        return (f"(1, u) Z0 (1, u)^T + sum_l w_l g_l(u) + sum_i <Z_i, H_i(u)> = {idn.c:.6g} < 0 identically "
                f"in u, where K = x0 + s * u on the {len(self.basis.active)} entries of K that move the "
                "closed-loop spectra, g_l are the Fam-Meditch rows of each closed-loop polynomial with its "
                "fixed (uncontrollable) factor divided out and their pairwise products "
                f"({self.basis.products!r}), and H_i = T_i^T H(g_i,sigma) T_i its scaled Schur-Cohn matrix "
                f"(positive semidefinite at a stabilizer); w >= 0, Z_i >= 0 and Z0 > 0 checked {how}. "
                "At a common stabilizer every term on the left is >= 0, so none exists")

    def to_dict(self) -> dict[str, Any]:
        idn = self.identity.to_dict()
        for key in ("kind", "coordinates", "nu", "branch", "path", "explanation"):
            idn.pop(key, None)
        return {"kind": "shor_positivstellensatz", "basis": self.basis.to_dict(), **idn,
                "explanation": self.explanation}


@dataclass(frozen=True)
class ShorResult:
    """The Shor relaxation of one set.

    Attributes
    ----------
    status : str
        As :class:`~._moment.MomentResult`: ``"refuted"`` only with a certificate that passed the
        exact re-check, ``"candidate"``, ``"feasible"`` or ``"inconclusive"``.
    message : str
    seconds : float
    basis : ShorBasis
    moment : MomentResult
        The relaxation in ``u`` (its ``K`` is in ``u``).
    K : ndarray or None
        The first moments in ``x`` as a ``1 x d`` gain (a gain to try; proves nothing).
    certificate : ShorCertificate or None
        The dual identity with its re-checks when ``t* < 0`` (also when they failed: then the
        status is inconclusive).
    """

    status: str
    message: str
    seconds: float
    basis: ShorBasis
    moment: MomentResult
    K: NDArray[np.float64] | None = None
    certificate: ShorCertificate | None = None

    @property
    def t(self) -> float | None:
        """The relaxation's optimum ``t*``."""
        return self.moment.t

    def evidence(self) -> dict[str, Any]:
        """JSON-able record: the basis, ``K`` in ``x``, then :meth:`~._moment.MomentResult.evidence`
        (``K`` there in ``u``, the certificate's matrices included)."""
        ev = self.moment.evidence()
        ev["K_u"] = ev.pop("K")
        return {"basis": self.basis.to_dict(), "K": to_jsonable(self.K), **ev}


def shor_relaxation(systems, *, K_ref: ArrayLike | None = None, products: str = "system",
                    basis: ShorBasis | None = None, exact: bool = True) -> ShorResult:
    """Solve the scaled Shor relaxation (module docstring; cvxpy + Clarabel) and, when ``t* < 0``,
    its dual certificate with the exact re-check.

    Parameters
    ----------
    systems : SystemSet
        ``k = 1``, any ``d``.
    K_ref : array_like, optional
        Reference gain of the scaling (:func:`shor_basis`), e.g. the search's best gain.
    products : {"system", "all"}
        Which products of hull rows are added.
    basis : ShorBasis, optional
        Overrides ``K_ref`` and ``products``.
    exact : bool
        Run the exact rational re-check (without it nothing is refuted from an inaccurate solve).

    Returns
    -------
    ShorResult

    Raises
    ------
    ValidationError
        If ``k != 1`` or ``K_ref`` has the wrong shape.
    """
    t0 = time.perf_counter()
    _check_k1(systems)
    loops = reduced_loops(systems)
    basis = shor_basis(systems, K_ref, products=products, loops=loops) if basis is None else basis
    cons = shor_constraints(systems, basis, loops=loops)
    m = moment_relaxation(_Coordinates(len(basis.active)), exact=exact, products=basis.products,
                          constraints=cons)
    K = None
    if m.K is not None:
        x = np.array([float(v) for v in basis.x0])
        for a, v in enumerate(basis.active):
            x[v] += float(basis.s[v]) * float(m.K.ravel()[a])
        K = x[None, :]
    msg = "Shor relaxation (scaled basis): " + m.message.removeprefix("moment relaxation").lstrip(": ,")
    cert = None if m.certificate is None else ShorCertificate(basis, m.certificate)
    return ShorResult(m.status, msg, time.perf_counter() - t0, basis, m, K, cert)


def recheck_shor(systems, cert: ShorCertificate) -> tuple[bool, str]:
    """``(ok, how)``: the refutation ``cert`` re-checked from the data alone.

    The constraints are rebuilt from ``systems`` and ``cert.basis`` in exact arithmetic
    (:func:`shor_constraints`, which recomputes the fixed factors and the active entries and
    rejects a basis with ``sigma_i <= 0`` or ``s_v <= 0``), and the identity's multipliers are
    rationalized and checked (:func:`~._moment.check_certificate` with ``exact=True``: ``c < 0``,
    ``w >= 0``, ``Z_i = L_i L_i^T`` and the Gram matrix forced by the identity positive definite).
    """
    from ..errors import ValidationError

    idn = cert.identity
    numbers = {"c": idn.c, "w": idn.w, "nu": idn.nu, "Z": idn.Z, "Z0": idn.Z0}
    try:
        cons = shor_constraints(systems, cert.basis)
        exact = check_certificate(cons, numbers, exact=True)["exact"]
    except (ValidationError, ValueError) as err:  # a basis or multipliers that do not fit the data
        return False, f"certificate does not fit the constraints rebuilt from the data: {err}"
    if exact is None or not exact["ok"]:
        bad = None if exact is None else exact["first_bad_pivot"]
        return False, f"exact re-check FAILED (c = {idn.c:.3g}, first non-positive pivot {bad})"
    return True, ("Positivstellensatz identity of the scaled Shor relaxation re-checked exactly on "
                  "constraints rebuilt from the data")


def checker_block(systems, cert: ShorCertificate) -> dict[str, Any]:
    """The ``shor`` refutation block for the standalone checker
    (:func:`lqr_meta_analysis.certify.standalone.check_shor`; docs/certificate-schema.md).

    It carries the basis, the fixed factors ``f_i`` of :func:`reduced_loops` (the checker divides
    them out of its own closed-loop polynomials) and the exact multipliers of :func:`recheck_shor`
    divided by each constraint's ``scale``, so they weight the checker's unnormalized polynomials
    in ``u``; ``gram`` is the exact ``Z_0`` forced by the identity. A ``1 x 1`` Schur-Cohn
    constraint (``g_i`` of degree 1) has a scalar multiplier ``w``: it is written as a Schur-Cohn
    term with ``factor = w / scale`` and ``L = [[1]]``."""
    loops = reduced_loops(systems)
    cons = shor_constraints(systems, cert.basis, loops=loops)
    idn = cert.identity
    cq, wq, nq, Lqs, Zqs = _rational({"c": idn.c, "w": idn.w, "nu": idn.nu, "Z": idn.Z})
    Gq = _gram_exact(cons, 1 + len(cert.basis.active), cq, wq, nq, Zqs)
    scal = [g for g in cons if g.m == 1]
    mats = [g for g in cons if g.m > 1]
    rows, schur = [], []
    for wl, g in zip(wq, scal, strict=True):
        if wl and g.kind == "schur_cohn":
            schur.append({"system": int(g.source[1]), "factor": str(wl / g.scale), "L": [["1"]]})
        elif wl:
            rows.append({"source": [list(x) if isinstance(x, tuple) else x for x in g.source],
                         "multiplier": str(wl / g.scale)})
    schur += [{"system": int(g.source[1]), "factor": str(1 / g.scale), "L": [[str(x) for x in r] for r in L]}
              for L, g in zip(Lqs, mats, strict=True)]
    return {"basis": cert.basis.to_dict(), "fixed_factor": [[str(x) for x in f] for f, _ in loops],
            "c": str(cq), "gram": [[str(x) for x in r] for r in Gq], "rows": rows, "schur_cohn": schur}
