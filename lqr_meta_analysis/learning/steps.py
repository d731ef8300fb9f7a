"""Steps and sample sizes that know the estimator's noise (``steps = "auto"``).

Six rules, each a function of measured numbers:

* **Sample size, the norm test** (Byrd, Chin, Nocedal, Wu 2012, eq. (3.9) and (3.12)):
  :func:`norm_test_sample_size` is the smallest ``D`` with
  ``tr Var(one sample) / D <= theta^2 ||g||^2``, so that ``E ||g_hat - g||^2 <= theta^2 ||g||^2``
  for an unbiased ``g_hat`` of ``D`` independent samples.
* **A step with positive expected decrease**: :func:`variance_aware_step`. For an ``ell``-smooth
  ``f`` and an unbiased ``g_hat`` with ``E ||g_hat||^2 = ||g||^2 + V`` (``V = tr Var g_hat``),

  .. math:: \\mathbb E f(K - a \\hat g) \\le f(K) - a \\|g\\|^2 + \\frac{\\ell a^2}{2}(\\|g\\|^2 + V),

  positive for ``a < 2 ||g||^2 / (ell (||g||^2 + V))`` and largest at
  ``a = ||g||^2 / (ell (||g||^2 + V)) = 1 / (ell (1 + V / ||g||^2))``, the issue's formula
  (no factor 2 off): there the decrease is at least ``(a / 2) ||g||^2``, the paper's Theorem
  (exact gradient descent, ``alpha <= 1/L``, eq. (recur)) at ``V = 0``. In general
  ``a = gamma / (ell (1 + V / ||g||^2))`` guarantees ``E`` decrease ``>= (1 - gamma / 2) a ||g||^2``.
* **A trust region**: :func:`trust_step`, the largest ``a`` with
  ``||a G||_F <= fraction * distance``, the distance from ``K`` along ``-G`` to the boundary of
  the set stabilizing every model available (exact or identified): at least the certified
  small-gain ball ``min_i 1 / ||(zI - A_i + B_i K)^{-1} B_i||_inf``, then bisection on
  ``max_i rho``, the endpoint re-checked in numpy.
* **A horizon that reaches the ergodic cost**: :func:`rollout_horizon`, the shortest ``l`` whose
  transient biases the gradient of the ``l``-step rollout cost by at most a tolerance,
  ``(1 + rho^2) / (l (1 - rho^2))`` for the slowest closed loop ``rho`` of the (identified) models
  (``TrainConfig.horizon_tolerance``; :func:`choose_horizon` for runs with given steps).
* **The Hessian-free budget split**: :func:`hf_sample_sizes`, ``M`` the fewest frames whose noise
  moves an adapted gain by at most ``INNER_DISPLACEMENT r``, ``D`` the rest of the budget.
* **All of them from a probe at K0**: :func:`choose_steps` returns a :class:`StepChoice`
  (``r, eta, alpha, D, M``, the horizon and the trust fraction, with one line of "why" each).

How :func:`choose_steps` chooses (method ``zo``/``zo2``; the exact methods only take check's
steps on their models):

1. **Models.** The exact methods use the tasks' models. The model-free methods never do: every
   task is identified from rollouts excited around ``K0``
   (:func:`~lqr_meta_analysis.sysid.identify_tasks`, ``identify_rollouts x identify_horizon``).
2. **r, eta, ell** from :func:`~lqr_meta_analysis.certify.lemma1.safe_step_sizes` on those
   models (check's rule: ``r = r_max / 2``, ``eta`` and ``alpha`` descent steps, ``ell`` the
   largest curvature of ``L`` measured along the exact descent path).
3. **Inner noise.** The configured estimator (its variant, directions, common noise and ``D``)
   at ``K0`` with ``eta = 0`` and ``M = 1``: its terms are the inner estimator's, so its
   per-sample variance is ``sum_i p_i^2 v_in`` (``v_in`` one task's, ``v_in ~ v / sum_i p_i^2``).
   ``M`` is at least ``M_min = eta^2 v_in / (INNER_DISPLACEMENT r)^2``: the inner noise then moves
   an adapted gain by at most ``INNER_DISPLACEMENT r`` (rms). Beyond that the cost's blow-up near
   the stability boundary gives the estimate heavy tails that no variance formula captures
   (measured on paper-2x2 at ten times check's ``eta``: per-sample variance ``1e4``-``1e16`` times
   the noise-free one at ``M = 1``).
4. **Probe.** The same estimator at ``eta`` and ``M_min``: the mean ``g_hat``, the per-sample
   variance ``v`` (the estimator's ``per_sample_trace_variance``; without it, from two
   replicates: ``v = sum_j D_j ||g_j - g_hat||^2 / (R - 1)``) and
   ``||g||^2 ~ ||g_hat||^2 - v / sum_j D_j`` (unbiased). If the probe does not resolve the
   gradient (``||g||^2`` estimate below its noise ``v / sum_j D_j``) it is run once more and pooled.
5. **M, then D.** The inner error ``e`` enters the outer term through the adapted cost
   ``J(K_d - eta (grad J + e))``; taken isotropic and Gaussian, to second order its share of the
   outer per-sample variance is

   .. math:: \\rho(M) = \\frac{c_1}{M} + \\frac{c_2 v_{in}}{M^2}, \\qquad
             c_1 = \\kappa \\frac{n \\eta^2 h^2}{r^2}, \\quad
             c_2 = \\kappa \\frac{n \\eta^4 H^2}{2 r^2},

   ``n = k d``, ``h = max_i ||grad J_i(K0)||_F``, ``H = max_i ||nabla^2 J_i(K0)||`` on the models,
   ``kappa = 1/2`` for the two-point outer difference (two independent inner errors), 1
   otherwise (first order: ``E <h, e>^2 (n/r)^2``; second: ``Var(eta^2 e^T H e / 2)``,
   ``||H||_F^2 <= n ||H||^2``). With ``v_0 = v / (1 + rho(M_min))`` the per-sample variance at
   ``M`` is ``v_0 (1 + rho(M))``; for each ``M`` in ``[M_min, config M]`` the norm test gives
   ``D(M)``, and the pair with the fewest rollouts per iteration is taken, within the rollout
   budget (default: what the configured ``D, M`` cost). If no pair passes within the budget,
   the one of least variance that fits. Without models, ``M = M_min``.
6. **alpha** ``= min(check's descent step, variance_aware_step(ell, ||g||, v(M) / D, gamma = 1.5))``
   (``gamma = 1.5`` is check's ``DESCENT_GAMMA``: with no noise the rule is check's own step).

Method ``zo_hf`` (the Hessian-free estimate,
:func:`~lqr_meta_analysis.learning.hessian_free.estimate_meta_gradient_hf`): steps 1-2 as above
(the same ``r``, ``eta`` and descent step from the identified models), then its own recipe
(measured in experiments/bench_zo_vs_exact.py, method ``zo_hf-vln``):

* the horizon by :func:`rollout_horizon` at ``horizon_tolerance`` (:data:`HORIZON_TOLERANCE`
  when the config's is 0), as :func:`choose_horizon` chooses it;
* the Hessian-vector product's difference step ``hvp_step = r / 4``
  (:data:`HF_HVP_FRACTION`; a configured ``hvp_step > 0`` is kept);
* a budget of ``D = M = ProbeOptions.hf_frames`` frames of ``dk`` directions (the configured
  ``D, M`` are Algorithm 2's and are not used), split by :func:`hf_sample_sizes`;
* a probe of the estimator at the chosen ``D, M`` for ``||g||`` and ``tr Var`` at ``K0``
  (step 4), ``alpha`` as in step 6;
* ``variance_step`` and ``adaptive_samples`` on (:func:`apply_choice`, as for ``zo``/``zo2``).

What it does not do: the identified models are estimates (the error ellipsoid is not used to
shrink ``r``, ``eta`` or ``alpha``), ``ell`` is measured, not certified, and the inner-noise
share is the approximation above (bias of the second-order term not counted).

References
----------
R. H. Byrd, G. M. Chin, J. Nocedal, Y. Wu, "Sample size selection in optimization methods for
machine learning", Math. Prog. 134 (2012), eq. (3.9), (3.12). Paper: Theorem (convergence of
exact gradient descent, eq. (recur)), Algorithms 2 and 3.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.linalg import spectral_radius_of
from .._core.validation import as_gain, as_matrix
from .._core.values import fields_jsonable
from ..errors import ValidationError
from ..systems import SystemSet, as_system_set
from ..tasks.task_set import TaskSet, as_task_set, task_model
from .config import MAX_SAMPLE_GROWTH, MODEL_FREE_METHODS, SAMPLED_METHODS, TrainConfig
from .estimators import estimate_meta_gradient
from .options import EstimatorOptions, _positive_float, _positive_int

__all__ = [
    "HORIZON_TOLERANCE",
    "HFSampleSizes",
    "HorizonChoice",
    "ProbeOptions",
    "apply_choice",
    "choose_horizon",
    "hf_sample_sizes",
    "horizon_bias_bound",
    "rollout_horizon",
    "StepChoice",
    "TrustRegion",
    "choose_steps",
    "grow_sample_size",
    "norm_test_sample_size",
    "rollouts_per_iteration",
    "trust_step",
    "variance_aware_step",
]

#: The model-free methods whose estimator the probe runs (Algorithm 2, :func:`estimate_meta_gradient`,
#: for ``zo``/``zo2``; the Hessian-free estimate for ``zo_hf``).
PROBED_METHODS = ("zo", "zo2", "zo_hf")
#: ``steps = "auto"`` with ``zo_hf``: the Hessian-vector product's difference step as a fraction of ``r``
#: (experiments/bench_zo_vs_exact.py, ``zo_hf-v*``).
HF_HVP_FRACTION = 0.25
#: The inner estimate's noise may move an adapted gain by this fraction of ``r`` (rms; module
#: docstring, step 3).
INNER_DISPLACEMENT = 0.1
#: ``gamma`` of the step of :func:`choose_steps` (check's ``DESCENT_GAMMA``, so that with no noise
#: the step is check's descent step ``gamma / ell``).
AUTO_GAMMA = 1.5


def _nonnegative(value: float, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not (math.isfinite(x) and x >= 0):
        raise ValidationError(f"{name} must be a finite number >= 0, got {value!r}")
    return x


def norm_test_sample_size(
    per_sample_trace_variance: float,
    grad_norm: float,
    *,
    theta: float,
    minimum: int = 1,
    maximum: int = 10**6,
) -> int:
    """The smallest ``D`` in ``[minimum, maximum]`` passing the norm test.

    .. math:: \\frac{\\operatorname{tr} \\operatorname{Var}(\\text{one sample})}{D}
              \\le \\theta^2 \\|g\\|^2,
              \\qquad D = \\Big\\lceil \\frac{\\operatorname{tr}\\operatorname{Var}}
              {\\theta^2 \\|g\\|^2} \\Big\\rceil

    (Byrd et al. 2012, eq. (3.9), the test, and (3.12), the sample size it asks for). For the
    mean of ``D`` independent samples this is ``E ||g_hat - g||^2 <= theta^2 ||g||^2``.
    ``maximum`` when even it does not pass (``grad_norm = 0`` with a positive variance).

    Parameters
    ----------
    per_sample_trace_variance : float
        ``tr Var`` of one sample's term (``>= 0``).
    grad_norm : float
        ``||g||_F`` (``>= 0``).
    theta : float
        ``> 0``; ``theta < 1`` makes ``g_hat`` a descent direction in expectation.
    minimum, maximum : int
        Bounds on ``D`` (``1 <= minimum <= maximum``).

    Raises
    ------
    ValidationError
        A negative or non-finite number, or bounds out of order.

    References
    ----------
    Byrd, Chin, Nocedal, Wu (2012), eq. (3.9), (3.12). Not in the paper (its ``D`` is fixed).

    Examples
    --------
    >>> norm_test_sample_size(100.0, 2.0, theta=0.5)  # 100 / (0.25 * 4) = 100
    100
    >>> norm_test_sample_size(100.5, 2.0, theta=0.5)
    101
    """
    v = _nonnegative(per_sample_trace_variance, "per_sample_trace_variance")
    g = _nonnegative(grad_norm, "grad_norm")
    theta = _positive_float(theta, "theta")
    lo, hi = _positive_int(minimum, "minimum"), _positive_int(maximum, "maximum")
    if lo > hi:
        raise ValidationError(f"minimum = {lo} is above maximum = {hi}")
    target = theta * theta * g * g
    if v == 0:
        return lo
    if target == 0 or v / target > hi:
        return hi
    D = max(lo, math.ceil(v / target))
    while D > lo and v / (D - 1) <= target:  # rounding of the quotient
        D -= 1
    while v / D > target and D < hi:
        D += 1
    return D


def grow_sample_size(
    num_samples: int,
    trace_variance: float,
    per_sample_trace_variance: float,
    grad_norm: float,
    *,
    theta: float,
    maximum: int,
    block: int = 1,
) -> tuple[int, float]:
    """``(D_{n+1}, ratio)``: the norm test on an estimate of ``D_n`` samples and the size it asks for.

    The test is ``V <= theta^2 ||g_hat||^2`` (Byrd et al. 2012, eq. (3.9), with the sample
    gradient ``g_hat`` on the right), ``ratio = V / (theta^2 ||g_hat||^2)`` (``<= 1``: it
    passes); ``V`` is the estimate's ``tr Var``, the variance of the mean of its samples. The
    next size is :func:`norm_test_sample_size` of the per-sample ``v`` (eq. (3.12):
    ``v / (theta^2 ||g_hat||^2)``) at least ``D_n``, rounded up to a multiple of ``block`` and
    capped by the largest multiple of ``block`` at most ``maximum`` (never below ``D_n``). An
    estimate without a variance (``V`` NaN) keeps ``D_n`` (ratio NaN).

    Parameters
    ----------
    num_samples : int
        ``D_n`` (``>= 1``).
    trace_variance : float
        ``V = tr Var(g_hat)`` (``>= 0`` or NaN).
    per_sample_trace_variance : float
        ``v``, ``tr Var`` of one sample's term; NaN: ``D_n V``.
    grad_norm : float
        ``||g_hat||_F``.
    theta : float
        In ``(0, 1)``.
    maximum : int
        The cap (``>= 1``).
    block : int
        Whole sets of directions (``d k`` for orthogonal frames, 2 for antithetic pairs).

    Raises
    ------
    ValidationError
        A negative number or an invalid ``theta``, bound or block.

    References
    ----------
    Byrd, Chin, Nocedal, Wu (2012), eq. (3.9), (3.12). Not in the paper (its ``D`` is fixed).

    Examples
    --------
    >>> grow_sample_size(100, 1.0, 100.0, 2.0, theta=0.5, maximum=1000)  # 1 / (0.25 x 4) = 1: passes
    (100, 1.0)
    >>> grow_sample_size(100, 2.0, 200.0, 2.0, theta=0.5, maximum=1000)  # 200 / (0.25 x 4)
    (200, 2.0)
    >>> grow_sample_size(8, 2.0, 16.0, 1.0, theta=0.5, maximum=30, block=8)  # 64, capped at 24
    (24, 8.0)
    """
    D = _positive_int(num_samples, "num_samples")
    theta = _positive_float(theta, "theta")
    if not theta < 1:
        raise ValidationError(f"theta must be in (0, 1), got {theta!r}")
    cap, b = _positive_int(maximum, "maximum"), _positive_int(block, "block")
    if math.isnan(trace_variance):
        return D, math.nan
    V = _nonnegative(trace_variance, "trace_variance")
    g = _nonnegative(grad_norm, "grad_norm")
    v = D * V if math.isnan(per_sample_trace_variance) else _nonnegative(per_sample_trace_variance,
                                                                         "per_sample_trace_variance")
    target = theta * theta * g * g
    ratio = V / target if target > 0 else (0.0 if V == 0 else math.inf)
    top = max(D, cap // b * b)
    need = norm_test_sample_size(v, g, theta=theta, minimum=D, maximum=max(top, D))
    return min(top, max(D, -(-need // b) * b)), ratio


def variance_aware_step(ell: float, grad_norm: float, trace_variance: float, *, gamma: float = 1.0) -> float:
    """``alpha = gamma ||g||^2 / (ell (||g||^2 + V)) = gamma / (ell (1 + V / ||g||^2))``.

    For an ``ell``-smooth objective and an unbiased estimate with ``tr Var = V``, the expected
    decrease of a step ``alpha`` is at least ``alpha ||g||^2 - (ell alpha^2 / 2)(||g||^2 + V)``
    (module docstring); at this ``alpha`` it is at least ``(1 - gamma / 2) alpha ||g||^2``,
    positive for ``gamma < 2``. ``gamma = 1`` maximizes that bound (the issue's formula); with
    ``V = 0`` it is the paper's ``alpha = 1 / L``.

    Parameters
    ----------
    ell : float
        Smoothness (``> 0``).
    grad_norm : float
        ``||g||_F`` (``>= 0``; 0 gives 0 unless ``V = 0``).
    trace_variance : float
        ``V = tr Var(g_hat)`` of the estimate used for the step (``>= 0``).
    gamma : float
        In ``(0, 2)``.

    References
    ----------
    Paper: Theorem (convergence of exact gradient descent, ``alpha in (0, 1/L]``, eq. (recur)),
    here with the estimate's variance.

    Examples
    --------
    >>> variance_aware_step(10.0, 2.0, 4.0)  # 1 / (10 (1 + 4 / 4))
    0.05
    >>> variance_aware_step(10.0, 2.0, 0.0, gamma=1.5)
    0.15
    """
    ell = _positive_float(ell, "ell")
    g2 = _nonnegative(grad_norm, "grad_norm") ** 2
    V = _nonnegative(trace_variance, "trace_variance")
    gamma = _positive_float(gamma, "gamma")
    if not gamma < 2:
        raise ValidationError(f"gamma must be in (0, 2) for a positive expected decrease, got {gamma!r}")
    if V == 0:
        return gamma / ell
    return gamma * g2 / (ell * (g2 + V))


# ---------------------------------------------------------------------------------- trust region

#: Doublings of the trial step beyond the certified ball before the ray counts as never leaving
#: the stabilizing set, and the relative width at which the bisection of the boundary stops.
TRUST_DOUBLINGS = 60
TRUST_RTOL = 1e-9


@dataclass(frozen=True)
class TrustRegion:
    """Result of :func:`trust_step`.

    Attributes
    ----------
    radius : float
        The certified ball: ``min_i 1 / ||(zI - A_Ki)^{-1} B_i||_inf`` (every ``Delta`` with
        ``||Delta||_F < radius`` keeps every model stabilized; ``inf`` if every ``B_i = 0``, 0
        if ``K`` does not stabilize a model).
    distance : float
        ``t* ||G||_F``, ``t*`` the first ``t`` found with ``max_i rho(A_i - B_i (K - t G)) >= 1``
        (its stable side; ``inf`` if the ray never leaves): at least ``radius``.
    fraction : float
    step : float
        ``fraction * distance / ||G||_F`` (``inf`` for ``G = 0``; the ball's
        ``fraction * radius / ||G||_F`` if the re-check of the endpoint fails; 0 when ``K`` is
        not stabilizing).
    max_rho : float
        ``max_i rho(A_i - B_i (K - step G))``, re-checked in numpy (at ``K`` for an infinite step).
    certified : bool
        The ball is certified (bounded-real LMI, Cholesky-checked, for every model).
    how : str
        How the radius and the distance were found.
    system : str
        The model that leaves the stabilizing set first along the ray (else the one with the
        smallest ball).
    """

    radius: float
    distance: float
    fraction: float
    step: float
    max_rho: float
    certified: bool
    how: str
    system: str

    def to_dict(self) -> dict[str, Any]:
        return fields_jsonable(self)


def trust_step(models: Any, K: ArrayLike, G: ArrayLike, *, fraction: float) -> TrustRegion:
    """The largest step ``a`` with ``||K_{n+1} - K_n||_F = a ||G||_F <= fraction * distance``.

    ``distance`` is the distance from ``K`` along ``-G`` to the boundary of the set stabilizing
    every model (:class:`TrustRegion`), found in numpy:

    1. the certified ball ``radius = min_i 1 / ||(zI - A_Ki)^{-1} B_i||_inf`` (small-gain:
       ``det(zI - A_K + B Delta) = det(zI - A_K) det(I + (zI - A_K)^{-1} B Delta) != 0`` on
       ``|z| >= 1`` when ``||(zI - A_K)^{-1} B||_inf ||Delta||_2 < 1``, and ``||.||_2 <= ||.||_F``;
       the H-infinity bound is certified by the bounded-real-lemma LMI checked by Cholesky, else
       the pencil level set is used and ``certified`` is False): no ``t < radius / ||G||_F``
       leaves the set;
    2. from there the step is doubled until ``max_i rho(A_i - B_i (K - t G)) >= 1`` and the
       crossing bisected to relative ``TRUST_RTOL`` (its stable side is ``t*``). Beyond the ball
       this is a search on a grid: an excursion out of the set and back between two trials
       would be missed, and then the endpoint re-check decides;
    3. ``step = fraction t*``, its endpoint re-checked (``max_i rho < 1``); if the re-check
       fails, the ball's step ``fraction radius / ||G||_F``.

    Parameters
    ----------
    models : SystemSet or iterable of LQRSystem
        The exact models, or identified ones for model-free tasks (then the distance is the
        identified models', not the true systems').
    K : array_like, shape (k, d)
    G : array_like, shape (k, d)
        The step direction (``K_{n+1} = K - a G``).
    fraction : float
        In ``(0, 1]`` (1: up to the stable side of the boundary).

    References
    ----------
    Paper: Lemma 1 (a ball of stabilizing perturbations around ``K``), here certified and
    extended along the step; the trust region itself is not in the paper.

    Examples
    --------
    >>> from lqr_meta_analysis.systems import LQRSystem
    >>> tr = trust_step([LQRSystem([[0.5]], [[1.0]])], [[0.0]], [[1.0]], fraction=0.5)
    >>> round(tr.radius, 5), round(tr.distance, 6), round(tr.step, 6)  # |0.5 + t| < 1: t* = 0.5
    (0.5, 0.5, 0.25)
    """
    from ..certify._radii import hinf_norm

    S = as_system_set(models)
    Kg = as_gain(K, S.k, S.d)
    Gm = as_matrix(G, "direction G", shape=(S.k, S.d))
    f = _positive_float(fraction, "fraction")
    if f > 1:
        raise ValidationError(f"fraction must be in (0, 1], got {fraction!r}")

    def worst(t: float) -> tuple[float, str]:
        return _worst_rho(S, Kg - t * Gm)

    radius, which, certified = math.inf, S[0].label, True
    how = "ball: bounded-real LMI (Cholesky-checked)"
    for s in S:
        A_K = s.A - s.B @ Kg
        rho = spectral_radius_of(A_K)
        if not rho < 1:
            return TrustRegion(0.0, 0.0, f, 0.0, rho, False, f"K is not stabilizing for {s.label!r}", s.label)
        h = hinf_norm(A_K, s.B)
        level = h.certified_upper
        if level is None:
            level, certified = h.upper, False
            how = "ball: symplectic pencil (eigenvalue accuracy; the bounded-real LMI did not pass)"
        r_i = 1.0 / level if level > 0 else math.inf
        if r_i < radius:
            radius, which = r_i, s.label
    gn = float(np.linalg.norm(Gm))
    if gn == 0:
        return TrustRegion(radius, math.inf, f, math.inf, worst(0.0)[0], certified, how, which)
    lo = radius / gn if math.isfinite(radius) else 1.0
    hi = math.inf
    for _ in range(TRUST_DOUBLINGS):
        rho_t, name = worst(2.0 * lo)
        if not rho_t < 1:
            hi, which = 2.0 * lo, name
            break
        lo *= 2.0
    if math.isfinite(hi):
        while hi - lo > TRUST_RTOL * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if worst(mid)[0] < 1 else (lo, mid)
        how += f"; distance: doubling from the ball, then bisection of max rho = 1 (rtol {TRUST_RTOL:g})"
        t_star = lo
    else:
        how += f"; distance: the ray stays stabilizing for {TRUST_DOUBLINGS} doublings (taken as unbounded)"
        t_star = math.inf
    step = f * t_star
    if not math.isfinite(step):
        return TrustRegion(radius, math.inf, f, math.inf, worst(0.0)[0], certified, how, which)
    max_rho, _ = worst(step)
    if not max_rho < 1:  # an excursion the grid missed: the certified ball's step
        step = f * radius / gn
        max_rho, _ = worst(step)
        how += "; the endpoint failed its re-check, so the step is the ball's"
    return TrustRegion(radius, t_star * gn, f, step, max_rho, certified, how, which)


# ---------------------------------------------------------------------------------- the horizon

#: Relative bias of the gradient of an ``l``-step rollout cost that :func:`rollout_horizon`'s
#: horizon allows (``TrainConfig.horizon_tolerance``'s suggested value: measured on
#: compleib-ac-transport, ``rho = 0.991``, ZO MAML reached 0.89, 0.97 and 1.00 of exact MAML's
#: decrease at the bounds 0.28, 0.19 and 0.1; experiments/bench_zo_vs_exact.py).
HORIZON_TOLERANCE = 0.1


def _worst_rho(S: SystemSet, K: NDArray[np.float64]) -> tuple[float, str]:
    """``max_i rho(A_i - B_i K)`` and the label of the model that attains it."""
    rho = [spectral_radius_of(s.A - s.B @ K) for s in S]
    j = int(np.argmax(rho))
    return rho[j], S[j].label


def horizon_bias_bound(rho: float, horizon: int) -> float:
    """``(1 + rho^2) / (l (1 - rho^2))``: the relative gradient bias of an ``l``-step rollout cost
    of a mode contracting at rate ``rho`` (:func:`rollout_horizon`).

    Examples
    --------
    >>> round(horizon_bias_bound(0.9, 50), 4)  # 1.81 / (50 x 0.19)
    0.1905
    """
    rho = _nonnegative(rho, "rho")
    if not rho < 1:
        raise ValidationError(f"rho must be in [0, 1) (a contracting closed loop), got {rho!r}")
    return (1.0 + rho * rho) / (_positive_int(horizon, "horizon") * (1.0 - rho * rho))


def rollout_horizon(
    models: Any,
    K: ArrayLike,
    *,
    tolerance: float = HORIZON_TOLERANCE,
    minimum: int = 50,
    maximum: int = 100_000,
) -> int:
    """The shortest horizon ``l`` in ``[minimum, maximum]`` with
    ``(1 + rho^2) / (l (1 - rho^2)) <= tolerance``, ``rho = max_i rho(A_i - B_i K)``.

    Algorithm 1's cost ``(1/l) sum_{t=1}^{l} g_t`` starts at ``x_0 ~ N(0, Sigma0)`` and its mean
    differs from the ergodic cost by the transient ``Sigma_t - Sigma_inf = A_K^t (Sigma0 -
    Sigma_inf) A_K^{tT}``. For one mode ``x_{t+1} = a x_t + w_t`` (``Var w = psi``, ``q`` the
    stage weight, ``0 <= Sigma0 <= Sigma_inf``), with ``J = q psi / (1 - a^2)`` and
    ``S_l = sum_{t=1}^{l} a^{2t} <= a^2 / (1 - a^2)``,

    .. math:: J - J_\\ell = \\frac{(J - q\\Sigma_0) S_\\ell}{\\ell}, \\qquad
              \\frac{|\\partial_a (J - J_\\ell)|}{|\\partial_a J|}
              \\le \\frac{S_\\ell}{\\ell} + \\frac{J\\, \\partial_a S_\\ell}{\\ell\\, \\partial_a J}
              \\le \\frac{a^2}{\\ell (1 - a^2)} + \\frac{1}{\\ell (1 - a^2)},

    the bound of :func:`horizon_bias_bound` (``Sigma0 -> 0`` attains it as ``l -> inf``), taken at
    the slowest mode of every closed loop. It bounds the bias for a fixed stage weight (``K = 0``
    or ``R = 0``); the term of ``K^T R K`` has the smaller ratio ``S_l / l`` but can have the
    other sign (scalar ``a = 0.9``, ``K = 0.3``, ``R = 1``: 1.03 times the bound). It is a rule
    for the slowest mode, not a bound for a non-normal ``A_K``, whose transient can be longer,
    and it is taken at the start gain, not at the iterates.

    Parameters
    ----------
    models : SystemSet or iterable of LQRSystem
        Exact or identified models.
    K : array_like, shape (k, d)
        A gain stabilizing every model.
    tolerance : float
        The relative gradient bias allowed (``> 0``; default :data:`HORIZON_TOLERANCE`).
    minimum, maximum : int
        Bounds on ``l`` (``1 <= minimum <= maximum``; the paper's ``l = 50`` as the floor).

    Raises
    ------
    ValidationError
        ``K`` not stabilizing a model, or an invalid bound or tolerance.

    References
    ----------
    Paper: Algorithm 1 (the ``l``-step rollout cost) and the ergodic cost it estimates; the
    rule is not in the paper (its ``l`` is fixed).

    Examples
    --------
    >>> from lqr_meta_analysis.systems import LQRSystem
    >>> rollout_horizon([LQRSystem([[0.9]], [[1.0]])], [[0.0]], minimum=1)  # 1.81 / (0.1 x 0.19)
    96
    """
    S = as_system_set(models)
    Kg = as_gain(K, S.k, S.d)
    tol = _positive_float(tolerance, "tolerance")
    lo, hi = _positive_int(minimum, "minimum"), _positive_int(maximum, "maximum")
    if lo > hi:
        raise ValidationError(f"minimum = {lo} is above maximum = {hi}")
    rho, which = _worst_rho(S, Kg)
    if not rho < 1:
        raise ValidationError(
            f"K does not stabilize model {which!r} (rho = {rho:.6g}): no rollout horizon reaches its "
            "ergodic cost"
        )
    need = math.ceil(horizon_bias_bound(rho, 1) / tol)
    return min(max(lo, need), hi)


# ---------------------------------------------------------------------------------- the probe


@dataclass(frozen=True)
class ProbeOptions:
    """The settings of :func:`choose_steps`, validated once.

    Attributes
    ----------
    theta : float
        Norm-test constant (default 0.5).
    trust_fraction : float
        Fraction of the distance to the stability boundary along the step that a step may
        travel (:func:`trust_step`; in (0, 1], default 0.5).
    min_meta_samples, max_meta_samples : int
        Bounds on ``D`` (10, 10 000).
    max_rollouts : int or None
        Rollouts per iteration the chosen ``D, M`` may cost (default: what the configured
        ``D, M`` cost; not used for ``zo_hf``, whose budget is ``hf_frames``).
    identify_rollouts, identify_horizon : int
        Identification of the model-free tasks around ``K0`` (50 x 50 per task).
    identify_input_noise : float
        Its excitation ``s`` (1.0, as ``lqr-meta identify``).
    hf_frames : int
        Method ``zo_hf``: the budget is ``D = M =`` this many frames of ``dk`` directions before
        :func:`hf_sample_sizes` splits it (8: the batch-means variance of each part has 7
        degrees of freedom).
    """

    theta: float = 0.5
    trust_fraction: float = 0.5
    min_meta_samples: int = 10
    max_meta_samples: int = 10_000
    max_rollouts: int | None = None
    identify_rollouts: int = 50
    identify_horizon: int = 50
    identify_input_noise: float = 1.0
    hf_frames: int = 8

    def __post_init__(self) -> None:
        put = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731
        put("theta", _positive_float(self.theta, "theta"))
        put("trust_fraction", _positive_float(self.trust_fraction, "trust_fraction"))
        if self.trust_fraction > 1:
            raise ValidationError(f"trust_fraction must be in (0, 1], got {self.trust_fraction!r}")
        for name in ("min_meta_samples", "max_meta_samples", "identify_rollouts", "identify_horizon",
                     "hf_frames"):
            put(name, _positive_int(getattr(self, name), name))
        if self.min_meta_samples > self.max_meta_samples:
            raise ValidationError(
                f"min_meta_samples = {self.min_meta_samples} is above "
                f"max_meta_samples = {self.max_meta_samples}"
            )
        if self.max_rollouts is not None:
            put("max_rollouts", _positive_int(self.max_rollouts, "max_rollouts"))
        put("identify_input_noise", _positive_float(self.identify_input_noise, "identify_input_noise"))


@dataclass(frozen=True)
class StepChoice:
    """What :func:`choose_steps` chose at ``K0``, and why.

    Attributes
    ----------
    radius, eta, alpha : float
        ``r``, the inner step, the meta step at ``K0``.
    descent_alpha : float
        The noise-free descent step (check's rule on the models): with the estimator's variance
        ``V_n`` and norm ``||g_hat_n||`` at iteration ``n`` the trainer takes
        ``descent_alpha / (1 + V_n / (||g_hat_n||^2 - V_n))`` (``TrainConfig.variance_step``,
        :func:`variance_aware_step` at every iteration; ``alpha`` is its value at the probe).
    num_meta_samples, num_inner_samples : int
        ``D`` and ``M``.
    trust_fraction : float
        ``||K_{n+1} - K_n||_F <= trust_fraction x`` the distance from ``K_n`` along the step to
        the stability boundary of the (identified) models (:func:`trust_step`), for
        ``TrainConfig.trust_region``.
    grad_norm : float
        ``||g||`` at ``K0``: measured (debiased) for the model-free methods, exact otherwise.
    trace_variance : float
        ``tr Var`` of the estimate at the chosen ``D, M`` (predicted from the probe; 0 exact).
    per_sample_trace_variance : float
        Measured at the probe (0 exact).
    inner_trace_variance : float
        Per-sample ``tr Var`` of one task's inner estimate, probed at ``eta = 0`` (0 exact).
    smoothness : float
        ``ell`` of the step (NaN without models).
    probe_rollouts : int
        Identification trajectories plus the probe's cost queries.
    rollouts_per_iteration : int
        What the chosen estimator costs per iteration (0 exact).
    models : str
        ``"exact"``, ``"identified"`` or ``"none"``.
    horizon : int
        The rollout horizon ``l``: :func:`rollout_horizon` on the models at ``K0`` with
        ``TrainConfig.horizon_tolerance`` when that is positive and there are models (method
        ``zo_hf``: :data:`HORIZON_TOLERANCE` when it is 0), else the config's.
    hvp_step : float
        ``TrainConfig.hvp_step``: ``zo_hf``'s ``HF_HVP_FRACTION r`` unless configured, else the
        config's (0: the radius).
    why : dict of str
        One line per choice: ``models``, ``radius``, ``eta``, ``alpha``, ``num_meta_samples``,
        ``num_inner_samples``, ``trust_fraction``, ``horizon``; for ``zo_hf`` also ``hvp_step``,
        ``variance_step``, ``adaptive_samples``.
    """

    radius: float
    eta: float
    alpha: float
    descent_alpha: float
    num_meta_samples: int
    num_inner_samples: int
    trust_fraction: float
    grad_norm: float
    trace_variance: float
    per_sample_trace_variance: float
    inner_trace_variance: float
    smoothness: float
    probe_rollouts: int
    rollouts_per_iteration: int
    models: str
    horizon: int = 50
    hvp_step: float = 0.0
    why: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (NaN as None)."""
        return fields_jsonable(self)

    def apply(self, config: TrainConfig) -> TrainConfig:
        """``config`` with ``radius, eta, num_meta_samples, num_inner_samples, horizon, hvp_step``, ``alpha``
        the noise-free ``descent_alpha`` with ``variance_step`` on, ``adaptive_samples`` on for the
        methods whose estimate reports its variance (``D`` chosen here is ``D_0``), and
        ``trust_region`` (the trust fraction) replaced (:func:`apply_choice`)."""
        return apply_choice(config, self.to_dict())


#: The config field each chosen value of a :class:`StepChoice` sets.
_CHOSEN = {"radius": "radius", "eta": "eta", "descent_alpha": "alpha", "num_meta_samples": "num_meta_samples",
           "num_inner_samples": "num_inner_samples", "trust_fraction": "trust_region", "horizon": "horizon",
           "hvp_step": "hvp_step"}


def apply_choice(config: TrainConfig, choice: dict[str, Any]) -> TrainConfig:
    """``config`` with the values of a step choice (:meth:`StepChoice.to_dict`, e.g. read back
    from a run folder's ``steps.json`` to resume) in their fields (a choice written before the
    horizon or ``hvp_step`` was chosen keeps the config's); ``variance_step`` on, and
    ``adaptive_samples`` for the methods :data:`~lqr_meta_analysis.learning.config.SAMPLED_METHODS`."""
    chosen = {field_: choice[key] for key, field_ in _CHOSEN.items() if key in choice}
    return config.replace(**chosen, variance_step=True, adaptive_samples=config.method in SAMPLED_METHODS)


def rollouts_per_iteration(options: EstimatorOptions, batch: int) -> int:
    """Cost queries of one :func:`~lqr_meta_analysis.learning.estimators.estimate_meta_gradient`
    with ``options`` on ``batch`` systems (``MetaGradientEstimate.rollouts``): ``b (D M + D)``
    one-point, ``b (4 D M + 2 D)`` two-point, ``b ((D + 1)(M + min(G, M)) + D + min(G, D))``
    baseline-subtracted, ``G = max(common_noise, 1)``.

    Not in the paper: the cost of Algorithm 2 (``D (M + 1)`` per system, one-point).
    """
    D, M = options.num_meta_samples, options.num_inner_samples
    if options.variant == "two_point":
        per = 4 * D * M + 2 * D
    elif options.variant == "baseline_subtracted":
        G = max(options.common_noise, 1)
        per = (D + 1) * (M + min(G, M)) + D + min(G, D)
    else:
        per = D * M + D
    return int(batch) * per


@dataclass(frozen=True)
class _Probe:
    """Pooled runs of the estimator at ``K0``: mean, per-sample variance, debiased ``||g||^2``."""

    gradient: NDArray[np.float64]
    samples: int
    per_sample: float
    g2: float
    rollouts: int
    source: str

    @property
    def noise(self) -> float:
        """``tr Var`` of the pooled mean."""
        return self.per_sample / self.samples

    @property
    def resolved(self) -> bool:
        return self.g2 > self.noise


def _pool(runs: list[tuple[NDArray[np.float64], int, float]], rollouts: int) -> _Probe:
    """Runs ``(g_j, D_j, v_j)``: ``v`` the mean of the estimator's ``v_j`` if every one is
    finite, else ``sum_j D_j ||g_j - g_bar||^2 / (R - 1)`` (unbiased for precision weights)."""
    Ds = np.array([D for _, D, _ in runs], dtype=np.float64)
    gs = np.stack([g for g, _, _ in runs])
    g = np.einsum("j,jab->ab", Ds, gs) / Ds.sum()
    vs = [v for _, _, v in runs]
    if all(math.isfinite(v) for v in vs):
        v, source = float(Ds @ np.array(vs) / Ds.sum()), "the estimator's per-sample variance"
    else:
        dev = gs - g
        v = float(Ds @ np.einsum("jab,jab->j", dev, dev)) / (len(runs) - 1)
        source = f"{len(runs)} replicate estimates"
    n = int(Ds.sum())
    return _Probe(g, n, v, float(np.sum(g * g)) - v / n, rollouts, source)


def _run_probe(
    T: TaskSet,
    K0: NDArray[np.float64],
    eta: float,
    options: EstimatorOptions,
    streams: list[np.random.Generator],
    estimate: Callable[..., Any] = estimate_meta_gradient,
) -> tuple[list[tuple[NDArray[np.float64], int, float]], int]:
    runs, rollouts = [], 0
    for stream in streams:
        est = estimate(T, K0, eta=eta, options=options, rng=stream)
        if est.used == 0:
            raise ValidationError(
                f"every rollout of the probe at K0 diverged (r = {options.radius:g}, eta = {eta:g}): "
                "K0 is too close to the stability boundary of some task"
            )
        runs.append(
            (
                est.gradient,
                max(est.used // len(est.batch), 1),
                float(getattr(est, "per_sample_trace_variance", math.nan)),
            )
        )
        rollouts += est.rollouts
    return runs, rollouts


def _measure(
    T: TaskSet,
    K0: NDArray[np.float64],
    eta: float,
    options: EstimatorOptions,
    rng: np.random.Generator,
    *,
    resolve: bool = True,
    estimate: Callable[..., Any] = estimate_meta_gradient,
) -> _Probe:
    """One run of ``estimate`` (two without the estimator's variance); with ``resolve``, once
    more, pooled, if the gradient is not resolved."""
    streams = iter(rng.spawn(4))
    runs, rollouts = _run_probe(T, K0, eta, options, [next(streams)], estimate)
    if not math.isfinite(runs[0][2]):
        more, n = _run_probe(T, K0, eta, options, [next(streams)], estimate)
        runs, rollouts = runs + more, rollouts + n
    probe = _pool(runs, rollouts)
    if resolve and not probe.resolved:
        more, n = _run_probe(T, K0, eta, options, [next(streams) for _ in runs], estimate)
        probe = _pool(runs + more, rollouts + n)
    return probe


def _inner_coefficients(
    n: int, r: float, eta: float, h: float, H: float, two_point: bool
) -> tuple[float, float]:
    """``(c_1, c_2)`` with ``rho(M) = c_1 / M + c_2 v_in / M^2`` (module docstring, step 5)."""
    c = (0.5 if two_point else 1.0) * n * eta * eta / (r * r)
    return c * h * h, c * eta * eta * H * H / 2.0


def _allocate(
    v0: float,
    share: Callable[[int], float] | None,
    g: float,
    options: EstimatorOptions,
    batch: int,
    budget: int,
    probe: ProbeOptions,
    M_range: tuple[int, int],
) -> tuple[int, int, float, bool]:
    """``(D, M, per-sample variance at M, passes)`` for ``M`` in ``M_range`` (inclusive): the
    cheapest pair passing the norm test within the budget, else the least variance that fits
    (module docstring, step 5; ``share = None``: the variance does not depend on ``M``)."""
    lo, hi = probe.min_meta_samples, probe.max_meta_samples
    cost = lambda D, M: rollouts_per_iteration(  # noqa: E731
        replace(options, num_meta_samples=D, num_inner_samples=M), batch
    )
    best: tuple | None = None
    for M in range(M_range[0], M_range[1] + 1):
        v = v0 * (1.0 + share(M)) if share is not None else v0
        D = norm_test_sample_size(v, g, theta=probe.theta, minimum=lo, maximum=hi)
        passes = v / D <= probe.theta**2 * g * g
        if cost(D, M) > budget:
            if cost(lo, M) > budget:
                continue
            a, b = lo, D  # the largest D within the budget: cost(a) <= budget < cost(b)
            while b - a > 1:
                mid = (a + b) // 2
                a, b = (mid, b) if cost(mid, M) <= budget else (a, mid)
            D, passes = a, False
        key = (not passes, cost(D, M) if passes else v / D, M)
        if best is None or key < best[0]:
            best = (key, D, M, v, passes)
    if best is None:
        M = M_range[0]
        v = v0 * (1.0 + share(M)) if share is not None else v0
        return lo, M, v, False
    return best[1], best[2], best[3], best[4]


def _identified(
    T: TaskSet, K0: NDArray[np.float64], config: TrainConfig, probe: ProbeOptions, rng: np.random.Generator
) -> tuple[SystemSet | None, str, int]:
    from ..sysid.experiment import identify_tasks
    from ..tasks.protocol import SupportsTrajectories

    without = [t.name for t in T if not isinstance(t, SupportsTrajectories)]
    if without:
        return None, f"no models: tasks {without} return no trajectories to identify", 0
    R, L, s = probe.identify_rollouts, probe.identify_horizon, probe.identify_input_noise
    try:
        ident = identify_tasks(
            T, rollouts=R, horizon=L, input_noise=s, confidence=config.check_confidence, gain=K0, rng=rng
        )
    except ValidationError as exc:
        return None, f"no models: identification around K0 failed ({exc})", R * len(T)
    warn = f"; {len(ident.warnings)} warning(s), first: {ident.warnings[0]}" if ident.warnings else ""
    line = (
        f"identified from {R} rollouts x {L} steps per task around K0 (input noise {s:g}); the "
        f"true models, if any, are not used by a model-free method{warn}"
    )
    return ident.models, line, R * len(T)


def _horizon_line(
    models: SystemSet | None, K: NDArray[np.float64], l0: int, tol: float, kind: str
) -> tuple[int, str]:
    """The horizon (:func:`rollout_horizon` at ``tol``, ``l0`` the floor; ``l0`` at ``tol = 0`` or
    without models) and its line of "why"."""
    if tol == 0:
        return l0, f"l = {l0} kept from the config (horizon_tolerance = 0)"
    if models is None:
        return l0, f"l = {l0} kept from the config (no models to measure the contraction at K0)"
    l = rollout_horizon(models, K, tolerance=tol, minimum=l0)
    rho, which = _worst_rho(models, K)
    return l, (
        f"l = {l}: the shortest l >= {l0} whose transient bias (1 + rho^2) / (l (1 - rho^2)) = "
        f"{horizon_bias_bound(rho, l):.3g} <= horizon_tolerance {tol:g}, rho = {rho:.4g} the slowest "
        f"closed loop ({which!r}) of the {kind} models at K0"
    )


@dataclass(frozen=True)
class HorizonChoice:
    """What :func:`choose_horizon` chose.

    Attributes
    ----------
    horizon : int
    max_rho : float
        ``max_i rho(A_i - B_i K0)`` of the models (NaN without models).
    models : str
        ``"exact"``, ``"identified"`` or ``"none"``.
    probe_rollouts : int
        The identification's trajectories (0 with exact models).
    why : str
    """

    horizon: int
    max_rho: float
    models: str
    probe_rollouts: int
    why: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (NaN as None)."""
        return fields_jsonable(self)


def choose_horizon(
    tasks: Any,
    K0: ArrayLike,
    config: TrainConfig,
    *,
    tolerance: float = HORIZON_TOLERANCE,
    rng: np.random.Generator | int | None = None,
    options: ProbeOptions | None = None,
) -> HorizonChoice:
    """The rollout horizon alone, as :func:`choose_steps` chooses it (for runs with given steps):
    :func:`rollout_horizon` at ``tolerance`` (``config.horizon`` the floor) on the tasks' models
    for an exact method, on models identified from rollouts around ``K0`` (``options``'
    ``identify_*``, the same stream as :func:`choose_steps`' with the same ``rng``) for a
    model-free one; ``config.horizon`` without models or at ``tolerance = 0``.

    Parameters
    ----------
    tasks : TaskSet, SystemSet, sequence of tasks, ...
    K0 : array_like, shape (k, d)
    config : TrainConfig
        The method and the floor ``horizon`` (its ``horizon_tolerance`` is not used).
    tolerance : float
        ``>= 0`` (default :data:`HORIZON_TOLERANCE`).
    rng : Generator, int or None
        The identification's stream.
    options : ProbeOptions, optional

    References
    ----------
    Paper: Algorithm 1 (the ``l``-step rollout cost); the rule is not in the paper.
    """
    probe = options if options is not None else ProbeOptions()
    T = as_task_set(tasks)
    K = as_gain(K0, T.k, T.d)
    tol, spent = _nonnegative(tolerance, "tolerance"), 0
    if tol == 0:
        models, kind = None, "none"
    elif config.method not in MODEL_FREE_METHODS and T.models() is not None:
        models, kind = T.models(), "exact"
    else:
        rng_id, _ = np.random.default_rng(rng).spawn(2)  # choose_steps' identification stream
        models, _, spent = _identified(T, K, config, probe, rng_id)
        kind = "identified" if models is not None else "none"
    horizon, why = _horizon_line(models, K, config.horizon, tol, kind)
    rho = _worst_rho(models, K)[0] if models is not None else math.nan
    return HorizonChoice(horizon, rho, kind, spent, why)


@dataclass(frozen=True)
class HFSampleSizes:
    """What :func:`hf_sample_sizes` chose.

    Attributes
    ----------
    num_meta_samples, num_inner_samples : int
        ``D`` and ``M`` of the Hessian-free estimator.
    inner_trace_variance : float
        Per-direction ``tr Var`` of one task's gradient at ``K0`` (the probe's).
    probe_rollouts : int
        The probe's cost queries.
    rollouts_per_task : int
        :func:`~lqr_meta_analysis.learning.hessian_free.hf_rollouts_per_task` at the choice (at
        most the configured ``D, M``'s).
    why : str
    """

    num_meta_samples: int
    num_inner_samples: int
    inner_trace_variance: float
    probe_rollouts: int
    rollouts_per_task: int
    why: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (NaN as None)."""
        return fields_jsonable(self)


def hf_sample_sizes(
    tasks: Any,
    K0: ArrayLike,
    config: TrainConfig,
    *,
    rng: np.random.Generator | int | None = None,
    min_inner_frames: int = 2,
) -> HFSampleSizes:
    """``D`` and ``M`` of the Hessian-free estimate (method ``zo_hf``) within the configured budget.

    Of the ``3 q(M) + q(D)`` queries per task
    (:func:`~lqr_meta_analysis.learning.hessian_free.hf_rollouts_per_task`), only ``g'_i`` (``D``
    directions) enters the estimate at full weight; ``g_i`` moves the adapted gain by ``eta`` times
    its error and the Hessian-vector product enters times ``eta``. So ``M`` is the smallest that
    keeps the inner noise's displacement of ``K'_i`` within ``INNER_DISPLACEMENT r`` (rms; step 3
    of the module docstring, :func:`choose_steps`' rule),

    .. math:: M \\ge \\frac{\\eta^2 v_{in}}{(0.1\\, r)^2},

    rounded up to whole frames (``dk`` directions with orthogonal directions), at least
    ``min_inner_frames`` of them (two: the variance of each part is estimated from its frames) and
    at most the configured ``M``; ``D`` is the largest whole number of frames that keeps the
    queries within what the configured ``D, M`` cost. ``v_in`` is one task's per-direction
    ``tr Var`` of a gradient at ``K0``, from a probe of the estimator at ``eta = 0`` with the
    configured options (``D tr Var / sum_i w_i^2``; the plain estimate even with ``stationary``:
    the inner ``g_i`` is never the stationary one). With ``stationary`` the queries count the
    control variate's centre rollouts
    (:func:`~lqr_meta_analysis.learning.hessian_free.hf_rollouts_per_task`).

    Parameters
    ----------
    tasks : TaskSet, SystemSet, sequence of tasks, ...
    K0 : array_like, shape (k, d)
    config : TrainConfig
        Method ``zo_hf``; its estimator options, ``eta``, ``radius`` and the budget's ``D, M``.
    rng : Generator, int or None
        The probe's stream.
    min_inner_frames : int
        ``>= 1``.

    Raises
    ------
    ValidationError
        Another method, or a probe whose every direction diverged.

    References
    ----------
    Paper: eq. (refinedgrad) (the terms of the estimate); the split is not in the paper.
    """
    from .hessian_free import estimate_meta_gradient_hf, hf_rollouts_per_task

    if config.method != "zo_hf":
        raise ValidationError(f"hf_sample_sizes splits the budget of method 'zo_hf', got {config.method!r}")
    T = as_task_set(tasks)
    K = as_gain(K0, T.k, T.d)
    lo = _positive_int(min_inner_frames, "min_inner_frames")
    opts = config.estimator_options()
    est = estimate_meta_gradient_hf(T, K, eta=0.0, options=opts, rng=rng)
    if est.used == 0:
        raise ValidationError(f"every rollout of the probe at K0 diverged (r = {opts.radius:g})")
    batch = opts.batch_size if opts.batch_size is not None else len(T)
    w2 = float(np.sum(np.asarray(T.weights) ** 2)) if batch == len(T) else 1.0 / batch
    v_in = opts.num_meta_samples * float(est.trace_variance) / w2
    frame = T.k * T.d if opts.directions == "orthogonal" else 1
    need = config.eta**2 * v_in / (INNER_DISPLACEMENT * opts.radius) ** 2 if math.isfinite(v_in) else math.inf
    frames = max(lo, math.ceil(need / frame)) if math.isfinite(need) else math.inf
    M = int(min(opts.num_inner_samples, frame * frames)) if math.isfinite(frames) else opts.num_inner_samples
    def cost(o: EstimatorOptions) -> int:  # the queries of an estimate (with the stationary control's)
        return hf_rollouts_per_task(o, T.k, T.d)

    budget, D = cost(opts), opts.num_meta_samples
    while cost(replace(opts, num_meta_samples=D + frame, num_inner_samples=M)) <= budget:
        D += frame
    spent = cost(replace(opts, num_meta_samples=D, num_inner_samples=M))
    why = (
        f"M = {M}, D = {D}: M the fewest whole frames (>= {lo}) whose inner noise (per-direction tr Var "
        f"{v_in:.4g} per task, probed at K0, eta = 0) moves an adapted gain by at most "
        f"{INNER_DISPLACEMENT:g} r (rms: {config.eta * math.sqrt(v_in / M) / opts.radius:.3g} r), D the rest "
        f"of the configured budget ({spent} <= {budget} queries per task)"
    )
    return HFSampleSizes(D, M, v_in, int(est.rollouts), spent, why)


def choose_steps(
    tasks: Any,
    K0: ArrayLike,
    config: TrainConfig,
    *,
    rng: np.random.Generator | int | None = None,
    options: ProbeOptions | None = None,
) -> StepChoice:
    """``r, eta, alpha, D, M`` and the trust fraction from a short probe at ``K0`` (module docstring).

    Parameters
    ----------
    tasks : TaskSet, SystemSet, sequence of tasks, ...
    K0 : array_like, shape (k, d)
        The start gain (stabilizing every task).
    config : TrainConfig
        The method, the estimator's options and the ``D, M`` of the probe.
    rng : Generator, int or None
        Identification and probe streams (``rng.spawn``): the same ``rng`` gives the same choice.
    options : ProbeOptions, optional

    Returns
    -------
    StepChoice
        ``StepChoice.apply(config)`` is the config to train with.

    Raises
    ------
    ValidationError
        A model-free method other than :data:`PROBED_METHODS` (``authors``: fixed settings), an
        exact method on tasks without models, or a probe whose every rollout diverged.

    Notes
    -----
    Method ``zo_hf`` (module docstring): the budget is ``ProbeOptions.hf_frames`` frames of ``D``
    and of ``M``, not the configured ``D, M``; ``ProbeOptions.max_rollouts`` is not used.

    References
    ----------
    Byrd et al. (2012), eq. (3.9), (3.12); paper: Theorem (eq. (recur)), Algorithms 2 and 3.
    """
    from ..certify.lemma1 import safe_step_sizes
    from ..lqr import gradient, hessian_norm
    from ..maml import meta_gradient

    probe = options if options is not None else ProbeOptions()
    rng = np.random.default_rng(rng)
    T = as_task_set(tasks)
    K = as_gain(K0, T.k, T.d)
    method = config.method
    if method in MODEL_FREE_METHODS and method not in PROBED_METHODS:
        raise ValidationError(
            f"steps 'auto' does not apply to method {method!r}: it probes the estimator of methods "
            f"{', '.join(map(repr, PROBED_METHODS))} or takes check's steps (the exact methods)"
        )
    rng_id, rng_probe = rng.spawn(2)
    exact = method not in MODEL_FREE_METHODS
    why: dict[str, str] = {}
    if exact:
        models = T.models()
        if models is None:
            without = next(t.name for t in T if task_model(t) is None)
            raise ValidationError(
                f"method {method!r} needs the model of every task (task {without!r} has none)"
            )
        kind, spent = "exact", 0
        why["models"] = f"the tasks' models (method {method!r} is exact)"
    else:
        models, why["models"], spent = _identified(T, K, config, probe, rng_id)
        kind = "identified" if models is not None else "none"
    rec = None
    if models is not None:
        rec = safe_step_sizes(models, K, eta=0.0 if method == "baseline" else None)
    r, eta, alpha_descent, ell = config.radius, config.eta, config.alpha, math.nan
    if rec is not None and rec.alpha is not None and rec.eta is not None:
        r, eta, alpha_descent, ell = rec.r, rec.eta, rec.alpha, rec.alpha_curvature
        on = f"check's rule on the {kind} models at K0"
        why["radius"] = f"r = {r:.4g}: half the certified small-gain radius {rec.r_max:.4g} ({on})"
        why["eta"] = f"eta = {eta:.4g}: a descent step of every J_i below its limit {rec.eta_max:.4g} ({on})"
        descent = (
            f"check's step {alpha_descent:.4g} (rule {rec.alpha_rule!r}, <= {AUTO_GAMMA:g} / ell, ell = "
            f"{ell:.4g} measured along an exact descent path; {on}; limit {rec.alpha_max:.4g})"
        )
    else:
        reason = rec.why if rec is not None else why["models"]
        why["radius"] = f"r = {r:g} kept from the config ({reason})"
        why["eta"] = f"eta = {eta:g} kept from the config"
        descent = f"alpha = {alpha_descent:g} kept from the config (no smoothness measured)"
    why["trust_fraction"] = (
        f"a step travels at most {probe.trust_fraction:g} x the distance from K_n along it "
        f"to the stability boundary of the {kind} models"
    )
    tol = config.horizon_tolerance or (HORIZON_TOLERANCE if method == "zo_hf" else 0.0)
    horizon, why["horizon"] = _horizon_line(models, K, config.horizon, tol, kind)
    if exact:
        assert models is not None, "the exact methods have models"
        g = float(np.linalg.norm(meta_gradient(models, K, 0.0 if method == "baseline" else eta)))
        why["alpha"] = descent + "; exact gradient, no variance"
        why["num_meta_samples"] = why["num_inner_samples"] = f"unused by the exact method {method!r}"
        return StepChoice(
            radius=r, eta=eta, alpha=alpha_descent, descent_alpha=alpha_descent,
            num_meta_samples=config.num_meta_samples,
            num_inner_samples=config.num_inner_samples, trust_fraction=probe.trust_fraction, grad_norm=g,
            trace_variance=0.0, per_sample_trace_variance=0.0, inner_trace_variance=0.0, smoothness=ell,
            probe_rollouts=0, rollouts_per_iteration=0, models=kind, horizon=horizon,
            hvp_step=config.hvp_step, why=why,
        )  # fmt: skip
    chosen = config.replace(radius=r, eta=eta, horizon=horizon)
    if method == "zo_hf":
        return _hf_choice(T, K, chosen, (alpha_descent, ell, descent), spent, kind, why, probe, rng_probe)
    est_opts = chosen.estimator_options()
    coef = None
    if models is not None:
        h = max(float(np.linalg.norm(gradient(s, K))) for s in models)
        H = max(hessian_norm(s, K) for s in models)
        coef = _inner_coefficients(T.k * T.d, r, eta, h, H, est_opts.variant == "two_point")
    return _probe_choice(
        T, K, eta, est_opts, coef, (alpha_descent, ell, descent), spent, kind, why, probe, rng_probe
    )


def _probe_choice(
    T: TaskSet,
    K: NDArray[np.float64],
    eta: float,
    est_opts: EstimatorOptions,
    coef: tuple[float, float] | None,
    descent: tuple[float, float, str],
    spent: int,
    kind: str,
    why: dict[str, str],
    probe: ProbeOptions,
    rng: np.random.Generator,
) -> StepChoice:
    """Steps 3-6 of the module docstring: the probes, ``M`` and ``D``, ``alpha``.
    ``descent = (alpha, ell, why)`` of the descent step; ``coef`` of :func:`_inner_coefficients`."""
    alpha_descent, ell, descent_line = descent
    batch = est_opts.batch_size if est_opts.batch_size is not None else len(T)
    M_cfg = est_opts.num_inner_samples
    # step 3: the inner estimator's noise, from its terms at eta = 0
    w2 = float(np.sum(np.asarray(T.weights) ** 2)) if batch == len(T) else 1.0 / batch
    rng_inner, rng = rng.spawn(2)
    at_zero = _measure(T, K, 0.0, replace(est_opts, num_inner_samples=1), rng_inner, resolve=False)
    v_in = at_zero.per_sample / w2
    M_min = min(M_cfg, max(1, math.ceil(eta * eta * v_in / (INNER_DISPLACEMENT * est_opts.radius) ** 2)))
    inner_line = (
        f"the inner noise (per-sample tr Var {v_in:.4g} per task, probed at eta = 0) moves an adapted "
        f"gain by {eta * math.sqrt(v_in / M_min) / est_opts.radius:.3g} r (rms) at M = {M_min}"
    )
    measured = _measure(T, K, eta, replace(est_opts, num_inner_samples=M_min), rng)
    g2 = measured.g2 if measured.resolved else measured.noise
    g = math.sqrt(g2)
    share: Callable[[int], float] | None = None
    if coef is not None:
        c1, c2 = coef
        share = lambda M: c1 / M + c2 * v_in / (M * M)  # noqa: E731
    v0 = measured.per_sample / (1.0 + share(M_min)) if share is not None else measured.per_sample
    budget = probe.max_rollouts if probe.max_rollouts is not None else rollouts_per_iteration(est_opts, batch)
    # without models to predict rho(M): the smallest M that keeps the inner noise small
    D, M, v, passes = _allocate(
        v0, share, g, est_opts, batch, budget, probe, (M_min, M_cfg if share else M_min)
    )
    V = v / D
    alpha_var = variance_aware_step(ell, g, V, gamma=AUTO_GAMMA) if math.isfinite(ell) else math.inf
    alpha = min(alpha_descent, alpha_var)
    cost = rollouts_per_iteration(replace(est_opts, num_meta_samples=D, num_inner_samples=M), batch)
    probe_line = (
        f"probe at K0 (M = {M_min}): {measured.samples} samples, ||g|| = {g:.4g}"
        + ("" if measured.resolved else " (not resolved: taken at its noise level)")
        + f", per-sample tr Var = {measured.per_sample:.4g} ({measured.source})"
    )
    test = f"tr Var / D = {V:.4g} {'<=' if passes else '>'} theta^2 ||g||^2 = {probe.theta**2 * g2:.4g}"
    why["num_meta_samples"] = (
        f"D = {D}: the norm test (theta = {probe.theta:g}), {test}; "
        + ("" if passes else f"capped by the budget of {budget} rollouts; ")
        + probe_line
    )
    if share is not None:
        why["num_inner_samples"] = (
            f"M = {M}: "
            + (
                f"the fewest rollouts per iteration ({cost}) that pass the norm test"
                if passes
                else f"the least variance within the budget ({cost} rollouts)"
            )
            + "; the inner "
            f"estimate's predicted share of the outer variance is {share(M):.3g} at M = {M}; {inner_line}"
        )
    else:
        why["num_inner_samples"] = f"M = {M}: no models to predict the inner share; {inner_line}"
    if math.isfinite(alpha_var):
        var_line = (
            f"the variance-aware step {AUTO_GAMMA:g} / (ell (1 + tr Var / ||g||^2)) = {alpha_var:.4g} "
            f"(expected decrease >= {1 - AUTO_GAMMA / 2:g} alpha ||g||^2)"
        )
        why["alpha"] = f"alpha = {alpha:.4g}: the smaller of {descent_line} and {var_line}"
    else:
        why["alpha"] = descent_line
    return StepChoice(
        radius=est_opts.radius, eta=eta, alpha=alpha, descent_alpha=alpha_descent,
        num_meta_samples=D, num_inner_samples=M,
        trust_fraction=probe.trust_fraction, grad_norm=g, trace_variance=V,
        per_sample_trace_variance=measured.per_sample, inner_trace_variance=v_in, smoothness=ell,
        probe_rollouts=spent + at_zero.rollouts + measured.rollouts, rollouts_per_iteration=cost,
        models=kind, horizon=est_opts.horizon, hvp_step=est_opts.hvp_step or 0.0, why=why,
    )  # fmt: skip


def _hf_choice(
    T: TaskSet,
    K: NDArray[np.float64],
    config: TrainConfig,
    descent: tuple[float, float, str],
    spent: int,
    kind: str,
    why: dict[str, str],
    probe: ProbeOptions,
    rng: np.random.Generator,
) -> StepChoice:
    """Method ``zo_hf`` (module docstring): ``hvp_step``, the frames budget split by
    :func:`hf_sample_sizes`, a probe of the estimate at the split for ``||g||``, ``tr Var`` and
    ``alpha``. ``config`` has the chosen ``r``, ``eta`` and horizon; ``descent = (alpha, ell, why)``."""
    from .hessian_free import estimate_meta_gradient_hf

    alpha_descent, ell, descent_line = descent
    hvp = config.hvp_step if config.hvp_step > 0 else HF_HVP_FRACTION * config.radius
    why["hvp_step"] = (
        f"hvp_step = {hvp:.4g} kept from the config"
        if config.hvp_step > 0
        else f"hvp_step = {hvp:.4g}: {HF_HVP_FRACTION:g} r, the Hessian-vector product's difference step"
    )
    n = probe.hf_frames * T.k * T.d
    budget = config.replace(hvp_step=hvp, num_meta_samples=n, num_inner_samples=n, max_meta_samples=None)
    rng_split, rng_g = rng.spawn(2)
    sizes = hf_sample_sizes(T, K, budget, rng=rng_split)
    D, M = sizes.num_meta_samples, sizes.num_inner_samples
    opts = budget.replace(num_meta_samples=D, num_inner_samples=M).estimator_options()
    measured = _measure(T, K, config.eta, opts, rng_g, estimate=estimate_meta_gradient_hf)
    g2 = measured.g2 if measured.resolved else measured.noise
    g, V = math.sqrt(g2), measured.per_sample / D
    alpha_var = variance_aware_step(ell, g, V, gamma=AUTO_GAMMA) if math.isfinite(ell) else math.inf
    alpha = min(alpha_descent, alpha_var)
    batch = opts.batch_size if opts.batch_size is not None else len(T)
    passes = V <= probe.theta**2 * g2
    why["num_meta_samples"] = (
        f"D = {D}: the budget of {probe.hf_frames} frames (D = M = {n}) split by hf_sample_sizes; probe "
        f"at the split ({measured.samples} samples): ||g|| = {g:.4g}"
        + ("" if measured.resolved else " (not resolved: taken at its noise level)")
        + f", tr Var = {V:.4g} {'<=' if passes else '>'} theta^2 ||g||^2 = {probe.theta**2 * g2:.4g} "
        f"(the norm test at K0, theta = {probe.theta:g}; adaptive_samples grows D from here)"
    )
    why["num_inner_samples"] = sizes.why
    if math.isfinite(alpha_var):
        why["alpha"] = (
            f"alpha = {alpha:.4g}: the smaller of {descent_line} and the variance-aware step "
            f"{AUTO_GAMMA:g} / (ell (1 + tr Var / ||g||^2)) = {alpha_var:.4g} at the probe"
        )
    else:
        why["alpha"] = descent_line
    why["variance_step"] = (
        "on: the step of iteration n is the descent step times (||g_hat_n||^2 - V_n) / ||g_hat_n||^2, "
        "V_n the estimate's own tr Var"
    )
    cap = config.max_meta_samples if config.max_meta_samples is not None else MAX_SAMPLE_GROWTH * D
    why["adaptive_samples"] = (
        f"on: D grows by the norm test (theta = {config.norm_test_theta:g}) on each estimate's own "
        f"variance, from D_0 = {D} in whole direction sets, capped at {cap}"
    )
    return StepChoice(
        radius=config.radius, eta=config.eta, alpha=alpha, descent_alpha=alpha_descent,
        num_meta_samples=D, num_inner_samples=M, trust_fraction=probe.trust_fraction, grad_norm=g,
        trace_variance=V, per_sample_trace_variance=measured.per_sample,
        inner_trace_variance=sizes.inner_trace_variance, smoothness=ell,
        probe_rollouts=spent + sizes.probe_rollouts + measured.rollouts,
        rollouts_per_iteration=batch * sizes.rollouts_per_task, models=kind, horizon=config.horizon,
        hvp_step=hvp, why=why,
    )  # fmt: skip
