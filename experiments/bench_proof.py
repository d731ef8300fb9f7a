"""Benchmark of the exact step: proving a verdict in rational arithmetic, beside the floating-point check.

For each set, in the same run and process (wall seconds, ``--repeats`` runs, medians):

* ``check``: :func:`~lqr_meta_analysis.certify.meta_learnability.check_meta_learnability` with
  ``prove=False``, the floating-point check (the reference of the issue-9 target), and
  ``check_proved``: the default ``check``, exact step included;
* ``certify``: :func:`~lqr_meta_analysis.certify.certify_common_stabilizer` alone (``prove=False``);
* ``prove``: :func:`~lqr_meta_analysis.certify.certificate.prove_verdict` on that verdict
  (rounding ``K``, ``P_i``, ``gamma`` to short dyadics and the exact checker), with python-flint
  integer products and with the pure-Python fallback;
* ``verify``: :func:`lqr_meta_analysis.certify.standalone.check_certificate` on the written document
  (what ``lqr-meta verify`` and the standalone script do, JSON parsing included).

``check_proved - check`` is also printed, but it includes the run-to-run noise of the whole
check; ``prove / check`` is the measured cost of the exact step itself.

Sets: ``paper-2x2`` (2, 2) and ``paper-20x10`` (20, 10), 5 systems each, and ``unstable-20x10``
(open-loop unstable, as in ``bench_check.py``). Target (issue 9): ``prove / check <= 0.20`` at
(20, 10) with 5 systems. Writes ``<out>/bench_proof.json`` (timings, ratios, bits used, load,
provenance).

Run: ``nice -n 10 python experiments/bench_proof.py [--repeats 3] [--seed 0] [--out bench]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from threadpoolctl import threadpool_limits  # noqa: E402

from experiments.bench_check import unstable_set  # noqa: E402
from lqr_meta_analysis import examples, provenance
from lqr_meta_analysis._core.atomic import write_json
from lqr_meta_analysis.certify import certify_common_stabilizer, standalone as certcheck, to_jsonable  # noqa: E402
from lqr_meta_analysis.certify.certificate import certificate_document, prove_verdict  # noqa: E402
from lqr_meta_analysis.certify.meta_learnability import check_meta_learnability


def timed(fn: Callable[[], object], repeats: int) -> tuple[list[float], object]:
    out, val = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        val = fn()
        out.append(time.perf_counter() - t0)
    return out, val


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="one repeat, paper-2x2 and paper-20x10 only")
    p.add_argument("--out", type=Path, default=Path("bench"))
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    sets = {"paper-2x2": examples.load("paper-2x2"), "paper-20x10": examples.load("paper-20x10")}
    if not args.quick:
        sets["unstable-20x10"] = unstable_set(args.seed)
    rows = []
    with threadpool_limits(limits=1):  # as lqr-meta does
        for name, S in sets.items():
            t_check, _ = timed(lambda: check_meta_learnability(S, rng=args.seed, prove=False),  # noqa: B023
                               repeats)
            t_checkp, _ = timed(lambda: check_meta_learnability(S, rng=args.seed), repeats)  # noqa: B023
            t_cert, cert = timed(lambda: certify_common_stabilizer(S, rng=args.seed, prove=False),  # noqa: B023
                                 repeats)
            t_prove, proof = timed(lambda: prove_verdict(S, cert), repeats)  # noqa: B023
            flint = certcheck.flint
            certcheck.flint = None
            try:
                t_pure, _ = timed(lambda: prove_verdict(S, cert), repeats)  # noqa: B023
            finally:
                certcheck.flint = flint
            row: dict = {"set": name, "d": S.d, "k": S.k, "n": len(S), "status": cert.status,
                         "method": cert.method, "check_seconds": t_check, "check_proved_seconds": t_checkp,
                         "certify_seconds": t_cert,
                         "prove_seconds": t_prove, "prove_pure_python_seconds": t_pure}
            if proof is not None:
                text = json.dumps(certificate_document(S, proof))
                t_verify, statement = timed(lambda: certcheck.check_certificate(json.loads(text)),  # noqa: B023
                                            repeats)
                row.update(verdict=proof.verdict, reason=proof.reason, verify_seconds=t_verify,
                           certificate_bytes=len(text),
                           bits=None if proof.exact is None else proof.exact.bits)
            med = {k: statistics.median(row[f"{k}_seconds"])
                   for k in ("check", "check_proved", "certify", "prove", "prove_pure_python")}
            row["median"] = med
            row["prove_over_check"] = med["prove"] / med["check"]
            rows.append(row)
            print(f"{name:15s} (d,k)=({S.d},{S.k}) n={len(S)} {cert.status:10s} -> {row.get('verdict')!s:9s}"
                  f" bits={row.get('bits')!s:4s} check {med['check']:.3f} s (with proof "
                  f"{med['check_proved']:.3f} s)  certify {med['certify']:.3f} s  "
                  f"prove {med['prove']:.3f} s (pure Python {med['prove_pure_python']:.3f} s)  "
                  f"verify {statistics.median(row.get('verify_seconds', [0.0])):.3f} s  "
                  f"prove/check = {row['prove_over_check']:.1%}")
    load = os.getloadavg()
    print(f"load average: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; cores: {os.cpu_count()}; "
          f"python-flint: {getattr(certcheck.flint, '__version__', None)}")
    target = next((r["prove_over_check"] for r in rows if r["set"] == "paper-20x10"), None)
    if target is not None:
        print(f"target prove/check <= 20% at (20, 10), 5 systems: {target:.1%} "
              f"({'met' if target <= 0.2 else 'NOT met'})")
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "experiments/bench_proof.py", *argv])
    write_json(args.out / "bench_proof.json", to_jsonable({
        "format": "lqr-meta/bench-proof", "version": 1,
        "config": {"repeats": repeats, "seed": args.seed, "quick": args.quick},
        "rows": rows, "loadavg": load, "cpu_count": os.cpu_count(),
        "flint_version": getattr(certcheck.flint, "__version__", None),
        "provenance": provenance.collect(command=command),
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
