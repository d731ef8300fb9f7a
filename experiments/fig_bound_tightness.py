"""(d) Tightness of the Lemma 1 and Lemma 3 bounds across random systems.

Systems: ``generate.similar_systems(d, k, n, include_nominal=False)`` (the paper's recipe, open-loop
stable) for several ``(d, k)``; each system is evaluated at two gains, ``K = 0`` and its optimum
``K* = optimal_gain``. The package computes everything:

* Lemma 1 (:func:`lqr_meta_analysis.certify.lemma1.step_radii`): the printed radius
  (``paper_radius``, which is 0 at ``K = 0`` because of its ``||K||`` term), the Fazel-form radius
  without that term, and the certified small-gain radius, each divided by the (estimated) real
  stability radius: a ratio < 1 is a safe (conservative) bound, the smaller the looser.
* Lemma 3 (:func:`lqr_meta_analysis.certify.hessian_bounds.lemma3_check`): ``exact / bound`` with
  ``exact = ||Hessian of J at K||`` (ratio <= 1 when the bound holds; the smaller, the looser), for
  the paper's bound ``2 c1 + 4 c2``, the corrected (proved) bound ``2 c1 + 8 sqrt(m) c2`` and the
  corrected chain with exact norms (``sharp_bound``).

Run: ``python experiments/fig_bound_tightness.py [--quick] [--seed 0] [--out paper_figs]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402
from lqr_meta_analysis._core.values import ratio

NAME = "fig_bound_tightness"
FULL = {"dims": [[1, 1], [2, 1], [2, 2], [4, 2], [6, 3]], "systems_per_dim": 25, "spread": 0.25}
QUICK = {"dims": [[1, 1], [2, 2]], "systems_per_dim": 2, "spread": 0.25}
LEMMA1 = (
    ("paper_over_real", "as printed (with ||K||)"),
    ("fazel_over_real", "without ||K|| (Fazel form)"),
    ("small_gain_over_real", "certified small-gain radius"),
)


def task(config: dict[str, Any], rng: Any) -> list[dict[str, Any]]:
    """Radii and Lemma 3 checks for ``systems_per_dim`` systems of one dimension at K = 0 and K*."""
    import numpy as np

    from lqr_meta_analysis.certify.hessian_bounds import lemma3_check
    from lqr_meta_analysis.certify.lemma1 import step_radii
    from lqr_meta_analysis.generate import similar_systems
    from lqr_meta_analysis.lqr import optimal_gain

    S = similar_systems(
        config["d"],
        config["k"],
        config["systems_per_dim"],
        spread=config["spread"],
        rng=rng,
        include_nominal=False,
    )
    rows = []
    for s in S:
        for at, K in (("K=0", np.zeros((s.k, s.d))), ("K*", optimal_gain(s)[0])):
            r = step_radii(s, K).to_dict()
            h = lemma3_check(s, K).to_dict()
            rows.append({"d": s.d, "k": s.k, "system": s.label, "at": at, "lemma1": r, "lemma3": h})
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    import numpy as np

    from lqr_meta_analysis.certify.hessian_bounds import ROUNDING_RTOL
    from lqr_meta_analysis.sweep import run_sweep

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    configs = [
        {"d": d, "k": k, "systems_per_dim": cfg["systems_per_dim"], "spread": cfg["spread"]}
        for d, k in cfg["dims"]
    ]
    res = run_sweep(
        task,
        configs,
        seeds=1,
        seed_scheme="per_task",
        **C.sweep_kwargs(args, NAME),
    )
    rows = [row for result in res.results() for row in result]
    ratios: dict[str, list[float | None]] = {key: [] for key, _ in LEMMA1}
    lemma3: dict[str, list[float | None]] = {"bound": [], "corrected_bound": [], "sharp_bound": []}
    for row in rows:
        l1, l3 = row["lemma1"], row["lemma3"]
        for key, _ in LEMMA1:
            ratios[key].append(l1["conservativeness"].get(key))
        lemma3["bound"].append(l3["ratio"])
        lemma3["corrected_bound"].append(l3["corrected_ratio"])
        lemma3["sharp_bound"].append(ratio(l3["exact"], l3["sharp_bound"]))
    for row, *vals in zip(rows, *ratios.values(), *lemma3.values(), strict=True):
        row["ratios"] = dict(
            zip(
                [*(f"lemma1_{k}" for k in ratios), *(f"lemma3_exact_over_{k}" for k in lemma3)],
                vals,
                strict=True,
            )
        )

    import matplotlib.pyplot as plt

    C.set_style()

    def positive_log10(vals: list[float | None]) -> np.ndarray:
        a = C.as_float_array(vals)
        return np.log10(a[np.isfinite(a) & (a > 0)])

    def log_bins(groups: Any) -> np.ndarray:
        """40 bins over the log10 range of all groups (and 0), at least up to 0.5."""
        v = np.concatenate([positive_log10(g) for g in groups] + [np.array([0.0])])
        return np.linspace(np.floor(v.min()), max(0.5, np.ceil(v.max())), 40)

    def step_hist(ax: Any, v: np.ndarray, bins: np.ndarray, i: int, label: str) -> None:
        st = C.style(i, markers=False)
        ax.hist(
            v,
            bins=bins,
            histtype="step",
            linewidth=1.6,
            color=st["color"],
            linestyle=st["linestyle"],
            label=label,
            log=True,
        )

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True)
    bins1 = log_bins(ratios.values())
    for i, (key, label) in enumerate(LEMMA1):
        v = positive_log10(ratios[key])
        zeros = sum(1 for x in ratios[key] if x == 0)
        extra = f"; + {zeros} zeros at K = 0, not drawn" if zeros else ""
        step_hist(ax1, v, bins1, i, f"{label} (n = {v.size}{extra})")
    ax1.axvline(0, color="0.4", linewidth=0.8)
    ax1.set_xlabel("log10( bound / real stability radius )   (< 0: safe; further left: looser)")
    ax1.set_ylabel("count (systems x gains, log scale)")
    ax1.set_title("Lemma 1: radius of stabilizing steps ||K - K'||")
    ax1.legend(loc="upper left", fontsize=7)
    violations: dict[str, int] = {}
    bins3 = log_bins(lemma3.values())
    for i, (key, label) in enumerate(
        (
            ("bound", "paper's 2c1 + 4c2"),
            ("corrected_bound", "corrected 2c1 + 8 sqrt(m) c2"),
            ("sharp_bound", "corrected chain, exact norms"),
        )
    ):
        v = positive_log10(lemma3[key])
        if v.size == 0:
            continue
        above = sum(1 for x in lemma3[key] if x is not None and x > 1 + ROUNDING_RTOL)
        step_hist(ax2, v, bins3, i, f"{label} (n = {v.size}, {above} violated)")
        violations[key] = above
    ax2.axvline(0, color="0.4", linewidth=0.8)
    ax2.set_xlabel(
        "log10( ||Hessian J(K)|| / Lemma 3 bound )   (> 0: bound violated;\n"
        "ratio = 1 up to rounding (1e-9) counts as holding)"
    )
    ax2.set_ylabel("count (systems x gains, log scale)")
    ax2.set_title("Lemma 3: Hessian norm bound")
    ax2.legend(loc="upper left", fontsize=7)
    dims = ", ".join(f"({d},{k})" for d, k in cfg["dims"])
    fig.suptitle(
        f"Bound tightness over {len(rows) // 2} random systems (d, k) in {{{dims}}}, at K = 0 and K*",
        fontsize=10,
    )
    C.save(
        fig,
        args,
        NAME,
        config=cfg,
        seconds=timer.seconds,
        data={
            "lemma1_over_real": ratios,
            "lemma3_exact_over_bound": lemma3,
            "lemma3_violations": violations,
            "violation_rtol": ROUNDING_RTOL,
            "rows": rows,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
