"""Benchmark: meta-gradient estimators from rollouts against exact MAML at equal budgets (issue 19).

For each set -- ``paper-20x10`` and three generated ``(20, 10)`` sets, ``paper-2x2`` and one
generated ``(2, 2)`` set, one generated ``(3, 2)`` set (``similar_systems(d, k, 5, spread=0.25)``
from ``SeedSequence(root_seed, spawn_key=(100 + size index, replicate))``, streams not used
while designing the estimators) -- at ``K = 0`` and ``lqr-meta check``'s certified radius and
recommended inner step (:func:`lqr_meta_analysis.certify.safe_step_sizes` at ``K = 0``), every
estimator of ``ESTIMATORS`` gets the same rollout budget per system (rollouts of length
``l = 50``, the ``rollout`` oracle) and is scored against the exact meta-gradient
:func:`lqr_meta_analysis.maml.meta_gradient` (eq. (refinedgrad)):

* relative error ``||G_hat - G|| / ||G||`` (median and quartiles over the seeds);
* wall time of one estimate (same process, one BLAS thread, in turn: the load average is
  recorded), and the speed-up over the paper's estimator at the same budget;
* ``sqrt(trace_variance) / ||G||``, the estimator's own variance estimate (relative);
* rollouts actually used (``est.rollouts``, all systems).

Estimators: the paper's Algorithm 2 (one-point, ``D = M``); the fast setting of
fig_estimator_table (baseline + common noise (10 paths) + orthogonal directions, ``M = 1``);
Algorithm 2 two-point with ``paired_inner`` (the two sides of an outer pair share their inner
directions and paths), ``M = 1``; the Hessian-free estimator
:func:`lqr_meta_analysis.learning.hessian_free.estimate_meta_gradient_hf` (baseline, orthogonal
frames, a noise path per frame; ``M = 2 dk`` directions for the inner gradient and each side of
the Hessian-vector product, the rest of the budget for ``D``); the same with
``stationary=True`` (the fast setting of issue 19: the late-window costs, which have no start
transient, with each noise path's centre cost as a control variate; ``M = dk``, one frame for
``g_i`` and for each side of the Hessian-vector product, whose terms are about 1 % of the
meta-gradient at check's eta, ``eta ||H|| <= 0.01``; the rest for ``D``, less the
counted ``ceil(sqrt(dk + 1) P)`` centre rollouts of the control mean; module docstring of
:mod:`lqr_meta_analysis.learning.hessian_free`); and the same as HF with the ``expected``
oracle (exact means of the rollout costs: no trajectory noise, only the finite-horizon bias of
``l = 50``, which no estimator of the full-horizon costs can remove).

Timing: one thread for BLAS *and* for the compiled rollout kernel (every estimator on one
core; the paper's noise generation keeps its own thread pool), the wall time and the process
CPU time of each estimate, in turn, with the load average recorded. ``--focus`` runs only the
(20, 10) sets at 3000 rollouts per system (no floor row) and writes
``bench_meta_estimators_20x10.{json,png}``.

The "rollouts needed" table gives, per estimator, the budget at which the median error reaches
``target_error`` (log-log interpolation between budgets; beyond the largest, extrapolated by
the ``1/sqrt(budget)`` law and marked ``~``).

Measured before the HF estimator's shared frames and the stationary row (seed 0, 8 seeds at (20,
10), 10 at (2, 2) and (3, 2), 3000 rollouts per system, load 3-7 on 2 cores, 11 min): median
relative error at (20, 10), paper-20x10 / gen-0 / gen-1 / gen-2: paper 72 / 72 / 70 / 62; fast
0.39 / 0.38 / 0.39 / 0.32; paired two-point 0.45 / 0.45 / 0.42 / 0.43; HF 0.23 / 0.38 / 0.26 /
0.23 (the ``l = 50`` floor, expected oracle: 0.17 / 0.18 / 0.21 / 0.17). At 10000 rollouts per
system: fast 0.28 / 0.25 / 0.28 / 0.22, HF 0.23 / 0.27 / 0.16 / 0.21. At (2, 2) and (3, 2): HF
0.08 / 0.11 / 0.13, fast 0.23 / 0.33 / 0.12. Wall times at equal budgets are within a factor 3
of each other (rollouts dominate); the paper's estimator needs about 1e5 times the rollouts for
the same error.

Measured after (the same command, seed 0, one thread, load 0.6-4.4 on 2 cores, 10 min), at
3000 rollouts per system, paper-20x10 / gen-0 / gen-1 / gen-2: median relative error HF 0.22 /
0.38 / 0.26 / 0.22 (as before: the noise paths are the same draws, and their spread is the
error), HF stationary 0.21 / 0.10 / 0.13 / 0.15 (<= 0.3 on all four; 0.07 / 0.05 / 0.07 / 0.07
at 10000, where HF stays at 0.16-0.27; 0.5-0.8 at 1000, where D has 1-2 paths and no
control); CPU time per estimate: paper 0.39-0.46 s, HF stationary 0.20-0.21 s (1.9 / 2.1 /
1.9 / 2.3 times faster; wall time 1.8 / 1.4 / 3.3 / 1.8 times). The rollout kernel is the same
for all (about 0.14 s of the 0.2 s; the paper's estimator adds 0.26 s of noise generation and
direction sampling), so at equal rollouts the speed-up is bounded by about 2.5 on one core. At
(2, 2) and (3, 2): HF stationary 0.17 / 0.08 / 0.14, HF 0.11 / 0.12 / 0.13.

Measured after the stationary part queries its directions grouped by gain (its ``D``
directions take ``2 dk`` distinct gains; the kernel sets a gain up once for consecutive
rollouts) and the kernel sums four columns per pass (same numbers for every seed: the
committed ``paper_figs/bench_meta_estimators.json`` rows reproduce bit for bit), ``--focus``
(seed 0, one thread, load 8.3-8.8 on 2 cores, 2.5 min), paper-20x10 / gen-0 / gen-1 / gen-2:
CPU time per estimate paper 0.36-0.38 s, HF stationary 0.14-0.15 s (2.6 / 2.4 / 2.7 / 2.7
times faster; wall time 3.2 / 2.5 / 3.3 / 2.6 times), HF 0.15-0.17 s; median relative error
of HF stationary 0.13 / 0.20 / 0.14 / 0.11 (``--focus`` draws other seeds than the full run).

Run: ``OPENBLAS_NUM_THREADS=1 python experiments/bench_meta_estimators.py [--quick | --focus]
[--seed 0] [--out paper_figs]``. Writes ``<out>/bench_meta_estimators.{json,png}`` (``--focus``:
``bench_meta_estimators_20x10``).
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402
from experiments.fig_estimator_table import rollouts_per_system  # noqa: E402

NAME = "bench_meta_estimators"
PAPER = "paper (one-point, D = M)"
FAST = "fast (baseline + CRN(10) + orthogonal, M = 1)"
PAIRED = "two-point + CRN(10) + orthogonal + paired inner, M = 1"
HF = "HF (baseline, orthogonal, a path per frame)"
HF_STATIONARY = "HF stationary (late window + path control variate, M = dk)"
HF_EXPECTED = "HF, expected oracle (no trajectory noise)"

#: name -> (method, EstimatorOptions fields); Algorithm 2 rows with M = 1 say so in "M"
ESTIMATORS: dict[str, dict[str, Any]] = {
    PAPER: {"method": "alg2", "options": {}},
    FAST: {
        "method": "alg2",
        "M": 1,
        "options": {"variant": "baseline_subtracted", "common_noise": 10, "directions": "orthogonal"},
    },
    PAIRED: {
        "method": "alg2",
        "M": 1,
        "options": {
            "variant": "two_point",
            "common_noise": 10,
            "directions": "orthogonal",
            "paired_inner": True,
        },
    },
    HF: {"method": "hf", "options": {}},
    # the fast setting: one frame for g_i and each side of the HVP, the rest for D (module docstring)
    HF_STATIONARY: {"method": "hf", "M": "frame", "stationary": True, "options": {}},
    # a reference, at the largest budget only: what is left without trajectory noise
    HF_EXPECTED: {"method": "hf", "options": {"oracle": "expected"}, "floor": True},
}

FULL: dict[str, Any] = {
    "sets": [
        {"name": "paper-20x10", "seeds": 8, "budgets": [1000, 3000, 10000]},
        *(
            {"generate": [20, 10], "replicate": i, "seeds": 8, "budgets": [1000, 3000, 10000]}
            for i in range(3)
        ),
        {"name": "paper-2x2", "seeds": 10, "budgets": [300, 3000]},
        {"generate": [2, 2], "replicate": 0, "seeds": 10, "budgets": [300, 3000]},
        {"generate": [3, 2], "replicate": 0, "seeds": 10, "budgets": [300, 3000]},
    ],
    "sizes": [[2, 2], [3, 2], [20, 10]],
    "n_systems": 5,
    "spread": 0.25,
    "horizon": 50,
    "target_error": 0.3,
    "headline_budget": {"20x10": 3000, "2x2": 3000, "3x2": 3000},
}
#: ``--focus``: the (20, 10) done-when of issue 19 only (the headline budget, no floor row)
FOCUS: dict[str, Any] = {
    **FULL,
    "sets": [
        {"name": "paper-20x10", "seeds": 8, "budgets": [3000]},
        *({"generate": [20, 10], "replicate": i, "seeds": 8, "budgets": [3000]} for i in range(3)),
    ],
    "floor": False,
}
QUICK: dict[str, Any] = {
    **FULL,
    "sets": [
        {"name": "paper-2x2", "seeds": 2, "budgets": [300, 1000]},
        {"generate": [3, 2], "replicate": 0, "seeds": 2, "budgets": [300]},
    ],
    "horizon": 20,
}


def load_set(spec: dict[str, Any], cfg: dict[str, Any], root_seed: int) -> tuple[str, Any]:
    """The set of ``spec``: a bundled example, or a generated one from its own stream."""
    import numpy as np

    from lqr_meta_analysis import examples, generate

    if "name" in spec:
        return spec["name"], examples.load(spec["name"])
    d, k = spec["generate"]
    size = cfg["sizes"].index([d, k])
    ss = np.random.SeedSequence(root_seed, spawn_key=(100 + size, spec["replicate"]))
    name = f"gen{d}x{k}-{spec['replicate']}"
    S = generate.similar_systems(
        d, k, cfg["n_systems"], spread=cfg["spread"], rng=np.random.default_rng(ss), name=name
    )
    return name, S


def allocation(entry: dict[str, Any], budget: int, dk: int) -> tuple[int, int]:
    """``(D, M)`` of an estimator within ``budget`` rollouts per system (D as large as fits)."""
    from lqr_meta_analysis.learning.hessian_free import HF_DEFAULTS, hf_rollouts_per_task
    from lqr_meta_analysis.learning.options import EstimatorOptions

    if entry["method"] == "hf":
        fields = {**HF_DEFAULTS, **entry["options"]}
        if entry.get("M") == "frame":
            M = dk
        else:
            M = next((m for m in (2 * dk, dk, max(1, dk // 2)) if 6 * m <= budget), 1)
        stationary = bool(entry.get("stationary"))

        def cost(D: int) -> int:
            return hf_rollouts_per_task(
                EstimatorOptions(num_meta_samples=D, num_inner_samples=M, **fields),
                1,
                dk,
                stationary=stationary,
            )
    else:
        o = entry["options"]
        keys = {
            "two_point": o.get("variant") == "two_point",
            "baseline": o.get("variant") == "baseline_subtracted",
            "common_noise": o.get("common_noise", 0),
        }
        if "M" not in entry:  # the paper's allocation D = M
            n = 1
            while rollouts_per_system(keys, n + 1, n + 1) <= budget:
                n += 1
            return n, n
        M = entry["M"]

        def cost(D: int) -> int:
            return rollouts_per_system(keys, D, M)

    D = 1
    while cost(2 * D) <= budget:
        D *= 2
    step = D // 2
    while step:
        if cost(D + step) <= budget:
            D += step
        step //= 2
    return D, M


def estimate(
    entry: dict[str, Any], S: Any, K: Any, *, eta: float, r: float, D: int, M: int, horizon: int, rng: Any
):
    """One estimate with the options of ``entry`` (the package's estimators)."""
    from lqr_meta_analysis.learning.estimators import estimate_meta_gradient
    from lqr_meta_analysis.learning.hessian_free import HF_DEFAULTS, estimate_meta_gradient_hf
    from lqr_meta_analysis.learning.options import EstimatorOptions

    fields = {**(HF_DEFAULTS if entry["method"] == "hf" else {}), **entry["options"]}
    opts = EstimatorOptions(num_meta_samples=D, num_inner_samples=M, radius=r, horizon=horizon, **fields)
    if entry["method"] == "hf":
        return estimate_meta_gradient_hf(
            S, K, eta=eta, options=opts, rng=rng, stationary=bool(entry.get("stationary"))
        )
    return estimate_meta_gradient(S, K, eta=eta, options=opts, rng=rng)


def needed(budgets: list[int], errors: list[float], target: float) -> tuple[float, bool]:
    """The budget at which the median error reaches ``target``: log-log interpolation, the
    smallest budget if already below there, or the ``1/sqrt`` extrapolation from the largest
    budget (second value True)."""
    points = list(zip(budgets, errors, strict=True))
    for (b0, e0), (b1, e1) in zip(points, points[1:], strict=False):
        if e0 > target >= e1:
            t = math.log(e0 / target) / math.log(e0 / e1)
            return b0 * (b1 / b0) ** t, False
    if errors[0] <= target:
        return float(budgets[0]), False
    return budgets[-1] * (errors[-1] / target) ** 2, True


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np
    from threadpoolctl import threadpool_limits

    from lqr_meta_analysis import lqr, maml
    from lqr_meta_analysis.certify import safe_step_sizes

    argv = list(sys.argv[1:] if argv is None else argv)
    focus = "--focus" in argv
    if focus:
        argv.remove("--focus")
    args, timer, cfg = C.start(__doc__, argv, __file__, FOCUS if focus else FULL, QUICK)
    if focus:
        args.command += " --focus"
    load_before = os.getloadavg()
    sets = []
    with threadpool_limits(1), _one_numba_thread():
        for si, spec in enumerate(cfg["sets"]):
            name, S = load_set(spec, cfg, args.seed)
            K = np.zeros((S.k, S.d))
            rec = safe_step_sizes(S, K)
            r, eta = float(rec.r), float(rec.eta)
            G = maml.meta_gradient(S, K, eta)
            nG = float(np.linalg.norm(G))
            eta_H = eta * max(lqr.hessian_norm(s, K) for s in S)
            rows = []
            for ei, (est_name, entry) in enumerate(ESTIMATORS.items()):
                for bi, budget in enumerate(spec["budgets"]):
                    if entry.get("floor") and (budget != max(spec["budgets"]) or not cfg.get("floor", True)):
                        continue
                    D, M = allocation(entry, budget, S.k * S.d)
                    runs = []
                    for seed in range(spec["seeds"]):
                        rng = np.random.default_rng(
                            np.random.SeedSequence(args.seed, spawn_key=(si, ei, bi, seed))
                        )
                        t0, c0 = time.perf_counter(), time.process_time()
                        est = estimate(entry, S, K, eta=eta, r=r, D=D, M=M, horizon=cfg["horizon"], rng=rng)
                        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
                        g = est.gradient
                        runs.append(
                            {
                                "rel_error": float(np.linalg.norm(g - G) / nG),
                                "cosine": float(np.sum(g * G) / (np.linalg.norm(g) * nG)),
                                "rel_std_estimate": float(np.sqrt(est.trace_variance) / nG),
                                "seconds": seconds,
                                "cpu_seconds": cpu,
                                "rollouts": int(est.rollouts),
                                "diverged": int(est.diverged),
                            }
                        )
                    stats = {
                        key: dict(
                            zip(
                                ("q25", "median", "q75"),
                                np.nanpercentile([x[key] for x in runs], [25, 50, 75]),
                                strict=True,
                            )
                        )
                        if np.isfinite([x[key] for x in runs]).any()
                        else {"q25": None, "median": None, "q75": None}
                        for key in ("rel_error", "cosine", "rel_std_estimate", "seconds", "cpu_seconds")
                    }
                    assert len({x["rollouts"] for x in runs}) == 1, "the budget is deterministic"
                    rows.append(
                        {
                            "estimator": est_name,
                            "budget": budget,
                            "D": D,
                            "M": M,
                            "rollouts": runs[0]["rollouts"],
                            **stats,
                            "runs": runs,
                        }
                    )
                    print(
                        f"{name:14s} {est_name:55s} B={budget:6d} D={D:5d} M={M:4d} "
                        f"err {stats['rel_error']['median']:.3g} t {stats['seconds']['median']:.2f}s "
                        f"cpu {stats['cpu_seconds']['median']:.2f}s",
                        flush=True,
                    )
            sets.append(
                {
                    "set": name,
                    "d": S.d,
                    "k": S.k,
                    "n_systems": len(S),
                    "seeds": spec["seeds"],
                    "radius": r,
                    "eta": eta,
                    "eta_times_max_hessian_norm": eta_H,
                    "exact_norm": nG,
                    "first_order_rel_diff": float(
                        np.linalg.norm(maml.meta_gradient(S, K, eta, first_order=True) - G) / nG
                    ),
                    "rows": rows,
                }
            )
    load_after = os.getloadavg()
    headline, needs = summarize(sets, cfg)
    print_tables(sets, headline, needs, cfg)
    print(f"load average before {load_before}, after {load_after}")
    fig = plot(sets, cfg)
    C.save(
        fig,
        args,
        NAME + ("_20x10" if focus else ""),
        config={**cfg, "estimators": ESTIMATORS, "blas_threads": 1, "numba_threads": 1, "focus": focus},
        seconds=timer.seconds,
        data={
            "sets": sets,
            "headline": headline,
            "rollouts_needed": needs,
            "load_average_before": load_before,
            "load_average_after": load_after,
        },
    )
    return 0


@contextmanager
def _one_numba_thread() -> Iterator[None]:
    """The compiled rollout kernel on one thread (as BLAS): every estimator on one core."""
    from lqr_meta_analysis.tasks._lqr_kernels import HAVE_NUMBA

    if not HAVE_NUMBA:
        yield
        return
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def summarize(
    sets: list[dict[str, Any]], cfg: dict[str, Any]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The headline rows (each estimator at the headline budget: error, time, speed-up over the
    paper's estimator in the same run, the targets) and the rollouts-needed rows."""
    headline, needs = [], []
    for s in sets:
        size = f"{s['d']}x{s['k']}"
        budgets = sorted({r["budget"] for r in s["rows"]})
        b = min(budgets, key=lambda x: abs(x - cfg["headline_budget"].get(size, x)))
        at = {r["estimator"]: r for r in s["rows"] if r["budget"] == b}
        t_paper = at[PAPER]["seconds"]["median"]
        c_paper = at[PAPER]["cpu_seconds"]["median"]
        for name, r in at.items():
            err, sec = r["rel_error"]["median"], r["seconds"]["median"]
            cpu = r["cpu_seconds"]["median"]
            headline.append(
                {
                    "set": s["set"],
                    "estimator": name,
                    "budget": b,
                    "rollouts": r["rollouts"],
                    "rel_error": err,
                    "rel_std_estimate": r["rel_std_estimate"]["median"],
                    "seconds": sec,
                    "cpu_seconds": cpu,
                    "speedup_vs_paper": t_paper / sec,
                    "cpu_speedup_vs_paper": c_paper / cpu,
                    "meets_error_target": err <= cfg["target_error"],
                    "meets_speed_target": t_paper / sec >= 2.0,
                    "meets_cpu_speed_target": c_paper / cpu >= 2.0,
                }
            )
        for name in (n for n, e in ESTIMATORS.items() if not e.get("floor")):
            rs = sorted((r for r in s["rows"] if r["estimator"] == name), key=lambda r: r["budget"])
            value, extrapolated = needed(
                [r["budget"] for r in rs], [r["rel_error"]["median"] for r in rs], cfg["target_error"]
            )
            needs.append(
                {
                    "set": s["set"],
                    "estimator": name,
                    "target_error": cfg["target_error"],
                    "rollouts_per_system": value,
                    "extrapolated": extrapolated,
                    "curve": [[r["budget"], r["rel_error"]["median"]] for r in rs],
                }
            )
    return headline, needs


def print_tables(
    sets: list[dict[str, Any]],
    headline: list[dict[str, Any]],
    needs: list[dict[str, Any]],
    cfg: dict[str, Any],
) -> None:
    for s in sets:
        print(
            f"\n{s['set']} ({s['d']}x{s['k']}, {s['n_systems']} systems, {s['seeds']} seeds): "
            f"r = {s['radius']:.3g}, "
            f"eta = {s['eta']:.3g} (eta max||H|| = {s['eta_times_max_hessian_norm']:.3f}, "
            f"first-order differs by {s['first_order_rel_diff']:.3f}), ||G|| = {s['exact_norm']:.4g}"
        )
        print(
            f"  {'estimator':60s} {'budget':>7s} {'rel.err':>8s} {'est.std':>8s} {'s':>6s} {'x paper':>8s} "
            f"{'cpu s':>6s} {'x paper':>8s}"
        )
        for h in (h for h in headline if h["set"] == s["set"]):
            std = "nan" if h["rel_std_estimate"] is None else f"{h['rel_std_estimate']:.3f}"
            print(
                f"  {h['estimator']:60s} {h['budget']:7d} {h['rel_error']:8.3f} {std:>8s} "
                f"{h['seconds']:6.2f} {h['speedup_vs_paper']:8.1f} {h['cpu_seconds']:6.2f} "
                f"{h['cpu_speedup_vs_paper']:8.1f}"
            )
    print(
        f"\nrollouts per system for median relative error <= {cfg['target_error']} "
        "(~: extrapolated, 1/sqrt law)"
    )
    for n in needs:
        mark = "~" if n["extrapolated"] else " "
        print(f"  {n['set']:14s} {n['estimator']:55s} {mark}{n['rollouts_per_system']:12.4g}")


def plot(sets: list[dict[str, Any]], cfg: dict[str, Any]) -> Any:
    import matplotlib.pyplot as plt
    import numpy as np

    C.set_style()
    fig, axes = plt.subplots(
        1, len(sets), figsize=(4.2 * len(sets), 3.8), squeeze=False, constrained_layout=True
    )
    for ax, s in zip(axes[0], sets, strict=True):
        for i, name in enumerate(ESTIMATORS):
            rs = sorted((r for r in s["rows"] if r["estimator"] == name), key=lambda r: r["budget"])
            x = np.array([r["rollouts"] for r in rs], dtype=float)
            med = np.array([r["rel_error"]["median"] for r in rs])
            lo = med - np.array([r["rel_error"]["q25"] for r in rs])
            hi = np.array([r["rel_error"]["q75"] for r in rs]) - med
            ax.errorbar(x * (1 + 0.03 * (i - 2)), med, yerr=[lo, hi], label=name, capsize=2, **C.style(i))
        ax.axhline(cfg["target_error"], color="0.5", linewidth=0.8, linestyle=":")
        ax.set_title(f"{s['set']} (eta = {s['eta']:.2g}, r = {s['radius']:.2g})", fontsize=9)
        ax.set_xlabel("rollouts per estimate (all systems)")
        C.log_axis(ax, "y")
        C.log_axis(ax, "x")
    axes[0, 0].set_ylabel("||G_hat - G|| / ||G|| (median, IQR)")
    axes[0, 0].legend(loc="best", fontsize=6)
    fig.suptitle(
        "Meta-gradient estimators vs exact MAML at check's r and eta, K = 0, equal budgets", fontsize=10
    )
    return fig


if __name__ == "__main__":
    raise SystemExit(main())
