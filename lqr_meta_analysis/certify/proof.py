"""Exact proofs of the verdicts on Assumption 1.1 (a common stabilizer), in rational arithmetic.

The systems' float64 entries are exact dyadic rationals, so "K stabilizes every system" and "no
K does" are statements about rationals that can be settled exactly. This module turns the
floating-point evidence of :func:`~.stabilizer.certify_common_stabilizer` into the claim part of
an ``lqr-meta/certificate`` (docs/certificate-schema.md) and proves it with the independent
checker :mod:`lqr_meta_analysis.certify.standalone` — so "proved" here means exactly that the standalone
checker accepts the certificate.

* **Stabilizer** (:func:`prove_common_stabilizer`): ``K`` and each ``P_i`` are rounded to a short
  dyadic form (``bits`` significant bits relative to the largest entry; ``P_i`` rounded on its
  upper triangle and mirrored, so exactly symmetric) and ``gamma`` is rounded *up*; then
  ``P_i > 0``, ``P_i - A_Ki^T P_i A_Ki > 0`` (strict: with ``P_i > 0`` it gives ``rho(A_Ki) < 1``)
  and ``gamma^2 P_i - A_Ki^T P_i A_Ki >= 0`` (non-strict suffices for ``rho(A_Ki) <= gamma``) are
  decided exactly. A short form keeps the integers small; when an inequality fails the next,
  longer form is tried, and finally the float values themselves.
* **Exact witness** (:func:`prove_schur_stabilizer`): an exact rational ``K`` (e.g. an interior
  point of an exact LP, :func:`~._lp.solve_strict_exact`) with no Lyapunov matrices: the
  characteristic polynomial of every ``A_i - B_i K`` passes the exact Schur-Cohn recursion. This
  proves witnesses so close to the boundary that ``P_i`` is too ill-conditioned for the
  floating-point re-check (a common stabilizing set thinner than the LP tolerances).
* **Motzkin refutations** (:func:`identify_rows`, :func:`motzkin_rows`): the LP's rows are named
  by family (``slab``, ``jury2``, ``trace``, ``jury_det``, ``coeff_hull``), so the checker
  recomputes each from the data; the rows of the lifted ``coeff_hull`` LP (``k >= 2``, in
  monomials of ``vec(K)``) are matched as polynomials in ``vec(K)``.
* **PBH refutations** (:func:`prove_uncontrollable_mode`): the controllable subspace
  ``span[B, AB, ..., A^(d-1) B]`` is computed exactly; if it is proper, a basis ``W`` of its
  left annihilator satisfies ``W B = 0`` and ``W A = X W``, and the refutation is exact when ``X``
  is not Schur stable. Data that are only nearly uncontrollable give no exact refutation
  (the PBH verdict is then labelled numerical).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from numpy.typing import ArrayLike

from ..systems import as_system_set
from . import standalone as certcheck
from ._rational import frac_matrix, nullspace

__all__ = [
    "ExactProof",
    "starting_bits",
    "PROOF_BUDGET",
    "prove_common_stabilizer",
    "prove_schur_stabilizer",
    "ExactPBH",
    "prove_uncontrollable_mode",
    "identify_rows",
    "motzkin_rows",
    "dyadic",
    "symmetric_dyadic",
    "exact_systems",
    "fraction_str",
]

#: Extra significant bits tried after a failed attempt (then the float values themselves).
MORE_BITS = 12
#: Default wall-clock cap of one exact proof: none (``inf`` seconds). Its work is bounded by the
#: precisions tried (at most :func:`starting_bits`, ``+ MORE_BITS`` and the float values), so
#: "proved" does not depend on the machine; a cap only when the caller gives one.
PROOF_BUDGET = math.inf

FracMatrix = tuple[tuple[Fraction, ...], ...]


def fraction_str(x: Fraction) -> str:
    """``"p/q"`` (or ``"p"``), the certificate's exact number format."""
    return str(x)


def _strs(M: Sequence[Sequence[Fraction]]) -> list[list[str]]:
    return [[fraction_str(x) for x in r] for r in M]


