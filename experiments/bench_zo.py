"""Benchmark: one zeroth-order meta-gradient (Algorithm 2) at the paper's setting.

|S| = 5 systems (bundled examples paper-1x1, paper-2x2, paper-20x10), D = M = 100, l = 50,
r = 0.05, rollout oracle, K = 0. For each (d, k) it times, in the same run:

* ``estimate_meta_gradient`` (the package: batched numba kernel, chunked noise);
* a straightforward per-trajectory reference loop (the paper's original style: a Python loop
  over systems, meta-samples, inner samples and time steps, one numpy matvec per step). A full
  reference run takes minutes at (20, 10), so it is run for ``--ref-trajectories`` trajectories
  and **extrapolated** linearly to the full ``5 (D M + D)`` trajectories (said in the JSON);
* the machine floor: drawing the same number of standard normals with numpy (one thread, into a
  reused buffer) plus one square matrix product with the flop count ``4 d^2`` per trajectory step
  (one ``d x d`` matvec for the dynamics and one for the stage cost);
* the **fast accurate setting** ``FAST`` beside today's default: the baseline-subtracted
  one-point estimator with common random numbers (10 noise paths per estimate) and orthogonal
  directions, the budget spent on outer samples (D = 1000, M = 1), same r, l and eta. Both are
  timed in the same run and scored by their relative error against the exact meta-gradient
  (:func:`lqr_meta_analysis.maml.meta_gradient`) over the repeats; ``speedup_fast`` is the ratio
  of the default's best time to the fast setting's; the same setting in float32
  (``precision="float32"``) is timed and scored too.

Prints a table and writes JSON (``--out``) with the numbers, trajectory-steps per second, the
load average before and after (other processes share the cores), versions and git revision.

Usage: ``python experiments/bench_zo.py --out bench_zo.json [--quick] [--seed S]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from lqr_meta_analysis import examples
from lqr_meta_analysis._core.atomic import write_json
from lqr_meta_analysis.learning.estimators import estimate_meta_gradient, sample_sphere
from lqr_meta_analysis.maml import meta_gradient
from lqr_meta_analysis.provenance import collect

SIZES = ((1, 1), (2, 2), (20, 10))
#: The fast accurate setting (module docstring).
FAST: dict[str, Any] = {
    "baseline": True,
    "common_noise": 10,
    "directions": "orthogonal",
    "num_meta_samples": 1000,
    "num_inner_samples": 1,
}
TARGETS = {(1, 1): 0.05, (2, 2): 0.1, (20, 10): 1.0}


def _reference_trajectory(A_K, Q_K, L, L0, l, rng) -> float:  # type: ignore[no-untyped-def]
    d = A_K.shape[0]
    x = L0 @ rng.standard_normal(d)
    total = 0.0
    for _ in range(l):
        x = A_K @ x + L @ rng.standard_normal(d)
        total += float(x @ Q_K @ x)
    return total / l


def reference_meta_gradient(S, K, *, eta, D, M, r, l, rng, max_trajectories):  # type: ignore[no-untyped-def]
    """Algorithm 2 with one Python-level simulation per trajectory; stops after
    ``max_trajectories`` trajectories and returns (seconds, trajectories simulated)."""
    k, d = K.shape
    c = d * k / r**2
    done = 0
    t0 = time.perf_counter()
    for s in S:
        L = np.linalg.cholesky(s.Psi)
        L0 = np.linalg.cholesky(s.Sigma0)
        for _ in range(D):
            U = sample_sphere(1, k, d, r, rng)[0]
            Kh = K + U
            g = np.zeros_like(K)
            for _ in range(M):
                V = sample_sphere(1, k, d, r, rng)[0]
                Km = Kh + V
                J = _reference_trajectory(s.A - s.B @ Km, s.Q + Km.T @ s.R @ Km, L, L0, l, rng)
                g += c * J * V / M
                done += 1
                if done >= max_trajectories:
                    return time.perf_counter() - t0, done
            Ka = Kh - eta * g
            _reference_trajectory(s.A - s.B @ Ka, s.Q + Ka.T @ s.R @ Ka, L, L0, l, rng)
            done += 1
            if done >= max_trajectories:
                return time.perf_counter() - t0, done
    return time.perf_counter() - t0, done


def machine_floor(n_normals: int, flops: float, rng: np.random.Generator) -> dict[str, float]:
    """Seconds to draw ``n_normals`` standard normals (numpy, one thread, reused 32 MiB buffer)
    plus one square GEMM of ``flops`` flops (BLAS, all threads)."""
    buf = np.empty(min(n_normals, 2**22))
    t0 = time.perf_counter()
    left = n_normals
    while left > 0:
        m = min(left, buf.size)
        rng.standard_normal(out=buf[:m])
        left -= m
    t_noise = time.perf_counter() - t0
    n = max(2, round((flops / 2) ** (1 / 3)))
    a = rng.standard_normal((n, n))
    b = rng.standard_normal((n, n))
    a @ b  # warm-up
    t0 = time.perf_counter()
    a @ b
    t_gemm = time.perf_counter() - t0
    return {"noise_seconds": t_noise, "gemm_seconds": t_gemm, "gemm_n": n, "seconds": t_noise + t_gemm}


def bench_size(d: int, k: int, *, repeats: int, ref_trajectories: int, seed: int) -> dict[str, Any]:
    S = examples.load(f"paper-{d}x{k}")
    K = np.zeros((k, d))
    D = M = 100
    l, r = 50, 0.05
    eta = 1e-7 if d == 20 else 1e-5
    trajectories = len(S) * (D * M + D)
    steps = trajectories * l
    t0 = time.perf_counter()
    estimate_meta_gradient(S, K, eta=eta, num_meta_samples=2, num_inner_samples=2, rng=seed)  # JIT / warm-up
    warm = time.perf_counter() - t0
    G = meta_gradient(S, K, eta)
    times, errors, fast_times, fast_errors, f32_times, f32_errors = [], [], [], [], [], []
    estimate_meta_gradient(
        S, K, eta=eta, num_meta_samples=2, num_inner_samples=2, precision="float32", rng=seed
    )
    for i in range(repeats):
        t0 = time.perf_counter()
        est = estimate_meta_gradient(
            S, K, eta=eta, num_meta_samples=D, num_inner_samples=M, radius=r, horizon=l, rng=seed + i
        )
        times.append(time.perf_counter() - t0)
        errors.append(float(np.linalg.norm(est.gradient - G) / np.linalg.norm(G)))
        t0 = time.perf_counter()
        fast = estimate_meta_gradient(S, K, eta=eta, radius=r, horizon=l, rng=seed + i, **FAST)
        fast_times.append(time.perf_counter() - t0)
        fast_errors.append(float(np.linalg.norm(fast.gradient - G) / np.linalg.norm(G)))
        t0 = time.perf_counter()
        f32 = estimate_meta_gradient(
            S,
            K,
            eta=eta,
            radius=r,
            horizon=l,
            rng=seed + i,
            precision="float32",
            **FAST,
        )
        f32_times.append(time.perf_counter() - t0)
        f32_errors.append(float(np.linalg.norm(f32.gradient - G) / np.linalg.norm(G)))
    assert est.rollouts == trajectories
    rng = np.random.default_rng(seed)
    ref_s, ref_n = reference_meta_gradient(
        S, K, eta=eta, D=D, M=M, r=r, l=l, rng=rng, max_trajectories=min(ref_trajectories, trajectories)
    )
    ref_full = ref_s * trajectories / ref_n
    floor = machine_floor(trajectories * (l + 1) * d, steps * 4.0 * d * d, np.random.default_rng(seed))
    best, med = min(times), statistics.median(times)
    return {
        "d": d,
        "k": k,
        "systems": len(S),
        "D": D,
        "M": M,
        "horizon": l,
        "radius": r,
        "eta": eta,
        "trajectories": trajectories,
        "trajectory_steps": steps,
        "seconds": {"min": best, "median": med, "all": times},
        "warmup_seconds": warm,
        "trajectory_steps_per_second": steps / best,
        "target_seconds": TARGETS[(d, k)],
        "meets_target": best < TARGETS[(d, k)],
        "reference": {
            "seconds_extrapolated": ref_full,
            "trajectories_timed": ref_n,
            "seconds_timed": ref_s,
            "extrapolated": ref_n < trajectories,
            "trajectory_steps_per_second": ref_n * l / ref_s,
        },
        "speedup_vs_reference": ref_full / best,
        "rel_error": {"median": statistics.median(errors), "all": errors},
        "fast": {
            "options": FAST,
            "rollouts": fast.rollouts,
            "seconds": {"min": min(fast_times), "median": statistics.median(fast_times), "all": fast_times},
            "rel_error": {"median": statistics.median(fast_errors), "all": fast_errors},
            "ratio_to_floor": min(fast_times) / floor["seconds"],
        },
        "fast_float32": {
            "seconds": {"min": min(f32_times), "median": statistics.median(f32_times), "all": f32_times},
            "rel_error": {"median": statistics.median(f32_errors), "all": f32_errors},
            "ratio_to_floor": min(f32_times) / floor["seconds"],
        },
        "speedup_fast": best / min(fast_times),
        "speedup_fast_float32": best / min(f32_times),
        "fast_no_less_accurate": statistics.median(fast_errors) <= statistics.median(errors),
        "floor": floor,
        "ratio_to_floor": best / floor["seconds"],
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="write the results as JSON here")
    p.add_argument("--quick", action="store_true", help="1 repeat, 300 reference trajectories")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--ref-trajectories", type=int, default=2000)
    args = p.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    ref_n = 300 if args.quick else args.ref_trajectories
    load_before = os.getloadavg()
    results = []
    for d, k in SIZES:
        res = bench_size(d, k, repeats=repeats, ref_trajectories=ref_n, seed=args.seed)
        results.append(res)
        print(
            f"(d,k)=({d},{k}): {res['seconds']['min']:.4f} s (median {res['seconds']['median']:.4f}; "
            f"target {res['target_seconds']} s), {res['trajectory_steps_per_second']:.3g} steps/s; "
            f"reference loop ~{res['reference']['seconds_extrapolated']:.1f} s "
            f"({res['speedup_vs_reference']:.0f}x); floor {res['floor']['seconds']:.4f} s "
            f"(noise {res['floor']['noise_seconds']:.4f} + gemm {res['floor']['gemm_seconds']:.4f}), "
            f"ratio to floor {res['ratio_to_floor']:.2f}; relative error {res['rel_error']['median']:.3g}",
            flush=True,
        )
        fa = res["fast"]
        print(
            f"    fast accurate setting ({fa['rollouts']} rollouts): {fa['seconds']['min']:.4f} s "
            f"(median {fa['seconds']['median']:.4f}), {res['speedup_fast']:.2f}x faster than the default, "
            f"relative error {fa['rel_error']['median']:.3g}, ratio to floor {fa['ratio_to_floor']:.2f}",
            flush=True,
        )
        f3 = res["fast_float32"]
        print(
            f"    same in float32: {f3['seconds']['min']:.4f} s, {res['speedup_fast_float32']:.2f}x "
            f"faster than the default, relative error {f3['rel_error']['median']:.3g}",
            flush=True,
        )
    load_after = os.getloadavg()
    print(f"load average before {load_before}, after {load_after} ({os.cpu_count()} cores)")
    import numba

    doc = {
        "benchmark": "zo-meta-gradient",
        "quick": bool(args.quick),
        "seed": args.seed,
        "repeats": repeats,
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "numba": numba.__version__,
        "numba_threads": numba.get_num_threads(),
        "results": results,
        "provenance": collect(
            command=["python", "experiments/bench_zo.py", *(argv if argv is not None else sys.argv[1:])]
        ),
    }
    if args.out:
        write_json(args.out, doc)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
