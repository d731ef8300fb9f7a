"""Fig. 1 of the paper: learning curves of the average cost difference ratio of Algorithm 3.

For (d, k) = (1, 1), (2, 2), (20, 10) on the bundled sets ``paper-1x1``, ``paper-2x2``,
``paper-20x10`` (the Section VI recipe, |S| = 5) the script runs
:func:`lqr_meta_analysis.learning.trainer.train` with ``method="zo"`` (Algorithm 3 with the one-point
Algorithm 2 estimate) and the caption's hyperparameters: alpha = 1e-3, eta = 1e-5
(alpha = 1e-5, eta = 1e-7 for (20, 10)), D = M = 100, r = 0.05, l = 50, starting at K = 0
(every paper set is open-loop stable). Several training seeds per set; the plot shows the median
and the interquartile band of

.. math:: \\frac{\\sum_i J_i(K_n) - J_i(K_i^*)}{\\sum_i J_i(K_i^*)}

(``history[n]["cost_ratio"]``, exact, recorded by the trainer; never used by the iterates) on a
log scale; at iteration ``n`` they are over the runs still going (a run the trainer stopped
because the next step destabilizes is marked x). The dashed horizontal line is the same ratio
at the stationary point of the exact meta-objective
(``certify.stationary.check_stationary_point`` from K = 0, 60 s budget): the floor a single
meta-gain can reach, which is not 0 for heterogeneous systems.

The paper does not give its iteration counts; the ones used are in ``FULL`` below (chosen to fit
the time budget; the per-iteration wall time is recorded in the JSON).

Beside Algorithm 3 as printed, each panel shows the update of the authors' public code
(``method="authors"``, :func:`lqr_meta_analysis.learning.authors.estimate_authors_direction`: two
sampled systems, inner ZO gradients clipped to norm 10, step along ``(2/|S|)(1/D)`` x the last
outer sample's inner gradient) with the caption's hyperparameters; at (20, 10) also without
the clip, and at (2, 2) with the code's default ``--d 3`` outer samples. The grey line in the
(1, 1) and (2, 2) panels is the authors' own logged ratio (``legacy/maml-logs/<d>-<k>/natural is
False smoothing parameter 0.05 lr 0.001 and 0.001/run*/summary.pkl``, every 5 epochs, on their
own systems; read without unpickling into ``experiments/data/authors_logs.json``).

Run: ``python experiments/fig1_learning_curves.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "fig1_learning_curves"

#: (set, alpha, eta, iterations): the caption's step sizes; iteration counts are ours.
FULL = {
    "cases": [
        ["paper-20x10", 1e-5, 1e-7, 25],
        ["paper-1x1", 1e-3, 1e-5, 300],
        ["paper-2x2", 1e-3, 1e-5, 300],
        ["paper-20x10", 1e-6, 1e-7, 100],  # not in the paper: a 10x smaller meta step at (20, 10)
        ["paper-1x1", 1e-3, 1e-5, 300, {"method": "authors"}],
        ["paper-2x2", 1e-3, 1e-5, 300, {"method": "authors"}],
        ["paper-2x2", 1e-3, 1e-5, 300, {"method": "authors", "num_meta_samples": 3}],
        ["paper-20x10", 1e-5, 1e-7, 300, {"method": "authors"}],
        ["paper-20x10", 1e-5, 1e-7, 300, {"method": "authors", "clip": 0.0}],
    ],
    "seeds": 5,
    "num_meta_samples": 100,
    "num_inner_samples": 100,
    "radius": 0.05,
    "horizon": 50,
}
QUICK = {
    "cases": [
        ["paper-20x10", 1e-5, 1e-7, 2],
        ["paper-1x1", 1e-3, 1e-5, 4],
        ["paper-2x2", 1e-3, 1e-5, 4],
        ["paper-2x2", 1e-3, 1e-5, 4, {"method": "authors"}],
    ],
    "seeds": 2,
    "num_meta_samples": 6,
    "num_inner_samples": 6,
    "radius": 0.05,
    "horizon": 20,
}
ORDER = ("paper-1x1", "paper-2x2", "paper-20x10")
#: The caption's (set, alpha, eta).
PAPER_CASES = (("paper-1x1", 1e-3, 1e-5), ("paper-2x2", 1e-3, 1e-5), ("paper-20x10", 1e-5, 1e-7))
LABEL = {"paper-1x1": "(d, k) = (1, 1)", "paper-2x2": "(d, k) = (2, 2)", "paper-20x10": "(d, k) = (20, 10)"}


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """One training run; the trainer's seed is drawn from the task's stream."""
    cfg, res = C.train_run(config, rng, method=config.get("method", "zo"))
    h = res.history
    return {
        "train_seed": cfg.seed,
        "cost_ratio": C.learning_curve(h, res.final),
        "max_rho": [row["max_rho"] for row in h if row["step_size"] > 0] + [res.final["max_rho"]],
        "seconds_per_iteration": [row["seconds"] for row in h],
        "rollouts_per_iteration": [row["rollouts"] for row in h],
        "backtracks": sum(row["backtracks"] for row in h),
        "K_final": res.K,
        "stop_reason": res.stop_reason,
        "message": res.message,
        "iterations": res.iterations,
    }


def curve_key(c: dict[str, Any]) -> str:
    """``"<set> alpha=<a>"`` for Algorithm 3, with the method and its overrides otherwise."""
    key = f"{c['systems']} alpha={c['alpha']:g}"
    if c.get("method", "zo") != "zo":
        key += f" {c['method']}"
        if "clip" in c:
            key += f" clip={c['clip']:g}"
        if c["num_meta_samples"] != FULL["num_meta_samples"]:
            key += f" D={c['num_meta_samples']}"
    return key


def curve_label(c: dict[str, Any], caption: bool) -> str:
    if c.get("method", "zo") == "zo":
        return f"Algorithm 3, alpha = {c['alpha']:g} ({'caption' if caption else 'extra, not in the paper'})"
    clip = c.get("clip", 10.0)
    return (
        f"authors' code, alpha = {c['alpha']:g}, "
        + (f"clip {clip:g}" if clip else "no clip")
        + f", D = {c['num_meta_samples']}"
    )


def authors_logs() -> dict[str, Any]:
    """The authors' logged ratios (experiments/data/authors_logs.json)."""
    import json

    return json.loads((Path(__file__).resolve().parent / "data" / "authors_logs.json").read_text())


