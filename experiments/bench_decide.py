"""Benchmark: per-set time of :func:`lqr_meta_analysis.certify.certify_common_stabilizer` on the
phase diagram's hardest cells, with the verdict and the method that decided.

The sets are exactly those of ``experiments/fig_phase_diagram.py`` (same seeds and recipe:
``similar_systems(d, k, 5, spread=s, rho_max=None, nominal_rho=1.5)``, 10 sets per cell), run
serially in this process with BLAS limited to one thread (as ``lqr-meta`` does) and the
certifier's work budgets (as the phase diagram). For each set: wall seconds, CPU seconds of this process
(``time.process_time``: includes Clarabel, which runs in-process), verdict, deciding method and
the seconds of every stage. As a yardstick measured in the same run, one common-quadratic-Lyapunov
LMI solve (cvxpy + Clarabel) per set; ``/proc/loadavg`` is recorded before and after (the machine
is shared).

Run: ``python experiments/bench_decide.py [--cells 4,2,1.0 4,2,0.25] [--out paper_figs]``.
Writes ``<out>/bench_decide.json``.
"""

from __future__ import annotations

import argparse
import shlex
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _load() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return "n/a"


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np
    from threadpoolctl import threadpool_limits

    from experiments import fig_phase_diagram as PD
    from lqr_meta_analysis import provenance
    from lqr_meta_analysis._core.atomic import write_json
    from lqr_meta_analysis.certify import _lmi
    from lqr_meta_analysis.certify.stabilizer import certify_common_stabilizer
    from lqr_meta_analysis.sweep import to_jsonable

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", nargs="+", default=["4,2,1.0", "4,2,0.25"], help="d,k,spread triples")
    p.add_argument("--seed", type=int, default=0, help="root seed of the phase diagram (default 0)")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "paper_figs")
    args = p.parse_args(argv)
    cfg = PD.FULL
    rows: list[dict[str, Any]] = []
    load_before = _load()
    with threadpool_limits(1):
        for cell in args.cells:
            d_s, k_s, s_s = cell.split(",")
            d, k, spread = int(d_s), int(k_s), float(s_s)
            root = np.random.default_rng(np.random.SeedSequence(args.seed, spawn_key=(0,)))
            for index, g in enumerate(root.spawn(cfg["n_sets"])):
                g_set, g_cert = g.spawn(2)
                S = PD.unstable_similar_set(d, k, cfg["n_systems"], spread, cfg["rho_open"], g_set)
                w0, c0 = time.perf_counter(), time.process_time()
                cert = certify_common_stabilizer(S, rng=g_cert)
                wall, cpu = time.perf_counter() - w0, time.process_time() - c0
                w1 = time.perf_counter()
                _lmi.cqlf_lmi(S)
                lmi = time.perf_counter() - w1
                rows.append({"d": d, "k": k, "spread": spread, "set": index, "status": cert.status,
                             "method": cert.method, "wall_s": wall, "cpu_s": cpu, "cqlf_lmi_wall_s": lmi,
                             "stages": {a.method: round(a.seconds, 3) for a in cert.attempts
                                        if a.status != "skipped"}})
                print(f"({d},{k}) spread {spread:g} set {index}: {cert.status:12s} by {str(cert.method):12s} "
                      f"wall {wall:6.2f} s  cpu {cpu:6.2f} s  (one CQLF LMI solve: {lmi:5.2f} s)", flush=True)
    load_after = _load()
    summary = {}
    for cell in args.cells:
        d_s, k_s, s_s = cell.split(",")
        sel = [r for r in rows if (r["d"], r["k"], r["spread"]) == (int(d_s), int(k_s), float(s_s))]
        summary[cell] = {
            "max_wall_s": max(r["wall_s"] for r in sel),
            "median_wall_s": statistics.median(r["wall_s"] for r in sel),
            "max_cpu_s": max(r["cpu_s"] for r in sel),
            "median_cpu_s": statistics.median(r["cpu_s"] for r in sel),
            "median_wall_over_cqlf_lmi": statistics.median(r["wall_s"] / r["cqlf_lmi_wall_s"] for r in sel),
            "inconclusive": sum(r["status"] == "inconclusive" for r in sel),
        }
        print(f"{cell}: {summary[cell]}")
    print(f"load before: {load_before}; after: {load_after}")
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {"format": "lqr-meta/benchmark", "version": 1, "benchmark": "bench_decide", "rows": rows,
           "summary": summary, "load_before": load_before, "load_after": load_after,
           "provenance": provenance.collect(command=shlex.join(["python", "experiments/bench_decide.py",
                                                                *(argv or sys.argv[1:])]))}
    write_json(args.out / "bench_decide.json", to_jsonable(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
