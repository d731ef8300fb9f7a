r"""Stability certificates from data that use the data's shape: robust LMIs over a matrix ellipsoid.

**The set of models consistent with the data.** For a task with ``Theta = [A, B]`` (``d x n``,
``n = d + k``), data give a *matrix ellipsoid*

.. math:: \mathcal E = \{\Theta : (\Theta - \widehat\Theta)\, W\, (\Theta - \widehat\Theta)^T
          \preceq C\}, \qquad W \succ 0 \ (n \times n),\ C \succeq 0 \ (d \times d),

that contains the true ``Theta`` with a stated probability (:class:`ModelSet`). Two sources:

* **identification** (:func:`model_set_from_identification`): least squares with the
  self-normalized bound of :mod:`lqr_meta_analysis.sysid.least_squares`. Row ``j`` of the error
  ``e_j = G^{-1} S_j`` obeys ``S_j^T (G + lambda I)^{-1} S_j <= beta_j^2``, i.e.
  ``e_j^T W e_j <= beta_j^2`` with ``W = G (G + lambda I)^{-1} G``, for every ``lambda`` of the
  grid at once with probability ``1 - delta``; hence ``E W E^T <= (sum_j beta_j^2) I``:
  ``C = gamma I``, ``gamma = sum_j beta_j^2``. **Row-wise** (``row_weights = p``, ``p_j > 0``,
  ``sum_j p_j = 1``): on the same event ``E W E^T <= diag(beta_j^2 / p_j)``. Proof: for any
  ``v``, ``v^T E W E^T v = ||sum_j v_j W^{1/2} e_j||^2 <= (sum_j |v_j| beta_j)^2
  = (sum_j sqrt(p_j) |v_j| beta_j / sqrt(p_j))^2 <= (sum_j p_j)(sum_j v_j^2 beta_j^2 / p_j)``
  (triangle inequality, then Cauchy-Schwarz). It holds for every ``p`` of the simplex at once,
  so ``p`` may be chosen after seeing the data, and several ``p`` tried, at no extra failure
  probability; ``p_j = beta_j^2 / gamma`` gives ``gamma I`` back. In the robust LMI below it
  is the S-procedure with one multiplier ``mu_j`` per row constraint ``e_j^T W e_j <=
  beta_j^2`` (the ``d`` bounds of Petersen's lemma sum to the LMI with this ``C``, at
  ``mu = 1 / sum_j mu_j^{-1}`` and ``p_j = mu / mu_j``), so a well-measured row (small
  ``beta_j``) is no longer charged the worst row's bound. The small-gain test of
  :mod:`~lqr_meta_analysis.certify.robust` keeps only the ball
  ``||E||_2^2 <= gamma / lambda_min(W)`` around the same estimate, i.e. the worst direction
  of ``W``; the Gram matrix of closed-loop data is strongly anisotropic, and the ellipsoid
  keeps every direction.
* **a known bound on the noise energy** (:func:`model_set_from_noise_bound`, van Waarde,
  Camlibel & Mesbahi 2022): data ``X_+ = Theta Z + W_-`` with ``Z = [X_-; U_-]`` and a noise
  matrix ``W_-`` with ``W_- W_-^T <= Phi``. The consistent ``Theta`` are exactly
  ``(Theta - Theta_hat) G (Theta - Theta_hat)^T <= C`` with ``G = Z Z^T``,
  ``Theta_hat = X_+ Z^T G^{-1}`` and ``C = Phi - X_+ (I - Z^T G^{-1} Z) X_+^T`` (complete the
  square). No probability is involved: the confidence is the user's confidence in ``Phi``.

**The robust LMI** (Petersen's lemma). For a gain ``K`` (``u = -K x``) and ``Y > 0`` write
``W_K = [Y; -K Y]`` (``n x d``), so ``(A - B K) Y = Theta W_K``. A Lyapunov matrix
``P = Y^{-1}`` works for every ``Theta`` of the ellipsoid, ``Y - Theta W_K Y^{-1} W_K^T Theta^T
> 0``, iff (Schur complement) ``[[Y, Theta W_K], [W_K^T Theta^T, Y]] > 0`` for every
``Theta = Theta_hat + C^{1/2} F W^{-1/2}``, ``||F|| <= 1`` (every ``Delta`` with
``Delta W Delta^T <= C`` has this form). The uncertain part is ``U F V + (U F V)^T`` with
``U = [C^{1/2}; 0]`` and ``V = [0, W^{-1/2} W_K]``, and Petersen's lemma (lossless for one
full block) makes it equivalent to ``N - mu U U^T - mu^{-1} V^T V > 0`` for some ``mu > 0``;
a Schur complement and the congruence ``diag(I, I, W^{1/2})`` give the LMI, linear in
``(Y, mu)`` for a given ``K``:

.. math:: M(K, Y, \mu) = \begin{bmatrix} Y - \mu C & \widehat\Theta W_K & 0 \\
          W_K^T \widehat\Theta^T & Y & W_K^T \\ 0 & W_K & \mu W \end{bmatrix} \succ 0 .

Then ``(A - B K)^T P (A - B K) < P`` for every ``[A, B]`` of the ellipsoid, so ``K`` stabilizes
all of them. **Analysis** (:func:`certify_gain_from_data`): one SDP per task for a given ``K``,
each task with its own ``Y_i``. **Synthesis** (:func:`synthesize_gain_from_data`): one SDP with
``Y`` and ``L = K Y`` shared by the tasks (``W_K = [Y; -L]`` is linear in them), a multiplier
``mu_i`` per task, ``K = L Y^{-1}``.

Every solve is re-checked: the matrices ``M_i`` are rebuilt in numpy from the solver's ``K``,
``Y_i``, ``mu_i`` and must pass a Cholesky factorization with the relative margin
:data:`RECHECK_RTOL`, and then, in exact rational arithmetic, the standalone checker's
fraction-free elimination (:func:`lqr_meta_analysis.certify.standalone.ellipsoid_failure`) on
rounded rationals; an inaccurate solve, a failed factorization or a solver error is
inconclusive, never certified.

Coverage: with ``delta_i`` the failure probability of task ``i``'s ellipsoid, a certificate
holds for the true systems with probability at least ``1 - sum_i delta_i`` (union bound).
For a task whose residual diagnostics flag nonlinearity the least-squares model is the best
linear fit at the excitation used, not the Jacobian, and the ellipsoid need not contain the
linearization: the verdict says so (:attr:`DataCertificate.covers`).

References
----------
H. J. van Waarde, M. K. Camlibel, M. Mesbahi, "From noisy data to feedback controllers:
nonconservative design via a matrix S-lemma", IEEE TAC 67(1), 2022. I. R. Petersen, "A
stabilization algorithm for a class of uncertain linear systems", Systems & Control Letters 8,
1987. J. Berberich, A. Koch, C. W. Scherer, F. Allgower, "Robust data-driven state-feedback
design", ACC 2020. Not from the Pan & Zhu paper; it certifies its Assumption 1.1 from data.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_gain, as_matrix, check_definite, check_symmetric
from .._core.values import to_jsonable
from ..errors import ShapeError, ValidationError
from ..sysid.least_squares import IdentificationRecord
from . import standalone
from ._lmi import _solve
from .proof import dyadic, fraction_str, symmetric_dyadic

__all__ = [
    "ModelSet",
    "identification_model_sets",
    "model_set_from_identification",
    "model_set_from_noise_bound",
    "robust_lmi_matrix",
    "robust_cost_scale",
    "EllipsoidMargin",
    "DataCertificate",
    "certify_gain_from_data",
    "synthesize_gain_from_data",
    "synthesize_gain_from_noise_bound",
    "prove_data_certificate",
    "recheck_margin",
    "RECHECK_RTOL",
    "LMI_MARGIN",
]

#: Relative margin of the numpy re-check: ``M - RECHECK_RTOL ||M||_2 I`` must factor (Cholesky),
#: far above the rounding error of forming ``M`` (``~ n eps ||M||``).
RECHECK_RTOL = 1e-9
#: The SDPs maximize ``t`` with ``M_i >= t I``; ``t`` must exceed this (with ``Y <= I``).
LMI_MARGIN = 1e-8
#: Norm cap on ``L`` in the synthesis, times ``1 + max_i ||Theta_hat_i||``: keeps the SDP bounded.
L_CAP = 1e3
#: The search of :func:`robust_cost_scale` asks for this margin, times ``1 + s ||F1|| + tau`` in
#: its normalized units (far above RECHECK_RTOL, so that its solution passes the numpy re-check).
SCALE_MARGIN = 1e-7
#: The search looks for an upper factor ``s <= 1 + SCALE_CAP``.
SCALE_CAP = 1e8
#: Relative precision of ``|s - 1|`` in that search (the factor returned is on the safe side).
SCALE_RTOL = 1e-2
#: Golden-section steps of the multiplier ``tau`` per value of ``s``.
SCALE_TAU_ITERS = 40
#: Significant bits of the rounded ``K``, ``Y_i``, ``mu_i`` tried by the exact proof (then the floats).
PROOF_BITS = (30, 44, None)


@dataclass(frozen=True, eq=False)
class ModelSet:
    """The linear models ``Theta = [A, B]`` consistent with one task's data (module docstring).

    Attributes
    ----------
    name : str
    Theta_hat : ndarray, shape (d, d + k)
        The center ``[A_hat, B_hat]``.
    W : ndarray, shape (d + k, d + k)
        The metric (positive definite).
    C : ndarray, shape (d, d)
        The size (positive semidefinite).
    confidence : float
        Probability that the true ``[A, B]`` is in the set (1 for a deterministic noise bound).
    source : str
        ``"identification"`` or ``"noise_bound"``.
    flagged : bool
        The residual diagnostics rejected the linear model (nonlinear task): the set is around
        the best linear fit at the excitation used.
    """

    name: str
    Theta_hat: NDArray[np.float64]
    W: NDArray[np.float64]
    C: NDArray[np.float64]
    confidence: float
    source: str
    flagged: bool = False

    def __post_init__(self) -> None:
        Th = as_matrix(self.Theta_hat, "Theta_hat", system=self.name)
        d, n = Th.shape
        if n <= d:
            raise ShapeError(
                f"system {self.name!r}: Theta_hat has shape {Th.shape}, expected (d, d + k), k >= 1"
            )
        W = as_matrix(self.W, "W", system=self.name, shape=(n, n))
        C = as_matrix(self.C, "C", system=self.name, shape=(d, d))
        check_symmetric(W, "W", system=self.name)
        check_symmetric(C, "C", system=self.name)
        check_definite(W, "W", system=self.name, strict=True)
        check_definite(C, "C", system=self.name, strict=False)
        if not 0 <= self.confidence <= 1:
            raise ValidationError(
                f"system {self.name!r}: confidence must be in [0, 1], got {self.confidence!r}"
            )
        object.__setattr__(self, "Theta_hat", Th)
        object.__setattr__(self, "W", 0.5 * (W + W.T))
        object.__setattr__(self, "C", 0.5 * (C + C.T))

    @property
    def d(self) -> int:
        return int(self.Theta_hat.shape[0])

    @property
    def k(self) -> int:
        return int(self.Theta_hat.shape[1] - self.Theta_hat.shape[0])

    @property
    def A_hat(self) -> NDArray[np.float64]:
        return self.Theta_hat[:, : self.d]

    @property
    def B_hat(self) -> NDArray[np.float64]:
        return self.Theta_hat[:, self.d :]

    def ball_radius(self) -> float:
        """``sqrt(lambda_max(C) / lambda_min(W))``: the smallest ``eps`` with the set inside the
        ball ``||[A, B] - Theta_hat||_2 <= eps`` (what the small-gain test would use)."""
        return math.sqrt(float(np.linalg.eigvalsh(self.C)[-1]) / float(np.linalg.eigvalsh(self.W)[0]))

    def contains(self, A: ArrayLike, B: ArrayLike) -> bool:
        """Whether ``[A, B]`` is in the set (``C - E W E^T`` has no negative eigenvalue)."""
        E = np.hstack([np.asarray(A, dtype=float), np.asarray(B, dtype=float)]) - self.Theta_hat
        S = self.C - E @ self.W @ E.T
        return bool(np.linalg.eigvalsh(0.5 * (S + S.T))[0] >= -1e-12 * max(1.0, np.abs(self.C).max()))

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "Theta_hat": to_jsonable(self.Theta_hat),
            "W": to_jsonable(self.W),
            "C": to_jsonable(self.C),
            "confidence": self.confidence,
            "source": self.source,
            "flagged": self.flagged,
            "ball_radius": self.ball_radius(),
        }


def model_set_from_identification(
    A_hat: ArrayLike,
    B_hat: ArrayLike,
    record: IdentificationRecord,
    *,
    name: str,
    row_weights: ArrayLike | None = None,
) -> ModelSet:
    """The ellipsoid of an identified model (module docstring): ``W = record.metric`` and
    ``C = record.gamma I``, or the row-wise ``C = diag(beta_j^2 / p_j)``, with the
    identification's confidence (the same event for every choice).

    ``record`` is the :class:`~lqr_meta_analysis.sysid.IdentificationRecord` of
    :func:`~lqr_meta_analysis.sysid.identify` (``Identification.record``) or of an identified
    systems file (:func:`~lqr_meta_analysis.io.load_identified`); its residual diagnostics set
    ``flagged``.

    Parameters
    ----------
    row_weights : array_like, shape (d,), optional
        Positive weights ``p`` (normalized to sum 1) of the row-wise set; needs
        ``record.row_gamma``. ``p = sqrt(row_gamma)`` (``p_j`` proportional to ``beta_j``) gives
        ``C = (sum_i beta_i) diag(beta_j)``.

    Examples
    --------
    Rows bounded by ``beta = (1, 0.1)``: the isotropic size ``1.01`` for both, the row-wise
    ``1.1`` and ``0.11`` (``p`` proportional to ``beta``).

    >>> rec = IdentificationRecord(eps=1.0, confidence=0.9, samples=10, metric=np.eye(3),
    ...                            gamma=1.01, row_gamma=np.array([1.0, 0.01]))
    >>> A, B = np.eye(2), np.ones((2, 1))
    >>> np.diag(model_set_from_identification(A, B, rec, name="S").C).round(4).tolist()
    [1.01, 1.01]
    >>> rows = model_set_from_identification(A, B, rec, name="S", row_weights=[1.0, 0.1])
    >>> np.diag(rows.C).round(4).tolist()
    [1.1, 0.11]
    """
    if record.metric is None or not math.isfinite(record.gamma):
        raise ValidationError(
            f"system {name!r}: the identification record has no ellipsoid (metric, gamma); "
            "identify again with this version (files of 0.1 store only eps)"
        )
    A = np.atleast_2d(np.asarray(A_hat, dtype=np.float64))
    d = A.shape[0]
    C = float(record.gamma) * np.eye(d)
    if row_weights is not None:
        if record.row_gamma is None:
            raise ValidationError(
                f"system {name!r}: the identification record has no row bounds (row_gamma) for a "
                "row-wise ellipsoid"
            )
        p = np.asarray(row_weights, dtype=np.float64).reshape(-1)
        if p.shape != (d,) or not (np.all(np.isfinite(p)) and np.all(p > 0)):
            raise ValidationError(
                f"system {name!r}: row_weights must be {d} positive finite numbers, got {p.tolist()}"
            )
        C = np.diag(np.asarray(record.row_gamma, dtype=np.float64) * (float(np.sum(p)) / p))
    return ModelSet(
        name=name,
        Theta_hat=np.hstack([A, np.atleast_2d(np.asarray(B_hat, dtype=np.float64))]),
        W=record.metric,
        C=C,
        confidence=float(record.confidence),
        source="identification",
        flagged=bool(record.diagnostics is not None and record.diagnostics.flagged),
    )


def identification_model_sets(
    A_hat: ArrayLike, B_hat: ArrayLike, record: IdentificationRecord, *, name: str
) -> tuple[ModelSet, ...]:
    """The sets a certificate tries for one identified task, in order: the isotropic ellipsoid,
    then (``d >= 2`` and ``record.row_gamma`` recorded) the row-wise ones with uniform ``p`` and
    with ``p`` proportional to ``beta``. All contain the true ``[A, B]`` on the same event (module
    docstring), so a gain certified over any of them holds at the record's confidence.

    On the lagged pendulum of :mod:`lqr_meta_analysis.examples.lagged_pendulum` (first row 100x
    better measured) uniform ``p`` certifies ``K0`` from 6 400-12 800 transitions a task, ``p``
    proportional to ``beta`` from 48 000, the isotropic set not within 400 000
    (``experiments/bench_row_ellipsoid.py``).
    """
    sets = [model_set_from_identification(A_hat, B_hat, record, name=name)]
    rows = record.row_gamma
    if rows is not None and rows.size >= 2 and bool(np.all(rows > 0)):
        sets += [model_set_from_identification(A_hat, B_hat, record, name=name, row_weights=p)
                 for p in (np.ones(rows.size), np.sqrt(rows))]
    return tuple(sets)


def model_set_from_noise_bound(
    x_minus: ArrayLike,
    u_minus: ArrayLike,
    x_plus: ArrayLike,
    Phi: ArrayLike,
    *,
    name: str,
    confidence: float = 1.0,
) -> ModelSet:
    """The models consistent with data and a noise energy bound ``W_- W_-^T <= Phi``.

    Parameters
    ----------
    x_minus : array_like, shape (d, T)
        States ``x_0 .. x_{T-1}`` as columns (``X_-`` of van Waarde et al.).
    u_minus : array_like, shape (k, T)
        Inputs ``u_0 .. u_{T-1}`` (``U_-``).
    x_plus : array_like, shape (d, T)
        Successor states ``x_1 .. x_T`` (``X_+``).
    Phi : array_like, shape (d, d)
        Bound on ``sum_t w_t w_t^T`` (positive definite), e.g. ``T sigma^2 I`` for a noise whose
        norm is known to stay below ``sigma``.
    confidence : float, optional
        Your confidence in ``Phi`` (1: it is a hard bound).

    Notes
    -----
    ``(X_+ - Theta Z)(X_+ - Theta Z)^T <= Phi`` expands, with ``G = Z Z^T`` and
    ``Theta_hat = X_+ Z^T G^{-1}``, to ``(Theta - Theta_hat) G (Theta - Theta_hat)^T <= C`` with
    ``C = Phi - X_+ (I - Z^T G^{-1} Z) X_+^T``: the noise model of van Waarde et al. (2022) with
    ``Phi_12 = 0``, ``Phi_22 = -I``, as a matrix ellipsoid. ``C`` not positive semidefinite means
    that no system explains the data within the bound.
    """
    Xm = np.atleast_2d(np.asarray(x_minus, dtype=np.float64))
    Um = np.atleast_2d(np.asarray(u_minus, dtype=np.float64))
    Xp = np.atleast_2d(np.asarray(x_plus, dtype=np.float64))
    d, T = Xm.shape
    if Xp.shape != (d, T) or Um.shape[1] != T:
        raise ShapeError(
            f"system {name!r}: x_minus {Xm.shape}, u_minus {Um.shape} and x_plus {Xp.shape} must be "
            "(d, T), (k, T) and (d, T)"
        )
    if not (np.all(np.isfinite(Xm)) and np.all(np.isfinite(Um)) and np.all(np.isfinite(Xp))):
        raise ValidationError(f"system {name!r}: the data contain NaN or Inf")
    P = as_matrix(Phi, "Phi", system=name, shape=(d, d))
    check_symmetric(P, "Phi", system=name)
    check_definite(P, "Phi", system=name, strict=True)
    Z = np.vstack([Xm, Um])
    G = Z @ Z.T
    w = np.linalg.eigvalsh(G)
    if not w[0] > 1e-12 * max(w[-1], 1e-300):
        raise ValidationError(
            f"system {name!r}: the data do not excite every direction of [x; u] (Z Z^T singular, "
            f"lambda_min = {w[0]:.3g}); add input excitation"
        )
    Theta_hat = np.linalg.solve(G, Z @ Xp.T).T
    R = Xp - Theta_hat @ Z  # residuals: X_+ (I - Z^T G^-1 Z)
    C = P - R @ R.T
    if np.linalg.eigvalsh(0.5 * (C + C.T))[0] < 0:
        raise ValidationError(
            f"system {name!r}: no linear system explains the data within the noise bound "
            f"(Phi - residuals residuals^T has eigenvalue {np.linalg.eigvalsh(0.5 * (C + C.T))[0]:.3g} < 0)"
        )
    return ModelSet(
        name=name,
        Theta_hat=np.asarray(Theta_hat, dtype=np.float64),
        W=G,
        C=0.5 * (C + C.T),
        confidence=float(confidence),
        source="noise_bound",
    )


def robust_lmi_matrix(model: ModelSet, K: ArrayLike, Y: ArrayLike, mu: float) -> NDArray[np.float64]:
    """``M(K, Y, mu)`` of the module docstring (symmetric, size ``2d + n``)."""
    d, n = model.d, model.d + model.k
    K = np.asarray(K, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    WK = np.vstack([Y, -K @ Y])
    TW = model.Theta_hat @ WK
    M = np.block(
        [
            [Y - mu * model.C, TW, np.zeros((d, n))],
            [TW.T, Y, WK.T],
            [np.zeros((n, d)), WK, mu * model.W],
        ]
    )
    return 0.5 * (M + M.T)


def _best_tau(h: Any, scale: float, hint: float) -> tuple[float, float]:
    """``(tau, h(tau))`` maximizing the concave ``h`` over ``tau >= 0`` (``hint`` first, then a
    bracket by factors of 4 from ``1e-9 scale``, ``scale`` that of ``h``, and golden section),
    returned as soon as ``h(tau) >= 0``."""
    if hint > 0:
        v = h(hint)
        if v >= 0:
            return hint, v
    best = (0.0, h(0.0))
    if best[1] >= 0:
        return best
    lo, mid, hi = 0.0, 0.0, 1e-9 * scale
    v_mid = best[1]
    while hi < 1e9 * scale:  # advance while h increases (beyond its rounding)
        v = h(hi)
        if v > best[1]:
            best = (hi, v)
        if v >= 0:
            return best
        if v < v_mid - 1e-12 * (scale + hi):
            break
        lo, mid, v_mid, hi = mid, hi, max(v, v_mid), 4.0 * hi
    invphi = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - invphi * (b - a), a + invphi * (b - a)
    vc, vd = h(c), h(d)
    for _ in range(SCALE_TAU_ITERS):
        best = max(best, (c, vc), (d, vd), key=lambda tv: tv[1])
        if best[1] >= 0:
            return best
        if vc >= vd:  # the maximum is in [a, d]
            b, d, vd = d, c, vc
            c = b - invphi * (b - a)
            vc = h(c)
        else:
            a, c, vc = c, d, vd
            d = a + invphi * (b - a)
            vd = h(d)
    return best


def _scale_search(F0: NDArray[np.float64], F1: NDArray[np.float64], G: NDArray[np.float64],
                  sense: int) -> tuple[float, float] | None:
    """``(s, tau)`` with ``sense (F0 + s F1) - tau G >= SCALE_MARGIN (1 + s ||F1|| + tau) I``
    (``F0``, ``G`` of norm 1, ``F0 >= 0``) and ``s = 1 + e`` (``sense = -1``) or ``1 - e`` (``+1``),
    ``e`` within a factor ``1 + SCALE_RTOL`` of the smallest feasible one in
    ``[1e-6, SCALE_CAP]`` (resp. ``[1e-6, 1]``): a bisection in ``log e``, each ``s`` judged by
    :func:`_best_tau` (the constraint is concave in ``(s, tau)``). Feasibility is monotone in
    ``e``: ``(s, tau)`` feasible makes ``(s', tau s' / s)`` feasible for ``s' >= s`` (upper;
    ``F0 >= 0``), and, up to the margin's constant, for ``s' <= s`` (lower). None if infeasible
    at the far end."""
    f1 = float(np.linalg.norm(F1, 2))

    def tau_at(e: float, hint: float = 0.0) -> float | None:
        s = 1.0 + e if sense < 0 else 1.0 - e

        def h(tau: float) -> float:
            M = sense * (F0 + s * F1) - tau * G
            return float(np.linalg.eigvalsh(M)[0]) - SCALE_MARGIN * (1.0 + s * f1 + tau)

        tau, v = _best_tau(h, 1.0 + s * f1, hint)
        return tau if v >= 0 else None

    e_bad, e_ok = 1e-6, SCALE_CAP if sense < 0 else 1.0
    tau_ok = tau_at(e_ok)
    if tau_ok is None:
        return None
    tau = tau_at(e_bad)
    if tau is not None:
        e_ok, tau_ok = e_bad, tau
    while e_ok > (1.0 + SCALE_RTOL) * e_bad:
        e_mid = math.sqrt(e_ok * e_bad)
        tau = tau_at(e_mid, tau_ok)
        if tau is None:
            e_bad = e_mid
        else:
            e_ok, tau_ok = e_mid, tau
    return (1.0 + e_ok if sense < 0 else 1.0 - e_ok), tau_ok


def robust_cost_scale(
    model: ModelSet, P_hat: ArrayLike, Z: ArrayLike, H: ArrayLike, *, bound: str
) -> float:
    r"""A factor ``s`` with ``P(Theta) <= s P_hat`` (``bound="upper"``) or ``>= s P_hat``
    (``"lower"``) for every ``Theta = [A, B]`` of the set: cost bounds over the ellipsoid.

    With ``z = Z xi`` (``Z`` of shape ``(n, m)``), ``H = diag(Q, R)``, ``X = [I, 0] Z`` and
    ``P = s P_hat``, the conditions asked of every ``Theta`` of the set are

    .. math:: \text{upper: } X^T P X - Z^T H Z - (\Theta Z)^T P (\Theta Z) \succ 0, \qquad
              \text{lower: } Z^T H Z - X^T P X + (\Theta Z)^T P (\Theta Z) \succeq 0.

    * ``Z = [I; -K]`` (``X = I``), upper: ``P - A_K^T P A_K > Q + K^T R K`` for every model, so
      every ``A_K`` is stable and ``P_K(Theta) <= P`` (Lyapunov comparison): with
      ``J(K) = tr(P_K Psi)`` (Prop. 1 of the paper), ``J(K) <= s tr(P_hat Psi)`` for any ``Psi``.
    * ``Z = [I; -K]``, lower: ``P_K(Theta) >= P`` for every model that ``K`` stabilizes.
    * ``Z = I``, lower: the dissipation inequality ``x^T Q x + u^T R u + (Ax + Bu)^T P (Ax + Bu)
      >= x^T P x`` for all ``(x, u)``; summed along any stabilizing policy it gives
      ``x_0^T P x_0 <=`` its cost to go, so ``P <= P*(Theta)`` (the DARE solution).

    Over the set, ``Theta Z xi = Theta_hat Z xi + C^{1/2} v`` where ``v`` ranges over
    ``||v||^2 <= xi^T Z^T W^{-1} Z xi`` (module docstring: ``Delta = C^{1/2} F W^{-1/2}``,
    ``||F|| <= 1``). By the S-procedure (lossless: one constraint, strictly feasible) the
    condition holds for every such ``(xi, v)`` iff some ``tau >= 0`` gives

    .. math:: \sigma (F_0 + s F_1) - \tau \operatorname{diag}(Z^T W^{-1} Z, -I) \succeq 0,

    ``F_0 = diag(Z^T H Z, 0)``, ``F_1 = [[T^T P_h T - X^T P_h X, T^T P_h C^{1/2}],
    [C^{1/2} P_h T, C^{1/2} P_h C^{1/2}]]`` (``T = Theta_hat Z``, ``P_h = P_hat``), ``sigma = -1``
    (upper, ``s`` minimized) or ``+1`` (lower, maximized): convex in the two scalars, searched in
    numpy (a bisection on ``s``, a golden section on ``tau``) with the margin
    :data:`SCALE_MARGIN`, and re-checked (Cholesky at :data:`RECHECK_RTOL`). ``P_hat`` is the
    center model's matrix (its ``P_K`` or ``P*``), so the upper factor is at least 1 and the
    lower at most 1: the search looks there.

    Returns
    -------
    float
        The re-checked ``s``; ``inf`` (upper) or ``0`` (lower: ``P >= 0``, the trivial bound)
        when the solve or the re-check fails.

    Examples
    --------
    Exactly known ``x+ = 0.5 x + u`` (a set of radius ~0), ``K = 0.2``: ``P_K = 1.04 / 0.91``.

    >>> m = ModelSet("S", [[0.5, 1.0]], W=1e12 * np.eye(2), C=[[1.0]], confidence=0.99,
    ...              source="identification")
    >>> P = np.array([[1.04 / 0.91]])
    >>> s = robust_cost_scale(m, P, [[1.0], [-0.2]], np.eye(2), bound="upper")
    >>> bool(1.0 <= s < 1.0 + 1e-4)
    True
    """
    if bound not in ("upper", "lower"):
        raise ValidationError(f"system {model.name!r}: bound must be 'upper' or 'lower', got {bound!r}")
    d = model.d
    Zm = np.atleast_2d(np.asarray(Z, dtype=np.float64))
    Ph = as_matrix(P_hat, "P_hat", system=model.name, shape=(d, d))
    Hm = as_matrix(H, "H", system=model.name, shape=(d + model.k, d + model.k))
    if Zm.shape[0] != d + model.k:
        raise ShapeError(f"system {model.name!r}: Z has shape {Zm.shape}, expected ({d + model.k}, m)")
    fail = math.inf if bound == "upper" else 0.0
    if bound == "upper" and not np.linalg.eigvalsh(0.5 * (Ph + Ph.T))[0] > 0:
        return fail  # P = s P_hat must be positive definite for the stability argument
    Gx = Zm.T @ np.linalg.solve(model.W, Zm)
    r2 = max(float(np.linalg.norm(Gx, 2)), 1e-300)  # v = sqrt(r2) v': both constraint terms of norm 1
    wc, Vc = np.linalg.eigh(model.C)
    Cs = (Vc * np.sqrt(np.clip(r2 * wc, 0.0, None))) @ Vc.T
    X, T = Zm[:d], model.Theta_hat @ Zm
    m = Zm.shape[1]
    zero = np.zeros((m, d))
    F0 = np.block([[Zm.T @ Hm @ Zm, zero], [zero.T, np.zeros((d, d))]])
    F1 = np.block([[T.T @ Ph @ T - X.T @ Ph @ X, T.T @ Ph @ Cs], [Cs @ Ph @ T, Cs @ Ph @ Cs]])
    G = np.block([[Gx / r2, zero], [zero.T, -np.eye(d)]])
    F0, F1, G = (0.5 * (M + M.T) for M in (F0, F1, G))
    a, g = (max(float(np.linalg.norm(M, 2)), 1e-300) for M in (F0, G))
    sense = -1 if bound == "upper" else 1
    found = _scale_search(F0 / a, F1 / a, G / g, sense)  # tau / g is the search's tau / a
    if found is None:
        return fail
    sv, tv = found[0], found[1] * a / g
    if not sv > 0 or recheck_margin(sense * (F0 + sv * F1) - tv * G) == -math.inf:
        return fail
    return sv


def recheck_margin(M: ArrayLike) -> float:
    """``lambda_min(M) / ||M||_2`` if ``M - RECHECK_RTOL ||M|| I`` factors (Cholesky), else -inf:
    the numpy re-check of every LMI this module certifies (e.g. :func:`robust_lmi_matrix`)."""
    M = np.asarray(M, dtype=np.float64)
    scale = float(np.linalg.norm(M, 2))
    try:
        np.linalg.cholesky(M - RECHECK_RTOL * scale * np.eye(M.shape[0]))
    except np.linalg.LinAlgError:
        return -math.inf
    return float(np.linalg.eigvalsh(M)[0]) / scale


@dataclass(frozen=True, eq=False)
class EllipsoidMargin:
    """The robust LMI of one task at one gain.

    Attributes
    ----------
    system : str
    ok : bool
        The numpy re-check passed.
    margin : float
        ``lambda_min(M) / ||M||_2`` at the solver's ``Y``, ``mu`` (``-inf`` when the
        factorization failed or the solve gave nothing).
    Y : ndarray or None
        ``P^{-1}``: the Lyapunov matrix is ``Y^{-1}``, common to every model of the set.
    mu : float
    rho_hat : float
        ``rho(A_hat - B_hat K)``.
    solver_status : str
    """

    system: str
    ok: bool
    margin: float
    Y: NDArray[np.float64] | None
    mu: float
    rho_hat: float
    solver_status: str

    def to_dict(self) -> dict[str, Any]:
        return {k: to_jsonable(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(frozen=True, eq=False)
class ExactDataProof:
    """Outcome of :func:`prove_data_certificate`: the rounded evidence and whether it passed."""

    proved: bool
    reason: str
    K: tuple[tuple[Fraction, ...], ...] | None = None
    Y: tuple[tuple[tuple[Fraction, ...], ...], ...] | None = None
    mu: tuple[Fraction, ...] | None = None
    bits: int | None = None
    seconds: float = 0.0

    def evidence_block(self) -> dict[str, Any]:
        """The exact ``K``, ``Y_i``, ``mu_i`` as ``"p/q"`` strings (certificate format)."""
        assert self.K is not None and self.Y is not None and self.mu is not None
        return {
            "K": [[fraction_str(x) for x in r] for r in self.K],
            "Y": [[[fraction_str(x) for x in r] for r in Y] for Y in self.Y],
            "mu": [fraction_str(m) for m in self.mu],
        }


@dataclass(frozen=True, eq=False)
class DataCertificate:
    """Verdict of :func:`certify_gain_from_data` or :func:`synthesize_gain_from_data`.

    Attributes
    ----------
    status : str
        ``"certified"``: ``K`` stabilizes every model of every task's set (re-checked in numpy),
        hence the true systems with probability at least ``confidence``; ``"inconclusive"``
        otherwise (the message says which task failed and why).
    method : str
        ``"ellipsoid_analysis"`` (a given ``K``) or ``"ellipsoid_synthesis"``.
    message : str
    covers : str
        One line: what the verdict is a statement about.
    K : ndarray or None
    confidence : float
        ``1 - sum_i (1 - c_i)``.
    margins : tuple of EllipsoidMargin
    proof : ExactDataProof or None
        The exact re-check (``proved`` with the rounded evidence), None when not attempted.
    seconds : float
    """

    status: str
    method: str
    message: str
    covers: str
    K: NDArray[np.float64] | None
    confidence: float
    margins: tuple[EllipsoidMargin, ...]
    proof: ExactDataProof | None = None
    seconds: float = 0.0
    models: tuple[ModelSet, ...] = field(default=(), repr=False)

    @property
    def margin(self) -> float:
        return min((m.margin for m in self.margins), default=-math.inf)

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "method": self.method,
            "message": self.message,
            "covers": self.covers,
            "K": to_jsonable(self.K),
            "confidence": self.confidence,
            "margin": to_jsonable(self.margin),
            "margins": [m.to_dict() for m in self.margins],
            "proof": None
            if self.proof is None
            else {
                "proved": self.proof.proved,
                "reason": self.proof.reason,
                "bits": self.proof.bits,
                "seconds": self.proof.seconds,
            },
            "seconds": self.seconds,
        }


def _models(models: Sequence[ModelSet]) -> tuple[ModelSet, ...]:
    out = tuple(models)
    if not out:
        raise ValidationError("no model sets given")
    d, k = out[0].d, out[0].k
    for m in out:
        if (m.d, m.k) != (d, k):
            raise ShapeError(
                f"system {m.name!r}: (d, k) = ({m.d}, {m.k}), but {out[0].name!r} has ({d}, {k})"
            )
    return out


def _joint(models: Sequence[ModelSet]) -> float:
    return 1.0 - sum(1.0 - m.confidence for m in models)


def covers_line(models: Sequence[ModelSet], confidence: float) -> str:
    """What a data certificate is a statement about, in one line."""
    sources = {m.source for m in models}
    if sources == {"noise_bound"}:
        what = "every linear system consistent with the data and the given noise bound"
    else:
        what = f"every linear system consistent with the data at confidence {confidence:.4g}"
    flagged = [m.name for m in models if m.flagged]
    if flagged:
        what += (
            f"; the residual test flags {flagged} as nonlinear: there the set is around the best linear fit "
            "at this excitation, not the linearization (lower the excitation --input-noise, or excite "
            "around the operating gain, to approach the Jacobian)"
        )
    return what


@functools.cache
def _analysis_problem(d: int, k: int) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """The analysis SDP of one task as a cvxpy problem with parameters (``A_K = A_hat - B_hat K``,
    ``K``, the scaled ``W`` and ``C``), compiled once per ``(d, k)`` and re-solved with new values
    (disciplined parametrized programming: every product is a parameter times a variable)."""
    import cvxpy as cp

    n = d + k
    par = {
        "AK": cp.Parameter((d, d)),
        "K": cp.Parameter((k, d)),
        "W": cp.Parameter((n, n)),
        "C": cp.Parameter((d, d)),
    }
    var = {"Y": cp.Variable((d, d), symmetric=True), "mu": cp.Variable(nonneg=True), "t": cp.Variable()}
    Y, mu = var["Y"], var["mu"]
    WK = cp.vstack([Y, -par["K"] @ Y])
    TW = par["AK"] @ Y  # Theta_hat W_K = (A_hat - B_hat K) Y
    M = cp.bmat(
        [[Y - mu * par["C"], TW, np.zeros((d, n))], [TW.T, Y, WK.T], [np.zeros((n, d)), WK, mu * par["W"]]]
    )
    prob = cp.Problem(cp.Maximize(var["t"]), [(M + M.T) / 2 >> var["t"] * np.eye(2 * d + n), Y << np.eye(d)])
    return prob, par, var


def _analysis_sdp(model: ModelSet, K: NDArray[np.float64]) -> tuple[str, NDArray[np.float64] | None, float]:
    prob, par, var = _analysis_problem(model.d, model.k)
    s = 1.0 / float(np.linalg.norm(model.W, 2))  # (s W, s C) describe the same set
    par["AK"].value = model.A_hat - model.B_hat @ K
    par["K"].value = K
    par["W"].value = s * model.W
    par["C"].value = s * model.C
    status, _ = _solve(prob)
    Y, mu, t = var["Y"].value, var["mu"].value, var["t"].value
    if status != "optimal" or Y is None or mu is None:
        return status, None, math.nan
    if t is None or not t > LMI_MARGIN:  # the best margin is not positive: no (Y, mu) exists
        return (
            f"infeasible (best LMI margin t = {float(t if t is not None else math.nan):.3g})",
            None,
            math.nan,
        )
    return status, np.asarray(Y), float(mu) * s


def _margin(model: ModelSet, K: NDArray[np.float64], status: str, Y, mu: float) -> EllipsoidMargin:
    rho_hat = float(np.max(np.abs(np.linalg.eigvals(model.A_hat - model.B_hat @ K))))
    if Y is None:
        return EllipsoidMargin(model.name, False, -math.inf, None, math.nan, rho_hat, status)
    Y = 0.5 * (Y + Y.T)
    margin = recheck_margin(robust_lmi_matrix(model, K, Y, mu))
    return EllipsoidMargin(model.name, margin > 0, margin, Y, mu, rho_hat, status)


def _verdict(
    models: tuple[ModelSet, ...],
    K: NDArray[np.float64] | None,
    margins: tuple[EllipsoidMargin, ...],
    method: str,
    t0: float,
    prove: bool,
    what: str,
) -> DataCertificate:
    joint = _joint(models)
    covers = covers_line(models, joint)
    bad = [m for m in margins if not m.ok]
    if K is None or bad or not margins:
        if K is None:
            why = margins[0].solver_status if margins else "no solve"
            message = f"no common gain certified from the data ({method}: solver status {why})"
        else:
            worst = bad[0]
            why = (
                f"solver status {worst.solver_status}"
                if worst.Y is None
                else f"the numpy re-check failed (relative margin {worst.margin:.3g})"
            )
            hint = (
                "the identified model itself is not stabilized by it"
                if worst.rho_hat >= 1
                else "more data or a gain with more margin may certify it"
            )
            message = (
                f"{what} is not certified for {[m.system for m in bad]}: {why} (model rho(A_hat - B_hat K) = "
                f"{worst.rho_hat:.4g}); {hint}"
            )
        return DataCertificate(
            "inconclusive",
            method,
            message,
            covers,
            K,
            joint,
            margins,
            seconds=time.perf_counter() - t0,
            models=models,
        )
    proof = (
        prove_data_certificate(
            models, K, [cast(NDArray[np.float64], m.Y) for m in margins], [m.mu for m in margins]
        )
        if prove
        else None
    )
    if proof is not None and not proof.proved:
        message = f"{what} passed the numpy re-check but not the exact one ({proof.reason}): inconclusive"
        return DataCertificate(
            "inconclusive",
            method,
            message,
            covers,
            K,
            joint,
            margins,
            proof,
            time.perf_counter() - t0,
            models,
        )
    how = "proved exactly" if proof is not None else "re-checked in numpy"
    tasks = "the task" if len(models) == 1 else f"all {len(models)} tasks"
    claim = (
        f"with probability at least {joint:.4g} it stabilizes every true system"
        if joint < 1
        else "so it stabilizes the true systems whenever the data's noise bounds hold"
    )
    flagged = [m.name for m in models if m.flagged]
    if flagged:  # the bound assumes a linear plant: no claim about a task that is not one
        claim += f" that is linear (the residual tests flag {flagged} as nonlinear: see what it covers)"
    message = (
        f"{what} stabilizes every model consistent with the data of {tasks} (robust LMI, relative margin "
        f"{min(m.margin for m in margins):.3g}, {how}): {claim}"
    )
    return DataCertificate(
        "certified", method, message, covers, K, joint, margins, proof, time.perf_counter() - t0, models
    )


def certify_gain_from_data(
    models: Sequence[ModelSet], K: ArrayLike, *, prove: bool = True
) -> DataCertificate:
    """Certify that ``K`` stabilizes every linear system consistent with each task's data.

    One SDP per task (its own Lyapunov matrix ``Y_i^{-1}`` and multiplier ``mu_i``), then the
    numpy re-check and (``prove``) the exact one. Module docstring for the LMI.

    Parameters
    ----------
    models : sequence of ModelSet
    K : array_like, shape (k, d)
        The gain, ``u = -K x``.
    prove : bool, optional
        Also prove the LMIs in exact rational arithmetic (a certificate that fails it is
        inconclusive).

    Returns
    -------
    DataCertificate

    Examples
    --------
    A scalar task ``x+ = a x + b u`` known to within a small ellipsoid around ``(1.2, 1.0)``:

    >>> m = ModelSet("S", [[1.2, 1.0]], W=1e4 * np.eye(2), C=[[1.0]], confidence=0.99,
    ...              source="identification")
    >>> certify_gain_from_data([m], [[1.0]]).status
    'certified'
    """
    t0 = time.perf_counter()
    ms = _models(models)
    K = as_gain(K, ms[0].k, ms[0].d)
    margins = tuple(_margin(m, K, *_analysis_sdp(m, K)) for m in ms)
    return _verdict(ms, K, margins, "ellipsoid_analysis", t0, prove, "the gain")


def synthesize_gain_from_data(models: Sequence[ModelSet], *, prove: bool = True) -> DataCertificate:
    """Design one gain that stabilizes every model consistent with every task's data.

    One SDP in the shared ``Y``, ``L`` (``K = L Y^{-1}``) and a multiplier ``mu_i`` per task,
    maximizing the margin ``t`` of ``M_i >= t I`` under ``Y <= I`` and ``||L||_2 <= L_CAP (1 +
    max ||Theta_hat_i||)``; then :func:`certify_gain_from_data`'s checks at the designed ``K``
    with the solver's ``Y`` and ``mu_i``. Infeasible or inaccurate: inconclusive (the robust LMI
    is exact for each task but a common Lyapunov matrix across tasks is only sufficient).
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    ms = _models(models)
    d, k = ms[0].d, ms[0].k
    n = d + k
    Y = cp.Variable((d, d), symmetric=True)
    L = cp.Variable((k, d))
    t = cp.Variable()
    WK = cp.vstack([Y, -L])
    cons = [Y << np.eye(d)]
    mus, scales = [], []
    for m in ms:
        s = 1.0 / float(np.linalg.norm(m.W, 2))
        mu = cp.Variable(nonneg=True)
        TW = m.Theta_hat @ WK
        M = cp.bmat(
            [
                [Y - mu * (s * m.C), TW, np.zeros((d, n))],
                [TW.T, Y, WK.T],
                [np.zeros((n, d)), WK, mu * (s * m.W)],
            ]
        )
        cons.append((M + M.T) / 2 >> t * np.eye(2 * d + n))
        mus.append(mu)
        scales.append(s)
    cap = L_CAP * (1.0 + max(float(np.linalg.norm(m.Theta_hat, 2)) for m in ms))
    cons.append(cp.sigma_max(L) <= cap)
    prob = cp.Problem(cp.Maximize(t), cons)
    status, _ = _solve(prob)
    ok = status == "optimal" and Y.value is not None and L.value is not None and (t.value or 0) > LMI_MARGIN
    if not ok:
        margins = tuple(
            EllipsoidMargin(
                m.name,
                False,
                -math.inf,
                None,
                math.nan,
                math.nan,
                status if status != "optimal" else f"optimal with margin t = {t.value:.3g}",
            )
            for m in ms
        )
        return _verdict(ms, None, margins, "ellipsoid_synthesis", t0, prove, "the designed gain")
    Yv = 0.5 * (np.asarray(Y.value) + np.asarray(Y.value).T)
    K = np.asarray(L.value) @ np.linalg.inv(Yv)
    margins = tuple(
        _margin(m, K, status, Yv, float(cast(float, mu.value)) * s)
        for m, mu, s in zip(ms, mus, scales, strict=True)
    )
    return _verdict(ms, K, margins, "ellipsoid_synthesis", t0, prove, "the designed gain")


