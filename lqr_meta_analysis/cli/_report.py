"""``lqr-meta report``: render a training run's directory (or a check/audit JSON) as HTML or Markdown.

``lqr-meta report RUN_DIR [-o OUT.html|OUT.md]`` reads ``history.jsonl``, ``summary.json``,
``final_gain.json`` and ``config.json`` of a run written by ``lqr-meta train --out RUN_DIR`` and
writes one self-contained report (default ``RUN_DIR/report.html``). The final gain is audited
(exactly, per system) when the run's systems can be reloaded with the hash recorded in its
provenance, or when ``RUN_DIR/audit.json`` exists; ``--no-audit`` skips it.

``lqr-meta report RESULT.json -o OUT`` renders a saved ``lqr-meta check --json`` or
``lqr-meta audit --json`` result instead (same report as ``--report`` on those commands).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ._common import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "report",
        help="render a training run (or a check/audit JSON) as a self-contained HTML or Markdown report",
        description="Render a report from a training run directory (lqr-meta train --out DIR) or "
        "from the JSON "
        "written by 'lqr-meta check --json' / 'lqr-meta audit --json'. HTML embeds its figures (no network, "
        "no JavaScript) and prints well; Markdown writes its figures into <stem>_files/ beside it.",
    )
    p.add_argument("source", metavar="RUN_DIR|RESULT.json", help="run directory, or a check/audit JSON file")
    p.add_argument(
        "-o",
        "--out",
        metavar="OUT",
        help="report file, .html or .md (default RUN_DIR/report.html, or RESULT.html beside a JSON)",
    )
    p.add_argument(
        "--no-audit", dest="audit", action="store_false", help="run reports: do not audit the final gain"
    )
    p.set_defaults(func=run)


def _out_path(args: argparse.Namespace, source: Path) -> Path:
    if args.out is None:
        return source / "report.html" if source.is_dir() else source.with_suffix(".html")
    out = Path(args.out)
    if out.suffix.lower() not in (".html", ".htm", ".md", ".markdown"):
        raise UsageError(f"-o {args.out!r}: expected a file name ending in .html or .md")
    return out


def _run_audit(run: dict[str, Any]) -> dict[str, Any] | None:
    """Audit the run's final gain if its systems reload with the recorded hash; else ``None``."""
    from ..report import systems_from_inputs

    summary = run.get("summary") or {}
    prov = summary.get("provenance") or {}
    inputs = dict(prov.get("inputs") or {})
    K = (run.get("final_gain") or {}).get("K")
    if K is None or not inputs.get("systems"):
        return None
    S = systems_from_inputs(
        {
            "inputs": {
                **inputs,
                "sha256_canonical": inputs.get("sha256_canonical")
                or (inputs.get("sha256") if inputs.get("systems_kind") == "example" else None),
            }
        }
    )
    if S is None and inputs.get("systems_kind") == "file":
        from ..provenance import sha256_file

        spec = inputs["systems"]
        if Path(spec).is_file() and sha256_file(spec) == inputs.get("sha256"):
            from ..io import load_systems

            S = load_systems(spec)
    if S is None:
        return None
    from ..certify.audit import audit_policy
    from ..provenance import collect

    eta = float((run.get("config") or {}).get("eta", summary.get("config", {}).get("eta", 1e-5)))
    inputs.update(
        {"n_systems": len(S), "d": S.d, "k": S.k, "gain_file": str(Path(run["run_dir"]) / "final_gain.json")}
    )
    return audit_policy(S, K, eta=eta).to_document(inputs=inputs, provenance=collect(command=None))


def run(args: argparse.Namespace) -> int:
    from .. import report

    source = Path(args.source)
    if not source.exists():
        raise FileNotFoundError(2, "no such run directory or file", str(source))
    out = _out_path(args, source)
    if source.is_dir():
        from ..report._run import load_run

        audit = None  # render_run reads RUN_DIR/audit.json itself when there is one
        if args.audit and not (source / "audit.json").is_file():
            audit = _run_audit(load_run(source))
        report.render_run(source, out, audit=audit)
    else:
        from ..errors import FileFormatError

        try:
            data = json.loads(source.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise FileFormatError(f"{source}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        fmt = data.get("format") if isinstance(data, dict) else None
        if fmt == "lqr-meta/check":
            report.render_check(data, out)
        elif fmt == "lqr-meta/audit":
            report.render_audit(data, out)
        else:
            raise FileFormatError(
                f"{source}: format {fmt!r} is not 'lqr-meta/check' or 'lqr-meta/audit'; "
                "for a training run give its directory"
            )
    print(f"wrote {out}", file=sys.stderr)
    return 0
