"""Small dense linear-algebra kernels (pure numpy/scipy, no I/O)."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray
from scipy.linalg.lapack import dtrsyl

__all__ = ["SteinSolver", "stein", "spectral_radius_of"]

#: Relative residual above which :class:`SteinSolver` applies one step of iterative refinement.
REFINE_RTOL = 1e-13


def spectral_radius_of(F: NDArray[np.float64]) -> float:
    """``max |lambda_i(F)|``."""
    return float(np.max(np.abs(np.linalg.eigvals(F))))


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
        self.T, self.U = scipy.linalg.schur(M, output="real")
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
        return U @ (Y / scale) @ U.T

    def solve(self, C: NDArray[np.float64], *, transpose: bool = False) -> NDArray[np.float64]:
        """``X`` with ``X = F X F^T + C`` (``transpose=False``) or ``X = F^T X F + C``."""
        F = self.F
        X = self._solve_once(C, transpose)
        FXF = F.T @ X @ F if transpose else F @ X @ F.T
        resid = C + FXF - X
        if np.abs(resid).max() > REFINE_RTOL * (np.abs(X).max() + np.abs(C).max()):
            X = X + self._solve_once(resid, transpose)
        if np.array_equal(C, C.T):
            X = 0.5 * (X + X.T)
        return X


def stein(F: NDArray[np.float64], C: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve the Stein (discrete Lyapunov) equation ``X = F X F^T + C`` for Schur-stable ``F``."""
    return SteinSolver(F).solve(C)
