"""Exact, model-based quantities of one ergodic LQR problem (Section III-A, Prop. 1).

For a gain ``K`` (shape ``(k, d)``, policy ``u = -K x``) with closed loop ``A_K = A - B K``
stable, ``P_K`` and ``Sigma_K`` solve

.. math::
    P_K = Q + K^T R K + A_K^T P_K A_K, \\qquad \\Sigma_K = \\Psi + A_K \\Sigma_K A_K^T,

the ergodic cost is ``J(K) = Tr(P_K Psi) = Tr((Q + K^T R K) Sigma_K)`` and its gradient is
``grad J(K) = 2 E_K Sigma_K`` with ``E_K = (R + B^T P_K B) K - B^T P_K A``.

Every function validates ``K`` and raises :class:`~lqr_meta_analysis.errors.NotStabilizingError`
(with ``rho`` in the message) for a gain that is not stabilizing, instead of returning the
meaningless solution of a Lyapunov equation with an unstable ``A_K``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from ._core.linalg import SteinSolver, spectral_radius_of
from ._core.validation import as_gain
from .errors import NotStabilizableError, NotStabilizingError, ShapeError
from .systems import LQRSystem

__all__ = [
    "ClosedLoop",
    "evaluate",
    "evaluate_clearly_stable",
    "spectral_radius",
    "is_stabilizing",
    "lyapunov",
    "cost",
    "gradient",
    "hessian_vector_product",
    "hessian",
    "hessian_norm",
    "optimal_gain",
    "optimal_cost",
    "expected_rollout_cost",
]


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """Exact quantities of ``system`` at a stabilizing gain ``K`` (computed once, reused).

    Attributes
    ----------
    K, A_K : ndarray
        The gain and the closed loop ``A - B K``.
    rho : float
        Spectral radius of ``A_K`` (< 1).
    P, Sigma : ndarray
        ``P_K`` and ``Sigma_K`` of Prop. 1.
    E : ndarray
        ``E_K = (R + B^T P_K B) K - B^T P_K A``.
    lyap : SteinSolver
        Factorization of ``A_K`` reused for the Lyapunov equations of derivatives.
    cost : float
        ``J(K) = Tr(P_K Psi)``.
    gradient : ndarray
        ``grad J(K) = 2 E_K Sigma_K``.
    """

    system: LQRSystem
    K: NDArray[np.float64]
    A_K: NDArray[np.float64]
    rho: float
    P: NDArray[np.float64]
    Sigma: NDArray[np.float64]
    E: NDArray[np.float64]
    lyap: SteinSolver
    cost: float
    gradient: NDArray[np.float64]


def _gain(system: LQRSystem, K: ArrayLike) -> NDArray[np.float64]:
    return as_gain(K, system.k, system.d, system=system.name)


def _require_stable(system: LQRSystem, A_K: NDArray[np.float64], what: str = "gain K") -> float:
    rho = spectral_radius_of(A_K)
    if not rho < 1.0:
        raise NotStabilizingError(
            f"system {system.label!r}: {what} is not stabilizing, rho(A - B K) = {rho:.6g} >= 1",
            system=system.name,
            rho=rho,
        )
    return rho


def evaluate(system: LQRSystem, K: ArrayLike, *, what: str = "gain K") -> ClosedLoop:
    """All exact first-order quantities of Prop. 1 at ``K`` in one pass.

    Parameters
    ----------
    system : LQRSystem
    K : array_like, shape (k, d)
    what : str, optional
        How to name ``K`` in the error message (e.g. ``"adapted gain K - eta grad J(K)"``).

    Returns
    -------
    ClosedLoop

    Raises
    ------
    NotStabilizingError
        If ``rho(A - B K) >= 1``.
    """
    K = _gain(system, K)
    A_K = system.A - system.B @ K
    rho = _require_stable(system, A_K, what)
    return _closed_loop(system, K, A_K, rho, SteinSolver(A_K))


def _closed_loop(
    system: LQRSystem, K: NDArray[np.float64], A_K: NDArray[np.float64], rho: float, lyap: SteinSolver
) -> ClosedLoop:
    """The :class:`ClosedLoop` at a stabilizing ``K`` from ``A_K``, ``rho`` and its Stein solver."""
    B, R = system.B, system.R
    P = lyap.solve(system.Q + K.T @ R @ K, transpose=True)
    Sigma = lyap.solve(system.Psi)
    E = R @ K - B.T @ P @ A_K  # = (R + B^T P B) K - B^T P A
    J = float(np.sum(P * system.Psi))
    return ClosedLoop(system, K, A_K, rho, P, Sigma, E, lyap, J, 2.0 * E @ Sigma)


#: :func:`evaluate_clearly_stable` accepts the spectral radius from the Schur form of the Cayley
#: transform when it is below ``1 - SCHUR_RHO_MARGIN`` (far beyond the rounding of either
#: eigenvalue computation); closer to 1 it defers to :func:`evaluate`.
SCHUR_RHO_MARGIN = 1e-6


def _schur_rho(lyap: SteinSolver) -> float:
    """``max |lambda(F)|`` from the real Schur form ``T`` of ``M = (F - I)(F + I)^{-1}`` kept by the
    Stein solver: ``lambda = (1 + mu) / (1 - mu)`` for the eigenvalues ``mu = a + i y`` of ``T``
    (its diagonal ``a``, with ``y^2 = -b c`` in the standardized 2 x 2 blocks ``[[a, b], [c, a]]``),
    so ``|lambda|^2 = ((1 + a)^2 + y^2) / ((1 - a)^2 + y^2)``."""
    T = lyap.T
    a = np.diag(T)
    y2 = np.zeros_like(a)
    j = np.flatnonzero(np.diag(T, -1))  # a 2 x 2 block at rows j, j + 1
    y2[j] = y2[j + 1] = -(T[j, j + 1] * T[j + 1, j])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        lam2 = float(np.max(((1.0 + a) ** 2 + y2) / ((1.0 - a) ** 2 + y2)))
    return math.sqrt(lam2) if math.isfinite(lam2) else math.inf


def evaluate_clearly_stable(system: LQRSystem, K: ArrayLike, *, what: str = "gain K") -> ClosedLoop:
    """:func:`evaluate` without its eigenvalue computation where ``K`` is clearly stabilizing.

    The Stein solver's Schur form gives ``rho(A - B K)`` (:func:`_schur_rho`); when it is below
    ``1 - SCHUR_RHO_MARGIN`` every other field is :func:`evaluate`'s to the bit (the same
    computations) and ``rho`` agrees with it up to eigenvalue rounding; otherwise (or if the
    Cayley transform fails) this is :func:`evaluate` itself, with its ``NotStabilizingError``.
    For loops that only need ``rho < 1`` (line searches, descent paths); saves one
    eigenvalue computation (about a fifth of :func:`evaluate`) per gain.

    Paper: the quantities of Prop. 1 (Section III-A), as :func:`evaluate`.
    """
    Kg = _gain(system, K)
    A_K = system.A - system.B @ Kg
    try:
        lyap = SteinSolver(A_K)
    except (np.linalg.LinAlgError, ValueError):  # F + I singular, or not finite
        return evaluate(system, Kg, what=what)
    rho = _schur_rho(lyap)
    if not rho < 1.0 - SCHUR_RHO_MARGIN:
        return evaluate(system, Kg, what=what)
    return _closed_loop(system, Kg, A_K, rho, lyap)


def spectral_radius(system: LQRSystem, K: ArrayLike) -> float:
    """``rho(A - B K)``, the largest closed-loop eigenvalue modulus.

    Paper: Section III-A (``K`` is stable for system ``i`` iff ``rho(A_i - B_i K) < 1``).

    Examples
    --------
    >>> s = LQRSystem([[3.0]], [[4.0]])
    >>> spectral_radius(s, [[0.5]])
    1.0
    """
    K = _gain(system, K)
    return spectral_radius_of(system.A - system.B @ K)


def is_stabilizing(system: LQRSystem, K: ArrayLike) -> bool:
    """Whether ``rho(A - B K) < 1``.

    Paper: Section III-A (the stable set ``K_i = {K : rho(A_i - B_i K) < 1}``).
    """
    return spectral_radius(system, K) < 1.0


def lyapunov(system: LQRSystem, K: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(P_K, Sigma_K)`` from the two Lyapunov equations of Section III-A (eq. (1), Prop. 1).

    Raises
    ------
    NotStabilizingError
        If ``K`` is not stabilizing.

    Examples
    --------
    >>> s = LQRSystem([[0.5]], [[1.0]])
    >>> P, Sigma = lyapunov(s, [[0.0]])
    >>> float(P[0, 0]), float(Sigma[0, 0])  # 1 / (1 - 0.25)
    (1.3333333333333333, 1.3333333333333333)
    """
    cl = evaluate(system, K)
    return cl.P, cl.Sigma


