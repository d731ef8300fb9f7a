"""Robustness radii of a discrete-time closed loop ``A_K`` against input perturbations ``B Delta``.

Pure numpy/scipy kernels used by :mod:`lqr_meta_analysis.certify.lemma1`:

* :func:`hinf_norm` -- ``||(zI - A)^{-1} B||_inf`` (H-infinity norm of ``(A, B, I, 0)``) by the
  Boyd-Balakrishnan / Bruinsma-Steinbuch level-set iteration on the symplectic pencil, with a
  certified upper bound from the discrete bounded-real lemma (Riccati solution plugged into
  the LMI and checked by Cholesky).
* :func:`real_stability_radius` -- Qiu et al. (1995) real structured stability radius (frequency
  sweep and refinement vectorized over frequencies with stacked SVD / eigenvalue calls).
* :func:`directional_radius` -- exact ``t* = sup{t : rho(A - t W) < 1 on [0, t]}`` from a
  quadratic eigenvalue problem in Kronecker form.

References
----------
S. Boyd, V. Balakrishnan, "A regularity result for the singular values of a transfer matrix and
a quadratically convergent algorithm for computing its L-infinity norm", Syst. Control Lett. 1990.
N. A. Bruinsma, M. Steinbuch, "A fast algorithm to compute the H-infinity norm of a transfer
function matrix", Syst. Control Lett. 1990.
L. Qiu, B. Bernhardsson, A. Rantzer, E. J. Davison, P. M. Young, J. C. Doyle, "A formula for
computation of the real stability radius", Automatica 31(6), 1995.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

__all__ = [
    "HinfNorm",
    "hinf_norm",
    "sigma_max_at",
    "real_stability_radius",
    "directional_radius",
    "directional_bracket",
    "mu_real",
]

#: Relative gap ``upper / lower - 1`` at which the level-set iteration stops.
HINF_RTOL = 1e-9
#: An eigenvalue ``z`` of the symplectic pencil counts as on the unit circle if ``||z| - 1| <= this``.
#: Counting near-circle eigenvalues as on it is the conservative choice (the iteration goes on).
CIRCLE_TOL = 1e-6
#: Relative Cholesky margin for the bounded-real-lemma certificate.
BRL_MARGIN = 1e-12


def sigma_max_at(A: NDArray[np.float64], B: NDArray[np.float64], theta: float) -> float:
    """``sigma_max((e^{i theta} I - A)^{-1} B)``."""
    z = np.exp(1j * theta)
    G = np.linalg.solve(z * np.eye(A.shape[0]) - A, B)
    return float(np.linalg.norm(G, 2))


def _sigma_max_batch(A: NDArray[np.float64], B: NDArray[np.float64], theta: NDArray[np.float64]):
    """``sigma_max((e^{i theta_j} I - A)^{-1} B)`` for all ``theta_j`` (stacked solve and SVD)."""
    theta = np.asarray(theta, dtype=np.float64)
    if theta.size == 0:
        return np.zeros(0)
    return np.linalg.norm(_transfer(A, B, theta), 2, axis=(-2, -1))


@dataclass(frozen=True)
class HinfNorm:
    """H-infinity norm of ``G(z) = (zI - A)^{-1} B`` and how it was established.

    Attributes
    ----------
    lower : float
        ``sigma_max(G(e^{i theta_peak}))`` -- attained, so a valid lower bound.
    upper : float
        A level with no unit-circle eigenvalue of the symplectic pencil (upper bound up to
        eigenvalue accuracy).
    certified_upper : float or None
        A level ``gamma`` at which the bounded-real-lemma LMI
        ``[[A^T P A - P + I, A^T P B], [B^T P A, B^T P B - gamma^2 I]] < 0`` was verified by
        Cholesky for the Riccati solution ``P`` (a numpy-checked proof of ``||G||_inf < gamma``),
        or None if that check did not pass.
    theta_peak : float
        Frequency of the peak in ``[0, pi]``.
    iterations : int
    """

    lower: float
    upper: float
    certified_upper: float | None
    theta_peak: float
    iterations: int

    @property
    def value(self) -> float:
        return self.lower


def _pencil_circle_angles(
    A: NDArray[np.float64], B: NDArray[np.float64], gamma: float
) -> NDArray[np.float64]:
    """Angles in ``[0, pi]`` of unit-circle eigenvalues of the symplectic pencil at level ``gamma``.

    ``gamma`` is a singular value of ``G(z)``, ``|z| = 1``, iff
    ``gamma^2 (zI - A)(z^{-1} I - A^T) - B B^T`` is singular; with ``y = (z^{-1} I - A^T) x``
    this is ``z [[I, 0], [I, A^T]] [y; x] = [[A, B B^T / gamma^2], [0, I]] [y; x]``.
    """
    d = A.shape[0]
    I, O = np.eye(d), np.zeros((d, d))
    N = np.block([[A, B @ B.T / gamma**2], [O, I]])
    M = np.block([[I, O], [I, A.T]])
    z = scipy.linalg.eigvals(N, M)
    z = z[np.isfinite(z)]
    on = z[np.abs(np.abs(z) - 1.0) <= CIRCLE_TOL]
    return np.unique(np.round(np.abs(np.angle(on)), 14))


def _brl_certificate(A: NDArray[np.float64], B: NDArray[np.float64], gamma: float, slack: float) -> bool:
    """Whether the bounded-real-lemma LMI holds strictly at ``gamma`` (Cholesky-checked).

    For ``x = (zI - A)^{-1} B u`` with ``|z| = 1`` the quadratic form of the LMI equals
    ``(|z|^2 - 1) x^* P x + |x|^2 - gamma^2 |u|^2 = |x|^2 - gamma^2 |u|^2``, so negative
    definiteness proves ``sigma_max(G(z)) < gamma`` on the whole unit circle (no sign condition
    on ``P`` is needed). ``P`` solves the Riccati equation of the LMI with ``Q = (1 + slack) I``,
    which makes the Schur complement ``-slack I`` (strict), if ``gamma > sqrt(1 + slack) ||G||_inf``.
    """
    d, k = B.shape
    try:
        P = scipy.linalg.solve_discrete_are(A, B, (1 + slack) * np.eye(d), -(gamma**2) * np.eye(k))
    except (np.linalg.LinAlgError, ValueError):
        return False
    if not np.all(np.isfinite(P)):
        return False
    P = 0.5 * (P + P.T)
    L = np.block(
        [[A.T @ P @ A - P + np.eye(d), A.T @ P @ B], [B.T @ P @ A, B.T @ P @ B - gamma**2 * np.eye(k)]]
    )
    L = 0.5 * (L + L.T)
    scale = max(1.0, float(np.linalg.norm(L, 2)))
    try:
        np.linalg.cholesky(-L - BRL_MARGIN * scale * np.eye(d + k))
    except np.linalg.LinAlgError:
        return False
    return True


def _zoom_max(f, lo: float, hi: float, *, tol: float = 1e-12, points: int = 8) -> tuple[float, float]:
    """Maximize a (locally unimodal) function on ``[lo, hi]`` by zooming: ``points`` interior
    points per step in one stacked call ``f(array)``, the bracket shrunk to the neighbours of
    the best one, until it is narrower than ``tol``. Returns ``(argmax, max)`` of the values
    evaluated (attained)."""
    best_t, best_v = 0.5 * (lo + hi), -math.inf
    frac = np.arange(1, points + 1) / (points + 1)
    while hi - lo > tol:
        x = lo + (hi - lo) * frac
        v = f(x)
        j = int(np.argmax(v))
        if v[j] > best_v:
            best_t, best_v = float(x[j]), float(v[j])
        step = (hi - lo) / (points + 1)
        lo, hi = max(lo, float(x[j]) - step), min(hi, float(x[j]) + step)
    return best_t, best_v


def hinf_norm(
    A: NDArray[np.float64], B: NDArray[np.float64], *, rtol: float = HINF_RTOL, max_iter: int = 60
) -> HinfNorm:
    """``||(zI - A)^{-1} B||_inf`` for Schur-stable ``A`` (level-set iteration + certificate).

    Each iteration takes ``gamma = (1 + 2 rtol) * lower``; if the symplectic pencil has no
    unit-circle eigenvalue, ``gamma`` is an upper bound and the iteration stops; otherwise the
    circle eigenvalues give intervals where ``sigma_max >= gamma`` and ``sigma_max`` at their
    midpoints (refined by zooming, :func:`_zoom_max`) raises the lower bound (quadratic convergence).
    A bounded-real-lemma certificate is then tried at ``upper * (1 + 1e-6)``, ``(1 + 1e-4)`` and
    ``(1 + 1e-2)``.
    """
    d = A.shape[0]
    eig = np.linalg.eigvals(A)
    cands = np.concatenate([[0.0, math.pi], np.abs(np.angle(eig)), np.linspace(0, math.pi, 33)])
    vals = _sigma_max_batch(A, B, cands)
    j = int(np.argmax(vals))
    lower, theta = float(vals[j]), float(cands[j])
    upper = math.inf
    it = 0
    while it < max_iter:
        it += 1
        if lower == 0.0:
            upper = 0.0
            break
        gamma = (1 + 2 * rtol) * lower
        angles = _pencil_circle_angles(A, B, gamma)
        if angles.size == 0:
            upper = gamma
            break
        pts = angles if angles.size < 2 else np.concatenate([angles, 0.5 * (angles[1:] + angles[:-1])])
        improved = False
        pv = _sigma_max_batch(A, B, pts)
        jp = int(np.argmax(pv))
        if pv[jp] > lower:
            lower, theta, improved = float(pv[jp]), float(pts[jp]), True
        # local refinement around the best point
        w = 1e-2
        t_ref, v_ref = _zoom_max(
            lambda t: _sigma_max_batch(A, B, t), max(0.0, theta - w), min(math.pi, theta + w)
        )
        if v_ref > lower:
            lower, theta, improved = v_ref, t_ref, True
        if not improved:
            # cannot raise the lower bound: the circle eigenvalues are rounding artefacts at a peak
            upper = gamma
            gamma2 = gamma * (1 + 1e3 * rtol)
            if _pencil_circle_angles(A, B, gamma2).size == 0:
                upper = gamma2
            else:
                upper = math.inf
            break
    certified = None
    if math.isfinite(upper) and d > 0:
        for f in (1e-6, 1e-4, 1e-2):
            g = upper * (1 + f)
            if _brl_certificate(A, B, g, f):
                certified = g
                break
    return HinfNorm(lower=lower, upper=upper, certified_upper=certified, theta_peak=theta, iterations=it)


#: Bracket of Qiu et al.'s scaling ``gamma``: ``log gamma`` in ``[log GAMMA_MIN, 0]``.
GAMMA_MIN = 1e-8
_INVPHI = (math.sqrt(5.0) - 1.0) / 2.0
#: Golden-section steps in ``log gamma`` of the coarse sweep, before and after pruning
#: (``log gamma`` to ~``1e-3``; an upper estimate of ``mu_R`` at each grid frequency, used only
#: to rank them).
SWEEP_GAMMA_STEPS = (8, 18)
#: Eigenvalues ``lambda`` of ``A`` with ``1 - |lambda| <`` this many grid steps add their angle to
#: the sweep (a resonance of half-width ``~1 - |lambda|`` could fall between grid points).
RESONANCE_STEPS = 4
#: Relative margin below the converged ``mu_R`` of the best sweep frequencies under which a
#: frequency's coarse upper estimate is pruned.
FLOOR_MARGIN = 1e-4
#: Golden-section steps of the refinement in ``theta`` (bracket ``2 pi / (grid - 1)`` to ~``2e-7``).
REFINE_THETA_STEPS = 26
#: ``theta`` tolerance of the zoom refinement (small systems), its points per step, and the
#: largest ``2 min(d, k)`` (size of Qiu's Gram matrix) that uses it instead of golden section.
REFINE_THETA_TOL = 2e-7
ZOOM_POINTS = 6
ZOOM_MAX_SIZE = 8
#: Tolerance in ``log gamma`` inside the refinement, and the smallest half-width of its
#: warm-started bracket.
REFINE_GAMMA_TOL = 4e-6
REFINE_GAMMA_WIDTH = 0.05
#: Golden-section steps of the final, precise evaluation at the peak (``log gamma`` to ~``3e-10``).
FINAL_GAMMA_STEPS = 52


def _golden_min(f, lo: NDArray[np.float64], hi: NDArray[np.float64], steps: int):
    """Vectorized golden-section minimization of ``f`` (elementwise unimodal) on ``[lo, hi]``.

    ``f`` maps an array of points (one per problem) to their values. Returns the smallest
    value *evaluated* per problem and where (so the value is attained, never extrapolated).
    """
    a, b = lo.astype(np.float64).copy(), hi.astype(np.float64).copy()
    c = b - _INVPHI * (b - a)
    d = a + _INVPHI * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(steps):
        left = fc < fd  # the minimum lies in [a, d]
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        x = np.where(left, b - _INVPHI * (b - a), a + _INVPHI * (b - a))
        fx = f(x)
        c, d, fc, fd = (
            np.where(left, x, d),
            np.where(left, c, x),
            np.where(left, fx, fd),
            np.where(left, fc, fx),
        )
    take_c = fc <= fd
    return np.where(take_c, fc, fd), np.where(take_c, c, d)


def _qiu_parts(M: NDArray[np.complex128], *, tall: bool = False):
    """``Re M``, ``Im M`` of a stack ``(n, d, k)``; with ``tall``, transposed if ``d < k``
    (smaller Gram matrices; ``mu_R(M) = mu_R(M^T)`` since ``det(I - Delta M) =
    det(I - M^T Delta^T)``, though with ``gamma`` truncated to ``[GAMMA_MIN, 1]`` the two
    evaluations can differ in the last digits, so only the ranking passes use it)."""
    if tall and M.shape[-2] < M.shape[-1]:
        M = np.swapaxes(M, -1, -2)
    return np.ascontiguousarray(M.real), np.ascontiguousarray(M.imag)


def _qiu_matrix(Re: NDArray[np.float64], Im: NDArray[np.float64], lg: NDArray[np.float64]):
    """Stack of ``[[Re, -gamma Im], [Im / gamma, Re]]`` with ``gamma = exp(lg)``."""
    g = np.exp(lg)[:, None, None]
    top = np.concatenate([Re, -g * Im], axis=-1)
    bottom = np.concatenate([Im / g, Re], axis=-1)
    return np.concatenate([top, bottom], axis=-2)


def _s2_svd(Re, Im, lg):
    """``sigma_2`` of the Qiu matrices by a stacked SVD (backward stable)."""
    return np.linalg.svd(_qiu_matrix(Re, Im, lg), compute_uv=False)[:, 1]


def _gram_parts(Re, Im):
    RR = np.swapaxes(Re, -1, -2) @ Re
    II = np.swapaxes(Im, -1, -2) @ Im
    RI = np.swapaxes(Re, -1, -2) @ Im
    return RR, II, RI


def _s2_gram(parts, lg):
    """``sigma_2`` of the Qiu matrices from the eigenvalues of their Gram matrices

    ``X^T X = [[RR + II / g^2, RI^T / g - g RI], [., RR + g^2 II]]`` (``RR = Re^T Re``,
    ``II = Im^T Im``, ``RI = Re^T Im``), assembled without forming ``X``. Accurate to about
    ``eps sigma_1^2 / sigma_2`` (squaring), which is enough to *rank* frequencies; every reported
    value is re-evaluated with :func:`_s2_svd`.
    """
    RR, II, RI = parts
    n, k, _ = RR.shape
    g = np.exp(lg)[:, None, None]
    X = np.empty((n, 2 * k, 2 * k))
    X[:, :k, :k] = RR + II / g**2
    off = np.swapaxes(RI, -1, -2) / g - g * RI
    X[:, :k, k:] = off
    X[:, k:, :k] = np.swapaxes(off, -1, -2)
    X[:, k:, k:] = RR + g**2 * II
    w = np.linalg.eigvalsh(X)
    return np.sqrt(np.maximum(w[:, -2], 0.0))


def _mu_warm(
    M: NDArray[np.complex128], lg0: NDArray[np.float64] | None, width: NDArray[np.float64] | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``mu_R`` of a stack with the ``log gamma`` search started near ``lg0`` (Gram-based).

    Golden section on ``[lg0 - width, lg0 + width]`` (clipped to ``[log GAMMA_MIN, 0]``) to
    ``REFINE_GAMMA_TOL``. Since ``sigma_2`` is unimodal (quasiconvex) in ``log gamma``, a
    minimum found strictly below the values at both bracket ends (or at an end that is the end
    of the whole range) is the global one; where this check fails the full range is searched.
    Returns the values and the minimizers.
    """
    Re, Im = _qiu_parts(M, tall=True)
    parts = _gram_parts(Re, Im)
    f = lambda lg: _s2_gram(parts, lg)  # noqa: E731
    n = Re.shape[0]
    lgmin = math.log(GAMMA_MIN)
    if lg0 is None or width is None:
        val, arg = _golden_min(f, np.full(n, lgmin), np.zeros(n), _steps(-lgmin, REFINE_GAMMA_TOL))
        f0 = f(np.zeros(n))
        return np.minimum(val, f0), np.where(f0 < val, 0.0, arg)
    lo = np.clip(lg0 - width, lgmin, 0.0)
    hi = np.clip(lg0 + width, lgmin, 0.0)
    val, arg = _golden_min(f, lo, hi, _steps(float(np.max(hi - lo)), REFINE_GAMMA_TOL))
    fe = _s2_gram(tuple(np.concatenate([x, x]) for x in parts), np.concatenate([lo, hi]))
    flo, fhi = fe[:n], fe[n:]
    ok = ((lo <= lgmin) | (val < flo)) & ((hi >= 0.0) | (val < fhi))
    arg = np.where(flo < val, lo, arg)
    val = np.minimum(val, flo)
    arg = np.where(fhi < val, hi, arg)
    val = np.minimum(val, fhi)
    bad = np.flatnonzero(~ok)
    if bad.size:
        val[bad], arg[bad] = _mu_warm(M[bad], None, None)
    return val, arg


