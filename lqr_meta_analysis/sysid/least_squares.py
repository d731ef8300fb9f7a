"""Least-squares identification of ``[A, B]`` from trajectories, with a high-probability bound.

Data: trajectories ``x_0, ..., x_L`` and inputs ``u_0, ..., u_{L-1}`` of
``x_{t+1} = A x_t + B u_t + w_t`` (independent rollouts, or one long trajectory as ``N = 1``),
excited by random inputs (``u_t = -K x_t + s e_t``, ``e_t ~ N(0, I)``; closed-loop data are
fine). With ``z_t = [x_t; u_t]`` (``n = d + k``), ``Theta = [A, B]`` and the Gram matrix
``G = sum_t z_t z_t^T`` over all ``T = N L`` transitions, the estimate is ordinary least squares,

.. math:: \\widehat\\Theta = \\Big(\\sum_t x_{t+1} z_t^T\\Big) G^{-1}.

**The bound** (:func:`identification_bound`). Row ``j`` of the error is
``e_j = G^{-1} S_j`` with ``S_j = sum_t w_{t,j} z_t``, a vector martingale: ``z_t`` is fixed
before ``w_t`` is drawn, and rollouts are ordered one after the other. The self-normalized
bound of Abbasi-Yadkori, Pal & Szepesvari (2011, *Improved algorithms for linear stochastic
bandits*, NeurIPS, Theorem 1) gives, for a fixed ``lambda > 0`` and noise coordinates that are
conditionally ``R_j``-sub-Gaussian (Gaussian ``w_t ~ N(0, Psi)``: ``R_j^2 = Psi_jj``), with
probability at least ``1 - delta'``,

.. math:: S_j^T (G + \\lambda I)^{-1} S_j \\le 2 R_j^2
          \\log\\big(\\det(I + G/\\lambda)^{1/2} / \\delta'\\big).

Since ``G + lambda I <= (1 + lambda / lambda_min(G)) G``,
``||e_j||_G^2 = S_j^T G^{-1} S_j <= (1 + lambda / lambda_min(G)) S_j^T (G + lambda I)^{-1} S_j``,
and ``||E||_2 <= ||E G^{1/2}||_F / sqrt(lambda_min(G))``. A union bound over the ``d`` rows and
over a fixed grid of ``lambda`` (:data:`LAMBDA_GRID`, chosen before the data, the best one
used), each with ``delta' = delta / (d |grid|)``, gives with probability at least ``1 - delta``

.. math:: \\|[\\widehat A - A, \\widehat B - B]\\|_2 \\le \\varepsilon = \\min_{\\lambda}
          \\sqrt{\\frac{2 (1 + \\lambda/\\lambda_{\\min}(G)) \\operatorname{tr}\\Psi
          \\log\\big(\\det(I + G/\\lambda)^{1/2} d |\\mathrm{grid}| / \\delta\\big)}
          {\\lambda_{\\min}(G)}}.

Dean, Mania, Matni, Recht & Tu (2019/2020, *On the sample complexity of the linear quadratic
regulator*, FoCM, Prop. 1) bound the same error for independent rollouts from ``x_0 = 0`` that
keep only their last sample; the self-normalized form used here keeps every sample, allows
closed-loop data and one long trajectory, and is computed from the data's own ``G``.

**Unknown noise.** If ``Psi`` is not given, ``Psi_jj`` is replaced by the upper confidence
limit ``RSS_j / chi^2_{T-n}(delta / (2 d))`` (``RSS_j`` the residual sum of squares of row
``j``; the lower ``delta / (2d)`` quantile of the chi-square law with ``T - n`` degrees of
freedom), and the bound above is taken at ``delta / 2``. The chi-square law of ``RSS_j`` is
exact for a fixed design; for dynamic (autoregressive) data it is the usual large-sample
approximation, so the stated confidence is then approximate. The coverage of both forms is
tested empirically (tests/test_identify.py).

**Residual diagnostics** (:class:`ResidualDiagnostics`): the bound assumes a linear plant with
independent noise. Residuals that are autocorrelated (Ljung-Box test on the whitened
residuals within each rollout), explained by quadratic and cubic monomials of ``[x; u]``
(F-test), or larger than a given ``Psi`` (chi-square test) flag the task, with a message,
when the test rejects *and* the effect is large (:data:`WARN_PVALUE` and the thresholds
beside it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations_with_replacement
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.validation import as_matrix, check_definite, check_symmetric
from ..errors import ShapeError, ValidationError

__all__ = [
    "COST_FIT_RTOL",
    "LAMBDA_GRID",
    "WARN_PVALUE",
    "Identification",
    "IdentificationRecord",
    "QuadraticCostFit",
    "ResidualDiagnostics",
    "fit_quadratic_cost",
    "identify",
    "identification_bound",
    "identification_from_statistics",
    "row_bounds",
]

#: Values of the analysis parameter ``lambda`` of the self-normalized bound (a union bound is
#: taken over them; fixed before the data are seen).
LAMBDA_GRID = tuple(10.0**j for j in range(-8, 9))
#: A residual test flags the task when its p-value is below WARN_PVALUE (the false-alarm rate
#: per test) *and* the effect is large: a lag autocorrelation above WARN_AUTOCORRELATION, a
#: fraction of residual variance above WARN_FRACTION explained by the monomials, residuals
#: above WARN_NOISE_RATIO times a given Psi. (With very many samples a negligible nonlinearity
#: is significant; it does not matter for the bound unless it is also large.)
WARN_PVALUE = 1e-6
WARN_AUTOCORRELATION = 0.05
WARN_FRACTION = 0.01
WARN_NOISE_RATIO = 1.1
#: Up to this many regressors z = [x; u], the F-test uses every monomial of degree 2 and 3;
#: above it, the squares and cubes of each coordinate.
MONOMIALS_FULL_MAX = 4
#: Lags of the Ljung-Box whiteness test (at most ``L // 4``).
WHITENESS_LAGS = 5
#: A quadratic stage-cost fit is exact below this relative residual (and cross term), above the
#: rounding of e.g. float32 observations (relative ~1e-7); also the definiteness tolerance of
#: its ``Q`` and ``R`` (:class:`QuadraticCostFit`).
COST_FIT_RTOL = 1e-4


@dataclass(frozen=True)
class ResidualDiagnostics:
    """Tests of the linear-Gaussian assumption on the identification residuals.

    Attributes
    ----------
    flagged : bool
        Some test rejected at :data:`WARN_PVALUE` with a large effect (module constants): the
        error bound's assumption fails.
    message : str
        What was found (empty if nothing).
    whiteness_pvalue : float
        Ljung-Box test (lags 1..m pooled over rollouts) on the whitened residuals, smallest
        over the ``d`` coordinates times ``d`` (Bonferroni); NaN if the rollouts are too short.
    max_autocorrelation : float
        Largest ``|rho_lag|`` of those residuals (the effect size of the whiteness test).
    nonlinearity_pvalue : float
        F-test of the residuals on the quadratic and cubic monomials of ``z_t = [x_t; u_t]``
        (module constants), smallest over the coordinates times ``d``; NaN if there are too
        few samples.
    nonlinear_fraction : float
        Largest fraction of a residual coordinate's variance the monomials explain (``R^2``).
    noise_ratio : float
        ``mean_j RSS_j / ((T - n) Psi_jj)`` when ``Psi`` is given (about 1 for a linear plant
        with that noise), else NaN.
    noise_pvalue : float
        Upper-tail chi-square test of the residual variance against the given ``Psi`` (NaN
        without ``Psi``).
    """

    flagged: bool
    message: str
    whiteness_pvalue: float
    max_autocorrelation: float
    nonlinearity_pvalue: float
    nonlinear_fraction: float
    noise_ratio: float
    noise_pvalue: float


@dataclass(frozen=True, eq=False)
class IdentificationRecord:
    """What a systems file stores beside an identified system (key ``identification``).

    Attributes
    ----------
    eps : float
        Bound on ``||[A_hat - A, B_hat - B]||_2`` holding with probability ``confidence``
        (module docstring).
    confidence : float
        ``1 - delta`` for this system alone.
    samples : int
        Transitions ``T`` used.
    noise_cov : ndarray, shape (d, d), or None
        Residual covariance ``sum_t r_t r_t^T / (T - n)`` (the noise estimate).
    noise_known : bool
        Whether the bound used a given ``Psi`` (else the chi-square upper limits of
        ``Psi_jj``: an approximate confidence for dynamic data).
    gram_min_eig : float
        ``lambda_min(G)``: the excitation (NaN if not recorded).
    diagnostics : ResidualDiagnostics or None
        None if not recorded (a record written by hand).
    metric : ndarray, shape (n, n), or None
        ``W = G (G + lambda I)^{-1} G`` at the ``lambda`` of the bound; with ``gamma``, the matrix
        ellipsoid ``E W E^T <= gamma I`` that holds for the error ``E = [A_hat - A, B_hat - B]``
        with the same probability (:func:`row_bounds`; used by
        :mod:`lqr_meta_analysis.certify.ellipsoid`). None if not recorded.
    gamma : float
        ``sum_j beta_j^2`` (NaN if not recorded).
    row_gamma : ndarray, shape (d,), or None
        The ``beta_j^2`` themselves: ``e_j^T W e_j <= beta_j^2`` for every row ``j`` of ``E`` on the
        same event (:func:`row_bounds`), from which
        :func:`~lqr_meta_analysis.certify.ellipsoid.model_set_from_identification` builds the
        row-wise ellipsoids ``E W E^T <= diag(beta_j^2 / p_j)``. None if not recorded (systems
        files store ``gamma`` only).
    """

    eps: float
    confidence: float
    samples: int
    noise_cov: NDArray[np.float64] | None = None
    noise_known: bool = False
    gram_min_eig: float = math.nan
    diagnostics: ResidualDiagnostics | None = None
    metric: NDArray[np.float64] | None = None
    gamma: float = math.nan
    row_gamma: NDArray[np.float64] | None = None


@dataclass(frozen=True, eq=False)
class Identification:
    """Least-squares ``[A_hat, B_hat]`` with its error bound.

    Attributes
    ----------
    A, B : ndarray, shapes (d, d), (d, k)
        Estimates.
    record : IdentificationRecord
        The bound, the noise estimate and the residual diagnostics.
    noise_bound : ndarray, shape (d,)
        The ``R_j^2`` the bound used (``Psi_jj`` or their upper confidence limits).
    lam : float
        The grid ``lambda`` that gave the smallest bound.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    record: IdentificationRecord
    noise_bound: NDArray[np.float64]
    lam: float

    @property
    def eps(self) -> float:
        return self.record.eps

    @property
    def confidence(self) -> float:
        return self.record.confidence

    @property
    def diagnostics(self) -> ResidualDiagnostics:
        return cast("ResidualDiagnostics", self.record.diagnostics)  # always set by identify()

    @property
    def noise_cov(self) -> NDArray[np.float64]:
        return cast("NDArray[np.float64]", self.record.noise_cov)  # always set by identify()

    @property
    def noise_known(self) -> bool:
        return self.record.noise_known


