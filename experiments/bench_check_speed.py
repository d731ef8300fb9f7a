"""Benchmark: the speed targets of ``lqr-meta check`` (issue 10), all measured in one run.

1. ``check paper-20x10`` (full, subprocess, start-up included) against one common-quadratic-
   Lyapunov LMI solve (:func:`lqr_meta_analysis.certify._lmi.cqlf_lmi`, cvxpy + Clarabel, in a
   child process with cvxpy already imported, so the reference is the solve alone), one solve
   after every second check so that both see the same load. Target: the check takes at most
   half the time of the solve.
2. ``check paper-2x2`` against ``show paper-2x2`` (both subprocesses, interleaved, medians).
   Target: at most 3x.
3. ``check --quick`` on a generated (50, 20) set of 5 systems (``similar_systems(50, 20, 5,
   rng=seed)``, the ``lqr-meta generate`` recipe). Target: under 15 s with the same verdict as
   the reference tree, and the Lemma 1 radii at the witness within their stated accuracy of the
   reference implementation evaluated at the same witness.
4. How each stage's cost grows with ``d`` (``d = 5, 10, 20, 50, 100``, ``k = d / 2``, 5 generated
   systems, ``check_meta_learnability(quick=True)`` in a child process): the stage timings of the
   check and, per system at the witness, the Lemma 1 kernels and the Lemma 3 check.

Every measurement runs the code tree given by ``--tree`` (default: this worktree) through
``PYTHONPATH``; ``--baseline TREE`` (e.g. a ``git archive`` of an older commit) runs the same
measurements on it in the same run, target by target (each target on both trees before the
next), so that before/after ratios share the machine and its load. ``--targets`` runs only some
of them (e.g. ``--targets paper-20x10 --skip-scaling`` for a short run).
BLAS is limited to one thread in every child (as ``lqr-meta`` does). The children read the
package's bytecode from a temporary ``PYTHONPYCACHEPREFIX`` compiled before the first timed run
(as an installed package does; under ``PYTHONDONTWRITEBYTECODE`` each start would compile it,
about 0.2 s of CPU: ``--no-bytecode-cache`` measures that). Writes
``<out>/bench_check_speed.json`` with every time, the load average (``/proc/loadavg``) before and
after, and the provenance. Usage::

    python experiments/bench_check_speed.py [--repeats 5] [--baseline /tmp/base] [--out DIR]
        [--dims 5,10,20,50,100] [--baseline-max-d 50] [--skip-scaling] [--targets paper-20x10,...]
        [--no-bytecode-cache]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent

#: Stage keys of the scaling table, in order (``check_meta_learnability`` timings, the search's
#: share of the stabilizer, and the per-system kernels at the witness, summed over the systems).
STAGES = (
    "stabilizer", "search", "per_system", "real_stability_radius", "hinf_norm", "directional_radius",
    "lemma3", "recommended", "lemma4", "stationary_point", "total", "total_cpu",
)

_CHILD = r"""
import json, sys, time
from threadpoolctl import threadpool_limits
import scipy.linalg
threadpool_limits(limits=1)
import numpy as np
mode, arg = sys.argv[1], json.loads(sys.argv[2])
if mode == "lmi":
    import cvxpy, clarabel  # imported before the clock starts: the reference is the solve alone
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify import _lmi
    S = examples.load(arg["systems"])
    t0, c0 = time.perf_counter(), time.process_time()
    out = _lmi.cqlf_lmi(S)
    status = out["status"] if isinstance(out, dict) else out.status
    solver = out["solver_status"] if isinstance(out, dict) else out.solver_status
    print(json.dumps({"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
                      "status": status, "solver_status": solver}))