def _steps(width: float, tol: float) -> int:
    """Golden-section steps that shrink a bracket of ``width`` below ``tol``."""
    return max(1, math.ceil(math.log(max(width / tol, 1.0)) / -math.log(_INVPHI)))


@overload
def _mu_batch(
    M: NDArray[np.complex128], steps: int, *, gram: bool, prune_below: None = None
) -> NDArray[np.float64]: ...


@overload
def _mu_batch(
    M: NDArray[np.complex128], steps: tuple[int, int], *, gram: bool, prune_below: float
) -> NDArray[np.float64]: ...


def _mu_batch(
    M: NDArray[np.complex128],
    steps: int | tuple[int, int],
    *,
    gram: bool,
    prune_below: float | None = None,
) -> NDArray[np.float64]:
    """``mu_R`` (Qiu et al. 1995) of each matrix of a stack ``(n, d, k)``: golden section in
    ``log gamma`` on ``[log GAMMA_MIN, 0]`` vectorized over the stack, plus ``gamma = 1``.

    Each value is an evaluated ``sigma_2`` (an upper estimate of the infimum over ``gamma``).
    Real matrices (``||Im M||_F <= 1e-13 ||Re M||_F``) get ``sigma_1(Re M)`` exactly.
    With ``prune_below = L`` (``steps`` then a pair ``(s1, s2)``), a first pass of ``s1`` steps
    gives upper estimates; matrices whose estimate is already ``< L`` keep it (they cannot
    exceed ``L``), the others get a fresh pass of ``s2`` steps.
    """
    Re, Im = _qiu_parts(M, tall=gram)
    n = Re.shape[0]
    if Re.shape[-1] == 0 or n == 0:
        return np.zeros(n)
    nre = np.linalg.norm(Re, axis=(-2, -1))
    real = np.linalg.norm(Im, axis=(-2, -1)) <= 1e-13 * np.maximum(1.0, nre)
    out = np.empty(n)
    if real.any():
        out[real] = np.linalg.norm(Re[real], 2, axis=(-2, -1))
    cx = np.flatnonzero(~real)

    def solve(rows: NDArray[np.intp], nsteps: int) -> NDArray[np.float64]:
        R, I = Re[rows], Im[rows]
        if gram:
            parts = _gram_parts(R, I)
            f = lambda lg: _s2_gram(parts, lg)  # noqa: E731
        else:
            f = lambda lg: _s2_svd(R, I, lg)  # noqa: E731
        m = rows.size
        best, _ = _golden_min(f, np.full(m, math.log(GAMMA_MIN)), np.zeros(m), nsteps)
        return np.minimum(best, f(np.zeros(m)))

    if cx.size:
        if prune_below is None:
            assert not isinstance(steps, tuple), "one pass: steps is an int (see the overloads)"
            out[cx] = solve(cx, int(steps))
        else:
            assert isinstance(steps, tuple), "pruned passes: steps is a pair (s1, s2) (see the overloads)"
            s1, s2 = steps
            out[cx] = solve(cx, s1)
            again = cx[out[cx] >= prune_below]
            if again.size:
                out[again] = solve(again, s2)
    return out


