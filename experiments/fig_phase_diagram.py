"""(c) Meta-learnability phase diagram: certified / refuted / inconclusive against spread and d.

For each cell (state dimension ``d``, spread ``s``) the script draws ``n_sets`` sets of
``n_systems`` systems and asks :func:`lqr_meta_analysis.certify.stabilizer.certify_common_stabilizer`
whether one gain stabilizes them all (Assumption 1.1). The figure shows the fraction of sets in
each verdict. Rows (d, k): (1, 1), (2, 1), (3, 1), (4, 1), (3, 2), (4, 2), (5, 2), (6, 3), (7, 3),
(8, 4), so that dimension and inputs are separated. Every refutation is re-checked from the data
alone (:func:`lqr_meta_analysis.certify._refutation.recheck_refutation`: Motzkin multipliers on
rebuilt rows, or the Positivstellensatz identity of ``moment_sdp`` in exact arithmetic), and every
verdict goes through the exact step, whose proofs the standalone checker
(:mod:`lqr_meta_analysis.certify.standalone`) accepts; the JSON keeps, per cell, the deciding methods,
the per-set seconds, the re-check results, how many verdicts were proved exactly, and per set what
stopped each stage.

Budgets are work, not seconds (the certifier's defaults: BFGS starts and iterations, evaluations of
max rho, solver calls), so the verdicts are the same on a quiet and on a loaded machine; only the
``seconds`` differ.

Generator: the paper's own recipe (Section VI, :func:`lqr_meta_analysis.generate.similar_systems`)
with the spread ``s`` as its variance (the paper's 0.25 is on the grid), but without the stability
rescaling: ``similar_systems(d, k, n_systems, spread=s, rho_max=None, nominal_rho=rho_open)``.
The paper rescales every ``A_i`` to ``rho(A_i) < 1``, which makes every set open-loop stable and
trivially certified by ``K = 0`` (no phase diagram). Here the nominal ``A0`` is scaled to
``rho(A0) = rho_open`` (default 1.5: open-loop unstable, the same at every ``d``) and the variants
``A_i = A0 + N(0, s)`` entrywise (``B_i`` likewise) are kept as drawn.

Run: ``python experiments/fig_phase_diagram.py [--quick] [--seed 0] [--out paper_figs]``; a part of
the grid with ``--dims '6,3'``, ``--spreads 1`` and ``--n-sets 10``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "fig_phase_diagram"
VERDICTS = ("certified", "refuted", "inconclusive")

FULL = {
    "dims": [[1, 1], [2, 1], [3, 1], [4, 1], [3, 2], [4, 2], [5, 2], [6, 3], [7, 3], [8, 4]],
    "spreads": [0.001, 0.004, 0.016, 0.0625, 0.25, 1.0],
    "n_sets": 10,
    "n_systems": 5,
    "rho_open": 1.5,
}
QUICK = {
    "dims": [[1, 1], [2, 1]],
    "spreads": [0.001, 1.0],
    "n_sets": 2,
    "n_systems": 3,
    "rho_open": 1.5,
}


def unstable_similar_set(d: int, k: int, n_systems: int, spread: float, rho_open: float, rng: Any) -> Any:
    """The paper's recipe without the stability rescaling, ``rho(A0) = rho_open`` (module docstring)."""
    from lqr_meta_analysis.generate import similar_systems

    return similar_systems(d, k, n_systems, spread=spread, rng=rng, rho_max=None, nominal_rho=rho_open)


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """One cell of the grid: ``n_sets`` sets, one certificate each; every refutation is re-checked
    from the data (:func:`lqr_meta_analysis.certify._refutation.recheck_refutation`)."""
    import time

    from lqr_meta_analysis.certify._refutation import recheck_refutation
    from lqr_meta_analysis.certify.stabilizer import certify_common_stabilizer

    counts = dict.fromkeys(VERDICTS, 0)
    methods: dict[str, int] = {}
    proved = 0
    max_rho, seconds, rechecked, search_best, stops = [], [], [], [], []
    for g in rng.spawn(config["n_sets"]):
        g_set, g_cert = g.spawn(2)
        S = unstable_similar_set(
            config["d"], config["k"], config["n_systems"], config["spread"], config["rho_open"], g_set
        )
        t0 = time.perf_counter()
        cert = certify_common_stabilizer(S, rng=g_cert)
        seconds.append(time.perf_counter() - t0)
        proved += bool(cert.proof is not None and cert.proof.proved)
        stops.append({a.method: a.evidence["stopped_by"] for a in cert.attempts
                      if "stopped_by" in a.evidence})
        counts[cert.status] = counts.get(cert.status, 0) + 1
        methods[str(cert.method)] = methods.get(str(cert.method), 0) + 1
        max_rho.append(cert.max_rho)
        search = [a.evidence.get("best_max_rho") for a in cert.attempts if a.method == "search"]
        search_best.append(search[0] if search else None)
        if cert.refutation is not None:
            ok, how = recheck_refutation(S, cert.refutation)
            rechecked.append({"method": cert.method, "ok": ok, "how": how})
    return {"counts": counts, "decided_by": methods, "proved_exactly": proved, "max_rho_at_witness": max_rho,
            "seconds": seconds, "refutations_rechecked": rechecked, "search_best_max_rho": search_best,
            "stopped_by": stops}