def dyadic(M: ArrayLike, bits: int | None) -> FracMatrix:
    """Entries of ``M`` rounded to multiples of ``2^(e - bits)``, ``2^e > max |M_ij|``.

    ``bits=None`` keeps the float values exactly.
    """
    M = np.atleast_2d(np.asarray(M, dtype=np.float64))
    if bits is None:
        return tuple(tuple(Fraction(float(x)) for x in r) for r in M)
    top = float(np.max(np.abs(M))) if M.size else 0.0
    e = math.frexp(top)[1] if top > 0 else 0
    scale = Fraction(2) ** (bits - e)
    return tuple(tuple(Fraction(round(Fraction(float(x)) * scale)) / scale for x in r) for r in M)


def starting_bits(systems, K: ArrayLike, P: Sequence[ArrayLike], gamma: float | None) -> int:
    """Significant bits at which rounding ``K`` and ``P_i`` is expected to keep the inequalities.

    Rounding to ``b`` bits perturbs ``P_i`` by at most ``d 2^-b ||P_i||_max`` and ``A_Ki`` by
    ``||B_i|| sqrt(kd) 2^-b ||K||_max`` (spectral norms), hence ``gamma^2 P_i - A_Ki^T P_i A_Ki``
    by at most ``2^-b c_i`` with ``c_i = d ||P_i|| (gamma^2 + ||A_Ki||^2) + 2 ||A_Ki|| ||P_i||
    ||B_i|| sqrt(kd) ||K||``; ``b`` is chosen with ``2^-b c_i`` 16 times below the smallest
    eigenvalue of ``P_i`` and of the decay matrix (floating-point estimates: a wrong guess only
    costs one more attempt).
    """
    S = as_system_set(systems)
    K = np.asarray(K, dtype=np.float64)
    g2 = 1.0 if gamma is None else float(gamma) ** 2
    need = 16.0
    for s, Pi in zip(S, P, strict=True):
        Pi = np.asarray(Pi, dtype=np.float64)
        A_K = s.A - s.B @ K
        lam = min(np.linalg.eigvalsh(Pi)[0], np.linalg.eigvalsh(g2 * Pi - A_K.T @ Pi @ A_K)[0])
        nP, nA = np.linalg.norm(Pi, 2), np.linalg.norm(A_K, 2)
        c = S.d * nP * (g2 + nA**2) + 2 * nA * nP * np.linalg.norm(s.B, 2) * np.sqrt(K.size) * np.abs(K).max()
        if not lam > 0:
            return 53
        need = max(need, math.log2(16 * c / lam))
    return min(math.ceil(need), 53)


def symmetric_dyadic(P: ArrayLike, bits: int | None) -> FracMatrix:
    """:func:`dyadic` of the upper triangle of ``P``, mirrored: an exactly symmetric rounding."""
    U = dyadic(np.triu(np.asarray(P, dtype=np.float64)), bits)
    return tuple(tuple(U[min(r, c)][max(r, c)] for c in range(len(U))) for r in range(len(U)))


def _round_up(gamma: float, bits: int | None) -> Fraction:
    g = Fraction(float(gamma))
    if bits is None:
        return g
    scale = 2 ** (bits - math.frexp(float(gamma))[1])
    return Fraction(math.ceil(g * scale), scale)


@dataclass(frozen=True)
class ExactProof:
    """Outcome of an exact proof attempt.

    Attributes
    ----------
    proved : bool
    reason : str
        What was proved, or which inequality failed for which system, or that the time budget
        was used up.
    K, P, gamma
        The rounded gain, Lyapunov matrices and contraction factor of the last attempt (exact
        rationals), or None (``P`` and ``gamma`` are None for :func:`prove_schur_stabilizer`).
    bits : int or None
        Significant bits of the last attempt (None: the float values).
    seconds : float
    attempts : tuple of (bits, outcome, seconds)
    stopped_by : str
        ``"done"`` (every attempt needed was made) or ``"time_limit"`` (the caller's time
        budget ended it).
    """

    proved: bool
    reason: str
    K: FracMatrix | None = None
    P: tuple[FracMatrix, ...] | None = None
    gamma: Fraction | None = None
    bits: int | None = None
    seconds: float = 0.0
    attempts: tuple[tuple[int | None, str, float], ...] = field(default=())
    stopped_by: str = "done"

    def stabilizer_block(self) -> dict:
        """The ``stabilizer`` object of the certificate (``kind`` ``"schur_cohn"`` without ``P``)."""
        assert self.K is not None
        if self.P is None:
            return {"kind": "schur_cohn", "K": _strs(self.K)}
        return {
            "K": _strs(self.K),
            "P": [_strs(P) for P in self.P],
            "gamma": None if self.gamma is None else fraction_str(self.gamma),
        }