def mu_real(M: NDArray[np.complex128], *, gamma_min: float = GAMMA_MIN, xatol: float = 1e-10) -> float:
    """Qiu et al.'s real structured singular value of a complex matrix ``M``:

    .. math:: \\mu_R(M) = \\inf_{\\gamma \\in (0, 1]} \\sigma_2\\left(\\begin{bmatrix}
              \\operatorname{Re} M & -\\gamma \\operatorname{Im} M \\\\
              \\gamma^{-1} \\operatorname{Im} M & \\operatorname{Re} M \\end{bmatrix}\\right)

    (``sigma_2`` the second largest singular value; unimodal in ``gamma``, Qiu et al. 1995),
    minimized over ``log gamma`` in ``[log gamma_min, 0]`` by golden section (SVD-based) to
    ``xatol``. For a real ``M`` it is ``sigma_1(M)``.
    """
    M = np.asarray(M, dtype=np.complex128)
    width = -math.log(gamma_min)
    steps = max(1, math.ceil(math.log(max(width / xatol, 1.0)) / -math.log(_INVPHI)))
    Re, Im = _qiu_parts(M[None])
    if np.linalg.norm(Im) <= 1e-13 * max(1.0, float(np.linalg.norm(Re))):
        return float(np.linalg.norm(Re[0], 2))
    f = lambda lg: _s2_svd(Re, Im, lg)  # noqa: E731
    best, _ = _golden_min(f, np.array([math.log(gamma_min)]), np.zeros(1), steps)
    return float(min(best[0], f(np.zeros(1))[0]))