def main(argv: Sequence[str] | None = None) -> int:
    from lqr_meta_analysis.sweep import run_sweep

    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--dims", default=None, metavar="D,K[;D,K...]",
                   help="rows (d, k) to run, e.g. '6,3' or '5,2;6,3' (default: all of the configuration)")
    p.add_argument("--spreads", default=None, metavar="S[,S...]",
                   help="spreads to run, e.g. '1' (default: all of the configuration)")
    p.add_argument("--n-sets", type=int, default=None, help="sets per cell (default: the configuration's)")
    args = C.parse(p, argv, __file__)
    timer = C.Timer()
    cfg = dict(QUICK if args.quick else FULL)
    if args.dims:
        cfg["dims"] = [[int(x) for x in row.split(",")] for row in args.dims.split(";")]
    if args.spreads:
        cfg["spreads"] = [float(x) for x in args.spreads.split(",")]
    if args.n_sets:
        cfg["n_sets"] = args.n_sets
    configs = [
        {
            "d": d,
            "k": k,
            "spread": s,
            "n_sets": cfg["n_sets"],
            "n_systems": cfg["n_systems"],
            "rho_open": cfg["rho_open"],
        }
        for d, k in cfg["dims"]
        for s in cfg["spreads"]
    ]
    res = run_sweep(task, configs, seeds=1, **C.sweep_kwargs(args, NAME))
    cells = [{"d": c["d"], "k": c["k"], "spread": c["spread"], **r[0]} for c, r in res.by_config()]

    import matplotlib.pyplot as plt
    import numpy as np

    C.set_style()
    dims, spreads = cfg["dims"], cfg["spreads"]
    frac = {v: np.zeros((len(dims), len(spreads))) for v in VERDICTS}
    for cell in cells:
        i = dims.index([cell["d"], cell["k"]])
        j = spreads.index(cell["spread"])
        for v in VERDICTS:
            frac[v][i, j] = cell["counts"].get(v, 0) / cfg["n_sets"]
    fig, axes = plt.subplots(1, 3, figsize=(11, 5.2), sharey=True, constrained_layout=True)
    for ax, v in zip(axes, VERDICTS, strict=True):
        im = ax.imshow(frac[v], vmin=0, vmax=1, cmap="Greys", origin="lower", aspect="auto")
        for i in range(len(dims)):
            for j in range(len(spreads)):
                val = frac[v][i, j]
                ax.text(
                    j,
                    i,
                    f"{val:.2f}",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white" if val > 0.55 else "black",
                )
        ax.set_xticks(range(len(spreads)), [f"{s:g}" + ("\n(paper)" if s == 0.25 else "") for s in spreads])
        ax.set_yticks(range(len(dims)), [f"({d},{k})" for d, k in dims])
        ax.set_title(f"fraction {v}")
        ax.grid(False)
    axes[0].set_ylabel("dimensions (d, k)")
    fig.supxlabel(
        "spread: variance of the entrywise N(A0, spread), N(B0, spread) variants (paper: 0.25)", fontsize=10
    )
    fig.colorbar(im, ax=axes, shrink=0.9, label="fraction of system sets")
    fig.suptitle(
        f"Common stabilizer (Assumption 1.1) for {cfg['n_sets']} sets of {cfg['n_systems']} systems "
        "per cell: the paper's Section VI recipe without rescaling A to rho < 1, "
        f"rho(A0) = {cfg['rho_open']:g}",
        fontsize=10,
    )
    C.save(
        fig,
        args,
        NAME,
        config=cfg,
        seconds=timer.seconds,
        data={"dims": dims, "spreads": spreads, "fractions": {v: frac[v] for v in VERDICTS}, "cells": cells},
        notes="sets: similar_systems(d, k, n_systems, spread=s, rho_max=None, nominal_rho=rho_open), the "
        "paper's recipe without the rescaling of A to rho < 1 (which would make K = 0 certify every set).",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
