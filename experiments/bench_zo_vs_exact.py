"""Benchmark: does zeroth-order MAML from rollouts track exact MAML at check's steps? (issue 19)

For every bundled example with a certified verdict and generated sets
``similar_systems(d, k, 5, spread=0.25)`` at ``(d, k) = (2, 2), (3, 2), (20, 10)`` (streams
``SeedSequence(root_seed, spawn_key=(100 + size index, replicate))``, not used while designing any
rule), the script runs :func:`lqr_meta_analysis.certify.check_meta_learnability`
(``CheckOptions.quick()``) and takes its witness ``K0`` and the recommended steps there (``r``,
``eta``, ``alpha``; as :mod:`bench_steps`: check's recommended start is already near the minimum
of the mean cost, and from there the decrease of ``L`` is too small to score). From ``K0`` it runs,
for ``iterations`` iterations of :func:`lqr_meta_analysis.learning.trainer.meta_step` (the trainer's
own iteration, streams ``iteration_rng(seed, n)``):

``maml``
    exact MAML (the reference; Armijo backtracking, which never triggers at a descent step);
``zo2-auto``
    Algorithm 2 with two-point estimates and ``steps = "auto"`` (r, eta, alpha, D, M from a probe at
    ``K0`` on models *identified from rollouts*, :func:`~lqr_meta_analysis.learning.steps.choose_steps`);
``zo_hf``
    the Hessian-free zeroth-order MAML estimate
    (:func:`~lqr_meta_analysis.learning.hessian_free.estimate_meta_gradient_hf`; orthogonal frames,
    ``M = D = 4 dk``, common random numbers) at check's steps;
``zo_hf-v``
    the same with ``M = D = 8 dk``, the finite-difference step ``r / 4`` and ``variance_step`` (the
    step of each iteration shrunk by ``(||g_hat||^2 - V) / ||g_hat||^2``, ``V`` the estimate's own
    variance);
``zo_hf-vl``
    ``zo_hf-v`` with the rollout horizon from the contraction: the shortest ``l >= 50`` with
    ``(1 + rho^2) / (l (1 - rho^2)) <= 0.1``, ``rho`` the slowest closed loop at ``K0`` of models
    *identified from rollouts* (:func:`~lqr_meta_analysis.learning.steps.choose_horizon`), and
    ``zo_hf-v``'s budget of queries split between ``M`` and ``D`` by
    :func:`~lqr_meta_analysis.learning.steps.hf_sample_sizes` (``M`` the fewest frames whose
    noise moves an adapted gain by <= 0.1 r, ``D`` the rest; a probe at ``K0``); the
    identification's and the probe's rollouts are counted;
``zo_hf-vln``
    ``zo_hf-vl`` with the sample size grown during training by the norm test (``adaptive_samples``:
    Byrd, Chin, Nocedal, Wu 2012, eq. (3.9), (3.12), ``theta = 0.5``, the trainer's default):
    after each iteration ``D_{n+1} = max(D_n, v_n / (theta^2 ||g_hat_n||^2))`` in whole frames,
    ``v_n`` the estimate's own per-sample variance, capped at 10 times the split's ``D``; the
    rollouts at each ``D_n`` are counted;
``zo_hf-auto``
    method ``zo_hf`` with ``steps = "auto"`` (orthogonal frames, common random numbers): the
    ``zo_hf-vln`` recipe assembled by :func:`~lqr_meta_analysis.learning.steps.choose_steps`,
    but with ``r``, ``eta`` and ``alpha`` from check's rule on models *identified from rollouts*
    around ``K0`` (not check's recommendation on the true models), ``hvp_step = r / 4`` of that
    ``r``, and a trust fraction 0.5 (inactive without ``iterate_check = "data"``); the probe's
    rollouts are counted;
``zo-paper``
    the paper's Algorithm 2 (one-point, ``D = M = 100``) at check's steps.

Each ZO run is scored by ``L`` (:func:`lqr_meta_analysis.maml.meta_objective`) at *check's* ``eta``
on the true models after every iteration: the fraction of exact MAML's decrease
``(L(K0) - L(K_n)) / (L(K0) - L_maml(K_60))`` reached at the end (target >= 0.9), whether the run
ever ended on a gain that destabilizes a system (target: never), and the cumulative rollouts at the
first iteration that reached 90 % (``None``: not within the run), and the simulated time steps
(rollouts x horizon) to it. The exact diagnostics never influence the ZO iterates.

Run: ``python experiments/bench_zo_vs_exact.py [--quick] [--seed 0] [--out paper_figs]
[--only SET ...] [--methods METHOD ...]`` (``--only``: the sets with these labels; ``--methods``:
these ZO runs instead of the configured ones).
Writes ``<out>/bench_zo_vs_exact.json`` and ``<out>/bench_zo_vs_exact.png``.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "bench_zo_vs_exact"
#: The ZO runs: label -> TrainConfig fields (alpha, eta, radius: check's, unless steps = "auto").
METHODS: dict[str, dict[str, Any]] = {
    "zo2-auto": {"method": "zo2", "steps": "auto"},
    "zo_hf": {"method": "zo_hf", "directions": "orthogonal", "common_noise": 1000},  # M = D = 4 dk (below)
    "zo_hf-v": {"method": "zo_hf", "directions": "orthogonal", "common_noise": 1000, "variance_step": True},
    "zo_hf-vl": {"method": "zo_hf", "directions": "orthogonal", "common_noise": 1000, "variance_step": True,
                 "horizon_tolerance": 0.1, "split_budget": True},  # these two: not TrainConfig fields here
    "zo_hf-vln": {"method": "zo_hf", "directions": "orthogonal", "common_noise": 1000, "variance_step": True,
                  "adaptive_samples": True, "horizon_tolerance": 0.1, "split_budget": True},
    "zo_hf-auto": {"method": "zo_hf", "steps": "auto", "directions": "orthogonal", "common_noise": 1000},
    "zo-paper": {"method": "zo", "num_meta_samples": 100, "num_inner_samples": 100},
}
FULL: dict[str, Any] = {
    "examples": "all",
    "sizes": [[2, 2], [3, 2], [20, 10]],
    "sets_per_size": 2,
    "n_systems": 5,
    "spread": 0.25,
    "iterations": 60,
    "methods": list(METHODS),
    "only": None,  # or a list of set labels
    "paper_max_d": 3,  # zo-paper (D = M = 100) only up to this d: 2e5 rollouts per iteration at 20x10
    "target_fraction": 0.9,
    "train_seed": 7,
}
QUICK: dict[str, Any] = {
    **FULL,
    "examples": ["paper-2x2"],
    "sizes": [[2, 2]],
    "sets_per_size": 1,
    "iterations": 8,
    "methods": ["zo2-auto", "zo_hf"],
}


def _L(S: Any, K: Any, eta: float) -> float:
    from lqr_meta_analysis.errors import NotStabilizingError
    from lqr_meta_analysis.maml import meta_objective

    try:
        return float(meta_objective(S, K, eta))
    except NotStabilizingError:
        return math.inf


def run(
    S: Any,
    K0: Any,
    cfg: Any,
    eta_check: float,
    iterations: int,
    *,
    horizon_tolerance: float = 0.0,
    split_budget: bool = False,
) -> dict[str, Any]:
    """``iterations`` trainer iterations from ``K0``: L at check's eta after each, rollouts, stop;
    ``horizon_tolerance > 0``: the horizon from
    :func:`~lqr_meta_analysis.learning.steps.choose_horizon`; ``split_budget``: ``D, M`` from
    :func:`~lqr_meta_analysis.learning.steps.hf_sample_sizes`."""
    import numpy as np

    from lqr_meta_analysis.learning.diagnostics import exact_reference
    from lqr_meta_analysis.learning.steps import choose_horizon, choose_steps, hf_sample_sizes
    from lqr_meta_analysis.learning.trainer import _STEPS_KEY, TrainState, _key_rng, iteration_rng, meta_step
    from lqr_meta_analysis.tasks import as_task_set

    T = as_task_set(S)
    reference = exact_reference(T)
    t0 = time.perf_counter()
    steps, stream = None, _key_rng(cfg.seed, _STEPS_KEY)
    if cfg.steps == "auto":
        choice = choose_steps(T, K0, cfg, rng=_key_rng(cfg.seed, _STEPS_KEY))
        cfg, steps = choice.apply(cfg), choice.to_dict()
    elif horizon_tolerance > 0:  # only the horizon, from models identified around K0
        horizon = choose_horizon(T, K0, cfg, tolerance=horizon_tolerance, rng=stream)
        cfg, steps = cfg.replace(horizon=horizon.horizon), horizon.to_dict()
    if split_budget:
        sizes = hf_sample_sizes(T, K0, cfg, rng=stream.spawn(1)[0])
        cfg = cfg.replace(num_meta_samples=sizes.num_meta_samples, num_inner_samples=sizes.num_inner_samples)
        spent = (steps or {}).get("probe_rollouts", 0) + sizes.probe_rollouts
        steps = {"horizon": steps, "sample_sizes": sizes.to_dict(), "probe_rollouts": spent}
    state = TrainState(K=np.asarray(K0, dtype=float))
    L, rollouts, unstable = [_L(S, state.K, eta_check)], [steps["probe_rollouts"] if steps else 0], False
    sizes = []  # D_n of each estimate
    for n in range(iterations):
        state, row = meta_step(
            T, state, cfg.replace(record_exact=False), iteration_rng(cfg.seed, n), reference=reference
        )
        L.append(_L(S, state.K, eta_check))
        rollouts.append(rollouts[-1] + int(row["rollouts"]))
        sizes.append(row.get("meta_samples", cfg.num_meta_samples))
        unstable |= any(max(abs(np.linalg.eigvals(s.A - s.B @ state.K))) >= 1 for s in S)
        if state.stop_reason is not None:
            break
    return {
        "L": L,
        "cumulative_rollouts": rollouts,
        "meta_samples": sizes,
        "stop_reason": state.stop_reason,
        "message": state.message,
        "ended_unstable": bool(unstable),
        "seconds": time.perf_counter() - t0,
        "steps": None if steps is None else {k: v for k, v in steps.items() if k != "why"},
        "config": {
            k: getattr(cfg, k)
            for k in (
                "method",
                "alpha",
                "eta",
                "radius",
                "num_meta_samples",
                "num_inner_samples",
                "directions",
                "common_noise",
                "horizon",
            )
        },
    }


def score(
    L: list[float], L0: float, decrease: float, rollouts: list[int], target: float, horizon: int
) -> dict[str, Any]:
    """The fraction of exact MAML's decrease reached at the end, and the rollouts (and simulated
    steps, rollouts x ``horizon``) to ``target`` of it."""
    frac = [(L0 - x) / decrease if decrease > 0 and math.isfinite(x) else -math.inf for x in L]
    first = next((i for i, f in enumerate(frac) if f >= target), None)
    return {
        "fraction": frac[-1],
        "rollouts_to_target": None if first is None else rollouts[first],
        "steps_to_target": None if first is None else rollouts[first] * horizon,
        "iterations_to_target": first,
    }


def one_set(label: str, S: Any, cfg: dict[str, Any], origin: dict[str, Any]) -> dict[str, Any]:
    import numpy as np

    from lqr_meta_analysis.certify import CheckOptions, check_meta_learnability
    from lqr_meta_analysis.learning.config import TrainConfig

    t0 = time.perf_counter()
    res = check_meta_learnability(S, options=CheckOptions.quick(), rng=0)
    row: dict[str, Any] = {
        "set": label,
        "origin": origin,
        "d": S.d,
        "k": S.k,
        "verdict": res.verdict,
        "check_seconds": time.perf_counter() - t0,
    }
    rec, K0 = res.recommended, res.witness_gain
    if K0 is None or rec.alpha is None or rec.eta is None or rec.r is None:
        row["skipped"] = f"no recommendation: {rec.why}"
        return row
    K0 = np.asarray(K0, dtype=float)
    row.update({"alpha": rec.alpha, "eta": rec.eta, "r": rec.r})
    base = TrainConfig(
        alpha=rec.alpha,
        eta=rec.eta,
        radius=rec.r,
        iterations=cfg["iterations"],
        seed=cfg["train_seed"],
        tolerance=0.0,
    )
    exact = run(S, K0, base.replace(method="maml"), rec.eta, cfg["iterations"])
    L0, Lend = exact["L"][0], exact["L"][-1]
    decrease = L0 - Lend
    row["maml"] = exact | {
        "decreased_every_iteration": all(b <= a for a, b in zip(exact["L"], exact["L"][1:], strict=False))
    }
    for name in cfg["methods"]:
        fields = dict(METHODS[name])
        rules = {key: fields.pop(key) for key in ("horizon_tolerance", "split_budget") if key in fields}
        if name == "zo-paper" and S.d > cfg["paper_max_d"]:
            continue
        if name == "zo_hf":  # four orthogonal frames per gradient estimate
            fields = fields | {"num_meta_samples": 4 * S.d * S.k, "num_inner_samples": 4 * S.d * S.k}
        if name.startswith("zo_hf-v"):  # eight frames (batch-means variance: 7 degrees of freedom)
            n = 8 * S.d * S.k
            fields = fields | {"num_meta_samples": n, "num_inner_samples": n, "hvp_step": rec.r / 4}
        out = run(S, K0, base.replace(**fields), rec.eta, cfg["iterations"], **rules)
        rollouts, horizon = out["cumulative_rollouts"], out["config"]["horizon"]
        row[name] = out | score(out["L"], L0, decrease, rollouts, cfg["target_fraction"], horizon)
    return row


def _sets(cfg: dict[str, Any], root_seed: int):
    """The bundled examples and the generated sets of :func:`bench_steps._sets`, from the streams
    ``spawn_key = (100 + size index, replicate)`` (not those bench_steps used)."""
    from experiments.bench_steps import _sets as sets

    only = cfg.get("only")
    for label, S, origin in sets(cfg, root_seed, key_offset=100):
        if only is None or label in only:
            yield label, S, origin


def _fmt(x: Any, spec: str = ".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x, spec) if isinstance(x, int | float) else str(x)


def table(rows: list[dict[str, Any]], methods: Sequence[str]) -> str:
    head = f"{'set':18s} {'(d,k)':7s} {'maml dL':>9s} " + " ".join(
        f"{m + ' frac':>14s} {'rollouts90':>11s}" for m in methods
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        if "maml" not in r:
            lines.append(f"{r['set']:18s} ({r['d']},{r['k']})  skipped: {r.get('skipped', '')[:60]}")
            continue
        L = r["maml"]["L"]
        cells = []
        for m in methods:
            x = r.get(m)
            cells.append(
                f"{'-':>14s} {'-':>11s}"
                if x is None
                else f"{_fmt(x['fraction'], '.3f'):>14s} {_fmt(x['rollouts_to_target']):>11s}"
            )
        lines.append(f"{r['set']:18s} ({r['d']},{r['k']})  {L[0] - L[-1]:9.4g} " + " ".join(cells))
    return "\n".join(lines)


def budget_table(rows: list[dict[str, Any]], methods: Sequence[str]) -> str:
    """Rollouts and simulated steps (rollouts x horizon) to 90 % of exact MAML's decrease, and the
    horizon, per method; ``x paper``: ``zo-paper``'s rollouts over the method's (where both got there)."""
    head = f"{'set':22s} " + " ".join(f"{m + ' l':>12s} {'rollouts90':>10s} {'steps90':>9s} {'x paper':>7s}"
                                      for m in methods)
    lines = [head, "-" * len(head)]
    for r in rows:
        if "maml" not in r:
            continue
        paper = (r.get("zo-paper") or {}).get("rollouts_to_target")
        cells = []
        for m in methods:
            x = r.get(m) or {}
            n = x.get("rollouts_to_target")
            ratio = paper / n if paper and n else None
            cells.append(f"{_fmt((x.get('config') or {}).get('horizon')):>12s} {_fmt(n):>10s} "
                         f"{_fmt(x.get('steps_to_target')):>9s} {_fmt(ratio, '.3g'):>7s}")
        lines.append(f"{r['set']:22s} " + " ".join(cells))
    return "\n".join(lines)


#: Bars below this fraction are drawn at it, with their value written under them.
FLOOR = -0.5


def plot(rows: list[dict[str, Any]], methods: Sequence[str]) -> Any:
    import matplotlib.pyplot as plt

    done = [r for r in rows if "maml" in r]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(done) + 2), 3.6))
    width = 0.8 / max(len(methods), 1)
    for j, m in enumerate(methods):
        xs = [i + (j - (len(methods) - 1) / 2) * width for i in range(len(done))]
        fractions = [(r.get(m) or {}).get("fraction", math.nan) for r in done]
        ys = [max(f, FLOOR) for f in fractions]
        ax.bar(
            xs,
            ys,
            width=width,
            label=m,
            **{k: v for k, v in C.style(j, markers=False).items() if k == "color"},
        )
        for x, f in zip(xs, fractions, strict=True):  # a clipped bar shows its value
            if f < FLOOR:
                ax.annotate(f"{f:.2g}", (x, FLOOR), xytext=(0, 2), textcoords="offset points",
                            ha="center", va="bottom", fontsize=6, color="white")
    ax.axhline(0.9, color="k", lw=0.8, ls="--")
    ax.set_xticks(range(len(done)))
    ax.set_xticklabels([r["set"] for r in done], rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("fraction of exact MAML's decrease of L")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    from threadpoolctl import threadpool_limits

    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--only", nargs="+", metavar="SET", help="run only the sets with these labels")
    p.add_argument("--methods", nargs="+", choices=list(METHODS), help="these ZO runs (default: all)")
    args = C.parse(p, argv, __file__)
    timer, cfg = C.Timer(), dict(QUICK if args.quick else FULL)
    if args.only:
        cfg["only"] = list(args.only)
    if args.methods:
        cfg["methods"] = list(args.methods)
    rows: list[dict[str, Any]] = []
    with threadpool_limits(1):
        for label, S, origin in _sets(cfg, int(args.seed)):
            row = one_set(label, S, cfg, origin)
            rows.append(row)
            print(table([row], cfg["methods"]).splitlines()[-1], flush=True)
    print()
    print(table(rows, cfg["methods"]))
    done = [r for r in rows if "maml" in r]
    summary: dict[str, Any] = {"sets": len(rows), "run": len(done)}
    for m in cfg["methods"]:
        ran = [r[m] for r in done if m in r]
        summary[m] = {
            "sets": len(ran),
            "meet_target": sum(
                x["fraction"] >= cfg["target_fraction"] and not x["ended_unstable"] for x in ran
            ),
            "ended_unstable": sum(x["ended_unstable"] for x in ran),
            "median_fraction": float(sorted(x["fraction"] for x in ran)[len(ran) // 2]) if ran else None,
        }
    print()
    print(budget_table(rows, cfg["methods"]))
    print()
    for m in cfg["methods"]:
        s = summary[m]
        print(
            f"{m}: {s['meet_target']}/{s['sets']} sets reach >= {cfg['target_fraction']:g} of exact MAML's "
            f"decrease without a destabilizing iterate (median fraction {_fmt(s['median_fraction'], '.3f')}; "
            f"{s['ended_unstable']} runs touched a destabilizing gain)"
        )
    C.save(
        plot(rows, cfg["methods"]),
        args,
        NAME,
        config=cfg | {"method_fields": METHODS},
        data={"rows": rows, "summary": summary, "table": table(rows, cfg["methods"]),
              "budget_table": budget_table(rows, cfg["methods"])},
        seconds=timer.seconds,
        notes="L at check's eta on the true models after each iteration; the exact diagnostics never "
        "influence the ZO iterates.",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
