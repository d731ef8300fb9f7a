"""``lqr-meta examples``: list the bundled example system sets and task families."""

from __future__ import annotations

import argparse
from dataclasses import asdict
from typing import Any

#: Format tag of ``lqr-meta examples --json``.
EXAMPLES_FORMAT = "lqr-meta/examples"


def register(sub: Any) -> None:
    p = sub.add_parser(
        "examples",
        help="list the bundled example system sets",
        description="List the bundled example system sets: name, (d, k), number of systems, description "
        "(--long: also where each comes from and on what terms, and the bundled task families for "
        "--tasks). Any command that takes a systems file also accepts an example name.",
    )
    out = p.add_mutually_exclusive_group()
    out.add_argument(
        "-l",
        "--long",
        action="store_true",
        help="also print sources, licenses and the task families",
    )
    out.add_argument("--json", action="store_true", help="print everything as JSON (lqr-meta/examples)")
    p.set_defaults(func=run)


def catalog() -> dict[str, Any]:
    """Every bundled example and task family as a JSON-ready dict (the ``--json`` output)."""
    from .. import examples

    sets = []
    for name in examples.names():
        i = examples.info(name)
        sets.append(
            {
                "name": i.name,
                "d": i.d,
                "k": i.k,
                "n_systems": i.n,
                "description": i.description,
                "source": i.source,
                "license": i.license,
                "provenance": dict(i.provenance),
            }
        )
    families = [asdict(f) for f in examples.task_families()]
    return {"format": EXAMPLES_FORMAT, "version": 1, "examples": sets, "task_families": families}


def run(args: argparse.Namespace) -> int:
    from .._core.escape import terminal_text

    data = catalog()
    if args.json:
        import json

        print(json.dumps(data, indent=2))
        return 0
    rows = data["examples"]
    width = max(len(r["name"]) for r in rows)
    pad = " " * (width + 2)
    for r in rows:
        dims = f"({r['d']}, {r['k']})"
        print(terminal_text(f"{r['name']:<{width}}  {dims:<8}  n={r['n_systems']:<2}  {r['description']}"))
        if args.long:
            print(terminal_text(f"{pad}source: {r['source']}"))
            print(terminal_text(f"{pad}license: {r['license']}"))
    if args.long:
        print("\ntask families (--tasks MODULE:FUNCTION; rollouts only, no model):")
        for f in data["task_families"]:
            print(terminal_text(f"  {f['entry']}  ({f['d']}, {f['k']})  n={f['n']}: {f['description']}"))
            print(
                terminal_text(f"    held out: {f['heldout']} (n={f['n_heldout']}); license: {f['license']}")
            )
    return 0
