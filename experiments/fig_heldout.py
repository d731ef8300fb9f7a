"""(e) Held-out systems: cost after 0, 1 and 3 adaptation steps from the meta-gain, against the
per-system optima, on the paper's sets and on ``boeing747-family``.

For each bundled training set the held-out systems are further draws of the *same* generator
with the *same* seed (the generators' streams are spawned per system, so
``similar_systems(d, k, 5 + H, rng=seed)[:5]`` is the bundled set and ``[5:]`` are new systems
around the same nominal; likewise ``perturbed_family(boeing747, 5 + H, relative_spread=0.05,
rng=747)``); the script checks that the first five equal the bundled set.

Gains (all by package calls, from ``K0 = 0``, or for ``boeing747-family``, which has an open-loop
unstable member, from the witness of ``certify_common_stabilizer``):

* **meta-gain**: the stationary point of the exact meta-objective ``L`` with inner step ``eta``
  (``certify.stationary.check_stationary_point``: exact meta-gradient descent);
* **no-adaptation gain**: the stationary point of ``sum_i p_i J_i`` (the same call with ``eta = 0``).

Both are adapted on every held-out system with ``learner.evaluate_adaptation`` (exact steps
``K <- K - eta grad J_i(K)``). The adaptation step is the classic smoothness step
``eta = 1 / max_i ||Hessian J_i(K0)||`` (``lqr.hessian_norm``), capped at half of the exact
stability limit along ``-grad J_i(K0)`` (``certify.lemma1.safe_step_sizes(...).eta_max_at_K``).
With the paper's ``eta = 1e-5`` the adaptation changes the costs by less than the line width
(those numbers are in the JSON, ``heldout_paper_eta``).

Run: ``python experiments/fig_heldout.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "fig_heldout"
#: bundled set -> how it was generated (examples/__init__.py)
SOURCES = {
    "paper-1x1": ("similar", 1, 1, 101),
    "paper-2x2": ("similar", 2, 2, 202),
    "paper-20x10": ("similar", 20, 10, 2010),
    "boeing747-family": ("family", 4, 2, 747),
}
FULL = {
    "sets": ["paper-1x1", "paper-2x2", "paper-20x10", "boeing747-family"],
    "n_heldout": 20,
    "steps": [0, 1, 3],
    "eta_fraction": 0.5,
    "paper_eta": 1e-5,
    "time_budget": 45.0,
    "subset": "stabilized_by_both",
}
QUICK = {
    "sets": ["paper-1x1", "boeing747-family"],
    "n_heldout": 3,
    "steps": [0, 1, 3],
    "eta_fraction": 0.5,
    "paper_eta": 1e-5,
    "time_budget": 2.0,
    "subset": "stabilized_by_both",
}


def train_and_heldout(name: str, n_heldout: int) -> tuple[Any, Any]:
    """The bundled set and ``n_heldout`` further systems of its generator (see module docstring)."""
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.generate import perturbed_family, similar_systems
    from lqr_meta_analysis.systems import SystemSet

    S = examples.load(name)
    kind, d, k, seed = SOURCES[name]
    if kind == "similar":
        full = similar_systems(d, k, len(S) + n_heldout, rng=seed)
    else:
        full = perturbed_family(
            examples.load("boeing747")[0], len(S) + n_heldout, relative_spread=0.05, rng=seed
        )
    for a, b in zip(S, full, strict=False):
        if not (np.array_equal(a.A, b.A) and np.array_equal(a.B, b.B)):
            raise RuntimeError(f"{name}: regenerated system {b.label} differs from the bundled {a.label}")
    return S, SystemSet(list(full)[len(S) :], name=f"{name} held-out")


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """Meta-gain and no-adaptation gain of one training set, evaluated on its held-out systems."""
    import numpy as np

    from lqr_meta_analysis.certify.lemma1 import safe_step_sizes
    from lqr_meta_analysis.certify.stabilizer import certify_common_stabilizer
    from lqr_meta_analysis.certify.stationary import check_stationary_point
    from lqr_meta_analysis.learning.evaluate import evaluate_adaptation
    from lqr_meta_analysis.lqr import hessian_norm, is_stabilizing
    from lqr_meta_analysis.systems import SystemSet

    S, H = train_and_heldout(config["systems"], config["n_heldout"])
    K0 = np.zeros((S.k, S.d))
    start = "K = 0"
    if not all(is_stabilizing(s, K0) for s in S):
        cert = certify_common_stabilizer(S, rng=rng)
        K0, start = cert.K, f"common stabilizer ({cert.method})"
    rec = safe_step_sizes(S, K0)
    eta_smooth = 1.0 / max(hessian_norm(s, K0) for s in S)
    eta = min(eta_smooth, config["eta_fraction"] * rec.eta_max_at_K)
    out: dict[str, Any] = {
        "start": start,
        "K0": K0,
        "eta": eta,
        "eta_one_over_L": eta_smooth,
        "eta_max_at_K0": rec.eta_max_at_K,
        "why": rec.why,
    }
    steps = tuple(config["steps"])
    gains = {}
    for label, inner in (("meta", eta), ("no_adaptation", 0.0)):
        sp = check_stationary_point(S, K0, inner, time_budget=config["time_budget"])
        gains[label] = sp.K
        out[label] = {
            "status": sp.status,
            "message": sp.message,
            "grad_norm": sp.grad_norm,
            "K": sp.K,
            "heldout": evaluate_adaptation(H, sp.K, eta=eta, steps=steps),
            "train": evaluate_adaptation(S, sp.K, eta=eta, steps=steps),
            "heldout_paper_eta": evaluate_adaptation(H, sp.K, eta=config["paper_eta"], steps=steps),
        }
    # held-out systems that both gains stabilize: the pooled ratios are compared on these
    both = [s for s in H if all(is_stabilizing(s, K) for K in gains.values())]
    out["heldout_stabilized_by_both"] = [s.label for s in both]
    for label, K in gains.items():
        out[label]["not_stabilized"] = [s.label for s in H if not is_stabilizing(s, K)]
        out[label]["heldout_common"] = (
            evaluate_adaptation(SystemSet(both), K, eta=eta, steps=steps) if both else None
        )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np

    from lqr_meta_analysis.sweep import run_sweep

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    configs = [
        {
            "systems": s,
            **{
                k: cfg[k]
                for k in ("n_heldout", "steps", "eta_fraction", "paper_eta", "time_budget", "subset")
            },
        }
        for s in cfg["sets"]
    ]
    res = run_sweep(task, configs, seeds=1, **C.sweep_kwargs(args, NAME))
    results = {c["systems"]: r[0] for c, r in res.by_config()}

    import matplotlib.pyplot as plt

    C.set_style()
    n = len(cfg["sets"])
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.9), constrained_layout=True)
    steps = cfg["steps"]
    for ax, name in zip(np.atleast_1d(axes), cfg["sets"], strict=True):
        r = results[name]
        for i, (key, label) in enumerate(
            (("meta", "meta-gain (exact MAML)"), ("no_adaptation", "no-adaptation gain"))
        ):
            st = C.style(i)
            off = (i - 0.5) * 0.18
            held = r[key]["heldout"]
            per = np.array([v["ratio"] for v in held["per_system"].values()], dtype=float)  # (H, steps)
            for j in range(len(steps)):
                y = per[:, j]
                ax.plot(
                    np.full(y.size, j + off),
                    y,
                    linestyle="none",
                    marker=st["marker"],
                    markersize=3,
                    color=st["color"],
                    alpha=0.35,
                )
            common = r[key]["heldout_common"]
            if common is not None:
                ax.plot(
                    np.arange(len(steps)) + off,
                    C.as_float_array(common["cost_ratio"]),
                    label=f"{label}, held-out (pooled)",
                    **{**st, "markersize": 7},
                )
            ax.plot(
                np.arange(len(steps)) + off,
                C.as_float_array(r[key]["train"]["cost_ratio"]),
                linestyle="none",
                marker=st["marker"],
                markersize=9,
                markerfacecolor="none",
                color=st["color"],
                label=f"{label}, training set",
            )
        ax.margins(y=0.1)
        C.log_axis(ax, "y")
        ax.set_xticks(range(len(steps)), [str(s) for s in steps])
        n_both = len(r["heldout_stabilized_by_both"])
        lost = (len(r["meta"]["not_stabilized"]), len(r["no_adaptation"]["not_stabilized"]))
        ax.set_title(
            f"{name}: {cfg['n_heldout']} held-out systems\n"
            f"not stabilized: {lost[0]} by meta-gain, {lost[1]} by no-adapt.;\n"
            f"pooled over the {n_both} stabilized by both",
            fontsize=8,
        )
        ax.set_xlabel(f"adaptation steps (eta = {r['eta']:.3g})")
    first = np.atleast_1d(axes)[0]
    first.set_ylabel("(J_i(K) - J_i*) / J_i*   (small markers: systems;\nlarge: pooled sum-ratio)")
    handles, labels = first.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2)
    fig.suptitle(
        "Held-out systems: cost after exact adaptation steps from a common gain, relative to each "
        "system's optimum",
        fontsize=10,
    )
    C.save(fig, args, NAME, config=cfg, seconds=timer.seconds, data={"results": results})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