def _exact_model(m: ModelSet) -> tuple:
    return (dyadic(m.Theta_hat, None), dyadic(m.W, None), dyadic(m.C, None))


def prove_data_certificate(
    models: Sequence[ModelSet], K: ArrayLike, Y: Sequence[ArrayLike], mu: Sequence[float]
) -> ExactDataProof:
    """Prove ``M_i(K, Y_i, mu_i) > 0`` for every task in exact rational arithmetic.

    ``Theta_hat``, ``W``, ``C`` are used exactly (floats are dyadic rationals); ``K``, ``Y_i``
    (symmetrically) and ``mu_i`` are rounded to the precisions of :data:`PROOF_BITS` in turn
    (then their float values), and each matrix is decided by the standalone checker's
    fraction-free elimination (:func:`~lqr_meta_analysis.certify.standalone.ellipsoid_failure`).
    """
    t0 = time.perf_counter()
    ms = tuple(models)
    exact = [_exact_model(m) for m in ms]
    reason = "not attempted"
    for bits in PROOF_BITS:
        Kq = dyadic(K, bits)
        Yq = tuple(symmetric_dyadic(Yi, bits) for Yi in Y)
        muq = tuple(dyadic([[m]], bits)[0][0] for m in mu)
        failure = None
        for m, (Th, W, C), Yi, mi in zip(ms, exact, Yq, muq, strict=True):
            why = standalone.ellipsoid_failure(
                [list(r) for r in Th],
                [list(r) for r in W],
                [list(r) for r in C],
                [list(r) for r in Kq],
                [list(r) for r in Yi],
                mi,
            )
            if why is not None:
                failure = f"system {m.name!r}: {why}"
                break
        if failure is None:
            return ExactDataProof(
                True,
                f"proved in exact rational arithmetic ({bits or 53}-bit K, Y_i, mu_i)",
                Kq,
                Yq,
                muq,
                bits,
                time.perf_counter() - t0,
            )
        reason = failure
    return ExactDataProof(
        False, f"not proved at any precision (last: {reason})", seconds=time.perf_counter() - t0
    )