def exact_systems(systems) -> list[tuple[certcheck.Matrix, certcheck.Matrix]]:
    """``(A_i, B_i)`` as exact rationals."""
    return [(frac_matrix(s.A), frac_matrix(s.B)) for s in as_system_set(systems)]


def prove_common_stabilizer(
    systems,
    K: ArrayLike,
    P: Sequence[ArrayLike],
    gamma: float | None = None,
    *,
    bits: Sequence[int | None] | None = None,
    time_budget: float = PROOF_BUDGET,
) -> ExactProof:
    """Prove exactly that ``K`` stabilizes every system, with the Lyapunov matrices ``P``.

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    K : array_like, shape (k, d)
    P : sequence of array_like, shape (d, d)
        One (numerically) symmetric ``P_i`` per system, e.g. the scaled Stein solutions of
        :func:`~.stabilizer.certified_decay_rate`.
    gamma : float, optional
        Claimed common contraction factor: also prove ``gamma^2 P_i - A_Ki^T P_i A_Ki >= 0``.
    bits : sequence of int or None, optional
        Precisions tried in order; default :func:`starting_bits`, then :data:`MORE_BITS` more,
        then the float values (None).
    time_budget : float
        Wall-clock cap in seconds (default :data:`PROOF_BUDGET`: none); checked before each
        system (one system's exact test is not interrupted).

    Returns
    -------
    ExactProof
    """
    t0 = time.perf_counter()
    data = exact_systems(systems)
    names = [s.label for s in as_system_set(systems)]
    attempts: list[tuple[int | None, str, float]] = []
    last: dict = {}
    if bits is None:
        b0 = starting_bits(systems, K, P, gamma)
        bits = [b for b in (b0, b0 + MORE_BITS) if b < 53] + [None]
    for b in bits:
        t = time.perf_counter()
        Kq = dyadic(K, b)
        Pq = tuple(symmetric_dyadic(Pi, b) for Pi in P)
        gq = None if gamma is None else _round_up(gamma, b)
        last = {"K": Kq, "P": Pq, "gamma": gq, "bits": b}
        failure = None
        for i, ((A, B), Pi) in enumerate(zip(data, Pq, strict=True)):
            if time.perf_counter() - t0 > time_budget:
                reason = f"time budget of {time_budget:g} s used up (at system {names[i]!r}, {b or 53} bits)"
                attempts.append((b, reason, time.perf_counter() - t))
                return ExactProof(False, reason, seconds=time.perf_counter() - t0,
                                  attempts=tuple(attempts), stopped_by="time_limit", **last)
            fails = certcheck.lyapunov_failure(A, B, [list(r) for r in Kq], [list(r) for r in Pi], gq)
            if fails:
                failure = f"system {names[i]!r}: {fails} fails"
                break
        attempts.append((b, failure or "proved", time.perf_counter() - t))
        if failure is None:
            what = f"P_i > 0 and P_i - A_Ki^T P_i A_Ki > 0 for all {len(data)} systems"
            if gq is not None:
                what += f", and gamma^2 P_i - A_Ki^T P_i A_Ki >= 0 with gamma = {gq} ~ {float(gq):.6g}"
            reason = f"proved in exact rational arithmetic ({b or 53}-bit K and P_i): {what}"
            return ExactProof(True, reason, seconds=time.perf_counter() - t0, attempts=tuple(attempts),
                              **last)
    tried = ", ".join(f"{a[0] or 53} bits: {a[1]}" for a in attempts)
    return ExactProof(False, f"not proved at any precision ({tried})", seconds=time.perf_counter() - t0,
                      attempts=tuple(attempts), **last)


