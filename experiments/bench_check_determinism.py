"""Benchmark: ``lqr-meta check`` gives the same JSON alone and beside busy processes (issue 20).

1. ``check paper-20x10`` and ``check`` on a generated (6, 3) set (``lqr-meta generate -d 6 -k 3
   -n 5 --spread 1 --no-rescale --nominal-rho 1.5 --seed SEED``: open-loop unstable, undecided,
   so every stabilizer stage runs, ``wide_search`` included), each run alone and then beside
   ``--busy`` CPU burners (``python -c "while True: pass"``, 4 by default, on a 2-core machine).
   The two JSON files are compared minus ``timings``, ``seconds`` and ``provenance``: with work
   budgets they are identical. ``--baseline TREE`` (e.g. a ``git archive`` of the tree before
   the work budgets) runs the same comparison on it in the same run, as the reference that
   wall-clock budgets do differ.
2. The speed target of issue 20, measured alone in the same run: ``check paper-20x10``
   (subprocess, start-up included) / one common-quadratic-Lyapunov LMI solve on paper-20x10
   (:func:`lqr_meta_analysis.certify._lmi.cqlf_lmi` in a child with cvxpy already imported), medians
   of ``--repeats``, in wall and in CPU seconds (the CPU ratio is the one other jobs on the
   machine disturb less); target <= 0.5.

BLAS is limited to one thread in every child (as ``lqr-meta`` does). Writes
``<out>/bench_check_determinism.json`` (every difference found, the times, the load average
before and after, the provenance). Usage::

    python experiments/bench_check_determinism.py [--busy 4] [--repeats 3] [--seed 1]
        [--baseline /tmp/base] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments.bench_check_speed import _child, _cli, _cpu, _loadavg, _timed  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
#: Keys that may differ between two runs of the same check: wall times and where it ran.
VOLATILE = ("timings", "seconds", "provenance")


def _stable(doc: Any) -> Any:
    """``doc`` without the :data:`VOLATILE` keys, at every depth."""
    if isinstance(doc, dict):
        return {k: _stable(v) for k, v in doc.items() if k not in VOLATILE}
    if isinstance(doc, list):
        return [_stable(x) for x in doc]
    return doc


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """Paths at which two JSON values differ (``"$"`` is the root)."""
    if type(a) is not type(b):
        return [path or "$"]
    if isinstance(a, dict):
        out = [f"{path}.{k}" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            out += differences(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{path} (length {len(a)} vs {len(b)})"]
        pairs = enumerate(zip(a, b, strict=True))
        return [d for i, (x, y) in pairs for d in differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [path or "$"]


@contextmanager
def busy(n: int) -> Iterator[None]:
    """``n`` CPU-bound processes for the duration of the block (ended by their pids afterwards)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def _check(tree: Path, systems: str, seed: int, out: Path, tmp: str) -> dict[str, Any]:
    wall, proc = _timed(_cli("check", systems, "--seed", str(seed), "--json", str(out)), tree, tmp)
    if proc.returncode not in (0, 1, 2):
        raise RuntimeError(f"check {systems} failed on {tree}: {proc.stderr[-2000:]}")
    doc = json.loads(out.read_text())
    return {"wall_seconds": wall, "exit_status": proc.returncode, "doc": doc}


def _compare(
    tree: Path, sets: dict[str, str], n_busy: int, seed: int, tmp: str, label: str
) -> dict[str, Any]:
    rows = {}
    for name, systems in sets.items():
        alone = _check(tree, systems, seed, Path(tmp) / f"{label}-{name}-alone.json", tmp)
        print(f"  [{label}] {name}: alone {alone['wall_seconds']:.1f} s, load {_loadavg()}", flush=True)
        with busy(n_busy):
            loaded = _check(tree, systems, seed, Path(tmp) / f"{label}-{name}-busy.json", tmp)
            load = _loadavg()
        diff = differences(_stable(alone["doc"]), _stable(loaded["doc"]))
        a, b = alone["doc"], loaded["doc"]
        sp = [(d.get("stationary_point") or {}).get("grad_norm") for d in (a, b)]
        rows[name] = {
            "same_json": not diff, "n_differences": len(diff), "differences": diff[:50],
            "wall_seconds": {"alone": alone["wall_seconds"], "busy": loaded["wall_seconds"]},
            "load_average_busy": load, "verdict": [a["verdict"], b["verdict"]],
            "stationary_grad_norm": sp, "limits": [a.get("limits"), b.get("limits")],
            "timings": [a["timings"], b["timings"]],
        }
        print(f"  [{label}] {name}: beside {n_busy} busy processes {loaded['wall_seconds']:.1f} s "
              f"(load {load}); same JSON minus {'/'.join(VOLATILE)}: {not diff} ({len(diff)} differences"
              f"{': ' + ', '.join(diff[:4]) if diff else ''}); ||grad L|| at the stationary stage "
              f"{sp[0]} vs {sp[1]}", flush=True)
    return rows


