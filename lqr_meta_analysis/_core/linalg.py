"""Small dense linear-algebra kernels (pure numpy/scipy, no I/O)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dgees, dtrsyl

__all__ = ["SteinSolver", "real_schur", "stein", "spectral_radius_of"]

#: Relative residual above which :class:`SteinSolver` applies one step of iterative refinement.
REFINE_RTOL = 1e-13
#: ``dgees`` workspace size by matrix order (its workspace query depends on the order only).
_GEES_LWORK: dict[int, int] = {}
_amax = np.maximum.reduce  # ``ndarray.max`` without its Python wrapper (the same reduction)


def spectral_radius_of(F: NDArray[np.float64]) -> float:
    """``max |lambda_i(F)|``."""
    return float(np.max(np.abs(np.linalg.eigvals(F))))


def _no_sort(wr: float, wi: float) -> None:
    return None


def real_schur(M: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Real Schur form ``M = U T U^T`` (``T`` quasi-upper-triangular, ``U`` orthogonal).

    ``scipy.linalg.schur(M, output="real")`` to the bit: the same LAPACK call (``dgees``, no
    sorting) with the same workspace size (its query, cached by order), the same errors
    (``ValueError`` for a non-finite ``M``, ``LinAlgError`` if the QR algorithm fails), without
    the wrapper's per-call overhead (about a quarter of the call at ``n = 20``).
    """
    n = M.shape[0]
    if M.ndim != 2 or M.shape[1] != n:
        raise ValueError(f"real_schur: expected a square matrix, got shape {M.shape}")
    if not np.isfinite(M).all():
        raise ValueError("array must not contain infs or NaNs")
    if n == 0:
        return np.empty((0, 0)), np.empty((0, 0))
    lwork = _GEES_LWORK.get(n)
    if lwork is None:
        lwork = _GEES_LWORK[n] = int(dgees(_no_sort, M, lwork=-1)[-2][0].real)
    T, _sdim, _wr, _wi, U, _work, info = dgees(_no_sort, M, lwork=lwork)
    if info < 0:  # pragma: no cover - argument error in LAPACK call
        raise ValueError(f"illegal value in {-info}-th argument of internal gees")
    if info > 0:
        raise np.linalg.LinAlgError("Schur form not found. Possibly ill-conditioned.")
    return T, U


class SteinSolver:
    """Solve ``X = F X F^T + C`` and ``X = F^T X F + C`` for many ``C`` with one factorization.

    The Cayley transform ``M = (F - I)(F + I)^{-1}`` (so ``F = (I - M)^{-1}(I + M)``) turns the
    Stein equation into the continuous Lyapunov equation

    .. math:: M X + X M^T = -\\tfrac12 (I - M) C (I - M)^T,

    which is solved by Bartels-Stewart (``dtrsyl``) on one real Schur form of ``M`` that is
    reused for every right-hand side and for the transposed equation. Each solution is checked
    by its residual and refined once if the relative residual exceeds ``REFINE_RTOL``
    (this restores accuracy when ``F`` has eigenvalues close to ``-1``).

    Parameters
    ----------
    F : ndarray, shape (n, n)
        Schur stable (``rho(F) < 1``); checked by the caller.
    """

    def __init__(self, F: NDArray[np.float64]) -> None:
        n = F.shape[0]
        I = np.eye(n)
        self.F = F
        M = np.linalg.solve((F + I).T, (F - I).T).T  # (F - I)(F + I)^{-1}
        self.T, self.U = real_schur(M)
        self.IM = I - M

    def _solve_once(self, C: NDArray[np.float64], transpose: bool) -> NDArray[np.float64]:
        U, IM = self.U, self.IM
        if transpose:  # M^T X + X M = -1/2 (I - M)^T C (I - M)
            rhs = -0.5 * (U.T @ (IM.T @ C @ IM) @ U)
            Y, scale, info = dtrsyl(self.T, self.T, rhs, trana="T", tranb="N")
        else:  # M X + X M^T = -1/2 (I - M) C (I - M)^T
            rhs = -0.5 * (U.T @ (IM @ C @ IM.T) @ U)
            Y, scale, info = dtrsyl(self.T, self.T, rhs, trana="N", tranb="T")
        if info < 0:  # pragma: no cover - argument error in LAPACK call
            raise RuntimeError(f"dtrsyl argument {-info} invalid")
        if scale != 1.0:  # dtrsyl scaled the solution down to avoid overflow
            Y = Y / scale
        return U @ Y @ U.T

    def solve(self, C: NDArray[np.float64], *, transpose: bool = False) -> NDArray[np.float64]:
        """``X`` with ``X = F X F^T + C`` (``transpose=False``) or ``X = F^T X F + C``."""
        F = self.F
        X = self._solve_once(C, transpose)
        FXF = F.T @ X @ F if transpose else F @ X @ F.T
        resid = C + FXF - X
        r, x = _amax(np.abs(resid), axis=None), _amax(np.abs(X), axis=None)
        # r > RTOL (x + max|C|), with max|C| only read when r > RTOL x (the same test: rounding
        # is monotonic, so RTOL x <= RTOL (x + max|C|))
        if r > REFINE_RTOL * x and r > REFINE_RTOL * (x + _amax(np.abs(C), axis=None)):
            X = X + self._solve_once(resid, transpose)
        if (C == C.T).all():  # symmetric right-hand side: symmetric solution
            X = 0.5 * (X + X.T)
        return X


def stein(F: NDArray[np.float64], C: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve the Stein (discrete Lyapunov) equation ``X = F X F^T + C`` for Schur-stable ``F``."""
    return SteinSolver(F).solve(C)