def _transfer(A: NDArray[np.float64], B: NDArray[np.float64], theta: NDArray[np.float64]):
    """Stack ``G(e^{i theta_j}) = (e^{i theta_j} I - A)^{-1} B``, shape ``(n, d, k)``."""
    d = A.shape[0]
    Z = np.exp(1j * theta)[:, None, None] * np.eye(d) - A
    return np.linalg.solve(Z, np.broadcast_to(B.astype(np.complex128), (theta.size, *B.shape)))


def _warm_width(arg: NDArray[np.float64], lg0: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """Next half-width of the warm-started ``log gamma`` bracket: twice the last move of the
    minimizer (it drifts, e.g. like ``log theta`` near ``theta = 0``), at least REFINE_GAMMA_WIDTH."""
    if lg0 is None:
        return np.full(arg.shape, REFINE_GAMMA_WIDTH)
    return np.clip(2.0 * np.abs(arg - lg0), REFINE_GAMMA_WIDTH, -math.log(GAMMA_MIN))


def _refine_golden(A, B, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Golden-section maximization of ``mu_R(G(e^{i theta}))`` on each ``[lo_j, hi_j]`` at once
    (one new point per candidate and step; the fewest ``mu_R`` evaluations, for large systems)."""
    last: list = [None, None]

    def neg_mu(t: NDArray[np.float64]) -> NDArray[np.float64]:
        lg0, width = last
        val, arg = _mu_warm(_transfer(A, B, t), lg0, width)
        last[:] = [arg, _warm_width(arg, lg0)]
        return -val

    return _golden_min(neg_mu, lo, hi, REFINE_THETA_STEPS)[1]


def _refine_zoom(A, B, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Maximization of ``mu_R(G(e^{i theta}))`` on each ``[lo_j, hi_j]`` by zooming: ``ZOOM_POINTS``
    equispaced interior points per candidate in one stacked evaluation, the bracket shrunk to the
    neighbours of the best (valid for a unimodal peak, like golden section) by
    ``(ZOOM_POINTS + 1) / 2`` per step. Fewer sequential steps than golden section (for small
    systems, where the cost of a stacked call hardly depends on its size)."""
    n, m = lo.size, ZOOM_POINTS
    frac = np.arange(1, m + 1) / (m + 1)
    rows = np.arange(n)
    best_v, best_t = np.full(n, -np.inf), 0.5 * (lo + hi)
    lg0 = width = None
    ratio = max(float(np.max(hi - lo)) / REFINE_THETA_TOL, 1.0)
    steps = max(1, math.ceil(math.log(ratio) / math.log((m + 1) / 2)))
    for _ in range(steps):
        x = lo[:, None] + (hi - lo)[:, None] * frac
        val, arg = _mu_warm(
            _transfer(A, B, x.ravel()),
            None if lg0 is None else np.repeat(lg0, m),
            None if width is None else np.repeat(width, m),
        )
        val, arg = val.reshape(n, m), arg.reshape(n, m)
        j = np.argmax(val, axis=1)
        vj, tj, aj = val[rows, j], x[rows, j], arg[rows, j]
        better = vj > best_v
        best_v, best_t = np.where(better, vj, best_v), np.where(better, tj, best_t)
        if lg0 is None:
            width = np.full(n, REFINE_GAMMA_WIDTH)
        else:  # twice the largest move of the minimizer from the previous best point
            move = np.max(np.abs(arg - lg0[:, None]), axis=1)
            width = np.clip(2.0 * move, REFINE_GAMMA_WIDTH, -math.log(GAMMA_MIN))
        lg0 = aj
        step = (hi - lo) / (m + 1)
        lo, hi = np.maximum(lo, tj - step), np.minimum(hi, tj + step)
    return best_t


def real_stability_radius(
    A: NDArray[np.float64], B: NDArray[np.float64], *, grid: int = 128, candidates: int = 3
) -> tuple[float, float]:
    """Real stability radius ``r_R = [sup_theta mu_R(G(e^{i theta}))]^{-1}`` of ``A - B Delta``.

    ``G(z) = (zI - A)^{-1} B``; ``Delta`` real ``k x d`` measured in the spectral norm
    (Qiu et al. 1995; ``mu_R`` is :func:`mu_real`). All steps are vectorized over frequencies:

    1. sweep: ``G`` on ``grid`` frequencies in ``[0, pi]`` plus the angles of the eigenvalues
       of ``A`` within ``RESONANCE_STEPS`` grid steps of the unit circle (one stacked solve), and
       upper estimates of ``mu_R`` at all of them at once, each pass only where the previous
       estimate is not below a lower bound ``L`` of the supremum: ``sigma_1(G) >= mu_R(G)``
       first; then golden section in ``log gamma`` (``SWEEP_GAMMA_STEPS[0]`` steps, ``sigma_2``
       from stacked Gram eigenvalues); ``L`` is ``mu_R = sigma_1(G)`` at the real frequencies
       ``0, pi``, raised to the converged ``mu_R`` of the ``candidates`` best coarse
       frequencies (less ``FLOOR_MARGIN``); the survivors get ``SWEEP_GAMMA_STEPS[1]`` steps;
    2. refinement around the ``candidates`` best local maxima of the sweep, on
       ``[theta_j - h, theta_j + h]`` (``h`` the grid step), all candidates at once: zooming
       with ``ZOOM_POINTS`` points per step for small systems (``2 min(d, k) <= ZOOM_MAX_SIZE``),
       golden section otherwise; each ``mu_R`` from stacked Gram eigenvalues with the
       ``log gamma`` search warm-started at the previous minimizer (:func:`_mu_warm`, which
       falls back to the whole range when the quasiconvexity check fails);
    3. the refined points and the best grid points are re-evaluated precisely (stacked SVD,
       ``log gamma`` to ~3e-10) and the largest value is returned.

    Cost (2 cores, loaded): ~15-20 ms at ``(d, k) = (2, 2)``, ~90 ms at ``(20, 10)``; the
    pruning keeps the number of full ``mu_R`` evaluations roughly independent of ``d``. Tested
    against an independent brute-force dense grid (scipy's Brent search per frequency) and
    against ``1 / ||G||_inf`` where the peak is at a real frequency.

    Because the value is attained at a frequency, ``1 / sup`` is an upper estimate of ``r_R``
    (exact if the peak was located; a peak narrower than the grid step that is not near a
    grid point can be missed); it is not a certificate. For ``d = k = 1`` and for peaks at the
    real frequencies ``0`` and ``pi`` it equals ``1 / ||G||_inf`` when that is where the
    H-infinity peak is.

    Returns
    -------
    (radius, theta_peak)
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if A.shape[0] == 0 or B.shape[1] == 0:
        return math.inf, 0.0
    h = math.pi / (grid - 1)
    lam = np.linalg.eigvals(A)
    # eigenvalue angles where a resonance may be narrower than the grid step
    near = lam[np.abs(lam) > 1.0 - RESONANCE_STEPS * h]
    ts = np.unique(np.concatenate([np.linspace(0, math.pi, grid), np.abs(np.angle(near))]))
    G = _transfer(A, B, ts)
    # mu_R at the real frequencies 0 and pi is sigma_1(G): a lower bound of the supremum, so a
    # frequency whose upper estimate is already below it cannot hold the peak (pruned early);
    # sigma_1(G) >= mu_R(G) is the first, free, upper estimate
    ends = [0, ts.size - 1]
    floor = float(np.max(np.linalg.norm(G[ends].real, 2, axis=(-2, -1)))) * (1 - 1e-9)
    vals = np.linalg.norm(G, 2, axis=(-2, -1))
    live = np.flatnonzero(vals >= floor)
    live = live[(live != 0) & (live != ts.size - 1)]
    vals[ends] = floor / (1 - 1e-9)
    if live.size:
        coarse = _mu_batch(G[live], SWEEP_GAMMA_STEPS[0], gram=True)
        vals[live] = coarse
        # the best coarse frequencies, evaluated to convergence, raise the floor (with a margin
        # far above the golden-section tolerance, as those values are attained upper estimates)
        top = live[np.argsort(coarse)[::-1][:candidates]]
        best_top = float(np.max(_mu_warm(G[top], None, None)[0]))
        floor = max(floor, best_top * (1 - FLOOR_MARGIN))
        again = live[coarse >= floor]
        if again.size:
            vals[again] = _mu_batch(G[again], SWEEP_GAMMA_STEPS[1], gram=True)
    # local maxima of the sweep (endpoints count), best first
    padded = np.concatenate([[-np.inf], vals, [-np.inf]])
    is_max = (padded[1:-1] >= padded[:-2]) & (padded[1:-1] >= padded[2:])
    idx = np.flatnonzero(is_max)
    idx = idx[np.argsort(vals[idx])[::-1][:candidates]]
    h = math.pi / (grid - 1)
    lo = np.maximum(0.0, ts[idx] - h)
    hi = np.minimum(math.pi, ts[idx] + h)

    if 2 * min(A.shape[0], B.shape[1]) <= ZOOM_MAX_SIZE:
        ref_t = _refine_zoom(A, B, lo, hi)
    else:
        ref_t = _refine_golden(A, B, lo, hi)
    # the peak: the refined points and the best grid points, re-evaluated precisely (SVD)
    pts = np.concatenate([ref_t, ts[idx]])
    final = _mu_batch(_transfer(A, B, pts), FINAL_GAMMA_STEPS, gram=False)
    j = int(np.argmax(final))
    best = float(final[j])
    return (1.0 / best if best > 0 else math.inf), float(pts[j])


def _vech_restrict(Kr: NDArray[np.floating], a: int, b: int) -> NDArray[np.floating]:
    """``D_a^+ Kr D_b`` for ``Kr`` of shape ``(a^2, b^2)``: the map ``vech(X) -> vech(Kr vec(X))``
    on symmetric ``X`` (row-major ``vec``; ``D`` the duplication matrix, ``vec(X) = D vech(X)``,
    ``D^+ = D^T / (its column sums)``), by gathering entries instead of the two dense products.

    Entry ``((p, q), (i, j))`` (``p <= q``, ``i <= j``) is ``0.5 (Kr[pq, ij] + Kr[qp, ij])`` plus
    the same at ``ji`` when ``i < j``: the only nonzero terms of the products, added in the same
    way, so the result is the products' to the bit (``+ 0.0``: a zero is ``+0``, as they give).
    """
    K4 = Kr.reshape(a, a, b, b)
    ra, ca = np.triu_indices(a)
    Y = 0.5 * (K4[ra, ca] + K4[ca, ra])  # D_a^+ Kr
    rb, cb = np.triu_indices(b)
    out = Y[:, rb, cb] + Y[:, cb, rb]  # ... D_b
    diag = rb == cb
    out[:, diag] = Y[:, rb[diag], cb[diag]]
    return out + 0.0


#: Largest ``d`` for which :func:`directional_radius` solves the Kronecker eigenproblem (size
#: ``~d^2 / 2``, ``O(d^6)`` flops, ``O(d^4)`` memory); above it, certified eigenvalue stepping.
KRONECKER_MAX_D = 24
#: Relative width ``hi / lo - 1`` at which the stepping of :func:`directional_bracket` stops.
DIRECTIONAL_RTOL = 1e-7
#: Steps after which :func:`directional_bracket` gives up refining (the lower end stays certified).
DIRECTIONAL_MAX_STEPS = 400
#: Power iterations for the Perron scaling of the Gershgorin discs in :func:`_certified_step`.
PERRON_ITERATIONS = 30
#: Row scalings tried for the discs of the eigenvalues that limit a step.
_DISC_SCALINGS = (0.3, 0.1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4)


def _disc_steps(c, a, e, b, bound: float) -> NDArray[np.float64]:
    """Largest ``s >= 0`` with ``|c_i - s e_i| + a_i + s b_i <= bound`` for each ``i``.

    The left side is convex in ``s``, so the feasible set is an interval ``[0, s_i]`` (``s_i = 0``
    if ``s = 0`` already fails, ``inf`` if no ``s`` does). ``s_i`` is the smallest positive root
    of ``|c - s e|^2 = (q - s b)^2`` (``q = bound - a``), shrunk (by ``1e-12`` relative, more if
    rounding requires) until the inequality is re-checked to hold (else 0: no step, never a wrong
    one).
    """
    q = bound - a
    ok = np.abs(c) < q
    al = np.abs(e) ** 2 - b**2
    be = 2.0 * (q * b - np.real(np.conj(c) * e))
    ga = np.abs(c) ** 2 - q**2  # < 0 where ok
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        disc = np.sqrt(np.maximum(be * be - 4.0 * al * ga, 0.0))
        qq = -0.5 * (be + np.where(be >= 0, disc, -disc))
        r1, r2 = qq / al, ga / qq
        r1 = np.where(np.isfinite(r1) & (r1 > 0), r1, np.inf)
        r2 = np.where(np.isfinite(r2) & (r2 > 0), r2, np.inf)
        root = np.minimum(r1, r2)
        s = np.zeros(c.size)
        todo = ok & np.isfinite(root)
        for shrink in (1e-12, 1e-9, 1e-6, 1e-3, 0.1, 0.5):  # rounding: shrink until it re-checks
            trial = root * (1.0 - shrink)
            holds = todo & (np.abs(c - trial * e) + a + trial * b <= bound)
            s = np.where(holds, trial, s)
            todo &= ~holds
    return np.where(ok & np.isinf(root), np.inf, s)


def _certified_step(M: NDArray[np.float64], W: NDArray[np.float64]) -> tuple[float, complex, complex]:
    """A step ``s`` such that ``M - s' W`` is Schur stable for every ``s'`` in ``[0, s]``.

    With ``M X = X Lambda`` (numerical eigenvectors), ``X^{-1} (M - s W) X = T - s E``
    (``T = X^{-1} M X``, nearly diagonal, and ``E = X^{-1} W X`` both formed explicitly, so the
    eigenvector error is accounted for). Gershgorin: every eigenvalue lies in a disc of centre
    ``T_ii - s E_ii`` and radius ``sum_{j != i} |T_ij - s E_ij| <= a_i + s b_i``; its largest
    modulus is convex in ``s``, so below 1 at ``s' = 0`` and ``s' = s`` means below 1 on
    ``[0, s]`` (:func:`_disc_steps`). The discs of the eigenvalues that limit the step are shrunk
    by a diagonal similarity (their rows scaled by ``eps``, their columns by ``1/eps``, which
    enlarges the other discs), trying :data:`_DISC_SCALINGS`; and all rows scaled by an
    approximate Perron vector of ``|E - diag E|`` (which evens out the radii; about 2-4x larger
    steps for dense ``W``); the largest certified step is taken. Returns the step, and the centre
    ``T_jj`` and velocity ``-E_jj`` of the limiting eigenvalue ``j`` (for the Newton test).
    """
    lam, X = scipy.linalg.eig(M)
    T = np.linalg.solve(X, M @ X)
    E = np.linalg.solve(X, W @ X)
    c, e = np.diag(T).copy(), np.diag(E).copy()
    F, G = np.abs(T), np.abs(E)
    np.fill_diagonal(F, 0.0)
    np.fill_diagonal(G, 0.0)
    d = M.shape[0]
    bound = 1.0 - 64 * d * np.finfo(float).eps * max(1.0, float(np.max(np.abs(c))))
    a, b = F.sum(axis=1), G.sum(axis=1)
    s = _disc_steps(c, a, e, b, bound)
    j = int(np.argmin(s))
    best = float(s[j])
    if math.isfinite(best):
        crit = s <= 2.0 * best
        Fc, Gc = F[:, crit].sum(axis=1), G[:, crit].sum(axis=1)
        Fcc, Gcc = F[np.ix_(crit, crit)].sum(axis=1), G[np.ix_(crit, crit)].sum(axis=1)
        for eps in _DISC_SCALINGS:
            a2, b2 = a + Fc * (1 / eps - 1), b + Gc * (1 / eps - 1)
            a2[crit] = eps * (a[crit] - Fcc) + Fcc
            b2[crit] = eps * (b[crit] - Gcc) + Gcc
            best = max(best, float(np.min(_disc_steps(c, a2, e, b2, bound))))
    # the similarity diag(v) with v ~ the Perron vector of |offdiag E| (power iteration; any
    # v > 0 is valid) makes the scaled row sums of |offdiag E| nearly equal
    v = np.ones(d)
    for _ in range(PERRON_ITERATIONS):
        v = G @ v + 1e-12 * v.sum() + 1e-300
        v /= v.max()
    best = max(best, float(np.min(_disc_steps(c, (F @ v) / v, e, (G @ v) / v, bound))))
    return best, complex(c[j]), complex(-e[j])


def _lyapunov_step(M: NDArray[np.float64], W: NDArray[np.float64], *, rtol: float = 1e-2) -> float:
    """A step ``s`` such that ``M - s' W`` is Schur stable for every ``s'`` in ``[0, s]``.

    ``P = M^T P M + I`` (Stein, ``P >= I``) and ``Q(s) = P - (M - s W)^T P (M - s W)
    = I + s (M^T P W + W^T P M) - s^2 W^T P W``; ``x^T Q(s) x`` is concave in ``s``, so
    ``Q(0) = I > 0`` and ``Q(s) > 0`` give ``Q(s') > 0`` on ``[0, s]``, i.e. ``P`` is a Lyapunov
    matrix of every ``M - s' W`` there. The largest such ``s`` is bracketed by Cholesky tests
    (relative margin ``BRL_MARGIN``) to relative ``rtol`` and the lower end returned (0 if the
    Stein solution fails). Far from the crossing its steps are several times longer than the
    eigenvalue discs' of :func:`_certified_step`; near it, shorter.
    """
    d = M.shape[0]
    try:
        P = scipy.linalg.solve_discrete_lyapunov(M.T, np.eye(d))
        P = 0.5 * (P + P.T)
        np.linalg.cholesky(P)
    except (np.linalg.LinAlgError, ValueError):
        return 0.0
    L = M.T @ P @ W
    L = L + L.T
    N = W.T @ P @ W
    N = 0.5 * (N + N.T)

    def ok(s: float) -> bool:
        Q = np.eye(d) + s * L - s * s * N
        try:
            np.linalg.cholesky(Q - BRL_MARGIN * max(1.0, float(np.abs(Q).max())) * np.eye(d))
        except np.linalg.LinAlgError:
            return False
        return True

    nL, nN = float(np.linalg.norm(L, 2)), float(np.linalg.norm(N, 2))
    lo = 0.5 / max(nL + math.sqrt(nN), 1e-300)  # I + s L - s^2 N >= (1 - s nL - s^2 nN) I > 0
    if not ok(lo):
        return 0.0
    hi = 2 * lo
    while ok(hi):
        lo, hi = hi, 2 * hi
        if hi > 1e300:
            return math.inf
    while hi - lo > rtol * lo:
        m = 0.5 * (lo + hi)
        lo, hi = (m, hi) if ok(m) else (lo, m)
    return lo


def directional_bracket(
    A: NDArray[np.float64], W: NDArray[np.float64], *, rtol: float = DIRECTIONAL_RTOL,
    max_steps: int = DIRECTIONAL_MAX_STEPS,
) -> tuple[float, float]:
    """Certified bracket ``lo <= t* <= hi`` of ``t* = sup{t : rho(A - s W) < 1 on [0, t]}``.

    ``O(d^3)`` per step: from ``t = 0`` (``A`` Schur stable), steps certified by Gershgorin discs
    in the eigenvector basis (:func:`_certified_step`) or by a Lyapunov matrix
    (:func:`_lyapunov_step`), whichever is longer, prove ``rho(A - s W) < 1`` on ``[0, lo]``;
    once a first-order (Newton) prediction of the limiting eigenvalue's modulus reaching 1 is
    within ``rtol / 2`` of ``lo``, ``hi = lo (1 + rtol)`` is tried and accepted if
    ``rho(A - hi W) >= 1`` (then ``t* <= hi``). Both ends up to eigenvalue accuracy. ``lo``
    stays certified if the stepping stops after ``max_steps`` (then ``hi`` is the smallest
    ``t`` seen with ``rho >= 1``, or ``inf``); ``(inf, inf)`` if the discs never reach the unit
    circle (e.g. ``W = 0``). Tested against the exact Kronecker method of
    :func:`directional_radius`.
    """
    A = np.asarray(A, dtype=np.float64)
    W = np.asarray(W, dtype=np.float64)
    rho = lambda t: float(np.max(np.abs(np.linalg.eigvals(A - t * W))))  # noqa: E731
    t, t_prev, hi = 0.0, 0.0, math.inf
    lyap_useful = True
    for i in range(max_steps):
        M = A - t * W
        try:
            step, lam, vel = _certified_step(M, W)
        except np.linalg.LinAlgError:  # singular eigenvector matrix: no eigenvalue discs
            step, lam, vel = 0.0, 0j, 0j
        if step == math.inf:
            return math.inf, math.inf
        if lyap_useful or i % 8 == 0 or not step > 0:  # the Lyapunov step, while it is the longer one
            ls = _lyapunov_step(M, W)
            lyap_useful = ls > step
            step = max(step, ls)
        if step == math.inf:
            return math.inf, math.inf
        if not step > 0:
            break
        t_prev, t = t, t + step
        mod = abs(lam - step * vel)
        rate = float(np.real(np.conj(lam - step * vel) * vel)) / max(mod, 1e-300)
        if rate > 0 and (1.0 - mod) / rate <= 0.5 * rtol * t:
            t_try = t * (1.0 + rtol)
            if rho(t_try) >= 1.0:
                return t, t_try
    if rho(t) >= 1.0:  # a step ended on the boundary (rounding): only the previous t is kept
        return t_prev, t
    return t, hi


def directional_radius(A: NDArray[np.float64], W: NDArray[np.float64], *, imag_rtol: float = 1e-7) -> float:
    """``t* = sup{t >= 0 : rho(A - s W) < 1 for all s in [0, t]}`` (``inf`` if unbounded).

    For ``d <= KRONECKER_MAX_D`` exact (up to eigenvalue accuracy) from the Kronecker eigenproblem
    below; for larger ``d`` the certified lower end of :func:`directional_bracket` (``t*`` within
    relative ``DIRECTIONAL_RTOL`` above it; ``O(d^3)`` per step instead of ``O(d^6)`` flops and
    ``O(d^4)`` memory).

    For real ``M(t) = A - t W`` an eigenvalue on the unit circle means ``lambda * conj(lambda) = 1``
    for two eigenvalues of ``M(t)``, i.e. ``M(t) (x) M(t) - I`` is singular -- a quadratic
    eigenvalue problem ``(M0 + t M1 + t^2 M2) x = 0`` with ``M0 = A (x) A - I`` (invertible since
    ``rho(A) < 1``), ``M1 = -(A (x) W + W (x) A)``, ``M2 = W (x) W``. With ``mu = 1/t`` it is the
    standard eigenproblem of the companion matrix ``[[0, I], [-M0^{-1} M2, -M0^{-1} M1]]``.
    ``X -> M X M^T`` maps symmetric matrices to symmetric matrices and its eigenvalues there are
    all products ``lambda_i lambda_j`` (``i <= j``), so the problem is restricted to that
    ``d(d+1)/2``-dimensional subspace (duplication matrix), which contains every
    ``lambda conj(lambda)``.
    For ``t < t*`` every eigenvalue has modulus < 1 so no product of two can equal 1: the smallest
    positive real root is exactly ``t*`` (no spurious roots below it). Exact up to eigenvalue
    accuracy; tested against bisection on ``rho``.

    When ``W = L R^T`` has rank ``r`` with ``m = r(r+1)/2 < n`` (e.g. ``W = B V`` with ``k < d``),
    ``M2 = U2 V2`` factors through the ``r x r`` symmetric matrices (``W X W^T = L (R^T X R) L^T``)
    and, with ``y = t V2 x``, the QEP is the ``(n + m)``-dimensional eigenproblem
    ``mu [x; y] = [[-M0^{-1} M1, -M0^{-1} U2], [V2, 0]] [x; y]`` (same nonzero ``mu``; at
    ``(d, k) = (20, 10)`` size 265 instead of 420, ~4x fewer flops).
    """
    d = A.shape[0]
    if d > KRONECKER_MAX_D:
        return directional_bracket(A, W)[0]
    n = d * (d + 1) // 2
    M0 = _vech_restrict(np.kron(A, A), d, d) - np.eye(n)
    M1 = -_vech_restrict(np.kron(A, W) + np.kron(W, A), d, d)
    U, sv, Vt = np.linalg.svd(W)
    r = int(np.sum(sv > sv[0] * d * np.finfo(float).eps)) if sv.size and sv[0] > 0 else 0
    m = r * (r + 1) // 2
    if 0 < m < n:
        L, R = U[:, :r] * sv[:r], Vt[:r].T
        U2 = _vech_restrict(np.kron(L, L), d, r)  # vech(Y) -> vech(L Y L^T)
        V2 = _vech_restrict(np.kron(R.T, R.T), r, d)  # vech(X) -> vech(R^T X R)
        C = np.block([[-np.linalg.solve(M0, np.hstack([M1, U2]))], [V2, np.zeros((m, m))]])
    else:
        M2 = _vech_restrict(np.kron(W, W), d, d)
        C = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M0, M2), -np.linalg.solve(M0, M1)]])
    mus = np.linalg.eigvals(C)
    real = mus[(np.abs(mus.imag) <= imag_rtol * np.maximum(np.abs(mus), 1e-300)) & (mus.real > 0)].real
    if real.size == 0:
        return math.inf
    rho = lambda t: float(np.max(np.abs(np.linalg.eigvals(A - t * W))))  # noqa: E731
    for mu in np.sort(real)[::-1]:  # increasing t
        t = 1.0 / mu
        if abs(rho(t) - 1.0) <= 1e-6:
            return float(t)
    return float(1.0 / real.max())
