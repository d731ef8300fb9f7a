"""``lqr-meta audit``: how good is a given policy gain on each system of a set?

Writes the :class:`~lqr_meta_analysis.certify.audit.PolicyAudit` (per system ``K*``, ``J*``, a
certified lower bound on ``J*``, ``J(K)``, the exact suboptimality, the cost after one exact
adaptation step, the stability margin; for the set the paper's cost ratio before and after
adaptation) with provenance.

Exit status 0 whenever the audit could be made, including for a gain that destabilizes some
system: an audit's job is to report, and the JSON says so (``"all_stabilizing": false``,
``"failing_systems"`` and a per-system ``"status"``). 64/65/66 for usage, data and file errors.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from .._core.escape import terminal_table, terminal_text
from ._common import EXIT_OK, command_of, emit, load_inputs, nonneg_float, report_renderer


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "audit",
        help="audit a policy gain on every system (costs, suboptimality, adaptation, margins)",
        description="Audit a policy gain K on every system: K*, J* (DARE) and a certified lower bound on "
        "J* (LQR SDP dual), J(K), the exact suboptimality, the cost after one exact adaptation step "
        "K - eta grad J_i(K), the stability margin; for the set the paper's average cost ratio before "
        "and after adaptation. A gain that destabilizes some system is reported, not an error.",
        epilog="exit status: 0 audited (also for a destabilizing gain: see the output), "
        "64 bad usage, 65 bad data, 66 missing or unreadable file",
    )
    p.add_argument("systems", metavar="SYSTEMS", help="systems file or bundled example name")
    p.add_argument("--gain", metavar="FILE", required=True, help="the gain K (k x d) to audit")
    p.add_argument("--json", metavar="OUT", help="write the audit (lqr-meta/audit v1) here")
    p.add_argument("--report", metavar="OUT", help="render a report (.html or .md) from the audit")
    p.add_argument("--eta", type=nonneg_float, default=1e-5, help="inner step eta (default 1e-5)")
    p.set_defaults(func=run)


def _g(x: Any) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x, ".6g") if isinstance(x, int | float) else str(x)


_COLUMNS = (
    ("rho", "rho(A-BK)"),
    ("J_star", "J*"),
    ("J_star_lower_bound", "J* lower bd"),
    ("J", "J(K)"),
    ("suboptimality", "J(K)-J*"),
    ("J_adapted", "J(K')"),
    ("rho_adapted", "rho(A-BK')"),
)


def format_summary(data: dict[str, Any]) -> str:
    """Readable summary of an audit dict (first line: whether the gain stabilizes every system)."""
    rows = data["per_system"]
    rho = _g(data["max_spectral_radius"])
    if not data["failing_systems"]:
        head = f"AUDIT: the gain stabilizes all {len(rows)} systems (max rho = {rho})"
    else:
        failing = ", ".join(map(str, data["failing_systems"]))
        head = f"AUDIT: the gain does NOT stabilize {failing} (max rho = {rho}); see the table"
    inp = data["inputs"]
    lines = [head, f"systems: {inp['systems']}, gain: {inp['gain_file']}, eta = {_g(inp['eta'])}"]
    header = ["system", "status", *(label for _, label in _COLUMNS)]
    table = [[str(r["name"]), str(r["status"]), *(_g(r.get(key)) for key, _ in _COLUMNS)] for r in rows]
    lines.extend(terminal_table(header, table, left=2))
    lines.append(
        f"average cost ratio (J - J*) / J*: before adaptation {_g(data['ratio_before'])}, "
        f"after one step {_g(data['ratio_after'])}"
    )
    lines.append(str(data["message"]))
    return "\n".join(terminal_text(line) for line in lines)


def run(args: argparse.Namespace) -> int:
    from ..certify.audit import audit_policy
    from ..provenance import collect

    renderer = report_renderer("audit", args.report)
    systems, inputs, K = load_inputs(args.systems, args.gain)
    inputs.update({"n_systems": len(systems), "d": systems.d, "k": systems.k})
    audit = audit_policy(systems, K, eta=args.eta)
    data = audit.to_document(inputs=inputs, provenance=collect(command=command_of(args)))
    emit(data, format_summary(data), json_path=args.json, renderer=renderer, systems=systems)
    return EXIT_OK