def prove_schur_stabilizer(systems, K: Sequence[Sequence[Fraction]]) -> ExactProof:
    """Prove exactly that the rational gain ``K`` stabilizes every system: the characteristic
    polynomial of each ``A_i - B_i K`` passes the Schur-Cohn recursion
    (:func:`certcheck.schur_failure`); no Lyapunov matrices, no rounding of ``K``.

    Returns
    -------
    ExactProof
        With ``P`` and ``gamma`` None (its :meth:`~ExactProof.stabilizer_block` has kind
        ``"schur_cohn"``).
    """
    t0 = time.perf_counter()
    Kq: FracMatrix = tuple(tuple(Fraction(x) for x in r) for r in K)
    names = [s.label for s in as_system_set(systems)]
    for i, (A, B) in enumerate(exact_systems(systems)):
        fails = certcheck.schur_failure(A, B, [list(r) for r in Kq])
        if fails:
            reason = f"system {names[i]!r}: {fails} fails"
            return ExactProof(False, reason, K=Kq, seconds=time.perf_counter() - t0,
                              attempts=((None, reason, time.perf_counter() - t0),))
    reason = (f"proved in exact rational arithmetic (exact rational K): every root of det(zI - A_i + B_i K) "
              f"lies in |z| < 1 for all {len(names)} systems (Schur-Cohn recursion)")
    return ExactProof(True, reason, K=Kq, seconds=time.perf_counter() - t0,
                      attempts=((None, "proved", time.perf_counter() - t0),))


#: Row families tried, in order, when naming the rows of an LP refutation (certcheck.rows_of).
FAMILIES = ("slab", "jury2", "trace", "jury_det", "coeff_hull")


def identify_rows(
    systems,
    G_rows: Sequence[Sequence[Fraction]],
    c: Sequence[Fraction],
    variables: Sequence[tuple[int, ...]] | None = None,
) -> list[tuple[str, int, str]]:
    """``(family, system, row)`` of each strict row ``G_j @ X < c_j`` of an LP refutation.

    ``X`` are monomials of ``vec(K)`` (``variables``, tuples of ``vec`` indices; default
    ``vec(K)`` itself), e.g. the lifted monomials of the ``coeff_hull`` LP for ``k >= 2``. Each row,
    as the polynomial ``c_j - G_j @ X`` in ``vec(K)``, is matched *by value* against the rows that
    :func:`certcheck.row_polynomials` computes from the data for every family that applies at
    ``(d, k)``, so the names do not depend on how the LP was assembled.

    Raises
    ------
    ValueError
        If a row is none of them.
    """
    S = as_system_set(systems)
    data = exact_systems(S)
    if variables is None:
        variables = [(v,) for v in range(S.d * S.k)]
    table: dict[frozenset, tuple[str, int, str]] = {}
    out: list[tuple[str, int, str]] = []
    pending = list(FAMILIES)
    for j, (G, cj) in enumerate(zip(G_rows, c, strict=True)):
        key = frozenset([((), cj), *((m, -g) for m, g in zip(variables, G, strict=True))]) - {
            (m, 0) for m in [(), *variables]}
        while key not in table and pending:
            fam = pending.pop(0)
            for i, (A, B) in enumerate(data):
                try:
                    rows = certcheck.row_polynomials(fam, A, B)
                except certcheck.Malformed:  # the family does not apply at this (d, k)
                    break
                for name, f in rows.items():
                    table.setdefault(frozenset(f.items()), (fam, i, name))
        if key not in table:
            raise ValueError(f"row {j} of the refutation is none of the families {FAMILIES}")
        out.append(table[key])
    return out


