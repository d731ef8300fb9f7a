"""Benchmark of the exact analytics at (d, k) = (20, 10) against straightforward references.

Targets (issue 2): ``gradient`` < 1 ms, ``meta_gradient`` over 5 systems < 10 ms, ``hessian``
< 0.3 s. References, timed in the same run: a gradient / HVP / meta-gradient built on
``scipy.linalg.solve_discrete_lyapunov`` (written here), and ``control.dlqr`` for the DARE.
Each figure is the median (and the minimum) over repeated calls; the machine load
(``os.getloadavg``) is recorded because the timings depend on it.

    python experiments/bench_analytics.py [--out bench.json] [--seed 0] [--repeat 50]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import scipy
import scipy.linalg

import lqr_meta_analysis as lm
from lqr_meta_analysis import examples
from lqr_meta_analysis._core.atomic import write_json

TARGETS = {"gradient": 1e-3, "meta_gradient": 1e-2, "hessian": 0.3}


def timeit(f: Callable[[], Any], repeat: int) -> dict[str, float]:
    """Wall-clock median and minimum, and the median CPU time of this process (less sensitive to
    other jobs on a shared machine; includes BLAS threads)."""
    f()  # warm up
    times, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        f()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {
        "median_s": float(np.median(times)),
        "min_s": float(np.min(times)),
        "cpu_median_s": float(np.median(cpu)),
        "repeat": repeat,
    }


# ----------------------------------------------------------------------------- references


def ref_closed_loop(s: lm.LQRSystem, K: np.ndarray) -> tuple[np.ndarray, ...]:
    A_K = s.A - s.B @ K
    P = scipy.linalg.solve_discrete_lyapunov(A_K.T, s.Q + K.T @ s.R @ K)
    Sigma = scipy.linalg.solve_discrete_lyapunov(A_K, s.Psi)
    E = (s.R + s.B.T @ P @ s.B) @ K - s.B.T @ P @ s.A
    return A_K, P, Sigma, E


def ref_gradient(s: lm.LQRSystem, K: np.ndarray) -> np.ndarray:
    _, _, Sigma, E = ref_closed_loop(s, K)
    return 2 * E @ Sigma


def ref_hvp(
    s: lm.LQRSystem, K: np.ndarray, V: np.ndarray, cl: tuple[np.ndarray, ...] | None = None
) -> np.ndarray:
    A_K, P, Sigma, E = cl if cl is not None else ref_closed_loop(s, K)
    W = V.T @ E
    dP = scipy.linalg.solve_discrete_lyapunov(A_K.T, W + W.T)
    Z = s.B @ V @ Sigma @ A_K.T
    dSigma = scipy.linalg.solve_discrete_lyapunov(A_K, -(Z + Z.T))
    return 2 * ((s.R + s.B.T @ P @ s.B) @ V @ Sigma - s.B.T @ dP @ A_K @ Sigma + E @ dSigma)


def ref_hessian(s: lm.LQRSystem, K: np.ndarray) -> np.ndarray:
    cl = ref_closed_loop(s, K)
    k, d = K.shape
    cols = [ref_hvp(s, K, e.reshape(k, d), cl).ravel() for e in np.eye(k * d)]
    H = np.column_stack(cols)
    return 0.5 * (H + H.T)


def ref_meta_gradient(S: lm.SystemSet, K: np.ndarray, eta: float) -> np.ndarray:
    G = np.zeros_like(K)
    for s, p in zip(S, S.weights, strict=True):
        cl = ref_closed_loop(s, K)
        g_adapted = ref_gradient(s, K - eta * 2 * cl[3] @ cl[2])
        G += p * (g_adapted - eta * ref_hvp(s, K, g_adapted, cl))
    return G


# ----------------------------------------------------------------------------- main


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random gain perturbation")
    parser.add_argument(
        "--repeat", type=int, default=50, help="timed calls per figure (hessian: repeat // 10)"
    )
    parser.add_argument(
        "--example", default="paper-20x10", help="bundled example to time on (default paper-20x10)"
    )
    args = parser.parse_args(argv)

    import control

    S = examples.load(args.example)
    s = S[0]
    rng = np.random.default_rng(args.seed)
    K = 0.01 * rng.standard_normal((S.k, S.d))  # the paper sets are open-loop stable: K small is stabilizing
    grads = [lm.gradient(x, K) for x in S]
    eta = 0.1 / max(np.linalg.norm(g) for g in grads)  # inner step of Frobenius size <= 0.1

    load_before = os.getloadavg()
    rows: dict[str, dict[str, Any]] = {}

    def record(
        name: str, ours: Callable[[], Any], ref: Callable[[], Any], repeat: int, ref_name: str
    ) -> None:
        a, b = ours(), ref()
        err = float(
            np.linalg.norm(
                np.asarray(a[0] if isinstance(a, tuple) else a)
                - np.asarray(b[0] if isinstance(b, tuple) else b)
            )
            / np.linalg.norm(np.asarray(b[0] if isinstance(b, tuple) else b))
        )
        rows[name] = {
            "ours": timeit(ours, repeat),
            "reference": {"name": ref_name, **timeit(ref, repeat)},
            "relative_difference": err,
            "target_s": TARGETS.get(name),
        }

    record(
        "gradient",
        lambda: lm.gradient(s, K),
        lambda: ref_gradient(s, K),
        args.repeat,
        "scipy.linalg.solve_discrete_lyapunov x2",
    )
    record(
        "meta_gradient",
        lambda: lm.meta_gradient(S, K, eta),
        lambda: ref_meta_gradient(S, K, eta),
        args.repeat,
        "solve_discrete_lyapunov, 4 solves per system + HVP",
    )
    record(
        "hessian",
        lambda: lm.hessian(s, K),
        lambda: ref_hessian(s, K),
        max(3, args.repeat // 10),
        "solve_discrete_lyapunov, 2 solves per column",
    )
    record(
        "optimal_gain",
        lambda: lm.optimal_gain(s),
        lambda: tuple(np.asarray(x) for x in control.dlqr(s.A, s.B, s.Q, s.R)),
        args.repeat,
        "control.dlqr",
    )
    rows["cost"] = {"ours": timeit(lambda: lm.cost(s, K), args.repeat), "target_s": None}
    load_after = os.getloadavg()

    result = {
        "benchmark": "bench_analytics",
        "example": args.example,
        "d": S.d,
        "k": S.k,
        "n_systems": len(S),
        "eta": eta,
        "seed": args.seed,
        "figures": rows,
        "all_targets_met": all(
            r["ours"]["median_s"] < r["target_s"] for r in rows.values() if r.get("target_s")
        ),
        "all_targets_met_cpu_time": all(
            r["ours"]["cpu_median_s"] < r["target_s"] for r in rows.values() if r.get("target_s")
        ),
        "machine": {
            "cpu_count": os.cpu_count(),
            "loadavg_before": load_before,
            "loadavg_after": load_after,
            "platform": platform.platform(),
        },
        "versions": {
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "control": control.__version__,
            "lqr_meta_analysis": lm.__version__,
        },
        "date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join(
            ["python", "experiments/bench_analytics.py", *(argv if argv is not None else sys.argv[1:])]
        ),
    }
    print(
        f"(d, k) = ({S.d}, {S.k}), {len(S)} systems ({args.example}); load average {load_before[0]:.2f} "
        f"-> {load_after[0]:.2f} on {os.cpu_count()} cores"
    )
    print(
        f"{'quantity':<14} {'ours (median)':>14} {'ours (min)':>11} {'ours (cpu)':>11} {'reference':>11} "
        f"{'speed-up':>9} {'target':>8}"
        f" {'rel. diff':>10}"
    )
    for name, r in rows.items():
        o = r["ours"]
        ref = r.get("reference")
        tgt = r.get("target_s")
        line = f"{name:<14} {o['median_s'] * 1e3:>11.3f} ms {o['min_s'] * 1e3:>8.3f} ms"
        line += f" {o['cpu_median_s'] * 1e3:>8.3f} ms"
        if ref:
            line += f" {ref['median_s'] * 1e3:>8.3f} ms {ref['median_s'] / o['median_s']:>8.1f}x"
        else:
            line += " " * 21
        line += f" {'' if tgt is None else f'{tgt * 1e3:g} ms':>8}"
        if "relative_difference" in r:
            line += f" {r['relative_difference']:>10.1e}"
        print(line)
    print(
        f"targets (median wall clock): {'all met' if result['all_targets_met'] else 'SOME MISSED'}; "
        f"(median CPU time): {'all met' if result['all_targets_met_cpu_time'] else 'SOME MISSED'}"
    )
    if args.out is not None:
        write_json(args.out, result)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
