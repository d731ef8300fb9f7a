"""Compiled rollout kernel (numba) for :mod:`lqr_meta_analysis.tasks.simulator`.

The kernel simulates many closed loops of one system in *whitened* coordinates
``y = L^{-1} x`` with ``Psi = L L^T``: ``y_{t+1} = F_m y_t + z_t`` with ``z_t ~ N(0, I)`` drawn
outside (numpy, reproducible) and ``F_m = L^{-1}(A - B K_m) L``; the stage cost is
``g_t = y_t^T G_m y_t`` with ``G_m = L^T (Q + K_m^T R K_m) L``. Rollout ``m`` reads its noise
from row ``idx[m]`` of ``Z`` (common random numbers: several rollouts may share a row). Each
rollout keeps its own ``[F_m; G_m]`` (``2d x d`` doubles, in L1 cache; the ``O(k d^2)`` setup is
skipped when the gain equals the previous rollout's, so that callers querying one gain on many
noise paths list those rollouts consecutively) and advances ``l`` steps with one fused
matrix-vector product per step, written column-wise (``h += H[:, j] y_j``, four columns per
pass) so that LLVM vectorizes it without reassociating sums (``fastmath`` stays off; results do not depend on
the number of threads). Rollouts run in parallel (``prange``) in blocks of ``_BLOCK``.

For small ``d`` the per-step loops are too short to vectorize; the *lane* kernel advances
``_LANES`` rollouts together with the innermost loops running over rollouts. Every rollout
sees the same floating-point operations in the same order in all four variants (parallel or
serial, per-rollout or lanes), so their results are bit-identical (tested).

Precision: the state, the closed-loop matrices and the matrix-vector products are in the dtype
of the gains ``K`` (float64 or float32, one compiled specialization each; ``Z`` and the system
matrices must have the same dtype); stage costs and their sums are accumulated in float64.

A rollout whose stage cost exceeds ``bound`` (or is not finite) stops and is flagged; no
overflow ever happens.

numba is optional: :data:`HAVE_NUMBA` is False when it is not installed and
:mod:`~lqr_meta_analysis.tasks.simulator` falls back to a vectorized numpy loop over time steps.
"""

from __future__ import annotations

import importlib.util
import types
from typing import Any, TypedDict

import numpy as np

#: numba is installed (checked without importing it; importing the package stays light).
HAVE_NUMBA = importlib.util.find_spec("numba") is not None

__all__ = ["HAVE_NUMBA", "KERNELS", "kernel"]

#: Names of the compiled variants: per-rollout or lanes, threaded or serial.
KERNELS = ("rollout", "rollout_serial", "lanes", "lanes_serial")
_COMPILED: dict[str, Any] = {}
prange = range  # replaced by numba.prange before compiling (the functions below also run as Python)

_BLOCK = 64  # rollouts per parallel task (scratch arrays allocated once per task)
_LANES = 16  # rollouts advanced together by the lane kernel


def _rollout_kernel_py(AtT, BtT, Qt, R, L, K, M0, Z, idx, bound, costs, late, diverged):  # pragma: no cover
    N, k, d = K.shape
    l = Z.shape[1] - 1
    half = l // 2
    nblocks = (N + _BLOCK - 1) // _BLOCK
    for blk in prange(nblocks):
        Kt = np.empty((k, d), K.dtype)
        H = np.empty((d, 2 * d), K.dtype)  # H[j, :d] = F[:, j], H[j, d:] = G[:, j]
        RK = np.empty((k, d), K.dtype)
        y = np.empty(d, K.dtype)
        h = np.empty(2 * d, K.dtype)
        first = blk * _BLOCK
        for n in range(first, min(N, (blk + 1) * _BLOCK)):
            if n == first or not _same_gain(K, n):  # else H already holds this gain's matrices
                _setup(AtT, BtT, Qt, R, L, K, n, Kt, H, RK)
            _one_rollout(M0, Z, idx, bound, costs, late, diverged, n, l, half, H, y, h)


def _same_gain_py(K, n):  # pragma: no cover
    """Whether gain ``n`` equals gain ``n - 1`` entry by entry (``k d`` comparisons against the
    ``O(k d^2)`` setup they can save)."""
    k, d = K.shape[1], K.shape[2]
    for c in range(k):
        for j in range(d):
            if K[n, c, j] != K[n - 1, c, j]:
                return False
    return True


