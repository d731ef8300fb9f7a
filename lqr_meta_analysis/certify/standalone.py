#!/usr/bin/env python3
"""Independent checker of ``lqr-meta/certificate`` v1 files (docs/certificate-schema.md).

Usage: ``python standalone.py CERT.json`` (exit 0: the certificate proves its claim; 1: it does
not, with one line saying why; 65: malformed file; 66: unreadable file).

This file is the whole trusted base: it imports only the standard library (and python-flint,
if installed, for faster exact integer matrix products) and nothing else of ``lqr_meta_analysis``,
so it can be copied and run on its own. Every number is an exact rational (the systems' float64
entries are exact dyadic rationals), so every test below is exact.

Claims and what is checked, for systems ``x+ = A_i x + B_i u`` and gains ``u = -K x``:

``common_stabilizer``
    ``K`` and per-system ``P_i = P_i^T`` with ``P_i > 0`` and ``P_i - A_Ki^T P_i A_Ki > 0``
    (``A_Ki = A_i - B_i K``), hence ``rho(A_Ki) < 1`` for every ``i`` (discrete Lyapunov
    theorem); with ``gamma`` also ``gamma^2 P_i - A_Ki^T P_i A_Ki >= 0``, hence
    ``rho(A_Ki) <= gamma``. Definiteness is decided by fraction-free symmetric elimination.
    Or (``kind = "schur_cohn"``, for a witness too close to the boundary for a Lyapunov matrix of
    short entries): ``K`` alone, and the characteristic polynomial ``det(zI - A_Ki)`` of every
    closed loop (Faddeev-LeVerrier) passes the Schur-Cohn recursion, hence ``rho(A_Ki) < 1``.
``robust_stabilizer`` by ``ellipsoid`` (a certificate from data)
    The systems are model centers ``Th_i = [A_i, B_i]``; ``models`` gives each a metric ``W_i``
    and a size ``C_i`` (float64 data, hashed like the systems): the models consistent with task
    ``i``'s data are the ``[A, B]`` with ``([A, B] - Th_i) W_i ([A, B] - Th_i)^T <= C_i``. With
    ``K``, ``Y_i = Y_i^T`` and ``mu_i >= 0``, the matrix
    ``[[Y_i - mu_i C_i, Th_i W_K, 0], [W_K^T Th_i^T, Y_i, W_K^T], [0, W_K, mu_i W_i]]``
    (``W_K = [Y_i; -K Y_i]``) is shown positive definite; by Petersen's lemma
    ``Y_i - A_K Y_i A_K^T > 0`` then holds for every model of the set (``A_K = A - B K``), so
    ``K`` stabilizes all of them. The probability that the true systems lie in the sets is the
    writer's statement (``confidence``), not checked here.
``no_common_stabilizer`` by ``motzkin``
    Strict rows ``f_j(K) > 0``, each *recomputed here from the systems data* for its named
    family, that every stabilizing ``K`` satisfies, and multipliers ``y_j >= 0``, not all 0, such
    that ``sum_j y_j f_j`` is identically a constant ``<= 0`` as a polynomial in ``vec(K)``: at a
    stabilizer it would be ``> 0``. For affine rows ``f_j = c_j - G_j vec(K)`` this is
    ``sum_j y_j G_j = 0``, ``sum_j y_j c_j <= 0``; ``coeff_hull`` rows have degree ``<= k``.
``no_common_stabilizer`` by ``moment`` (a Positivstellensatz identity)
    In ``z = (vec K, minors of K of sizes 2..k)``, ``k <= 3``: a Gram matrix ``Z_0 >= 0``,
    multipliers ``y >= 0`` of rows recomputed here (the Fam-Meditch ``lambda_j`` of a system,
    products of two of them, and for a piece of a branch tree the rows ``side (z_v - at) >= 0`` of
    the half-spaces on its path and their products with ``lambda_j``), and
    ``f_i >= 0``, ``L_i`` weighting the Schur-Cohn matrix ``H_i(K)`` of each closed-loop
    polynomial (positive definite at a stabilizer) with ``f_i L_i L_i^T``, such that
    ``(1,z) Z_0 (1,z)^T + sum y f(K) + sum_i f_i <L_i L_i^T, H_i(K)> = c < 0`` identically in
    ``vec(K)``: at a stabilizer the left side is ``>= 0``. The pieces are the leaves of a complete
    binary tree (each internal node split into the two sides of one hyperplane ``z_v = at``), so
    they cover every ``z``; one piece with no half-space is the tree of depth 0.
``no_common_stabilizer`` by ``shor`` (the scaled Shor relaxation, ``k = 1``)
    The identity of ``moment`` in ``u``, ``vec(K) = x0 + s u`` on the ``active`` entries (the pivot
    columns, recomputed here, of the closed-loop coefficients' dependence on ``vec(K)``: every
    spectrum is reached with the other entries at ``x0``), ``s, sigma > 0``. Per system a monic
    ``f_i`` that divides ``det(zI - A_i + B_i K)`` for every ``K`` (exact division here) leaves
    ``g_i``, Schur at a stabilizer; its Fam-Meditch ``lambda_j > 0``, the rows ``sigma_i^j
    lambda_j`` (and products) too, and ``g_sigma = sum_j sigma^j lambda_j (z-1)^j (z+1)^(m-j)``
    is Schur (its Cayley roots are ``g_i``'s divided by ``sigma``), so ``H(g_sigma) > 0`` weighted
    by ``factor T_i L L^T T_i^T``. The Gram matrix must be positive definite.
``no_common_stabilizer`` by ``uncontrollable_mode``
    Rows ``W`` (full row rank) of system ``i`` with ``W B_i = 0`` and ``W A_i = X W``: then
    ``W (A_i - B_i K) = X W`` for every ``K``, so every eigenvalue of ``X`` is one of
    ``A_i - B_i K``; ``X`` is shown not Schur stable (an eigenvalue with ``|lambda| >= 1``) by the
    exact Schur-Cohn recursion on its characteristic polynomial.
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable
from fractions import Fraction
from itertools import combinations, permutations
from math import gcd, lcm

try:  # optional: exact integer matrix products in C
    import flint
except ImportError:  # pragma: no cover - exercised by the pure-Python test
    flint = None  # type: ignore[assignment]

FORMAT, VERSION = "lqr-meta/certificate", 1
EXIT_PROVED, EXIT_NOT_PROVED, EXIT_MALFORMED, EXIT_UNREADABLE = 0, 1, 65, 66
FAMILY_ROWS = {
    "slab": ("a-bK>-1", "a-bK<1"),
    "trace": ("tr>-d", "tr<d"),
    "jury2": ("det<1", "det>-1", "p(1)>0", "p(-1)>0"),
    "jury_det": ("det<1", "det>-1", "p(1)>0", "p(-1)>0"),
}

Matrix = list[list[Fraction]]


class Malformed(ValueError):
    """The file is not a well-formed certificate (exit 65)."""


class NotProved(Exception):
    """The certificate is well formed but does not prove its claim (exit 1)."""


# ---------------------------------------------------------------- parsing


def number(v: object, where: str) -> Fraction:
    """An exact number: a float hex string (``float.hex``), ``"p/q"``, ``"p"`` or a JSON integer."""
    if isinstance(v, int) and not isinstance(v, bool):
        return Fraction(v)
    if isinstance(v, str):
        try:
            if "x" in v.lower():
                x = float.fromhex(v)
                if x != x or x in (float("inf"), float("-inf")):
                    raise ValueError
                return Fraction(x)
            return Fraction(v)
        except (ValueError, ZeroDivisionError, OverflowError):
            pass
    raise Malformed(f"{where}: expected an exact number (hex float or 'p/q' string), got {v!r}")


def matrix(v: object, rows: int, cols: int, where: str) -> Matrix:
    if not (isinstance(v, list) and len(v) == rows
            and all(isinstance(r, list) and len(r) == cols for r in v)):
        raise Malformed(f"{where}: expected a {rows} x {cols} matrix (list of rows)")
    return [[number(x, f"{where}[{i}][{j}]") for j, x in enumerate(r)] for i, r in enumerate(v)]


def field(obj: object, key: str, where: str) -> object:
    if not isinstance(obj, dict) or key not in obj:
        raise Malformed(f"{where}: missing key {key!r}")
    return obj[key]


def systems_sha256(d: int, k: int, systems: list[tuple[Matrix, Matrix]]) -> str:
    """sha256 of the canonical serialization of the ``(A_i, B_i)`` data (docs/certificate-schema.md)."""

    def hexes(M: Matrix) -> list[list[str]]:
        return [[float(x).hex() for x in r] for r in M]

    canon = {"d": d, "k": k, "systems": [{"A": hexes(A), "B": hexes(B)} for A, B in systems]}
    text = json.dumps(canon, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def read_systems(cert: dict) -> tuple[int, int, list[str], list[tuple[Matrix, Matrix]]]:
    block = field(cert, "systems", "certificate")
    d, k = field(block, "d", "systems"), field(block, "k", "systems")
    items = field(block, "items", "systems")
    if not (isinstance(d, int) and isinstance(k, int) and d >= 1 and k >= 1
            and isinstance(items, list) and items):
        raise Malformed("systems: expected integers d, k >= 1 and a nonempty list 'items'")
    names, data = [], []
    for i, s in enumerate(items):
        names.append(str(field(s, "name", f"systems.items[{i}]")))
        A = matrix(field(s, "A", f"systems.items[{i}]"), d, d, f"systems.items[{i}].A")
        B = matrix(field(s, "B", f"systems.items[{i}]"), d, k, f"systems.items[{i}].B")
        try:
            exact = all(Fraction(float(x)) == x for M in (A, B) for r in M for x in r)
        except OverflowError:
            exact = False
        if not exact:
            raise Malformed(f"systems.items[{i}]: entries must be float64 numbers (hex floats)")
        data.append((A, B))
    sha = systems_sha256(d, k, data)
    if field(block, "sha256", "systems") != sha:
        raise NotProved(f"the systems data do not match their sha256 (the data hash to {sha})")
    return d, k, names, data


# ---------------------------------------------------------------- exact linear algebra


def integer_matrix(M: Matrix) -> tuple[list[list[int]], int]:
    """``(N, D)`` with integers ``N`` and ``D > 0`` such that ``M = N / D``."""
    D = lcm(1, *(x.denominator for r in M for x in r))
    return [[x.numerator * (D // x.denominator) for x in r] for r in M], D


def imatmul(X: list[list[int]], Y: list[list[int]]) -> list[list[int]]:
    if flint is not None:
        return [[int(v) for v in r] for r in (flint.fmpz_mat(X) * flint.fmpz_mat(Y)).tolist()]
    Yt = list(zip(*Y, strict=True))
    return [[sum(a * b for a, b in zip(r, c, strict=True)) for c in Yt] for r in X]


def transpose(X: list[list[int]]) -> list[list[int]]:
    return [list(c) for c in zip(*X, strict=True)]


def lincomb(a: int, X: list[list[int]], b: int, Y: list[list[int]]) -> list[list[int]]:
    """``a X - b Y``."""
    return [[a * x - b * y for x, y in zip(r, s, strict=True)] for r, s in zip(X, Y, strict=True)]


def definiteness(M: list[list[int]]) -> str:
    """``"pd"``, ``"psd"`` (singular) or ``"no"`` for a symmetric integer matrix, exactly.

    Fraction-free (Bareiss) elimination with symmetric pivoting on a positive diagonal entry.
    After pivots on the index set ``S``, entry ``(i, j)`` equals ``det M[S+i, S+j]`` and the
    previous pivot is ``det M[S] > 0``, so the remaining block is a positive multiple of the
    Schur complement: ``M`` is PSD iff each step finds a positive diagonal entry, or the whole
    remaining block is zero; PD iff every step finds one.
    """
    g = gcd(*(x for r in M for x in r)) or 1  # a positive scaling does not change definiteness
    a = [[x // g for x in r] for r in M]
    rest, prev = list(range(len(a))), 1
    while rest:
        p = next((i for i in rest if a[i][i] > 0), None)
        if p is None:
            zero = all(a[i][j] == 0 for i in rest for j in rest)
            return "psd" if zero else "no"
        rest.remove(p)
        piv, ap = a[p][p], a[p]
        for i in rest:
            ai, api = a[i], ap[i]
            for j in rest:
                if j >= i:
                    ai[j] = (piv * ai[j] - api * ap[j]) // prev
                    a[j][i] = ai[j]
        prev = piv
    return "pd"


def charpoly_affine(A: Matrix, b: list[Fraction]) -> tuple[list[Fraction], Matrix]:
    """``(p0, P1)`` with ``det(zI - A + b K) = sum_j (p0[j] + P1[j] @ K) z^(d-j)`` for 1 x d ``K``.

    ``det(zI - A + bK) = det(zI - A) + K adj(zI - A) b`` (matrix determinant lemma), and by
    Faddeev-LeVerrier ``adj(zI - A) = sum_j z^(d-1-j) N_j`` with ``N_0 = I``,
    ``p0[j] = -tr(A N_(j-1)) / j``, ``N_j = A N_(j-1) + p0[j] I``. Computed on ``A = N_A / D``
    in integers: ``p0[j](A) = p0[j](N_A) / D^j``.
    """
    d = len(A)
    NA, D = integer_matrix(A)
    N = [[int(i == j) for j in range(d)] for i in range(d)]
    p0, P1 = [Fraction(1)], [[Fraction(0)] * d]
    for j in range(1, d + 1):
        Nb = [sum(N[r][c] * b[c] for c in range(d)) for r in range(d)]  # N_(j-1) b
        P1.append([v / D ** (j - 1) for v in Nb])
        AN = imatmul(NA, N)
        tr = sum(AN[i][i] for i in range(d))
        if tr % j:
            raise ArithmeticError("Faddeev-LeVerrier: inexact division")  # impossible for integers
        a_j = -tr // j
        p0.append(Fraction(a_j, D**j))
        N = [[AN[r][c] + (a_j if r == c else 0) for c in range(d)] for r in range(d)]
    return p0, P1


def solve(M: Matrix, rhs: Matrix) -> Matrix:
    """``M^-1 rhs`` for square invertible ``M`` (Gauss-Jordan in fractions)."""
    n = len(M)
    a = [M[i][:] + rhs[i][:] for i in range(n)]
    for c in range(n):
        p = next(i for i in range(c, n) if a[i][c] != 0)
        a[c], a[p] = a[p], a[c]
        a[c] = [x / a[c][c] for x in a[c]]
        for i in range(n):
            if i != c and a[i][c] != 0:
                f = a[i][c]
                a[i] = [x - f * y for x, y in zip(a[i], a[c], strict=True)]
    return [r[n:] for r in a]


def poly_mul(p: list[int], q: list[int]) -> list[int]:
    out = [0] * (len(p) + len(q) - 1)
    for i, x in enumerate(p):
        for j, y in enumerate(q):
            out[i + j] += x * y
    return out


def schur_stable(p: list[Fraction]) -> bool:
    """All roots of the polynomial with coefficients ``p`` (highest power first) lie in the open
    unit disk (Schur-Cohn recursion)."""
    p = p[:]
    while len(p) > 1:
        lead, const = p[0], p[-1]
        if abs(const) >= abs(lead):  # |product of roots| >= 1
            return False
        p = [lead * x - const * y for x, y in zip(p, reversed(p), strict=True)][:-1]  # (p_m p - p_0 p*) / z
    return True


# ---------------------------------------------------------------- the claims


def lyapunov_failure(A: Matrix, B: Matrix, K: Matrix, P: Matrix, gamma: Fraction | None) -> str | None:
    """None if ``P > 0``, ``P - A_K^T P A_K > 0`` (and ``gamma^2 P - A_K^T P A_K >= 0``) hold
    exactly for ``A_K = A - B K``; otherwise the inequality that fails.

    With ``gamma < 1`` the middle inequality follows from the other two,
    ``P - A_K^T P A_K = (1 - gamma^2) P + (gamma^2 P - A_K^T P A_K) > 0``, and is not re-tested.
    """
    d = len(A)
    if any(P[r][c] != P[c][r] for r in range(d) for c in range(r)):
        return "P_i = P_i^T"
    NA, DA = integer_matrix(A)
    NB, DB = integer_matrix(B)
    NK, DK = integer_matrix(K)
    BK = imatmul(NB, NK)
    N = [[NA[r][c] * DB * DK - DA * BK[r][c] for c in range(d)] for r in range(d)]  # A_K = N / D
    D = DA * DB * DK
    g = gcd(D, *(x for r in N for x in r))
    N, D = [[x // g for x in r] for r in N], D // g
    NP, _ = integer_matrix(P)  # P = NP / DP: every matrix below is scaled by DP D^2 > 0
    if definiteness(NP) != "pd":
        return "P_i > 0"
    T = imatmul(transpose(N), imatmul(NP, N))
    if gamma is not None:
        if definiteness(lincomb(gamma.numerator**2 * D * D, NP, gamma.denominator**2, T)) == "no":
            return "gamma^2 P_i - A_Ki^T P_i A_Ki >= 0"
        if gamma < 1:
            return None
    if definiteness(lincomb(D * D, NP, 1, T)) != "pd":
        return "P_i - A_Ki^T P_i A_Ki > 0"
    return None


def ellipsoid_failure(Th: Matrix, W: Matrix, C: Matrix, K: Matrix, Y: Matrix, mu: Fraction) -> str | None:
    """None if the robust LMI ``M > 0`` holds exactly, else the condition that fails, where

    ``M = [[Y - mu C, Th W_K, 0], [W_K^T Th^T, Y, W_K^T], [0, W_K, mu W]]``, ``W_K = [Y; -K Y]``
    (``Th`` is ``d x n``, ``W`` ``n x n``, ``C`` ``d x d``, ``K`` ``k x d``, ``Y`` ``d x d``). With
    ``Y = Y^T`` and ``mu >= 0`` it means (Petersen's lemma, docs/certificate-schema.md) that
    ``Y - A_K Y A_K^T > 0`` for every ``[A, B]`` with ``([A, B] - Th) W ([A, B] - Th)^T <= C``,
    ``A_K = A - B K``: ``P = Y^-1`` proves ``rho(A_K) < 1`` for all of them.
    """
    d = len(Y)
    if any(Y[r][c] != Y[c][r] for r in range(d) for c in range(r)):
        return "Y_i = Y_i^T"
    if mu < 0:
        return "mu_i >= 0"
    n = len(W)
    KY = [[sum((K[r][j] * Y[j][c] for j in range(d)), Fraction(0)) for c in range(d)] for r in range(len(K))]
    WK = [list(r) for r in Y] + [[-x for x in r] for r in KY]  # n x d
    TW = [[sum((Th[r][j] * WK[j][c] for j in range(n)), Fraction(0)) for c in range(d)] for r in range(d)]
    size = 2 * d + n
    M = [[Fraction(0)] * size for _ in range(size)]
    for r in range(d):
        for c in range(d):
            M[r][c] = Y[r][c] - mu * C[r][c]
            M[r][d + c] = M[d + c][r] = TW[r][c]
            M[d + r][d + c] = Y[r][c]
    for r in range(n):
        for c in range(d):
            M[2 * d + r][d + c] = M[d + c][2 * d + r] = WK[r][c]
        for c in range(n):
            M[2 * d + r][2 * d + c] = mu * W[r][c]
    if any(M[r][c] != M[c][r] for r in range(size) for c in range(r)):
        return "W and C symmetric"
    N, _ = integer_matrix(M)
    if definiteness(N) != "pd":
        return "[[Y_i - mu_i C_i, Th_i W_K, 0], [W_K^T Th_i^T, Y_i, W_K^T], [0, W_K, mu_i W_i]] > 0"
    return None


def schur_failure(A: Matrix, B: Matrix, K: Matrix) -> str | None:
    """None if every root of ``det(zI - A_K)``, ``A_K = A - B K``, lies in the open unit disk
    (exactly: Faddeev-LeVerrier, then the Schur-Cohn recursion), else the condition that fails."""
    d, k = len(A), len(K)
    AK = [[A[r][c] - sum((B[r][a] * K[a][c] for a in range(k)), Fraction(0)) for c in range(d)]
          for r in range(d)]
    p, _ = charpoly_affine(AK, [Fraction(0)] * d)
    return None if schur_stable(p) else "every root of det(zI - A_i + B_i K) in |z| < 1 (Schur-Cohn)"


def check_stabilizer(cert: dict, d: int, k: int, names: list[str], data: list) -> str:
    st = field(cert, "stabilizer", "certificate")
    if not isinstance(st, dict):
        raise Malformed("stabilizer: expected an object")
    K = matrix(field(st, "K", "stabilizer"), k, d, "stabilizer.K")
    kind = st.get("kind", "lyapunov")
    if kind == "schur_cohn":
        for i, (A, B) in enumerate(data):
            failed = schur_failure(A, B, K)
            if failed:
                raise NotProved(f"system {i} ({names[i]!r}): {failed} fails")
        return (f"K stabilizes all {len(data)} systems (rho(A_i - B_i K) < 1 for every i: the Schur-Cohn "
                "test of each closed-loop characteristic polynomial)")
    if kind != "lyapunov":
        raise Malformed(f"stabilizer.kind: expected 'lyapunov' or 'schur_cohn', got {kind!r}")
    Ps = field(st, "P", "stabilizer")
    if not isinstance(Ps, list) or len(Ps) != len(data):
        raise Malformed(f"stabilizer.P: expected one matrix per system ({len(data)})")
    g = None if st.get("gamma") is None else number(st["gamma"], "stabilizer.gamma")
    if g is not None and g <= 0:
        raise Malformed("stabilizer.gamma must be positive")
    for i, ((A, B), P) in enumerate(zip(data, Ps, strict=True)):
        failed = lyapunov_failure(A, B, K, matrix(P, d, d, f"stabilizer.P[{i}]"), g)
        if failed:
            raise NotProved(f"system {i} ({names[i]!r}): {failed} fails")
    approx = "" if g is None or g > 2**1000 else f" ~ {float(g):.6g}"
    bound = "" if g is None else f"; rho(A_i - B_i K) <= gamma = {g}{approx}"
    return f"K stabilizes all {len(data)} systems (rho(A_i - B_i K) < 1 for every i){bound}"


def models_sha256(models: list[tuple[Matrix, Matrix]]) -> str:
    """sha256 of the canonical ``(W_i, C_i)`` data, as :func:`systems_sha256` for the systems."""
    canon = [{"W": [[float(x).hex() for x in r] for r in W], "C": [[float(x).hex() for x in r] for r in C]}
             for W, C in models]
    text = json.dumps(canon, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def check_robust(cert: dict, d: int, k: int, names: list[str], data: list) -> str:
    block = field(cert, "models", "certificate")
    items = field(block, "items", "models")
    if not isinstance(items, list) or len(items) != len(data):
        raise Malformed(f"models.items: expected one model set per system ({len(data)})")
    n = d + k
    models = [(matrix(field(m, "W", f"models.items[{i}]"), n, n, f"models.items[{i}].W"),
               matrix(field(m, "C", f"models.items[{i}]"), d, d, f"models.items[{i}].C"))
              for i, m in enumerate(items)]
    if any(Fraction(float(x)) != x for W, C in models for M in (W, C) for r in M for x in r):
        raise Malformed("models: W and C entries must be float64 numbers (hex floats)")
    sha = models_sha256(models)
    if field(block, "sha256", "models") != sha:
        raise NotProved(f"the model sets do not match their sha256 (the data hash to {sha})")
    ev = field(cert, "robust", "certificate")
    if field(ev, "kind", "robust") != "ellipsoid":
        raise Malformed("robust.kind: expected 'ellipsoid'")
    K = matrix(field(ev, "K", "robust"), k, d, "robust.K")
    Ys, mus = field(ev, "Y", "robust"), field(ev, "mu", "robust")
    if not (isinstance(Ys, list) and isinstance(mus, list) and len(Ys) == len(mus) == len(data)):
        raise Malformed(f"robust.Y, robust.mu: expected one per system ({len(data)})")
    for i, ((A, B), (W, C)) in enumerate(zip(data, models, strict=True)):
        Th = [list(ra) + list(rb) for ra, rb in zip(A, B, strict=True)]
        Y = matrix(Ys[i], d, d, f"robust.Y[{i}]")
        failed = ellipsoid_failure(Th, W, C, K, Y, number(mus[i], f"robust.mu[{i}]"))
        if failed:
            raise NotProved(f"system {i} ({names[i]!r}): {failed} fails")
    return (f"K stabilizes every [A, B] with ([A, B] - [A_i, B_i]) W_i ([A, B] - [A_i, B_i])^T <= C_i, "
            f"for each of the {len(data)} model sets (robust LMI, Petersen's lemma)")


def rows_of(family: str, A: Matrix, B: Matrix) -> dict[str, tuple[list[Fraction], Fraction]]:
    """The strict rows ``G @ vec(K) < c`` (``vec`` row-major) of one system for a family."""
    d, k = len(A), len(B[0])
    if family == "slab":
        if d != 1:
            raise Malformed("family 'slab' needs d = 1")
        a, b = A[0][0], B[0]
        return {"a-bK>-1": (b[:], Fraction(1) + a), "a-bK<1": ([-v for v in b], Fraction(1) - a)}
    if family == "trace":
        tr = sum((A[i][i] for i in range(d)), Fraction(0))
        g = [B[j][i] for i in range(k) for j in range(d)]  # tr(B K) = sum_ij B_ji K_ij
        return {"tr>-d": (g, d + tr), "tr<d": ([-v for v in g], d - tr)}
    if family == "coeff_hull" and k == 1:  # affine in K: the row -grad lambda_j . vec(K) < lambda_j(0)
        return {row: ([-p.get((v,), Fraction(0)) for v in range(d)], p.get((), Fraction(0)))
                for row, p in coeff_hull_polynomials(A, B).items()}
    if k != 1 or (family == "jury2" and d != 2) or family not in ("jury2", "jury_det"):
        raise Malformed(f"family {family!r} is unknown or does not apply at (d, k) = ({d}, {k})")
    p0, P1 = charpoly_affine(A, [r[0] for r in B])  # p(z) = det(zI - A + bK)

    def at(z: int) -> tuple[list[Fraction], Fraction]:  # p(z) = f + g . K
        f = sum((p0[j] * z ** (d - j) for j in range(d + 1)), Fraction(0))
        return [sum((P1[j][c] * z ** (d - j) for j in range(d + 1)), Fraction(0)) for c in range(d)], f

    s = (-1) ** d  # det(A - bK) = s p(0), det(I - A + bK) = p(1), det(I + A - bK) = s p(-1)
    (g0, f0), (g1, f1), (gm, fm) = at(0), at(1), at(-1)
    return {
        "det<1": ([s * v for v in g0], 1 - s * f0),
        "det>-1": ([-s * v for v in g0], 1 + s * f0),
        "p(1)>0": ([-v for v in g1], f1),
        "p(-1)>0": ([-s * v for v in gm], s * fm),
    }


# ---------------------------------------------------------------- polynomials in vec(K)

#: A polynomial in ``vec(K)`` (row-major): sorted tuple of variable indices -> exact coefficient.
Poly = dict[tuple[int, ...], Fraction]
#: Largest ``n_systems d^4 (d + 1)^k`` (the cost of :func:`closed_loop_charpoly` on all systems)
#: this checker takes on; above it, it says that it cannot check rather than running for minutes.
MAX_POLY_WORK = 2 * 10**7


def _padd(acc: Poly, p: Poly, y: Fraction) -> None:
    for m, v in p.items():
        acc[m] = acc.get(m, Fraction(0)) + y * v


def _pmul(p: Poly, q: Poly) -> Poly:
    out: Poly = {}
    for m1, v1 in p.items():
        for m2, v2 in q.items():
            m = tuple(sorted(m1 + m2))
            out[m] = out.get(m, Fraction(0)) + v1 * v2
    return out


def closed_loop_charpoly(A: Matrix, B: Matrix) -> list[Poly]:
    """``[p_0, ..., p_d]`` with ``det(zI - A + BK) = sum_j p_j(K) z^(d-j)``, polynomials in ``vec(K)``.

    ``p_j = q_j / D^j`` with ``q_j`` the coefficients of ``det(zI - M)``, ``M = D (A - BK)`` (``D``
    clears the denominators of ``A`` and ``B``), by Faddeev-LeVerrier in integer polynomials:
    ``N_0 = I``, ``q_j = -tr(M N_(j-1)) / j``, ``N_j = M N_(j-1) + q_j I``. Every monomial taking
    two entries from one row of ``K`` is dropped at every step. This is exact: such monomials form
    an ideal (a product with one of them is one of them), so the kept part of ``M N`` depends only
    on the kept part of ``N``; and the true ``q_j`` has none
    (``BK = sum_a b_a kappa_a`` over the rows ``kappa_a`` of ``K``, and a determinant is affine in
    each rank-one term, ``det(X + b kappa) = det X + kappa adj(X) b``).
    """
    d, k = len(A), len(B[0])
    NA, DA = integer_matrix(A)
    NB, DB = integer_matrix(B)
    D = lcm(DA, DB)
    NA = [[x * (D // DA) for x in r] for r in NA]
    NB = [[x * (D // DB) for x in r] for r in NB]

    def times_M(N: list[list[dict]]) -> list[list[dict]]:  # M N, M = NA - NB K, dropping repeated rows
        out: list[list[dict]] = [[{} for _ in range(d)] for _ in range(d)]
        for r in range(d):
            for c in range(d):
                acc = out[r][c]
                for l in range(d):
                    if NA[r][l]:
                        for m, v in N[l][c].items():
                            acc[m] = acc.get(m, 0) + NA[r][l] * v
                for a in range(k):  # -(NB K N)[r][c] = -sum_a NB[r][a] sum_l K[a][l] N[l][c]
                    if NB[r][a]:
                        for l in range(d):
                            for m, v in N[l][c].items():
                                if all(x // d != a for x in m):
                                    key = tuple(sorted((*m, a * d + l)))
                                    acc[key] = acc.get(key, 0) - NB[r][a] * v
        return out

    N = [[{(): 1} if r == c else {} for c in range(d)] for r in range(d)]
    q: list[dict[tuple[int, ...], int]] = [{(): 1}]
    for j in range(1, d + 1):
        MN = times_M(N)
        tr: dict[tuple[int, ...], int] = {}
        for i in range(d):
            for m, v in MN[i][i].items():
                tr[m] = tr.get(m, 0) + v
        if any(v % j for v in tr.values()):
            raise ArithmeticError("Faddeev-LeVerrier: inexact division")  # impossible for integers
        qj = {m: -v // j for m, v in tr.items() if v}
        q.append(qj)
        for i in range(d):
            for m, v in qj.items():
                MN[i][i][m] = MN[i][i].get(m, 0) + v
        N = MN
    return [{m: Fraction(v, D**j) for m, v in qj.items() if v} for j, qj in enumerate(q)]


def coeff_hull_polynomials(A: Matrix, B: Matrix) -> dict[str, Poly]:
    """``{"lambda_j": lambda_j(K)}``, ``j = 0..d``: the barycentric coordinates of the coefficient
    vector of ``det(zI - A + BK)`` (leading 1 included) in the simplex of the coefficient vectors
    of ``(z - 1)^j (z + 1)^(d - j)``; Schur-stable implies every ``lambda_j > 0`` (Fam & Meditch)."""
    return {f"lambda_{j}": lam for j, lam in enumerate(barycentric(closed_loop_charpoly(A, B)))}


def fam_meditch_vertices(m: int) -> list[list[int]]:
    """Coefficients (highest power first) of ``(z - 1)^j (z + 1)^(m - j)``, ``j = 0..m``."""
    verts = []
    for j in range(m + 1):
        v = [1]
        for _ in range(j):
            v = poly_mul(v, [1, -1])
        for _ in range(m - j):
            v = poly_mul(v, [1, 1])
        verts.append(v)
    return verts


def barycentric(coeffs: list[Poly]) -> list[Poly]:
    """``[lambda_0, ..., lambda_m]`` with ``sum_j lambda_j (z - 1)^j (z + 1)^(m - j) = sum_r
    coeffs[r] z^(m - r)`` (coefficients polynomials in the coordinates, highest power first)."""
    m = len(coeffs) - 1
    verts = fam_meditch_vertices(m)
    V = [[Fraction(verts[j][r]) for j in range(m + 1)] for r in range(m + 1)]  # columns = vertices
    L = solve(V, [[Fraction(int(r == c)) for c in range(m + 1)] for r in range(m + 1)])  # V^-1
    out = []
    for j in range(m + 1):
        lam: Poly = {}
        for r, p in enumerate(coeffs):
            for mono, x in p.items():
                lam[mono] = lam.get(mono, Fraction(0)) + L[j][r] * x
        out.append({mono: x for mono, x in lam.items() if x})
    return out


def row_polynomials(family: str, A: Matrix, B: Matrix) -> dict[str, Poly]:
    """The rows of :func:`rows_of` as polynomials ``f`` with the row meaning ``f(K) > 0``
    (``f = c - G @ vec(K)``); ``coeff_hull`` at any ``k`` (degree ``<= k``)."""
    if family == "coeff_hull":
        return coeff_hull_polynomials(A, B)
    out = {}
    for row, (G, c) in rows_of(family, A, B).items():
        f: Poly = {(v,): -g for v, g in enumerate(G) if g}
        if c:
            f[()] = c
        out[row] = f
    return out


def check_motzkin(ref: dict, d: int, k: int, names: list[str], data: list) -> str:
    rows = field(ref, "rows", "refutation")
    if not isinstance(rows, list) or not rows:
        raise Malformed("refutation.rows: expected a nonempty list")
    if len(data) * d**4 * (d + 1) ** k > MAX_POLY_WORK and any(
            isinstance(r, dict) and r.get("family") == "coeff_hull" for r in rows):
        raise NotProved(f"too large for this checker: n d^4 (d + 1)^k = {len(data) * d**4 * (d + 1) ** k} "
                        f"exceeds {MAX_POLY_WORK} (cannot check the coeff_hull rows)")
    cache: dict = {}
    total: Poly = {}  # sum_j y_j f_j, each row being f_j(K) > 0
    positive = False
    for n, r in enumerate(rows):
        where = f"refutation.rows[{n}]"
        fam, i, row = field(r, "family", where), field(r, "system", where), field(r, "row", where)
        if not (type(i) is int and 0 <= i < len(data)):
            raise Malformed(f"{where}: 'system' must be an index in 0..{len(data) - 1}")
        if not (isinstance(fam, str) and isinstance(row, str)):
            raise Malformed(f"{where}: 'family' and 'row' must be strings")
        y = number(field(r, "multiplier", where), f"{where}.multiplier")
        if y < 0:
            raise NotProved(f"{where}: multiplier {y} of {fam} row {row!r} of system {i} is negative")
        if (fam, i) not in cache:
            cache[fam, i] = row_polynomials(str(fam), *data[i])
        if row not in cache[fam, i]:
            raise Malformed(f"{where}: family {fam!r} has no row {row!r} (rows: {sorted(cache[fam, i])})")
        _padd(total, cache[fam, i][row], y)
        positive = positive or y > 0
    if not positive:
        raise NotProved("refutation: every multiplier is zero")
    left = sorted(m for m, v in total.items() if m and v)
    if left:
        m = left[0]
        what = (f"entry {m[0]} of vec(K)" if len(m) == 1
                else "monomial " + " ".join(f"K[{x // d}][{x % d}]" for x in m))
        raise NotProved(f"refutation: sum_j y_j G_j != 0 (the coefficient of {what} is {-total[m]})")
    rhs = total.get((), Fraction(0))
    if rhs > 0:
        raise NotProved(f"refutation: sum_j y_j c_j = {rhs} > 0, the rows are compatible")
    shown = str(rhs) if len(str(rhs)) <= 40 else f"{float(rhs):.6g} (exactly a long p/q)"
    return (f"no K stabilizes all {len(data)} systems: the {len(rows)} strict rows weighted by their "
            f"multipliers add up to 0 < {shown}, which is false")


def schur_cohn(A: Matrix, B: Matrix) -> list[list[Poly]]:
    """``H(K) = T_1 T_1^T - T_2 T_2^T`` for ``det(zI - A + BK) = sum_j a_j z^j``: ``T_1``, ``T_2``
    lower-triangular Toeplitz with first columns ``(a_d, ..., a_1)``, ``(a_0, ..., a_(d-1))``;
    positive definite iff ``A - BK`` is Schur stable (Schur-Cohn-Jury)."""
    p = closed_loop_charpoly(A, B)  # p_j: coefficient of z^(d-j)
    return schur_cohn_matrix([p[len(A) - j] for j in range(len(A) + 1)])


def schur_cohn_matrix(a: list[Poly]) -> list[list[Poly]]:
    """``H = T_1 T_1^T - T_2 T_2^T`` for ``sum_j a_j z^j`` (``a`` ascending, polynomials in the
    coordinates, ``a_d != 0``): positive definite iff every root lies in ``|z| < 1``."""
    d = len(a) - 1
    T1 = [[a[d - (i - j)] if i >= j else {} for j in range(d)] for i in range(d)]
    T2 = [[a[i - j] if i >= j else {} for j in range(d)] for i in range(d)]
    H: list[list[Poly]] = [[{} for _ in range(d)] for _ in range(d)]
    for i in range(d):
        for j in range(i, d):
            h: Poly = {}
            for l in range(d):
                _padd(h, _pmul(T1[i][l], T1[j][l]), Fraction(1))
                _padd(h, _pmul(T2[i][l], T2[j][l]), Fraction(-1))
            H[i][j] = H[j][i] = h
    return H


def moment_basis(d: int, k: int) -> list[Poly]:
    """``(1, z)``, ``z = (vec K, det K[R, C] for 2 <= |R| = |C| <= k)``, the minors by size, then rows
    ``R``, then columns ``C`` (lexicographic); for ``k = 2`` the minors are
    ``K[0,a] K[1,b] - K[0,b] K[1,a]``, ``a < b`` (none if ``k = 1``)."""
    out: list[Poly] = [{(): Fraction(1)}]
    out += [{(v,): Fraction(1)} for v in range(k * d)]
    for m in range(2, k + 1):
        for R in combinations(range(k), m):
            for C in combinations(range(d), m):
                det: Poly = {}
                for perm in permutations(range(m)):  # Leibniz: sign = (-1)^(inversions)
                    inv = sum(perm[i] > perm[j] for i in range(m) for j in range(i + 1, m))
                    det[tuple(sorted(R[i] * d + C[perm[i]] for i in range(m)))] = Fraction((-1) ** inv)
                out.append(det)
    return out


def piece_path(pc: object, where: str, n: int) -> tuple:
    """The half-spaces ``(coordinate, at, side)`` a piece assumes, root first (its ``branch``: null,
    one half-space, or a list of them), for ``(1, z)`` of length ``n``."""
    br, path = field(pc, "branch", where), []
    for h in [] if br is None else br if isinstance(br, list) else [br]:
        v, side = field(h, "coordinate", f"{where}.branch"), field(h, "side", f"{where}.branch")
        if not (type(v) is int and 0 <= v < n - 1 and type(side) is int and side in (1, -1)):
            raise Malformed(f"{where}.branch: coordinate in 0..{n - 2} and side +1 or -1 expected")
        path.append((v, number(field(h, "at", f"{where}.branch"), f"{where}.branch.at"), side))
    return tuple(path)


def _moment_piece(pc: object, where: str, d: int, k: int, data: list, cache: dict, path: tuple) -> None:
    """Check ``(1,z) Z0 (1,z)^T + sum y f(K) + sum_i f_i <L_i L_i^T, H_i(K)> = c < 0`` identically in
    ``vec(K)``, with ``Z0 >= 0``, ``y, f_i >= 0`` and each row ``f(K) >= 0`` at every stabilizer in
    the half-spaces of ``path`` (:func:`piece_path`)."""
    basis = moment_basis(d, k)
    n = len(basis)
    c = number(field(pc, "c", where), f"{where}.c")
    if not c < 0:
        raise NotProved(f"{where}: c = {c} is not negative")
    G = matrix(field(pc, "gram", where), n, n, f"{where}.gram")
    if any(G[a][b] != G[b][a] for a in range(n) for b in range(a)):
        raise NotProved(f"{where}: gram is not symmetric")
    if definiteness(integer_matrix(G)[0]) == "no":
        raise NotProved(f"{where}: gram is not positive semidefinite")
    ells = []
    for v, at, side in path:
        ell = {m: side * x for m, x in basis[1 + v].items()}
        ell[()] = ell.get((), Fraction(0)) - side * at
        ells.append(ell)

    def level(tail: list) -> Poly:  # the branch row of level tail[0] (0 if absent)
        if len(tail) > 1 or not all(type(x) is int and 0 <= x < len(ells) for x in tail) or not ells:
            raise Malformed(f"{where}: branch row of level {tail} not on the path of {len(ells)} half-spaces")
        return ells[tail[0] if tail else 0]

    total: Poly = {}
    for a in range(n):
        for b in range(n):
            if G[a][b]:
                if ("basis", a, b) not in cache:
                    cache["basis", a, b] = _pmul(basis[a], basis[b])
                _padd(total, cache["basis", a, b], G[a][b])

    def hull(i: object, j: object) -> Poly:
        if not (type(i) is int and 0 <= i < len(data) and type(j) is int and 0 <= j <= d):
            raise Malformed(f"{where}: hull row (system, j) with system in 0..{len(data) - 1}, j in 0..{d}")
        if ("hull", i) not in cache:
            cache["hull", i] = coeff_hull_polynomials(*data[i])
        return cache["hull", i][f"lambda_{j}"]

    rows, schur = field(pc, "rows", where), field(pc, "schur_cohn", where)
    if not (isinstance(rows, list) and isinstance(schur, list)):
        raise Malformed(f"{where}: 'rows' and 'schur_cohn' must be lists")
    for r, row in enumerate(rows):
        src, y = field(row, "source", f"{where}.rows[{r}]"), number(field(row, "multiplier", where), where)
        if y < 0:
            raise NotProved(f"{where}.rows[{r}]: multiplier {y} is negative")
        if not (isinstance(src, list) and src):
            raise Malformed(f"{where}.rows[{r}].source: a nonempty list expected")
        kind = src[0]
        if kind == "hull" and len(src) == 3:
            f = hull(src[1], src[2])
        elif kind == "product" and len(src) == 3 and all(isinstance(x, list) and len(x) == 2
                                                          for x in src[1:]):
            f, g = hull(*src[1]), hull(*src[2])  # validated, then the product shared by the pieces
            if (key := ("product", *src[1], *src[2])) not in cache:
                cache[key] = _pmul(f, g)
            f = cache[key]
        elif kind == "branch":
            f = level(src[1:])
        elif kind == "branch_hull" and len(src) >= 3:
            f = _pmul(level(src[3:]), hull(src[1], src[2]))
        else:
            raise Malformed(f"{where}.rows[{r}].source: unknown row {src!r}")
        _padd(total, f, y)
    for r, sc in enumerate(schur):
        i, w = field(sc, "system", where), f"{where}.schur_cohn[{r}]"
        if not (type(i) is int and 0 <= i < len(data)):
            raise Malformed(f"{w}.system: an index in 0..{len(data) - 1} expected")
        fct, L = _gram_factor(sc, d, w)
        if ("schur", i) not in cache:
            cache["schur", i] = schur_cohn(*data[i])
        _add_gram(total, cache["schur", i], fct, L)
    _identity_holds(total, c, where, lambda x: f"K[{x // d}][{x % d}]")


def tree_gap(paths: list[tuple], depth: int = 0) -> str | None:
    """None if ``paths`` (sharing their first ``depth`` half-spaces) are the leaves of a complete
    binary tree below that node (the two sides of one hyperplane at each split), else why not."""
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


def check_moment(ref: dict, d: int, k: int, names: list[str], data: list) -> str:
    pieces = field(ref, "pieces", "refutation")
    if k > 3 or not isinstance(pieces, list) or not pieces:
        raise Malformed("refutation.pieces: a nonempty list (the leaves of a branch tree), for k <= 3")
    if len(data) * d**4 * (d + 1) ** k > MAX_POLY_WORK:
        raise NotProved(f"too large for this checker: n d^4 (d + 1)^k exceeds {MAX_POLY_WORK}")
    cache: dict = {}
    n = len(moment_basis(d, k))
    paths = [piece_path(pc, f"refutation.pieces[{i}]", n) for i, pc in enumerate(pieces)]
    if len(paths) == 1 and paths[0]:
        raise NotProved("refutation: the single piece covers only a half-space")
    gap = tree_gap(paths)
    if gap is not None:
        raise NotProved(f"refutation: the pieces are not the two sides of one hyperplane: {gap}")
    for i, (pc, path) in enumerate(zip(pieces, paths, strict=True)):
        _moment_piece(pc, f"refutation.pieces[{i}]", d, k, data, cache, path)
    how = f" on each side of z_{paths[0][0][0]} = {paths[0][0][1]}" if len(paths) == 2 else (
        f" on each of the {len(paths)} leaves of a tree of half-spaces" if len(paths) > 2 else "")
    return (f"no K stabilizes all {len(data)} systems: an SOS polynomial plus nonnegative multiples of "
            f"constraints every stabilizer satisfies is identically a negative constant{how}")


def rank_and_pivots(W: Matrix) -> list[int]:
    """Pivot columns of a row echelon form of ``W`` (as many as its rank)."""
    a = [r[:] for r in W]
    piv: list[int] = []
    for c in range(len(a[0]) if a else 0):
        p = next((i for i in range(len(piv), len(a)) if a[i][c] != 0), None)
        if p is None:
            continue
        r = len(piv)
        a[r], a[p] = a[p], a[r]
        for i in range(r + 1, len(a)):
            f = a[i][c] / a[r][c]
            a[i] = [x - f * y for x, y in zip(a[i], a[r], strict=True)]
        piv.append(c)
    return piv


def check_uncontrollable(ref: dict, d: int, k: int, names: list[str], data: list) -> str:
    i = field(ref, "system", "refutation")
    if not (type(i) is int and 0 <= i < len(data)):
        raise Malformed(f"refutation.system: expected an index in 0..{len(data) - 1}")
    Wraw = field(ref, "W", "refutation")
    m = len(Wraw) if isinstance(Wraw, list) else 0
    if not 1 <= m <= d:
        raise Malformed(f"refutation.W: expected 1..{d} rows")
    W = matrix(Wraw, m, d, "refutation.W")
    A, B = data[i]
    who = f"system {i} ({names[i]!r})"
    piv = rank_and_pivots(W)
    if len(piv) != m:
        raise NotProved(f"{who}: the rows of W are linearly dependent")
    WB = [[sum((w[r] * B[r][c] for r in range(d)), Fraction(0)) for c in range(k)] for w in W]
    if any(v != 0 for r in WB for v in r):
        raise NotProved(f"{who}: W B != 0")
    WA = [[sum((w[r] * A[r][c] for r in range(d)), Fraction(0)) for c in range(d)] for w in W]
    # X W = W A restricted to the pivot columns determines X; then check it on all columns
    Wp = [[W[r][c] for c in piv] for r in range(m)]
    Xt = solve([list(col) for col in zip(*Wp, strict=True)], [[WA[r][c] for r in range(m)] for c in piv])
    X = [list(col) for col in zip(*Xt, strict=True)]
    XW = [[sum((X[r][s] * W[s][c] for s in range(m)), Fraction(0)) for c in range(d)] for r in range(m)]
    if XW != WA:
        raise NotProved(f"{who}: the row space of W is not invariant under A (W A != X W)")
    p0, _ = charpoly_affine(X, [Fraction(0)] * m)
    if schur_stable(p0):
        raise NotProved(f"{who}: the uncontrollable modes (eigenvalues of X) are all inside the unit disk")
    return (f"no K stabilizes {who}: W (A - B K) = X W for every K and X (characteristic polynomial "
            f"{[str(c) for c in p0]}) has an eigenvalue with |lambda| >= 1")


def _divide_exactly(p: list[Poly], f: list[Fraction]) -> list[Poly] | None:
    """``g`` with ``p = f g`` (coefficients highest power of ``z`` first: ``p``'s polynomials in the
    coordinates, ``f``'s numbers with ``f[0] != 0``), or None if ``f`` does not divide ``p``."""
    rem = [dict(c) for c in p]
    g: list[Poly] = []
    for r in range(len(p) - len(f) + 1):
        q = {mono: x / f[0] for mono, x in rem[r].items() if x}
        g.append(q)
        for t in range(1, len(f)):
            _padd(rem[r + t], q, -f[t])
    return g if not any(x for c in rem[len(g):] for x in c.values()) else None


def shor_loop(A: Matrix, B: Matrix, x0: list[Fraction], s: list[Fraction], active: list[int],
              f: list[Fraction], sigma: Fraction) -> tuple[list[Poly], list[list[Poly]]] | None:
    """The scaled hull rows ``sigma^j lambda_j(u)`` and the Schur-Cohn matrix ``H(g_sigma)(u)`` of one
    system (``k = 1``) in ``u``, ``vec(K) = x0 + s u`` on the ``active`` entries (``x0`` elsewhere),
    for ``g = det(zI - A + BK) / f``; None if ``f`` does not divide it for every ``u``."""
    d = len(A)
    p0, P1 = charpoly_affine(A, [r[0] for r in B])
    p: list[Poly] = []
    for j in range(d + 1):
        c = p0[j] + sum((P1[j][v] * x0[v] for v in range(d)), Fraction(0))
        q: Poly = {(a,): P1[j][v] * s[v] for a, v in enumerate(active) if P1[j][v]}
        p.append({(): c, **q} if c else q)
    g = _divide_exactly(p, f)
    if g is None:
        return None
    m = len(g) - 1
    rows = [{mono: sigma**j * x for mono, x in lam.items()} for j, lam in enumerate(barycentric(g))]
    verts = fam_meditch_vertices(m)
    gs: list[Poly] = [{} for _ in range(m + 1)]  # sum_j rows_j (z - 1)^j (z + 1)^(m - j), ascending
    for j, row in enumerate(rows):
        for r in range(m + 1):
            if verts[j][m - r]:
                _padd(gs[r], row, Fraction(verts[j][m - r]))
    D = lcm(1, *(x.denominator for c in gs for x in c.values()))  # H(D g) = D^2 H(g), in integers
    H = schur_cohn_matrix([{mono: Fraction(x * D) for mono, x in c.items()} for c in gs]) if m else []
    return rows, [[{mono: x / D**2 for mono, x in h.items()} for h in r] for r in H]


def _shor_basis(ref: dict, d: int, n: int) -> tuple[list[Fraction], list, list, list[Matrix], Matrix]:
    """``x0, s, sigma`` and per system ``T_i`` and the fixed factor ``f_i`` of a ``shor`` refutation."""
    basis = field(ref, "basis", "refutation")
    x0, s = (matrix([field(basis, key, "refutation.basis")], 1, d, f"refutation.basis.{key}")[0]
             for key in ("x0", "s"))
    sigma = matrix([field(basis, "sigma", "refutation.basis")], 1, n, "refutation.basis.sigma")[0]
    T, fixed = field(basis, "T", "refutation.basis"), field(ref, "fixed_factor", "refutation")
    if not (isinstance(T, list) and isinstance(fixed, list) and len(T) == len(fixed) == n
            and all(isinstance(f, list) and 1 <= len(f) <= d + 1 for f in fixed)):
        raise Malformed(f"refutation: T and fixed_factor (degree 0..{d}) expected for each of {n} systems")
    fq = [matrix([f], 1, len(f), f"refutation.fixed_factor[{i}]")[0] for i, f in enumerate(fixed)]
    return x0, s, sigma, [matrix(Ti, d + 1 - len(f), d + 1 - len(f), f"refutation.basis.T[{i}]")
                          for i, (Ti, f) in enumerate(zip(T, fixed, strict=True))], fq


def _gram_factor(sc: dict, rows: int, where: str) -> tuple[Fraction, Matrix]:
    """``(factor, L)`` of a Schur-Cohn multiplier ``factor L L^T``: a nonnegative number and a
    nonempty ``rows x m`` matrix."""
    fct = number(field(sc, "factor", where), f"{where}.factor")
    Lv = field(sc, "L", where)
    cols = len(Lv[0]) if isinstance(Lv, list) and Lv and isinstance(Lv[0], list) and Lv[0] else 0
    if not cols:
        raise Malformed(f"{where}.L: a nonempty {rows} x m matrix expected")
    if fct < 0:
        raise NotProved(f"{where}: factor {fct} is negative")
    return fct, matrix(Lv, rows, cols, f"{where}.L")


def _add_gram(total: Poly, H: list[list[Poly]], fct: Fraction, L: Matrix) -> None:
    """``total += fct <L L^T, H>`` for a matrix ``H`` of polynomials."""
    m, cols = len(L), len(L[0])
    for a in range(m):
        for b in range(m):
            z = fct * sum((L[a][j] * L[b][j] for j in range(cols)), Fraction(0))
            if z:
                _padd(total, H[a][b], z)


def _identity_holds(total: Poly, c: Fraction, where: str, name: Callable[[int], str]) -> None:
    """Raise NotProved unless the polynomial ``total`` is the constant ``c`` (``name(x)``: variable ``x``)."""
    left = sorted(mono for mono, x in total.items() if mono and x)
    if left:
        raise NotProved(f"{where}: the identity fails (the coefficient of the monomial "
                        f"{' '.join(name(x) for x in left[0])} is {_brief(total[left[0]])}, not 0)")
    if total.get((), Fraction(0)) != c:
        raise NotProved(f"{where}: the identity's constant is {_brief(total.get((), Fraction(0)))}, "
                        f"not c = {_brief(c)}")


def _brief(x: Fraction) -> str:
    """``x`` as ``p/q`` if short, else approximately."""
    try:
        return str(x) if len(str(x)) <= 40 else f"{float(x):.6g} (exactly a long p/q)"
    except OverflowError:
        return f"a p/q of {len(str(x))} characters"


def check_shor(ref: dict, d: int, k: int, names: list[str], data: list) -> str:
    if k != 1:
        raise Malformed("refutation: a 'shor' refutation needs k = 1")
    if len(data) * d**4 * (d + 1) ** k > MAX_POLY_WORK:
        raise NotProved(f"too large for this checker: n d^4 (d + 1)^k exceeds {MAX_POLY_WORK}")
    x0, s, sigma, T, fixed = _shor_basis(ref, d, len(data))
    active = field(field(ref, "basis", "refutation"), "active", "refutation.basis")
    J = [row for A, B in data for row in charpoly_affine(A, [r[0] for r in B])[1][1:]]
    if not (isinstance(active, list) and active == rank_and_pivots(J)):
        raise NotProved(f"refutation.basis.active {active} are not the pivot columns {rank_and_pivots(J)} "
                        "of the closed-loop coefficients' dependence on vec(K)")
    if any(s[v] <= 0 for v in active) or any(sg <= 0 for sg in sigma):
        raise NotProved("refutation.basis: the scales s (of the active entries) and sigma must be positive")
    loops = []
    for i, ((A, B), f) in enumerate(zip(data, fixed, strict=True)):
        if f[0] != 1:
            raise NotProved(f"refutation.fixed_factor[{i}]: not monic")
        loop = shor_loop(A, B, x0, s, active, f, sigma[i])
        if loop is None:
            raise NotProved(f"system {i} ({names[i]!r}): the fixed factor does not divide "
                            "det(zI - A_i + B_i K) for every K")
        loops.append(loop)
    n = len(active)
    c = number(field(ref, "c", "refutation"), "refutation.c")
    if not c < 0:
        raise NotProved(f"refutation: c = {c} is not negative")
    G = matrix(field(ref, "gram", "refutation"), n + 1, n + 1, "refutation.gram")
    if any(G[a][b] != G[b][a] for a in range(n + 1) for b in range(a)):
        raise NotProved("refutation: gram is not symmetric")
    if definiteness(integer_matrix(G)[0]) != "pd":
        raise NotProved("refutation: gram is not positive definite")
    basis = moment_basis(n, 1)
    total: Poly = {}
    for a in range(n + 1):
        for b in range(n + 1):
            if G[a][b]:
                _padd(total, _pmul(basis[a], basis[b]), G[a][b])

    def hull(i: object, j: object) -> Poly:
        if not (type(i) is int and 0 <= i < len(data) and type(j) is int and 0 <= j < len(loops[i][0])):
            raise Malformed(f"refutation: a hull row (system, j), system in 0..{len(data) - 1}, j in 0..m_i")
        return loops[i][0][j]

    rows, schur = field(ref, "rows", "refutation"), field(ref, "schur_cohn", "refutation")
    if not (isinstance(rows, list) and isinstance(schur, list)):
        raise Malformed("refutation: 'rows' and 'schur_cohn' must be lists")
    for r, row in enumerate(rows):
        where = f"refutation.rows[{r}]"
        src, y = field(row, "source", where), number(field(row, "multiplier", where), f"{where}.multiplier")
        if y < 0:
            raise NotProved(f"{where}: multiplier {y} is negative")
        if isinstance(src, list) and len(src) == 3 and src[0] == "hull":
            _padd(total, hull(src[1], src[2]), y)
        elif (isinstance(src, list) and len(src) == 3 and src[0] == "product"
              and all(isinstance(x, list) and len(x) == 2 for x in src[1:])):
            _padd(total, _pmul(hull(*src[1]), hull(*src[2])), y)
        else:
            raise Malformed(f"{where}.source: unknown row {src!r}")
    for r, sc in enumerate(schur):
        where = f"refutation.schur_cohn[{r}]"
        sy = field(sc, "system", where)
        if not (type(sy) is int and 0 <= sy < len(data) and T[sy]):
            raise Malformed(f"{where}.system: an index of a system with deg g_i >= 1 expected")
        m = len(T[sy])
        fct, L = _gram_factor(sc, m, where)
        TL = [[sum((T[sy][a][q] * L[q][j] for q in range(m)), Fraction(0)) for j in range(len(L[0]))]
              for a in range(m)]  # <L L^T, T^T H T> = <(T L)(T L)^T, H>
        _add_gram(total, loops[sy][1], fct, TL)
    _identity_holds(total, c, "refutation", lambda x: f"u[{x}]")
    return (f"no K stabilizes all {len(data)} systems: in the {n} entries of K that move the closed-loop "
            "spectra, an SOS polynomial plus nonnegative multiples of constraints every stabilizer "
            "satisfies (the scaled Shor relaxation, fixed factors divided out) is identically a negative "
            "constant")


def check_certificate(cert: object) -> str:
    """The statement the certificate proves; raises :class:`NotProved` or :class:`Malformed`."""
    if not isinstance(cert, dict) or cert.get("format") != FORMAT or cert.get("version") != VERSION:
        raise Malformed(f"not a {FORMAT} v{VERSION} file")
    d, k, names, data = read_systems(cert)
    claim = field(cert, "claim", "certificate")
    if claim == "common_stabilizer":
        return check_stabilizer(cert, d, k, names, data)
    if claim == "robust_stabilizer":
        return check_robust(cert, d, k, names, data)
    if claim == "no_common_stabilizer":
        ref = field(cert, "refutation", "certificate")
        kind = field(ref, "kind", "refutation")
        if kind == "motzkin":
            return check_motzkin(ref, d, k, names, data)  # type: ignore[arg-type]
        if kind == "uncontrollable_mode":
            return check_uncontrollable(ref, d, k, names, data)  # type: ignore[arg-type]
        if kind == "moment":
            return check_moment(ref, d, k, names, data)  # type: ignore[arg-type]
        if kind == "shor":
            return check_shor(ref, d, k, names, data)  # type: ignore[arg-type]
        raise Malformed(f"refutation.kind: expected 'motzkin', 'uncontrollable_mode', 'moment' or 'shor', "
                        f"got {kind!r}")
    raise Malformed(f"claim: expected 'common_stabilizer', 'robust_stabilizer' or 'no_common_stabilizer', "
                    f"got {claim!r}")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python standalone.py CERT.json", file=sys.stderr)
        return 64
    try:
        with open(args[0], encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        print(f"error: {args[0]}: cannot read: {exc}", file=sys.stderr)
        return EXIT_UNREADABLE
    try:
        print(f"PROVED: {check_certificate(json.loads(text))}")
        return EXIT_PROVED
    except json.JSONDecodeError as exc:
        print(f"error: {args[0]}: malformed certificate: not JSON ({exc})", file=sys.stderr)
        return EXIT_MALFORMED
    except Malformed as exc:
        print(f"error: {args[0]}: malformed certificate: {exc}", file=sys.stderr)
        return EXIT_MALFORMED
    except NotProved as exc:
        print(f"NOT PROVED: {exc}")
        return EXIT_NOT_PROVED


if __name__ == "__main__":
    sys.exit(main())
