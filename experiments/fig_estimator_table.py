"""Estimator table: every ZO meta-gradient estimator against the exact meta-gradient at equal
rollout budgets, at (d, k) = (2, 2) and (20, 10).

For each bundled set (``paper-2x2``, ``paper-20x10``; K = 0, the caption's eta = 1e-5 and
1e-7, r = 0.05, l = 50, rollout oracle) and each estimator of
:func:`lqr_meta_analysis.learning.estimators.estimate_meta_gradient` (options in ``ESTIMATORS``) the
script draws one estimate per seed at several budgets and records, against the exact
meta-gradient :func:`lqr_meta_analysis.maml.meta_gradient` (eq. (refinedgrad)):

* the cosine and the relative error ``||G_hat - G|| / ||G||`` (median and interquartile range
  over the seeds);
* the rollouts actually used (``est.rollouts``, all systems) and the wall time of the estimate.

Budgets are equal across estimators: a budget is named by the one-point (D, M) = (n, n) of the
paper's allocation, whose cost is ``n (n + 1)`` rollouts per system; every other estimator gets
the largest ``D = M`` (or the stated allocation) that fits it (two-point: ``2 D (2 M + 1)``,
baseline: ``(D + 1)(M + min(G, M)) + D + min(G, D)``). Rows with ``"alloc": "outer"`` spend the same budget on
many outer samples and few inner ones (with eta this small the inner estimate barely matters);
rows ``"M = 1, r cert."`` use M = 1 and the certified radius and inner step of
``safe_step_sizes`` at K = 0 (``lqr-meta check``'s recommendation: r = 0.0073, eta = 1.9e-9 at
(20, 10); r = 0.052, eta = 1.7e-5 at (2, 2)), scored against the exact meta-gradient at that
eta, for the estimators whose inner estimate is a difference (a one-point inner estimate with
M = 1 is pure noise). With the caption's eta = 1e-7 and r = 0.0073 the inner step
``eta ||g_hat||`` is as large as r and these rows fail (relative errors 3-5 with common noise,
1e8 without).
The last estimator is the one before it simulated in float32 (the accuracy of the float32
path against float64). Wall times were measured on a shared machine (the JSON records the load
average before and after).

Run: ``python experiments/fig_estimator_table.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "fig_estimator_table"

#: name -> estimate_meta_gradient options
ESTIMATORS: dict[str, dict[str, Any]] = {
    "one-point (paper)": {},
    "two-point": {"two_point": True},
    "baseline": {"baseline": True},
    "baseline + CRN(10)": {"baseline": True, "common_noise": 10},
    "baseline + CRN(10) + orthogonal": {"baseline": True, "common_noise": 10, "directions": "orthogonal"},
    "two-point + CRN(10) + orthogonal": {"two_point": True, "common_noise": 10, "directions": "orthogonal"},
    "antithetic + CRN(10)": {"directions": "antithetic", "common_noise": 10},
    "baseline + CRN(10) + orthogonal, float32": {
        "baseline": True,
        "common_noise": 10,
        "directions": "orthogonal",
        "precision": "float32",
    },
}

FULL = {
    "cases": [
        {
            "systems": "paper-2x2",
            "eta": 1e-5,
            "seeds": 10,
            "budgets": [30, 100, 300],
            "outer": [100],
            "outer1": [100],
        },
        {
            "systems": "paper-20x10",
            "eta": 1e-7,
            "seeds": 5,
            "budgets": [30, 100],
            "outer": [100],
            "outer1": [55, 100],
        },
    ],
    "outer_M": 10,
    "radius": 0.05,
    "horizon": 50,
}
QUICK = {
    "cases": [
        {"systems": "paper-1x1", "eta": 1e-5, "seeds": 2, "budgets": [6], "outer": [6], "outer1": [6]},
        {"systems": "paper-2x2", "eta": 1e-5, "seeds": 2, "budgets": [6], "outer": []},
    ],
    "outer_M": 2,
    "radius": 0.05,
    "horizon": 20,
}


def rollouts_per_system(opts: dict[str, Any], D: int, M: int) -> int:
    """Queries of one system's share of :func:`estimate_meta_gradient` (its docstring)."""
    if opts.get("two_point"):
        return 2 * D * (2 * M + 1)
    if opts.get("baseline"):
        G = max(int(opts.get("common_noise", 0)), 1)
        return (D + 1) * (M + min(G, M)) + D + min(G, D)
    return D * (M + 1)


