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


def step_radii(system: LQRSystem, K: ArrayLike, *, direction: ArrayLike | None = None) -> StepRadii:
    """All Lemma 1 radii of ``system`` at ``K`` (see the module docstring).

    Parameters
    ----------
    system : LQRSystem
    K : array_like, shape (k, d)
    direction : array_like, shape (k, d), optional
        Direction ``V`` for the exact directional radius ``t*`` (e.g. ``-grad J(K)``).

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
    rR, _ = real_stability_radius(cl.A_K, system.B)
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
    """Certified step sizes for Algorithms 1-3 at a gain ``K`` over a set of systems.

    Attributes
    ----------
    r : float
        ZO smoothing radius: every ``U`` with ``||U||_F = r`` keeps ``K + U`` stabilizing for all
        systems (``r < min_i small_gain_radius_i = r_max``; ``||U||_2 <= ||U||_F``). Default
        ``r_max / 2``, leaving half the certified ball for the inner steps of perturbed gains.
    eta : float or None
        Inner step: ``K - eta grad J_i(K)`` is stabilizing (exact directional radius) and, for
        every perturbed gain ``K + U`` with ``||U||_F <= r``,
        ``K + U - eta grad J_i(K + U)`` is stabilizing (certified via
        :func:`gradient_bound_on_ball`).
    alpha : float or None
        Meta step: ``K - alpha grad L(K)`` is stabilizing for all systems (exact directional
        radius along the exact meta-gradient at the ``eta`` used).
    r_max, eta_max, alpha_max : float
        The limits the recommendations are fractions of.
    why : str
    per_system : tuple of dict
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

    def to_dict(self) -> dict:
        return fields_jsonable(self)


def safe_step_sizes(
    systems,
    K: ArrayLike,
    *,
    eta: float | None = None,
    alpha: float | None = None,
    r: float | None = None,
    fraction: float = 0.9,
    radii: Sequence[StepRadii] | None = None,
) -> StepSizeRecommendation:
    """Certified ``(r, eta, alpha)`` at ``K`` (Lemma 1 and the perturbation lemma, Section V).

    Parameters
    ----------
    systems : SystemSet or iterable of LQRSystem
    K : array_like, shape (k, d)
        Must stabilize every system (else all recommendations are None/NaN with a reason).
    eta : float, optional
        Inner step used for the meta-gradient direction (default: the recommended one); if given
        it is also checked against the certified limit (reported in ``why``).
    alpha : float, optional
        A meta step to check against the limit (reported in ``why``).
    r : float, optional
        ZO radius to use (default ``min_i small_gain_radius_i / 2``, leaving half the certified
        ball for the inner step of the perturbed gains).
    fraction : float
        Recommended values are ``fraction`` times the limits.
    radii : sequence of StepRadii, optional
        Precomputed ``step_radii(system_i, K, direction=-grad J_i(K))`` in system order (saves
        recomputing them when the caller already has them).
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
    eta_rec = fraction * eta_max if math.isfinite(eta_max) else None
    why.append(
        f"r = {r_use:.4g} (certified limit min_i 1/||(zI-A_K)^-1 B||_inf = {r_max:.4g}; "
        f"{'the default r is half of it, leaving half for the inner steps' if r is None else 'r given'}); "
        f"eta limit = min(exact along -grad J_i(K): {eta_K:.4g}, "
        f"certified for perturbed gains: {eta_pert:.4g})"
    )
    if eta is not None and not float(eta) < eta_max:
        why.append(f"given eta = {float(eta):g} is not below the limit {eta_max:g}")
    eta_alpha = float(eta) if eta is not None else eta_rec
    alpha_max, alpha_rec = _NAN, None
    if eta_alpha is not None:
        try:
            gL = meta_gradient(S, Kg, eta_alpha)
            alpha_max = min(directional_radius(cl.A_K, s.B @ (-gL)) for s, cl, _ in valid)
            alpha_rec = fraction * alpha_max if math.isfinite(alpha_max) else None
            why.append(f"alpha limit (exact along -grad L(K), eta = {eta_alpha:.4g}) = {alpha_max:.4g}")
        except NotStabilizingError as exc:
            why.append(f"meta-gradient undefined at eta = {eta_alpha:g}: {exc}")
    if alpha is not None and math.isfinite(alpha_max) and not float(alpha) < alpha_max:
        why.append(f"given alpha = {float(alpha):g} is not below the limit {alpha_max:g}")
    why.append(f"recommended eta and alpha are {fraction:g} x their limits")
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
    )
