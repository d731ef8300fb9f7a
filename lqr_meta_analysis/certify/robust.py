"""A common stabilizer robust to identification error (small gain), with a confidence level.

Each system ``i`` is known only as an identified model ``(A_hat_i, B_hat_i)`` with a bound
``||[A_i - A_hat_i, B_i - B_hat_i]||_2 <= eps_i`` holding with probability ``c_i``
(:mod:`lqr_meta_analysis.sysid.least_squares`). With ``Delta_i = [A_i - A_hat_i, B_i - B_hat_i]`` and
``M = [I; -K]``, the true closed loop is ``A_i - B_i K = A_hat_Ki + Delta_i M``
(``A_hat_Ki = A_hat_i - B_hat_i K``): a feedback of ``A_hat_Ki`` through ``Delta_i``. By the
small-gain theorem (``det(zI - A_hat_Ki - Delta_i M) = det(zI - A_hat_Ki)
det(I - Delta_i H_i(z))`` with ``H_i(z) = M (zI - A_hat_Ki)^{-1}``, analytic on ``|z| >= 1``),

.. math:: \\rho(\\widehat A_{Ki}) < 1 \\quad\\text{and}\\quad
          \\varepsilon_i \\, \\|M (zI - \\widehat A_{Ki})^{-1}\\|_{H_\\infty} < 1

imply that ``K`` stabilizes every ``(A_i, B_i)`` in the ball, hence (union bound) every true
system with probability at least ``1 - sum_i (1 - c_i)``. The H-infinity norm is that of
``(A_hat_Ki^T, M^T)`` (same singular values) from :func:`._radii.hinf_norm`, whose upper level
is proved by the bounded-real-lemma LMI checked by Cholesky in numpy; without that proof the
margin is not claimed. ``eps_i ||H_i||_inf`` is no larger than the cruder
``eps_i ||M||_2 ||(zI - A_hat_Ki)^{-1}||_inf``.

**Refuting a gain.** If ``rho(A_hat_Ki) > 1`` and
``eps_i sup_{|z| = 1} ||M (zI - A_hat_Ki)^{-1}||_2 < 1``, no ``A_hat_Ki + t Delta_i M``
(``t in [0, 1]``, ``||Delta_i|| <= eps_i``) has an eigenvalue on the unit circle (``z`` on the
circle is one iff ``det(I - t Delta_i M (zI - A_hat_Ki)^{-1}) = 0``), so by continuity in ``t``
every system of the ball keeps an eigenvalue outside: ``K`` destabilizes the true system ``i``
with probability at least ``c_i`` (:func:`circle_gain_upper_bound` proves the supremum from a
grid). It is the small-gain quantity evaluated on the circle for an unstable loop.

Verdicts (:class:`RobustCertificate`):

``certified``
    ``K`` passes the test for every system, and no system's residual diagnostics rejected the
    linear-Gaussian assumption behind ``eps_i``: with probability at least ``confidence``, ``K``
    stabilizes every true system.
``refuted``
    The identified models have no common stabilizer (refuted by
    :func:`.stabilizer.certify_common_stabilizer`, with its certificate). This is a statement about
    the models only: the true systems lie within ``eps_i`` of them and are not refuted.
``inconclusive``
    A candidate stabilizes the models but some ``eps_i ||H_i||_inf >= 1`` (the message says by how
    much ``eps_i`` must shrink, about that factor squared in samples), or the diagnostics
    rejected the assumption for some system (the margin is reported but not claimed).

Candidates: the user's gain, the nominal witness, and a Nelder-Mead refinement of the best of
them on ``max_i eps_i ||H_i||_inf`` (evaluated on a frequency grid, then certified).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

from .._core.linalg import spectral_radius_of
from .._core.validation import as_gain
from ..errors import ShapeError, ValidationError
from ..systems import SystemSet, as_system_set
from ._radii import hinf_norm
from ._result import to_jsonable
from .stabilizer import StabilizerCertificate, certify_common_stabilizer

__all__ = ["RobustMargin", "RobustCertificate", "robust_margins", "certify_robust_stabilizer"]

#: Frequencies of the grid estimate used only to rank candidates in the refinement.
RANK_GRID = 64
#: Points on the unit circle of the refutation test (its lower bound loses pi / CIRCLE_GRID).
CIRCLE_GRID = 4096
#: Nelder-Mead iterations per entry of K in the refinement, and at most this many in all.
REFINE_ITERS_PER_ENTRY = 150
REFINE_ITERS_MAX = 1500


@dataclass(frozen=True)
class RobustMargin:
    """The small-gain test of one system at one gain.

    Attributes
    ----------
    system : str
    eps : float
        The identification error bound.
    confidence : float
        Probability of the bound for this system.
    rho : float
        ``rho(A_hat - B_hat K)``.
    hinf : float
        Proved upper bound on ``||[I; -K](zI - A_hat_K)^{-1}||_inf`` (``inf`` if ``rho >= 1`` or
        the bounded-real LMI did not pass).
    hinf_lower : float
        An attained value of the norm (a lower bound).
    radius : float
        ``1 / hinf``: the largest ``||[dA, dB]||_2`` the test tolerates.
    margin : float
        ``1 - eps * hinf`` (> 0: robustly stabilized).
    flagged : bool
        The residual diagnostics rejected the assumption behind ``eps``.
    circle_gain : float
        Where ``rho >= 1``: a proved upper bound on ``sup_{|z| = 1} ||[I; -K](zI - A_hat_K)^{-1}||``
        (:func:`circle_gain_upper_bound`); NaN otherwise.
    refuted : bool
        ``rho > 1`` and ``eps * circle_gain < 1`` (and not flagged): every system within ``eps``
        of the model is destabilized by ``K`` (module docstring), so ``K`` destabilizes the
        true system with probability at least ``confidence``.
    """

    system: str
    eps: float
    confidence: float
    rho: float
    hinf: float
    hinf_lower: float
    radius: float
    margin: float
    flagged: bool
    circle_gain: float = math.nan
    refuted: bool = False

    def to_dict(self) -> dict:
        return {k: to_jsonable(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class RobustCertificate:
    """Verdict of :func:`certify_robust_stabilizer`.

    Attributes
    ----------
    status : str
        ``"certified"``, ``"refuted"`` (the identified models only) or ``"inconclusive"``.
    message : str
    K : ndarray or None
        The gain tested (the best candidate), ``u = -K x``.
    confidence : float
        ``1 - sum_i (1 - c_i)`` (union bound; may be <= 0 when the bounds are weak).
    margin : float
        ``min_i (1 - eps_i ||H_i||_inf)``, NaN without a gain.
    required_shrink : float
        ``max_i eps_i ||H_i||_inf``: the factor by which the bounds must shrink for a certificate
        (> 1 when inconclusive for lack of data; samples scale roughly by its square).
    margins : tuple of RobustMargin
    nominal : StabilizerCertificate
        :func:`certify_common_stabilizer` on the identified models.
    candidates : tuple of dict
        Each candidate's ``source`` and margin.
    given : dict or None
        The verdict on the user's gain alone: ``status`` (``"certified"`` with the joint
        confidence; ``"refuted"`` with the largest ``c_i`` of a system it provably
        destabilizes; else ``"inconclusive"``), ``message``, ``confidence``, ``margin``,
        ``refuted_systems`` and its ``margins``.
    """

    status: str
    message: str
    K: NDArray[np.float64] | None
    confidence: float
    margin: float
    required_shrink: float
    margins: tuple[RobustMargin, ...]
    nominal: StabilizerCertificate
    candidates: tuple[dict, ...]
    given: dict | None = None

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "message": self.message,
            "K": to_jsonable(self.K),
            "confidence": to_jsonable(self.confidence),
            "margin": to_jsonable(self.margin),
            "required_shrink": to_jsonable(self.required_shrink),
            "margins": [m.to_dict() for m in self.margins],
            "nominal": self.nominal.to_dict(),
            "candidates": to_jsonable(list(self.candidates)),
            "given": None
            if self.given is None
            else {**to_jsonable({k: v for k, v in self.given.items() if k != "margins"}),
                  "margins": [m.to_dict() for m in self.given["margins"]]},
        }


def _M(K: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.vstack([np.eye(K.shape[1]), -K])


def robust_margins(
    models: SystemSet,
    K: ArrayLike,
    eps: Sequence[float],
    confidence: Sequence[float],
    flagged: Sequence[bool],
) -> tuple[RobustMargin, ...]:
    """The small-gain test (module docstring) of each model at ``K``, certified in numpy."""
    K = as_gain(K, models.k, models.d)
    out = []
    for s, e, c, f in zip(models, eps, confidence, flagged, strict=True):
        F = s.A - s.B @ K
        rho = spectral_radius_of(F)
        if not rho < 1:
            h, lo = math.inf, math.inf
        else:
            hn = hinf_norm(F.T, _M(K).T)
            h = hn.certified_upper if hn.certified_upper is not None else math.inf
            lo = hn.lower
        margin = 1.0 - e * h if math.isfinite(h) else -math.inf
        circle, refuted = math.nan, False
        if not rho < 1:
            circle = circle_gain_upper_bound(F, _M(K))
            refuted = bool(rho > 1 and e * circle < 1 and not f)
        out.append(
            RobustMargin(
                system=s.label, eps=float(e), confidence=float(c), rho=rho, hinf=h, hinf_lower=lo,
                radius=1.0 / h if h > 0 else math.inf, margin=margin, flagged=bool(f),
                circle_gain=circle, refuted=refuted,
            )
        )
    return tuple(out)


def circle_gain_upper_bound(
    F: NDArray[np.float64], M: NDArray[np.float64], *, grid: int = CIRCLE_GRID
) -> float:
    """A proved upper bound on ``sup_{|z| = 1} ||M (zI - F)^{-1}||_2`` (``inf`` if ``F`` has an
    eigenvalue too close to the circle for the grid).

    With ``G(z) = M (zI - F)^{-1}``, ``G(z) - G(z_j) = G(z) (z_j - z) (z_j I - F)^{-1}``, so
    ``||G(z)|| <= ||G(z_j)|| / (1 - |z - z_j| / sigma_min(z_j I - F))``; every point of the circle
    lies within ``pi / grid`` of one of ``grid`` equally spaced points ``z_j``.
    """
    z = np.exp(2j * math.pi * np.arange(grid) / grid)[:, None, None]
    n = F.shape[0]
    Zf = z * np.eye(n) - F
    sig = np.linalg.svd(Zf, compute_uv=False)[:, -1]
    h = math.pi / grid + 64 * np.finfo(float).eps * (1.0 + float(np.linalg.norm(F, 2)))
    if not np.all(sig > h):
        return math.inf
    G = np.linalg.norm(M @ np.linalg.inv(Zf), 2, axis=(-2, -1))
    return float(np.max(G / (1.0 - h / sig)) * (1 + 1e-12))


def _rank_value(models: SystemSet, K: NDArray[np.float64], eps: Sequence[float]) -> float:
    """``max_i eps_i sigma_max(H_i)`` over a frequency grid (``inf`` if some model is unstable)."""
    theta = np.linspace(0.0, math.pi, RANK_GRID)
    z = np.exp(1j * theta)[:, None, None]
    M = _M(K)
    worst = 0.0
    for s, e in zip(models, eps, strict=True):
        F = s.A - s.B @ K
        if not spectral_radius_of(F) < 1:
            return math.inf
        H = M @ np.linalg.inv(z * np.eye(F.shape[0]) - F)
        worst = max(worst, e * float(np.max(np.linalg.norm(H, 2, axis=(-2, -1)))))
    return worst


def _refine(models: SystemSet, K0: NDArray[np.float64], eps: Sequence[float]) -> NDArray[np.float64]:
    shape = K0.shape
    res = scipy.optimize.minimize(
        lambda v: _rank_value(models, v.reshape(shape), eps),
        K0.ravel(),
        method="Nelder-Mead",
        options={
            "maxiter": min(REFINE_ITERS_PER_ENTRY * K0.size, REFINE_ITERS_MAX),
            "xatol": 1e-8,
            "fatol": 1e-10,
        },
    )
    return np.asarray(res.x, dtype=np.float64).reshape(shape)


def _given_verdict(margins: tuple[RobustMargin, ...], joint: float) -> dict:
    """The verdict on one gain from its per-system tests (see :class:`RobustCertificate`)."""
    margin = min(m.margin for m in margins)
    refuted = [m for m in margins if m.refuted]
    flagged = [m.system for m in margins if m.flagged]
    if refuted:
        best = max(refuted, key=lambda m: m.confidence)
        status = "refuted"
        confidence = best.confidence
        message = (
            f"the gain destabilizes every system within eps of the identified model of {best.system!r} "
            f"(rho(Ah - Bh K) = {best.rho:.4g}, eps x sup_circle ||[I; -K](zI - Ah_K)^-1|| = "
            f"{best.eps * best.circle_gain:.3g} < 1): with probability at least {confidence:.4g} it "
            "destabilizes the true system"
        )
    elif margin > 0 and not flagged:
        status, confidence = "certified", joint
        message = (
            f"small-gain margin {margin:.3g}: with probability at least {joint:.4g} it stabilizes "
            "every true system"
        )
    else:
        status, confidence = "inconclusive", math.nan
        why = (
            f"residual diagnostics rejected the bound's assumption for {flagged}"
            if flagged and margin > 0
            else f"small-gain margin {margin:.3g} <= 0 and no system provably destabilized"
        )
        message = f"neither certified nor refuted: {why}"
    return {
        "status": status,
        "message": message,
        "confidence": confidence,
        "margin": margin,
        "refuted_systems": [m.system for m in refuted],
        "margins": margins,
    }


def certify_robust_stabilizer(
    models: SystemSet,
    eps: Sequence[float],
    confidence: Sequence[float],
    *,
    flagged: Sequence[bool] | None = None,
    gain: ArrayLike | None = None,
    refine: bool = True,
    rng: np.random.Generator | int | None = None,
) -> RobustCertificate:
    """Certify a common stabilizer of every system within ``eps_i`` of its identified model.

    Parameters
    ----------
    models : SystemSet
        The identified models ``(A_hat_i, B_hat_i)``.
    eps : sequence of float
        ``eps_i``, the bound on ``||[A_i - A_hat_i, B_i - B_hat_i]||_2``.
    confidence : sequence of float
        ``c_i``, the probability of that bound.
    flagged : sequence of bool, optional
        Systems whose residual diagnostics rejected the bound's assumption.
    gain : array_like, shape (k, d), optional
        A candidate (e.g. a meta-learned policy), tested first.
    refine : bool, optional
        Also try a Nelder-Mead refinement of the best candidate.
    rng : Generator, int or None
        Seeds the nominal search (:func:`certify_common_stabilizer`).

    Returns
    -------
    RobustCertificate
        (see the module docstring for the verdicts).

    Examples
    --------
    >>> from lqr_meta_analysis import LQRSystem, SystemSet
    >>> S = SystemSet([LQRSystem([[1.2]], [[1.0]]), LQRSystem([[1.1]], [[0.9]])])
    >>> c = certify_robust_stabilizer(S, [0.05, 0.05], [0.99, 0.99], gain=[[1.0]], rng=0)
    >>> c.status, round(c.confidence, 2), c.margin > 0
    ('certified', 0.98, True)
    """
    S = as_system_set(models)
    n = len(S)
    eps = [float(e) for e in eps]
    confidence = [float(c) for c in confidence]
    flags = [False] * n if flagged is None else [bool(f) for f in flagged]
    if not (len(eps) == len(confidence) == len(flags) == n):
        raise ShapeError(
            f"{n} models but {len(eps)} eps, {len(confidence)} confidences and {len(flags)} flags"
        )
    for s, e, c in zip(S, eps, confidence, strict=True):
        if not (e >= 0 and math.isfinite(e)):
            raise ValidationError(f"system {s.label!r}: eps must be finite and >= 0, got {e!r}")
        if not 0 <= c <= 1:
            raise ValidationError(f"system {s.label!r}: confidence must be in [0, 1], got {c!r}")
    joint = 1.0 - sum(1.0 - c for c in confidence)
    K_user = None if gain is None else as_gain(gain, S.k, S.d)
    nominal = certify_common_stabilizer(S, gain=K_user, rng=rng)
    cands: list[tuple[str, NDArray[np.float64]]] = []
    if K_user is not None:
        cands.append(("given_gain", K_user))
    if nominal.K is not None:
        cands.append(("nominal_witness", np.asarray(nominal.K)))
    given = None
    if K_user is not None:
        given = _given_verdict(robust_margins(S, K_user, eps, confidence, flags), joint)
    if nominal.status == "refuted":
        return RobustCertificate(
            status="refuted",
            message=(
                f"the identified models have no common stabilizer ({nominal.method}: {nominal.message}); "
                "this refutes the identified models only, not the true systems within eps of them"
            ),
            K=None, confidence=joint, margin=math.nan, required_shrink=math.nan, margins=(),
            nominal=nominal, candidates=(), given=given,
        )
    if refine and cands:
        best = min(cands, key=lambda c: _rank_value(S, c[1], eps))
        if math.isfinite(_rank_value(S, best[1], eps)):
            cands.append(("refined", _refine(S, best[1], eps)))
    results = [(src, K, robust_margins(S, K, eps, confidence, flags)) for src, K in cands]
    summary = tuple(
        {"source": src, "K": K, "margin": min(m.margin for m in ms)} for src, K, ms in results
    )
    if not results:
        return RobustCertificate(
            status="inconclusive",
            message=f"no stabilizer of the identified models was found ({nominal.message})",
            K=None, confidence=joint, margin=math.nan, required_shrink=math.nan, margins=(),
            nominal=nominal, candidates=summary, given=given,
        )
    src, K, ms = max(results, key=lambda r: min(m.margin for m in r[2]))
    margin = min(m.margin for m in ms)
    shrink = max(m.eps * m.hinf for m in ms)
    bad = [m.system for m in ms if m.flagged]
    if margin > 0 and not bad:
        status = "certified"
        message = (
            f"K ({src}) stabilizes every system within eps_i of its identified model "
            f"(small-gain margin {margin:.3g}, bounded-real LMI re-checked): with probability at least "
            f"{joint:.4g} (union bound) it stabilizes every true system"
        )
    elif margin > 0:
        status = "inconclusive"
        message = (
            f"the small-gain margin is {margin:.3g} > 0 but the residual diagnostics reject the "
            f"linear-Gaussian assumption behind eps for {bad}: no confidence can be claimed"
        )
    elif all(m.rho < 1 for m in ms):
        status = "inconclusive"
        worst = max(ms, key=lambda m: m.eps * m.hinf)
        message = (
            f"K ({src}) stabilizes the identified models but not robustly: system {worst.system!r} needs "
            f"eps <= {worst.radius:.3g}, has eps = {worst.eps:.3g}; shrink the bounds {shrink:.3g}x "
            f"(about {shrink**2:.3g}x the samples)"
        )
    else:
        status = "inconclusive"
        message = f"no candidate stabilizes every identified model ({nominal.message})"
    return RobustCertificate(
        status=status, message=message, K=K, confidence=joint, margin=margin, required_shrink=shrink,
        margins=ms, nominal=nominal, candidates=summary, given=given,
    )
