"""Lemma 1 of the paper (feasible step sizes) under test, and certified step sizes.

The paper (Lemma 1, "perturbation analysis adapted from Fazel et al.") asks

.. math:: \\|K - K'\\| \\le \\min\\Big(\\frac{\\sigma_{\\min}(Q)\\,\\sigma_{\\min}(\\Psi)}
          {4 J(K) \\|B\\| (\\|A - BK\\| + 1)},\\ \\|K\\|\\Big).

The ``||K||`` term is odd (it is 0 at ``K = 0``, where a whole ball is feasible; in Fazel et al.
2018, Lemma 24, the analogous condition is only the first term, with ``sigma_min(Sigma_0)`` for
``sigma_min(Psi)``). Both are reported: ``paper_radius`` *as printed* (with ``||K||``) and
``fazel_radius`` (the first term alone). Against them this module computes

* ``small_gain_radius = 1 / ||(zI - A_K)^{-1} B||_inf``: every *complex* ``Delta`` with
  ``||Delta||_2 <`` it keeps ``A - B(K + Delta)`` Schur stable (small-gain theorem:
  ``det(zI - A_K + B Delta) = det(zI - A_K) det(I + (zI - A_K)^{-1} B Delta)`` and
  ``||(zI - A_K)^{-1} B Delta|| < 1`` on ``|z| >= 1`` by the maximum-modulus principle).
  Certified: the H-infinity norm's upper bound is proved by the bounded-real-lemma LMI
  checked by Cholesky (``certified_by = "bounded-real LMI"``), else only by the
  symplectic-pencil level set (``"symplectic pencil"``, up to eigenvalue accuracy). It is tight
  for complex perturbations (the peak's singular vectors give a destabilizing ``Delta``).
* ``real_stability_radius``: Qiu et al. (1995) for real ``Delta`` (spectral norm), evaluated by a
  frequency sweep with refinement (an upper estimate that is exact when the peak is located;
  not a certificate). ``small_gain_radius <= real_stability_radius``.
* ``directional_radius``: ``t*`` along a direction ``V`` (``K + t V`` stabilizing for
  ``t in [0, t*)``): exact from a Kronecker quadratic eigenvalue problem for ``d <= 24``; above,
  a certified lower bound at most ``1e-7`` (relative) below ``t*``
  (:func:`~._radii.directional_bracket`), so a step below it is always stabilizing.

:func:`safe_step_sizes` turns these *limits* into recommended steps that also *descend*
(a stabilizing step can still raise the cost; see its docstring for the rules): the inner step
``eta`` is at most ``1.5 / max_i ||nabla^2 J_i(K)||`` with a verified sufficient decrease of
every ``J_i``, and the meta step ``alpha`` is at most ``1.5 /`` the largest curvature of ``L``
measured along the exact gradient-descent path that the recommended ``alpha`` itself takes from
``K`` (a measured, not a certified, smoothness), with sufficient decrease at every step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .. import lqr
from .._core.values import fields_jsonable, ratio
from ..errors import NotStabilizingError, ShapeError
from ..maml import meta_gradient
from ..systems import LQRSystem, as_system_set
from ._radii import (
    DIRECTIONAL_RTOL,
    KRONECKER_MAX_D,
    directional_bracket,
    directional_radius,
    hinf_norm,
    real_stability_radius,
)

__all__ = ["StepRadii", "step_radii", "StepSizeRecommendation", "safe_step_sizes", "gradient_bound_on_ball"]

_NAN = float("nan")

#: Steps of the exact gradient-descent path ``K_{n+1} = K_n - alpha grad L(K_n)`` along which the
#: recommended ``alpha`` is tested (the horizon of the "descends every iteration" requirement).
DESCENT_PATH_STEPS = 60
#: Steps are ``gamma / ell`` for a curvature ``ell``: below the ``2 / ell`` at which gradient
#: descent on an ``ell``-smooth function stops descending, with a margin for a measured ``ell``
#: (``gamma = 1`` maximizes the guaranteed decrease per step; a larger ``gamma`` converges faster
#: in the flat directions of an ill-conditioned ``L``).
DESCENT_GAMMA = 1.5
#: Sufficient-decrease constant of the test, ``L(K_{n+1}) <= L(K_n) - c alpha ||grad L(K_n)||_F^2``
#: and the same for the inner step on every ``J_i``: ``c = 1 - gamma / 2`` is what a step
#: ``gamma / ell`` guarantees for an ``ell``-smooth function (descent lemma).
DESCENT_C = 1.0 - DESCENT_GAMMA / 2
#: Lanczos steps for the largest eigenvalue of ``nabla^2 L`` at a path point (exact when
#: ``k d`` is at most this).
HESSIAN_LANCZOS_STEPS = 20
#: A rejected trial step is replaced by ``min(DESCENT_SHRINK * step, gamma / curvature found)``, at
#: most ``DESCENT_MAX_ROUNDS`` times.
DESCENT_SHRINK = 0.8
DESCENT_MAX_ROUNDS = 30
#: Changes of ``L`` below this times ``|L|`` are rounding: the test stops there (converged).
ROUNDING_RTOL = 1e-12


@dataclass(frozen=True)
class StepRadii:
    """Radii of stabilizing perturbations ``K -> K + Delta`` of one system at one ``K``.

    Attributes
    ----------
    system : str
    status : str
        ``"ok"`` or ``"not-stabilizing"`` (then every radius is NaN).
    rho : float
        ``rho(A - B K)``.
    paper_radius : float
        Lemma 1 as printed, ``min(sigma_min(Q) sigma_min(Psi) / (4 J ||B|| (||A_K|| + 1)), ||K||)``
        (NaN with a reason in ``notes`` if ``sigma_min(Q) = 0``).
    fazel_radius : float
        The same without the ``||K||`` term (the Fazel et al. form).
    small_gain_radius : float
        Certified ``1 / ||(zI - A_K)^{-1} B||_inf`` (from the certified upper bound of the norm).
    small_gain_certified_by : str
    hinf_lower, hinf_upper : float
        Bracket of the H-infinity norm (``hinf_upper`` is the certified level).
    real_stability_radius : float
        Qiu et al. (estimate; see module docstring).
    directional_radius : float
        ``t*`` along ``direction`` (exact, or for ``d > 24`` certified to relative 1e-7 from
        below; ``inf`` if the ray never destabilizes; NaN if no direction was given).
    direction_norm : float
        ``||V||_2`` of the direction (so ``t* ||V||_2`` is the spectral-norm size of the step).
    conservativeness : dict
        Ratios ``bound / real_stability_radius`` and ``bound / (t* ||V||_2)``.
    notes : tuple of str
    """

    system: str
    status: str
    rho: float
    paper_radius: float
    fazel_radius: float
    small_gain_radius: float
    small_gain_certified_by: str
    hinf_lower: float
    hinf_upper: float
    real_stability_radius: float
    directional_radius: float
    direction_norm: float
    conservativeness: dict = field(default_factory=dict)
    notes: tuple = ()

    def to_dict(self) -> dict:
        out = fields_jsonable(self)
        out["directional_radius_unbounded"] = self.directional_radius == math.inf
        return out


def _paper_radii(system: LQRSystem, cl: lqr.ClosedLoop) -> tuple[float, float, list[str]]:
    notes = []
    sq, sp = system.sigma_min_Q, system.sigma_min_Psi
    nB = float(np.linalg.norm(system.B, 2))
    nAK = float(np.linalg.norm(cl.A_K, 2))
    if sq <= 0:
        notes.append("sigma_min(Q) = 0: the Lemma 1 radius is undefined (reported as NaN)")
        return _NAN, _NAN, notes
    if nB == 0:
        notes.append("B = 0: the Lemma 1 radius is unbounded (reported as NaN)")
        return _NAN, _NAN, notes
    fazel = sq * sp / (4.0 * cl.cost * nB * (nAK + 1.0))
    nK = float(np.linalg.norm(cl.K, 2))
    if nK == 0:
        notes.append("||K|| = 0: the printed Lemma 1 radius is 0 (the ||K|| term); see fazel_radius")
    return min(fazel, nK), fazel, notes


def step_radii(
    system: LQRSystem, K: ArrayLike, *, direction: ArrayLike | None = None, real: bool = True
) -> StepRadii:
    """All Lemma 1 radii of ``system`` at ``K`` (see the module docstring).

    Parameters
    ----------
    system : LQRSystem
    K : array_like, shape (k, d)
    direction : array_like, shape (k, d), optional
        Direction ``V`` for the exact directional radius ``t*`` (e.g. ``-grad J(K)``).
    real : bool, optional
        Also estimate the real stability radius (Qiu et al.; the costliest radius, and one that
        :func:`safe_step_sizes` only reports). ``False``: ``real_stability_radius`` is NaN (with
        a note) and so are the ratios to it.

    Returns
    -------
    StepRadii
        For a non-stabilizing ``K``, ``status = "not-stabilizing"`` and NaN radii (no exception).

    References
    ----------
    Paper, Lemma 1; Fazel et al. (2018), Lemma 24; Qiu et al. (1995).
    """
    label = system.label
    Kg = lqr._gain(system, K)
    V = None
    if direction is not None:
        V = np.asarray(direction, dtype=np.float64)
        if V.shape != Kg.shape:
            raise ShapeError(f"system {label!r}: direction V has shape {V.shape}, expected {Kg.shape}")
    try:
        cl = lqr.evaluate(system, Kg)
    except NotStabilizingError as exc:
        return StepRadii(
            system=label, status="not-stabilizing", rho=float(exc.rho), paper_radius=_NAN,
            fazel_radius=_NAN, small_gain_radius=0.0, small_gain_certified_by="n/a", hinf_lower=_NAN,
            hinf_upper=_NAN, real_stability_radius=0.0, directional_radius=0.0, direction_norm=_NAN,
            conservativeness={}, notes=(str(exc),),
        )
    paper, fazel, notes = _paper_radii(system, cl)
    h = hinf_norm(cl.A_K, system.B)
    if h.certified_upper is not None:
        sg, by = 1.0 / h.certified_upper, "bounded-real LMI (Cholesky-checked)"
    elif math.isfinite(h.upper):
        sg, by = 1.0 / h.upper, "symplectic pencil (eigenvalue accuracy)"
        notes.append("bounded-real LMI certificate did not pass; pencil level set used")
    else:
        sg, by = _NAN, "none"
        notes.append("H-infinity iteration did not converge")
    rR = _NAN
    if real:
        rR, _ = real_stability_radius(cl.A_K, system.B)
    else:
        notes.append("real stability radius not computed (real=False)")
    tstar, vnorm = _NAN, _NAN
    if V is not None:
        vnorm = float(np.linalg.norm(V, 2))
        tstar = math.inf
        if vnorm > 0 and system.d > KRONECKER_MAX_D:
            tstar, hi = directional_bracket(cl.A_K, system.B @ V)
            if not hi <= tstar * (1 + 2 * DIRECTIONAL_RTOL):
                notes.append(f"directional radius: certified lower bound {tstar:.6g}; the stepping did not "
                             f"close the bracket (upper end {hi:.6g}), so t* may be larger")
        elif vnorm > 0:
            tstar = directional_radius(cl.A_K, system.B @ V)
    cons = {
        "paper_over_real": ratio(paper, rR),
        "fazel_over_real": ratio(fazel, rR),
        "small_gain_over_real": ratio(sg, rR),
    }
    if V is not None and math.isfinite(tstar):
        step = tstar * vnorm
        cons.update(
            paper_over_directional=ratio(paper, step),
            fazel_over_directional=ratio(fazel, step),
            small_gain_over_directional=ratio(sg, step),
        )
    return StepRadii(
        system=label, status="ok", rho=cl.rho, paper_radius=paper, fazel_radius=fazel,
        small_gain_radius=sg, small_gain_certified_by=by, hinf_lower=h.lower,
        hinf_upper=h.certified_upper if h.certified_upper is not None else h.upper,
        real_stability_radius=rR, directional_radius=tstar, direction_norm=vnorm,
        conservativeness=cons, notes=tuple(notes),
    )


def gradient_bound_on_ball(
    system: LQRSystem, K: ArrayLike, r: float, *, hinf_upper: float | None = None
) -> float:
    """Certified ``sup_{||U||_2 <= r} ||grad J(K + U)||_2`` (``inf`` if ``r g >= 1``).

    Let ``F(z) = (zI - A_K)^{-1}``, ``G = F B``, ``g >= ||G||_inf`` (certified upper bound) and
    ``K' = K + U``, ``||U||_2 <= r < 1/g``. Woodbury gives
    ``F' := (zI - A_{K'})^{-1} = (I - G M U) F`` with ``M = (I + U G)^{-1}``,
    ``||M|| <= 1/(1 - r g)`` on the unit circle, so ``||I - G M U|| <= 1/(1 - r g)``.
    By Parseval ``Sigma_K = (1/2 pi) int F Psi F^* d theta`` and
    ``Y := sum_t (A_K^T)^t A_K^t = (1/2 pi) int F^* F d theta``. Hence

    * ``x^T P_{K'} x <= ||Q + K'^T R K'|| ||F' x||_{L2}^2 <= ||Q_{K'}|| x^T Y x / (1 - r g)^2``,
      so ``||P_{K'}|| <= (||Q|| + ||R|| (||K|| + r)^2) ||Y|| / (1 - r g)^2``;
    * ``||y^T F' Psi^{1/2}||_{L2} <= ||y^T F Psi^{1/2}||_{L2} + (r g / (1 - r g))
      (L2 norm of ||F Psi^{1/2}||_op) <= ||Sigma_K||^{1/2} + (r g / (1 - r g)) Tr(Sigma_K)^{1/2}``,
      so ``||Sigma_{K'}|| <= (||Sigma_K||^{1/2} + r g Tr(Sigma_K)^{1/2} / (1 - r g))^2``;
    * ``||grad J(K')||_2 = 2 ||E_{K'} Sigma_{K'}|| <= 2 (||R|| (||K|| + r) + ||B|| ||P_{K'}||
      (||A_K|| + ||B|| r)) ||Sigma_{K'}||`` with ``E_{K'} = R K' - B^T P_{K'} A_{K'}``.

    ``hinf_upper``: a known upper bound ``g`` (e.g. ``StepRadii.hinf_upper`` at the same ``K``);
    default: computed by :func:`~lqr_meta_analysis.certify._radii.hinf_norm`.

    Paper: a certified form of the gradient bound in the perturbation analysis of Lemma 1.
    """
    cl = lqr.evaluate(system, K)
    if hinf_upper is None:
        hg = hinf_norm(cl.A_K, system.B)
        g = hg.certified_upper if hg.certified_upper is not None else hg.upper
    else:
        g = float(hinf_upper)
    r = float(r)
    if not math.isfinite(g) or r * g >= 1:
        return math.inf
    q = 1.0 - r * g
    n2 = lambda M: float(np.linalg.norm(M, 2))  # noqa: E731
    Y = cl.lyap.solve(np.eye(system.d), transpose=True)
    nK = n2(cl.K) + r
    Pn = (n2(system.Q) + n2(system.R) * nK**2) * n2(Y) / q**2
    Sig = (math.sqrt(n2(cl.Sigma)) + r * g * math.sqrt(float(np.trace(cl.Sigma))) / q) ** 2
    E = n2(system.R) * nK + n2(system.B) * Pn * (n2(cl.A_K) + n2(system.B) * r)
    return 2.0 * E * Sig


@dataclass(frozen=True)
class StepSizeRecommendation:
    """Recommended step sizes for Algorithms 1-3 at a gain ``K`` over a set of systems, and the
    stability limits they stay below.

    Attributes
    ----------
    r : float
        ZO smoothing radius: every ``U`` with ``||U||_F = r`` keeps ``K + U`` stabilizing for all
        systems (``r < min_i small_gain_radius_i = r_max``; ``||U||_2 <= ||U||_F``). Default
        ``r_max / 2``, leaving half the certified ball for the inner steps of perturbed gains.
    eta : float or None
        Inner step, a *descent* step for every ``J_i`` below the stability limit:
        ``min(fraction * eta_max, gamma / max_i ||nabla^2 J_i(K)||)`` (shrunk further if a sufficient
        decrease ``J_i(K' - eta grad J_i(K')) <= J_i(K') - c eta ||grad J_i(K')||_F^2`` fails at
        ``K' = K`` or at a point of the path of ``alpha``). Below ``eta_max``:
        ``K - eta grad J_i(K)`` is stabilizing (exact directional radius) and so is
        ``K + U - eta grad J_i(K + U)`` for every ``||U||_F <= r`` (:func:`gradient_bound_on_ball`).
    alpha : float or None
        Meta step, a *descent* step of ``L``: the exact gradient descent
        ``K_{n+1} = K_n - alpha grad L(K_n)`` from ``K`` for ``DESCENT_PATH_STEPS`` steps lowers
        ``L`` at every step by at least ``c alpha ||grad L(K_n)||_F^2``, and
        ``alpha <= gamma / alpha_curvature`` (the largest curvature of ``L`` measured on that path),
        and ``alpha <= fraction * alpha_max``. Measured, not certified: see :func:`safe_step_sizes`.
    r_max, eta_max, alpha_max : float
        The stability limits (``alpha_max``: exact directional radius along ``-grad L(K)`` at
        ``eta_used_for_alpha``). Limits, not recommendations.
    eta_max_at_K, eta_max_perturbed : float
        The two parts of ``eta_max``.
    eta_used_for_alpha : float or None
        Inner step of ``L`` for ``alpha_max``: the given ``eta`` when it is below ``eta_max``,
        else the recommended ``eta``.
    why : str
    per_system : tuple of dict
    alpha_rule, eta_rule : str
        Which bound gave the recommendation: ``"descent"`` (the measured descent step, below
        ``fraction`` x the limit), ``"stability"`` (``fraction`` x the limit, which passed the
        descent test) or ``"none"`` (no recommendation).
    alpha_curvature : float
        ``ell`` of the accepted path: the largest of ``lambda_max(nabla^2 L)`` at its first and
        last point (Lanczos on differences of the exact meta-gradient) and the secant
        curvatures of its steps (from ``L`` and from ``grad L``), over every inner step tested.
    eta_curvature : float
        ``max_i ||nabla^2 J_i(K)||`` (exact, :func:`lqr_meta_analysis.lqr.hessian_norm`) and the
        secant curvatures of the inner steps at ``K``.
    descent : dict
        The descent test: ``steps``, ``c`` (sufficient-decrease constant), ``paths`` (one per inner
        step tested: ``eta``, ``alpha``, ``steps_taken``, ``stopped``, ``rounds``, ``trials``,
        ``curvature``, ``hessian_max_start``, ``hessian_max_end``, ``objective_start``,
        ``objective_end``, ``inner_descent``), ``inner_descent_on_path``.
    """

    r: float
    eta: float | None
    alpha: float | None
    r_max: float
    eta_max: float
    eta_max_at_K: float
    eta_max_perturbed: float
    alpha_max: float
    eta_used_for_alpha: float | None
    why: str
    per_system: tuple = ()
    alpha_rule: str = "none"
    eta_rule: str = "none"
    alpha_curvature: float = _NAN
    eta_curvature: float = _NAN
    descent: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return fields_jsonable(self)


# --------------------------------------------------------------------------------------------
# the descent test (exact L, grad L; curvature by differences of the exact gradient)


@dataclass(frozen=True)
class _MetaPoint:
    """``L``, ``grad L`` at ``K`` (as :func:`~lqr_meta_analysis.maml.meta_objective` and
    :func:`~lqr_meta_analysis.maml.meta_gradient`, bit for bit, in one pass) and whether every
    inner step decreased its ``J_i`` sufficiently (``inner_curvature``: the largest secant
    curvature ``2 (J_i(K') - J_i(K) + eta ||g_i||^2) / (eta^2 ||g_i||^2)`` of the inner steps).
    ``adapted``: the closed loops at the adapted gains ``K - eta grad J_i(K)``, in system order
    (for Hessian-vector products there, :mod:`.stationary`; their ``rho`` is
    :func:`~lqr_meta_analysis.lqr.evaluate_clearly_stable`'s, exact up to eigenvalue rounding)."""

    K: np.ndarray
    L: float
    g: np.ndarray
    g2: float
    inner_ok: bool
    inner_curvature: float
    adapted: tuple[lqr.ClosedLoop, ...] = ()


def _meta_point_or_raise(S, K: np.ndarray, eta: float) -> _MetaPoint:
    """:class:`_MetaPoint` at ``K``; raises NotStabilizingError (naming the system and the
    gain) where ``L`` is undefined (``K`` or an adapted gain not stabilizing)."""
    L = 0.0
    G = np.zeros_like(K)
    ok, curv = True, -math.inf
    adapted = []
    for s, p in zip(S, S.weights, strict=True):
        at_K = lqr.evaluate_clearly_stable(s, K)  # rho is not used here: only whether it is < 1
        gi = at_K.gradient
        # at eta = 0 the adapted gain is K itself (K - 0 g == K exactly): no second evaluation
        at_ad = at_K if eta == 0 else lqr.evaluate_clearly_stable(
            s, K - eta * gi, what=f"adapted gain K - eta grad J(K) (eta = {eta:g})")
        adapted.append(at_ad)
        g = at_ad.gradient
        if eta > 0:
            g = g - eta * lqr.hessian_vector_product(s, K, g, at=at_K)
        G += p * g
        L += p * at_ad.cost
        n2 = float(np.sum(gi * gi))
        if eta > 0 and n2 > 0:
            drop = at_K.cost - at_ad.cost
            curv = max(curv, 2.0 * (eta * n2 - drop) / (eta * eta * n2))
            if drop < DESCENT_C * eta * n2 - ROUNDING_RTOL * abs(at_K.cost):
                ok = False
    return _MetaPoint(K, float(L), G, float(np.sum(G * G)), ok, curv, tuple(adapted))


def _meta_point(S, K: np.ndarray, eta: float) -> _MetaPoint | None:
    """None where ``L`` is undefined (``K`` or an adapted gain not stabilizing)."""
    try:
        return _meta_point_or_raise(S, K, eta)
    except NotStabilizingError:
        return None


def _hessian_max(S, K: np.ndarray, eta: float, h: float, *, at: _MetaPoint | None = None) -> float:
    """``lambda_max(nabla^2 L(K))`` (largest, not largest in modulus) by Lanczos with full
    reorthogonalization on ``(grad L(K + h V) - grad L(K)) / h`` (``h`` far inside the certified
    ball, so the relative error ``O(h / r_max)`` is about ``1e-4``), at most
    ``HESSIAN_LANCZOS_STEPS`` products (exact Krylov space when ``k d`` is at most that; else a
    Ritz value, which never exceeds ``lambda_max``). ``inf`` if ``L`` is undefined within ``h``.
    ``at``: :func:`_meta_point` at ``K`` if the caller has it."""
    c = at if at is not None else _meta_point(S, K, eta)
    if c is None:
        return math.inf
    k, d = K.shape
    n = k * d
    m = min(HESSIAN_LANCZOS_STEPS, n)
    q = np.ones(n) + np.linspace(0.0, 1.0, n)  # deterministic start, as lqr.hessian_norm
    Qs = np.empty((m, n))
    Qs[0] = q / np.linalg.norm(q)
    diag: list[float] = []
    off: list[float] = []
    theta = -math.inf
    for j in range(m):
        a = _meta_point(S, K + h * Qs[j].reshape(k, d), eta)
        if a is None:
            return math.inf
        w = ((a.g - c.g) / h).ravel()
        diag.append(float(Qs[j] @ w))
        w -= Qs[: j + 1].T @ (Qs[: j + 1] @ w)
        w -= Qs[: j + 1].T @ (Qs[: j + 1] @ w)
        beta = float(np.linalg.norm(w))
        T = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
        ev, U = np.linalg.eigh(T)
        theta = float(ev[-1])
        converged = j + 1 >= min(m, 8) and beta * abs(U[-1, -1]) <= 1e-6 * max(abs(theta), 1e-300)
        if j + 1 == m or converged or beta <= 1e-300:
            break
        off.append(beta)
        Qs[j + 1] = w / beta
    return theta


def _path(
    S, K0: np.ndarray, eta: float, alpha: float, steps: int, *, start: _MetaPoint | None = None
) -> dict:
    """The exact descent ``K_{n+1} = K_n - alpha grad L(K_n)`` from ``K0`` for ``steps`` steps,
    stopped at the first step without sufficient decrease or with
    ``<g_{n+1}, g_n> < (1 - gamma) ||g_n||^2`` (a gradient secant curvature above ``gamma / alpha``).
    ``start``: the :func:`_meta_point` at ``K0`` if the caller has it; ``end`` in the result is
    the meta point where the path stopped."""
    P = start if start is not None else _meta_point(S, K0, eta)
    assert P is not None  # the caller evaluated L at K0
    out: dict = {"ok": True, "curvature": -math.inf, "steps_taken": 0, "stopped": "steps",
                 "objective_start": P.L, "inner_descent": P.inner_ok, "inner_curvature": P.inner_curvature}
    for n in range(steps):
        if P.g2 == 0 or alpha * P.g2 <= ROUNDING_RTOL * abs(P.L):
            out["stopped"] = f"rounding: the decrease alpha ||grad L||^2 is below {ROUNDING_RTOL:g} |L|"
            break
        Q = _meta_point(S, P.K - alpha * P.g, eta)
        if Q is None:
            out.update(ok=False, curvature=math.inf,
                       stopped=f"step {n + 1} left the stabilizing set (K or an adapted gain)")
            break
        cf = 2.0 * (Q.L - P.L + alpha * P.g2) / (alpha * alpha * P.g2)
        cg = float(np.sum((P.g - Q.g) * P.g)) / (alpha * P.g2)
        out["curvature"] = max(out["curvature"], cf, cg)
        if P.L - Q.L < DESCENT_C * alpha * P.g2 - ROUNDING_RTOL * abs(P.L):
            out.update(ok=False, stopped=f"step {n + 1}: no sufficient decrease (secant curvature {cf:.4g})")
            break
        if alpha * cg > DESCENT_GAMMA:
            out.update(ok=False, stopped=f"step {n + 1}: the gradient turned back "
                                         f"(<g_n+1, g_n> < {1 - DESCENT_GAMMA:g} ||g_n||^2)")
            break
        P = Q
        out["steps_taken"] = n + 1
        out["inner_descent"] = out["inner_descent"] and Q.inner_ok
        out["inner_curvature"] = max(out["inner_curvature"], Q.inner_curvature)
    out["objective_end"] = P.L
    out["end"] = P
    return out


def _descent_alpha(
    S, K0: np.ndarray, eta: float, cap: float, h: float, steps: int, lam0: float | None = None,
    start: _MetaPoint | None = None,
) -> dict:
    """The largest trial ``alpha`` of ``a_0 = min(cap, gamma / lambda_max(nabla^2 L(K0)))``,
    ``a_{j+1} = min(DESCENT_SHRINK a_j, gamma / ell_j)`` whose path passes :func:`_path` with
    ``a_j ell_j <= gamma``, ``ell_j`` the largest curvature found (the path's secants and
    ``lambda_max`` at its ends). ``alpha`` is None if no trial passed. ``start``: the
    :func:`_meta_point` at ``K0`` if the caller has it (every trial path starts there)."""
    if start is None:
        start = _meta_point(S, K0, eta)
    if lam0 is None:
        lam0 = _hessian_max(S, K0, eta, h, at=start)
    a = min(cap, DESCENT_GAMMA / lam0) if lam0 > 0 else cap
    trials: list[float] = []
    res: dict = {}
    ell = math.inf
    for _ in range(DESCENT_MAX_ROUNDS):
        if not (math.isfinite(a) and a > 0):
            break
        trials.append(a)
        res = _path(S, K0, eta, a, steps, start=start)
        ell = res["curvature"]
        lamN = math.nan
        if res["ok"]:
            end = res["end"]
            lamN = _hessian_max(S, end.K, eta, h, at=end) if res["steps_taken"] else lam0
            ell = max(ell, lam0, lamN)
            if a * ell <= DESCENT_GAMMA * (1 + 1e-12):
                res.pop("end")
                return {"eta": eta, "alpha": a, **res, "curvature": ell, "rounds": len(trials),
                        "trials": trials, "hessian_max_start": lam0, "hessian_max_end": lamN}
        a = min(DESCENT_SHRINK * a, DESCENT_GAMMA / ell) if math.isfinite(ell) and ell > 0 else 0.25 * a
    res.pop("end", None)
    if not trials:
        res = {"stopped": "no positive finite trial step (the stability limit is unbounded and L has no "
                          "positive curvature at K, or L is undefined next to K)", "steps_taken": 0}
    return {"eta": eta, "alpha": None, **res, "curvature": ell, "rounds": len(trials), "trials": trials,
            "hessian_max_start": lam0, "hessian_max_end": _NAN}


def _descent_eta(valid, K: np.ndarray, cap: float) -> tuple[float, float, str]:
    """``min(cap, gamma / max_i ||nabla^2 J_i(K)||)``, shrunk until every inner step decreases its
    ``J_i`` by ``DESCENT_C eta ||grad J_i(K)||^2``; returns ``(eta, curvature, rule)``."""
    curv = max(lqr.hessian_norm(s, K, at=cl) for s, cl, _ in valid)
    eta = min(cap, DESCENT_GAMMA / curv) if curv > 0 else cap
    rule = "stability" if eta == cap else "descent"
    for _ in range(DESCENT_MAX_ROUNDS):
        worst = -math.inf
        for s, cl, _ in valid:
            n2 = float(np.sum(cl.gradient * cl.gradient))
            if n2 == 0:
                continue
            try:
                drop = cl.cost - lqr.evaluate(s, K - eta * cl.gradient).cost
            except NotStabilizingError:
                worst = math.inf
                break
            if drop < DESCENT_C * eta * n2 - ROUNDING_RTOL * abs(cl.cost):
                worst = max(worst, 2.0 * (eta * n2 - drop) / (eta * eta * n2))
        if worst == -math.inf:
            return eta, curv, rule
        curv = max(curv, worst)
        eta = min(DESCENT_SHRINK * eta, DESCENT_GAMMA / worst) if math.isfinite(worst) else 0.25 * eta
        rule = "descent"
    return eta, curv, rule


def _fd_step(r_max: float, K: np.ndarray) -> float:
    """Difference step (Frobenius size) for the Hessian of ``L``: well inside the certified
    ball (``1e-4 r_max``), so the products see ``L`` where it is defined and smooth."""
    if math.isfinite(r_max) and r_max > 0:
        return 1e-4 * min(r_max, 1.0)
    return 1e-6 * max(1.0, float(np.linalg.norm(K)))


# --------------------------------------------------------------------------------------------


def safe_step_sizes(
    systems,
    K: ArrayLike,
    *,
    eta: float | None = None,
    alpha: float | None = None,
    r: float | None = None,
    fraction: float = 0.9,
    radii: Sequence[StepRadii] | None = None,
    descent_steps: int = DESCENT_PATH_STEPS,
) -> StepSizeRecommendation:
    """Recommended ``(r, eta, alpha)`` at ``K``: below the certified stability limits (Lemma 1 and
    the perturbation lemma, Section V) *and* descent steps.

    Limits (certified, or exact along a ray):

    * ``r_max = min_i 1 / ||(zI - A_Ki)^{-1} B_i||_inf`` (``r = r_max / 2`` by default);
    * ``eta_max = min(min_i t*_i along -grad J_i(K), certified limit for the perturbed gains)``;
    * ``alpha_max = min_i t*_i along -grad L(K)`` (exact directional radius).

    Recommendations (``gamma = DESCENT_GAMMA = 1.5``, ``c = DESCENT_C = 1 - gamma/2 = 1/4``):

    * ``eta = min(fraction * eta_max, gamma / max_i ||nabla^2 J_i(K)||)``: for an ``ell``-smooth
      ``J`` a step ``<= gamma/ell`` decreases ``J`` by at least ``c eta ||grad J||^2``; that decrease is
      then checked for every ``J_i`` at ``K`` and at every point of the path below (``eta`` is
      shrunk, and the path redone, when it fails).
    * ``alpha``: the exact gradient descent ``K_{n+1} = K_n - a grad L(K_n)`` (inner step ``eta``)
      is run for ``descent_steps`` steps from ``K``; ``a`` is accepted if every step lowers ``L``
      by at least ``c a ||grad L(K_n)||_F^2``, successive gradients never turn
      (``<g_{n+1}, g_n> >= (1 - gamma) ||g_n||^2``) and ``a ell <= gamma``, ``ell`` the largest
      curvature found: the secant
      curvatures ``2 (L_{n+1} - L_n + a ||g_n||^2) / (a^2 ||g_n||^2)`` and
      ``<g_n - g_{n+1}, g_n> / (a ||g_n||^2)`` of every step and ``lambda_max(nabla^2 L)`` at the
      first and the last point (Lanczos on differences of the exact meta-gradient).
      Trials: ``a_0 = min(fraction * alpha_max, gamma / lambda_max(nabla^2 L(K)))``, then
      ``a_{j+1} = min(DESCENT_SHRINK a_j, gamma / ell_j)``. The test is repeated with the given
      ``eta`` (if below its limit) starting from the accepted ``a``, so ``alpha`` descends for
      both inner steps. This is a *measured* smoothness along the path the recommendation takes,
      not a certified bound on the sublevel set: a run longer than ``descent_steps`` steps is
      outside what was tested (``lambda_max`` at the path's end covers the region it reached).

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    K : array_like, shape (k, d)
        Must stabilize every system (else all recommendations are None/NaN with a reason).
    eta : float, optional
        The inner step the user trains with: ``alpha_max`` is computed along ``-grad L(K)`` at it
        when it is below ``eta_max`` (else at the recommended eta), ``alpha`` descends for it too,
        and it is checked against the limit (reported in ``why``).
    alpha : float, optional
        A meta step to check against the limit and the descent step (reported in ``why``).
    r : float, optional
        ZO radius to use (default ``min_i small_gain_radius_i / 2``, leaving half the certified
        ball for the inner step of the perturbed gains).
    fraction : float
        The recommendations are at most ``fraction`` times the limits.
    radii : sequence of StepRadii, optional
        Precomputed ``step_radii(system_i, K, direction=-grad J_i(K))`` in system order (saves
        recomputing them when the caller already has them).
    descent_steps : int
        Length of the descent test path (default :data:`DESCENT_PATH_STEPS`).
    """
    S = as_system_set(systems)
    Kg = np.asarray(K, dtype=np.float64)
    if radii is not None and len(radii) != len(S):
        raise ValueError(f"radii has {len(radii)} entries for {len(S)} systems")
    per: list[dict] = []
    why: list[str] = []
    radii_done: list = []
    for s in S:
        cl = None
        try:
            cl = lqr.evaluate(s, Kg)
        except NotStabilizingError as exc:
            per.append({"system": s.label, "status": "not-stabilizing", "rho": exc.rho})
            radii_done.append(None)
            continue
        rad = radii[len(radii_done)] if radii is not None else step_radii(s, Kg, direction=-cl.gradient)
        radii_done.append((s, cl, rad))
        per.append(
            {
                "system": s.label,
                "status": "ok",
                "small_gain_radius": rad.small_gain_radius,
                "eta_max_at_K": rad.directional_radius,
                "paper_radius": rad.paper_radius,
                "fazel_radius": rad.fazel_radius,
                "real_stability_radius": rad.real_stability_radius,
            }
        )
    valid = [x for x in radii_done if x is not None]
    if len(valid) < len(S):
        bad = [p["system"] for p in per if p["status"] != "ok"]
        return StepSizeRecommendation(
            r=_NAN, eta=None, alpha=None, r_max=_NAN, eta_max=_NAN, eta_max_at_K=_NAN,
            eta_max_perturbed=_NAN, alpha_max=_NAN, eta_used_for_alpha=None,
            why=f"K is not stabilizing for {bad}: no step is feasible", per_system=tuple(per),
        )
    r_max = min(rd.small_gain_radius for _, _, rd in valid)
    r_use = 0.5 * r_max if r is None else float(r)
    if r is not None and not r_use < r_max:
        why.append(f"given r = {r_use:g} is not below the certified limit {r_max:g}")
    eta_K = min(rd.directional_radius for _, _, rd in valid)
    eta_pert = math.inf
    for s, _cl, rd in valid:
        G = gradient_bound_on_ball(s, Kg, r_use, hinf_upper=rd.hinf_upper)
        lim = (
            (rd.small_gain_radius - r_use) / G
            if G > 0 and math.isfinite(G)
            else (math.inf if G == 0 else 0.0)
        )
        eta_pert = min(eta_pert, max(lim, 0.0))
        per[[p["system"] for p in per].index(s.label)]["eta_max_perturbed"] = lim
    eta_max = min(eta_K, eta_pert)
    why.append(
        f"r = {r_use:.4g} (certified limit min_i 1/||(zI-A_K)^-1 B||_inf = {r_max:.4g}; "
        f"{'the default r is half of it, leaving half for the inner steps' if r is None else 'r given'}); "
        f"eta limit = min(exact along -grad J_i(K): {eta_K:.4g}, "
        f"certified for perturbed gains: {eta_pert:.4g})"
    )
    if eta is not None and not float(eta) < eta_max:
        why.append(f"given eta = {float(eta):g} is not below the limit {eta_max:g}")
    eta_cap = fraction * eta_max if math.isfinite(eta_max) else None
    eta_rec: float | None = None
    eta_curv, eta_rule = _NAN, "none"
    if eta_cap is not None:
        eta_rec, eta_curv, eta_rule = _descent_eta(valid, Kg, eta_cap)
    eta_given = float(eta) if eta is not None and float(eta) < eta_max else None
    h = _fd_step(r_max, Kg)

    alpha_max, alpha_rec, alpha_rule, ell = _NAN, None, "none", _NAN
    eta_alpha = eta_given if eta_given is not None else eta_rec
    paths: list[dict] = []
    alpha_notes: list[str] = []
    inner_on_path = True
    for _attempt in range(4):
        eta_alpha = eta_given if eta_given is not None else eta_rec
        alpha_max, alpha_rec, alpha_rule, ell, paths, alpha_notes = _NAN, None, "none", _NAN, [], []
        if eta_alpha is None or eta_rec is None:
            break
        try:
            gL = meta_gradient(S, Kg, eta_alpha)
            alpha_max = min(directional_radius(cl.A_K, s.B @ (-gL)) for s, cl, _ in valid)
        except NotStabilizingError as exc:
            alpha_notes.append(f"meta-gradient undefined at eta = {eta_alpha:g}: {exc}")
            break
        cap = fraction * alpha_max
        # the recommended eta first, then the given one; again until one alpha passes at both
        # (the first trial is below gamma / lambda_max(nabla^2 L(K)) for both, so one pass suffices
        # unless a path finds more curvature)
        etas = list(dict.fromkeys([eta_rec, eta_alpha]))
        start = {e: _meta_point(S, Kg, e) for e in etas}
        lam0 = {e: _hessian_max(S, Kg, e, h, at=start[e]) for e in etas}
        a = min([cap, *(DESCENT_GAMMA / v for v in lam0.values() if v > 0)])
        last: dict[float, dict] = {}
        for _pass in range(4):
            for e in etas:
                if e in last and last[e]["alpha"] == a:
                    continue
                info = _descent_alpha(S, Kg, e, a, h, descent_steps, lam0=lam0[e], start=start[e])
                last[e] = info
                if info["alpha"] is None:
                    a = math.nan
                    alpha_notes.append(f"no descent step found at eta = {e:.4g} in {info['rounds']} "
                                       f"trials ({info['stopped']})")
                    break
                a = info["alpha"]
            if not math.isfinite(a) or all(last[e]["alpha"] == a for e in etas):
                break
        else:
            alpha_notes.append("no alpha passed the descent test at both inner steps in 4 passes")
            a = math.nan
        paths = [last[e] for e in etas if e in last]
        rec_path = paths[0]
        inner_on_path = bool(rec_path.get("inner_descent", True))
        if not inner_on_path and eta_rec is not None and rec_path["alpha"] is not None:
            c = rec_path["inner_curvature"]
            eta_rec = (min(DESCENT_SHRINK * eta_rec, DESCENT_GAMMA / c) if math.isfinite(c) and c > 0
                       else 0.25 * eta_rec)
            eta_rule = "descent"
            eta_curv = max(eta_curv, c)
            continue
        if math.isfinite(a):
            alpha_rec = a
            ell = max(p["curvature"] for p in paths)
            alpha_rule = "stability" if a == cap else "descent"
        break

    # the why of eta
    if eta_rec is not None:
        hess = (f"{DESCENT_GAMMA:g}/max_i curvature of J_i at K (||Hessian J_i(K)||, exact) = "
                f"{DESCENT_GAMMA / eta_curv:.4g}"
                if eta_curv > 0 else "the J_i have no positive curvature at K")
        check = (f"J_i(K' - eta grad J_i(K')) <= J_i(K') - {DESCENT_C:g} eta ||grad J_i(K')||^2 for every i "
                 "at K' = K"
                 + (" and at every point of the alpha path" if paths else ""))
        if eta_rule == "stability":
            why.append(f"eta = {fraction:g} x its limit = {eta_rec:.4g}, a descent step for every J_i "
                       f"(below the descent step {hess}; {check})")
        else:
            why.append(f"eta = {eta_rec:.4g}: the descent step for every J_i ({hess}, exact; {check}), "
                       f"below {fraction:g} x its stability limit = {eta_cap:.4g}")
        if not inner_on_path:
            why.append("WARNING: an inner step did not decrease its J_i sufficiently on the path")
    if eta_alpha is not None and math.isfinite(alpha_max):
        why.append(f"alpha limit (exact along -grad L(K), eta = {eta_alpha:.4g}) = {alpha_max:.4g}")
    why.extend(alpha_notes)
    if alpha_rec is not None:
        p0 = paths[0]
        steps_txt = f"{p0['steps_taken']} steps"
        if p0["stopped"] != "steps":
            steps_txt += f", then {p0['stopped']}"
        etas_txt = " and ".join(f"{p['eta']:.4g}" for p in paths)
        measured = (f"the largest curvature found along an exact descent path from K ({steps_txt}; "
                    f"eta = {etas_txt}) "
                    f"is ell = {ell:.4g} (lambda_max of the Hessian of L at the path's ends, by "
                    f"differences of the exact meta-gradient, and the secant curvatures of its steps); every "
                    f"step lowered L by at least {DESCENT_C:g} alpha ||grad L||_F^2 "
                    f"(L {p0['objective_start']:.6g} -> {p0['objective_end']:.6g}): "
                    "a measured, not certified, smoothness")
        if alpha_rule == "descent":
            rel = "=" if alpha_rec * ell >= DESCENT_GAMMA * (1 - 1e-9) else "<="
            why.append(f"alpha = {alpha_rec:.4g} {rel} {DESCENT_GAMMA:g}/ell, a descent step: {measured}; "
                       f"{fraction:g} x the stability limit = {fraction * alpha_max:.4g} is a limit, not the "
                       "recommendation")
        else:
            why.append(f"alpha = {fraction:g} x the stability limit = {alpha_rec:.4g}, a descent step: "
                       f"{measured}, and alpha <= {DESCENT_GAMMA:g}/ell")
    if alpha is not None and math.isfinite(alpha_max) and not float(alpha) < alpha_max:
        why.append(f"given alpha = {float(alpha):g} is not below the limit {alpha_max:g}")
    elif alpha is not None and alpha_rec is not None and float(alpha) > alpha_rec:
        why.append(f"given alpha = {float(alpha):g} is above the descent step {alpha_rec:.4g} "
                   "(stabilizing, but L may rise)")
    descent = {
        "steps": int(descent_steps),
        "c": DESCENT_C,
        "gamma": DESCENT_GAMMA,
        "paths": [{k: v for k, v in p.items() if k not in ("ok", "inner_curvature")} for p in paths],
        "inner_descent_on_path": inner_on_path if paths else None,
    }
    return StepSizeRecommendation(
        r=r_use,
        eta=eta_rec,
        alpha=alpha_rec,
        r_max=r_max,
        eta_max=eta_max,
        eta_max_at_K=eta_K,
        eta_max_perturbed=eta_pert,
        alpha_max=alpha_max,
        eta_used_for_alpha=eta_alpha,
        why="; ".join(why),
        per_system=tuple(per),
        alpha_rule=alpha_rule,
        eta_rule=eta_rule,
        alpha_curvature=ell,
        eta_curvature=eta_curv,
        descent=descent,
    )
