"""Benchmark of :func:`lqr_meta_analysis.certify.certify_common_stabilizer` (Assumption 1.1),
decay margin included.

Sets timed (wall seconds, ``--repeats`` runs each, default 3; median and min printed):

* ``paper-2x2``: bundled example (Section VI recipe, open-loop stable);
* ``paper-20x10``: bundled example, 5 systems at ``(d, k) = (20, 10)`` (open-loop stable);
* ``unstable-20x10``: 5 systems at ``(20, 10)`` that are open-loop **unstable** (so ``K = 0`` is
  no witness): the nominal ``similar_systems(20, 10, 1, rng=seed)[0]`` with ``A`` scaled to
  ``rho(A) = 1.5`` and ``perturbed_family(nominal, 5, relative_spread=0.1, rng=seed + 1)``.

With ``--lmi`` also one solve of each LMI (common quadratic and dilated, Clarabel) at (20, 10),
for comparison with the search-based strategy (a bisection on the decay rate would take one
such solve per step). Writes ``<out>/bench_check.json`` with the timings, verdicts, certified
decay rates, config and provenance.

Also, per system at the certified witness, the wall time of each Lemma 1 radius kernel
(``real_stability_radius``, ``hinf_norm``, ``directional_radius`` along ``-grad J_i(K)``; issue 3
targets: real stability radius <= 20 ms per system at (2, 2), <= 150 ms at (20, 10)).

BLAS is limited to ``--blas-threads`` threads (default 1, as ``lqr-meta`` does; 0 = the
library default) with threadpoolctl.

Run: ``python experiments/bench_check.py [--repeats 3] [--seed 0] [--lmi] [--blas-threads 1] [--out bench]``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from lqr_meta_analysis import examples, provenance
from lqr_meta_analysis._core.atomic import write_json
from lqr_meta_analysis.certify import certify_common_stabilizer, to_jsonable, verify_common_stabilizer  # noqa: E402
from lqr_meta_analysis.generate import perturbed_family, similar_systems  # noqa: E402
from lqr_meta_analysis.lqr import evaluate  # noqa: E402


def unstable_set(seed: int):
    nominal = similar_systems(20, 10, 1, rng=seed)[0]
    rho = float(np.max(np.abs(np.linalg.eigvals(nominal.A))))
    nominal = nominal.replace(A=nominal.A * (1.5 / rho), name="unstable")
    return perturbed_family(nominal, 5, relative_spread=0.1, rng=seed + 1, name="unstable-20x10")


def radii_timings(S, K) -> dict:
    """Milliseconds per system of each Lemma 1 kernel at ``K`` (median of 3 calls)."""
    from lqr_meta_analysis.certify._radii import directional_radius, hinf_norm, real_stability_radius

    def ms(fn) -> float:
        out = []
        for _ in range(3):
            t0 = time.perf_counter()
            fn()
            out.append(1e3 * (time.perf_counter() - t0))
        return statistics.median(out)

    rows = {"real_stability_radius_ms": [], "hinf_norm_ms": [], "directional_radius_ms": []}
    for s in S:
        cl = evaluate(s, K)
        W = s.B @ (-cl.gradient)
        rows["real_stability_radius_ms"].append(ms(lambda: real_stability_radius(cl.A_K, s.B)))  # noqa: B023
        rows["hinf_norm_ms"].append(ms(lambda: hinf_norm(cl.A_K, s.B)))  # noqa: B023
        rows["directional_radius_ms"].append(ms(lambda: directional_radius(cl.A_K, W)))  # noqa: B023
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lmi", action="store_true", help="also time one solve of each LMI at (20, 10)")
    p.add_argument("--out", type=Path, default=Path("bench"))
    p.add_argument("--blas-threads", type=int, default=1, help="BLAS thread limit (0: library default)")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    limit = contextlib.nullcontext()
    if args.blas_threads > 0:
        import scipy.linalg  # noqa: F401  (load scipy's own BLAS so that it is limited too)
        from threadpoolctl import threadpool_limits

        limit = threadpool_limits(limits=args.blas_threads)
    with limit:
        return _run(args, argv)


def _run(args, argv) -> int:
    command = shlex.join(["python", "experiments/bench_check.py", *argv])
    sets = {
        "paper-2x2": examples.load("paper-2x2"),
        "paper-20x10": examples.load("paper-20x10"),
        "unstable-20x10": unstable_set(args.seed),
    }
    rows = []
    for name, S in sets.items():
        times, cert = [], None
        for r in range(args.repeats):
            t0 = time.perf_counter()
            cert = certify_common_stabilizer(S, rng=args.seed + r)
            times.append(time.perf_counter() - t0)
        ok = (
            cert.status != "certified"
            or verify_common_stabilizer(S, cert.K, cert.P, margin=cert.margin, gamma=cert.decay_rate).ok
        )
        row = {
            "set": name,
            "d": S.d,
            "k": S.k,
            "n": len(S),
            "status": cert.status,
            "method": cert.method,
            "max_rho": cert.max_rho,
            "decay_rate": cert.decay_rate,
            "independent_check_ok": ok,
            "seconds": times,
            "median_seconds": statistics.median(times),
            "min_seconds": min(times),
            "open_loop_max_rho": max(float(np.max(np.abs(np.linalg.eigvals(s.A)))) for s in S),
            "methods": [(a.method, a.status, round(a.seconds, 4)) for a in cert.attempts],
        }
        if cert.status == "certified":
            row["radii_at_witness"] = radii_timings(S, cert.K)
        rows.append(row)
        print(
            f"{name:15s} (d,k)=({S.d},{S.k}) n={len(S)}  {cert.status:12s} by {cert.method!s:10s} "
            f"max rho={row['max_rho'] if row['max_rho'] is None else round(row['max_rho'], 6)!s:9s} "
            f"decay={row['decay_rate'] if row['decay_rate'] is None else round(row['decay_rate'], 6)!s:9s} "
            f"check={ok}  median {row['median_seconds']:.2f} s  min {row['min_seconds']:.2f} s"
        )
        if "radii_at_witness" in row:
            worst = ", ".join(f"{k[:-3]} {max(v):.1f}" for k, v in row["radii_at_witness"].items())
            print(f"    Lemma 1 kernels at the witness, ms per system (max over systems): {worst}")
    lmi = {}
    if args.lmi:
        from lqr_meta_analysis.certify import _lmi

        for name in ("paper-20x10", "unstable-20x10"):
            for f in (_lmi.cqlf_lmi, _lmi.dilated_lmi):
                t0 = time.perf_counter()
                out = f(sets[name])
                dt = time.perf_counter() - t0
                lmi[f"{name}/{f.__name__}"] = {
                    "seconds": dt,
                    "status": out.status,
                    "solver_status": out.solver_status,
                    "t": out.t,
                }
                print(
                    f"{name:15s} {f.__name__:12s} {out.status:12s} "
                    f"Clarabel {out.solver_status!s:10s} "
                    f"t*={out.t}  {dt:.2f} s"
                )
    load = os.getloadavg()
    print(f"load average: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; cores: {os.cpu_count()}")
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(
        args.out / "bench_check.json",
        to_jsonable(
            {
                "format": "lqr-meta/bench-check",
                "version": 1,
                "config": {"repeats": args.repeats, "seed": args.seed, "blas_threads": args.blas_threads},
                "rows": rows,
                "lmi": lmi,
                "loadavg": load,
                "cpu_count": os.cpu_count(),
                "provenance": provenance.collect(command=command),
            }
        ),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
