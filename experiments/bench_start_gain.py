"""Benchmark: the recommended start of ``lqr-meta check`` (issue 19, "a start worth taking").

For every bundled example and two generated sets (``similar_systems(3, 2, 5, rng=seed + 31)``
and ``similar_systems(20, 10, 5, rng=seed + 1020)``, seeds not tuned on), a full
``check_meta_learnability`` (default options, eta = 1e-5): the mean cost ratio
``sum_i p_i J_i(K) / J_i*`` at the witness and at the recommended start, ``L`` at both, how the
start is certified, the work of the stage, and its time against the whole check. Reference in the
same run: scipy's BFGS on the same mean cost ratio (exact gradient, the package's ``lqr``) from
the recommended start, how much lower it gets (the optimality gap of the bounded descent).
Writes ``<out>/bench_start_gain.json``. Usage::

    python experiments/bench_start_gain.py [--seed 0] [--out DIR] [--quick]
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments._common import parse, parser  # noqa: E402
from lqr_meta_analysis import examples, lqr, provenance  # noqa: E402
from lqr_meta_analysis._core.atomic import write_json  # noqa: E402
from lqr_meta_analysis.certify.meta_learnability import check_meta_learnability  # noqa: E402
from lqr_meta_analysis.errors import NotStabilizingError  # noqa: E402
from lqr_meta_analysis.generate import similar_systems  # noqa: E402
from lqr_meta_analysis.maml import optimal_costs  # noqa: E402
from lqr_meta_analysis.sweep import to_jsonable  # noqa: E402

ETA = 1e-5
COLUMNS = (("witness_mean_cost_ratio", "witness", ".4g"), ("start_mean_cost_ratio", "start", ".4g"),
           ("witness_L", "L witness", ".4g"), ("start_L", "L start", ".4g"), ("bfgs_gap", "BFGS gap", ".1e"),
           ("iterations", "its", "d"), ("stage_seconds", "stage s", ".2f"),
           ("check_seconds", "check s", ".2f"))


def _bfgs_gap(S, K0: np.ndarray) -> float:
    """Mean cost ratio at K0 minus the value scipy's BFGS reaches from K0 (>= 0 up to rounding)."""
    w = S.weights / optimal_costs(S)

    def f(x):
        try:
            cls = [lqr.evaluate(s, x.reshape(K0.shape)) for s in S]
        except NotStabilizingError:
            return np.inf, np.zeros_like(x)
        return (float(sum(wi * c.cost for wi, c in zip(w, cls, strict=True))),
                sum(wi * c.gradient for wi, c in zip(w, cls, strict=True)).ravel())

    f0 = f(K0.ravel())[0]
    res = scipy.optimize.minimize(f, K0.ravel(), jac=True, method="BFGS",
                                  options={"maxiter": 2000, "gtol": 1e-12})
    return float(f0 - min(res.fun, f0))


def _row(name: str, S: Any, seed: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    res = check_meta_learnability(S, eta=ETA, rng=seed)
    row: dict[str, Any] = {"set": name, "d": S.d, "k": S.k, "n": len(S), "verdict": res.verdict,
                           "check_seconds": time.perf_counter() - t0,
                           "stage_seconds": res.timings.get("recommended_start"),
                           "timings": dict(res.timings)}
    rs = res.recommended_start
    if rs is not None:
        steps = None if rs.steps is None else {"r": rs.steps.r, "eta": rs.steps.eta, "alpha": rs.steps.alpha}
        row.update(source=rs.source, witness_mean_cost_ratio=rs.witness_mean_cost_ratio,
                   start_mean_cost_ratio=rs.mean_cost_ratio, witness_L=rs.witness_objective,
                   start_L=rs.objective, proof=rs.proof.verdict, work=dict(rs.work),
                   iterations=rs.work["cost_descent_iterations"], steps=steps, bfgs_gap=_bfgs_gap(S, rs.gain))
    return row


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(parser(__doc__.splitlines()[0]), argv, __file__)
    sets = [(n, examples.load(n)) for n in examples.names()]
    sets.append((f"generated-3x2-seed{args.seed + 31}", similar_systems(3, 2, 5, rng=args.seed + 31)))
    if not args.quick:
        seed = args.seed + 1020
        sets.append((f"generated-20x10-seed{seed}", similar_systems(20, 10, 5, rng=seed)))
    print(f"{'set':26s} {'(d,k) n':10s} {'verdict':12s} {'source':13s} {'proof':7s} "
          + " ".join(f"{h:>9s}" for _, h, _ in COLUMNS))
    rows = []
    for name, S in sets:
        row = _row(name, S, args.seed)
        rows.append(row)
        cells = " ".join(f"{format(row[k], f) if row.get(k) is not None else '-':>9s}" for k, _, f in COLUMNS)
        print(f"{name:26s} {f'({S.d},{S.k}) {len(S)}':10s} {row['verdict']:12s} {row.get('source', '-'):13s} "
              f"{row.get('proof', '-'):7s} {cells}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "bench_start_gain.json", {"eta": ETA, "seed": args.seed, "rows": to_jsonable(rows),
                                              "provenance": provenance.collect(command=args.command)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