def cost(system: LQRSystem, K: ArrayLike) -> float:
    """Ergodic cost ``J(K) = Tr(P_K Psi)`` (Prop. 1).

    For a scalar system, ``J = psi (q + r K^2) / (1 - (a - b K)^2)``.
    """
    return evaluate(system, K).cost


def gradient(system: LQRSystem, K: ArrayLike) -> NDArray[np.float64]:
    """Policy gradient of Prop. 1:

    .. math:: \\nabla J(K) = 2\\big((R + B^T P_K B) K - B^T P_K A\\big) \\Sigma_K = 2 E_K \\Sigma_K.
    """
    return evaluate(system, K).gradient


def _hvp(cl: ClosedLoop, V: NDArray[np.float64]) -> NDArray[np.float64]:
    s = cl.system
    B, A_K = s.B, cl.A_K
    W = V.T @ cl.E
    dP = cl.lyap.solve(W + W.T, transpose=True)  # dP = A_K^T dP A_K + V^T E + E^T V
    Z = B @ V @ cl.Sigma @ A_K.T
    dSigma = cl.lyap.solve(-(Z + Z.T))  # dS = A_K dS A_K^T - B V S A_K^T - A_K S V^T B^T
    RBPB = s.R + B.T @ cl.P @ B
    return 2.0 * (RBPB @ V @ cl.Sigma - B.T @ dP @ A_K @ cl.Sigma + cl.E @ dSigma)


