"""``CheckOptions``: the options of ``check_meta_learnability`` as one validated value; the
``quick()`` preset is what the ``quick`` flag stood for."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from lqr_meta_analysis import examples
from lqr_meta_analysis.certify.meta_learnability import CheckOptions, check_meta_learnability
from lqr_meta_analysis.cli import build_parser
from lqr_meta_analysis.cli._check import check_options
from lqr_meta_analysis.errors import ValidationError


def _without_times(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _without_times(v) for k, v in doc.items() if k not in ("seconds", "timings")}
    if isinstance(doc, list):
        return [_without_times(x) for x in doc]
    return doc


def test_quick_is_the_preset_the_quick_flag_selected() -> None:
    full, quick = CheckOptions(), CheckOptions.quick()
    # the values `quick` resolves search_starts, stationary_iterations and counterexamples to
    assert (full.search_starts, full.stationary_iterations, full.counterexamples) == (8, 50, True)
    assert (quick.search_starts, quick.stationary_iterations, quick.counterexamples) == (2, 25, False)
    assert full.time_limit is None and quick.time_limit is None  # budgets are work unless asked
    assert quick == full.replace(
        search_starts=2, stationary_iterations=25, counterexamples=False, preset="quick"
    )
    assert CheckOptions.from_keywords(quick=True) == quick and CheckOptions.from_keywords() == full
    # keywords given with the flag override the preset, as they did
    over = CheckOptions.from_keywords(quick=True, search_starts=5, counterexamples=True)
    assert over == CheckOptions.quick(search_starts=5, counterexamples=True)
    given = CheckOptions.from_keywords(margin=1e-6, stationary=False, prove=False, methods=["pbh"])
    assert given == CheckOptions(margin=1e-6, stationary=False, prove=False, methods=("pbh",))


def test_the_check_with_the_quick_preset_equals_the_check_with_the_quick_flag() -> None:
    S = examples.load("paper-2x2")
    flag = check_meta_learnability(S, quick=True, rng=0).to_dict(provenance=False)
    value = check_meta_learnability(S, options=CheckOptions.quick(), rng=0).to_dict(provenance=False)
    assert _without_times(value) == _without_times(flag)
    assert value["counterexample_search"] is None
    assert value["reasons"]["counterexample_search"] == "skipped (--quick)"
    # the same values without the preset: the same check, only the reason is named otherwise
    same = CheckOptions(search_starts=2, stationary_iterations=25, counterexamples=False)
    other = check_meta_learnability(S, options=same, rng=0).to_dict(provenance=False)
    assert other["reasons"].pop("counterexample_search") == "skipped (counterexamples=False)"
    value["reasons"].pop("counterexample_search")
    assert _without_times(other) == _without_times(value)


def test_options_and_option_keywords_are_not_both_given() -> None:
    S = examples.load("paper-1x1")
    with pytest.raises(TypeError, match="options= or the option keywords, not both"):
        check_meta_learnability(S, options=CheckOptions.quick(), quick=True)
    with pytest.raises(TypeError, match="not both"):
        check_meta_learnability(S, options=CheckOptions(), search_starts=3)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"methods": ("pbh", "nope")}, r"unknown method\(s\) \['nope'\]"),
        ({"methods": "pbh"}, "sequence of method names"),
        ({"search_starts": 0}, "search_starts must be >= 1"),
        ({"search_starts": 2.5}, "search_starts must be an integer"),
        ({"search_starts": True}, "search_starts must be an integer"),
        ({"margin": 1.0}, r"margin must be in \[0, 1\)"),
        ({"margin": float("nan")}, r"margin must be in \[0, 1\)"),
        ({"margin_effort": "most"}, "margin_effort must be one of"),
        ({"stationary_iterations": 0}, "stationary_iterations must be >= 1"),
        ({"stationary_iterations": 1.5}, "stationary_iterations must be an integer"),
        ({"time_limit": 0.0}, "time_limit must be > 0 seconds"),
        ({"time_limit": float("inf")}, "time_limit must be > 0 seconds and finite"),
        ({"time_limit": "10"}, "time_limit must be a number"),
        ({"prove": "yes"}, "prove must be True or False"),
        ({"preset": "fast"}, "preset must be one of"),
    ],
)
def test_options_are_validated_when_built(changes: dict[str, Any], message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        CheckOptions(**changes)
    with pytest.raises(ValidationError, match=message):
        CheckOptions.quick().replace(**changes)


def test_options_are_a_frozen_value() -> None:
    q = CheckOptions.quick(methods=["pbh", "search"])
    assert q.methods == ("pbh", "search") and hash(q) == hash(CheckOptions.quick(methods=("pbh", "search")))
    with pytest.raises(dataclasses.FrozenInstanceError):
        q.search_starts = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        ([], CheckOptions()),
        (["--quick"], CheckOptions.quick()),
        (
            ["--quick", "--search-starts", "3", "--methods", "pbh, search", "--no-proof",
             "--margin-effort", "full"],
            CheckOptions.quick(search_starts=3, methods=("pbh", "search"), prove=False, margin_effort="full"),
        ),
        (["--search-starts", "4"], CheckOptions(search_starts=4)),
        (["--time-limit", "30"], CheckOptions(time_limit=30.0)),
    ],
)
def test_the_cli_builds_the_options_from_argv(argv: list[str], expected: CheckOptions) -> None:
    args = build_parser().parse_args(["check", "paper-2x2", *argv])
    assert check_options(args) == expected


def test_a_zero_time_limit_is_a_usage_error() -> None:
    from lqr_meta_analysis.cli._common import UsageError

    args = build_parser().parse_args(["check", "paper-2x2", "--time-limit", "0"])
    with pytest.raises(UsageError, match="--time-limit: expected a number of seconds > 0"):
        check_options(args)
