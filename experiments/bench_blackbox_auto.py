"""Benchmark: model-free ``--steps auto`` training, every accepted iterate certified from data (issue 19).

The done-when of issue 19 for a nonlinear black-box family: ``train --tasks ... --steps auto``
from a stabilizing ``K0`` lowers the mean ``J_i(K) / J_i*`` of the linearizations below
:data:`TARGET` in at most 30 iterations, and every accepted iterate is certified from data. Two
families of step-function tasks (rollouts only):

* :mod:`lqr_meta_analysis.examples.lagged_pendulum` (inverted pendulums, actuator lag,
  saturating motor, dt = 20 ms) and
* :mod:`lqr_meta_analysis.examples.magnetic_bearing` (magnetic bearings, coil lag, saturating
  amplifier, retainer bearing, dt = 10 ms).

For each family and seed, two routes of :func:`lqr_meta_analysis.learning.trainer.train`
with the two-point estimator (``method = "zo2"``, ``record_exact = False``: the trainer never
sees a model) from the family's ``K0``:

``auto-data``
    ``steps = "auto"``, ``iterate_check = "data"`` with ``iterate_fallback = "reject"`` (the
    issue's route: every accepted iterate certified from data) with the family's check
    knobs (:data:`KNOBS`: ``check_input_noise``, ``probe_rollouts``, ``probe_horizon``; chosen
    on seed 0 only); with the data check the trainer also takes a step only with sufficient
    decrease of ``L`` on the models identified from the run's data (a zero step otherwise;
    :func:`lqr_meta_analysis.learning.cost_ratio.identified_descent`);
``paper-probe``
    ``steps = "paper"``, ``iterate_check = "probe"``: the paper's ``alpha, eta, r, D, M`` and
    the rollout probe (for comparison).

Per iteration: the mean ``J_i(K_n) / J_i*`` on the exact linearizations (``lqr.cost`` /
``lqr.optimal_cost``; ``K_n`` read back from the run folder's checkpoint, written every
iteration), the certificate status of the accepted ``K_{n+1}``, the step, the backtracks, the
trainer's ``L_hat`` on the identified models at ``K_n`` and ``K_{n+1}``, ``D_n``, the rollouts
and the wall time. At the end: the stop reason, the final stability record, and the
exact check of the final gain on every linearization, training and held-out
(``rho(A_i - B_i K)``). Reference in the same run: the best certified common gain for cost on
the linearizations (:func:`lqr_meta_analysis.certify.start_gain.recommend_start`: its mean ratio
is what a model-based method could reach) and the fraction of the way from ``K0`` to it.

Run: ``python experiments/bench_blackbox_auto.py [--quick] [--seed 0] [--seeds 2] [--routes ...]
[--families ...] [--out paper_figs]`` (seeds ``seed .. seed + seeds - 1``; ``--quick``: the
magnetic bearings, one seed, 2 iterations).
Writes ``<out>/bench_blackbox_auto.json`` and ``.png``.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "bench_blackbox_auto"
#: The issue's bound on the mean ``J/J*`` of the linearizations after at most 30 iterations.
TARGET = 1.15
#: The check knobs of the ``auto-data`` route per family (TrainConfig fields a user sets),
#: chosen on seed 0 only (the module docstring of each family says why).
KNOBS: dict[str, dict[str, Any]] = {
    "lagged_pendulum": {"probe_rollouts": 256, "probe_horizon": 400, "check_input_noise": 0.1},
    "magnetic_bearing": {"check_input_noise": 0.2},
}
FULL: dict[str, Any] = {
    "families": ["lagged_pendulum", "magnetic_bearing"],
    "routes": ["auto-data", "paper-probe"],
    "seeds": 2,
    "iterations": 30,
    "method": "zo2",
    "knobs": KNOBS,
    "target": TARGET,
}
QUICK: dict[str, Any] = {**FULL, "families": ["magnetic_bearing"], "seeds": 1, "iterations": 2}


def _family(name: str) -> Any:
    from importlib import import_module

    return import_module(f"lqr_meta_analysis.examples.{name}")


def _config(route: str, family: str, seed: int, cfg: dict[str, Any]) -> Any:
    from lqr_meta_analysis.learning.config import TrainConfig

    common = {"method": cfg["method"], "iterations": cfg["iterations"], "seed": seed,
              "record_exact": False, "checkpoint_every": 1}
    if route == "auto-data":
        return TrainConfig(steps="auto", iterate_check="data", iterate_fallback="reject", **common,
                           **cfg["knobs"][family])
    return TrainConfig(steps="paper", iterate_check="probe", **common)


def mean_ratio(S: Any, K: Any) -> float:
    """Mean ``J_i(K) / J_i*`` over the linearizations ``S`` (``inf`` if ``K`` destabilizes one)."""
    import numpy as np

    from lqr_meta_analysis import lqr

    if not all(lqr.spectral_radius(s, K) < 1 for s in S):
        return math.inf
    return float(np.mean([lqr.cost(s, K) / lqr.optimal_cost(s) for s in S]))


def reference(S: Any) -> dict[str, Any]:
    """The best certified common gain for cost on the linearizations (model-based reference)."""
    from lqr_meta_analysis.certify import certify_common_stabilizer
    from lqr_meta_analysis.certify.start_gain import recommend_start

    start = recommend_start(S, certify_common_stabilizer(S, rng=0), eta=0.0)
    return {"gain": start.gain, "mean_ratio": start.mean_cost_ratio, "source": start.source,
            "proof": start.proof.verdict}


class Stalled(RuntimeError):
    """The trainer returned to an iteration it had just run (no step, same stream: it would repeat)."""


def one_run(family: str, route: str, seed: int, cfg: dict[str, Any], best: float) -> dict[str, Any]:
    """One training run: the per-iteration rows and the final record.

    A row for an iteration already recorded means the trainer took no step and will draw the
    same stream again (``variance_step``'s "no step, sample again" keeps ``n``): the run is
    stopped there (``stop_reason = "stalled"``) instead of repeating forever.
    """
    from lqr_meta_analysis import lqr
    from lqr_meta_analysis.learning.run_folder import RunFolder
    from lqr_meta_analysis.learning.trainer import train

    fam = _family(family)
    S, H = fam.linearized(), fam.linearized(fam.HELDOUT)
    config = _config(route, family, seed, cfg)
    rows: list[dict[str, Any]] = []
    gains = [fam.K0]
    with tempfile.TemporaryDirectory() as tmp:
        def record(row: dict[str, Any]) -> None:
            # K_n: the checkpoint of iteration n (written after row n - 1), K0 before the first
            n, K = row["iteration"], fam.K0
            if rows and rows[-1]["iteration"] == n:
                raise Stalled(f"iteration {n} ran again without a step (variance_scale "
                              f"{row.get('variance_scale')}): the trainer would repeat it forever")
            if n > 0:
                ckpt = RunFolder.load(tmp).checkpoint
                assert ckpt is not None and ckpt.iteration == n, "checkpoint_every = 1 writes K_n"
                K = ckpt.K
            gains.append(K)
            rows.append({"iteration": n, "mean_ratio": mean_ratio(S, K),
                         "certificate": row.get("certificate"), "step_size": row["step_size"],
                         "variance_scale": row.get("variance_scale"), "backtracks": row["backtracks"],
                         "identified_objective": row.get("identified_objective"),
                         "identified_objective_next": row.get("identified_objective_next"),
                         "meta_samples": row.get("meta_samples"),
                         "rollouts": row["rollouts"], "seconds": row["seconds"]})

        t0 = time.perf_counter()
        try:
            res = train(fam.tasks(), config, K0=fam.K0, out_dir=tmp, progress=False, callback=record)
            K_final, stop, message = res.K, res.stop_reason, res.message
            stability, steps = res.stability, res.steps
        except Stalled as exc:
            K_final, stop, message, stability = gains[-1], "stalled", str(exc), {}
            steps = RunFolder.load(tmp).steps or {}
        seconds = time.perf_counter() - t0
    ratios = [r["mean_ratio"] for r in rows if r["step_size"] > 0] + [mean_ratio(S, K_final)]
    accepted = [r["certificate"] for r in rows if r["step_size"] > 0]
    r0 = ratios[0]
    below = next((n for n, v in enumerate(ratios) if v < cfg["target"]), None)
    return {
        "family": family, "route": route, "seed": seed, "config": config.to_dict(), "rows": rows,
        "ratios": ratios, "initial_ratio": r0, "final_ratio": ratios[-1],
        "fraction_to_best": (r0 - ratios[-1]) / (r0 - best) if r0 > best else None,
        "first_iterate_below_target": below,
        "accepted": len(accepted), "certified": sum(c == "certified" for c in accepted),
        "all_certified": bool(accepted) and all(c == "certified" for c in accepted),
        "stop_reason": stop, "message": message, "stability": stability, "steps": steps, "K": K_final,
        "final_rho": [lqr.spectral_radius(s, K_final) for s in S],
        "final_rho_heldout": [lqr.spectral_radius(s, K_final) for s in H],
        "destabilizes": [s.name for s in (*S, *H) if not lqr.spectral_radius(s, K_final) < 1],
        "rollouts": int(sum(r["rollouts"] for r in rows)) + int(steps.get("probe_rollouts") or 0),
        "seconds": seconds,
    }


def _fmt(x: Any, f: str = ".4g") -> str:
    if x is None:
        return "-"
    return format(x, f) if isinstance(x, float | int) and not isinstance(x, bool) else str(x)


def table(runs: list[dict[str, Any]]) -> str:
    head = (f"{'family':17s} {'route':12s} {'seed':>4s} {'its':>4s} {'J/J* K0':>8s} {'final':>7s} "
            f"{'<1.15 at':>8s} {'cert/acc':>8s} {'rollouts':>9s} {'wall s':>7s} {'max rho':>8s}  stop")
    lines = [head]
    for r in runs:
        lines.append(
            f"{r['family']:17s} {r['route']:12s} {r['seed']:4d} {len(r['rows']):4d} "
            f"{_fmt(r['initial_ratio']):>8s} {_fmt(r['final_ratio']):>7s} "
            f"{_fmt(r['first_iterate_below_target']):>8s} "
            f"{r['certified']:>3d}/{r['accepted']:<4d} {r['rollouts']:9d} {r['seconds']:7.1f} "
            f"{max(r['final_rho'] + r['final_rho_heldout']):8.4f}  {r['stop_reason']}"
        )
    return "\n".join(lines)


def plot(runs: list[dict[str, Any]], refs: dict[str, dict[str, Any]], target: float) -> Any:
    import matplotlib.pyplot as plt

    C.set_style()
    families = list(dict.fromkeys(r["family"] for r in runs))
    fig, axes = plt.subplots(1, len(families), figsize=(5.2 * len(families), 3.6), squeeze=False)
    for ax, fam in zip(axes[0], families, strict=True):
        mine = [x for x in runs if x["family"] == fam]
        for i, r in enumerate(x for x in mine if x["route"] != "paper-probe"):
            ax.plot(range(len(r["ratios"])), r["ratios"], label=f"{r['route']}, seed {r['seed']}",
                    **C.style(i, markevery=5))
        for j, r in enumerate(x for x in mine if x["route"] == "paper-probe"):  # one grey series per seed
            ax.plot(range(len(r["ratios"])), r["ratios"], color="#999999", linewidth=1.0,
                    label="paper-probe, every seed" if j == 0 else None)
        ax.axhline(target, color="#777777", linestyle=":", linewidth=1.0, label=f"target {target:g}")
        ax.axhline(refs[fam]["mean_ratio"], color="#009E73", linestyle="--", linewidth=1.0,
                   label="best certified common gain")
        ax.set(title=fam, xlabel="accepted iterate n", ylabel="mean J_i(K_n) / J_i* (linearizations)")
        ax.legend()
    fig.tight_layout()
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=None, help="seeds from --seed on (default 2; --quick 1)")
    p.add_argument("--routes", nargs="+", choices=FULL["routes"], help="only these routes (default: both)")
    p.add_argument("--families", nargs="+", choices=FULL["families"], help="only these (default: both)")
    args = C.parse(p, argv, __file__)
    timer, cfg = C.Timer(), dict(QUICK if args.quick else FULL)
    for key in ("seeds", "routes", "families"):
        if getattr(args, key):
            cfg[key] = getattr(args, key)
    seeds = [int(args.seed) + j for j in range(cfg["seeds"])]
    refs = {fam: reference(_family(fam).linearized()) for fam in cfg["families"]}
    runs = []
    for fam in cfg["families"]:
        ref = refs[fam]
        print(f"{fam}: K0 mean J/J* {mean_ratio(_family(fam).linearized(), _family(fam).K0):.4g}, best "
              f"certified common gain {ref['mean_ratio']:.4g} ({ref['source']}, {ref['proof']})", flush=True)
        for route in cfg["routes"]:
            for seed in seeds:
                r = one_run(fam, route, seed, cfg, refs[fam]["mean_ratio"])
                runs.append(r)
                curve = " ".join(f"{v:.3f}" for v in r["ratios"])
                certs = "".join({"certified": "C", "not_certified": "n"}.get(row["certificate"], ".")
                                for row in r["rows"] if row["step_size"] > 0)
                print(f"  {route} seed {seed}: {r['stop_reason']}, J/J* {curve}", flush=True)
                print(f"    certificates {certs or '-'}; final: {r['stability'].get('statement', '')}",
                      flush=True)
                print(f"    final gain {r['K'].ravel().round(4).tolist()}, rho (train) "
                      f"{[round(x, 4) for x in r['final_rho']]}, (held-out) "
                      f"{[round(x, 4) for x in r['final_rho_heldout']]}", flush=True)
    print()
    print(table(runs))
    summary = {
        f"{r['family']}/{r['route']}/{r['seed']}": {
            "meets_target": bool(r["final_ratio"] < cfg["target"]) and len(r["rows"]) <= cfg["iterations"],
            "all_certified": r["all_certified"], "destabilizes": r["destabilizes"]}
        for r in runs
    }
    C.save(plot(runs, refs, cfg["target"]), args, NAME, config=cfg,
           data={"runs": runs, "reference": refs, "summary": summary, "table": table(runs)},
           seconds=timer.seconds,
           notes="Mean J/J* of the exact linearizations at each accepted iterate (the trainer sees rollouts "
                 "only); certificates are the trainer's data checks of the accepted iterates.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