def reference_floor(name: str, cases: list[list[Any]], *, quick: bool) -> dict[str, Any]:
    """The ratio a one-fits-all gain can reach: at the stationary point of the exact meta-objective
    found by :func:`lqr_meta_analysis.certify.stationary.check_stationary_point` from K = 0."""
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify.stationary import check_stationary_point
    from lqr_meta_analysis.maml import average_cost_ratio

    eta = next(c[2] for c in cases if c[0] == name)  # every case of one set has the caption's eta
    S = examples.load(name)
    res = check_stationary_point(S, np.zeros((S.k, S.d)), eta, time_budget=2.0 if quick else 60.0)
    ratio = average_cost_ratio(S, res.K) if res.K is not None else None
    return {
        "status": res.status,
        "message": res.message,
        "grad_norm": res.grad_norm,
        "cost_ratio": ratio,
        "K": res.K,
    }


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np

    from lqr_meta_analysis.sweep import run_sweep

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    common = {k: cfg[k] for k in C.ZO_KEYS}
    configs = [
        {
            "systems": c[0],
            "alpha": c[1],
            "eta": c[2],
            "iterations": c[3],
            **common,
            **(c[4] if len(c) > 4 else {}),
        }
        for c in cfg["cases"]
    ]
    res = run_sweep(task, configs, seeds=cfg["seeds"], **C.sweep_kwargs(args, NAME))
    curves = {
        curve_key(c): {
            "config": c,
            "caption": c.get("method", "zo") == "zo" and (c["systems"], c["alpha"], c["eta"]) in PAPER_CASES,
            "runs": runs,
            **C.quantiles([r["cost_ratio"] for r in runs]),
        }
        for c, runs in res.by_config()
    }

    floors = {name: reference_floor(name, cfg["cases"], quick=args.quick) for name in ORDER}
    logs = authors_logs()

    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    C.set_style()
    fig, axes = plt.subplots(1, 4, figsize=(17, 5.6), constrained_layout=True)
    for i, name in enumerate(ORDER):
        ax = axes[i]
        mine = [cur for cur in curves.values() if cur["config"]["systems"] == name]
        mine.sort(key=lambda cur: not cur["caption"])
        for j, cur in enumerate(mine):
            c = cur["config"]
            st = C.style(i if cur["caption"] else 3 + j, markers=False)
            med, lo, hi = (C.as_float_array(cur[q]) for q in ("q50", "q25", "q75"))
            x = np.arange(med.size)
            for r in cur["runs"]:
                y = C.as_float_array(r["cost_ratio"])
                ax.plot(np.arange(y.size), y, color=st["color"], linewidth=0.5, alpha=0.35)
                if r["stop_reason"] == "diverged":
                    ax.plot(
                        [y.size - 1], [y[-1]], linestyle="none", marker="x", color=st["color"], markersize=6
                    )
            ax.fill_between(x, lo, hi, color=st["color"], alpha=0.2, linewidth=0)
            ax.plot(x, med, **st, label=curve_label(c, cur["caption"]) + ": median, IQR")
        n_stop = sum(r["stop_reason"] == "diverged" for cur in mine for r in cur["runs"])
        if n_stop:
            ax.plot(
                [],
                [],
                linestyle="none",
                marker="x",
                color="0.3",
                label=f"run stopped: next step destabilizes ({n_stop} runs)",
            )
        fl = floors[name]
        if fl["cost_ratio"] is not None:
            ax.axhline(
                fl["cost_ratio"],
                color="0.45",
                linestyle=(0, (4, 2)),
                linewidth=1.0,
                label=f"exact-MAML {'stationary point' if fl['status'] == 'certified' else 'best K found'}"
                f" ({fl['cost_ratio']:.3g})",
            )
        c = mine[0]["config"]
        sec = np.median([np.median(r["seconds_per_iteration"]) for cur in mine for r in cur["runs"]])
        ax.set_title(f"{LABEL[name]}, eta = {c['eta']:g} ({sec:.2g} s / it.)", fontsize=9)
        C.log_axis(ax, "y")
        ax.set_xlabel("meta-iteration n")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), fontsize=7, framealpha=0.9)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0].set_ylabel("average cost difference ratio\nsum_i (J_i(K_n) - J_i*) / sum_i J_i*")
    ax = axes[3]
    for j, runs_ in enumerate(logs["runs"].values()):
        for run_name, vals in runs_.items():
            ax.plot(5 * np.arange(len(vals)), vals, color=C.style(j)["color"], linewidth=0.7, label=run_name)
    ax.axhline(0.0, color="0.6", linewidth=0.8)
    ax.set_xlabel("epoch")
    ax.set_title(
        "authors' own logs (their systems, rollout-estimated ratio,\neta = alpha = 1e-3)", fontsize=9
    )
    ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(
        f"Fig. 1 (Algorithm 3, one-point ZO, and the authors' code): |S| = 5, D = {cfg['num_meta_samples']}, "
        f"M = {cfg['num_inner_samples']}, r = {cfg['radius']:g}, l = {cfg['horizon']}; "
        "thin lines: individual seeds",
        fontsize=10,
    )
    summary = {
        key: {
            "initial_median": cur["q50"][0],
            "final_median": cur["q50"][-1],
            "final_q25": cur["q25"][-1],
            "final_q75": cur["q75"][-1],
            "stop_reasons": [r["stop_reason"] for r in cur["runs"]],
            "iterations_done": [r["iterations"] for r in cur["runs"]],
        }
        for key, cur in curves.items()
    }
    C.save(
        fig,
        args,
        NAME,
        config=cfg,
        seconds=timer.seconds,
        data={"curves": curves, "summary": summary, "exact_maml_floor": floors, "authors_logs": logs},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
