"""Does meta-learning pay? Meta-gains against the no-adaptation gain on held-out systems.

For ``paper-2x2`` (the paper's recipe, ``similar_systems``) and ``boeing747-family`` the
held-out systems are further draws of the same generator (:func:`fig_heldout.train_and_heldout`).
Four gains, each adapted on every held-out system by 0, 1 and 3 exact steps
``K <- K - eta grad J_i(K)`` (:func:`lqr_meta_analysis.learning.evaluate.evaluate_adaptation`):

* **ZO meta-gain**: model-free training (:func:`lqr_meta_analysis.learning.trainer.train`, method
  ``zo_hf``: the Hessian-free estimator on ``frames`` orthogonal frames, ``M = D = frames dk``,
  common random numbers, radius ``radius_fraction`` x check's ``r``, the finite-difference step
  ``radius / 4``, the horizon of
  :func:`~lqr_meta_analysis.learning.steps.rollout_horizon` at ``horizon_tolerance`` (the rule of
  ``steps = "auto"``), the variance-aware step, and the adapted-gain probe, so that no iterate
  leaves the domain of ``L``) for ``iterations`` steps at the descent alpha at that eta
  (:func:`descent_run`), one run per seed;
* **exact MAML**: the trainer's ``maml`` (exact meta-gradient, Armijo test) from the same start,
  with the same step and iterations: the reference of issue 19's done-when 3 (the ZO median
  within :data:`TOLERANCE` of its held-out ratio after every number of steps, printed);
* **exact MAML stationary point** of the exact meta-objective with inner step eta
  (``certify.stationary.check_stationary_point``, at most ``exact_iterations`` iterations, no
  time budget, so the result does not depend on the machine's load);
* **no-adaptation gain**: the same with eta = 0 (gradient descent on ``sum_i p_i J_i``).

All start from the same gain, ``check``'s recommended start
(:func:`lqr_meta_analysis.certify.check_meta_learnability`, quick options: the certified common
gain of lowest mean cost ratio). ``eta`` is taken two ways, both from
:func:`lqr_meta_analysis.certify.safe_step_sizes` at that start (what ``lqr-meta check``
reports): the *certified* recommendation (``rec.eta``) and half the exact one-step stability
limit along ``-grad J_i`` (``rec.eta_max_at_K / 2``, not certified for perturbed gains, as in
fig_heldout). The pooled held-out ratio
``sum_i (J_i - J_i*) / sum_i J_i*`` is computed on the held-out systems every gain stabilizes;
the ZO rows give the median and IQR over seeds.

Why these ZO settings (diagnosed on other seeds, at 8 frames unless said): on
``boeing747-family`` (``rho = 0.978`` at the start) the paper's horizon ``l = 50`` turns the
estimate against the gradient (cosine -0.99 with exact ``grad L`` at the certified eta, so
``L`` rose 2.49 -> 5.9); the horizon rule gives ``l = 444`` (cosine 0.97-0.999). At half the
exact limit on ``paper-2x2`` check's ``r`` smooths ``L`` too much (128 frames: ``|g_hat|``
14-28 against ``|grad L| = 12.7``; at ``r / 4``, 8-11), and check's alpha, measured at the
certified eta, is 16x too long at that eta (exact MAML halves it 2-4 times per iteration).
32 frames keep the estimate's heavy tail (norms ``1e9`` where an inner query nears instability)
out of these runs.

Run: ``python experiments/fig_meta_benefit.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402
from experiments.fig_heldout import train_and_heldout  # noqa: E402

NAME = "fig_meta_benefit"
FULL = {
    "sets": ["paper-2x2", "boeing747-family"],
    "etas": ["certified", "half_exact_limit"],
    "n_heldout": 20,
    "steps": [0, 1, 3],
    "seeds": 5,
    "iterations": 60,
    "exact_iterations": 1000,
    "frames": 32,
    "radius_fraction": 0.25,
    "horizon_tolerance": 0.1,
    "paper_eta": 1e-5,
}
QUICK = {
    "sets": ["paper-2x2"],
    "etas": ["half_exact_limit"],
    "n_heldout": 3,
    "steps": [0, 1, 3],
    "seeds": 2,
    "iterations": 2,
    "exact_iterations": 20,
    "frames": 1,
    "radius_fraction": 0.25,
    "horizon_tolerance": 0.1,
    "paper_eta": 1e-5,
}

#: The gains of a panel and their legend.
LABELS = {
    "zo_meta": "ZO meta-gain (model-free)",
    "exact_maml": "exact MAML, same start, step, iterations",
    "exact_stationary": "exact MAML stationary point",
    "no_adaptation": "no-adaptation stationary point",
}
#: Done-when 3 of issue 19: the ZO median held-out ratio within this of exact MAML's.
TOLERANCE = 0.10


def start_gain(S: Any) -> Any:
    """``check``'s recommended start (quick options; deterministic)."""
    import numpy as np

    from lqr_meta_analysis.certify import CheckOptions, check_meta_learnability

    res = check_meta_learnability(S, options=CheckOptions.quick(), rng=0)
    if res.recommended_start is None:
        raise RuntimeError(f"{S.name}: check recommends no start ({res.verdict})")
    return np.asarray(res.recommended_start.gain, dtype=float)


