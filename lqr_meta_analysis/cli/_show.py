"""``lqr-meta show``: dimensions and exact per-system quantities of a system set."""

from __future__ import annotations

import argparse
import math
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser(
        "show",
        help="show a system set: dimensions, open-loop spectral radii, optimal costs",
        description="Show a system set (a file or a bundled example name): (d, k), and per system "
        "the weight, "
        "the open-loop spectral radius rho(A), the optimal cost J* = Tr(P* Psi) and ||K*||_F from the DARE.",
    )
    p.add_argument("systems", metavar="FILE|EXAMPLE", help="systems file (.json/.npz/.mat) or example name")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .._core.escape import terminal_table, terminal_text
    from ..report._systems import system_rows
    from ._common import load_systems_arg

    S = load_systems_arg(args.systems)
    rows = system_rows(S)
    if args.json:
        import json

        print(
            json.dumps({"name": S.name, "d": S.d, "k": S.k, "n_systems": len(S), "systems": rows}, indent=2)
        )
        return 0

    def num(x: float | None) -> str:
        return "-" if x is None or not math.isfinite(x) else f"{x:.6g}"

    print(terminal_text(f"{S.name or args.systems}: {len(S)} systems, d = {S.d}, k = {S.k}"))
    header = ["name", "weight", "rho(A)", "J*", "||K*||_F", ""]
    table = [
        [
            r["name"],
            f"{r['weight']:.4g}",
            f"{r['open_loop_rho']:.6g}",
            num(r["optimal_cost"]),
            num(r["optimal_gain_norm"]),
            "" if r["stabilizable"] else "(not stabilizable: no DARE solution)",
        ]
        for r in rows
    ]
    for line in terminal_table(header, table):
        print(line.rstrip())
    return 0
