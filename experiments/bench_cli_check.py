"""Benchmark: wall time of ``lqr-meta check paper-2x2`` as a user runs it (issue 3: under 3 s,
start-up included). The child's CPU time (user + sys) is recorded too: on a shared, loaded
machine it is the better estimate of the wall time on an idle one.

Each repeat runs the installed console script in a fresh subprocess (interpreter start-up,
imports, the full check with the short counterexample search, the JSON write) and times it
with ``time.perf_counter`` around ``subprocess.run``. Writes ``bench_cli_check.json`` with every
wall time, the median, the machine's load average before and after, the exit codes and the
provenance. Usage::

    python experiments/bench_cli_check.py [--repeats 5] [--systems paper-2x2] [--out DIR] [--quick]
        [--env OPENBLAS_NUM_THREADS=1] [--target SECONDS]

``lqr-meta`` limits BLAS to one thread itself (threadpoolctl, in ``cli.main``); ``--env`` runs the
child with extra environment variables, e.g. to compare with a limit set before start-up. The
default target is 3 s for ``paper-2x2`` and 10 s otherwise (issue 3: 5 systems at (20, 10)).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from lqr_meta_analysis import provenance
from lqr_meta_analysis._core.atomic import write_json

REPO = Path(__file__).resolve().parent.parent
TARGET_SECONDS = {"paper-2x2": 3.0}
DEFAULT_TARGET = 10.0


def _lqr_meta() -> list[str]:
    exe = Path(sys.executable).with_name("lqr-meta")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("lqr-meta")
    return [found] if found else [sys.executable, "-m", "lqr_meta_analysis.cli"]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--systems", default="paper-2x2")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="passed to lqr-meta check --seed")
    parser.add_argument("--quick", action="store_true", help="benchmark `check --quick` instead")
    parser.add_argument("--out", type=Path, default=REPO / "paper_figs")
    parser.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                        help="extra environment variable for the child (repeatable)")
    parser.add_argument("--target", type=float, default=None, help="target wall seconds")
    args = parser.parse_args(argv)
    target = args.target if args.target is not None else TARGET_SECONDS.get(args.systems, DEFAULT_TARGET)
    extra_env = dict(item.split("=", 1) for item in args.env)
    env = {**os.environ, **extra_env}

    cmd = [*_lqr_meta(), "check", args.systems, "--seed", str(args.seed)]
    if args.quick:
        cmd.append("--quick")
    runs = []
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            out = Path(tmp) / f"check{i}.json"
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            proc = subprocess.run(
                [*cmd, "--json", str(out)], cwd=tmp, capture_output=True, text=True, env=env
            )
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            runs.append(
                {
                    "wall_seconds": wall,
                    "cpu_seconds": cpu,
                    "exit_status": proc.returncode,
                    "first_line": (proc.stdout.splitlines() or [""])[0],
                }
            )
            line = runs[-1]["first_line"]
            print(f"run {i}: wall {wall:.3f} s, cpu {cpu:.3f} s, exit {proc.returncode}: {line}")
    load_after = os.getloadavg()
    walls = [r["wall_seconds"] for r in runs]
    cpus = [r["cpu_seconds"] for r in runs]
    result = {
        "benchmark": "lqr-meta check wall time (subprocess, start-up included)",
        "command": " ".join(cmd),
        "repeats": args.repeats,
        "wall_seconds": walls,
        "median_seconds": statistics.median(walls),
        "min_seconds": min(walls),
        "cpu_seconds": cpus,
        "median_cpu_seconds": statistics.median(cpus),
        "target_seconds": target,
        "meets_target": statistics.median(walls) < target,
        "extra_env": extra_env,
        "runs": runs,
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "provenance": provenance.collect(command=[sys.executable, *sys.argv]),
    }
    stem = "bench_cli_check" if args.systems == "paper-2x2" and not args.quick else (
        f"bench_cli_check_{args.systems}{'_quick' if args.quick else ''}")
    path = args.out / f"{stem}.json"
    write_json(path, result)
    print(
        f"wall: median {result['median_seconds']:.3f} s, min {result['min_seconds']:.3f} s; "
        f"cpu (user + sys of the child): median {result['median_cpu_seconds']:.3f} s "
        f"(target < {target} s); load average {load_before[0]:.2f} -> {load_after[0]:.2f}"
    )
    print(f"wrote {path}")
    return 0 if all(r["exit_status"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
