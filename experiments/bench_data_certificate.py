"""Benchmark: transitions needed by the ellipsoid data certificate against the small-gain test.

Families (``FAMILIES``; each ``n_tasks`` open-loop unstable tasks ``A_i = A0 + s N(0, 1)``,
``B_i = B0 + s N(0, 1)`` entrywise, from the family's own fixed seed; ``Q = I``, ``R = I``, known
process noise ``Psi``, ``x_0 ~ N(0, I)``): ``chain3`` (d = 3, k = 1, a chain: the input reaches
the unstable first state through the two others), ``twomode4`` (d = 4, k = 2, an unstable
rotation coupled to a stable block, one input per block) and ``dense3`` (d = 3, k = 1, the
package's generator ``generate.similar_systems`` with ``nominal_rho = 1.15``: dense ``U[0, 1)``
nominal matrices). ``K0`` is the LQR gain of the nominal ``(A0, B0)``; every task is checked to be
open-loop unstable and stabilized by ``K0``.

For each family, each number of transitions per task ``T`` of the grid and each of ``draws``
independent data draws: every task is rolled out ``T / horizon`` times with
``u = -K0 x + input_noise e`` (``LQRTask.rollout_trajectories``) and identified with the known
``Psi`` at confidence ``1 - 0.05 / n_tasks`` (``sysid.identify``: jointly 0.95); then, on the
same identifications, (a) the ellipsoid synthesis (``certify.ellipsoid.synthesize_gain_from_data``),
(b) the ellipsoid analysis of ``K0`` (``certify_gain_from_data``), (c) the small-gain test
(``certify.robust.certify_robust_stabilizer`` with ``gain = K0``: its best candidate, and its
verdict on ``K0`` alone). Recorded: certified or not, for every certified gain the largest
spectral radius over the *true* systems (a certified gain with radius >= 1 is counted and
printed as a violation), the seconds of each method.

Printed and in the JSON: per family and method the certified fraction at each ``T``, the
smallest grid ``T`` certified in at least half of the draws (``T50``; also interpolated on the
log grid) and the ratios ``T50(small gain) / T50(ellipsoid)`` (the issue's target: >= 10); the
median seconds of one ``certify_gain_from_data`` call on the family's task set (with and without
the exact proof, ``timing_repeats`` calls on one data set at ``timing_T``).

Run: ``python experiments/bench_data_certificate.py [--quick] [--seed 0] [--out paper_figs]
[--workers 2]`` (resumable: results stream to ``<out>/sweeps/bench_data_certificate-seed0/``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "bench_data_certificate"

#: The families. ``A0``/``B0`` given explicitly, or ``generator`` (``similar_systems`` arguments).
FAMILIES: dict[str, dict[str, Any]] = {
    "chain3": {
        "A0": [[1.15, 1.0, 0.0], [0.0, 0.9, 1.0], [0.0, 0.0, 0.5]],
        "B0": [[0.0], [0.0], [1.0]],
        "Psi": [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]],
        "n_tasks": 5,
        "perturbation": 0.02,
        "family_seed": 1,
    },
    "twomode4": {
        # 1.12 x rotation by 0.4 rad (unstable), coupled (0.2) to a stable upper-triangular block
        "A0": [
            [1.0316, 0.4361, 0.2, 0.0],
            [-0.4361, 1.0316, 0.0, 0.0],
            [0.0, 0.0, 0.95, 0.3],
            [0.0, 0.0, 0.0, 0.7],
        ],
        "B0": [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]],
        "Psi": [[0.01, 0, 0, 0], [0, 0.01, 0, 0], [0, 0, 0.005, 0], [0, 0, 0, 0.005]],
        "n_tasks": 5,
        "perturbation": 0.02,
        "family_seed": 2,
    },
    "dense3": {
        "generator": {"d": 3, "k": 1, "nominal_rho": 1.15, "rng": 0},
        "Psi": [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]],
        "n_tasks": 5,
        "perturbation": 0.02,
        "family_seed": 0,
    },
}

FULL: dict[str, Any] = {
    "families": ["chain3", "twomode4", "dense3"],
    "transitions": [50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000],
    "draws": 10,
    "horizon": 50,
    "input_noise": 0.5,
    "joint_delta": 0.05,
    "timing_T": 2000,
    "timing_repeats": 20,
}
QUICK: dict[str, Any] = {
    "families": ["chain3"],
    "transitions": [100, 1000, 10000],
    "draws": 2,
    "horizon": 50,
    "input_noise": 0.5,
    "joint_delta": 0.05,
    "timing_T": 1000,
    "timing_repeats": 3,
}
METHODS = (
    ("ellipsoid_synthesis", "ellipsoid: synthesis (common gain)"),
    ("ellipsoid_analysis", "ellipsoid: analysis of K0"),
    ("small_gain", "small gain (best of K0, witness, refined)"),
    ("small_gain_K0", "small gain: K0 alone"),
)


def family(name: str) -> tuple[Any, Any, Any]:
    """``(true systems, nominal system, K0)`` of a family (deterministic: the family's seed)."""
    import numpy as np

    from lqr_meta_analysis import LQRSystem, SystemSet, lqr
    from lqr_meta_analysis.generate import similar_systems

    spec = FAMILIES[name]
    Psi = np.array(spec["Psi"], dtype=float)
    if "generator" in spec:
        g = spec["generator"]
        nominal = similar_systems(
            g["d"], g["k"], 1, rng=g["rng"], rho_max=None, nominal_rho=g["nominal_rho"]
        )[0]
        A0, B0 = nominal.A, nominal.B
    else:
        A0, B0 = np.array(spec["A0"], dtype=float), np.array(spec["B0"], dtype=float)
    d, k = B0.shape
    nominal = LQRSystem(A0, B0, Psi=Psi, name=f"{name}-nominal")
    rng = np.random.default_rng(spec["family_seed"])
    s = spec["perturbation"]
    systems = SystemSet(
        [
            LQRSystem(
                A0 + s * rng.standard_normal((d, d)),
                B0 + s * rng.standard_normal((d, k)),
                Psi=Psi,
                name=f"{name}-{i}",
            )
            for i in range(spec["n_tasks"])
        ],
        name=name,
    )
    K0, _ = lqr.optimal_gain(nominal)
    return systems, nominal, K0


def family_summary(name: str) -> dict[str, Any]:
    """Open-loop and closed-loop (``K0``) spectral radii of the true systems; refuses a family
    whose tasks are not all open-loop unstable and stabilized by ``K0``."""
    from lqr_meta_analysis import lqr
    from lqr_meta_analysis._core.linalg import spectral_radius_of

    S, _, K0 = family(name)
    open_rho = [spectral_radius_of(s.A) for s in S]
    closed_rho = [lqr.spectral_radius(s, K0) for s in S]
    if not (min(open_rho) > 1 and max(closed_rho) < 1):
        raise RuntimeError(f"family {name}: open-loop radii {open_rho}, closed-loop radii at K0 {closed_rho}")
    return {
        "d": S.d,
        "k": S.k,
        "n_tasks": len(S),
        "K0": K0,
        "open_loop_rho": open_rho,
        "closed_loop_rho_K0": closed_rho,
    }


def rollouts(S: Any, K0: Any, T: int, cfg: dict[str, Any], rng: Any) -> list[tuple[Any, Any]]:
    """``T / horizon`` rollouts of every task with ``u = -K0 x + input_noise e``: ``[(x, u), ...]``."""
    import numpy as np

    from lqr_meta_analysis.tasks.task_set import as_task

    gains = np.repeat(K0[None], T // cfg["horizon"], axis=0)
    out = []
    for s in S:
        tr = as_task(s).rollout_trajectories(
            gains, horizon=cfg["horizon"], rng=rng, input_noise=cfg["input_noise"]
        )
        out.append((tr.x, tr.u))
    return out


def identify_data(S: Any, data: list[tuple[Any, Any]], joint_delta: float) -> tuple[list[Any], list[Any]]:
    """Each task identified with its known ``Psi`` at confidence ``1 - joint_delta / n``.

    Returns ``(identifications, model sets)``."""
    from lqr_meta_analysis.certify.ellipsoid import model_set_from_identification
    from lqr_meta_analysis.sysid.least_squares import identify

    idents, sets = [], []
    for s, (x, u) in zip(S, data, strict=True):
        ident = identify(x, u, confidence=1 - joint_delta / len(S), noise_cov=s.Psi, name=s.label)
        idents.append(ident)
        sets.append(model_set_from_identification(ident.A, ident.B, ident.record, name=s.label))
    return idents, sets


def identify_family(S: Any, K0: Any, T: int, cfg: dict[str, Any], rng: Any) -> tuple[list[Any], list[Any]]:
    """Rollouts of every task around ``K0`` and their identifications: ``(identifications, model sets)``."""
    return identify_data(S, rollouts(S, K0, T, cfg, rng), cfg["joint_delta"])


def true_rho(S: Any, K: Any) -> float:
    from lqr_meta_analysis import lqr

    return max(lqr.spectral_radius(s, K) for s in S)


def task(config: dict[str, Any], rng: Any) -> dict[str, Any]:
    """One family, one ``T``, one data draw: the three methods on the same identifications."""
    import time

    from lqr_meta_analysis import LQRSystem, SystemSet
    from lqr_meta_analysis.certify.ellipsoid import certify_gain_from_data, synthesize_gain_from_data
    from lqr_meta_analysis.certify.robust import certify_robust_stabilizer

    S, _, K0 = family(config["family"])
    t0 = time.perf_counter()
    idents, sets = identify_family(S, K0, config["T"], config, rng)
    out: dict[str, Any] = {
        "family": config["family"],
        "T": config["T"],
        "identify_seconds": time.perf_counter() - t0,
        "eps": [i.eps for i in idents],
        "ball_radius": [m.ball_radius() for m in sets],
    }

    def record(key: str, certified: bool, K: Any, seconds: float, **extra: Any) -> None:
        out[key] = {
            "certified": bool(certified),
            "seconds": seconds,
            "true_rho": true_rho(S, K) if certified else None,
            "K": K if certified else None,
            **extra,
        }

    t = time.perf_counter()
    syn = synthesize_gain_from_data(sets)
    record(
        "ellipsoid_synthesis",
        syn.status == "certified",
        syn.K,
        time.perf_counter() - t,
        margin=syn.margin,
        message=syn.message,
    )
    t = time.perf_counter()
    ana = certify_gain_from_data(sets, K0)
    record(
        "ellipsoid_analysis",
        ana.status == "certified",
        K0,
        time.perf_counter() - t,
        margin=ana.margin,
        message=ana.message,
    )
    models = SystemSet([LQRSystem(i.A, i.B, name=s.label) for i, s in zip(idents, S, strict=True)])
    t = time.perf_counter()
    sg = certify_robust_stabilizer(
        models, [i.eps for i in idents], [i.confidence for i in idents], gain=K0, rng=int(rng.integers(2**31))
    )
    dt = time.perf_counter() - t
    record(
        "small_gain",
        sg.status == "certified",
        sg.K,
        dt,
        margin=sg.margin,
        required_shrink=sg.required_shrink,
        message=sg.message,
    )
    given = sg.given or {}
    record("small_gain_K0", given.get("status") == "certified", K0, dt, margin=given.get("margin"))
    return out


def timing(name: str, cfg: dict[str, Any], seed: int) -> dict[str, Any]:
    """Median seconds of one ``certify_gain_from_data`` call (all tasks, at ``K0``) on one data set."""
    import statistics
    import time

    import numpy as np

    from lqr_meta_analysis.certify.ellipsoid import certify_gain_from_data

    S, _, K0 = family(name)
    _, sets = identify_family(S, K0, cfg["timing_T"], cfg, np.random.default_rng([seed, 99]))
    out: dict[str, Any] = {"T": cfg["timing_T"], "repeats": cfg["timing_repeats"], "n_tasks": len(S)}
    for prove in (False, True):
        secs, status = [], None
        for _ in range(cfg["timing_repeats"]):
            t = time.perf_counter()
            status = certify_gain_from_data(sets, K0, prove=prove).status
            secs.append(time.perf_counter() - t)
        out["prove" if prove else "no_prove"] = {
            "median_seconds": statistics.median(secs),
            "min_seconds": min(secs),
            "status": status,
        }
    return out


def summarize(rows: list[dict[str, Any]], grid: list[int]) -> dict[str, Any]:
    """Certified fractions per ``T``, ``T50`` per method, the ratios, violations, times."""
    import statistics

    import numpy as np

    frac: dict[str, list[float]] = {}
    for key, _ in (*METHODS, ("ellipsoid_any", "")):
        frac[key] = []
        for T in grid:
            at = [r for r in rows if r["T"] == T]
            if key == "ellipsoid_any":
                ok = [
                    r["ellipsoid_synthesis"]["certified"] or r["ellipsoid_analysis"]["certified"] for r in at
                ]
            else:
                ok = [r[key]["certified"] for r in at]
            frac[key].append(sum(ok) / len(ok))

    def t50(f: list[float]) -> int | None:
        return next((T for T, v in zip(grid, f, strict=True) if v >= 0.5), None)

    def t50_interp(f: list[float]) -> float | None:
        """The crossing of 0.5 on the log-T grid, linear in log T between grid points."""
        for j, v in enumerate(f):
            if v >= 0.5:
                if j == 0:
                    return float(grid[0])
                lo, hi = np.log(grid[j - 1]), np.log(grid[j])
                w = (0.5 - f[j - 1]) / (v - f[j - 1])
                return float(np.exp(lo + w * (hi - lo)))
        return None

    T50 = {key: t50(f) for key, f in frac.items()}
    T50i = {key: t50_interp(f) for key, f in frac.items()}

    def ratio(num: str, den: str) -> dict[str, Any]:
        a, b = T50[num], T50[den]
        ai, bi = T50i[num], T50i[den]
        if b is None:
            return {
                "ratio": None,
                "interpolated": None,
                "lower_bound": False,
                "note": f"{den} never reached 50 %",
            }
        if a is None:
            return {
                "ratio": grid[-1] / b,
                "interpolated": None,
                "lower_bound": True,
                "note": f"{num} never reached 50 % up to T = {grid[-1]}: ratio > {grid[-1] / b:.3g}",
            }
        if b == grid[0]:
            return {
                "ratio": a / b,
                "interpolated": ai / bi,
                "lower_bound": True,
                "note": f"{den} reached 50 % at the smallest T of the grid: ratio >= {a / b:.3g}",
            }
        return {"ratio": a / b, "interpolated": ai / bi, "lower_bound": False, "note": ""}

    ratios = {
        "small_gain / ellipsoid_any": ratio("small_gain", "ellipsoid_any"),
        "small_gain / ellipsoid_synthesis": ratio("small_gain", "ellipsoid_synthesis"),
        "small_gain_K0 / ellipsoid_analysis": ratio("small_gain_K0", "ellipsoid_analysis"),
    }
    violations = [
        {"T": r["T"], "method": key, "true_rho": r[key]["true_rho"], "K": r[key]["K"]}
        for r in rows
        for key, _ in METHODS
        if r[key]["certified"] and not r[key]["true_rho"] < 1
    ]
    seconds = {key: statistics.median(r[key]["seconds"] for r in rows) for key, _ in METHODS}
    seconds["identify_all_tasks"] = statistics.median(r["identify_seconds"] for r in rows)
    certified_rho = {
        key: max((r[key]["true_rho"] for r in rows if r[key]["certified"]), default=None)
        for key, _ in METHODS
    }
    # inconclusive because the solver reported "optimal_inaccurate" (the package refuses such solves)
    inaccurate = {
        key: [sum("optimal_inaccurate" in r[key]["message"] for r in rows if r["T"] == T) for T in grid]
        for key in ("ellipsoid_synthesis", "ellipsoid_analysis")
    }
    return {
        "fraction": frac,
        "T50": T50,
        "T50_interpolated": T50i,
        "ratios": ratios,
        "violations": violations,
        "median_seconds": seconds,
        "max_true_rho_of_certified": certified_rho,
        "inaccurate_solves": inaccurate,
        "draws_per_T": len(rows) // len(grid),
    }


def main(argv: Sequence[str] | None = None) -> int:
    import matplotlib.pyplot as plt

    from lqr_meta_analysis.sweep import grid as sweep_grid, run_sweep

    args, timer, cfg = C.start(__doc__, argv, __file__, FULL, QUICK)
    cfg["family_specs"] = {f: FAMILIES[f] for f in cfg["families"]}
    families = {f: family_summary(f) for f in cfg["families"]}
    base = {k: cfg[k] for k in ("horizon", "input_noise", "joint_delta")}
    configs = [{**c, **base} for c in sweep_grid(family=cfg["families"], T=cfg["transitions"])]
    res = run_sweep(task, configs, seeds=cfg["draws"], seed_scheme="per_task", **C.sweep_kwargs(args, NAME))
    rows = [r for r in res.results() if r is not None]
    data: dict[str, Any] = {"families": {}}
    for f in cfg["families"]:
        fr = [r for r in rows if r["family"] == f]
        summary = summarize(fr, cfg["transitions"])
        summary["timing_certify_gain_from_data"] = timing(f, cfg, int(args.seed))
        data["families"][f] = {**families[f], **summary, "rows": fr}

    C.set_style()
    nf = len(cfg["families"])
    fig, axes = plt.subplots(1, nf, figsize=(4.2 * nf, 3.6), squeeze=False, constrained_layout=True)
    for ax, f in zip(axes[0], cfg["families"], strict=True):
        fam = data["families"][f]
        for i, (key, label) in enumerate(METHODS):
            st = C.style(i)
            if key == "small_gain_K0":
                st.update(linewidth=1.0, alpha=0.8)
            ax.plot(cfg["transitions"], fam["fraction"][key], label=label, **st)
        ax.axhline(0.5, color="0.5", linewidth=0.8)
        bad = {k.split("_")[1]: sum(v) for k, v in fam["inaccurate_solves"].items() if sum(v)}
        if bad:
            note = ", ".join(f"{k} {n}" for k, n in bad.items())
            ax.text(
                0.98,
                0.03,
                f"inconclusive by solver status\noptimal_inaccurate: {note}",
                transform=ax.transAxes,
                ha="right",
                va="bottom",
                fontsize=7,
            )
        r = fam["ratios"]["small_gain / ellipsoid_any"]
        rtxt = "n/a" if r["ratio"] is None else (">=" if r["lower_bound"] else "") + f"{r['ratio']:.3g}x"
        ax.set(
            xlabel="transitions per task T",
            ylabel="certified fraction of draws",
            ylim=(-0.03, 1.03),
            title=f"{f}: d = {fam['d']}, k = {fam['k']}, {fam['n_tasks']} tasks\n"
            f"T50 small gain / T50 ellipsoid: {rtxt}",
        )
        C.log_axis(ax, "x")
    axes[0][0].legend(loc="center right")
    png, js = C.save(fig, args, NAME, config=cfg, data=data, seconds=timer.seconds)

    for f in cfg["families"]:
        fam = data["families"][f]
        print(
            f"{f}: d = {fam['d']}, k = {fam['k']}, open-loop rho {min(fam['open_loop_rho']):.3f}-"
            f"{max(fam['open_loop_rho']):.3f}, rho at K0 {min(fam['closed_loop_rho_K0']):.3f}-"
            f"{max(fam['closed_loop_rho_K0']):.3f}; {fam['draws_per_T']} draws per T"
        )
        print("  T            " + " ".join(f"{T:>7}" for T in cfg["transitions"]))
        for key, _ in (*METHODS, ("ellipsoid_any", "")):
            print(
                f"  {key:<20}"
                + " ".join(f"{v:>7.2f}" for v in fam["fraction"][key])
                + f"   T50 {fam['T50'][key]}"
            )
        for name, r in fam["ratios"].items():
            val = "n/a" if r["ratio"] is None else f"{r['ratio']:.3g}"
            interp = "" if r["interpolated"] is None else f" (interpolated {r['interpolated']:.3g})"
            print(f"  ratio {name}: {val}{interp} {r['note']}")
        tm = fam["timing_certify_gain_from_data"]
        print(
            f"  certify_gain_from_data ({tm['n_tasks']} tasks, T = {tm['T']}): median "
            f"{tm['no_prove']['median_seconds']:.3f} s without the exact proof, "
            f"{tm['prove']['median_seconds']:.3f} s with it; median per method "
            + ", ".join(f"{k} {v:.3f} s" for k, v in fam["median_seconds"].items())
        )
        print(f"  max true rho of certified gains: {fam['max_true_rho_of_certified']}")
        for key, counts in fam["inaccurate_solves"].items():
            if sum(counts):
                print(
                    f"  {key}: inconclusive by solver status optimal_inaccurate in {sum(counts)} cells "
                    f"(per T: {counts})"
                )
        if fam["violations"]:
            print(f"  VIOLATIONS (certified gain destabilizes a true system): {fam['violations']}")
        else:
            print("  no certified gain destabilizes a true system")
    print(f"wrote {png} and {js} ({timer.seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
