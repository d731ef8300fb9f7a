"""Budgets in work, not seconds (issue 20): the same input and options give the same check JSON
(minus timings and provenance) however fast the clock runs; a wall-clock cap only with
``time_limit`` (``--time-limit``), and then the JSON says which stage it stopped.

The clock is injected by replacing ``time.perf_counter``, which every budget of the package
reads (``time.perf_counter()`` at call time): a clock 100 times fast is a machine 100 times
slower (every 1 s budget of version 0.2 ran out after 10 ms), a clock that jumps 1000 s per
reading one on which every time limit is already used up.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np
import pytest

from lqr_meta_analysis import examples
from lqr_meta_analysis.certify import certify_common_stabilizer, check_stationary_point
from lqr_meta_analysis.certify._search import search_common_stabilizer
from lqr_meta_analysis.certify.meta_learnability import CheckOptions, check_meta_learnability
from lqr_meta_analysis.generate import similar_systems

#: How much faster than real time the injected clock runs.
FAST = 100.0
#: Seconds the stepping clock advances per reading (beyond any time limit of the tests).
STEP = 1000.0
#: Evaluations a search may overrun its cap by: the line search under way (at most 40 trials).
LINE_SEARCH_TRIALS = 40


def _fast_clock(monkeypatch: pytest.MonkeyPatch, factor: float = FAST) -> None:
    real = time.perf_counter
    t0 = real()
    monkeypatch.setattr(time, "perf_counter", lambda: t0 + factor * (real() - t0))


def _stepping_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    # from the real reading on: a start time taken before the patch is still in the past
    ticks = itertools.count(time.perf_counter(), step=STEP)
    monkeypatch.setattr(time, "perf_counter", lambda: float(next(ticks)))


def _without_times(doc: Any) -> Any:
    """The check JSON minus what may differ between runs: timings and seconds (provenance is
    left out by ``to_dict(provenance=False)``)."""
    if isinstance(doc, dict):
        return {k: _without_times(v) for k, v in doc.items() if k not in ("seconds", "timings")}
    if isinstance(doc, list):
        return [_without_times(x) for x in doc]
    return doc


def _check(S, monkeypatch: pytest.MonkeyPatch | None = None, **options: Any) -> dict:
    """The check's JSON; the counterexample search (fixed work, seeded) is left out for speed."""
    if monkeypatch is not None:
        _fast_clock(monkeypatch)
    options = {"counterexamples": False, **options}
    return check_meta_learnability(S, rng=0, options=CheckOptions(**options)).to_dict(provenance=False)


@pytest.mark.parametrize(
    ("S", "stationary_stop"),
    [
        (examples.load("paper-2x2"), "converged"),
        # stationary descent stopped by its iteration budget (by the 1 s budget in version 0.2)
        (similar_systems(2, 1, 5, rng=0), "iterations"),
    ],
    ids=["paper-2x2", "generated-2x1"],
)
def test_the_check_json_is_the_same_under_a_100x_fast_clock(
    S, stationary_stop: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    quiet = _check(S)
    busy = _check(S, monkeypatch)
    assert _without_times(busy) == _without_times(quiet)
    assert quiet["limits"]["stationary_point"] == stationary_stop
    assert quiet["limits"]["stabilizer"] == "done" and quiet["limits"]["proof"] == "done"
    assert quiet["proof"]["verdict"] == "proved"


def test_a_time_limit_stops_the_stages_and_the_json_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    """With every time limit used up at once the exact proof and the descent stop (the verdict
    stays, floating point only); without a limit the same clock changes nothing."""
    S = examples.load("paper-2x2")
    _stepping_clock(monkeypatch)
    same = _check(S)
    assert same["limits"] == {"stabilizer": "done", "proof": "done", "stationary_point": "converged"}
    assert same["proof"]["verdict"] == "proved" and same["stationary_point"]["status"] == "certified"
    capped = _check(S, time_limit=1.0)
    assert capped["limits"] == {"stabilizer": "done", "proof": "time_limit", "stationary_point": "time_limit"}
    assert capped["verdict"] == "certified"
    proof, sp = capped["proof"], capped["stationary_point"]
    assert proof["verdict"] == "certified" and "time budget of 1 s used up" in proof["reason"]
    assert sp["status"] == "inconclusive" and sp["iterations"] == 0
    assert "time limit 1 s used up" in sp["message"]


def test_a_time_limit_stops_the_stabilizer_search_and_the_json_says_so(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    S = examples.load("boeing747-family")  # K = 0 does not stabilize it: the search decides
    _stepping_clock(monkeypatch)
    capped = _check(S, methods=("search",), time_limit=1.0, stationary=False, counterexamples=False)
    runs = next(m for m in capped["methods"] if m["method"] == "search")["evidence"]["runs"]
    assert runs[0]["stopped"] == "time_limit" and runs[0]["iterations"] == 1
    assert capped["limits"]["stabilizer"] == "time_limit"
    assert "stationary_point" not in capped["limits"]


def test_the_stationary_descent_on_paper_20x10_is_the_same_under_a_fast_clock(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The set of issue 20 whose check gave ||grad L|| 3.01 on a quiet machine and 31.1 beside
    four busy processes: with the check's iteration budget the descent stops at the same
    iterate whatever the clock, and the early stop is the stated projection."""
    from lqr_meta_analysis.certify.stationary import EARLY_FACTOR, EARLY_FRACTION, projected_work

    S = examples.load("paper-20x10")
    K = certify_common_stabilizer(S, rng=0, prove=False).K
    budget = CheckOptions().stationary_iterations
    quiet = check_stationary_point(S, K, 1e-5, max_iter=budget)
    _fast_clock(monkeypatch)
    busy = check_stationary_point(S, K, 1e-5, max_iter=budget)
    assert busy.iterations == quiet.iterations and np.array_equal(busy.K, quiet.K)
    assert quiet.stopped_by == "iterations" and quiet.status == "inconclusive"
    # the projection from the descent's own history: past EARLY_FRACTION of the budget, the
    # work to tol at the rate so far is more than EARLY_FACTOR x the iterations left
    g = [h["grad_norm"] for h in quiet.history]
    it = quiet.iterations
    assert it > EARLY_FRACTION * budget
    assert projected_work(g[0], min(g), quiet.tol, it) > EARLY_FACTOR * (budget - it)
    prev = projected_work(g[0], min(g[:-1]), quiet.tol, it - 1)
    assert it - 1 <= EARLY_FRACTION * budget or prev <= EARLY_FACTOR * (budget - it + 1)


def test_a_search_stops_at_its_cap_on_evaluations_the_same_way_twice() -> None:
    S = similar_systems(4, 2, 5, rng=1, spread=1.0)
    cap = 300
    runs = [search_common_stabilizer(S, n_starts=20, rng=0, max_evaluations=cap) for _ in range(2)]
    a, b = runs
    assert a.stopped_by == "evaluations" and cap <= a.evaluations <= cap + LINE_SEARCH_TRIALS
    assert len(a.runs) < 20  # the cap, not the starts, ended it
    assert a.runs == b.runs and np.array_equal(a.K, b.K) and a.evaluations == b.evaluations
    full = search_common_stabilizer(S, n_starts=3, rng=0)
    assert full.stopped_by == "starts" and all(r.stopped != "evaluations" for r in full.runs)