def descent_run(S: Any, K0: Any, eta: float, alpha: float, iterations: int) -> tuple[float, Any]:
    """Exact MAML from ``K0`` at the largest step ``alpha 2^-j`` (``j <= 10``) whose every iteration
    passes the Armijo test at the full step, and that run (the trainer's ``maml``).

    ``check``'s descent rule (``safe_step_sizes``: every step of an exact descent path lowers
    ``L``), applied at the panel's ``eta``: ``safe_step_sizes`` measures it at ``eta`` only below
    the certified limit, and at that limit otherwise, where it is up to 16x too long at half the
    exact limit (paper-2x2). The run is the exact-MAML reference: same start, step and iterations
    as the ZO run.
    """
    from lqr_meta_analysis.learning.config import TrainConfig
    from lqr_meta_analysis.learning.trainer import train

    for _ in range(11):
        cfg = TrainConfig(method="maml", iterations=iterations, alpha=alpha, eta=eta)
        res = train(S, cfg, K0=K0, progress=False)
        full_steps = all(r["backtracks"] == 0 for r in res.history)
        if res.stop_reason in ("max_iterations", "converged") and full_steps:
            return alpha, res
        alpha /= 2
    raise RuntimeError(f"{S.name}: exact MAML at eta = {eta:g} needs a step below {2 * alpha:g}")


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """One (set, eta choice, seed): the three gains and their held-out adaptation."""
    from lqr_meta_analysis.certify import safe_step_sizes
    from lqr_meta_analysis.certify.stationary import check_stationary_point
    from lqr_meta_analysis.learning.config import TrainConfig
    from lqr_meta_analysis.learning.evaluate import evaluate_adaptation
    from lqr_meta_analysis.learning.steps import rollout_horizon
    from lqr_meta_analysis.learning.trainer import train
    from lqr_meta_analysis.lqr import is_stabilizing

    S, H = train_and_heldout(config["systems"], config["n_heldout"])
    K0 = start_gain(S)
    rec = safe_step_sizes(S, K0, eta=config["paper_eta"])
    eta = float(rec.eta) if config["eta_choice"] == "certified" else 0.5 * float(rec.eta_max_at_K)
    check_alpha = float(safe_step_sizes(S, K0, eta=eta).alpha)
    alpha, maml = descent_run(S, K0, eta, check_alpha, config["iterations"])
    n = config["frames"] * S.d * S.k
    r = config["radius_fraction"] * float(rec.r)
    zo_cfg = TrainConfig(
        method="zo_hf",
        iterations=config["iterations"],
        alpha=alpha,
        eta=eta,
        radius=r,
        horizon=rollout_horizon(S, K0, tolerance=config["horizon_tolerance"]),
        num_meta_samples=n,
        num_inner_samples=n,
        hvp_step=r / 4,
        variance_step=True,
        adapted_probe=True,
        common_noise=1000,
        directions="orthogonal",
        seed=int(rng.integers(2**31)),
    )
    res = train(S, zo_cfg, K0=K0, progress=False)
    gains = {"zo_meta": res.K, "exact_maml": maml.K}
    exact = {"exact_maml": {"status": maml.stop_reason, "objective": maml.objective, "message": maml.message}}
    for label, inner in (("exact_stationary", eta), ("no_adaptation", 0.0)):
        sp = check_stationary_point(S, K0, inner, max_iter=config["exact_iterations"])
        gains[label] = sp.K
        exact[label] = {"status": sp.status, "grad_norm": sp.grad_norm, "message": sp.message}
    steps = tuple(config["steps"])
    out: dict[str, Any] = {
        "K0": K0,
        "eta": eta,
        "alpha": zo_cfg.alpha,
        "check_alpha": check_alpha,
        "radius": zo_cfg.radius,
        "horizon": zo_cfg.horizon,
        "D": zo_cfg.num_meta_samples,
        "M": zo_cfg.num_inner_samples,
        "train_seed": zo_cfg.seed,
        "exact_runs": exact,
        "zo_stop_reason": res.stop_reason,
        "zo_iterations": res.iterations,
        "L": {"K0": maml.objective["initial"], "zo_meta": res.final.get("meta_objective"),
              "exact_maml": maml.objective["final"]},
        "gains": gains,
        "stabilized": {k: [s.label for s in H if is_stabilizing(s, K)] for k, K in gains.items()},
        "train": {k: evaluate_adaptation(S, K, eta=eta, steps=steps).cost_ratio for k, K in gains.items()},
        "heldout_all": {
            k: evaluate_adaptation(H, K, eta=eta, steps=steps).cost_ratio for k, K in gains.items()
        },
    }
    return out


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np

    from lqr_meta_analysis.learning.evaluate import evaluate_adaptation
    from lqr_meta_analysis.lqr import is_stabilizing
    from lqr_meta_analysis.sweep import run_sweep
    from lqr_meta_analysis.systems import SystemSet

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    base = {
        k: cfg[k]
        for k in (
            "n_heldout",
            "steps",
            "iterations",
            "exact_iterations",
            "frames",
            "radius_fraction",
            "horizon_tolerance",
            "paper_eta",
        )
    }
    configs = [{**base, "systems": s, "eta_choice": e} for s in cfg["sets"] for e in cfg["etas"]]
    res = run_sweep(task, configs, seeds=cfg["seeds"], **C.sweep_kwargs(args, NAME))
    table = []
    for c, runs in res.by_config():
        _, H = train_and_heldout(c["systems"], c["n_heldout"])
        # held-out systems that every gain of every seed stabilizes
        common = [
            s for s in H if all(is_stabilizing(s, np.array(K)) for r in runs for K in r["gains"].values())
        ]
        Hc = SystemSet(common) if common else None
        eta = runs[0]["eta"]
        rows = {}
        for label in LABELS:
            vals = (
                np.array(
                    [
                        evaluate_adaptation(
                            Hc, np.array(r["gains"][label]), eta=eta, steps=c["steps"]
                        ).cost_ratio
                        for r in runs
                    ]
                )
                if Hc is not None
                else np.full((len(runs), len(c["steps"])), np.nan)
            )
            q25, q50, q75 = np.percentile(vals, [25, 50, 75], axis=0)
            rows[label] = {"per_seed": vals, "median": q50, "q25": q25, "q75": q75}
        # done-when: the ZO median within TOLERANCE of exact MAML's (NaN where either is undefined)
        zo, ex = rows["zo_meta"]["median"], rows["exact_maml"]["median"]
        with np.errstate(invalid="ignore", divide="ignore"):
            gap = zo / ex - 1.0
        met = bool(np.all(np.abs(gap) <= TOLERANCE))
        not_worse = bool(np.all(gap <= TOLERANCE))
        table.append(
            {
                "systems": c["systems"],
                "eta_choice": c["eta_choice"],
                "eta": eta,
                "alpha": runs[0]["alpha"],
                "check_alpha": runs[0]["check_alpha"],
                "radius": runs[0]["radius"],
                "horizon": runs[0]["horizon"],
                "D": runs[0]["D"],
                "heldout_common": [s.label for s in common],
                "n_heldout": len(H),
                "steps": c["steps"],
                "rows": rows,
                "zo_vs_exact_maml": gap,
                "met": met,
                "not_worse": not_worse,
                "L": [r["L"] for r in runs],
                "zo_stop": [f"{r['zo_stop_reason']} ({r['zo_iterations']})" for r in runs],
                "runs": runs,
            }
        )
    for t in table:
        n_common = len(t["heldout_common"])
        print(
            f"\n{t['systems']}, eta = {t['eta']:.3g} ({t['eta_choice']}), alpha = {t['alpha']:.3g} "
            f"(check's {t['check_alpha']:.3g}), r = {t['radius']:.3g}, l = {t['horizon']}, D = M = {t['D']}; "
            f"{n_common}/{t['n_heldout']} held-out kept; ZO stops: {', '.join(t['zo_stop'])}"
        )
        print("  L(K0) -> ZO, exact MAML:", "; ".join(
            f"{x['K0']:.5g} -> {x['zo_meta'] if x['zo_meta'] is None else round(x['zo_meta'], 5)}, "
            f"{x['exact_maml']:.5g}" for x in t["L"]))
        for label, r in t["rows"].items():
            cells = "  ".join(
                f"{m:.4g} [{a:.4g}, {b:.4g}]" for m, a, b in zip(r["median"], r["q25"], r["q75"], strict=True)
            )
            print(f"  {label:16s} after {t['steps']} steps: {cells}")
        gaps = ", ".join(f"{g:+.1%}" for g in t["zo_vs_exact_maml"])
        print(
            f"  ZO vs exact MAML: {gaps}: {'met' if t['met'] else 'NOT met'} (within {TOLERANCE:.0%}); "
            f"{'' if t['not_worse'] else 'NOT '}within {TOLERANCE:.0%} above it (lower is better)"
        )

    import matplotlib.pyplot as plt

    C.set_style()
    fig, axes = plt.subplots(
        1, len(table), figsize=(4.6 * len(table), 4.0), squeeze=False, constrained_layout=True
    )
    for ax, t in zip(axes[0], table, strict=True):
        for i, (label, r) in enumerate(t["rows"].items()):
            x = np.array(t["steps"]) + 0.06 * (i - 1.5)
            med = np.asarray(r["median"])
            ax.errorbar(
                x,
                med,
                yerr=[med - np.asarray(r["q25"]), np.asarray(r["q75"]) - med],
                label=LABELS[label],
                capsize=3,
                **C.style(i),
            )
        ax.set_xticks(t["steps"])
        ax.set_xlabel("exact adaptation steps on the held-out system")
        ax.set_title(
            f"{t['systems']}: eta = {t['eta']:.2g} ({t['eta_choice'].replace('_', ' ')})", fontsize=9
        )
        C.log_axis(ax, "y")
    axes[0, 0].set_ylabel("pooled held-out cost ratio")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Does meta-learning pay? median and IQR over {cfg['seeds']} training seeds", fontsize=10)
    C.save(fig, args, NAME, config=cfg, seconds=timer.seconds, data={"table": table})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
