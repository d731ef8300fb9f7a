"""(a) The estimators side by side: one-point ZO, two-point ZO, exact MAML, first-order MAML and
the no-adaptation baseline, cost ratio against iterations, wall time and rollouts used.

All five are :func:`lqr_meta_analysis.learning.trainer.train` with ``TrainConfig.method`` in
``zo, zo2, maml, fomaml, baseline`` and otherwise the paper's (2, 2) hyperparameters (alpha =
1e-3, eta = 1e-5, D = M = 100, r = 0.05, l = 50) on ``paper-2x2`` from K = 0. The y axis is the
paper's metric (``history[n]["cost_ratio"]``, exact). Wall time is the trainer's per-iteration
``seconds`` (estimate + stability probe + step; the exact diagnostics are excluded), cumulated.
Rollouts are the trainer's per-iteration count (estimator queries plus the model-free stability
probe), cumulated; the exact methods use the model and no rollouts, so they appear only in the
first two panels.

Run: ``python experiments/fig_estimators.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "fig_estimators"
METHODS = (
    ("zo", "one-point ZO (Algorithm 2, the paper)"),
    ("zo2", "two-point ZO (antithetic)"),
    ("maml", "exact MAML (eq. (refinedgrad))"),
    ("fomaml", "exact first-order MAML"),
    ("baseline", "no adaptation: grad of sum_i p_i J_i"),
)
MODEL_FREE = ("zo", "zo2")

FULL = {
    "systems": "paper-2x2",
    "alpha": 1e-3,
    "eta": 1e-5,
    "iterations": 50,
    "seeds": 3,
    "num_meta_samples": 100,
    "num_inner_samples": 100,
    "radius": 0.05,
    "horizon": 50,
}
QUICK = {
    "systems": "paper-1x1",
    "alpha": 1e-3,
    "eta": 1e-5,
    "iterations": 3,
    "seeds": 2,
    "num_meta_samples": 5,
    "num_inner_samples": 5,
    "radius": 0.05,
    "horizon": 20,
}


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """One training run of one method."""
    cfg, res = C.train_run(config, rng, method=config["method"])
    accepted = [row for row in res.history if row["step_size"] > 0]
    return {
        "train_seed": cfg.seed,
        "cost_ratio": C.learning_curve(res.history, res.final),
        "seconds": [row["seconds"] for row in accepted],
        "rollouts": [row["rollouts"] for row in accepted],
        "K_final": res.K,
        "stop_reason": res.stop_reason,
        "message": res.message,
    }


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np

    from lqr_meta_analysis.sweep import run_sweep

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    base = {k: v for k, v in cfg.items() if k != "seeds"}
    # the slowest method first so that the pool stays busy
    order = ["zo2", "zo", "maml", "fomaml", "baseline"]
    configs = [{**base, "method": m} for m in order]
    res = run_sweep(task, configs, seeds=cfg["seeds"], **C.sweep_kwargs(args, NAME))
    runs = {c["method"]: r for c, r in res.by_config()}
    series: dict[str, Any] = {}
    for m, _ in METHODS:
        rs = runs[m]
        # x positions of K_0..K_n: cumulative cost of the steps taken so far (0 for K_0)
        t = [np.concatenate([[0.0], np.cumsum(r["seconds"])]).tolist() for r in rs]
        n = [np.concatenate([[0], np.cumsum(r["rollouts"])]).tolist() for r in rs]
        series[m] = {
            "runs": rs,
            "cum_seconds": t,
            "cum_rollouts": n,
            **C.quantiles([r["cost_ratio"] for r in rs]),
            "median_cum_seconds": C.quantiles(t, (50,))["q50"],
            "median_cum_rollouts": C.quantiles(n, (50,))["q50"],
        }

    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    C.set_style()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharey=True, constrained_layout=True)
    every = max(1, cfg["iterations"] // 10)
    for i, (m, label) in enumerate(METHODS):
        s = series[m]
        st = C.style(i, markevery=every)
        med, lo, hi = (C.as_float_array(s[q]) for q in ("q50", "q25", "q75"))
        it = np.arange(med.size)
        axes[0].plot(it, med, label=label, **st)
        axes[0].fill_between(it, lo, hi, color=st["color"], alpha=0.15, linewidth=0)
        tx = C.as_float_array(s["median_cum_seconds"])[: med.size]
        axes[1].plot(tx[1:], med[1 : tx.size], label=label, **st)
        if m in MODEL_FREE:
            nx = C.as_float_array(s["median_cum_rollouts"])[: med.size]
            axes[2].plot(nx[1:], med[1 : nx.size], label=label, **st)
            axes[2].fill_between(
                nx[1:], lo[1 : nx.size], hi[1 : nx.size], color=st["color"], alpha=0.15, linewidth=0
            )
    C.log_axis(axes[0], "y")
    axes[0].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0].set_xlabel("meta-iteration n")
    axes[0].set_ylabel("average cost difference ratio\nsum_i (J_i(K_n) - J_i*) / sum_i J_i*")
    C.log_axis(axes[1], "x")
    axes[1].set_xlabel("cumulative wall time (s, log scale)")
    C.log_axis(axes[2], "x")
    axes[2].set_xlabel("cumulative rollouts (estimator + stability probe, log scale)")
    axes[2].set_title("model-free methods only", fontsize=9)
    axes[0].legend(loc="best")
    fig.suptitle(
        f"Estimators on {cfg['systems']}: alpha = {cfg['alpha']:g}, eta = {cfg['eta']:g}, "
        f"D = {cfg['num_meta_samples']}, M = {cfg['num_inner_samples']}, r = {cfg['radius']:g}, "
        f"l = {cfg['horizon']}; median (band: interquartile) of {cfg['seeds']} seeds",
        fontsize=10,
    )
    C.save(fig, args, NAME, config=cfg, seconds=timer.seconds, data={"series": series})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