def synthesize_gain_from_noise_bound(
    x_minus: ArrayLike,
    u_minus: ArrayLike,
    x_plus: ArrayLike,
    Phi: ArrayLike,
    *,
    name: str = "data",
    confidence: float = 1.0,
    prove: bool = True,
) -> DataCertificate:
    r"""A stabilizing gain from one data set and a noise energy bound, by the matrix S-lemma.

    The informativity LMI of van Waarde, Camlibel & Mesbahi (2022, Thm. 14) for the noise model
    ``[I; W_-^T]^T Phi_full [I; W_-^T] >= 0`` with ``Phi_full = diag(Phi, -I)`` (i.e.
    ``W_- W_-^T <= Phi``), written in their convention ``u = K_v x``: find ``P > 0``, ``L``,
    ``alpha >= 0``, ``beta > 0`` with

    .. math:: \begin{bmatrix} P - \beta I & 0 & 0 & 0 \\ 0 & -P & -L^T & 0 \\
              0 & -L & 0 & L \\ 0 & 0 & L^T & P \end{bmatrix}
              - \alpha \begin{bmatrix} I & X_+ \\ 0 & -X_- \\ 0 & -U_- \\ 0 & 0 \end{bmatrix}
              \Phi_{full}
              \begin{bmatrix} I & X_+ \\ 0 & -X_- \\ 0 & -U_- \\ 0 & 0 \end{bmatrix}^T
              \succeq 0,

    ``K_v = L P^{-1}``; here ``K = -K_v`` (``u = -K x``). The product with ``Phi_full`` is formed
    from ``Phi`` and the data products (no ``T x T`` matrix). The designed gain is then certified
    by :func:`certify_gain_from_data` on :func:`model_set_from_noise_bound` of the same data: a
    second, independent LMI (the ellipsoid form of the same set of systems), re-checked in numpy
    and exactly. Parameters as in :func:`model_set_from_noise_bound`.
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    model = model_set_from_noise_bound(x_minus, u_minus, x_plus, Phi, name=name, confidence=confidence)
    Xm = np.atleast_2d(np.asarray(x_minus, dtype=np.float64))
    Um = np.atleast_2d(np.asarray(u_minus, dtype=np.float64))
    Xp = np.atleast_2d(np.asarray(x_plus, dtype=np.float64))
    d, k = Xm.shape[0], Um.shape[0]
    D = np.vstack([Xp, -Xm, -Um, np.zeros((d, Xm.shape[1]))])
    E = np.zeros((3 * d + k, d))
    E[:d] = np.eye(d)
    quad = E @ np.atleast_2d(np.asarray(Phi, dtype=np.float64)) @ E.T - D @ D.T  # trajM Phi_full trajM^T
    s = 1.0 / max(float(np.linalg.norm(quad, 2)), 1e-300)
    P = cp.Variable((d, d), symmetric=True)
    L = cp.Variable((k, d))
    alpha = cp.Variable(nonneg=True)
    beta = cp.Variable()
    Z = np.zeros
    lin = cp.bmat(
        [
            [P - beta * np.eye(d), Z((d, d)), Z((d, k)), Z((d, d))],
            [Z((d, d)), -P, -L.T, Z((d, d))],
            [Z((k, d)), -L, Z((k, k)), L],
            [Z((d, d)), Z((d, d)), L.T, P],
        ]
    )
    G = lin - alpha * (s * quad)
    cap = L_CAP * (1.0 + float(np.linalg.norm(model.Theta_hat, 2)))
    prob = cp.Problem(cp.Maximize(beta), [(G + G.T) / 2 >> 0, P << np.eye(d), cp.sigma_max(L) <= cap])
    status, _ = _solve(prob)
    if status != "optimal" or P.value is None or L.value is None or not (beta.value or 0) > LMI_MARGIN:
        why = status if status != "optimal" else f"optimal with beta = {beta.value:.3g}"
        margins = (EllipsoidMargin(model.name, False, -math.inf, None, math.nan, math.nan, why),)
        return _verdict((model,), None, margins, "noise_qmi_synthesis", t0, prove, "the designed gain")
    K = -np.asarray(L.value) @ np.linalg.inv(0.5 * (P.value + P.value.T))
    cert = certify_gain_from_data([model], K, prove=prove)
    what = "the gain designed by the matrix S-lemma (van Waarde et al. Thm. 14)"
    return DataCertificate(
        cert.status,
        "noise_qmi_synthesis",
        cert.message.replace("the gain", what, 1),
        cert.covers,
        K,
        cert.confidence,
        cert.margins,
        cert.proof,
        time.perf_counter() - t0,
        cert.models,
    )