def _setup_py(AtT, BtT, Qt, R, L, K, n, Kt, H, RK):  # pragma: no cover
    """Fill ``H[j, :d] = F[:, j]``, ``H[j, d:] = G[:, j]`` for rollout ``n``."""
    k, d = Kt.shape
    # every product below is written as rows += scalar * row, which vectorizes exactly
    Kt[:] = 0.0  # K_m L
    for c in range(k):
        for q in range(d):
            kq = K[n, c, q]
            for j in range(d):
                Kt[c, j] += kq * L[q, j]
    for j in range(d):
        for i in range(d):
            H[j, i] = AtT[j, i]
            H[j, d + i] = Qt[j, i]
        for c in range(k):
            kcj = Kt[c, j]
            for i in range(d):
                H[j, i] -= kcj * BtT[c, i]
    RK[:] = 0.0  # R K_m L
    for c in range(k):
        for c2 in range(k):
            rc = R[c, c2]
            for j in range(d):
                RK[c, j] += rc * Kt[c2, j]
    for j in range(d):
        for c in range(k):
            rcj = RK[c, j]
            for i in range(d):
                H[j, d + i] += rcj * Kt[c, i]


def _matvec_py(H, y, h, m):  # pragma: no cover
    """``h[i] = sum_j H[j, i] y[j]`` for ``i < m``, summed from ``0`` in the order ``j = 0, 1, ..``
    (as the lane kernel does), four columns ``j`` per pass over ``h`` (a quarter of the loads and
    stores of ``h``; the same additions in the same order, so the same bits)."""
    d = y.shape[0]
    for i in range(m):
        h[i] = 0.0
    j = 0
    while j + 4 <= d:
        y0, y1, y2, y3 = y[j], y[j + 1], y[j + 2], y[j + 3]
        for i in range(m):
            h[i] = (((h[i] + H[j, i] * y0) + H[j + 1, i] * y1) + H[j + 2, i] * y2) + H[j + 3, i] * y3
        j += 4
    while j < d:
        yj = y[j]
        for i in range(m):
            h[i] += H[j, i] * yj
        j += 1


def _one_rollout_py(M0, Z, idx, bound, costs, late, diverged, n, l, half, H, y, h):  # pragma: no cover
    """Rollout ``n`` with the closed-loop matrices ``H`` of its gain (:func:`_setup_py`)."""
    d = H.shape[0]
    z = idx[n]  # the noise path of rollout n
    for i in range(d):
        s = 0.0
        for j in range(d):
            s += M0[i, j] * Z[z, 0, j]
        y[i] = s
    _matvec(H, y, h, d)  # x_1 = F x_0 + w_0
    for i in range(d):
        y[i] = h[i] + Z[z, 1, i]
    total = 0.0
    second = 0.0
    bad = False
    for t in range(1, l + 1):
        _matvec(H, y, h, 2 * d)
        g = 0.0
        for i in range(d):
            g += y[i] * h[d + i]
        if not g <= bound:
            bad = True
            break
        total += g
        if t > half:
            second += g
        if t < l:
            for i in range(d):
                y[i] = h[i] + Z[z, t + 1, i]
    diverged[n] = bad
    if bad:
        costs[n] = np.inf
        late[n] = np.inf
    else:
        costs[n] = total / l
        late[n] = second / (l - half)