def hessian_vector_product(
    system: LQRSystem, K: ArrayLike, V: ArrayLike, *, at: ClosedLoop | None = None
) -> NDArray[np.float64]:
    """Exact directional derivative of the gradient, ``d/dt grad J(K + t V)`` at ``t = 0``.

    Differentiating Prop. 1 along ``V`` gives

    .. math::
        \\nabla^2 J(K)[V] = 2\\big((R + B^T P_K B) V \\Sigma_K - B^T P'_V A_K \\Sigma_K
        + E_K \\Sigma'_V\\big),

    where ``P'_V = A_K^T P'_V A_K + V^T E_K + E_K^T V`` and
    ``Sigma'_V = A_K Sigma'_V A_K^T - B V Sigma_K A_K^T - A_K Sigma_K V^T B^T``.

    Parameters
    ----------
    system : LQRSystem
    K, V : array_like, shape (k, d)
    at : ClosedLoop, optional
        Precomputed :func:`evaluate` at ``K`` (saves two Lyapunov solves).
    """
    cl = at if at is not None else evaluate(system, K)
    V = np.asarray(V, dtype=np.float64)
    if V.shape != cl.K.shape:
        raise ShapeError(f"system {system.label!r}: direction V has shape {V.shape}, expected {cl.K.shape}")
    return _hvp(cl, V)


def hessian(system: LQRSystem, K: ArrayLike, *, at: ClosedLoop | None = None) -> NDArray[np.float64]:
    """The Hessian of ``J`` as a ``(k d, k d)`` matrix acting on row-major ``K.ravel()``.

    Column ``j`` is ``hessian_vector_product(system, K, e_j)``; the result is symmetrized
    (the asymmetry of the unsymmetrized matrix is at rounding level, see the tests).

    Paper: ``nabla^2 J_i(K)`` in eq. (refinedgrad), bounded by Lemma 3.
    """
    cl = at if at is not None else evaluate(system, K)
    k, d = cl.K.shape
    n = k * d
    H = np.empty((n, n))
    E = np.zeros(n)
    for j in range(n):
        E[j] = 1.0
        H[:, j] = _hvp(cl, E.reshape(k, d)).ravel()
        E[j] = 0.0
    return 0.5 * (H + H.T)


#: Largest ``k d`` for which :func:`hessian_norm` builds the dense Hessian; above it, Lanczos.
HESSIAN_DENSE_MAX = 100
#: Relative residual at which the Lanczos iteration of :func:`hessian_norm` stops.
LANCZOS_RTOL = 1e-10


