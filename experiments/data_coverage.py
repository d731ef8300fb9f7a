"""Coverage of the ellipsoid data certificates: how often a certified gain destabilizes a true system.

Family: the first ``n_tasks`` tasks of ``chain3`` of ``experiments/bench_data_certificate.py``
(d = 3, k = 1, open-loop unstable; 3 of its 5 tasks, to keep 1000 draws under ~10 minutes on 2
cores), data as there (rollouts of 50 steps, ``u = -K0 x + 0.5 e``, known ``Psi``). Each of
``draws`` independent draws records two data sets per task, identified at every joint failure
rate ``delta`` (per task ``1 - delta / n_tasks``, ``sysid.identify``):

* ``T_synthesis`` transitions per task, where the synthesis
  (``certify.ellipsoid.synthesize_gain_from_data``) certifies often but not always; counted: draws
  whose certified gain destabilizes a true system;
* ``T_analysis`` transitions per task, for the analysis (``certify_gain_from_data``) of gains on
  the segment ``(1 - t) K0`` (``K0`` the nominal LQR gain, ``t = 1`` the unstable ``K = 0``) at
  which the largest true spectral radius is ``rho_targets`` (``scipy.optimize.brentq`` on
  ``lqr.spectral_radius``): a marginal gain that the analysis certifies in part of the draws, one
  at the edge (0.99) and a bad one (1.01, it destabilizes one true system slightly); counted: draws
  certifying the bad gain.

Also counted, per data size: draws in which some true ``[A_i, B_i]`` lies outside its ellipsoid
(``ModelSet.contains``; the event that the stated confidence bounds). Each count is compared with
``delta * draws`` and the Binomial(draws, delta) quantile at ``1 - 1e-6`` (the allowance, as in
``identify_coverage.py``).

Run: ``python experiments/data_coverage.py [--quick] [--seed 0] [--out paper_figs] [--workers 2]``
(resumable: results stream to ``<out>/sweeps/data_coverage-seed0/``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import (
    _common as C,  # noqa: E402
    bench_data_certificate as B,  # noqa: E402
)

NAME = "data_coverage"
FULL: dict[str, Any] = {
    "family": "chain3",
    "n_tasks": 3,
    "draws": 1000,
    "deltas": [0.05, 0.2],
    "T_synthesis": 100,
    "T_analysis": 5000,
    "rho_targets": {"marginal": 0.95, "edge": 0.99, "bad": 1.01},
    "horizon": 50,
    "input_noise": 0.5,
}
QUICK: dict[str, Any] = {**FULL, "draws": 20}


def systems(cfg: dict[str, Any]) -> tuple[Any, Any]:
    """The first ``n_tasks`` true systems of the family and its ``K0``."""
    from lqr_meta_analysis import SystemSet

    S, _, K0 = B.family(cfg["family"])
    return SystemSet(list(S)[: cfg["n_tasks"]], name=f"{cfg['family']}[:{cfg['n_tasks']}]"), K0


def tasks_and_gains(cfg: dict[str, Any]) -> tuple[Any, Any, dict[str, Any]]:
    """The true systems, ``K0`` and the gains ``(1 - t) K0`` with the target true radii."""
    import numpy as np
    import scipy.optimize

    S, K0 = systems(cfg)
    ts = np.linspace(0.0, 1.0, 201)
    rho = [B.true_rho(S, (1 - t) * K0) for t in ts]
    gains = {}
    for label, target in cfg["rho_targets"].items():
        j = next(i for i, r in enumerate(rho) if r >= target)  # first grid point past the target
        t = scipy.optimize.brentq(
            lambda t, target=target: B.true_rho(S, (1 - t) * K0) - target, ts[j - 1], ts[j], xtol=1e-12
        )
        gains[label] = (1 - t) * K0
    return S, K0, gains


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """One data draw: both data sets, identified at every ``delta``; the certificates' outcomes."""
    import numpy as np

    from lqr_meta_analysis.certify.ellipsoid import certify_gain_from_data, synthesize_gain_from_data

    S, K0 = systems(config)
    gains = {k: np.array(v) for k, v in config["gains"].items()}
    data = {
        "synthesis": B.rollouts(S, K0, config["T_synthesis"], config, rng),
        "analysis": B.rollouts(S, K0, config["T_analysis"], config, rng),
    }
    out: dict[str, Any] = {}
    for delta in config["deltas"]:
        row: dict[str, Any] = {}
        for which, d in data.items():
            _, sets = B.identify_data(S, d, delta)
            row[f"{which}_missed"] = [not m.contains(s.A, s.B) for m, s in zip(sets, S, strict=True)]
            if which == "synthesis":
                cert = synthesize_gain_from_data(sets)
                ok = cert.status == "certified"
                row["synthesis"] = {
                    "certified": ok,
                    "true_rho": B.true_rho(S, cert.K) if ok else None,
                    "K": cert.K if ok else None,
                }
            else:
                row["analysis"] = {
                    label: {
                        "certified": certify_gain_from_data(sets, K).status == "certified",
                        "true_rho": B.true_rho(S, K),
                    }
                    for label, K in gains.items()
                }
        out[str(delta)] = row
    return out