elif mode == "stages":
    from lqr_meta_analysis.generate import similar_systems
    from lqr_meta_analysis.certify import check_meta_learnability
    from lqr_meta_analysis.certify import _radii
    from lqr_meta_analysis.certify.hessian_bounds import lemma3_check
    from lqr_meta_analysis.lqr import evaluate
    S = similar_systems(arg["d"], arg["k"], arg["n"], rng=arg["seed"])
    t0, c0 = time.perf_counter(), time.process_time()
    res = check_meta_learnability(S, quick=True, rng=arg["seed"])
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    row = {"verdict": res.verdict, "decided_by": res.decided_by, **res.timings, "total": total,
           "total_cpu": cpu}
    row["search"] = sum(a.seconds for a in res.stabilizer.attempts if a.method == "search")
    kern = {"real_stability_radius": 0.0, "hinf_norm": 0.0, "directional_radius": 0.0, "lemma3": 0.0}
    K = res.witness_gain
    if K is not None:
        for s in S:
            cl = evaluate(s, K)
            calls = {
                "real_stability_radius": lambda: _radii.real_stability_radius(cl.A_K, s.B),
                "hinf_norm": lambda: _radii.hinf_norm(cl.A_K, s.B),
                "directional_radius": lambda: _radii.directional_radius(cl.A_K, s.B @ (-cl.gradient)),
                "lemma3": lambda: lemma3_check(s, K),
            }
            for name, fn in calls.items():
                t = time.perf_counter(); fn(); kern[name] += time.perf_counter() - t
    row.update(kern)
    print(json.dumps(row))
elif mode == "radii":
    from lqr_meta_analysis import io
    from lqr_meta_analysis.certify.lemma1 import step_radii
    from lqr_meta_analysis.lqr import evaluate
    S = io.load_systems(arg["systems"])
    K = np.asarray(arg["K"], dtype=float)
    rows = []
    for s in S:
        r = step_radii(s, K, direction=-evaluate(s, K).gradient)
        rows.append({k: getattr(r, k) for k in ("small_gain_radius", "hinf_lower", "hinf_upper",
                                                 "real_stability_radius", "directional_radius")})
    print(json.dumps(rows))
"""


def _loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())


#: Where the children keep their bytecode (``PYTHONPYCACHEPREFIX``), or None: every child compiles
#: the package from source, as under ``PYTHONDONTWRITEBYTECODE`` (``--no-bytecode-cache``).
_PYCACHE: list[str | None] = [None]


def _env(tree: Path) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    if _PYCACHE[0] is not None:  # as an installed package runs: bytecode compiled once, then read
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = _PYCACHE[0]
    return env


def _compile(tree: Path, cwd: str) -> None:
    """Compile the tree's package into the bytecode cache (untimed), so that no timed child
    compiles it."""
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "lqr_meta_analysis")], cwd=cwd,
                   env=_env(tree), check=True, capture_output=True)


#: CPU seconds (user + sys) of every child, by the wall time it was started at (see _timed).
_CPU: dict[float, float] = {}


def _timed(cmd: list[str], tree: Path, cwd: str) -> tuple[float, subprocess.CompletedProcess]:
    """Wall seconds of one child process (its CPU seconds are recorded in ``_CPU``)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=_env(tree))
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    _CPU[wall] = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, proc


def _cpu(walls: Sequence[float]) -> float:
    """Median CPU seconds of the children with these wall times."""
    return statistics.median(_CPU[w] for w in walls)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "lqr_meta_analysis.cli", *args]


