"""Fig. 1 at (d, k) = (20, 10) done right: certified step sizes, a variance-reduced estimator.

The paper's (20, 10) curve does not reproduce with Algorithm 3 as printed (fig1_learning_curves:
the caption's alpha = 1e-5 diverges, a 10x smaller alpha plateaus at a ratio of ~0.73). Here:

* **step sizes from the certificate**, not guessed: ``r``, ``eta`` and ``alpha`` are
  :func:`lqr_meta_analysis.certify.safe_step_sizes` at the start K = 0 (what ``lqr-meta check``
  reports as ``recommended`` at its gain; for paper-20x10 at K = 0: r = 0.00727, the certified
  radius being 0.0145 < the paper's 0.05; eta = 1.9e-9; alpha = 2.96e-5, 0.9 x the exact limit
  along -grad L(0));
* **the estimator** that the estimator table (fig_estimator_table) finds best at the paper's
  rollout budget: one-point with baseline, common random numbers (G = 10 noise paths) and
  orthogonal directions, with the budget spent on outer samples (M = 1: with eta ~ 1e-9 the
  inner estimate does not matter; D = 1000, so that a meta-gradient costs 3012 rollouts per
  system, 30 % of the paper's D M + D = 10 100: on the shared 2-core machine the paper's budget
  left too few iterations; the estimator table gives its relative error at both budgets);
* 300 iterations on 5 seeds, each a resumable run folder (``<out>/runs/fig1_20x10/seed<i>/``,
  checkpoints every 10 iterations); the seeds advance round-robin in chunks, so an interrupted
  run has all seeds at about the same iteration. Progress goes to stdout.

Reference curves (same alpha, exact model, cheap): exact MAML (``method="maml"``) and the
no-adaptation baseline, with the trainer's backtracking. The dashed line is the exact-MAML
floor (stationary point) of fig1_learning_curves.

Run: ``python experiments/fig1_20x10.py [--quick] [--out paper_figs] [--iterations N]``;
re-running continues where it stopped; ``--plot-only`` draws what is there.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "fig1_20x10"
FULL = {
    "systems": "paper-20x10",
    "paper_eta": 1e-7,
    "iterations": 300,
    "chunk": 10,
    "seeds": 5,
    "budget_per_system": 3012,
    "num_inner_samples": 1,
    "common_noise": 10,
    "horizon": 50,
    "floor_from": "fig1_learning_curves.json",
}
QUICK = {
    "systems": "paper-2x2",
    "paper_eta": 1e-5,
    "iterations": 4,
    "chunk": 2,
    "seeds": 2,
    "budget_per_system": 6 * 7,
    "num_inner_samples": 1,
    "common_noise": 2,
    "horizon": 20,
    "floor_from": None,
}


def certified_steps(cfg: dict[str, Any]) -> dict[str, Any]:
    """``safe_step_sizes`` at K = 0 (the start) with the paper's eta."""
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify import safe_step_sizes

    S = examples.load(cfg["systems"])
    rec = safe_step_sizes(S, np.zeros((S.k, S.d)), eta=cfg["paper_eta"])
    return {"r": float(rec.r), "eta": float(rec.eta), "alpha": float(rec.alpha), "why": rec.why}


def meta_samples(cfg: dict[str, Any]) -> int:
    """Largest D whose baseline + CRN cost ``(D + 1)(M + min(G, M)) + D + min(G, D)`` fits the budget."""
    M, G = cfg["num_inner_samples"], max(cfg["common_noise"], 1)
    D = 2
    while (D + 2) * (M + min(G, M)) + D + 1 + min(G, D + 1) <= cfg["budget_per_system"]:
        D += 1
    return D


def train_configs(cfg: dict[str, Any], steps: dict[str, Any]) -> dict[str, Any]:
    from lqr_meta_analysis.learning.config import TrainConfig

    common = {"iterations": cfg["iterations"], "alpha": steps["alpha"], "eta": steps["eta"]}
    zo = TrainConfig(
        method="zo",
        num_meta_samples=meta_samples(cfg),
        num_inner_samples=cfg["num_inner_samples"],
        radius=steps["r"],
        horizon=cfg["horizon"],
        baseline=True,
        common_noise=cfg["common_noise"],
        directions="orthogonal",
        **common,
    )
    return {
        "zo": zo,
        "maml": TrainConfig(method="maml", **common),
        "baseline": TrainConfig(method="baseline", **common),
    }


def run_all(cfg: dict[str, Any], steps: dict[str, Any], out: Path) -> None:
    """Advance every run to ``cfg['iterations']`` in round-robin chunks (resumable)."""
    import json

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.learning.trainer import train

    S = examples.load(cfg["systems"])
    cfgs = train_configs(cfg, steps)
    runs = [("maml", 0), ("baseline", 0)] + [("zo", i) for i in range(cfg["seeds"])]

    def done(folder: Path) -> tuple[int, bool]:
        ck = folder / "checkpoint.json"
        summ = folder / "summary.json"
        n = json.loads(ck.read_text())["iteration"] if ck.exists() else 0
        stopped = summ.exists() and json.loads(summ.read_text())["stop_reason"] != "max_iterations"
        return n, stopped

    target = 0
    while target < cfg["iterations"]:
        target = min(cfg["iterations"], target + cfg["chunk"])
        for method, seed in runs:
            folder = out / "runs" / NAME / f"{method}-seed{seed}"
            n, stopped = done(folder)
            if stopped or n >= target:
                continue
            tc = cfgs[method].replace(seed=seed, iterations=target)
            res = train(S, tc, out_dir=folder, resume=n > 0, progress=False)
            last = res.history[-1] if res.history else {}
            print(
                f"{method} seed {seed}: iteration {res.iterations}/{cfg['iterations']}, ratio "
                f"{last.get('cost_ratio')}, {res.stop_reason}",
                flush=True,
            )


