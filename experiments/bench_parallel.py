"""Benchmark: iteration time of a ZO meta-gradient estimate on a process pool / Dask, against workers.

The workload is one iteration of Algorithm 2 as the pendulum study trains it
(``experiments/pendulum_train.toml``: two-point, ``D = 30``, ``M = 5``, ``r = 0.5``,
``l = 40``, ``eta = 10``, common noise ``G = 5``, at ``K0 = [10, 2]``) on the Gymnasium
pendulum family (``lqr_meta_analysis.examples.pendulum``: 6 tasks, ``SyncVectorEnv`` of 50), i.e.
``6 (4 D M + 2 D) = 3960`` rollouts of ``l`` steps per estimate through ``env.step``. Without
gymnasium, the same pendulums as a pure-Python step function, one rollout at a time
(``StepFunctionTask(..., vectorized=False)``; about 4 us per rollout step against the Gymnasium
task's 33 us on a 2-core machine).

Timed in the same run, interleaved, ``--repeats`` times each (estimate ``i < repeats`` with
``rng = seed + i``):

``task``
    the tasks unwrapped (what ``train`` does without ``scheduler``; other numbers);
``local``
    :func:`lqr_meta_analysis.tasks.parallel.distribute` in process (the reference numbers);
``processes:1``, ``processes:2``
    a pool of 1 / 2 spawned workers (one BLAS thread each);
``dask:2``
    a Dask ``LocalCluster`` of 2 worker processes, 1 thread each (if distributed is installed).

Each pool is started and warmed up by one estimate before the timing (its start-up time is
reported apart). Reported: minimum and median seconds per estimate, speed-up of the medians
against ``local``, the CPU seconds per estimate of this process and its descendants (the
overhead of the pool, which the load of a shared machine does not inflate), and whether every
executor's estimates equal ``local``'s bit for bit (``array_equal`` of the per-task terms).
The machine's load average is recorded before and after (the wall times are only as good as
the cores are free).

Usage: ``python experiments/bench_parallel.py --out bench_parallel.json [--quick] [--seed S]``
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

from lqr_meta_analysis._core.atomic import write_json
from lqr_meta_analysis.examples import pendulum
from lqr_meta_analysis.learning.estimators import estimate_meta_gradient
from lqr_meta_analysis.provenance import collect
from lqr_meta_analysis.tasks.adapters import StepFunctionTask
from lqr_meta_analysis.tasks.parallel import RolloutPool, distribute

FULL = {
    "tasks": 6,
    "num_envs": 50,
    "estimator": {
        "eta": 10.0,
        "num_meta_samples": 30,
        "num_inner_samples": 5,
        "radius": 0.5,
        "horizon": 40,
        "two_point": True,
        "common_noise": 5,
    },
    "repeats": 3,
}
QUICK = {
    "tasks": 2,
    "num_envs": 10,
    "estimator": {
        "eta": 10.0,
        "num_meta_samples": 10,
        "num_inner_samples": 5,
        "radius": 0.5,
        "horizon": 20,
        "two_point": True,
        "common_noise": 5,
    },
    "repeats": 2,
}
K0 = np.array([[10.0, 2.0]])


def _python_pendulum(p: pendulum.PendulumParams) -> StepFunctionTask:
    """Pendulum-v1's step (clipped torque and speed) with the family's noise, one rollout per call."""
    a, b = 3.0 * p.g / (2.0 * p.l), 3.0 / (p.m * p.l**2)

    def step(x: np.ndarray, u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        th, om = float(x[0]), float(x[1])
        torque = min(max(float(u[0]), -pendulum.MAX_TORQUE), pendulum.MAX_TORQUE)
        om = min(max(om + (a * np.sin(th) + b * torque) * pendulum.DT, -8.0), 8.0)
        return np.array([th + om * pendulum.DT, om])

    return StepFunctionTask(
        step,
        d=2,
        k=1,
        name=p.name,
        Q=pendulum.Q,
        R=pendulum.R,
        Psi=np.diag(np.square(pendulum.NOISE_STD)),
        Sigma0=np.diag([pendulum.THETA0_STD**2, pendulum.OMEGA0_STD**2]),
        vectorized=False,
    )


def family(n: int, num_envs: int) -> tuple[str, list[Any]]:
    params = pendulum.TRAIN[:n]
    try:
        return "gymnasium-pendulum", [pendulum.make_task(p, num_envs=num_envs) for p in params]
    except ImportError:
        return "python-step-pendulum", [_python_pendulum(p) for p in params]


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and of all its live descendants (the pool
    workers, Dask's nannies and workers), from ``/proc`` (Linux; this process only elsewhere):
    the work an estimate costs, which the load of a shared machine does not inflate as it
    does the wall time."""
    own = sum(os.times()[:2])
    try:
        stats = {}
        for entry in os.scandir("/proc"):
            if entry.name.isdigit():
                try:
                    with open(f"/proc/{entry.name}/stat") as fh:
                        fields = fh.read().rsplit(")", 1)[1].split()
                except OSError:  # the process ended meanwhile
                    continue
                stats[int(entry.name)] = (int(fields[1]), (int(fields[11]) + int(fields[12])))
    except OSError:
        return own
    tick = os.sysconf("SC_CLK_TCK")
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in stats.items():
        children.setdefault(ppid, []).append(pid)
    total, todo = 0, list(children.get(os.getpid(), []))
    while todo:
        pid = todo.pop()
        total += stats[pid][1]
        todo.extend(children.get(pid, []))
    return own + total / tick