def _child(tree: Path, mode: str, arg: dict, cwd: str) -> Any:
    dt, proc = _timed([sys.executable, "-c", _CHILD, mode, json.dumps(arg)], tree, cwd)
    if proc.returncode != 0:
        raise RuntimeError(f"child {mode} {arg} failed on {tree}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


#: The targets, in the order they run (``--targets`` selects some).
TARGETS = ("paper-20x10", "paper-2x2", "quick-50x20")


def _paper_20x10(tree: Path, repeats: int, seed: int, tmp: str) -> dict[str, Any]:
    """Target 1: the check's runs interleaved with the LMI solves (one per two checks), so that
    both see the same load."""
    lmi, walls, codes = [], [], []
    for r in range(repeats):
        dt, proc = _timed(_cli("check", "paper-20x10", "--seed", str(seed)), tree, tmp)
        walls.append(dt)
        codes.append(proc.returncode)
        if r % 2 == 0:
            lmi.append(_child(tree, "lmi", {"systems": "paper-20x10"}, tmp))
    chk = {"wall_seconds": walls, "median_seconds": statistics.median(walls), "exit_status": codes}
    lmi_med = statistics.median(r["seconds"] for r in lmi)
    lmi_cpu = statistics.median(r["cpu_seconds"] for r in lmi)
    chk["median_cpu_seconds"] = _cpu(chk["wall_seconds"])
    return {"check": chk, "cqlf_lmi": lmi, "cqlf_lmi_median_seconds": lmi_med,
            "cqlf_lmi_median_cpu_seconds": lmi_cpu, "ratio": chk["median_seconds"] / lmi_med,
            "cpu_ratio": chk["median_cpu_seconds"] / lmi_cpu, "target_ratio": 0.5}


def _paper_2x2(tree: Path, repeats: int, seed: int, tmp: str) -> dict[str, Any]:
    """Target 2: ``check paper-2x2`` against ``show paper-2x2``, interleaved."""
    show, check = [], []
    for _ in range(repeats):
        show.append(_timed(_cli("show", "paper-2x2"), tree, tmp)[0])
        check.append(_timed(_cli("check", "paper-2x2", "--seed", str(seed)), tree, tmp)[0])
    return {"show_seconds": show, "check_seconds": check,
            "ratio": statistics.median(check) / statistics.median(show),
            "cpu_ratio": _cpu(check) / _cpu(show), "target_ratio": 3.0}


def _quick_50x20(tree: Path, repeats: int, seed: int, tmp: str) -> dict[str, Any]:
    """Target 3: ``check --quick`` at ``(50, 20)``."""
    gen = Path(tmp) / "g5020.json"
    _timed(_cli("generate", "--dim", "50", "--inputs", "20", "--systems", "5", "--seed", str(seed),
                "-o", str(gen)), tree, tmp)
    js = Path(tmp) / f"q5020-{abs(hash(str(tree)))}.json"
    dt, proc = _timed(_cli("check", str(gen), "--quick", "--seed", str(seed), "--json", str(js)), tree, tmp)
    doc = json.loads(js.read_text()) if js.exists() else {}
    return {"seconds": dt, "cpu_seconds": _CPU[dt], "exit_status": proc.returncode,
            "verdict": doc.get("verdict"),
            "timings": doc.get("timings"), "witness_gain": doc.get("witness_gain"),
            "radii": [{k: (e.get("lemma1") or {}).get(k) for k in
                       ("small_gain_radius", "hinf_lower", "hinf_upper",
                        "real_stability_radius", "directional_radius")}
                      for e in doc.get("systems", [])],
            "systems_file": str(gen), "target_seconds": 15.0}


_RUN = {"paper-20x10": _paper_20x10, "paper-2x2": _paper_2x2, "quick-50x20": _quick_50x20}
#: One line per target result.
_SUMMARY = {
    "paper-20x10": lambda r: (f"paper-20x10: check {r['check']['median_seconds']:.2f} s / CQLF LMI "
                              f"{r['cqlf_lmi_median_seconds']:.2f} s = {r['ratio']:.3f} (target <= 0.5; "
                              f"CPU {r['check']['median_cpu_seconds']:.2f} / "
                              f"{r['cqlf_lmi_median_cpu_seconds']:.2f} s = {r['cpu_ratio']:.3f})"),
    "paper-2x2": lambda r: (f"paper-2x2: check / show = {r['ratio']:.2f} (target <= 3; "
                            f"CPU {r['cpu_ratio']:.2f})"),
    "quick-50x20": lambda r: (f"check --quick (50, 20): {r['seconds']:.2f} s (CPU {r['cpu_seconds']:.2f} s), "
                              f"verdict {r['verdict']} (target < 15 s)"),
}


def _scaling(tree: Path, dims: Sequence[int], seed: int, tmp: str) -> dict[str, Any]:
    rows = {}
    for d in dims:
        k = max(1, d // 2)
        t0 = time.perf_counter()
        rows[str(d)] = {"d": d, "k": k, **_child(tree, "stages", {"d": d, "k": k, "n": 5, "seed": seed}, tmp)}
        print(f"  d = {d:3d}, k = {k:2d}: total {rows[str(d)]['total']:.2f} s "
              f"(child {time.perf_counter() - t0:.1f} s), verdict {rows[str(d)]['verdict']}", flush=True)
    return rows


def _table(rows: dict[str, Any]) -> str:
    dims = list(rows)
    head = f"{'stage (s)':22s}" + "".join(f"{'d=' + d:>10s}" for d in dims)
    lines = [head]
    for st in STAGES:
        lines.append(f"{st:22s}" + "".join(
            f"{rows[d].get(st, float('nan')):10.3f}" if isinstance(rows[d].get(st), float) else f"{'-':>10s}"
            for d in dims))
    return "\n".join(lines)


def _radii_accuracy(after: dict, base_tree: Path, tmp: str) -> dict[str, Any]:
    """The after-tree's (50, 20) radii against the reference tree's kernels at the same witness."""
    q = after["quick-50x20"]
    if q["witness_gain"] is None:
        return {"compared": False, "why": "no witness"}
    ref = _child(base_tree, "radii", {"systems": q["systems_file"], "K": q["witness_gain"]}, tmp)
    rel: dict[str, float] = {}
    for key in ref[0]:
        errs = [abs(a[key] - b[key]) / abs(b[key]) for a, b in zip(q["radii"], ref, strict=True)
                if b[key] not in (0, None) and a[key] is not None]
        rel[key] = max(errs) if errs else float("nan")
    return {"compared": True, "reference": ref, "max_relative_difference": rel}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tree", type=Path, default=REPO, help="code tree to benchmark (default: this one)")
    p.add_argument("--baseline", type=Path, default=None,
                   help="reference code tree, measured in the same run")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dims", default="5,10,20,50,100")
    p.add_argument("--baseline-max-d", type=int, default=50,
                   help="largest d of the scaling table run on the baseline (its d^4-memory kernels)")
    p.add_argument("--skip-scaling", action="store_true")
    p.add_argument("--targets", default=",".join(TARGETS),
                   help=f"comma-separated targets to run (default: all of {', '.join(TARGETS)})")
    p.add_argument("--out", type=Path, default=REPO / "paper_figs")
    p.add_argument("--no-bytecode-cache", action="store_true",
                   help="children compile the package at every start (as under PYTHONDONTWRITEBYTECODE); "
                        "default: compiled once into a temporary PYTHONPYCACHEPREFIX, as installed")
    args = p.parse_args(argv)
    dims = [int(x) for x in args.dims.split(",")]
    names = [x for x in args.targets.split(",") if x]
    if unknown := [x for x in names if x not in _RUN]:
        p.error(f"unknown target(s) {unknown}; expected some of {list(TARGETS)}")
    trees = {"after": args.tree.resolve()}
    if args.baseline is not None:
        trees["before"] = args.baseline.resolve()
    load_before = _loadavg()
    print(f"load average before: {load_before}")
    result: dict[str, Any] = {"format": "lqr-meta/bench-check-speed", "version": 1,
                              "config": {"repeats": args.repeats, "seed": args.seed, "dims": dims,
                                         "targets": names, "bytecode_cache": not args.no_bytecode_cache,
                                         "trees": {k: str(v) for k, v in trees.items()}},
                              "load_average_before": load_before, "targets": {}, "scaling": {}}
    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_bytecode_cache:
            _PYCACHE[0] = str(Path(tmp) / "pycache")
            for tree in trees.values():
                _compile(tree, tmp)
        for name in names:  # each target on every tree before the next, so they share the load
            for label, tree in trees.items():
                print(f"[{label}] {tree}: {name}", flush=True)
                res = _RUN[name](tree, args.repeats, args.seed, tmp)
                result["targets"].setdefault(label, {})[name] = res
                print("  " + _SUMMARY[name](res), flush=True)
        if "before" in trees and "quick-50x20" in names:
            a, b = result["targets"]["after"], result["targets"]["before"]
            result["same_verdict_50x20"] = a["quick-50x20"]["verdict"] == b["quick-50x20"]["verdict"]
            result["radii_accuracy_50x20"] = _radii_accuracy(a, trees["before"], tmp)
            print(f"  (50, 20) same verdict: {result['same_verdict_50x20']}; radii max rel. difference "
                  f"to the reference kernels at the same witness: "
                  f"{result['radii_accuracy_50x20'].get('max_relative_difference')}")
        if not args.skip_scaling:
            for label, tree in trees.items():
                ds = dims if label == "after" else [d for d in dims if d <= args.baseline_max_d]
                print(f"[{label}] scaling, d = {ds}", flush=True)
                result["scaling"][label] = _scaling(tree, ds, args.seed, tmp)
                print(_table(result["scaling"][label]))
    result["load_average_after"] = _loadavg()
    print(f"load average after: {result['load_average_after']}")
    sys.path.insert(0, str(REPO))
    from lqr_meta_analysis import provenance
    from lqr_meta_analysis._core.atomic import write_json

    result["provenance"] = provenance.collect(command=[sys.executable, *sys.argv])
    path = args.out / "bench_check_speed.json"
    write_json(path, result)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
