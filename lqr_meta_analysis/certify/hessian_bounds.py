"""Lemmas 3 and 4 of the paper (Hessian and meta-gradient bounds) under test.

Lemma 3 (as printed) claims ``||nabla^2 J(K)|| <= 2 c1 + 4 c2`` with (all norms spectral,
``J = J(K)``, ``A_K = A - B K``, ``sQ = sigma_min(Q)``, ``sP = sigma_min(Psi)``)

.. math::
    c_1 = \\big(\\|R\\| + \\|B\\|^2 J / s_\\Psi\\big) J / s_Q,\\quad
    c_3 = \\frac{J}{s_Q}\\big(\\|R\\|\\|K\\| + \\|B\\|\\|A_K\\| J / s_\\Psi\\big),\\quad
    c_2 = c_3 \\|A_K\\|\\|B\\| \\frac{J}{s_Q s_\\Psi}.

Corrected bound (proved here; it always holds)
----------------------------------------------
``||nabla^2 J(K)|| <= 2 c1 + 8 sqrt(m) c2`` with ``m = min(k, d)``. Derivation, from the exact
Hessian-vector product of :func:`lqr_meta_analysis.lqr.hessian_vector_product`:

1. The Hessian is symmetric, so ``||H|| = max_{||V||_F = 1} |<V, H[V]>|``.
2. With ``P'_V = T*(V^T E + E^T V)`` (``T*(X) = sum_t (A_K^T)^t X A_K^t``) and
   ``Sigma'_V = T(-(B V Sigma A_K^T + A_K Sigma V^T B^T))`` the adjoint identity
   ``<V^T E + E^T V, Sigma'_V> = <P'_V, -(B V Sigma A_K^T + A_K Sigma V^T B^T)>`` turns the
   ``E Sigma'`` term into the ``P'`` term, giving
   ``<V, H[V]> = 2 Tr(V^T (R + B^T P B) V Sigma) - 4 Tr(P'_V B V Sigma A_K^T)``.
3. First term: ``|.| <= 2 ||R + B^T P B|| ||Sigma|| ||V||_F^2`` and ``||P|| <= Tr(P) <=
   Tr(P Psi) / sP = J / sP``, ``||Sigma|| <= Tr(Sigma) <= Tr((Q + K^T R K) Sigma) / sQ = J / sQ``:
   at most ``2 c1``.
4. Second term: ``|Tr(P' X)| <= ||P'||_2 ||X||_*`` (trace duality) with
   ``||B V Sigma A_K^T||_* <= ||B|| ||Sigma|| ||A_K|| ||V||_* <= sqrt(m) ||B|| ||Sigma|| ||A_K||``.
   ``T*`` is a positive map, so ``-c I <= X <= c I`` gives ``||T*(X)|| <= c ||T*(I)||``;
   hence ``||P'|| <= 2 ||E|| ||T*(I)||`` and ``T*(I) <= P / sQ`` (as
   ``P = T*(Q + K^T R K) >= sQ T*(I)``), so ``||T*(I)|| <= J / (sQ sP)``.
   With ``||E|| = ||R K - B^T P A_K|| <= ||R|| ||K|| + ||B|| ||A_K|| J / sP`` one gets
   ``||E|| ||Sigma|| <= c3`` and the second term is at most
   ``4 sqrt(m) ||B|| ||A_K|| (J / (sQ sP)) 2 c3 = 8 sqrt(m) c2``.

The printed ``4 c2`` drops the factor 2 of ``V^T E + E^T V`` and the ``sqrt(m)`` of the
nuclear/Frobenius mismatch. Whether the printed bound is nevertheless *true* is an empirical
question the counterexample search answers (see :func:`search_counterexamples`).
``sharp_bound`` is the same chain with the exact norms (``||P||``, ``||Sigma||``, ``||E||``,
``||T*(I)||``) in place of their ``J``-bounds.

Lemma 4 (as printed): ``||grad L(K)||_F <= max_i (1 + eta (2 c1^i + 4 c2^i)) 2 c4^i`` with
``c4 = (J d / sQ)(||R K||_F + d ||B (A - BK)||_F J d / sP)``. ``B (A - BK)`` is dimensionally
``B^T (A - B K)`` (``k x d``); we evaluate it so. The gradient in Lemma 4 is taken at the
*adapted* gains ``K'_i = K - eta grad J_i(K)`` while ``c4`` is written with ``J_i(K)``; we
evaluate it as printed (at ``K``) and also the corrected chain at ``K'_i``:
``||grad L||_F <= sum_i p_i (1 + eta Hbound_i(K)) ||grad J_i(K'_i)||_F`` with the corrected
Hessian bound and ``||grad J(K')||_F = 2 ||E' Sigma'||_F <= 2 ||E'||_F ||Sigma'|| <=
2 (J'/sQ)(||R K'||_F + ||B|| ||A_{K'}||_F J'/sP)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .. import lqr
from .._core.values import fields_jsonable
from ..errors import NotStabilizingError
from ..maml import meta_gradient
from ..systems import LQRSystem, as_system_set

__all__ = [
    "Lemma3Check",
    "lemma3_check",
    "Lemma4Check",
    "lemma4_check",
    "CounterexampleSearch",
    "search_counterexamples",
    "ROUNDING_RTOL",
]

#: A ratio exact / bound above ``1 + ROUNDING_RTOL`` counts as a violation.
ROUNDING_RTOL = 1e-9
_NAN = float("nan")


def _bound_ratio(a: float, b: float) -> float:
    """``exact / bound`` for a violation test: ``0 / 0 = 0`` (a zero gradient under a zero bound
    does not violate it) and ``a / 0 = inf`` (unlike :func:`lqr_meta_analysis._core.values.ratio`,
    which reports an undefined quotient as NaN)."""
    if b == 0:
        return 0.0 if a == 0 else math.inf
    return a / b


def _holds(ratio: float) -> bool | None:
    return bool(ratio <= 1 + ROUNDING_RTOL) if math.isfinite(ratio) or ratio == math.inf else None


class _AsDict:
    """``to_dict()`` of the result dataclasses below
    (:func:`~lqr_meta_analysis._core.values.fields_jsonable`)."""

    def to_dict(self) -> dict:
        return fields_jsonable(self)


def _n2(M) -> float:
    return float(np.linalg.norm(M, 2))


@dataclass(frozen=True)
class Lemma3Check(_AsDict):
    """Lemma 3 at one system and gain (see module docstring).

    ``bound`` is the paper's ``2 c1 + 4 c2``; ``corrected_bound`` is ``2 c1 + 8 sqrt(m) c2``
    (proved); ``sharp_bound`` the proved chain with exact norms; ``exact`` is
    ``||nabla^2 J(K)||`` (:func:`lqr.hessian_norm`); ``ratio = exact / bound``;
    ``holds`` is ``ratio <= 1 + ROUNDING_RTOL`` (None if undefined).
    """

    system: str
    status: str
    c1: float
    c2: float
    c3: float
    bound: float
    corrected_bound: float
    sharp_bound: float
    exact: float
    ratio: float
    corrected_ratio: float
    holds: bool | None
    corrected_holds: bool | None
    reason: str = ""


def _lemma3_terms(system: LQRSystem, cl: lqr.ClosedLoop) -> tuple[float, float, float]:
    J, sQ, sP = cl.cost, system.sigma_min_Q, system.sigma_min_Psi
    nR, nB, nK, nAK = _n2(system.R), _n2(system.B), _n2(cl.K), _n2(cl.A_K)
    c1 = (nR + nB**2 * J / sP) * J / sQ
    c3 = J / sQ * (nR * nK + nB * nAK * J / sP)
    c2 = c3 * nAK * nB * J / (sQ * sP)
    return c1, c2, c3


def _corrected_bound(system: LQRSystem, c1: float, c2: float) -> float:
    """The proved Lemma 3 bound ``2 c1 + 8 sqrt(min(k, d)) c2`` (module docstring)."""
    return 2 * c1 + 8 * math.sqrt(min(system.k, system.d)) * c2


def _sharp_bound(system: LQRSystem, cl: lqr.ClosedLoop) -> float:
    m = min(system.k, system.d)
    B = system.B
    TI = cl.lyap.solve(np.eye(system.d), transpose=True)
    first = 2 * _n2(system.R + B.T @ cl.P @ B) * _n2(cl.Sigma)
    second = 8 * math.sqrt(m) * _n2(B) * _n2(cl.A_K) * _n2(cl.Sigma) * _n2(TI) * _n2(cl.E)
    return first + second


def lemma3_check(system: LQRSystem, K: ArrayLike) -> Lemma3Check:
    """Evaluate Lemma 3's bound, the corrected bound and the exact Hessian norm at ``K``.

    Never raises for a non-stabilizing ``K`` or singular ``Q``: ``status`` is
    ``"not-stabilizing"`` / ``"undefined"`` and the numbers NaN, with ``reason``.

    References
    ----------
    Paper, Lemma 3 (Section V-A).
    """
    label = system.label
    try:
        cl = lqr.evaluate(system, K)
    except NotStabilizingError as exc:
        return Lemma3Check(
            system=label, status="not-stabilizing", c1=_NAN, c2=_NAN, c3=_NAN, bound=_NAN,
            corrected_bound=_NAN, sharp_bound=_NAN, exact=_NAN, ratio=_NAN, corrected_ratio=_NAN,
            holds=None, corrected_holds=None, reason=str(exc),
        )
    exact = lqr.hessian_norm(system, K, at=cl)
    sharp = _sharp_bound(system, cl)
    if system.sigma_min_Q <= 0:
        return Lemma3Check(
            system=label, status="undefined", c1=_NAN, c2=_NAN, c3=_NAN, bound=_NAN,
            corrected_bound=_NAN, sharp_bound=sharp, exact=exact, ratio=_NAN, corrected_ratio=_NAN,
            holds=None,
            corrected_holds=bool(exact <= sharp * (1 + ROUNDING_RTOL)) if math.isfinite(sharp) else None,
            reason="sigma_min(Q) = 0: c1, c2, c3 divide by it (undefined)",
        )
    c1, c2, c3 = _lemma3_terms(system, cl)
    bound = 2 * c1 + 4 * c2
    corrected = _corrected_bound(system, c1, c2)
    ratio, cratio = exact / bound, exact / corrected
    return Lemma3Check(
        system=label, status="ok", c1=c1, c2=c2, c3=c3, bound=bound, corrected_bound=corrected,
        sharp_bound=sharp, exact=exact, ratio=ratio, corrected_ratio=cratio,
        holds=bool(ratio <= 1 + ROUNDING_RTOL), corrected_holds=bool(cratio <= 1 + ROUNDING_RTOL),
    )


@dataclass(frozen=True)
class Lemma4Check(_AsDict):
    """Lemma 4 over a set at ``K`` with inner step ``eta``.

    ``bound`` is the printed ``max_i (1 + eta (2 c1 + 4 c2)) 2 c4`` at ``K``;
    ``intermediate_bound`` the first (valid) inequality
    ``sum_i p_i (1 + eta ||H_i(K)||) ||grad J_i(K'_i)||_F`` with exact terms;
    ``corrected_bound`` the proved chain with the corrected Hessian bound and ``c4`` at ``K'_i``;
    ``exact`` is ``||grad L(K)||_F`` (:func:`maml.meta_gradient`).
    """

    status: str
    eta: float
    c4: tuple
    bound: float
    intermediate_bound: float
    corrected_bound: float
    exact: float
    ratio: float
    corrected_ratio: float
    holds: bool | None
    corrected_holds: bool | None
    reason: str = ""


def _c4_printed(system: LQRSystem, cl: lqr.ClosedLoop) -> float:
    d, J = system.d, cl.cost
    fro = np.linalg.norm
    return float(
        J
        * d
        / system.sigma_min_Q
        * (fro(system.R @ cl.K) + d * fro(system.B.T @ cl.A_K) * J * d / system.sigma_min_Psi)
    )


def _c4_corrected(system: LQRSystem, cl: lqr.ClosedLoop) -> float:
    J = cl.cost
    fro = np.linalg.norm
    return float(
        J
        / system.sigma_min_Q
        * (fro(system.R @ cl.K) + _n2(system.B) * fro(cl.A_K) * J / system.sigma_min_Psi)
    )


def lemma4_check(
    systems, K: ArrayLike, eta: float, *, hessian_norms: Sequence[float] | None = None
) -> Lemma4Check:
    """Evaluate Lemma 4 (printed and corrected) and the exact ``||grad L(K)||_F``.

    Returns a ``status`` of ``"not-stabilizing"`` (K or an adapted gain) or ``"undefined"``
    (some ``sigma_min(Q) = 0``) with NaN numbers instead of raising. ``hessian_norms``: the
    exact ``||nabla^2 J_i(K)||`` (:func:`lqr_meta_analysis.lqr.hessian_norm` at ``K``) in system
    order, if the caller has them (e.g. :attr:`Lemma3Check.exact`); else computed here.
    """
    S = as_system_set(systems)
    eta = float(eta)
    if hessian_norms is not None and len(hessian_norms) != len(S):
        raise ValueError(f"hessian_norms has {len(hessian_norms)} entries for {len(S)} systems")
    try:
        cls = [lqr.evaluate(s, K) for s in S]
        adapted = [
            lqr.evaluate(s, cl.K - eta * cl.gradient, what="adapted gain")
            for s, cl in zip(S, cls, strict=False)
        ]
        exact = float(np.linalg.norm(meta_gradient(S, K, eta)))
    except NotStabilizingError as exc:
        return Lemma4Check(
            status="not-stabilizing", eta=eta, c4=(), bound=_NAN, intermediate_bound=_NAN,
            corrected_bound=_NAN, exact=_NAN, ratio=_NAN, corrected_ratio=_NAN, holds=None,
            corrected_holds=None, reason=str(exc),
        )
    hn = hessian_norms if hessian_norms is not None else [lqr.hessian_norm(s, cl.K, at=cl)
                                                           for s, cl in zip(S, cls, strict=True)]
    inter = sum(
        p * (1 + eta * h) * float(np.linalg.norm(ca.gradient))
        for p, h, ca in zip(S.weights, hn, adapted, strict=False)
    )
    if any(s.sigma_min_Q <= 0 for s in S):
        return Lemma4Check(
            status="undefined", eta=eta, c4=(), bound=_NAN, intermediate_bound=inter,
            corrected_bound=_NAN, exact=exact, ratio=_NAN, corrected_ratio=_NAN, holds=None,
            corrected_holds=None, reason="sigma_min(Q) = 0 for some system: c1..c4 undefined",
        )
    terms, corr, c4s = [], 0.0, []
    for s, p, cl, ca in zip(S, S.weights, cls, adapted, strict=False):
        c1, c2, _ = _lemma3_terms(s, cl)
        c4 = _c4_printed(s, cl)
        c4s.append(c4)
        terms.append((1 + eta * (2 * c1 + 4 * c2)) * 2 * c4)
        hb = _corrected_bound(s, c1, c2)
        corr += p * (1 + eta * hb) * 2 * _c4_corrected(s, ca)
    bound = max(terms)
    ratio, cratio = _bound_ratio(exact, bound), _bound_ratio(exact, corr)
    return Lemma4Check(
        status="ok", eta=eta, c4=tuple(c4s), bound=bound, intermediate_bound=inter, corrected_bound=corr,
        exact=exact, ratio=ratio, corrected_ratio=cratio, holds=_holds(ratio), corrected_holds=_holds(cratio),
    )


# --------------------------------------------------------------------------- search


@dataclass(frozen=True)
class CounterexampleSearch(_AsDict):
    """Result of :func:`search_counterexamples`.

    ``largest`` maps each claim (``"lemma3_paper"``, ``"lemma3_corrected"``,
    ``"lemma4_paper"``, ``"lemma4_corrected"``, ``"lemma4_paper_small_step"`` (Lemma 4 with
    ``eta`` capped so that ``eta ||grad J||_2`` is within Lemma 1's Fazel radius and
    ``eta <= 1 / ||nabla^2 J(K)||``),
    ``"lemma1_paper"``, ``"lemma1_fazel"``) to the
    largest ratio found and the instance (matrices, ``K``, both values); ``violations`` lists
    claims whose largest ratio exceeds ``1 + ROUNDING_RTOL``. For Lemma 1 the ratio is
    ``radius / (t* ||V||_2)`` minimized over directions ``V`` found; a ratio > 1 is a certified
    violation because ``t*`` is exact along the reported direction.
    """

    seed: int | None
    n_random: int
    n_local: int
    seconds: float
    largest: dict
    violations: tuple
    sizes: tuple
    history: tuple = field(default_factory=tuple)
    by_size: dict = field(default_factory=dict)


def _random_system(rng: np.random.Generator, d: int, k: int, scale: float = 1.0) -> LQRSystem:
    A = rng.standard_normal((d, d)) * scale
    B = rng.standard_normal((d, k))

    def spd(n):
        M = rng.standard_normal((n, n))
        return M @ M.T / n + rng.uniform(0.01, 1.0) * np.eye(n)

    return LQRSystem(A, B, spd(d), spd(k), spd(d))


def _random_gain(rng: np.random.Generator, s: LQRSystem, spread: float) -> np.ndarray | None:
    Ks, _ = lqr.optimal_gain(s)
    for _ in range(20):
        K = Ks + spread * rng.standard_normal(Ks.shape)
        if lqr.is_stabilizing(s, K):
            return K
        spread *= 0.5
    return Ks


def _instance(s: LQRSystem, K) -> dict:
    return {"A": s.A, "B": s.B, "Q": s.Q, "R": s.R, "Psi": s.Psi, "K": np.asarray(K)}


def _lemma1_ratios(s: LQRSystem, cl: lqr.ClosedLoop, directions) -> dict[str, tuple[float, dict]]:
    """``{"paper": (ratio, info), "fazel": (ratio, info)}``: Lemma 1's radius over the exact
    stabilizing step ``t* ||V||_2``, maximized over ``directions`` (``t*`` computed once per V)."""
    from ._radii import directional_radius
    from .lemma1 import _paper_radii

    paper, fazel, _ = _paper_radii(s, cl)
    steps = [(V, _n2(V), directional_radius(cl.A_K, s.B @ V)) for V in directions]
    out = {}
    for which, rad in (("paper", paper), ("fazel", fazel)):
        best, info = 0.0, {}
        for V, nv, t in steps:
            if math.isfinite(t) and nv > 0 and math.isfinite(rad):
                ratio = rad / (t * nv)
                if ratio > best:
                    best, info = ratio, {"direction": V, "t_star": t, "radius": rad, "step_norm": t * nv}
        out[which] = (best, info)
    return out


#: Instances the search accepts (well-posed; the bounds' extremes near these limits are
#: rounding artefacts, not counterexamples): closed loop rho <= MAX_RHO, ||B|| >= MIN_B_NORM,
#: J(K) <= MAX_COST.
MAX_RHO = 0.999
MIN_B_NORM = 1e-3
MAX_COST = 1e8


def _admissible(s: LQRSystem, K) -> bool:
    try:
        cl = lqr.evaluate(s, K)
    except NotStabilizingError:
        return False
    return cl.rho <= MAX_RHO and _n2(s.B) >= MIN_B_NORM and cl.cost <= MAX_COST


def _objectives(s: LQRSystem, K, eta: float, rng, only: str | None = None) -> dict:
    out: dict = {}
    want = lambda name: only is None or only.startswith(name)  # noqa: E731
    c3 = None
    if want("lemma3"):
        c3 = lemma3_check(s, K)
        if c3.status == "ok":
            out["lemma3_paper"] = (c3.ratio, {"exact": c3.exact, "bound": c3.bound})
            out["lemma3_corrected"] = (c3.corrected_ratio, {"exact": c3.exact, "bound": c3.corrected_bound})
    cl = lqr.evaluate(s, K)
    if want("lemma4"):
        # ||nabla^2 J(K)||: Lemma 3's exact norm when it ran (the same computation at the same K)
        hnorm = (c3.exact if c3 is not None and c3.status != "not-stabilizing"
                 else lqr.hessian_norm(s, K, at=cl))
        c4 = lemma4_check([s], K, eta, hessian_norms=[hnorm])
        if c4.status == "ok":
            out["lemma4_paper"] = (c4.ratio, {"exact": c4.exact, "bound": c4.bound, "eta": eta})
            out["lemma4_corrected"] = (
                c4.corrected_ratio,
                {"exact": c4.exact, "bound": c4.corrected_bound, "eta": eta},
            )
        # Lemma 4 for small steps: eta ||grad J||_2 within Lemma 1's (Fazel) radius and
        # eta <= 1 / ||nabla^2 J(K)|| (the usual smoothness step)
        from .lemma1 import _paper_radii

        fazel = _paper_radii(s, cl)[1]
        gnorm = _n2(cl.gradient)
        if math.isfinite(fazel) and gnorm > 0 and hnorm > 0:
            eta_s = min(eta, fazel / gnorm, 1.0 / hnorm)
            c4s = lemma4_check([s], K, eta_s, hessian_norms=[hnorm])
            if c4s.status == "ok":
                out["lemma4_paper_small_step"] = (
                    c4s.ratio,
                    {"exact": c4s.exact, "bound": c4s.bound, "eta": eta_s},
                )
    if want("lemma1"):
        dirs = [-cl.gradient] + [rng.standard_normal(cl.K.shape) for _ in range(2)]
        for which, (val, info) in _lemma1_ratios(s, cl, dirs).items():
            out[f"lemma1_{which}"] = (val, info)
    return out


def search_counterexamples(
    *,
    sizes=((1, 1), (2, 1), (2, 2), (3, 2), (4, 2)),
    n_random: int = 40,
    n_local: int = 3,
    local_iter: int = 150,
    eta_rel: float = 0.1,
    rng=None,
    claims=("lemma3_paper", "lemma4_paper", "lemma1_paper", "lemma1_fazel"),
) -> CounterexampleSearch:
    """Random search then Nelder-Mead on ``-ratio`` over ``(K, A, B)`` for each claim.

    Random phase: ``n_random`` systems per size (``A`` Gaussian at a random scale, ``Q, R, Psi``
    random SPD), gains ``K* + spread * N(0, 1)`` kept stabilizing; ``eta`` is a log-uniform
    fraction in ``[1e-3, eta_rel]`` of the exact directional radius along ``-grad J(K)`` (so the
    adapted gain is stabilizing).
    Local phase: for each claim in ``claims`` and each size, from the ``n_local`` best random
    instances of that size, Nelder-Mead maximizes the ratio over ``K`` and additive perturbations
    of ``A, B``. Only well-posed instances count (:data:`MAX_RHO`, :data:`MIN_B_NORM`,
    :data:`MAX_COST`; others are penalized), so that a reported violation is not a rounding
    artefact of a nearly unstable or degenerate system. Every claim's largest ratio and its
    instance are reported, overall and per size (``by_size``).

    Paper: searches for counterexamples to Lemmas 1, 3 and 4.
    """
    seed = int(rng) if isinstance(rng, (int, np.integer)) else None
    rng = np.random.default_rng(rng)
    t0 = time.perf_counter()
    from ._radii import directional_radius

    best: dict = {}
    pool: dict = {c: [] for c in claims}

    by_size: dict = {}

    def record(name, val, info, s, K, eta):  # (s, K) is admissible: the callers check it once
        if not math.isfinite(val):
            return
        key = f"{s.d}x{s.k}"
        by_size.setdefault(key, {})
        by_size[key][name] = max(by_size[key].get(name, -math.inf), val)
        if name not in best or val > best[name]["ratio"]:
            best[name] = {"ratio": val, "instance": _instance(s, K), "eta": eta, **info}

    def eta_for(s, K, frac):
        cl = lqr.evaluate(s, K)
        t = directional_radius(cl.A_K, s.B @ (-cl.gradient))
        return frac * (t if math.isfinite(t) else 1.0)

    for d, k in sizes:
        for _ in range(n_random):
            scale = float(np.exp(rng.uniform(np.log(0.2), np.log(1.5))))
            try:
                s = _random_system(rng, d, k, scale / math.sqrt(d))
                K = _random_gain(rng, s, float(np.exp(rng.uniform(np.log(0.01), np.log(1.0)))))
            except Exception:  # noqa: BLE001 - non-stabilizable draw: skip it
                continue
            frac = float(np.exp(rng.uniform(np.log(1e-3), np.log(eta_rel))))
            eta = eta_for(s, K, frac)
            objectives = _objectives(s, K, eta, rng)  # drawn even if not admissible: same rng stream
            if not _admissible(s, K):
                continue
            for name, (val, info) in objectives.items():
                record(name, val, info, s, K, eta)
                if name in pool and math.isfinite(val):
                    pool[name].append((val, s, K, frac))

    history = []
    for name in claims:
        starts = []
        for d, k in sizes:
            mine = [x for x in pool[name] if (x[1].d, x[1].k) == (d, k)]
            starts += sorted(mine, key=lambda x: -x[0])[:n_local]
        for val0, s0, K0, frac0 in starts:
            d, k = s0.d, s0.k
            nK = k * d

            def unpack(x, s0=s0, K0=K0, d=d, k=k, nK=nK):
                K = K0 + x[:nK].reshape(k, d)
                A = s0.A + x[nK : nK + d * d].reshape(d, d)
                B = s0.B + x[nK + d * d :].reshape(d, k)
                return s0.replace(A=A, B=B), K

            def f(x, name=name, frac0=frac0):
                try:
                    s, K = unpack(x)
                    if not _admissible(s, K):
                        return 10.0
                    eta = eta_for(s, K, frac0)
                    objs = _objectives(s, K, eta, np.random.default_rng(0), only=name)
                    val, info = objs.get(name, (_NAN, {}))
                    if not math.isfinite(val):
                        return 10.0
                    record(name, val, info, s, K, eta)
                    return -val
                except (ValueError, np.linalg.LinAlgError):
                    return 10.0

            n = nK + d * d + d * k
            x0 = np.zeros(n)
            simplex = np.vstack([x0, 0.05 * np.eye(n)])
            import scipy.optimize

            res = scipy.optimize.minimize(
                f,
                x0,
                method="Nelder-Mead",
                options={"maxiter": local_iter, "initial_simplex": simplex, "xatol": 1e-8, "fatol": 1e-12},
            )
            history.append({"claim": name, "start_ratio": val0, "end_ratio": -res.fun, "d": d, "k": k})
    largest = dict(best)
    violations = tuple(sorted(k for k, v in best.items() if v["ratio"] > 1 + ROUNDING_RTOL))
    return CounterexampleSearch(
        seed=seed, n_random=n_random, n_local=n_local, seconds=time.perf_counter() - t0,
        largest=largest, violations=violations, sizes=tuple(sizes), history=tuple(history), by_size=by_size,
    )
