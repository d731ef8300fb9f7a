"""Independent numpy re-check of a common stabilizer certificate (Assumption 1.1).

Nothing here calls a solver: a claimed gain ``K`` and per-system Lyapunov matrices ``P_i`` are
checked with eigenvalues, Cholesky factorizations and residuals only. Every certified result of
:mod:`lqr_meta_analysis.certify` passes through :func:`verify_common_stabilizer`.

The Lyapunov test: for ``A_K = A - B K`` and ``P = P^T``,

.. math:: P \\succ 0,\\quad P - A_K^T P A_K \\succ 0 \\;\\Longrightarrow\\; \\rho(A_K) < 1,

and ``gamma^2 P - A_K^T P A_K \\succeq 0`` with ``P \\succ 0`` gives ``rho(A_K) <= gamma``
(``||P^{1/2} A_K P^{-1/2}||_2 <= gamma``). Strict inequalities are checked as Cholesky of the
matrix minus ``margin * ||P||_2 * I``; the relative margin is chosen above the rounding error of
forming ``P - A_K^T P A_K`` in floating point (about ``d * eps * ||A_K||^2 ||P||``), so a
successful factorization is not an artifact of rounding for moderately conditioned data.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.linalg import SteinSolver
from .._core.validation import as_gain, as_matrix, check_symmetric
from .._core.values import fields_jsonable, to_jsonable
from ..errors import SymmetryError
from ..systems import as_system_set

__all__ = [
    "SystemVerification",
    "Verification",
    "verify_common_stabilizer",
    "lyapunov_certificates",
    "decay_rate_of",
]


@dataclass(frozen=True)
class SystemVerification:
    """The numpy re-check of one system at a gain ``K`` (a row of :attr:`Verification.per_system`).

    Attributes
    ----------
    name : str
    rho : float
        ``rho(A - B K)``.
    P_eig_min, P_eig_max : float or None
        Eigenvalue range of the (symmetrized) ``P``; None when there is no ``P`` (``rho >= 1``
        and none was given).
    decrease_eig_min : float or None
        Smallest eigenvalue of ``P - A_K^T P A_K`` (absolute).
    decrease_eig_min_rel : float or None
        The same divided by ``||P||_2``.
    lyapunov_residual : float or None
        Relative residual of the Stein equation when ``P`` was computed here, else None.
    chol_P, chol_decrease : bool
        Cholesky of ``P - m ||P|| I`` and of ``P - A_K^T P A_K - m ||P|| I`` succeeded.
    decay_rate : float or None
        ``||P^{1/2} A_K P^{-1/2}||_2`` (the smallest ``gamma`` with ``A_K^T P A_K <= gamma^2 P``).
    chol_gamma : bool or None
        Cholesky of ``gamma^2 P - A_K^T P A_K - m ||P|| I`` succeeded (None when no ``gamma``).
    """

    name: str
    rho: float
    P_eig_min: float | None
    P_eig_max: float | None
    decrease_eig_min: float | None
    decrease_eig_min_rel: float | None
    lyapunov_residual: float | None
    chol_P: bool
    chol_decrease: bool
    decay_rate: float | None
    chol_gamma: bool | None

    def to_dict(self) -> dict[str, Any]:
        return fields_jsonable(self)


@dataclass(frozen=True)
class Verification:
    """Result of :func:`verify_common_stabilizer`.

    Attributes
    ----------
    ok : bool
        Every check passed (``reasons`` is empty).
    max_rho : float
        ``max_i rho(A_i - B_i K)``.
    margin : float
        Relative Cholesky margin ``m`` used.
    gamma : float or None
        Decay rate checked, if any.
    reasons : tuple of str
        One line per failed check, naming the system.
    per_system : tuple of SystemVerification
    """

    ok: bool
    max_rho: float
    margin: float
    gamma: float | None
    reasons: tuple[str, ...]
    per_system: tuple[SystemVerification, ...]

    @property
    def rho(self) -> tuple[float, ...]:
        """``rho(A_i - B_i K)`` per system."""
        return tuple(r.rho for r in self.per_system)

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "max_rho": to_jsonable(self.max_rho),
            "margin": self.margin,
            "gamma": to_jsonable(self.gamma),
            "reasons": list(self.reasons),
            "per_system": [r.to_dict() for r in self.per_system],
        }


def _chol_ok(M: NDArray[np.float64]) -> bool:
    try:
        np.linalg.cholesky(0.5 * (M + M.T))
    except np.linalg.LinAlgError:
        return False
    return True


def lyapunov_certificates(
    A_Ks: Sequence[NDArray[np.float64]], *, gamma: float = 1.0
) -> list[NDArray[np.float64]] | None:
    """Per-system ``P_i`` solving ``P = (A_K/gamma)^T P (A_K/gamma) + I`` (None if some rho >= gamma).

    Then ``A_K^T P A_K = gamma^2 (P - I) \\prec gamma^2 P``, the scaled Lyapunov certificate of
    ``rho(A_K) < gamma``.

    Paper: Assumption 1 (a Lyapunov equation of the form of eq. (xgramian) per system).
    """
    out = []
    for F in A_Ks:
        G = F / gamma
        if not np.max(np.abs(np.linalg.eigvals(G))) < 1.0:
            return None
        P = SteinSolver(G).solve(np.eye(F.shape[0]), transpose=True)
        out.append(0.5 * (P + P.T))
    return out


def decay_rate_of(A_K: NDArray[np.float64], P: NDArray[np.float64]) -> float:
    """Smallest ``gamma`` with ``A_K^T P A_K <= gamma^2 P``: ``||P^{1/2} A_K P^{-1/2}||_2``.

    Paper: Assumption 1 (the contraction factor a Lyapunov matrix certifies).
    """
    L = np.linalg.cholesky(0.5 * (P + P.T))  # P = L L^T
    M = np.linalg.solve(L, (A_K.T @ L)).T  # = L^T A_K L^{-T}, similar to P^{1/2} A_K P^{-1/2}
    return float(np.linalg.norm(M, 2))


def verify_common_stabilizer(
    systems,
    K: ArrayLike,
    P: ArrayLike | Sequence[ArrayLike] | None = None,
    *,
    margin: float = 1e-9,
    gamma: float | None = None,
) -> Verification:
    """Re-check that ``K`` stabilizes every system, with Lyapunov matrices, in numpy only.

    Paper: Assumption 1.1 (a common stabilizer of every system), checked without a solver.

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    K : array_like, shape (k, d)
        Claimed common stabilizer (``u = -K x``).
    P : array_like or sequence of array_like, optional
        One common ``P`` (shape (d, d)) or one ``P_i`` per system. Default: ``P_i`` solving the
        Stein equation ``P = A_K^T P A_K + I`` for each system (when ``rho(A_K) < 1``).
    margin : float, optional
        Relative margin of the strict inequalities: Cholesky of ``P_i - margin ||P_i|| I`` and of
        ``P_i - A_K^T P_i A_K - margin ||P_i|| I`` must succeed.
    gamma : float, optional
        Also check the decay-rate certificate ``gamma^2 P_i - A_K^T P_i A_K - margin ||P_i|| I
        >= 0`` (Cholesky), i.e. ``rho(A_Ki) <= gamma``.

    Returns
    -------
    Verification
        ``ok``, ``max_rho``, ``margin``, ``gamma``, ``reasons`` (failures) and one
        :class:`SystemVerification` per system. A given ``P_i`` that is not symmetric (relative
        test of :func:`~lqr_meta_analysis._core.validation.check_symmetric`) is a failure reason.

    Examples
    --------
    >>> from lqr_meta_analysis import LQRSystem
    >>> v = verify_common_stabilizer([LQRSystem([[0.5]], [[1.0]])], [[0.0]])
    >>> v.ok, v.per_system[0].rho
    (True, 0.5)
    """
    S = as_system_set(systems)
    K = as_gain(K, S.k, S.d)
    margin = float(margin)
    if not (np.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin must be finite and >= 0, got {margin!r}")
    n, d = len(S), S.d
    if P is None:
        Ps: list | None = None
    else:
        arr = np.asarray(P, dtype=np.float64) if not isinstance(P, (list, tuple)) else None
        if arr is not None and arr.ndim == 2:
            Ps = [as_matrix(arr, "P", shape=(d, d))] * n
        else:
            # arr is None exactly when P is a list or tuple (of matrices)
            seq = list(cast("Sequence[ArrayLike]", P)) if arr is None else list(arr)
            if len(seq) != n:
                raise ValueError(f"P: {len(seq)} Lyapunov matrices for {n} systems")
            Ps = [as_matrix(M, "P_i", system=s.label, shape=(d, d)) for M, s in zip(seq, S, strict=True)]
    reasons: list[str] = []
    per: list[SystemVerification] = []
    I = np.eye(d)
    for i, s in enumerate(S):
        A_K = s.A - s.B @ K
        rho = float(np.max(np.abs(np.linalg.eigvals(A_K))))
        if not rho < 1.0:
            reasons.append(f"system {s.label!r}: rho(A - B K) = {rho:.6g} >= 1")
        residual = None
        if Ps is None:
            if rho < 1.0:
                Pi = SteinSolver(A_K).solve(I, transpose=True)
                Pi = 0.5 * (Pi + Pi.T)
                residual = float(
                    np.linalg.norm(Pi - A_K.T @ Pi @ A_K - I) / max(float(np.linalg.norm(Pi)), 1.0)
                )
            else:
                Pi = None
        else:
            Pi = Ps[i]
            try:
                check_symmetric(Pi, "P_i", system=s.label)
            except SymmetryError as exc:
                reasons.append(f"P_i is not symmetric: {exc}")
            Pi = 0.5 * (Pi + Pi.T)
        if Pi is None:
            per.append(SystemVerification(
                name=s.label, rho=rho, P_eig_min=None, P_eig_max=None, decrease_eig_min=None,
                decrease_eig_min_rel=None, lyapunov_residual=None, chol_P=False, chol_decrease=False,
                decay_rate=None, chol_gamma=None if gamma is None else False,
            ))
            continue
        w = np.linalg.eigvalsh(Pi)
        nP = float(max(abs(w[0]), abs(w[-1])))
        D = Pi - A_K.T @ Pi @ A_K
        wd = np.linalg.eigvalsh(0.5 * (D + D.T))
        chol_P = _chol_ok(Pi - margin * nP * I) and w[0] > 0
        chol_dec = _chol_ok(D - margin * nP * I)
        try:
            rate = decay_rate_of(A_K, Pi) if w[0] > 0 else None
        except np.linalg.LinAlgError:
            rate = None
        chol_g = None
        if gamma is not None:
            chol_g = _chol_ok(gamma**2 * Pi - A_K.T @ Pi @ A_K - margin * nP * I)
            if not chol_g:
                reasons.append(f"system {s.label!r}: gamma^2 P - A_K^T P A_K not > margin "
                               f"(gamma = {gamma:.6g})")
        if not chol_P:
            reasons.append(f"system {s.label!r}: P_i - margin ||P_i|| I is not positive definite")
        if not chol_dec:
            reasons.append(f"system {s.label!r}: P_i - A_K^T P_i A_K - margin ||P_i|| I "
                           "is not positive definite")
        per.append(SystemVerification(
            name=s.label, rho=rho, P_eig_min=float(w[0]), P_eig_max=float(w[-1]),
            decrease_eig_min=float(wd[0]), decrease_eig_min_rel=float(wd[0] / nP) if nP > 0 else None,
            lyapunov_residual=residual, chol_P=bool(chol_P), chol_decrease=bool(chol_dec),
            decay_rate=rate, chol_gamma=None if chol_g is None else bool(chol_g),
        ))
    return Verification(
        ok=not reasons,
        max_rho=max(r.rho for r in per),
        margin=margin,
        gamma=gamma,
        reasons=tuple(reasons),
        per_system=tuple(per),
    )
