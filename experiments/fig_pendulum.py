"""(h) Gymnasium pendulums: meta-learn a balancing gain from env.step rollouts, check it three ways.

The family is ``lqr_meta_analysis.examples.pendulum`` (Pendulum-v1 with varied m, l, g, reset
near upright, Gaussian process noise; torque clipping and dt = 0.05 as in Gymnasium). Steps, all
package calls (``lqr_meta_analysis.examples.pendulum_study``):

1. ``K0``: the cheapest gain of a coarse grid that balances every simulated rollout of every
   training pendulum (model-free).
2. Algorithm 3 (two-point ZO estimator, ``zo2``) on the training pendulums, rollouts only
   (Gymnasium adapter ``GymTask`` on ``SyncVectorEnv``), keeping every iterate, with common
   random numbers (``common_noise = 5``: the two sides of each pair reset with the same seeds,
   ``GymTask.common_noise_costs``). Without them the estimate's spread at this step size
   (~10x larger) made the iterates wander along the flat valley of the meta-objective; the
   final gain of such a run, [20.5, 5.80], did not stabilize the held-out pendulum with the
   largest input gain.
3. Checks on held-out pendulums (never seen in training):
   * by the linearized models: Schur stability of the closed-loop Jacobian and the exact cost
     ratio ``J_i(K) / J_i^*`` against per-task LQR on the linearized, discretized model;
   * by simulation: long rollouts of ``u = -K x`` on the Gymnasium pendulums (balanced = every
     rollout keeps ``|theta| < 0.5 rad``), mean cost against per-task LQR's, clipped steps;
   * from data: ``sysid.identify_tasks`` (closed-loop rollouts around ``K0`` with exciting
     input noise: ``K0`` keeps the data in the linear regime, which a gain under test need not),
     then ``certify.robust`` at the meta-gain: certified (small gain) or refuted (no system
     within the error bound is stabilized), each with its confidence, or inconclusive.

Panels: (a) linearized cost ratio of the iterates, training and held-out; (b) simulated cost on
the held-out pendulums for K0, the meta-gain and per-task LQR; (c) sample angle trajectories
under the meta-gain; (d) identification error bound vs the small-gain radius of the meta-gain.

A full run caches its training stage (``K0`` search and iterates) in
``<out>/sweeps/fig_pendulum-seed<seed>/train.json``; a re-run with the same training
configuration reuses it and recomputes only the checks.

Run: ``nice -n 10 python experiments/fig_pendulum.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "fig_pendulum"
FULL: dict[str, Any] = {
    "n_train": 6,
    "n_heldout": 4,
    "num_envs": 50,
    "k0": {
        "rollouts": 50,
        "horizon": 200,
        "grid": [[a, b] for a in (2.5, 5.0, 10.0) for b in (0.5, 1.0, 2.0)],
    },
    "train": {
        "method": "zo2", "iterations": 80, "alpha": 2e4, "eta": 10.0, "radius": 0.5,
        "num_meta_samples": 30, "num_inner_samples": 5, "horizon": 40, "tolerance": 1e-12,
        "common_noise": 5, "probe_rollouts": 50, "probe_horizon": 100,
    },
    "simulate": {"rollouts": 100, "horizon": 400, "theta_samples": 3},
    "identify": {"rollouts": 8000, "horizon": 400, "input_noise": 0.3, "confidence": 0.95},
}
QUICK: dict[str, Any] = {
    "n_train": 2,
    "n_heldout": 2,
    "num_envs": 8,
    "k0": {"rollouts": 8, "horizon": 50, "grid": [[10.0, 2.0], [20.0, 4.0]]},
    "train": {
        "method": "zo2", "iterations": 2, "alpha": 2e4, "eta": 10.0, "radius": 0.5,
        "num_meta_samples": 2, "num_inner_samples": 1, "horizon": 10, "tolerance": 1e-12,
        "probe_rollouts": 8, "probe_horizon": 30,
    },
    "simulate": {"rollouts": 8, "horizon": 50, "theta_samples": 2},
    "identify": {"rollouts": 40, "horizon": 50, "input_noise": 0.5, "confidence": 0.95},
}


TRAIN_KEYS = ("n_train", "num_envs", "k0", "train")


def training_stage(cfg: dict[str, Any], train_t: list[Any], rng_k0: Any, rng_train: Any, cache: Path | None):
    """``K0`` (grid search) and the iterates of Algorithm 3, from ``cache`` if it holds this
    configuration's training stage (a full run writes it, so re-running the checks is cheap)."""
    import json

    import numpy as np

    from lqr_meta_analysis._core.atomic import write_json
    from lqr_meta_analysis.examples import pendulum_study as st
    from lqr_meta_analysis.learning.trainer import TrainConfig
    from lqr_meta_analysis.sweep import to_jsonable

    key = {k: cfg[k] for k in TRAIN_KEYS}
    if cache is not None and cache.exists():
        rec = json.loads(cache.read_text())
        if rec["config"] == to_jsonable(key):
            Ks = [np.array(K) for K in rec["iterates"]]
            return np.array(rec["K0"]), rec["K0_grid"], Ks, rec["history"], rec["stop_reason"]
    grid = tuple(tuple(g) for g in cfg["k0"]["grid"])
    K0, tried = st.initial_gain_from_rollouts(
        train_t, grid=grid, rollouts=cfg["k0"]["rollouts"], horizon=cfg["k0"]["horizon"],
        rng=np.random.default_rng(rng_k0),
    )
    tc = TrainConfig(**cfg["train"], seed=int(rng_train.generate_state(1)[0]))
    Ks, rows, stop = st.train_iterates(train_t, tc, K0)
    if cache is not None:
        write_json(cache, to_jsonable({
            "config": key, "K0": K0, "K0_grid": tried, "iterates": Ks, "history": rows, "stop_reason": stop,
        }))
    return K0, tried, Ks, rows, stop