def _lanczos_norm(apply, n: int, *, rtol: float = LANCZOS_RTOL, max_iter: int = 300) -> float:
    """``max |lambda|`` of a symmetric operator by Lanczos with full reorthogonalization.

    Deterministic start (``ones / sqrt(n)`` plus a fixed ramp, so no eigenvector is orthogonal
    to it by symmetry); stops when the extreme Ritz value ``theta`` has residual
    ``|beta_m s_m| <= rtol |theta|`` (an eigenvalue lies within that of ``theta``; Ritz values
    never exceed the spectrum, so ``|theta|`` approaches ``max |lambda|`` from below).
    """
    q = np.ones(n) + np.linspace(0.0, 1.0, n)
    q /= np.linalg.norm(q)
    Qs = np.empty((min(max_iter, n) + 1, n))
    Qs[0] = q
    alpha: list[float] = []
    beta: list[float] = []
    theta = 0.0
    for m in range(min(max_iter, n)):
        w = apply(Qs[m])
        alpha.append(float(Qs[m] @ w))
        w -= Qs[: m + 1].T @ (Qs[: m + 1] @ w)  # full reorthogonalization, twice
        w -= Qs[: m + 1].T @ (Qs[: m + 1] @ w)
        b = float(np.linalg.norm(w))
        T = np.diag(alpha) + np.diag(beta, 1) + np.diag(beta, -1)
        ev, S = np.linalg.eigh(T)
        j = int(np.argmax(np.abs(ev)))
        theta = float(abs(ev[j]))
        if b * abs(S[-1, j]) <= rtol * theta or b <= 1e-300:
            break
        beta.append(b)
        Qs[m + 1] = w / b
    return theta


def hessian_norm(system: LQRSystem, K: ArrayLike, *, at: ClosedLoop | None = None) -> float:
    """Operator (spectral) norm ``||nabla^2 J(K)||`` of the Hessian matrix (Lemma 3).

    For ``k d <= HESSIAN_DENSE_MAX`` from the eigenvalues of the dense :func:`hessian`; above,
    by Lanczos on Hessian-vector products (:func:`hessian_vector_product`), to relative residual
    ``LANCZOS_RTOL`` (tens of products instead of ``k d``; tested against the dense value).
    """
    cl = at if at is not None else evaluate(system, K)
    k, d = cl.K.shape
    if k * d <= HESSIAN_DENSE_MAX:
        return float(np.max(np.abs(np.linalg.eigvalsh(hessian(system, K, at=cl)))))
    return _lanczos_norm(lambda v: _hvp(cl, v.reshape(k, d)).ravel(), k * d)


def optimal_gain(system: LQRSystem) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(K*, P*)`` from the discrete algebraic Riccati equation (Section III-A):

    .. math:: P^* = Q + A^T P^* A - A^T P^* B (R + B^T P^* B)^{-1} B^T P^* A,\\quad
              K^* = (R + B^T P^* B)^{-1} B^T P^* A.

    Raises
    ------
    NotStabilizableError
        If the DARE has no stabilizing solution.
    """
    A, B, Q, R = system.A, system.B, system.Q, system.R
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NotStabilizableError(
            f"system {system.label!r}: the DARE has no stabilizing solution "
            f"((A, B) not stabilizable or (Q, A) not detectable): {exc}"
        ) from None
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    rho = spectral_radius_of(A - B @ K)
    if not (np.all(np.isfinite(P)) and rho < 1.0):
        raise NotStabilizableError(
            f"system {system.label!r}: the DARE solution is not stabilizing (rho = {rho:.6g})"
        )
    return K, P


def optimal_cost(system: LQRSystem) -> float:
    """``J* = Tr(P* Psi)``, the optimal ergodic cost.

    Paper: Section III-A (``J_i(K_i*)``, with ``P*`` from the discrete algebraic Riccati equation).
    """
    _, P = optimal_gain(system)
    return float(np.sum(P * system.Psi))


def expected_rollout_cost(system: LQRSystem, K: ArrayLike, horizon: int) -> float:
    """Exact expectation of Algorithm 1's estimate ``(1/l) sum_{t=1}^{l} g_t``.

    With ``x_0 ~ N(0, Sigma0)``, ``x_{t+1} = A_K x_t + w_t`` and ``g_t = x_t^T (Q + K^T R K) x_t``,
    ``E g_t = Tr((Q + K^T R K) S_t)`` where ``S_0 = Sigma0`` and ``S_t = A_K S_{t-1} A_K^T + Psi``.
    The sum starts at ``t = 1`` as in the paper (the cost of ``x_0`` is not counted).
    Defined for any ``K``, stabilizing or not; returns ``inf`` if the sum overflows.
    As ``horizon -> inf`` it converges to :func:`cost` when ``K`` is stabilizing.
    """
    K = _gain(system, K)
    if int(horizon) != horizon or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    A_K = system.A - system.B @ K
    Q_K = system.Q + K.T @ system.R @ K
    S = system.Sigma0
    total = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(int(horizon)):
            S = A_K @ S @ A_K.T + system.Psi
            total += float(np.sum(Q_K * S))
    return total / horizon if np.isfinite(total) else float("inf")
