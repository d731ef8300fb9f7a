"""(b) Bias and variance of the zeroth-order meta-gradient against D, M, r and l.

Reference: the exact meta-gradient :func:`lqr_meta_analysis.maml.meta_gradient` (eq.
(refinedgrad)). The estimator is :func:`lqr_meta_analysis.learning.estimators.estimate_meta_gradient`
(Algorithm 2) with one parameter varied at a time around the paper's D = M = 100, r = 0.05,
l = 50, under three cost oracles that separate the error sources:

* ``rollout``: simulated rollouts of length l (Algorithm 1 as in the paper: smoothing bias,
  finite-horizon bias, Monte Carlo and rollout noise);
* ``expected``: the exact mean of the l-step rollout cost (no rollout noise: smoothing,
  finite-horizon bias and sphere-sampling noise);
* ``ergodic``: the exact ergodic cost J (only the smoothing bias and the sphere-sampling noise).

For each configuration ``n_rep`` independent estimates ``G_j`` are drawn; the plot shows
``||mean_j G_j - G|| / ||G||`` (relative bias; its own sampling noise is about
``rel. std / sqrt(n_rep)``, drawn as a thin dotted line: bias below it is not resolved) and
``sqrt(mean_j ||G_j - mean G||^2) / ||G||`` (relative standard deviation of one estimate).

Run: ``python experiments/fig_bias_variance.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "fig_bias_variance"
ORACLES = ("rollout", "expected", "ergodic")
BASE = {"num_meta_samples": 100, "num_inner_samples": 100, "radius": 0.05, "horizon": 50}
LABELS = {
    "num_meta_samples": "D (meta perturbations)",
    "num_inner_samples": "M (inner perturbations)",
    "radius": "r (smoothing radius, Frobenius norm of U)",
    "horizon": "l (rollout length, steps)",
}

FULL = {
    "systems": "paper-2x2",
    "eta": 1e-5,
    "n_rep": 16,
    "grid": {
        "num_meta_samples": [10, 30, 100, 300],
        "num_inner_samples": [10, 30, 100, 300],
        "radius": [0.01, 0.02, 0.05, 0.1, 0.2, 0.4],
        "horizon": [10, 25, 50, 100, 200],
    },
}
QUICK = {
    "systems": "paper-1x1",
    "eta": 1e-5,
    "n_rep": 4,
    "grid": {
        "num_meta_samples": [5, 20],
        "num_inner_samples": [5, 20],
        "radius": [0.05, 0.2],
        "horizon": [10, 40],
    },
}
QUICK_BASE = {"num_meta_samples": 10, "num_inner_samples": 10, "radius": 0.05, "horizon": 20}


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """One estimate of the meta-gradient at K = 0 with the given parameters."""
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.learning.estimators import estimate_meta_gradient

    S = examples.load(config["systems"])
    K = np.zeros((S.k, S.d))
    est = estimate_meta_gradient(
        S,
        K,
        eta=config["eta"],
        **{key: config[key] for key in C.ZO_KEYS},
        oracle=config["oracle"],
        rng=rng,
    )
    return {"gradient": np.asarray(est.gradient).ravel(), "rollouts": int(est.rollouts)}


def summarize(G: Any, samples: Sequence[Sequence[float]]) -> dict[str, float]:
    """Relative bias and standard deviation of the estimates ``samples`` of ``G`` (flattened)."""
    import numpy as np

    X = np.asarray(samples, dtype=float)
    g = np.asarray(G, dtype=float).ravel()
    mean = X.mean(axis=0)
    norm = float(np.linalg.norm(g))
    std = float(np.sqrt(np.mean(np.sum((X - mean) ** 2, axis=1))))
    return {
        "rel_bias": float(np.linalg.norm(mean - g)) / norm,
        "rel_std": std / norm,
        "bias_noise_floor": std / norm / np.sqrt(len(X)),
    }


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify.lemma1 import safe_step_sizes
    from lqr_meta_analysis.maml import meta_gradient
    from lqr_meta_analysis.sweep import run_sweep

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    base = QUICK_BASE if args.quick else BASE
    cfg["base"] = base
    configs = []
    for param, values in cfg["grid"].items():
        for v in values:
            for oracle in ORACLES:
                if oracle == "ergodic" and param == "horizon":
                    continue  # the ergodic oracle has no horizon
                configs.append(
                    {
                        "systems": cfg["systems"],
                        "eta": cfg["eta"],
                        **base,
                        param: v,
                        "oracle": oracle,
                        "varied": param,
                    }
                )
    res = run_sweep(task, configs, seeds=cfg["n_rep"], **C.sweep_kwargs(args, NAME))
    S = examples.load(cfg["systems"])
    G = meta_gradient(S, np.zeros((S.k, S.d)), cfg["eta"])
    r_max = safe_step_sizes(S, np.zeros((S.k, S.d))).r_max
    rows = []
    for c, results in res.by_config():
        samples = [r["gradient"] for r in results]
        rows.append(
            {
                **c,
                **summarize(G, samples),
                "rollouts_per_estimate": results[0]["rollouts"],
                "samples": samples,
            }
        )

    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullLocator

    C.set_style()
    fig, axes = plt.subplots(2, 4, figsize=(13, 6.2), sharey="row", constrained_layout=True)
    for col, param in enumerate(cfg["grid"]):
        top, bottom = axes[0, col], axes[1, col]
        for i, oracle in enumerate(ORACLES):
            sel = [r for r in rows if r["varied"] == param and r["oracle"] == oracle]
            if not sel:
                continue
            x = [r[param] for r in sel]
            st = C.style(i)
            top.plot(x, [r["rel_bias"] for r in sel], label=f"oracle = {oracle}", **st)
            top.plot(
                x,
                [r["bias_noise_floor"] for r in sel],
                color=st["color"],
                linewidth=0.8,
                linestyle=":",
                label=f"noise floor of the bias estimate, {oracle}",
            )
            bottom.plot(x, [r["rel_std"] for r in sel], label=f"oracle = {oracle}", **st)
        for ax in (top, bottom):
            ax.axvline(base[param], color="0.75", linewidth=0.8)
            if param == "radius":
                ax.axvline(r_max, color="#D55E00", linewidth=1.0, linestyle=":")
            ax.set_xscale("log")
            C.log_axis(ax, "y")
            ax.set_xticks(cfg["grid"][param], [f"{v:g}" for v in cfg["grid"][param]])
            ax.xaxis.set_minor_locator(NullLocator())
        bottom.set_xlabel(LABELS[param])
    axes[0, 0].set_ylabel("relative bias ||mean G_hat - G|| / ||G||")
    axes[1, 0].set_ylabel("relative std of one G_hat / ||G||")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3)
    fig.suptitle(
        f"ZO meta-gradient G_hat (Algorithm 2) vs exact G = grad L(K) (eq. (refinedgrad)): "
        f"{cfg['systems']}, K = 0, eta = {cfg['eta']:g}, {cfg['n_rep']} estimates per point\n"
        "gray line: base value of the varied parameter; red dotted line: certified radius r_max "
        "(perturbations beyond it may destabilize)",
        fontsize=10,
    )
    C.save(
        fig,
        args,
        NAME,
        config=cfg,
        seconds=timer.seconds,
        data={"exact_meta_gradient": G.ravel(), "certified_radius_r_max": r_max, "rows": rows},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