def compute(cfg: dict[str, Any], seed: int, cache: Path | None = None) -> dict[str, Any]:
    """Everything the figure shows (package calls only)."""
    import numpy as np

    from lqr_meta_analysis import lqr
    from lqr_meta_analysis.certify.robust import certify_robust_stabilizer, robust_margins
    from lqr_meta_analysis.examples import pendulum as pd, pendulum_study as st
    from lqr_meta_analysis.sysid.experiment import identify_tasks

    rng_k0, rng_train, rng_sim, rng_id, rng_cert = np.random.SeedSequence(seed).spawn(5)
    train_p, held_p = pd.TRAIN[: cfg["n_train"]], pd.HELDOUT[: cfg["n_heldout"]]
    train_t = [pd.make_task(p, num_envs=cfg["num_envs"]) for p in train_p]
    held_t = [pd.make_task(p, num_envs=cfg["num_envs"]) for p in held_p]
    K0, tried, Ks, rows, stop = training_stage(cfg, train_t, rng_k0, rng_train, cache)
    K = Ks[-1]
    curves = {"train": st.linearized_ratios(train_p, Ks), "heldout": st.linearized_ratios(held_p, Ks)}
    sim_rngs = np.random.default_rng(rng_sim).spawn(len(held_p))
    sim = cfg["simulate"]
    per = []
    for p, task, r in zip(held_p, held_t, sim_rngs, strict=True):
        s = pd.linearized(p)
        K_lqr = lqr.optimal_gain(s)[0]
        gains = {"K0": K0, "meta": K, "lqr": K_lqr}
        per.append(
            {
                "name": p.name, "m": p.m, "l": p.l, "g": p.g, "K_lqr": K_lqr,
                "rho_lin": {k: lqr.spectral_radius(s, G) for k, G in gains.items()},
                "ratio_lin": {k: float(st.linearized_ratios([p], [G])[0, 0]) for k, G in gains.items()},
                "sim": {
                    k: st.simulate_policy(task, G, rollouts=sim["rollouts"], horizon=sim["horizon"], rng=r)
                    for k, G in gains.items()
                },
                "theta": st.theta_samples(task, K, n=sim["theta_samples"], horizon=sim["horizon"], rng=r),
            }
        )
    idc = cfg["identify"]
    ident = identify_tasks(
        held_t, rollouts=idc["rollouts"], horizon=idc["horizon"], input_noise=idc["input_noise"],
        confidence=idc["confidence"], gain=K0, rng=np.random.default_rng(rng_id),
    )
    eps = [r.eps for r in ident.records]
    conf = [r.confidence for r in ident.records]
    flags = [bool(r.diagnostics is not None and r.diagnostics.flagged) for r in ident.records]
    margins = robust_margins(ident.models, K, eps, conf, flags)
    cert = certify_robust_stabilizer(
        ident.models, eps, conf, flagged=flags, gain=K, rng=np.random.default_rng(rng_cert)
    )
    given = cert.given or {}
    for row, model, rec, m, p in zip(per, ident.models, ident.records, margins, held_p, strict=True):
        s = pd.linearized(p)
        row["identification"] = {
            "eps": rec.eps, "confidence": rec.confidence, "samples": rec.samples,
            "error_vs_jacobian": float(np.linalg.norm(np.hstack([model.A - s.A, model.B - s.B]), 2)),
            "flagged": bool(rec.diagnostics is not None and rec.diagnostics.flagged),
            "radius": m.radius, "margin": m.margin, "hinf": m.hinf, "rho_identified": m.rho,
            "circle_gain": m.circle_gain, "refuted": m.refuted,
        }
    return {
        "K0": K0, "K0_grid": tried, "K_meta": K, "iterates": Ks, "history": rows, "stop_reason": stop,
        "curves": curves, "heldout": per, "identification_warnings": list(ident.warnings),
        "joint_confidence": ident.confidence,
        "meta_gain_verdict": given.get("status"),
        "meta_gain_confidence": given.get("confidence"),
        "meta_gain_message": given.get("message"),
        "robust_check": cert.to_dict(),
        "train_params": [vars(p) for p in train_p], "heldout_params": [vars(p) for p in held_p],
    }