def motzkin_rows(systems, row_ids: Sequence[tuple[str, int, str]], multipliers: Sequence[str]) -> list[dict]:
    """The certificate's ``rows``: family, system, row name, multiplier, and (for display only)
    the row recomputed exactly by :func:`certcheck.row_polynomials`: ``G @ vec(K) < c`` for an
    affine row, else the polynomial ``f`` of ``f(K) > 0`` as ``[[vec indices], coefficient]`` terms."""
    data = exact_systems(systems)
    n = len(data[0][0]) * len(data[0][1][0])
    cache: dict = {}
    rows = []
    for (fam, i, row), y in zip(row_ids, multipliers, strict=True):
        if (fam, i) not in cache:
            cache[fam, i] = certcheck.row_polynomials(fam, *data[i])
        f = cache[fam, i][row]
        entry = {"family": fam, "system": i, "row": row, "multiplier": str(Fraction(y))}
        if all(len(m) <= 1 for m in f):
            entry["G"] = [fraction_str(-f.get((v,), Fraction(0))) for v in range(n)]
            entry["c"] = fraction_str(f.get((), Fraction(0)))
        else:
            terms = sorted(f.items(), key=lambda t: (len(t[0]), t[0]))
            entry["f"] = [[list(m), fraction_str(v)] for m, v in terms]
        rows.append(entry)
    return rows


def _independent(basis: list[list[Fraction]], v: list[Fraction]) -> list[Fraction] | None:
    """``v`` reduced against an echelon ``basis`` (pivot = first nonzero), or None if it lies in the span."""
    v = v[:]
    for b in basis:
        p = next(j for j, x in enumerate(b) if x != 0)
        if v[p] != 0:
            f = v[p] / b[p]
            v = [x - f * y for x, y in zip(v, b, strict=True)]
    return v if any(x != 0 for x in v) else None


@dataclass(frozen=True)
class ExactPBH:
    """Exact PBH test of one system (:func:`prove_uncontrollable_mode`).

    Attributes
    ----------
    status : str
        ``"proved"``: an uncontrollable mode with ``|lambda| >= 1`` exists exactly (``block`` is
        the certificate's ``refutation`` object); ``"controllable"``: ``(A, B)`` is controllable in
        exact arithmetic (a numerically uncontrollable mode is an artifact of rounding or of a
        tiny ``B``; no exact refutation); ``"stable"``: the exactly uncontrollable modes all have
        ``|lambda| < 1``, so PBH does not refute.
    reason : str
    block : dict or None
    """

    status: str
    reason: str
    block: dict | None = None


def prove_uncontrollable_mode(system, index: int) -> ExactPBH:
    """Exact PBH refutation of one system (the ``index``-th of its set).

    The controllable subspace is grown exactly from the columns of ``B`` by multiplying with
    ``A`` (Krylov); ``W`` spans its left annihilator. The refutation block is returned only if
    the checker accepts it (``X`` with ``W A = X W`` is not Schur stable).
    """
    A, B = frac_matrix(system.A), frac_matrix(system.B)
    d, k = len(A), len(B[0])
    basis: list[list[Fraction]] = []
    frontier = [[B[r][c] for r in range(d)] for c in range(k)]
    while frontier:
        new = []
        for v in frontier:
            w = _independent(basis, v)
            if w is not None:
                # keep the basis in echelon form: the pivot of w is not a pivot of earlier vectors
                basis.append(w)
                new.append(v)
        frontier = [[sum((A[r][c] * v[c] for c in range(d)), Fraction(0)) for r in range(d)] for v in new]
    who = f"system {index} ({system.label!r})"
    if len(basis) == d:
        return ExactPBH("controllable", f"{who}: (A, B) is controllable in exact rational arithmetic, "
                        "so the uncontrollable mode found in floating point is numerical only")
    W = [_integer_row(w) for w in nullspace(basis, d)]  # rows w with w . c = 0 for every controllable c
    block = {"kind": "uncontrollable_mode", "system": 0, "W": _strs(W)}
    try:
        msg = certcheck.check_uncontrollable(block, d, k, [system.label], [(A, B)])
    except certcheck.NotProved as exc:
        return ExactPBH("stable", str(exc).replace("system 0 ", f"system {index} "))
    return ExactPBH("proved", msg.replace("system 0 ", f"system {index} "), {**block, "system": index})


def _integer_row(w: list[Fraction]) -> list[Fraction]:
    D = math.lcm(*(x.denominator for x in w))
    ints = [int(x * D) for x in w]
    g = math.gcd(*ints) or 1
    return [Fraction(x // g) for x in ints]