def _dask_pool(stack: list[Callable[[], None]]) -> RolloutPool | None:
    try:
        import distributed
    except ImportError:
        return None
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    client = distributed.Client(cluster)
    stack.extend([cluster.close, client.close])
    return RolloutPool(client)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="write the results as JSON here")
    p.add_argument("--quick", action="store_true", help="2 tasks, D = 10, l = 20, 2 repeats")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster")
    args = p.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    repeats = args.repeats or cfg["repeats"]
    kind, tasks = family(cfg["tasks"], cfg["num_envs"])
    est = cfg["estimator"]
    load_before = os.getloadavg()

    closers: list[Callable[[], None]] = []
    pools = {"local": RolloutPool("local"), "processes:1": RolloutPool("processes:1")}
    pools["processes:2"] = RolloutPool("processes:2")
    dask = None if args.no_dask else _dask_pool(closers)
    if dask is not None:
        pools["dask:2"] = dask
    sets: dict[str, Any] = {"task": tasks, **{name: distribute(tasks, pool) for name, pool in pools.items()}}
    chunk = sets["local"][0].chunk

    def estimate(name: str, i: int) -> Any:
        return estimate_meta_gradient(sets[name], K0, rng=args.seed + i, **est)

    startup: dict[str, float] = {}
    workers = {name: pools[name].workers if name in pools else 1 for name in sets}
    try:
        for name in sets:  # start the workers and warm up (numba, environments)
            t0 = time.perf_counter()
            estimate(name, repeats)  # a seed the timed estimates do not use
            startup[name] = time.perf_counter() - t0
        times: dict[str, list[float]] = {name: [] for name in sets}
        estimates: dict[str, list[Any]] = {name: [] for name in sets}
        cpu: dict[str, list[float]] = {name: [] for name in sets}
        for i in range(repeats):
            for name in sets:
                t0, c0 = time.perf_counter(), cpu_seconds()
                estimates[name].append(estimate(name, i))
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(cpu_seconds() - c0)
    finally:
        for pool in pools.values():
            pool.close()
        for close in reversed(closers):
            close()
    load_after = os.getloadavg()

    ref = estimates["local"]
    rollouts = ref[0].rollouts
    results = {}
    for name in sets:
        med = statistics.median(times[name])
        equal = all(
            np.array_equal(a.per_system, b.per_system) for a, b in zip(estimates[name], ref, strict=True)
        )
        results[name] = {
            "first_call_seconds": startup[name],
            "seconds": times[name],
            "min_seconds": min(times[name]),
            "median_seconds": med,
            "speedup_vs_local": statistics.median(times["local"]) / med,
            "equal_to_local": equal,
            "rollout_steps_per_second": rollouts * est["horizon"] / med,
            "cpu_seconds": cpu[name],
            "median_cpu_seconds": statistics.median(cpu[name]),
            "cpu_vs_local": statistics.median(cpu[name]) / statistics.median(cpu["local"]),
            "workers": workers[name],
        }
        print(
            f"{name:>12}: {results[name]['median_seconds']:.2f} s per estimate (min "
            f"{results[name]['min_seconds']:.2f}, first call {startup[name]:.1f}), speed-up "
            f"{results[name]['speedup_vs_local']:.2f} vs local; CPU "
            f"{results[name]['median_cpu_seconds']:.2f} s ({results[name]['cpu_vs_local']:.2f} x local's); "
            f"equal to local: {equal}",
            flush=True,
        )
    print(
        f"{kind}, {len(tasks)} tasks, {rollouts} rollouts x {est['horizon']} steps per estimate, "
        f"chunk {chunk}; load average before {load_before}, after {load_after} ({os.cpu_count()} cores)"
    )
    same = all(r["equal_to_local"] for name, r in results.items() if name != "task")
    doc = {
        "benchmark": "parallel-rollouts-meta-gradient",
        "quick": bool(args.quick),
        "seed": args.seed,
        "family": kind,
        "config": {**cfg, "repeats": repeats, "K0": K0.tolist(), "chunk": chunk},
        "rollouts_per_estimate": rollouts,
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "executors_equal_to_local": same,
        "results": results,
        "provenance": collect(
            command=["python", "experiments/bench_parallel.py", *(argv if argv is not None else sys.argv[1:])]
        ),
    }
    if args.out:
        write_json(args.out, doc)
        print(f"wrote {args.out}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