def plot(data: dict[str, Any]) -> Any:
    import matplotlib.pyplot as plt
    import numpy as np

    C.set_style()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.2))
    ax = axes[0, 0]
    R = C.as_float_array([v for row in data["curves"]["train"] for v in row]).reshape(
        len(data["curves"]["train"]), -1
    )
    n = np.arange(R.shape[0])
    ax.plot(n, R.mean(axis=1), label="training: mean", **C.style(0, markers=False))
    ax.fill_between(n, R.min(axis=1), R.max(axis=1), color=C.SERIES[0]["color"], alpha=0.15)
    H = C.as_float_array([v for row in data["curves"]["heldout"] for v in row]).reshape(R.shape[0], -1)
    top = 3.0
    for i, name in enumerate(h["name"] for h in data["heldout"]):
        col = H[:, i]
        ok = np.isfinite(col)
        st = C.style(i + 1, markers=False)
        ax.plot(n, np.where(ok, np.minimum(col, top), np.nan), lw=0.9, label=f"held-out {name}", **st)
        if (~ok).any():
            ax.plot(n[~ok], np.full((~ok).sum(), top), "x", color=st["color"], ms=4)
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set(xlabel="meta-iteration n", ylabel="J_i(K_n) / J_i* (linearized)", ylim=(0.95, top * 1.05),
           title="(a) iterates on the linearized models (x at top: unstable)")
    ax.legend(fontsize=7, ncol=2)

    ax = axes[0, 1]
    held = data["heldout"]
    x = np.arange(len(held))
    for j, (key, label) in enumerate((("K0", "K0 (grid)"), ("meta", "meta-gain"), ("lqr", "per-task LQR"))):
        v = [h["sim"][key]["mean_cost"] for h in held]
        e = [2 * h["sim"][key]["cost_se"] for h in held]
        ax.bar(x + (j - 1) * 0.27, v, 0.27, yerr=e, label=label, color=C.SERIES[j]["color"],
               hatch=C.HATCHES[j], edgecolor="white", capsize=2)
    ax.set_xticks(x, [h["name"] for h in held])
    ax.set(ylabel="mean stage cost (simulated, +-2 SE)", title="(b) held-out pendulums, Gymnasium rollouts")
    ax.legend()

    ax = axes[1, 0]
    for i, h in enumerate(held):
        for j, th in enumerate(h["theta"]):
            t = 0.05 * np.arange(len(th))
            ax.plot(t, th, lw=0.8, label=h["name"] if j == 0 else None, **C.style(i, markers=False))
    ax.set(xlabel="time (s)", ylabel="theta (rad)", title="(c) angle under the meta-gain (held-out)")
    ax.legend(ncol=2)

    ax = axes[1, 1]
    eps = [h["identification"]["eps"] for h in held]
    rad = [h["identification"]["radius"] for h in held]
    ax.bar(x - 0.2, eps, 0.4, label="identification bound eps_i", color=C.SERIES[1]["color"])
    ax.bar(x + 0.2, rad, 0.4, label="small-gain radius 1/||H_i||", color=C.SERIES[2]["color"], hatch="//",
           edgecolor="white")
    ax.set_xticks(x, [h["name"] for h in held])
    conf = data["meta_gain_confidence"]
    ax.set(ylabel="||[dA, dB]||_2",
           title=f"(d) from data: meta-gain {data['meta_gain_verdict']}"
           + (f" (confidence {conf:.4g})" if conf is not None else ""))
    for i, h in enumerate(held):
        idn = h["identification"]
        notes = [f"rho(Ah-BhK) = {idn['rho_identified']:.3g}"] if idn["radius"] == 0 else []
        notes += ["refuted"] if idn["refuted"] else []
        notes += ["residuals flagged"] if idn["flagged"] else []
        if notes:
            ax.annotate("\n".join(notes), (i, eps[i]), xytext=(0, 4), textcoords="offset points",
                        ha="center", va="bottom", fontsize=7)
    C.log_axis(ax)
    ax.legend()
    fig.tight_layout()
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    cache = None if args.quick else Path(args.out) / "sweeps" / f"{NAME}-seed{args.seed}" / "train.json"
    data = compute(cfg, int(args.seed), cache)
    fig = plot(data)
    png, js = C.save(fig, args, NAME, config=cfg, data=data, seconds=timer.seconds)
    print(f"wrote {png} and {js} ({timer.seconds:.1f} s)")
    for h in data["heldout"]:
        idn = h["identification"]
        print(
            f"{h['name']}: rho_lin {h['rho_lin']['meta']:.3f}, J/J* {h['ratio_lin']['meta']:.3f}, "
            f"sim {h['sim']['meta']['mean_cost']:.3g} vs LQR {h['sim']['lqr']['mean_cost']:.3g}, "
            f"balanced {h['sim']['meta']['balanced']}, eps {idn['eps']:.3g} radius {idn['radius']:.3g}"
        )
    print(f"meta-gain from data: {data['meta_gain_verdict']}: {data['meta_gain_message']}")
    print(f"best candidate: {data['robust_check']['status']}: {data['robust_check']['message']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
