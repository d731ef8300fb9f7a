"""Per-rollout pieces of the Python-level rollout loop: the policy ``u_n = -K_n x_n`` and the
quadratic stage cost ``x_n^T Q x_n + u_n^T R u_n``.

Every rollout has its own gain, so numpy cannot do :func:`linear_policy` as one BLAS call; a
small numba loop does it (and the quadratic form, one pass instead of four numpy temporaries)
when numba is installed (compiled on first use, cached on disk), ``numpy.einsum`` otherwise.
The user's step function, the rest of :func:`lqr_meta_analysis.tasks.closed_loop_costs`, stays
plain Python / numpy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._lqr_kernels import HAVE_NUMBA

__all__ = ["linear_policy", "quadratic_rows"]

_COMPILED: dict[str, Any] = {}


def _policy_py(K: Any, x: Any, out: Any) -> None:  # pragma: no cover - compiled by numba
    N, k, d = K.shape
    for n in range(N):
        for j in range(k):
            s = 0.0
            for i in range(d):
                s += K[n, j, i] * x[n, i]
            out[n, j] = -s


def _quadratic_py(x: Any, Q: Any, u: Any, R: Any, out: Any) -> None:  # pragma: no cover - numba
    N, d = x.shape
    k = u.shape[1]
    for n in range(N):
        s = 0.0
        for i in range(d):
            h = 0.0
            for j in range(d):
                h += Q[i, j] * x[n, j]
            s += x[n, i] * h
        for i in range(k):
            h = 0.0
            for j in range(k):
                h += R[i, j] * u[n, j]
            s += u[n, i] * h
        out[n] = s


def _compiled(name: str) -> Any:
    if not _COMPILED:
        from numba import njit

        _COMPILED["policy"] = njit(cache=True, nogil=True, fastmath=False)(_policy_py)
        _COMPILED["quadratic"] = njit(cache=True, nogil=True, fastmath=False)(_quadratic_py)
    return _COMPILED[name]


def linear_policy(K: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``-K[n] @ x[n]`` for every ``n``: ``K`` of shape ``(N, k, d)``, ``x`` ``(N, d)`` -> ``(N, k)``."""
    if not HAVE_NUMBA:
        return -np.einsum("nkd,nd->nk", K, x)
    out = np.empty((K.shape[0], K.shape[1]))
    _compiled("policy")(K, x, out)
    return out


def quadratic_rows(
    x: NDArray[np.float64], Q: NDArray[np.float64], u: NDArray[np.float64], R: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``x[n]^T Q x[n] + u[n]^T R u[n]`` for every ``n`` (shape ``(N,)``)."""
    if not HAVE_NUMBA:
        return np.einsum("ni,ni->n", x @ Q, x) + np.einsum("ni,ni->n", u @ R, u)
    out = np.empty(x.shape[0])
    _compiled("quadratic")(x, Q, u, R, out)
    return out