def _trajectory_arrays(x: ArrayLike, u: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    X = np.asarray(x, dtype=np.float64)
    U = np.asarray(u, dtype=np.float64)
    if X.ndim == 2:
        X = X[None]
    if U.ndim == 2:
        U = U[None]
    if X.ndim != 3 or U.ndim != 3:
        raise ShapeError(
            f"trajectories: x must be (N, L+1, d) and u (N, L, k), got shapes {X.shape} and {U.shape}"
        )
    N, L1, d = X.shape
    if U.shape[:2] != (N, L1 - 1) or L1 < 2:
        raise ShapeError(
            f"trajectories: x has shape {X.shape} (N, L+1, d), so u must be ({N}, {L1 - 1}, k), "
            f"got {U.shape}"
        )
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise ValidationError("trajectories: x or u contains NaN or Inf (a diverged rollout?)")
    return X, U


def identification_bound(
    G: NDArray[np.float64], noise_diag: NDArray[np.float64], *, delta: float
) -> tuple[float, float]:
    """The self-normalized bound ``eps`` (module docstring) and the ``lambda`` attaining it.

    Parameters
    ----------
    G : ndarray, shape (n, n)
        Gram matrix ``sum_t z_t z_t^T`` (positive definite).
    noise_diag : ndarray, shape (d,)
        Sub-Gaussian constants ``R_j^2`` of the noise coordinates.
    delta : float
        Failure probability.
    """
    w = np.linalg.eigvalsh(0.5 * (G + G.T))
    lmin = float(w[0])
    if not lmin > 0:
        return math.inf, math.nan
    d = noise_diag.size
    trace = float(np.sum(noise_diag))
    log_union = math.log(d * len(LAMBDA_GRID) / delta)
    best, best_lam = math.inf, math.nan
    for lam in LAMBDA_GRID:
        log_det = 0.5 * float(np.sum(np.log1p(w / lam)))
        beta2 = 2.0 * (1.0 + lam / lmin) * trace * (log_det + log_union)
        eps = math.sqrt(beta2 / lmin)
        if eps < best:
            best, best_lam = eps, lam
    return best, best_lam


def row_bounds(
    G: NDArray[np.float64], noise_diag: NDArray[np.float64], lam: float, *, delta: float
) -> NDArray[np.float64]:
    """``beta_j^2 = 2 R_j^2 log(det(I + G/lambda)^{1/2} d |grid| / delta)``.

    With probability ``1 - delta``, simultaneously for every ``lambda`` of :data:`LAMBDA_GRID`
    and every row ``j``, ``S_j^T (G + lambda I)^{-1} S_j <= beta_j^2`` (module docstring), i.e.
    ``e_j^T W e_j <= beta_j^2`` with ``W = G (G + lambda I)^{-1} G``, hence
    ``E W E^T <= (sum_j beta_j^2) I`` for the whole error matrix ``E``.
    """
    w = np.linalg.eigvalsh(0.5 * (G + G.T))
    log_det = 0.5 * float(np.sum(np.log1p(w / lam)))
    log_union = math.log(noise_diag.size * len(LAMBDA_GRID) / delta)
    return 2.0 * np.asarray(noise_diag, dtype=np.float64) * (log_det + log_union)


def _monomials(X: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quadratic and cubic monomials of the rows of ``X`` (T, n): all of them up to
    :data:`MONOMIALS_FULL_MAX` columns, else each column's square and cube."""
    n = X.shape[1]
    if n > MONOMIALS_FULL_MAX:
        return np.concatenate([X**2, X**3], axis=1)
    combos = [c for deg in (2, 3) for c in combinations_with_replacement(range(n), deg)]
    cols = [np.prod(X[:, list(c)], axis=1) for c in combos]
    return np.stack(cols, axis=1)


def _diagnostics(
    Z: NDArray[np.float64],
    Res: NDArray[np.float64],
    N: int,
    L: int,
    d: int,
    Psi: NDArray[np.float64] | None,
) -> ResidualDiagnostics:
    import scipy.stats  # here, not at the top: it costs ~0.5 s at start-up, paid by every command

    T, n = Z.shape
    messages = []
    # whiteness: Ljung-Box on residuals standardized per coordinate, lags within rollouts
    m = min(WHITENESS_LAGS, L // 4)
    white_p, max_rho = math.nan, math.nan
    if m >= 1 and T - n > 0:
        R3 = (Res / np.sqrt(np.mean(Res**2, axis=0) + 1e-300)).reshape(N, L, d)
        pvals, rhos = [], []
        for j in range(d):
            r = R3[:, :, j]
            denom = float(np.sum(r * r))
            q = 0.0  # Ljung-Box, pooled: rho_lag has variance about N (L - lag) / (N L)^2
            for lag in range(1, m + 1):
                rho = float(np.sum(r[:, lag:] * r[:, :-lag])) / denom
                rhos.append(abs(rho))
                q += rho**2 * (N * L) ** 2 / (N * (L - lag))
            pvals.append(float(scipy.stats.chi2.sf(q, m)))
        white_p, max_rho = min(1.0, d * min(pvals)), max(rhos)
        if white_p < WARN_PVALUE and max_rho > WARN_AUTOCORRELATION:
            messages.append(
                f"residuals are autocorrelated (lag correlation up to {max_rho:.2g}, "
                f"Ljung-Box p = {white_p:.2g})"
            )
    # nonlinearity: F-test of the residuals on monomials of degree 2 and 3 of z = [x; u]
    F = _monomials(Z)
    p = F.shape[1]
    nl_p, nl_frac = math.nan, math.nan
    if T - n - p > 0:
        F = F - Z @ np.linalg.lstsq(Z, F, rcond=None)[0]  # orthogonal to the linear regressors
        coef = np.linalg.lstsq(F, Res, rcond=None)[0]
        rss0 = np.sum(Res**2, axis=0)
        rss1 = np.sum((Res - F @ coef) ** 2, axis=0)
        frac = 1.0 - rss1 / np.maximum(rss0, 1e-300)
        with np.errstate(divide="ignore"):
            stat = ((rss0 - rss1) / p) / np.maximum(rss1 / (T - n - p), 1e-300)
        nl_p = min(1.0, d * float(np.min(scipy.stats.f.sf(stat, p, T - n - p))))
        nl_frac = float(np.max(frac))
        if nl_p < WARN_PVALUE and nl_frac > WARN_FRACTION:
            messages.append(
                f"residuals are explained by quadratic/cubic terms of [x; u] (up to {nl_frac:.0%} "
                f"of their variance, F-test p = {nl_p:.2g}): the task is nonlinear at this excitation"
            )
    ratio, noise_p = math.nan, math.nan
    if Psi is not None and T - n > 0:
        rss = np.sum(Res**2, axis=0)
        ratio = float(np.mean(rss / ((T - n) * np.diag(Psi))))
        noise_p = min(1.0, d * float(np.min(scipy.stats.chi2.sf(rss / np.diag(Psi), T - n))))
        if noise_p < WARN_PVALUE and ratio > WARN_NOISE_RATIO:
            messages.append(
                f"residuals are {ratio:.3g}x larger than the stated noise Psi (chi-square p = {noise_p:.2g})"
            )
    message = "; ".join(messages)
    if messages:
        message += "; the error bound assumes a linear plant with independent noise and does not hold"
    return ResidualDiagnostics(
        flagged=bool(messages),
        message=message,
        whiteness_pvalue=white_p,
        max_autocorrelation=max_rho,
        nonlinearity_pvalue=nl_p,
        nonlinear_fraction=nl_frac,
        noise_ratio=ratio,
        noise_pvalue=noise_p,
    )


def identify(
    x: ArrayLike,
    u: ArrayLike,
    *,
    confidence: float = 0.95,
    noise_cov: ArrayLike | None = None,
    name: str | None = None,
) -> Identification:
    """Least-squares ``[A, B]`` from trajectories, with a bound holding w.p. ``confidence``.

    Parameters
    ----------
    x : array_like, shape (N, L+1, d) or (L+1, d)
        States of ``N`` rollouts (or one trajectory).
    u : array_like, shape (N, L, k) or (L, k)
        The inputs applied (including the excitation).
    confidence : float, optional
        ``1 - delta`` in (0, 1).
    noise_cov : array_like, shape (d, d), optional
        The process-noise covariance ``Psi`` if known; else estimated from the residuals
        (module docstring: the confidence is then approximate).
    name : str, optional
        Named in error messages.

    Returns
    -------
    Identification

    Raises
    ------
    ShapeError, ValidationError
        Inconsistent shapes, non-finite data, a bad ``confidence`` or ``noise_cov``, too few
        samples (``T <= d + k``) or inputs that do not excite every direction (singular ``G``).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> A, B = np.array([[0.9]]), np.array([[1.0]])
    >>> x = np.zeros((1, 2001, 1)); u = rng.standard_normal((1, 2000, 1))
    >>> for t in range(2000):
    ...     x[0, t + 1] = A @ x[0, t] + B @ u[0, t] + 0.1 * rng.standard_normal(1)
    >>> ident = identify(x, u, noise_cov=[[0.01]])
    >>> bool(np.linalg.norm(np.hstack([ident.A - A, ident.B - B]), 2) <= ident.eps < 0.05)
    True
    """
    who = f"system {name!r}: " if name is not None else ""
    if not (isinstance(confidence, int | float) and 0 < confidence < 1):
        raise ValidationError(f"{who}confidence must be in (0, 1), got {confidence!r}")
    X, U = _trajectory_arrays(x, u)
    N, L1, d = X.shape
    L, k = L1 - 1, U.shape[2]
    n = d + k
    Z = np.concatenate([X[:, :-1], U], axis=2).reshape(N * L, n)
    Y = X[:, 1:].reshape(N * L, d)
    T = N * L
    G = Z.T @ Z
    _check_excitation(G, T, n, who)
    Theta = np.linalg.solve(G, Z.T @ Y).T  # (d, n)
    Res = Y - Z @ Theta.T
    Psi = None
    if noise_cov is not None:
        Psi = as_matrix(noise_cov, "noise_cov", system=name, shape=(d, d))
        check_symmetric(Psi, "noise_cov", system=name)
        check_definite(Psi, "noise_cov", system=name, strict=False)
    diag = _diagnostics(Z, Res, N, L, d, Psi)
    return identification_from_statistics(
        Theta, G, Res.T @ Res, T, confidence=confidence, noise_cov=Psi, diagnostics=diag, name=name
    )


def _check_excitation(G: NDArray[np.float64], T: int, n: int, who: str) -> NDArray[np.float64]:
    """The eigenvalues of ``G``; ValidationError if ``T <= n`` or ``G`` is singular."""
    if T <= n:
        raise ValidationError(f"{who}{T} transitions for {n} unknowns per row; need more than d + k = {n}")
    w = np.linalg.eigvalsh(G)
    if not w[0] > 1e-12 * max(w[-1], 1e-300):
        raise ValidationError(
            f"{who}the data do not excite every direction of [x; u] (Gram matrix singular: "
            f"lambda_min = {w[0]:.3g}, lambda_max = {w[-1]:.3g}); add input noise, or, if the rollouts "
            "grow, shorten them or excite with a stabilizing gain"
        )
    return cast("NDArray[np.float64]", w)


def identification_from_statistics(
    Theta: ArrayLike,
    G: ArrayLike,
    residual_ss: ArrayLike,
    samples: int,
    *,
    confidence: float,
    noise_cov: ArrayLike | None = None,
    diagnostics: ResidualDiagnostics | None = None,
    name: str | None = None,
) -> Identification:
    """The bound of :func:`identify` from the least-squares sufficient statistics.

    What :func:`identify` computes after the fit, for data kept as statistics (e.g. a running
    QR factor of ``[Z, Y]``): the noise bound (a given ``Psi``, or the chi-square upper limits of
    ``Psi_jj`` with the bound at ``delta / 2``; module docstring), ``eps``, the metric ``W`` and
    the row bounds ``beta_j^2``.

    Parameters
    ----------
    Theta : array_like, shape (d, n)
        The least-squares ``[A_hat, B_hat]``.
    G : array_like, shape (n, n)
        ``sum_t z_t z_t^T``.
    residual_ss : array_like, shape (d, d)
        ``sum_t r_t r_t^T`` of the residuals ``r_t = x_{t+1} - Theta_hat z_t``.
    samples : int
        Transitions ``T``.
    confidence : float
        ``1 - delta`` in (0, 1).
    noise_cov : array_like, shape (d, d), optional
        A known ``Psi`` (validated by the caller).
    diagnostics : ResidualDiagnostics, optional
        Stored in the record.
    name : str, optional
        Named in error messages.

    Raises
    ------
    ValidationError
        ``T <= n``, a singular ``G`` or a bad ``confidence``.
    """
    import scipy.stats

    who = f"system {name!r}: " if name is not None else ""
    if not (isinstance(confidence, int | float) and 0 < confidence < 1):
        raise ValidationError(f"{who}confidence must be in (0, 1), got {confidence!r}")
    Th = np.asarray(Theta, dtype=np.float64)
    Gm = np.asarray(G, dtype=np.float64)
    RSS = np.asarray(residual_ss, dtype=np.float64)
    d, n = Th.shape
    T = int(samples)
    w = _check_excitation(Gm, T, n, who)
    delta = 1.0 - confidence
    if noise_cov is not None:
        noise_diag = np.diag(np.asarray(noise_cov, dtype=np.float64)).copy()
        bound_delta = delta
    else:
        noise_diag = np.diag(RSS) / scipy.stats.chi2.ppf(delta / (2 * d), T - n)
        bound_delta = delta / 2
    eps, lam = identification_bound(Gm, noise_diag, delta=bound_delta)
    metric, gamma, rows = None, math.nan, None
    if math.isfinite(lam):
        metric = Gm @ np.linalg.solve(Gm + lam * np.eye(n), Gm)
        metric = 0.5 * (metric + metric.T)
        rows = row_bounds(Gm, noise_diag, lam, delta=bound_delta)
        gamma = float(np.sum(rows))
    record = IdentificationRecord(
        eps=eps,
        confidence=float(confidence),
        samples=T,
        noise_cov=RSS / (T - n),
        noise_known=noise_cov is not None,
        gram_min_eig=float(w[0]),
        diagnostics=diagnostics,
        metric=metric,
        gamma=gamma,
        row_gamma=rows,
    )
    return Identification(A=Th[:, :d].copy(), B=Th[:, d:].copy(), record=record, noise_bound=noise_diag,
                          lam=lam)


@dataclass(frozen=True, eq=False)
class QuadraticCostFit:
    """Stage costs fitted as ``g(x, u) = x^T Q x + u^T R u`` (:func:`fit_quadratic_cost`).

    Attributes
    ----------
    Q, R : ndarray
        Symmetric least-squares fits.
    relative_residual : float
        ``||g - g_fit|| / ||g||``.
    cross_norm : float
        ``||N||_2`` of the fitted cross term ``2 x^T N u`` (0 for a cost of the assumed form).
    """

    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    relative_residual: float
    cross_norm: float

    @property
    def scale(self) -> float:
        """``max(||Q||_2, ||R||_2)``: the unit of the tolerances below."""
        return max(float(np.linalg.norm(self.Q, 2)), float(np.linalg.norm(self.R, 2)), 1e-300)

    @property
    def definite(self) -> bool:
        """``Q >= 0`` and ``R > 0`` to :data:`COST_FIT_RTOL` (relative to :attr:`scale`)."""
        q_min = float(np.linalg.eigvalsh(0.5 * (self.Q + self.Q.T))[0])
        r_min = float(np.linalg.eigvalsh(0.5 * (self.R + self.R.T))[0])
        return q_min >= -COST_FIT_RTOL * self.scale and r_min > COST_FIT_RTOL * self.scale

    @property
    def exact(self) -> bool:
        """The costs are ``x^T Q x + u^T R u`` to :data:`COST_FIT_RTOL` (residual and cross term)."""
        return self.relative_residual <= COST_FIT_RTOL and self.cross_norm <= COST_FIT_RTOL * self.scale

    def matrices(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Symmetric ``Q``, ``R`` with ``Q``'s negative rounding (``>= -COST_FIT_RTOL scale`` when
        :attr:`definite`) shifted to ``Q >= 0``."""
        Q, R = 0.5 * (self.Q + self.Q.T), 0.5 * (self.R + self.R.T)
        q_min = float(np.linalg.eigvalsh(Q)[0])
        return Q + max(0.0, -q_min) * np.eye(Q.shape[0]), R


def fit_quadratic_cost(x: ArrayLike, u: ArrayLike, g: ArrayLike) -> QuadraticCostFit:
    """Least-squares ``Q, R`` (and a cross term ``N``) with ``g_t = z_t^T [[Q, N], [N^T, R]] z_t``.

    Parameters
    ----------
    x : array_like, shape (T, d)
    u : array_like, shape (T, k)
    g : array_like, shape (T,)
        The stage cost of ``(x_t, u_t)``.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> x, u = rng.standard_normal((50, 2)), rng.standard_normal((50, 1))
    >>> fit = fit_quadratic_cost(x, u, x[:, 0] ** 2 + 0.1 * x[:, 1] ** 2 + 1e-3 * u[:, 0] ** 2)
    >>> np.round(np.diag(fit.Q), 12).tolist(), np.round(fit.R, 12).tolist(), fit.relative_residual < 1e-12
    ([1.0, 0.1], [[0.001]], True)
    """
    X = np.asarray(x, dtype=np.float64)
    U = np.asarray(u, dtype=np.float64)
    c = np.asarray(g, dtype=np.float64).reshape(-1)
    Z = np.concatenate([X, U], axis=1)
    n, d = Z.shape[1], X.shape[1]
    pairs = list(combinations_with_replacement(range(n), 2))
    F = np.stack([Z[:, i] * Z[:, j] * (1.0 if i == j else 2.0) for i, j in pairs], axis=1)
    coef = np.linalg.lstsq(F, c, rcond=None)[0]
    M = np.zeros((n, n))
    for (i, j), v in zip(pairs, coef, strict=True):
        M[i, j] = M[j, i] = v
    resid = float(np.linalg.norm(F @ coef - c)) / max(float(np.linalg.norm(c)), 1e-300)
    return QuadraticCostFit(
        Q=M[:d, :d], R=M[d:, d:], relative_residual=resid, cross_norm=float(np.linalg.norm(M[:d, d:], 2))
    )
