"""Validators shared by every public routine (one per kind of check).

Symmetry is judged relative to the matrix size as in :func:`scipy.linalg.solve_discrete_are`:
``norm(M - M.T, 1) <= 100 * spacing(norm(M, 1))`` fails only for asymmetry well above
rounding; we use a slightly looser ``SYMMETRY_RTOL`` so that matrices written to JSON with 17
significant digits and read back still pass.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import DefinitenessError, NonFiniteError, ShapeError, SymmetryError

#: Relative tolerance for symmetry, ``||M - M^T||_1 <= SYMMETRY_RTOL * ||M||_1``.
SYMMETRY_RTOL = 1e-10
#: Relative tolerance for semidefiniteness, ``lambda_min >= -PSD_RTOL * ||M||_2``.
PSD_RTOL = 1e-12


def _label(system: str | None, matrix: str) -> str:
    return f"system {system!r}: {matrix}" if system is not None else matrix


def as_matrix(
    value: ArrayLike, matrix: str, *, system: str | None = None, shape: tuple[int, int] | None = None
) -> NDArray[np.float64]:
    """Return ``value`` as a finite 2-D float64 array, optionally of a given shape."""
    label = _label(system, matrix)
    try:
        M = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{label} is not a numeric array ({exc})") from None
    if M.ndim == 0 and shape == (1, 1):
        M = M.reshape(1, 1)
    if M.ndim != 2:
        raise ShapeError(f"{label} must be a 2-D array, got {M.ndim}-D with shape {M.shape}")
    if shape is not None and M.shape != shape:
        raise ShapeError(f"{label} has shape {M.shape}, expected {shape}")
    if not np.all(np.isfinite(M)):
        raise NonFiniteError(f"{label} (shape {M.shape}) contains NaN or Inf")
    return M


def check_symmetric(M: NDArray[np.float64], matrix: str, *, system: str | None = None) -> None:
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.linalg.norm(M, 1)
        asym = np.linalg.norm(M - M.T, 1)
    if not (np.isfinite(norm) and np.isfinite(asym)):
        raise NonFiniteError(
            f"{_label(system, matrix)} (shape {M.shape}) has entries so large that its norm overflows"
        )
    with np.errstate(over="ignore"):  # spacing(max float) overflows to inf: drop that term then
        spacing = np.spacing(norm)
    tol = SYMMETRY_RTOL * norm + (100 * spacing if np.isfinite(spacing) else 0.0)
    if asym > tol:
        raise SymmetryError(
            f"{_label(system, matrix)} (shape {M.shape}) must be symmetric, "
            f"but ||M - M^T||_1 = {asym:.3g} with ||M||_1 = {norm:.3g}"
        )


def check_definite(
    M: NDArray[np.float64], matrix: str, *, system: str | None = None, strict: bool
) -> float:
    """Check (semi)definiteness of a symmetric matrix; return its smallest eigenvalue."""
    w = np.linalg.eigvalsh(M)
    lam_min = float(w[0])
    scale = float(np.max(np.abs(w))) if w.size else 0.0
    if strict:
        ok = lam_min > PSD_RTOL * scale and lam_min > 0.0
        kind = "positive definite"
    else:
        ok = lam_min >= -PSD_RTOL * scale
        kind = "positive semidefinite"
    if not ok:
        raise DefinitenessError(
            f"{_label(system, matrix)} (shape {M.shape}) must be {kind}, "
            f"but its smallest eigenvalue is {lam_min:.3g}"
        )
    return lam_min


def as_gain(K: ArrayLike, k: int, d: int, *, system: str | None = None) -> NDArray[np.float64]:
    """Return ``K`` as a finite float64 array of shape ``(k, d)`` (``u = -K x``)."""
    return as_matrix(K, "gain K", system=system, shape=(k, d))