def allocation(opts: dict[str, Any], budget: int, *, outer_M: int | None = None) -> tuple[int, int]:
    """The largest ``D = M`` (or, with ``outer_M``, the largest ``D`` at that ``M``) whose cost
    fits ``budget`` rollouts per system (at least 2 outer samples)."""
    if outer_M is not None:
        D = 2
        while rollouts_per_system(opts, D + 1, outer_M) <= budget:
            D += 1
        return D, outer_M
    n = 2
    while rollouts_per_system(opts, n + 1, n + 1) <= budget:
        n += 1
    return n, n


def certified_steps(case: dict[str, Any]) -> tuple[float, float]:
    """``(r, eta)`` of ``safe_step_sizes`` at K = 0 (``lqr-meta check``'s recommendation there)."""
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify import safe_step_sizes

    S = examples.load(case["systems"])
    rec = safe_step_sizes(S, np.zeros((S.k, S.d)), eta=case["eta"])
    return float(rec.r), float(rec.eta)


def rows_of(case: dict[str, Any], outer_M: int) -> list[dict[str, Any]]:
    rows = []
    for n in case["budgets"]:
        budget = n * (n + 1)
        for name, opts in ESTIMATORS.items():
            D, M = allocation(opts, budget)
            rows.append({"estimator": name, "budget_n": n, "alloc": "D = M", "D": D, "M": M})
    for n in case["outer"]:
        budget = n * (n + 1)
        for name, opts in ESTIMATORS.items():
            D, M = allocation(opts, budget, outer_M=outer_M)
            rows.append({"estimator": name, "budget_n": n, "alloc": "outer", "D": D, "M": M})
    if case.get("outer1"):
        r, eta = certified_steps(case)
        for n in case["outer1"]:
            budget = n * (n + 1)
            for name, opts in ESTIMATORS.items():
                if opts.get("two_point") or opts.get(
                    "baseline"
                ):  # a one-point inner estimate with M = 1 is noise
                    D, M = allocation(opts, budget, outer_M=1)
                    rows.append(
                        {
                            "estimator": name,
                            "budget_n": n,
                            "alloc": "M = 1, r cert.",
                            "D": D,
                            "M": M,
                            "radius": r,
                            "eta": eta,
                        }
                    )
    return rows


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """One estimate; its cosine and relative error against the exact meta-gradient."""
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.learning.estimators import estimate_meta_gradient
    from lqr_meta_analysis.maml import meta_gradient

    S = examples.load(config["systems"])
    K = np.zeros((S.k, S.d))
    G = meta_gradient(S, K, config["eta"])
    t0 = time.perf_counter()
    est = estimate_meta_gradient(
        S,
        K,
        eta=config["eta"],
        num_meta_samples=config["D"],
        num_inner_samples=config["M"],
        radius=config["radius"],
        horizon=config["horizon"],
        rng=rng,
        **ESTIMATORS[config["estimator"]],
    )
    seconds = time.perf_counter() - t0
    g = est.gradient
    return {
        "gradient": g.ravel(),
        "cosine": float(np.sum(g * G) / (np.linalg.norm(g) * np.linalg.norm(G))),
        "rel_error": float(np.linalg.norm(g - G) / np.linalg.norm(G)),
        "norm_ratio": float(np.linalg.norm(g) / np.linalg.norm(G)),
        "rollouts": est.rollouts,
        "diverged": est.diverged,
        "seconds": seconds,
    }


