"""EstimatorOptions: one validated value for the options of the ZO estimators (Algorithms 1-2),
built from keywords or from a TrainConfig, giving the same estimates bit for bit."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lqr_meta_analysis import examples
from lqr_meta_analysis.errors import ValidationError
from lqr_meta_analysis.learning.authors import estimate_authors_direction
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.estimators import estimate_gradient, estimate_meta_gradient
from lqr_meta_analysis.learning.options import VARIANTS, EstimatorOptions, variant_of
from lqr_meta_analysis.learning.trainer import _direction
from lqr_meta_analysis.tasks.task_set import as_task_set

S = examples.load("paper-2x2")
K0 = np.zeros((2, 2))


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("num_meta_samples", 0, "num_meta_samples must be a positive integer"),
        ("num_inner_samples", 2.5, "num_inner_samples must be a positive integer"),
        ("radius", 0.0, "radius must be a finite number > 0"),
        ("radius", math.nan, "radius must be a finite number > 0"),
        ("horizon", True, "horizon must be a positive integer"),
        ("batch_size", 0, "batch_size must be a positive integer"),
        ("oracle", "exact", "oracle must be one of 'rollout', 'expected', 'ergodic', got 'exact'"),
        ("variant", "two-point", "variant must be one of 'one_point', 'two_point', 'baseline_subtracted'"),
        ("directions", "sobol", "directions must be one of 'iid', 'orthogonal', 'antithetic'"),
        ("common_noise", -1, "common_noise must be an integer >= 0"),
        ("common_noise", 1.0, "common_noise must be an integer >= 0"),
        ("precision", "float16", "precision must be one of 'float64', 'float32'"),
        ("divergence_bound", 0.0, "divergence_bound must be a number > 0"),
        ("clip", 0.0, "clip must be a finite number > 0"),
        ("paired_inner", "yes", "paired_inner must be True or False"),
        ("paired_inner", True, "paired_inner=True pairs the inner directions"),  # variant one_point
        ("hvp_step", -1.0, "hvp_step must be a finite number > 0"),
        ("stationary", 1, "stationary must be True or False"),
        ("stationary", True, "stationary=True needs variant='baseline_subtracted'"),  # one_point, iid
    ],
)
def test_an_invalid_option_names_the_field_and_what_it_accepts(
    field: str, value: object, expected: str
) -> None:
    with pytest.raises(ValidationError) as info:
        EstimatorOptions(**{field: value})
    assert str(info.value).startswith(expected)


def test_the_invalid_combinations_of_today_are_refused_and_the_others_accepted() -> None:
    with pytest.raises(ValidationError, match="baseline=True is an option of the one-point estimator"):
        variant_of(two_point=True, baseline=True)
    with pytest.raises(ValidationError, match="directions='antithetic' with the two-point variant"):
        EstimatorOptions(variant="two_point", directions="antithetic")
    for variant in VARIANTS:
        for directions in ("iid", "orthogonal", "antithetic"):
            if (variant, directions) != ("two_point", "antithetic"):
                assert EstimatorOptions(variant=variant, directions=directions).variant == variant
    # the keyword path refuses the same (and the estimators raise ValidationError, a ValueError)
    with pytest.raises(ValidationError, match="antithetic"):
        estimate_meta_gradient(S, K0, eta=0.0, two_point=True, directions="antithetic")


def test_options_are_normalized_and_frozen() -> None:
    o = EstimatorOptions(num_inner_samples=np.int64(3), radius=1, horizon=20.0, common_noise=True)
    assert (o.num_inner_samples, o.radius, o.horizon, o.common_noise) == (3, 1.0, 20, 1)
    assert type(o.num_inner_samples) is int and type(o.radius) is float and type(o.common_noise) is int
    assert o == EstimatorOptions(num_inner_samples=3, radius=1.0, horizon=20, common_noise=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.radius = 2.0  # type: ignore[misc]


_META_CASES = [
    ({}, {}),
    ({"two_point": True, "directions": "orthogonal"}, {"variant": "two_point", "directions": "orthogonal"}),
    (
        {"baseline": True, "common_noise": 2, "directions": "antithetic"},
        {"variant": "baseline_subtracted", "common_noise": 2, "directions": "antithetic"},
    ),
    ({"oracle": "ergodic", "batch_size": 3}, {"oracle": "ergodic", "batch_size": 3}),
    ({"precision": "float32", "two_point": True}, {"precision": "float32", "variant": "two_point"}),
]


@pytest.mark.parametrize(("keywords", "fields"), _META_CASES)
def test_meta_gradient_with_options_is_bit_identical_to_the_keyword_call(
    keywords: dict[str, object], fields: dict[str, object]
) -> None:
    common = {"num_meta_samples": 6, "num_inner_samples": 5, "radius": 0.07, "horizon": 15}
    a = estimate_meta_gradient(S, K0, eta=1e-3, rng=11, **common, **keywords)
    b = estimate_meta_gradient(S, K0, eta=1e-3, rng=11, options=EstimatorOptions(**common, **fields))
    assert a.gradient.tobytes() == b.gradient.tobytes()
    assert a.per_system.tobytes() == b.per_system.tobytes()
    assert (a.batch, a.rollouts, a.diverged, a.used) == (b.batch, b.rollouts, b.diverged, b.used)
    assert np.any(a.gradient != 0)


def test_gradient_and_authors_direction_with_options_are_bit_identical() -> None:
    a = estimate_gradient(S[0], K0, num_samples=9, radius=0.1, baseline=True, common_noise=3, rng=4)
    opts = EstimatorOptions(num_inner_samples=9, radius=0.1, variant="baseline_subtracted", common_noise=3)
    b = estimate_gradient(S[0], K0, options=opts, rng=4)
    assert a.gradient.tobytes() == b.gradient.tobytes() and a.rollouts == b.rollouts == 9 + 3
    a = estimate_authors_direction(
        S, K0, num_meta_samples=4, num_inner_samples=6, horizon=15, clip=0.5, rng=2
    )
    opts = EstimatorOptions(num_meta_samples=4, num_inner_samples=6, horizon=15, clip=0.5)
    b = estimate_authors_direction(S, K0, options=opts, rng=2)
    assert a.gradient.tobytes() == b.gradient.tobytes() and a.batch == b.batch


def test_options_and_a_changed_keyword_together_are_refused() -> None:
    opts = EstimatorOptions(num_inner_samples=4, horizon=10)
    with pytest.raises(ValidationError, match=r"not both \(got options= and radius, two_point\)"):
        estimate_meta_gradient(S, K0, eta=0.0, options=opts, radius=0.1, two_point=True)
    with pytest.raises(ValidationError, match="got options= and num_samples"):
        estimate_gradient(S[0], K0, options=opts, num_samples=4)
    with pytest.raises(ValidationError, match="options must be an EstimatorOptions, got dict"):
        estimate_gradient(S[0], K0, options={"radius": 0.1})  # type: ignore[arg-type]
    # a keyword left at (or passed with) its default is no conflict
    a = estimate_gradient(S[0], K0, options=opts, radius=0.05, rng=1)
    assert a.rollouts == 4


def test_train_config_maps_every_estimator_field() -> None:
    cfg = TrainConfig(
        method="zo",
        num_meta_samples=7,
        num_inner_samples=9,
        radius=0.03,
        horizon=33,
        batch_size=2,
        oracle="expected",
        baseline=True,
        directions="orthogonal",
        common_noise=4,
        precision="float32",
        divergence_bound=1e9,
        clip=2.5,
        hvp_step=0.01,
    )
    expected = {
        "num_meta_samples": 7,
        "num_inner_samples": 9,
        "radius": 0.03,
        "horizon": 33,
        "batch_size": 2,
        "oracle": "expected",
        "variant": "baseline_subtracted",
        "directions": "orthogonal",
        "common_noise": 4,
        "precision": "float32",
        "divergence_bound": 1e9,
        "clip": 2.5,
        "paired_inner": False,  # zo2 only (a test below)
        "hvp_step": 0.01,
        "stationary": False,  # zo_hf only (below)
    }
    assert set(expected) == {f.name for f in dataclasses.fields(EstimatorOptions)}  # none forgotten
    assert dataclasses.asdict(cfg.estimator_options()) == expected
    assert TrainConfig(clip=0.0).estimator_options().clip is None  # 0 disables clipping
    assert TrainConfig(method="zo2", paired_inner=True).estimator_options().paired_inner
    assert TrainConfig().estimator_options().hvp_step is None  # 0: the radius
    hf = TrainConfig(method="zo_hf", directions="orthogonal", common_noise=3, stationary=True)
    assert hf.estimator_options().stationary
    with pytest.raises(ValidationError, match="stationary = true .* 'zo_hf' with directions = 'orthogonal'"):
        TrainConfig(method="zo_hf", common_noise=3, stationary=True)  # iid directions
    assert TrainConfig().estimator_options() == EstimatorOptions()  # the same defaults


def test_the_baseline_method_and_the_baseline_subtracted_variant_are_not_confused() -> None:
    """``method = "baseline"`` is exact gradient descent (no estimator); ``baseline = true`` is
    the estimator variant. Neither name is a variant."""
    assert TrainConfig(method="baseline").estimator_options().variant == "one_point"
    assert TrainConfig(method="zo", baseline=True).estimator_options().variant == "baseline_subtracted"
    assert TrainConfig(method="zo").estimator_options().variant == "one_point"
    assert TrainConfig(method="zo2").estimator_options().variant == "two_point"
    with pytest.raises(ValidationError, match="variant must be one of .*_subtracted', got 'baseline'$"):
        EstimatorOptions(variant="baseline")
    # the baseline-subtracted estimate differs from the one-point one on the same stream
    one = estimate_meta_gradient(S, K0, eta=1e-3, num_meta_samples=4, num_inner_samples=4, horizon=10, rng=3)
    sub = estimate_meta_gradient(
        S, K0, eta=1e-3, num_meta_samples=4, num_inner_samples=4, horizon=10, baseline=True, rng=3
    )
    assert sub.rollouts > one.rollouts and not np.array_equal(sub.gradient, one.gradient)


@pytest.mark.parametrize(
    ("method", "extra", "keywords"),
    [
        ("zo", {"baseline": True, "common_noise": 2}, {"baseline": True, "common_noise": 2}),
        ("zo2", {"directions": "orthogonal", "batch_size": 2}, {"two_point": True, "directions": "orthogonal",
                                                                 "batch_size": 2}),
    ],
)
def test_the_trainer_direction_is_the_keyword_estimate(
    method: str, extra: dict[str, object], keywords: dict[str, object]
) -> None:
    cfg = TrainConfig(method=method, eta=1e-3, num_meta_samples=5, num_inner_samples=4, horizon=12, **extra)
    got = _direction(as_task_set(S), K0, cfg, np.random.default_rng(8), None)
    ref = estimate_meta_gradient(
        S, K0, eta=1e-3, num_meta_samples=5, num_inner_samples=4, horizon=12, rng=8, **keywords
    )
    assert got.gradient.tobytes() == ref.gradient.tobytes()
    assert (got.rollouts, got.diverged, got.usable) == (ref.rollouts, ref.diverged, ref.used > 0)


def test_the_authors_direction_ignores_the_zo_options_of_the_config() -> None:
    """The authors' code has one estimator: a config's oracle/variant/precision do not change it."""
    T = as_task_set(S)
    cfg = TrainConfig(method="authors", num_meta_samples=4, num_inner_samples=5, horizon=12, clip=0.0)
    plain = _direction(T, K0, cfg, np.random.default_rng(6), None)
    other = cfg.replace(baseline=True, precision="float32", directions="orthogonal", common_noise=2)
    changed = _direction(T, K0, other, np.random.default_rng(6), None)
    assert changed.gradient.tobytes() == plain.gradient.tobytes()
    ref = estimate_authors_direction(
        S, K0, num_meta_samples=4, num_inner_samples=5, horizon=12, clip=None, rng=6
    )
    assert plain.gradient.tobytes() == ref.gradient.tobytes()
