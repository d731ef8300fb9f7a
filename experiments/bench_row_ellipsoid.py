"""Benchmark: transitions per task to certify K0 from data, isotropic against row-wise ellipsoids.

For each black-box family (``examples.lagged_pendulum``, ``examples.magnetic_bearing``: five
nonlinear step-function tasks, d = 3, k = 1) and each task, excited rollouts at the family's
``K0`` (``sysid.excited_trajectories``, ``u = -K0 x + 0.1 e``, batches of ``rollouts x horizon``)
are pooled in a data ledger's QR factor (``learning.ledger.TaskData``) and identified
(``learning.ledger.task_identification``, unknown noise, at the per-task confidence of the
first iterate check: ``1 - delta_0 / 5``, ``delta_0 = 0.025``). After every growth of the data by
a factor ``growth``, ``K0`` is certified (``certify.ellipsoid.certify_gain_from_data``, the SDP
for a fixed set, re-checked in numpy) over the isotropic set ``E W E^T <= gamma I`` (the
reference: the certificate before the row-wise sets) and over the row-wise sets
``E W E^T <= diag(beta_j^2 / p_j)`` with ``p`` proportional to ``beta`` and uniform (what
``learning.iterate_check`` now tries after the isotropic one; the same event, no extra failure
probability). Recorded per task: the first pooled size at which each set certifies (None: not
within ``max_transitions``), the final ``beta_j^2`` and whether the certifying set contains the
linearization at the upright/centred equilibrium (the plants are nonlinear: the set is about
the best linear fit at this excitation, so this is information, not a check).

Run: ``python experiments/bench_row_ellipsoid.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "bench_row_ellipsoid"
FULL = {"families": ["lagged_pendulum", "magnetic_bearing"], "tasks": 5, "rollouts": 16, "horizon": 200,
        "growth": 1.25, "max_transitions": 400_000, "input_noise": 0.1}
QUICK = {"families": ["magnetic_bearing"], "tasks": 2, "rollouts": 16, "horizon": 200, "growth": 1.5,
         "max_transitions": 12_800, "input_noise": 0.1}
SETS = ("isotropic", "rows_beta", "rows_uniform")


def _task_run(mod: Any, i: int, cfg: dict[str, Any], rng: Any) -> dict[str, Any]:
    import numpy as np

    from lqr_meta_analysis.certify.ellipsoid import certify_gain_from_data, model_set_from_identification
    from lqr_meta_analysis.learning.iterate_check import iterate_delta
    from lqr_meta_analysis.learning.ledger import TaskData, task_identification
    from lqr_meta_analysis.sysid import excited_trajectories

    task, lin = mod.tasks()[i], mod.linearized()[i]
    d, k = task.d, task.k
    conf = 1.0 - iterate_delta(0, 0.95) / cfg["tasks"]
    data = TaskData(np.zeros((2 * d + k, 2 * d + k)), 0, 0)
    first: dict[str, int | None] = dict.fromkeys(SETS)
    contains: dict[str, bool] = {}
    rows = None
    due = cfg["rollouts"] * cfg["horizon"]
    while data.transitions < cfg["max_transitions"] and any(v is None for v in first.values()):
        x, u, _ = excited_trajectories(task, mod.K0, rollouts=cfg["rollouts"], horizon=cfg["horizon"],
                                       input_noise=cfg["input_noise"], rng=rng)
        data = data.add(np.concatenate([x[:, :-1], u], axis=2).reshape(-1, d + k), x[:, 1:].reshape(-1, d),
                        cfg["rollouts"])
        if data.transitions < due:
            continue
        due = int(due * cfg["growth"])
        ident = task_identification(data, d, confidence=conf)
        if ident is None:
            continue
        rows = ident.record.row_gamma
        weights = {"isotropic": None, "rows_beta": np.sqrt(rows), "rows_uniform": np.ones(d)}
        for key in SETS:
            if first[key] is not None:
                continue
            m = model_set_from_identification(ident.A, ident.B, ident.record, name=task.name,
                                              row_weights=weights[key])
            if certify_gain_from_data([m], mod.K0, prove=False).status == "certified":
                first[key] = data.transitions
                contains[key] = m.contains(lin.A, lin.B)
    return {"task": task.name, "first": first, "row_gamma": rows, "contains_linearization": contains}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the benchmark, print the table, write ``<out>/bench_row_ellipsoid.{png,json}``."""
    import importlib

    import numpy as np

    args, timer, cfg = C.start(__doc__ or "", argv, __file__, FULL, QUICK)
    streams = np.random.SeedSequence(args.seed).spawn(len(cfg["families"]) * cfg["tasks"])
    results: dict[str, list[dict[str, Any]]] = {}
    for f, fam in enumerate(cfg["families"]):
        mod = importlib.import_module(f"lqr_meta_analysis.examples.{fam}")
        results[fam] = []
        for i in range(cfg["tasks"]):
            r = _task_run(mod, i, cfg, np.random.default_rng(streams[f * cfg["tasks"] + i]))
            results[fam].append(r)
            print(f"{fam:18s} {r['task']:8s} " + "  ".join(f"{s}={r['first'][s]}" for s in SETS), flush=True)
    fig, axes = C.plt.subplots(1, len(results), figsize=(5 * len(results), 3.2), squeeze=False)
    cap = cfg["max_transitions"]
    for ax, (fam, rs) in zip(axes[0], results.items(), strict=True):
        xs = np.arange(len(rs))
        for j, s in enumerate(SETS):
            vals = [r["first"][s] if r["first"][s] is not None else cap for r in rs]
            ax.bar(xs + (j - 1) * 0.27, vals, width=0.27, label=s, **{"color": f"C{j}"})
        ax.set_yscale("log")
        ax.set_xticks(xs, [r["task"] for r in rs])
        ax.set_title(f"{fam}: transitions to certify K0 (cap {cap:g})")
        ax.legend(fontsize=7)
    C.save(fig, args, NAME, config=cfg, data=results, seconds=timer.seconds,
           notes="first pooled size at which each set certifies K0 (None: not within max_transitions)")
    return results


if __name__ == "__main__":
    main()