def summarize(results: list[dict[str, Any]]) -> dict[str, Any]:
    import numpy as np

    out: dict[str, Any] = {}
    for key in ("cosine", "rel_error", "norm_ratio", "seconds"):
        v = np.array([r[key] for r in results], dtype=float)
        q25, q50, q75 = np.percentile(v, [25, 50, 75])
        out[key] = {"median": q50, "q25": q25, "q75": q75}
    out["rollouts"] = int(results[0]["rollouts"])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.maml import meta_gradient
    from lqr_meta_analysis.sweep import run_sweep

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    load_before = os.getloadavg()
    tables = []
    for case in cfg["cases"]:
        base = {
            "systems": case["systems"],
            "eta": case["eta"],
            "radius": cfg["radius"],
            "horizon": cfg["horizon"],
        }
        configs = [{**base, **row} for row in rows_of(case, cfg["outer_M"])]  # a row's radius wins
        res = run_sweep(
            task, configs, seeds=case["seeds"], **C.sweep_kwargs(args, f"{NAME}-{case['systems']}")
        )
        S = examples.load(case["systems"])
        G = meta_gradient(S, np.zeros((S.k, S.d)), case["eta"])
        rows = [{**c, "runs": r, **summarize(r)} for c, r in res.by_config()]
        tables.append(
            {**case, "exact_meta_gradient": G.ravel(), "exact_norm": float(np.linalg.norm(G)), "rows": rows}
        )
    load_after = os.getloadavg()
    for t in tables:
        print(f"\n{t['systems']} (eta = {t['eta']:g}, ||G|| = {t['exact_norm']:.4g}, {t['seeds']} seeds)")
        print(
            f"{'estimator':36s} {'alloc':6s} {'D':>5s} {'M':>4s} {'rollouts':>9s} {'cos med [IQR]':>22s} "
            f"{'rel.err med [IQR]':>24s} {'s':>6s}"
        )
        for r in t["rows"]:
            c, e = r["cosine"], r["rel_error"]
            print(
                f"{r['estimator']:36s} {r['alloc']:14s} {r['D']:5d} {r['M']:4d} {r['rollouts']:9d} "
                f"{c['median']:7.3f} [{c['q25']:.3f}, {c['q75']:.3f}] {e['median']:8.3f} "
                f"[{e['q25']:.3f}, {e['q75']:.3f}] {r['seconds']['median']:6.2f}"
            )
    print(f"load average before {load_before}, after {load_after}")

    import matplotlib.pyplot as plt

    C.set_style()
    fig, axes = plt.subplots(
        2, len(tables), figsize=(6.2 * len(tables), 8), squeeze=False, constrained_layout=True
    )
    for j, t in enumerate(tables):
        for i, name in enumerate(ESTIMATORS):
            st = C.style(i)
            if i >= 6:  # C.style cycles 6 colours
                st["color"] = ("#8c564b", "#9467bd")[i - 6]
            for alloc, ls in (("D = M", "-"), ("outer", ":"), ("M = 1, r cert.", "--")):
                rs = [r for r in t["rows"] if r["estimator"] == name and r["alloc"] == alloc]
                if not rs:
                    continue
                x = np.array([r["rollouts"] for r in rs], dtype=float)
                for ax, key in ((axes[0, j], "rel_error"), (axes[1, j], "cosine")):
                    med = np.array([r[key]["median"] for r in rs])
                    lo = med - np.array([r[key]["q25"] for r in rs])
                    hi = np.array([r[key]["q75"] for r in rs]) - med
                    ax.errorbar(
                        x * (1 + 0.04 * (i - 3)),
                        med,
                        yerr=[lo, hi],
                        label=name if alloc == "D = M" else None,
                        capsize=2,
                        **{**st, "linestyle": ls},
                    )
        axes[0, j].set_title(f"{t['systems']} (eta = {t['eta']:g}, {t['seeds']} seeds)", fontsize=10)
        C.log_axis(axes[0, j], "y")
        for ax in axes[:, j]:
            C.log_axis(ax, "x")
            ax.set_xlabel("rollouts per estimate (all 5 systems)")
        axes[0, j].set_ylabel("relative error ||G_hat - G|| / ||G||")
        axes[1, j].set_ylabel("cosine(G_hat, G)")
        axes[1, j].axhline(1.0, color="0.6", linewidth=0.8)
    axes[0, 0].legend(loc="best", fontsize=7)
    fig.suptitle(
        "ZO meta-gradient estimators at equal rollout budgets vs the exact meta-gradient; median and "
        "interquartile range; solid: D = M, dotted: outer-heavy allocation (M = "
        f"{cfg['outer_M']}), dashed: M = 1 with the certified radius",
        fontsize=10,
    )
    C.save(
        fig,
        args,
        NAME,
        config={**cfg, "estimators": ESTIMATORS},
        seconds=timer.seconds,
        data={"tables": tables, "load_average_before": load_before, "load_average_after": load_after},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