def count(results: list[dict[str, Any]], cfg: dict[str, Any]) -> list[dict[str, Any]]:
    """Per ``delta``: the coverage counts with the stated rate and the binomial allowance."""
    import scipy.stats

    n = len(results)
    rows = []
    for delta in cfg["deltas"]:
        rs = [r[str(delta)] for r in results]
        allowance = float(scipy.stats.binom.ppf(1 - 1e-6, n, delta))
        syn = [r["synthesis"] for r in rs]
        row: dict[str, Any] = {
            "delta": delta,
            "draws": n,
            "expected_at_most": delta * n,
            "allowance": allowance,
            "synthesis_certified": sum(s["certified"] for s in syn),
            "synthesis_destabilizing": sum(s["certified"] and not s["true_rho"] < 1 for s in syn),
            "synthesis_max_true_rho": max((s["true_rho"] for s in syn if s["certified"]), default=None),
            "ellipsoid_missed_synthesis_data": sum(any(r["synthesis_missed"]) for r in rs),
            "ellipsoid_missed_analysis_data": sum(any(r["analysis_missed"]) for r in rs),
            "analysis": {},
        }
        for label in cfg["rho_targets"]:
            a = [r["analysis"][label] for r in rs]
            rho = a[0]["true_rho"]
            certified = sum(x["certified"] for x in a)
            row["analysis"][label] = {
                "true_rho": rho,
                "certified": certified,
                "destabilizing_certified": certified if not rho < 1 else 0,
            }
        rows.append(row)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    import matplotlib.pyplot as plt
    import numpy as np

    from lqr_meta_analysis.sweep import run_sweep

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    cfg["family_spec"] = B.FAMILIES[cfg["family"]]
    S, K0, gains = tasks_and_gains(cfg)
    config = {
        k: cfg[k]
        for k in (
            "family",
            "n_tasks",
            "deltas",
            "T_synthesis",
            "T_analysis",
            "rho_targets",
            "horizon",
            "input_noise",
        )
    }
    config["gains"] = {k: v.tolist() for k, v in gains.items()}
    res = run_sweep(task, [config], seeds=cfg["draws"], **C.sweep_kwargs(args, NAME))
    results = [r for r in res.results() if r is not None]
    rows = count(results, cfg)
    summary = B.family_summary(cfg["family"])
    data = {
        "rows": rows,
        "K0": K0,
        "gains": gains,
        "gain_true_rho": {k: B.true_rho(S, K) for k, K in gains.items()},
        "closed_loop_rho_K0": [summary["closed_loop_rho_K0"][i] for i in range(cfg["n_tasks"])],
        "open_loop_rho": [summary["open_loop_rho"][i] for i in range(cfg["n_tasks"])],
        "draw_results": results,
    }

    C.set_style()
    fig, ax = plt.subplots(figsize=(8, 3.8), constrained_layout=True)
    # (label, count of a row, colour index): colour 2 (orange) marks the events bounded by delta
    bars = [
        ("synthesis certified", lambda r: r["synthesis_certified"], 0),
        ("synthesis certified,\ndestabilizes", lambda r: r["synthesis_destabilizing"], 2),
    ]
    for label in cfg["rho_targets"]:
        rho = data["gain_true_rho"][label]
        bars.append(
            (
                f"analysis certifies\n{label} gain (rho {rho:.2f})",
                lambda r, lab=label: r["analysis"][lab]["certified"],
                2 if rho >= 1 else 1,
            )
        )
    bars += [
        (
            f"true system outside\nits ellipsoid, T = {cfg['T_synthesis']}",
            lambda r: r["ellipsoid_missed_synthesis_data"],
            2,
        ),
        (
            f"true system outside\nits ellipsoid, T = {cfg['T_analysis']}",
            lambda r: r["ellipsoid_missed_analysis_data"],
            2,
        ),
    ]
    width = 0.8 / len(rows)
    x = np.arange(len(bars))
    for j, r in enumerate(rows):
        counts = [f(r) for _, f, _ in bars]
        pos = x + (j - (len(rows) - 1) / 2) * width
        ax.bar(
            pos,
            [c / r["draws"] for c in counts],
            width,
            hatch=C.HATCHES[j],
            color=[C.SERIES[c]["color"] for _, _, c in bars],
            edgecolor="white",
            alpha=1.0 if j == 0 else 0.55,
            label=f"delta = {r['delta']:g} (line: delta)",
        )
        for p_, c in zip(pos, counts, strict=True):
            ax.text(p_, c / r["draws"] + 0.015, str(c), ha="center", va="bottom", fontsize=6)
        ax.hlines(
            r["delta"],
            -0.5,
            len(bars) - 0.5,
            colors="0.3",
            linestyles=C.SERIES[j]["linestyle"],
            linewidth=0.9,
        )
    ax.set_xticks(x, [b[0] for b in bars], fontsize=7, rotation=30, ha="right")
    ax.set(
        ylabel=f"fraction of {rows[0]['draws']} draws (counts on the bars)",
        ylim=(0, 1.1),
        title=f"ellipsoid data certificates, {cfg['family']}[:{cfg['n_tasks']}]: "
        f"T = {cfg['T_synthesis']} (synthesis) and {cfg['T_analysis']} (analysis) per task\n"
        "orange bars (height 0 here): events whose rate must stay below delta",
    )
    ax.legend(fontsize=7, loc="upper right")
    png, js = C.save(fig, args, NAME, config=cfg, data=data, seconds=timer.seconds)

    print(
        f"{cfg['family']}[:{cfg['n_tasks']}]: open-loop rho {[round(v, 3) for v in data['open_loop_rho']]}, "
        f"gains (1 - t) K0 with true max rho "
        + ", ".join(f"{k} {v:.4f}" for k, v in data["gain_true_rho"].items())
    )
    for r in rows:
        a = r["analysis"]
        analysis = ", ".join(f"{k} {v['certified']}" for k, v in a.items())
        print(
            f"delta {r['delta']:g} ({r['draws']} draws, stated rate {r['expected_at_most']:.0f}, "
            f"allowance {r['allowance']:.0f}):\n"
            f"  synthesis (T = {cfg['T_synthesis']}): certified {r['synthesis_certified']}, destabilizing "
            f"{r['synthesis_destabilizing']} (max true rho certified {r['synthesis_max_true_rho']})\n"
            f"  analysis (T = {cfg['T_analysis']}): certified {analysis}; destabilizing gain certified "
            f"{a['bad']['destabilizing_certified']}\n"
            f"  some true system outside its ellipsoid: {r['ellipsoid_missed_synthesis_data']} "
            f"(T = {cfg['T_synthesis']}), {r['ellipsoid_missed_analysis_data']} (T = {cfg['T_analysis']})"
        )
    print(f"wrote {png} and {js} ({timer.seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