def _rollout_kernel_lanes_py(  # pragma: no cover
    AtT, BtT, Qt, R, L, K, M0, Z, idx, bound, costs, late, diverged
):
    """Same arithmetic as :func:`_rollout_kernel_py`, with ``_LANES`` rollouts advanced together
    so that the innermost loops run over rollouts (SIMD across rollouts: fast for small ``d``).
    Each rollout sees exactly the same sequence of floating-point operations, so the results are
    bit-identical to the per-rollout kernel."""
    N, k, d = K.shape
    l = Z.shape[1] - 1
    half = l // 2
    B = _LANES
    nblocks = (N + B - 1) // B
    for blk in prange(nblocks):
        n0 = blk * B
        nb = min(B, N - n0)
        Kt = np.empty((k, d), K.dtype)
        H = np.empty((d, 2 * d), K.dtype)
        RK = np.empty((k, d), K.dtype)
        HL = np.zeros((d, 2 * d, B), K.dtype)
        Y = np.zeros((d, B), K.dtype)
        h = np.zeros((2 * d, B), K.dtype)
        g = np.zeros(B)  # stage costs accumulate in float64 in every variant
        total = np.zeros(B)
        second = np.zeros(B)
        bad = np.zeros(B, dtype=np.bool_)
        for b in range(nb):
            _setup(AtT, BtT, Qt, R, L, K, n0 + b, Kt, H, RK)
            for j in range(d):
                for i in range(2 * d):
                    HL[j, i, b] = H[j, i]
            for i in range(d):
                s = 0.0
                for j in range(d):
                    s += M0[i, j] * Z[idx[n0 + b], 0, j]
                Y[i, b] = s
        # x_1 = F x_0 + w_0
        for i in range(d):
            for b in range(B):
                h[i, b] = 0.0
        for j in range(d):
            for i in range(d):
                for b in range(B):
                    h[i, b] += HL[j, i, b] * Y[j, b]
        for i in range(d):
            for b in range(nb):
                Y[i, b] = h[i, b] + Z[idx[n0 + b], 1, i]
        for t in range(1, l + 1):
            for i in range(2 * d):
                for b in range(B):
                    h[i, b] = 0.0
            for j in range(d):
                for i in range(2 * d):
                    for b in range(B):
                        h[i, b] += HL[j, i, b] * Y[j, b]
            for b in range(B):
                g[b] = 0.0
            for i in range(d):
                for b in range(B):
                    g[b] += Y[i, b] * h[d + i, b]
            for b in range(nb):
                if bad[b]:
                    continue
                if not g[b] <= bound:
                    bad[b] = True
                    for i in range(2 * d):
                        h[i, b] = 0.0
                    continue
                total[b] += g[b]
                if t > half:
                    second[b] += g[b]
            if t < l:
                for i in range(d):
                    for b in range(nb):
                        Y[i, b] = h[i, b] + Z[idx[n0 + b], t + 1, i]
                for b in range(nb):
                    if bad[b]:
                        for i in range(d):
                            Y[i, b] = 0.0
        for b in range(nb):
            diverged[n0 + b] = bad[b]
            if bad[b]:
                costs[n0 + b] = np.inf
                late[n0 + b] = np.inf
            else:
                costs[n0 + b] = total[b] / l
                late[n0 + b] = second[b] / (l - half)


_setup = _setup_py  # replaced by the compiled versions in _compile
_one_rollout = _one_rollout_py
_same_gain = _same_gain_py
_matvec = _matvec_py


def kernel(name: str) -> Any:
    """The compiled kernel ``name`` (one of :data:`KERNELS`); compiles (or loads from numba's
    on-disk cache) all variants on first use. Raises ImportError if numba is missing."""
    if not _COMPILED:
        _compile()
    return _COMPILED[name]


class _JitOptions(TypedDict):
    """The keyword options shared by every ``njit`` call below (typed so that ``**opts`` matches
    numba's keyword parameters, not its positional ``signature_or_function``)."""

    cache: bool
    fastmath: bool
    nogil: bool


def _compile() -> None:
    from numba import njit, prange

    g = globals()
    g["prange"] = prange  # resolved by numba at compile time
    opts: _JitOptions = {"cache": True, "fastmath": False, "nogil": True}
    g["_setup"] = njit(inline="always", **opts)(_setup_py)
    g["_one_rollout"] = njit(inline="always", **opts)(_one_rollout_py)
    g["_same_gain"] = njit(inline="always", **opts)(_same_gain_py)
    g["_matvec"] = njit(inline="always", **opts)(_matvec_py)
    _COMPILED.update(
        rollout=njit(parallel=True, **opts)(_rollout_kernel_py),
        rollout_serial=njit(parallel=False, **opts)(_renamed(_rollout_kernel_py, "_serial")),
        lanes=njit(parallel=True, **opts)(_rollout_kernel_lanes_py),
        lanes_serial=njit(parallel=False, **opts)(_renamed(_rollout_kernel_lanes_py, "_serial")),
    )


def _renamed(f: Any, suffix: str) -> Any:
    """A copy of ``f`` under another qualified name.

    numba's on-disk cache keys an entry by the function's name, bytecode and signature, not by
    ``parallel=``: compiling one Python function both ways makes the two variants share one
    cache entry, and whichever was compiled first is loaded for both (the "parallel" kernel then
    ran on one thread). A distinct qualified name gives each variant its own cache file."""
    g = types.FunctionType(f.__code__, f.__globals__, f.__name__ + suffix, f.__defaults__, f.__closure__)
    g.__qualname__ = f.__qualname__ + suffix
    return g
