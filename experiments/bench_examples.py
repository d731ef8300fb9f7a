"""Benchmark: the verdict, proof and time of ``lqr-meta check`` on every bundled example (issue 20).

For every bundled example set (:func:`lqr_meta_analysis.examples.names`, the list of
``lqr-meta examples --json``), this script runs the check pipeline as ``lqr-meta check NAME --json``
does -- :func:`lqr_meta_analysis.certify.check_meta_learnability` with ``CheckOptions()``
(``--quick``: ``CheckOptions.quick()``), ``rng = --seed``, ``eta = 1e-5`` -- in this process, and
reads the result through its ``lqr-meta/check`` JSON (:meth:`CheckResult.to_dict`, the schema of
docs/check-schema.md), so it keeps working while the pipeline changes. Then it verifies the
verdict:

* a witness gain is re-checked in numpy (:func:`~lqr_meta_analysis.certify.verify_common_stabilizer`,
  Lyapunov matrices from the Stein equation);
* when the check has a certificate file to write (``lqr-meta check --certificate``: the verdict's
  ``proof`` carries an exactly checkable block), the document
  (:func:`~lqr_meta_analysis.certify.certificate_document`) is written to a temporary folder and
  re-checked by the standalone checker run as its own file (``python -I
  lqr_meta_analysis/certify/standalone.py CERT.json``, as ``lqr-meta verify`` checks it, standard
  library only).

Recorded per example: name, d, k, N, the verdict, the stage that decided it (and the stage of the
witness), the proof status (``proved exactly`` / ``numerical`` / ``none``), the two verify
results, the recommended start's mean ``J_i(K)/J_i*``, what stopped each budgeted stage, the wall
and CPU seconds of the check and, right after it in the same process, of one common-quadratic-
Lyapunov LMI solve on the same set (the ``cqlf_lmi`` stage alone, ``certify_common_stabilizer(S,
methods=("cqlf_lmi",), prove=False)``: cvxpy + Clarabel, imported and warmed up on a scalar set
before any clock starts), their ratio, and the 1-minute load average before and after. Times are
in-process (no interpreter start-up, unlike ``bench_check_speed``'s subprocess ``lqr-meta check``).

Run: ``OPENBLAS_NUM_THREADS=1 python experiments/bench_examples.py [--quick] [--seed 0]
[--examples NAME,...] [--out paper_figs]``. Writes ``<out>/bench_examples.json`` (rows and the
Markdown table of docs/examples.md) and ``<out>/bench_examples.png`` (check vs CQLF seconds).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:  # run as a script: make the `experiments` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "bench_examples"
FULL: dict[str, Any] = {"examples": "all", "options": "default", "eta": 1e-5}
QUICK: dict[str, Any] = {**FULL, "examples": ["paper-1x1", "paper-scalar-empty"], "options": "quick"}
#: ``proof.verdict`` of the check JSON -> the table's proof status (no proof: ``"none"``).
PROOF_STATUS = {"proved": "proved exactly", "certified": "numerical", "numerical": "numerical"}


def check_options(kind: str) -> Any:
    """``CheckOptions()`` (``"default"``, as ``lqr-meta check``) or ``CheckOptions.quick()``
    (``"quick"``, as ``lqr-meta check --quick``)."""
    from lqr_meta_analysis.certify import CheckOptions

    if kind not in ("default", "quick"):
        raise ValueError(f"options: expected 'default' or 'quick', got {kind!r}")
    return CheckOptions.quick() if kind == "quick" else CheckOptions()


def standalone_check(doc: dict[str, Any], folder: Path, name: str) -> dict[str, Any]:
    """Write certificate ``doc`` to ``folder/<name>.json`` and run the standalone checker on it as its
    own file in an isolated interpreter; ``{"status": "proved" | "not proved" | "malformed" | "error",
    "exit_status", "line" (its first output line), "seconds"}``."""
    from lqr_meta_analysis.certify import standalone, write_certificate

    path = folder / f"{name}.json"
    write_certificate(path, doc)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-I", str(Path(standalone.__file__)), str(path)],
                          capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    status = {standalone.EXIT_PROVED: "proved", standalone.EXIT_NOT_PROVED: "not proved",
              standalone.EXIT_MALFORMED: "malformed"}.get(proc.returncode, "error")
    line = ((proc.stdout or proc.stderr).strip().splitlines() or [""])[0]
    return {"status": status, "exit_status": proc.returncode, "line": line, "seconds": seconds}


def cqlf_solve(S: Any) -> dict[str, Any]:
    """One common-quadratic-Lyapunov LMI solve on ``S`` (the ``cqlf_lmi`` stage alone, no proof):
    its status, message, stage seconds (solve + numpy re-check) and the call's wall / CPU seconds."""
    from lqr_meta_analysis.certify import certify_common_stabilizer

    t0, c0 = time.perf_counter(), time.process_time()
    cert = certify_common_stabilizer(S, methods=("cqlf_lmi",), prove=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    (attempt,) = [a for a in cert.attempts if a.method == "cqlf_lmi"]
    return {"status": attempt.status, "message": attempt.message, "stage_seconds": attempt.seconds,
            "seconds": wall, "cpu_seconds": cpu}


def check_row(name: str, *, options: str = "default", seed: int = 0, eta: float = 1e-5,
              folder: Path | None = None) -> dict[str, Any]:
    """Check bundled example ``name``, verify its verdict, time one CQLF LMI solve beside it.

    ``folder``: where certificates are written for the standalone checker (default: a temporary
    folder, removed afterwards). Returns the row of the table (see the module docstring); the
    check's own JSON values are under the keys of its schema (``verdict``, ``decided_by``, ...).
    """
    import numpy as np

    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify import (
        certificate_document,
        check_meta_learnability,
        verify_common_stabilizer,
    )

    S = examples.load(name)
    load_before = os.getloadavg()
    t0, c0 = time.perf_counter(), time.process_time()
    result = check_meta_learnability(S, eta=eta, rng=seed, options=check_options(options))
    check_s, check_cpu = time.perf_counter() - t0, time.process_time() - c0
    data = result.to_dict(provenance=False)
    cqlf = cqlf_solve(S)
    load_after = os.getloadavg()

    proof = data["proof"]
    start = data["recommended_start"]
    row: dict[str, Any] = {
        "name": name, "d": S.d, "k": S.k, "n_systems": len(S),
        "verdict": data["verdict"], "exit_status": result.exit_status,
        "decided_by": data["decided_by"], "witness_method": data["witness_method"],
        "proof_status": "none" if proof is None else PROOF_STATUS.get(proof["verdict"], proof["verdict"]),
        "proof": proof,
        "witness_gain": data["witness_gain"], "max_spectral_radius": data["max_spectral_radius"],
        "recommended_start": None if start is None else {
            k: start[k] for k in ("source", "mean_cost_ratio", "witness_mean_cost_ratio", "max_rho")},
        "limits": data["limits"], "timings": data["timings"],
        "methods": [{k: m[k] for k in ("method", "status", "seconds")} for m in data["methods"]],
    }
    verify: dict[str, Any] = {"numpy": None, "numpy_reasons": [], "standalone": None}
    if data["witness_gain"] is not None:
        v = verify_common_stabilizer(S, np.asarray(data["witness_gain"]))
        verify.update(numpy=bool(v.ok), numpy_reasons=list(v.reasons), numpy_max_rho=v.max_rho)
    if result.proof is not None and result.proof.block is not None:  # what --certificate writes
        doc = certificate_document(S, result.proof)
        if folder is None:
            with tempfile.TemporaryDirectory() as tmp:
                verify["standalone"] = standalone_check(doc, Path(tmp), name)
        else:
            verify["standalone"] = standalone_check(doc, Path(folder), name)
    row["verify"] = verify
    row.update({
        "check_seconds": check_s, "check_cpu_seconds": check_cpu, "cqlf_lmi": cqlf,
        "ratio": check_s / cqlf["seconds"], "cpu_ratio": check_cpu / cqlf["cpu_seconds"],
        "load_average_before": list(load_before), "load_average_after": list(load_after),
    })
    return row


def verified(row: dict[str, Any]) -> bool:
    """The verify step agrees with the check: the numpy re-check of a witness passed, and the
    standalone checker proves a certificate exactly when the check says ``proved`` (a certificate
    of an unproved verdict must fail, not be malformed)."""
    v = row["verify"]
    sa = v["standalone"]
    if v["numpy"] is False:
        return False
    if sa is None:
        return True
    proved = row["proof"] is not None and row["proof"]["verdict"] == "proved"
    return sa["status"] == ("proved" if proved else "not proved")


def warm_up() -> float:
    """Import cvxpy and run one CQLF solve on a scalar set, so no row pays the import or the
    solver's first call; returns the seconds spent."""
    from lqr_meta_analysis import LQRSystem, SystemSet

    t0 = time.perf_counter()
    cqlf_solve(SystemSet([LQRSystem([[0.5]], [[1.0]])]))
    return time.perf_counter() - t0


def _g(x: Any, spec: str = ".3g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def _verify_cell(r: dict[str, Any]) -> str:
    """``numpy ok`` (the witness re-check), ``standalone proved`` (the certificate file), or what
    is missing."""
    v = r["verify"]
    numpy = {True: "numpy ok", False: "numpy FAILED", None: ""}[v["numpy"]]
    sa = v["standalone"]
    if sa is not None:
        standalone = f"standalone {sa['status']}"
    else:
        standalone = "no certificate file" if r["proof"] else ""
    return ", ".join(s for s in (numpy, standalone) if s) or "-"


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The table of docs/examples.md: one line per row of :func:`check_row`."""
    head = ("| example | d | k | N | verdict | decided by (witness from) | proof | verify | "
            "start mean J/J* | check (s) | CQLF LMI (s) | ratio wall (CPU) | load |")
    out = [head, "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        by = r["decided_by"]
        if r["witness_method"] and r["witness_method"] != by:
            by += f" ({r['witness_method']})"
        start = r["recommended_start"]
        mean = None if start is None else start["mean_cost_ratio"]
        load = f"{r['load_average_before'][0]:.1f}-{r['load_average_after'][0]:.1f}"
        out.append(
            f"| `{r['name']}` | {r['d']} | {r['k']} | {r['n_systems']} | {r['verdict']} | {by} | "
            f"{r['proof_status']} | {_verify_cell(r)} | "
            f"{_g(mean, '.4g')} | {_g(r['check_seconds'], '.2f')} | "
            f"{_g(r['cqlf_lmi']['seconds'], '.2f')} ({r['cqlf_lmi']['status']}) | {_g(r['ratio'], '.2f')} "
            f"({_g(r['cpu_ratio'], '.2f')}) | {load} |"
        )
    return "\n".join(out)


def plot(rows: Sequence[dict[str, Any]]) -> Any:
    import matplotlib.pyplot as plt
    import numpy as np

    C.set_style()
    fig, ax = plt.subplots(figsize=(6.4, 0.45 * len(rows) + 1.2))
    y = np.arange(len(rows))
    for i, (key, label) in enumerate((("check_seconds", "check (in-process)"),
                                      ("cqlf", "one CQLF LMI solve"))):
        vals = [r["check_seconds"] if key == "check_seconds" else r["cqlf_lmi"]["seconds"] for r in rows]
        ax.barh(y + (0.2 if i else -0.2), vals, height=0.38, label=label,
                color=C.SERIES[i]["color"], hatch=C.HATCHES[i], edgecolor="white")
    ax.set_yticks(y, [f"{r['name']} ({r['verdict']}, {r['proof_status']})" for r in rows], fontsize=7)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel("wall seconds (same process, one after the other)")
    ax.legend(fontsize=7)
    ax.set_title("lqr-meta check on every bundled example vs one CQLF LMI solve", fontsize=9)
    fig.tight_layout()
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    from threadpoolctl import threadpool_limits

    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--examples", default=None, metavar="NAME[,NAME...]",
                   help="only these bundled examples (default: all; --quick: paper-1x1, paper-scalar-empty)")
    args = C.parse(p, argv, __file__)
    timer = C.Timer()
    cfg = dict(QUICK if args.quick else FULL)
    from lqr_meta_analysis import examples

    if args.examples:
        cfg["examples"] = [s.strip() for s in args.examples.split(",") if s.strip()]
    names = examples.names() if cfg["examples"] == "all" else list(cfg["examples"])
    for n in names:
        examples.info(n)  # ValueError listing the bundled names
    cfg["seed"] = int(args.seed)
    rows: list[dict[str, Any]] = []
    with threadpool_limits(1):
        warm = warm_up()
        for name in names:
            r = check_row(name, options=cfg["options"], seed=cfg["seed"], eta=cfg["eta"])
            rows.append(r)
            print(f"{name:24s} ({r['d']},{r['k']}) N={r['n_systems']}: {r['verdict']:<12s} "
                  f"by {r['decided_by']}, "
                  f"{r['proof_status']}, {_verify_cell(r)}; check {r['check_seconds']:.2f} s, "
                  f"CQLF {r['cqlf_lmi']['seconds']:.2f} s ({r['cqlf_lmi']['status']}), "
                  f"ratio {r['ratio']:.2f}; load {r['load_average_before'][0]:.1f}", flush=True)
    table = markdown_table(rows)
    print()
    print(table)
    failed = [r["name"] for r in rows if not verified(r)]
    summary = {
        "examples": len(rows),
        "verdicts": {v: sum(r["verdict"] == v for r in rows)
                     for v in ("certified", "refuted", "inconclusive")},
        "proved_exactly": sum(r["proof_status"] == "proved exactly" for r in rows),
        "verify_failures": failed,
        "warm_up_seconds": warm,
        "cpu_count": os.cpu_count(),
    }
    print(f"\n{summary['verdicts']}; proved exactly {summary['proved_exactly']}/{len(rows)}; "
          f"verify failures: {failed or 'none'}")
    notes = ("check_meta_learnability as `lqr-meta check NAME` runs it, in-process; CQLF: the cqlf_lmi stage "
             "alone right after it on the same set (cvxpy imported and warmed up first). ratio = check wall "
             "seconds / CQLF wall seconds; load = 1-minute load average before the check / after the CQLF.")
    C.save(plot(rows), args, NAME, config=cfg, data={"rows": rows, "summary": summary, "table": table},
           seconds=timer.seconds, notes=notes)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
