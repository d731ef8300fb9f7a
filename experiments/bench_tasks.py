"""Benchmark: the task protocol's cost per rollout step, Python-level adapter vs compiled kernel.

At (d, k) = (2, 2) and (20, 10) (system S0 of the bundled ``paper-dxk`` set, its own Q, R, Psi,
Sigma0), ``N`` gains ``K_n = U_n`` on the sphere of radius 0.05 (as the estimators query them),
horizon ``l = 50``, it times in the same run, interleaved, each path ``--repeats`` times:

``kernel``
    :func:`lqr_meta_analysis.tasks.simulator.rollout_costs` on the ``LQRSystem`` (the compiled kernel,
    called directly: the reference);
``dispatch``
    :func:`lqr_meta_analysis.learning.estimators.query_costs` with the ``rollout`` oracle on the same
    ``LQRSystem``, i.e. through :func:`lqr_meta_analysis.tasks.run_rollouts` and
    :class:`~lqr_meta_analysis.tasks.LQRTask`: the built-in path after the task protocol
    (target: ratio to ``kernel`` ~ 1, "not slower than before");
``step``
    a :class:`~lqr_meta_analysis.tasks.adapters.StepFunctionTask` whose step is the numpy function
    ``x @ A.T + u @ B.T`` (vectorized over rollouts), with the same Gaussian noise ``Psi``
    added by the adapter and the quadratic cost (target: at most 3x ``kernel`` per rollout
    step).

BLAS is limited to one thread (threadpoolctl) as in the CLI; numba keeps its thread count. The
figures are the minimum and the median over the repeats, per rollout step
(``seconds / (N l)``); the ratios are of the minima (the least disturbed runs on a shared
machine) and of the medians. The load average is recorded before and after.

Usage: ``python experiments/bench_tasks.py --out bench_tasks.json [--quick] [--seed S]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from lqr_meta_analysis import examples
from lqr_meta_analysis._core.atomic import write_json
from lqr_meta_analysis.learning.estimators import query_costs, sample_sphere
from lqr_meta_analysis.provenance import collect
from lqr_meta_analysis.tasks import simulator as simulate
from lqr_meta_analysis.tasks.adapters import StepFunctionTask

SIZES = ((2, 2), (20, 10))
#: The adapter's budget per rollout step, relative to the compiled kernel.
MAX_RATIO = 3.0
HORIZON = 50


def _linear_step(A: np.ndarray, B: np.ndarray) -> Callable[..., np.ndarray]:
    At, Bt = np.ascontiguousarray(A.T), np.ascontiguousarray(B.T)

    def step(x: np.ndarray, u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return x @ At + u @ Bt

    return step


def bench_size(d: int, k: int, *, n: int, repeats: int, seed: int) -> dict[str, Any]:
    s = examples.load(f"paper-{d}x{k}")[0]
    K = sample_sphere(n, k, d, 0.05, rng=seed)
    task = StepFunctionTask(
        _linear_step(s.A, s.B), d=d, k=k, Q=s.Q, R=s.R, Psi=s.Psi, Sigma0=s.Sigma0, name="S0"
    )
    paths: dict[str, Callable[[int], Any]] = {
        "kernel": lambda r: simulate.rollout_costs(s, K, horizon=HORIZON, rng=r),
        "dispatch": lambda r: query_costs(s, K, oracle="rollout", horizon=HORIZON, rng=r),
        "step": lambda r: task.rollout_costs(K, horizon=HORIZON, rng=r),
    }
    for f in paths.values():  # compile / warm up
        f(seed)
    times: dict[str, list[float]] = {name: [] for name in paths}
    means: dict[str, float] = {}
    for i in range(repeats):
        for name, f in paths.items():
            t0 = time.perf_counter()
            out = f(seed + 1 + i)
            times[name].append(time.perf_counter() - t0)
            means[name] = float(out.costs.mean())
    steps = n * HORIZON
    per = {
        name: {
            "min_ns": min(ts) / steps * 1e9,
            "median_ns": statistics.median(ts) / steps * 1e9,
            "seconds": ts,
        }
        for name, ts in times.items()
    }
    ratio = {
        f"{name}/kernel": {
            "of_min": min(times[name]) / min(times["kernel"]),
            "of_median": statistics.median(times[name]) / statistics.median(times["kernel"]),
        }
        for name in ("dispatch", "step")
    }
    return {
        "d": d,
        "k": k,
        "rollouts": n,
        "horizon": HORIZON,
        "rollout_steps": steps,
        "repeats": repeats,
        "per_rollout_step": per,
        "ratios": ratio,
        "step_within_budget": ratio["step/kernel"]["of_min"] <= MAX_RATIO,
        "dispatch_not_slower": ratio["dispatch/kernel"]["of_min"] <= 1.05,
        "last_mean_costs": means,
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="write the results as JSON here")
    p.add_argument("--quick", action="store_true", help="3 repeats, 2000 rollouts")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=9)
    p.add_argument("--rollouts", type=int, default=10000, help="N (default D M = 10^4, the paper's)")
    args = p.parse_args(argv)
    repeats = 3 if args.quick else args.repeats
    n = 2000 if args.quick else args.rollouts
    from threadpoolctl import threadpool_limits

    load_before = os.getloadavg()
    results = []
    with threadpool_limits(limits=1):
        for d, k in SIZES:
            res = bench_size(d, k, n=n, repeats=repeats, seed=args.seed)
            results.append(res)
            per, rat = res["per_rollout_step"], res["ratios"]
            sk, dk = rat["step/kernel"], rat["dispatch/kernel"]
            print(
                f"(d,k)=({d},{k}), N={n}, l={HORIZON}: per rollout step (min / median ns) "
                + ", ".join(f"{m} {per[m]['min_ns']:.1f} / {per[m]['median_ns']:.1f}" for m in per)
                + f"; step/kernel {sk['of_min']:.2f} (median {sk['of_median']:.2f}, budget {MAX_RATIO}),"
                f" dispatch/kernel {dk['of_min']:.3f} (median {dk['of_median']:.3f})",
                flush=True,
            )
    load_after = os.getloadavg()
    print(f"load average before {load_before}, after {load_after} ({os.cpu_count()} cores)")
    import numba

    doc = {
        "benchmark": "task-protocol-rollout-step",
        "quick": bool(args.quick),
        "seed": args.seed,
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "numba": numba.__version__,
        "numba_threads": numba.get_num_threads(),
        "max_ratio": MAX_RATIO,
        "results": results,
        "provenance": collect(
            command=["python", "experiments/bench_tasks.py", *(argv if argv is not None else sys.argv[1:])]
        ),
    }
    if args.out:
        write_json(args.out, doc)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