def main(argv: Sequence[str] | None = None) -> int:
    import json

    import numpy as np

    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--plot-only", action="store_true", help="draw the runs that are there")
    args = C.parse(p, argv, __file__)
    timer = C.Timer()
    cfg = dict(QUICK if args.quick else FULL)
    out = Path(args.out)
    steps = certified_steps(cfg)
    if not args.plot_only:
        run_all(cfg, steps, out)
    cfgs = train_configs(cfg, steps)
    curves: dict[str, Any] = {}
    for method in ("zo", "maml", "baseline"):
        seeds = range(cfg["seeds"]) if method == "zo" else range(1)
        runs = []
        for seed in seeds:
            folder = out / "runs" / NAME / f"{method}-seed{seed}"
            hist = folder / "history.jsonl"
            if not hist.exists():
                continue
            rows = [json.loads(line) for line in hist.read_text().splitlines() if line]
            summ = (
                json.loads((folder / "summary.json").read_text())
                if (folder / "summary.json").exists()
                else {}
            )
            accepted = [r for r in rows if r["step_size"] > 0]
            runs.append(
                {
                    "seed": seed,
                    "cost_ratio": [r["cost_ratio"] for r in accepted],
                    "cosine": [r["cosine"] for r in accepted],
                    "backtracks": int(sum(r["backtracks"] for r in rows)),
                    "seconds_per_iteration": float(np.median([r["seconds"] for r in rows])) if rows else None,
                    "iterations": len(accepted),
                    "stop_reason": summ.get("stop_reason"),
                    "final_cost_ratio": (summ.get("final") or {}).get("cost_ratio"),
                }
            )
        curves[method] = (
            {"runs": runs, **C.quantiles([r["cost_ratio"] for r in runs])} if runs else {"runs": []}
        )
    floor = None
    if cfg["floor_from"] and (out / cfg["floor_from"]).exists():
        floor = C.load(out / cfg["floor_from"])["data"]["exact_maml_floor"][cfg["systems"]]["cost_ratio"]

    import matplotlib.pyplot as plt

    C.set_style()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    labels = {
        "zo": f"ZO: baseline + CRN({cfg['common_noise']}) + orthogonal, D = {cfgs['zo'].num_meta_samples}, "
        f"M = {cfgs['zo'].num_inner_samples} (model-free)",
        "maml": "exact MAML gradient (model-based reference)",
        "baseline": "exact no-adaptation gradient (reference)",
    }
    for i, method in enumerate(("zo", "maml", "baseline")):
        cur = curves[method]
        if not cur["runs"]:
            continue
        st = C.style(i, markers=False)
        med, lo, hi = (C.as_float_array(cur[q]) for q in ("q50", "q25", "q75"))
        x = np.arange(med.size)
        axes[0].plot(x, med, label=labels[method], **st)
        axes[0].fill_between(x, lo, hi, color=st["color"], alpha=0.2, linewidth=0)
        if method == "zo":
            for r in cur["runs"]:
                axes[0].plot(
                    np.arange(len(r["cost_ratio"])), r["cost_ratio"], color=st["color"], lw=0.5, alpha=0.4
                )
                axes[1].plot(np.arange(len(r["cosine"])), r["cosine"], color=st["color"], lw=0.7, alpha=0.6)
    if floor is not None:
        axes[0].axhline(
            floor, color="0.45", linestyle=(0, (4, 2)), lw=1.0, label=f"exact-MAML floor ({floor:.3g})"
        )
        axes[0].axhline(1.1 * floor, color="0.7", linestyle=":", lw=1.0, label="floor + 10 %")
    C.log_axis(axes[0], "y")
    axes[0].set_xlabel("meta-iteration n")
    axes[0].set_ylabel("average cost difference ratio")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].set_xlabel("meta-iteration n")
    axes[1].set_ylabel("cosine(ZO estimate, exact meta-gradient)")
    axes[1].set_ylim(-0.1, 1.0)
    fig.suptitle(
        f"{cfg['systems']}: certified steps at K = 0 (r = {steps['r']:.3g}, eta = {steps['eta']:.3g}, "
        f"alpha = {steps['alpha']:.3g}), l = {cfg['horizon']}, {cfg['seeds']} seeds",
        fontsize=10,
    )
    C.save(
        fig,
        args,
        NAME,
        config={**cfg, "steps": steps, "train_configs": {k: v.to_dict() for k, v in cfgs.items()}},
        seconds=timer.seconds,
        data={"curves": curves, "exact_maml_floor": floor},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
