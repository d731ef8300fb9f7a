"""Coverage of the identification error bound: how often ||[A_hat - A, B_hat - B]||_2 > eps.

For a 2-state, 1-input plant (open-loop unstable, excited in closed loop around a stabilizing
gain, ``lqr_meta_analysis.tasks.LQRTask.rollout_trajectories``) and each setting (noise
covariance known or estimated; many short rollouts or one long trajectory; confidence 0.95 and
0.8), ``identify`` is run on ``seeds`` independent data sets. Printed and written to JSON: the
number of exceedances against the stated rate ``delta`` (with the Binomial(seeds, delta)
quantile at ``1 - 1e-6`` as the allowance) and the median looseness ``eps / error``.

Run: ``python experiments/identify_coverage.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "identify_coverage"
FULL: dict[str, Any] = {"seeds": 1000, "designs": [[50, 20], [1, 1000]], "confidences": [0.95, 0.8]}
QUICK: dict[str, Any] = {"seeds": 20, "designs": [[10, 10], [1, 100]], "confidences": [0.95, 0.8]}
A = [[1.01, 0.1], [0.0, 0.9]]
B = [[0.0], [1.0]]
PSI = [[0.01, 0.0], [0.0, 0.04]]
K = [[0.5, 0.5]]


def coverage(cfg: dict[str, Any], seed: int) -> list[dict[str, Any]]:
    import numpy as np
    import scipy.stats

    from lqr_meta_analysis import LQRSystem
    from lqr_meta_analysis.sysid.least_squares import identify
    from lqr_meta_analysis.tasks.task_set import as_task

    task = as_task(LQRSystem(A, B, Psi=PSI, Sigma0=0.09 * np.eye(2), name="plant"))
    Theta = np.hstack([np.array(A), np.array(B)])
    rows = []
    streams = np.random.SeedSequence(seed).spawn(len(cfg["designs"]))
    for (N, L), ss in zip(cfg["designs"], streams, strict=True):
        data = []
        for child in ss.spawn(cfg["seeds"]):
            gains = np.repeat(np.array(K)[None], N, axis=0)
            rng = np.random.default_rng(child)
            tr = task.rollout_trajectories(gains, horizon=L, rng=rng, input_noise=1.0)
            data.append((tr.x, tr.u))
        for known in (True, False):
            for conf in cfg["confidences"]:
                ratios, exceed = [], 0
                for x, u in data:
                    ident = identify(x, u, confidence=conf, noise_cov=PSI if known else None)
                    err = float(np.linalg.norm(np.hstack([ident.A, ident.B]) - Theta, 2))
                    exceed += err > ident.eps
                    ratios.append(ident.eps / err)
                delta = 1 - conf
                rows.append(
                    {
                        "rollouts": N, "horizon": L, "noise": "known" if known else "estimated",
                        "confidence": conf, "seeds": cfg["seeds"], "exceedances": int(exceed),
                        "expected_at_most": delta * cfg["seeds"],
                        "allowance": float(scipy.stats.binom.ppf(1 - 1e-6, cfg["seeds"], delta)),
                        "median_looseness": float(np.median(ratios)),
                    }
                )
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    import matplotlib.pyplot as plt

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    rows = coverage(cfg, int(args.seed))
    C.set_style()
    fig, ax = plt.subplots(figsize=(6, 3))
    labels = [f"{r['rollouts']}x{r['horizon']}\n{r['noise']}\nc={r['confidence']:g}" for r in rows]
    ax.bar(range(len(rows)), [r["median_looseness"] for r in rows], color=C.SERIES[1]["color"])
    ax.set_xticks(range(len(rows)), labels, fontsize=6)
    ax.set(ylabel="median eps / error", title="identification bound: looseness (no exceedance is >= 1)")
    png, js = C.save(fig, args, NAME, config=cfg, data={"rows": rows}, seconds=timer.seconds)
    for r in rows:
        print(
            f"{r['rollouts']:>3} x {r['horizon']:<5} noise {r['noise']:<9} confidence {r['confidence']:.2f}: "
            f"{r['exceedances']}/{r['seeds']} exceed (stated rate {r['expected_at_most']:.0f}, "
            f"allowance {r['allowance']:.0f}), median eps/error {r['median_looseness']:.2f}"
        )
    print(f"wrote {png} and {js} ({timer.seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
