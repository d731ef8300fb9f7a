"""The options of the zeroth-order estimators (Algorithms 1 and 2) as one validated value.

:class:`EstimatorOptions` holds every option of
:func:`~lqr_meta_analysis.learning.estimators.estimate_gradient` (Algorithm 1),
:func:`~lqr_meta_analysis.learning.estimators.estimate_meta_gradient` (Algorithm 2) and
:func:`~lqr_meta_analysis.learning.authors.estimate_authors_direction`; it is validated once,
when it is built, and passed down as one value. The estimator *variant* is one of
:data:`VARIANTS`:

``"one_point"``
    ``(dk / r^2) J(K + U) U``, the paper's estimator;
``"two_point"``
    ``(dk / (2 r^2)) (J(K + U) - J(K - U)) U`` (antithetic);
``"baseline_subtracted"``
    ``(dk / r^2) (J(K + U) - J(K)) U`` (a control variate: the centre's cost).

The last is not the training method ``"baseline"`` of
:class:`~lqr_meta_analysis.learning.config.TrainConfig` (exact gradient descent on
``sum_i p_i J_i``, no estimator at all); a config selects it with ``baseline = true`` and
method ``"zo"``
(:meth:`~lqr_meta_analysis.learning.config.TrainConfig.estimator_options`).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..tasks.protocol import DIVERGENCE_BOUND
from ..tasks.simulator import PRECISIONS

__all__ = ["ORACLES", "DIRECTIONS", "VARIANTS", "EstimatorOptions", "variant_of"]

#: Cost oracles (:mod:`~lqr_meta_analysis.learning.estimators` docstring).
ORACLES = ("rollout", "expected", "ergodic")
#: Direction sets (:mod:`~lqr_meta_analysis.learning.estimators` docstring).
DIRECTIONS = ("iid", "orthogonal", "antithetic")
#: Estimator variants (module docstring).
VARIANTS = ("one_point", "two_point", "baseline_subtracted")


def _choices(values: tuple[str, ...]) -> str:
    return ", ".join(map(repr, values))


def _positive_int(value: int, name: str) -> int:
    try:
        ok = not isinstance(value, bool) and int(value) == value and value >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValidationError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _positive_float(value: float, name: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number > 0):
        raise ValidationError(f"{name} must be a finite number > 0, got {value!r}")
    return number


def variant_of(*, two_point: bool, baseline: bool) -> str:
    """The variant named by the estimators' keywords ``two_point`` and ``baseline``.

    Paper: ``"one_point"`` (both false) is the estimator of Algorithms 1 and 2; the other two
    are not in the paper.

    Raises
    ------
    ValidationError
        If both are true (the baseline is an option of the one-point estimator).

    Examples
    --------
    >>> variant_of(two_point=False, baseline=True)
    'baseline_subtracted'
    """
    if two_point and baseline:
        raise ValidationError(
            "baseline=True is an option of the one-point estimator; it cannot be combined with two_point"
        )
    return "two_point" if two_point else "baseline_subtracted" if baseline else "one_point"


@dataclass(frozen=True)
class EstimatorOptions:
    """The options of the ZO estimators (Algorithms 1 and 2), validated when built.

    Every field has the default of the estimators' keyword of the same meaning. Numbers are
    normalized (``int``, ``float``) so that equal options compare equal.

    Attributes
    ----------
    num_meta_samples : int
        ``D``, outer perturbations per system (Algorithm 2).
    num_inner_samples : int
        ``M``, perturbations of one Algorithm 1 estimate (``num_samples`` of
        :func:`~lqr_meta_analysis.learning.estimators.estimate_gradient`; the inner estimates of
        Algorithm 2).
    radius : float
        ``r``, the smoothing radius (finite, > 0).
    horizon : int
        ``l``, the roll-out length (positive; ignored by the ``ergodic`` oracle).
    batch_size : int or None
        Algorithm 2: ``None``, every system once weighted by ``p``; ``b``, that many systems
        drawn with replacement from ``p``.
    oracle : {"rollout", "expected", "ergodic"}
        The cost oracle (:data:`ORACLES`).
    variant : {"one_point", "two_point", "baseline_subtracted"}
        The estimator at both levels (:data:`VARIANTS`, module docstring).
    directions : {"iid", "orthogonal", "antithetic"}
        How the directions are drawn (:data:`DIRECTIONS`); ``"antithetic"`` not with
        ``"two_point"`` (``U`` and ``-U`` give the same two-point term).
    common_noise : int
        ``G >= 0`` common noise paths per estimate (0: independent noise per query).
    precision : {"float64", "float32"}
        Arithmetic of the compiled rollout kernel.
    divergence_bound : float
        Stage cost at which a rollout counts as diverged (> 0).
    clip : float or None
        :func:`~lqr_meta_analysis.learning.authors.estimate_authors_direction` only: the
        Frobenius-norm clip of each inner gradient (> 0), ``None`` for none.
    paired_inner : bool
        Algorithm 2 with the two-point variant only: both sides ``K + U_d`` and ``K - U_d`` of
        an outer pair use the same inner directions (with ``common_noise``, they already share
        the inner noise paths), so the inner estimates' noise cancels in the outer difference
        up to ``O(r)``.
    hvp_step : float or None
        :func:`~lqr_meta_analysis.learning.hessian_free.estimate_meta_gradient_hf` only:
        ``delta`` of the central difference of gradients that estimates a Hessian-vector
        product (> 0); ``None`` (default): ``radius``.
    stationary : bool
        :func:`~lqr_meta_analysis.learning.hessian_free.estimate_meta_gradient_hf` only (its
        ``stationary``): ``g'_i`` from the late-window costs with each noise path's centre cost
        as a control variate; needs variant ``"baseline_subtracted"``, orthogonal directions and
        ``common_noise >= 1``. Default False.

    Raises
    ------
    ValidationError
        Naming the field and what it accepts.

    Examples
    --------
    >>> EstimatorOptions(variant="two_point", radius=0.1).radius
    0.1
    >>> EstimatorOptions(oracle="exact")
    Traceback (most recent call last):
    ...
    lqr_meta_analysis.errors.ValidationError: oracle must be one of ..., got 'exact'
    """

    num_meta_samples: int = 100
    num_inner_samples: int = 100
    radius: float = 0.05
    horizon: int = 50
    batch_size: int | None = None
    oracle: str = "rollout"
    variant: str = "one_point"
    directions: str = "iid"
    common_noise: int = 0
    precision: str = "float64"
    divergence_bound: float = DIVERGENCE_BOUND
    clip: float | None = 10.0
    paired_inner: bool = False
    hvp_step: float | None = None
    stationary: bool = False

    def __post_init__(self) -> None:
        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        put("num_meta_samples", _positive_int(self.num_meta_samples, "num_meta_samples"))
        put("num_inner_samples", _positive_int(self.num_inner_samples, "num_inner_samples"))
        put("radius", _positive_float(self.radius, "radius"))
        put("horizon", _positive_int(self.horizon, "horizon"))
        if self.batch_size is not None:
            put("batch_size", _positive_int(self.batch_size, "batch_size"))
        for name, allowed in (
            ("oracle", ORACLES),
            ("variant", VARIANTS),
            ("directions", DIRECTIONS),
            ("precision", PRECISIONS),
        ):
            value = getattr(self, name)
            if not isinstance(value, str) or value not in allowed:
                raise ValidationError(f"{name} must be one of {_choices(allowed)}, got {value!r}")
        if self.variant == "two_point" and self.directions == "antithetic":
            raise ValidationError(
                "directions='antithetic' with the two-point variant repeats every pair (U and -U give "
                "the same two-point term); use directions='iid' or 'orthogonal'"
            )
        if not isinstance(self.paired_inner, bool | np.bool_):
            raise ValidationError(f"paired_inner must be True or False, got {self.paired_inner!r}")
        put("paired_inner", bool(self.paired_inner))
        if self.paired_inner and self.variant != "two_point":
            raise ValidationError(
                f"paired_inner=True pairs the inner directions of the two sides K + U and K - U of a "
                f"two-point outer pair; it needs variant='two_point', got {self.variant!r}"
            )
        if self.hvp_step is not None:
            put("hvp_step", _positive_float(self.hvp_step, "hvp_step"))
        if not isinstance(self.stationary, bool | np.bool_):
            raise ValidationError(f"stationary must be True or False, got {self.stationary!r}")
        put("stationary", bool(self.stationary))
        G = self.common_noise
        if not isinstance(G, int | np.integer) or G < 0:  # a bool is an int: True is one path
            raise ValidationError(f"common_noise must be an integer >= 0 (noise paths), got {G!r}")
        put("common_noise", int(G))
        if self.stationary and not (
            self.variant == "baseline_subtracted" and self.directions == "orthogonal" and G
        ):
            raise ValidationError(
                "stationary=True needs variant='baseline_subtracted', directions='orthogonal' and "
                f"common_noise >= 1, got {self.variant!r}, {self.directions!r}, {G}"
            )
        try:
            bound = float(self.divergence_bound)
        except (TypeError, ValueError):
            bound = math.nan
        if not bound > 0:  # inf allowed: no rollout is stopped
            raise ValidationError(f"divergence_bound must be a number > 0, got {self.divergence_bound!r}")
        put("divergence_bound", bound)
        if self.clip is not None:
            put("clip", _positive_float(self.clip, "clip"))


def _is_default(value: object, default: object) -> bool:
    try:
        return value is default or bool(value == default)
    except (TypeError, ValueError):  # e.g. an array
        return False


def _resolve(
    options: EstimatorOptions | None, function: Callable[..., Any], **keywords: Any
) -> EstimatorOptions:
    """The options of a call of ``function``: ``options`` or, without it, built from the keywords.

    The keywords are ``function``'s own (``two_point`` and ``baseline`` give the variant,
    ``num_samples`` is ``num_inner_samples``). With ``options`` they must keep their defaults.
    """
    if options is None:
        two_point, baseline = keywords.pop("two_point", False), keywords.pop("baseline", False)
        variant = variant_of(two_point=two_point, baseline=baseline)
        if "num_samples" in keywords:
            keywords["num_inner_samples"] = keywords.pop("num_samples")
        return EstimatorOptions(variant=variant, **keywords)
    if not isinstance(options, EstimatorOptions):
        raise ValidationError(f"options must be an EstimatorOptions, got {type(options).__name__}")
    parameters = inspect.signature(function).parameters
    given = [name for name, value in keywords.items() if not _is_default(value, parameters[name].default)]
    if given:
        raise ValidationError(
            f"{function.__name__}: pass the estimator options either as keywords or as options=, not "
            f"both (got options= and {', '.join(given)})"
        )
    return options
