"""Benchmark: are ``lqr-meta check``'s recommended steps descent steps for exact MAML? (issue 19)

For every bundled example (:func:`lqr_meta_analysis.examples.names`) and generated sets
``similar_systems(d, k, 5, spread=0.25)`` at ``(d, k) = (2, 2), (3, 2), (20, 10)`` (three sets
each, from streams of the root seed that were not used while designing the rule:
``SeedSequence(root_seed, spawn_key=(size index, replicate))``), this script runs
:func:`lqr_meta_analysis.certify.check_meta_learnability` (``CheckOptions.quick()``, ``rng=0``) and
then 60 iterations of exact MAML with a fixed step from the witness gain ``K0``,

    K <- K - alpha grad L(K)      (``maml.meta_gradient``, ``maml.meta_objective``; no trainer)

at the recommended ``(alpha, eta)`` and, for comparison, at the old rule ``alpha = 0.9 x the
stability limit`` (``recommended.alpha_limit``, the exact directional radius along
``-grad L(K0)``) with the same ``eta``. Reported per set: ``L(K0)``, ``L`` after 60 iterations,
``L_stat``, ``L`` at a stationary point found by check's own routine
(:func:`lqr_meta_analysis.certify.stationary.check_stationary_point`, the Assumption 1.2 check)
from the witness *at the run's eta* (30 s budget; column ``sp``: certified or inconclusive) --
check's ``stationary_point`` itself is computed at check's ``--eta`` (1e-5): a different objective
when the recommended eta differs, and undefined where 1e-5 is above the eta limit (the generated
(20, 10) sets), so it is recorded (``check_stationary_point``) but not used -- whether ``L``
decreased at every iteration (a change at rounding level, ``1e-12 |L|``, once converged counts as
no rise), and the
fraction of the way travelled ``(L(K0) - L_60) / (L(K0) - L_stationary)`` (the issue's target:
>= 0.5, with descent at every iteration; an inconclusive stationary point is not the minimum, so
a fraction above 1 can occur). A run that leaves the stabilizing set (``K`` or an adapted gain) stops there
("diverged", ``L = inf``).

Run: ``python experiments/bench_steps.py [--quick] [--seed 0] [--out paper_figs]``.
Writes ``<out>/bench_steps.json`` and ``<out>/bench_steps.png``.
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

NAME = "bench_steps"
FULL: dict[str, Any] = {
    "examples": "all",
    "sizes": [[2, 2], [3, 2], [20, 10]],
    "sets_per_size": 3,
    "n_systems": 5,
    "spread": 0.25,
    "iterations": 60,
    "check_rng": 0,
    "stationary_budget": 30.0,
    "target_fraction": 0.5,
}
QUICK: dict[str, Any] = {**FULL, "examples": ["paper-1x1", "paper-2x2"], "sizes": [[2, 2]],
                         "sets_per_size": 1, "stationary_budget": 5.0}
#: A change of L below this times |L| is rounding (a converged run stalls there; not a rise).
ROUNDING_RTOL = 1e-12


def exact_maml(S: Any, K0: Any, alpha: float, eta: float, iterations: int) -> list[float]:
    """``L(K_0), ..., L(K_n)`` of the fixed-step exact MAML iteration (``inf`` and stop when an
    iterate or an adapted gain is not stabilizing)."""
    from lqr_meta_analysis.errors import NotStabilizingError
    from lqr_meta_analysis.maml import meta_gradient, meta_objective

    K = K0
    L = [meta_objective(S, K, eta)]
    for _ in range(iterations):
        K = K - alpha * meta_gradient(S, K, eta)
        try:
            L.append(meta_objective(S, K, eta))
        except NotStabilizingError:
            L.append(math.inf)
            break
    return L


def summarize(L: list[float], L0: float, L_stat: float | None, iterations: int) -> dict[str, Any]:
    finite = all(math.isfinite(v) for v in L)
    pairs = list(zip(L, L[1:], strict=False))
    rounding = [abs(b - a) <= ROUNDING_RTOL * abs(a) for a, b in pairs]
    # "lowers L every iteration": a strict decrease, or a change at rounding level once converged
    decreased = finite and len(L) == iterations + 1 and all(b < a or z for (a, b), z in zip(pairs, rounding,
                                                                                           strict=True))
    frac = None
    if L_stat is not None and L0 - L_stat > ROUNDING_RTOL * abs(L0):
        frac = (L0 - L[-1]) / (L0 - L_stat) if finite else -math.inf
    return {
        "objective": L,
        "final": L[-1],
        "iterations_run": len(L) - 1,
        "diverged": not finite,
        "decreased_every_iteration": decreased,
        "fraction": frac,
        "largest_rise": max((b - a for a, b in pairs), default=0.0),
        "strict_decreases": sum(b < a and not z for (a, b), z in zip(pairs, rounding, strict=True)),
        "first_rounding_iteration": next((n + 1 for n, z in enumerate(rounding) if z), None),
    }


def one_set(label: str, S: Any, cfg: dict[str, Any], origin: dict[str, Any]) -> dict[str, Any]:
    import numpy as np

    from lqr_meta_analysis.certify import CheckOptions, check_meta_learnability
    from lqr_meta_analysis.certify.stationary import check_stationary_point
    from lqr_meta_analysis.errors import NotStabilizingError
    from lqr_meta_analysis.maml import meta_objective

    t0 = time.perf_counter()
    res = check_meta_learnability(S, options=CheckOptions.quick(), rng=cfg["check_rng"])
    check_s = time.perf_counter() - t0
    row: dict[str, Any] = {"set": label, "origin": origin, "d": S.d, "k": S.k, "n_systems": len(S),
                           "verdict": res.verdict, "check_seconds": check_s}
    rec = res.recommended
    if res.witness_gain is None or rec.alpha is None or rec.eta is None:
        row["skipped"] = f"no recommendation: {rec.why}"
        return row
    K0 = np.asarray(res.witness_gain)
    sp = res.stationary_point  # at the check's eta (its --eta, 1e-5), not the run's
    L_check_sp = None
    if sp is not None and sp.K is not None:
        try:
            L_check_sp = meta_objective(S, np.asarray(sp.K), rec.eta)
        except NotStabilizingError:
            L_check_sp = None
    # the reference: check's stationary-point routine from the witness at the run's eta
    ref = check_stationary_point(S, K0, rec.eta, rng=cfg["check_rng"], time_budget=cfg["stationary_budget"])
    moved = ref.K is not None and (ref.iterations > 0 or ref.status == "certified")
    L_stat = ref.objective if moved else None
    limit = rec.alpha_limit
    old_alpha = 0.9 * limit if limit is not None and math.isfinite(limit) else None
    steps = res.lemma1.step_sizes if res.lemma1 is not None else None
    row.update({
        "witness_gain": K0,
        "recommended": rec.to_dict(),
        "alpha_curvature": None if steps is None else steps.alpha_curvature,
        "descent_test": {} if steps is None else steps.descent,
        "check_eta": res.eta,
        "check_stationary_point": None if sp is None else {
            "status": sp.status, "grad_norm": sp.grad_norm, "eta": sp.eta,
            "objective_at_check_eta": sp.objective, "objective_at_run_eta": L_check_sp,
            "message": sp.message},
        "stationary": {"status": ref.status, "grad_norm": ref.grad_norm, "iterations": ref.iterations,
                       "eta": ref.eta, "objective": ref.objective, "seconds": ref.seconds,
                       "message": ref.message},
        "old_alpha": old_alpha,
    })
    t1 = time.perf_counter()
    L_new = exact_maml(S, K0, rec.alpha, rec.eta, cfg["iterations"])
    row["new"] = summarize(L_new, L_new[0], L_stat, cfg["iterations"])
    if old_alpha is not None:
        L_old = exact_maml(S, K0, old_alpha, rec.eta, cfg["iterations"])
        row["old"] = summarize(L_old, L_old[0], L_stat, cfg["iterations"])
    row["run_seconds"] = time.perf_counter() - t1
    row["L0"] = L_new[0]
    row["L_stationary"] = L_stat
    frac = row["new"]["fraction"]
    # the witness already stationary (L(K0) = L_stat to rounding): nothing to travel
    L0 = row["L0"]
    row["already_stationary"] = (ref.status == "certified" and L_stat is not None
                                 and abs(L0 - L_stat) <= ROUNDING_RTOL * abs(L0))
    row["meets_target"] = bool(row["new"]["decreased_every_iteration"]
                               and ((frac is not None and frac >= cfg["target_fraction"])
                                    or row["already_stationary"]))
    return row


def _sets(cfg: dict[str, Any], root_seed: int, key_offset: int = 0):
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.generate import similar_systems

    names = examples.names() if cfg["examples"] == "all" else list(cfg["examples"])
    for name in names:
        yield name, examples.load(name), {"example": name}
    for j, (d, k) in enumerate(cfg["sizes"]):
        for i in range(cfg["sets_per_size"]):
            ss = np.random.SeedSequence(root_seed, spawn_key=(key_offset + j, i))
            S = similar_systems(d, k, cfg["n_systems"], spread=cfg["spread"], rng=np.random.default_rng(ss),
                                name=f"gen-{d}x{k}-{i}")
            origin = {"similar_systems": [d, k, cfg["n_systems"]], "spread": cfg["spread"],
                      "seed_sequence": {"entropy": root_seed, "spawn_key": [key_offset + j, i]}}
            yield f"gen-{d}x{k}-{i}", S, origin


def _fmt(x: Any, spec: str = ".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return format(x, spec)


def table(rows: list[dict[str, Any]]) -> str:
    head = (f"{'set':18s} {'d,k':>6s} {'alpha':>9s} {'old':>9s} {'eta':>9s} {'L(K0)':>9s} {'L_60':>9s} "
            f"{'L_stat':>9s} {'sp':>4s} {'desc':>4s} {'frac':>6s} | {'L_60 old':>9s} {'desc':>4s} "
            f"{'frac':>6s} | ok")
    out = [head, "-" * len(head)]
    for r in rows:
        if "skipped" in r:
            out.append(f"{r['set']:18s} {r['d']},{r['k']:<4d} skipped: {r['skipped'][:80]}")
            continue
        n, o = r["new"], r.get("old") or {}
        dk = f"{r['d']},{r['k']}"
        out.append(
            f"{r['set']:18s} {dk:>6s} {_fmt(r['recommended']['alpha'], '.3g'):>9s} "
            f"{_fmt(r['old_alpha'], '.3g'):>9s} {_fmt(r['recommended']['eta'], '.3g'):>9s} "
            f"{_fmt(r['L0']):>9s} {_fmt(n['final']):>9s} {_fmt(r['L_stationary']):>9s} "
            f"{'cert' if (r['stationary'] or {}).get('status') == 'certified' else 'inc':>4s} "
            f"{_fmt(n['decreased_every_iteration']):>4s} "
            f"{_fmt(n['fraction'], '.3f'):>6s} | {_fmt(o.get('final')):>9s} "
            f"{_fmt(o.get('decreased_every_iteration')):>4s} {_fmt(o.get('fraction'), '.3f'):>6s} | "
            f"{_fmt(r['meets_target'])}"
        )
    return "\n".join(out)


def plot(rows: list[dict[str, Any]]) -> Any:
    import matplotlib.pyplot as plt
    import numpy as np

    C.set_style()
    done = [r for r in rows if "new" in r]
    ncol = min(5, max(1, len(done)))
    nrow = max(1, math.ceil(len(done) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.0 * ncol, 2.4 * nrow), squeeze=False)
    for ax in axes.ravel()[len(done):]:
        ax.axis("off")
    for ax, r in zip(axes.ravel(), done, strict=False):
        L0, Ls = r["L0"], r["L_stationary"]
        ref = Ls if Ls is not None else min(r["new"]["objective"])
        scale = max(L0 - ref, 1e-300)
        for i, (key, label) in enumerate((("new", "recommended alpha"), ("old", "0.9 x stability limit"))):
            if key not in r:
                continue
            gap = (C.as_float_array(r[key]["objective"]) - ref) / scale
            gap = np.where(np.isfinite(gap), np.clip(gap, 1e-6, 1e3), 1e3)
            ax.plot(np.arange(len(gap)), gap, label=label, **C.style(i, markevery=10))
        ax.axhline(0.5, color="#777777", linewidth=0.8, linestyle=":")
        ax.set_yscale("log")
        ax.set_title(f"{r['set']} ({r['d']}x{r['k']})", fontsize=8)
        ax.set_xlabel("iteration", fontsize=8)
        ax.set_ylabel("(L - L_stat) / (L0 - L_stat)", fontsize=7)
    axes.ravel()[0].legend(fontsize=6)
    fig.suptitle("Exact MAML at check's recommended alpha vs 0.9 x the stability limit "
                 "(gap to the stationary point at the run's eta; dotted: half way; top: diverged)",
                 fontsize=9)
    fig.tight_layout()
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    from threadpoolctl import threadpool_limits

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    rows: list[dict[str, Any]] = []
    with threadpool_limits(1):
        for label, S, origin in _sets(cfg, int(args.seed)):
            row = one_set(label, S, cfg, origin)
            rows.append(row)
            n = row.get("new") or {}
            print(f"{label:18s} ({row['d']},{row['k']}): check {row['check_seconds']:.1f} s, "
                  f"alpha {_fmt((row.get('recommended') or {}).get('alpha'), '.3g')} "
                  f"(old {_fmt(row.get('old_alpha'), '.3g')}), "
                  f"descent {_fmt(n.get('decreased_every_iteration'))}, "
                  f"fraction {_fmt(n.get('fraction'), '.3f')}", flush=True)
    print()
    print(table(rows))
    done = [r for r in rows if "new" in r]
    summary = {
        "sets": len(rows),
        "with_recommendation": len(done),
        "meet_target": sum(r["meets_target"] for r in done),
        "descend_every_iteration": sum(r["new"]["decreased_every_iteration"] for r in done),
        "old_rule_descends_every_iteration": sum(bool((r.get("old") or {}).get("decreased_every_iteration"))
                                                 for r in done),
        "old_rule_diverged": sum(bool((r.get("old") or {}).get("diverged")) for r in done),
        "failures": [r["set"] for r in done if not r["meets_target"]],
    }
    print(f"\n{summary['meet_target']}/{summary['with_recommendation']} sets: descent at every iteration and "
          f">= {cfg['target_fraction']:g} of the way to the stationary point (check's routine at the run's "
          f"eta) in {cfg['iterations']} "
          f"iterations; the old rule (0.9 x stability limit) descends on "
          f"{summary['old_rule_descends_every_iteration']} and diverges on {summary['old_rule_diverged']}. "
          f"Failures: {summary['failures'] or 'none'}")
    fig = plot(rows)
    notes = ("Exact MAML with a fixed step from the check's witness gain; 'old' is 0.9 x the stability limit "
             "(the recommendation before issue 19) at the same eta. L_stationary is L at check's stationary "
             "point evaluated at the run's eta.")
    C.save(fig, args, NAME, config=cfg, data={"rows": rows, "summary": summary, "table": table(rows)},
           seconds=timer.seconds, notes=notes)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