def _speed(tree: Path, seed: int, repeats: int, tmp: str) -> dict[str, Any]:
    lmi = [_child(tree, "lmi", {"systems": "paper-20x10"}, tmp) for _ in range(repeats)]
    walls = [_timed(_cli("check", "paper-20x10", "--seed", str(seed)), tree, tmp)[0] for _ in range(repeats)]
    check, solve = statistics.median(walls), statistics.median(r["seconds"] for r in lmi)
    cpu, solve_cpu = _cpu(walls), statistics.median(r["cpu_seconds"] for r in lmi)
    return {"check_seconds": walls, "cqlf_lmi": lmi, "check_median_seconds": check,
            "cqlf_lmi_median_seconds": solve, "ratio": check / solve, "check_median_cpu_seconds": cpu,
            "cqlf_lmi_median_cpu_seconds": solve_cpu, "cpu_ratio": cpu / solve_cpu, "target_ratio": 0.5}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tree", type=Path, default=REPO, help="code tree to benchmark (default: this one)")
    p.add_argument("--baseline", type=Path, default=None,
                   help="reference code tree, compared in the same run")
    p.add_argument("--busy", type=int, default=4, help="CPU burners beside the second run (default 4)")
    p.add_argument("--repeats", type=int, default=3, help="repeats of the speed measurement (default 3)")
    p.add_argument("--seed", type=int, default=1, help="seed of the check and of the (6, 3) set (default 1)")
    p.add_argument("--out", type=Path, default=REPO / "paper_figs")
    args = p.parse_args(argv)
    trees = {"after": args.tree.resolve()}
    if args.baseline is not None:
        trees["before"] = args.baseline.resolve()
    result: dict[str, Any] = {
        "format": "lqr-meta/bench-check-determinism", "version": 1,
        "config": {"busy": args.busy, "repeats": args.repeats, "seed": args.seed,
                   "trees": {k: str(v) for k, v in trees.items()}},
        "load_average_before": _loadavg(), "determinism": {},
    }
    print(f"load average before: {result['load_average_before']}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        g63 = Path(tmp) / "g63.json"
        _timed(_cli("generate", "-d", "6", "-k", "3", "-n", "5", "--spread", "1", "--no-rescale",
                    "--nominal-rho", "1.5", "--seed", str(args.seed), "-o", str(g63)), trees["after"], tmp)
        sets = {"paper-20x10": "paper-20x10", "generated-6x3": str(g63)}
        for label, tree in trees.items():
            result["determinism"][label] = _compare(tree, sets, args.busy, args.seed, tmp, label)
        speed = _speed(trees["after"], args.seed, args.repeats, tmp)
        result["speed"] = speed
        print(f"  check paper-20x10 {speed['check_median_seconds']:.2f} s / CQLF LMI solve "
              f"{speed['cqlf_lmi_median_seconds']:.2f} s = {speed['ratio']:.3f} (target <= 0.5; CPU "
              f"{speed['check_median_cpu_seconds']:.2f} / {speed['cqlf_lmi_median_cpu_seconds']:.2f} s "
              f"= {speed['cpu_ratio']:.3f})", flush=True)
    result["load_average_after"] = _loadavg()
    print(f"load average after: {result['load_average_after']}")
    from lqr_meta_analysis import provenance
    from lqr_meta_analysis._core.atomic import write_json

    result["provenance"] = provenance.collect(command=[sys.executable, *sys.argv])
    path = args.out / "bench_check_determinism.json"
    write_json(path, result)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
