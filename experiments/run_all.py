"""Run every experiment (``--quick`` for the CI-sized versions) and print a timing table.

``python experiments/run_all.py [--quick] [--seed 0] [--out paper_figs] [--only fig1_learning_curves ...]``

Extra arguments (``--workers``, ``--scheduler``) are passed to every experiment. The table
(figure, command, seconds) is also written to ``<out>/timings[-quick].json``.
"""

from __future__ import annotations

import argparse
import importlib
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

EXPERIMENTS = (
    "fig1_learning_curves",
    "fig_estimators",
    "fig_bias_variance",
    "fig_phase_diagram",
    "fig_bound_tightness",
    "fig_heldout",
    "fig_pendulum",
    "identify_coverage",
    "fig_estimator_table",
    "fig1_20x10",
    "fig_meta_benefit",
)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", type=Path, default=None, help="default paper_figs (paper_figs/quick with --quick)"
    )
    p.add_argument("--only", nargs="*", choices=EXPERIMENTS, default=None)
    args, rest = p.parse_known_args(argv)
    if args.out is None:
        args.out = C.DEFAULT_OUT / "quick" if args.quick else C.DEFAULT_OUT
    rows = []
    for name in args.only or EXPERIMENTS:
        mod = importlib.import_module(f"experiments.{name}")
        sub = ["--seed", str(args.seed), "--out", str(args.out), *(["--quick"] if args.quick else []), *rest]
        t0 = time.perf_counter()
        status = mod.main(sub)
        seconds = time.perf_counter() - t0
        cmd = shlex.join(["python", f"experiments/{name}.py", *sub])
        rows.append({"figure": name, "command": cmd, "seconds": seconds, "status": status})
        print(f"{name:24s} {seconds:8.1f} s   {cmd}", flush=True)
    from lqr_meta_analysis import provenance
    from lqr_meta_analysis._core.atomic import write_json

    write_json(
        Path(args.out) / f"timings{'-quick' if args.quick else ''}.json",
        {"rows": rows, "provenance": provenance.collect()},
    )
    return max((r["status"] for r in rows), default=0)


if __name__ == "__main__":
    raise SystemExit(main())
