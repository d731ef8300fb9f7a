"""Counterexample search for Lemmas 1, 3 and 4 of the paper (issue 3); writes a JSON report.

Usage::

    python experiments/search_counterexamples.py --seed 0 --out results/counterexamples.json
    python experiments/search_counterexamples.py --quick   # a few seconds

The JSON holds the configuration, the seed, package versions, the largest ratio
exact / bound found for every claim, the instance attaining it (matrices, K, both values), and
the list of violated claims. Orchestration only: the computation is
:func:`lqr_meta_analysis.certify.hessian_bounds.search_counterexamples`.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import scipy

from lqr_meta_analysis._core.atomic import write_json
from lqr_meta_analysis._core.values import to_jsonable
from lqr_meta_analysis.certify.hessian_bounds import search_counterexamples


def _git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("results/counterexamples.json"))
    ap.add_argument("--quick", action="store_true", help="small search (for smoke tests)")
    args = ap.parse_args(argv)
    config = dict(
        sizes=((1, 1), (2, 1), (2, 2), (3, 2), (4, 2), (5, 3)), n_random=50, n_local=2, local_iter=200
    )
    if args.quick:
        config = dict(sizes=((1, 1), (2, 1), (3, 2)), n_random=6, n_local=1, local_iter=40)
    claims = (
        "lemma3_paper",
        "lemma3_corrected",
        "lemma4_paper",
        "lemma4_corrected",
        "lemma4_paper_small_step",
        "lemma1_paper",
        "lemma1_fazel",
    )
    res = search_counterexamples(**config, claims=claims, rng=args.seed)
    report = {
        "format": "lqr-meta/counterexamples",
        "version": 1,
        "config": {**config, "seed": args.seed, "quick": args.quick, "claims": claims},
        "result": res.to_dict(),
        "provenance": {
            "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
            "python": platform.python_version(),
            "versions": {"numpy": np.__version__, "scipy": scipy.__version__},
            "date_utc": datetime.datetime.now(datetime.UTC).isoformat(),
            "git_revision": _git_revision(),
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, to_jsonable(report))
    print(f"search took {res.seconds:.1f} s; wrote {args.out}")
    for name, v in sorted(res.largest.items()):
        flag = "VIOLATED" if name in res.violations else "holds"
        print(f"  {name:18s} largest exact/bound = {v['ratio']:.6g}  ({flag})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
