"""TrainConfig.horizon_tolerance: default off, validated, round-trips through TOML."""

from __future__ import annotations

import pytest

from lqr_meta_analysis.errors import ValidationError
from lqr_meta_analysis.learning import TrainConfig


def test_horizon_tolerance_default_off_and_round_trips(tmp_path):
    assert TrainConfig().horizon_tolerance == 0.0
    assert isinstance(TrainConfig(steps="auto", horizon_tolerance=1).horizon_tolerance, float)
    cfg = TrainConfig(steps="auto", horizon_tolerance=0.1)
    path = tmp_path / "train.toml"
    path.write_text(cfg.to_toml())
    assert TrainConfig.from_toml(path) == cfg


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), True, "0.1"])
def test_horizon_tolerance_rejects_bad_values(bad):
    match = r"^config: horizon_tolerance = .*expected a finite number >= 0$"
    with pytest.raises(ValidationError, match=match):
        TrainConfig(steps="auto", horizon_tolerance=bad)


def test_horizon_tolerance_needs_steps_auto():
    with pytest.raises(ValidationError, match="steps = 'auto'"):
        TrainConfig(horizon_tolerance=0.1)
