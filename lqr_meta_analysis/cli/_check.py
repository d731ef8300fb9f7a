"""``lqr-meta check``: is a set of systems meta-learnable, and with which step sizes?

Exit status: 0 certified, 1 refuted, 2 inconclusive (64/65/66 for usage, data and file errors,
handled by :mod:`lqr_meta_analysis.cli`). A ``--gain`` that does not stabilize every system is
not an error: it is checked first, the result says which systems it fails, and the search for a
common stabilizer goes on without it.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from ._common import (
    EXIT_INCONCLUSIVE,
    EXIT_OK,
    EXIT_REFUTED,
    UsageError,
    add_identification_args,
    command_of,
    identification_table,
    identify_from_args,
    nonneg_float,
    positive_int,
)

DESCRIPTION = """Check Assumption 1 of Pan & Zhu for a set of LQR systems (a common stabilizing gain,
certified with Lyapunov matrices re-checked in numpy, or refuted with a certificate), then
evaluate Lemma 1 (safe step sizes), Lemmas 3-4 (Hessian / gradient bounds) and Assumption 1.2
(a stationary point of the meta-objective) at the witness gain."""

EPILOG = """exit status: 0 certified, 1 refuted, 2 inconclusive, 64 bad usage, 65 bad data,
66 missing or unreadable file.  JSON schema: docs/check-schema.md"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "check",
        help="certify (or refute) meta-learnability of a set of systems",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "systems",
        nargs="?",
        default=None,
        metavar="SYSTEMS",
        help="systems file or bundled example name (default: paper-2x2)",
    )
    p.add_argument(
        "--tasks",
        metavar="MODULE:FUNCTION",
        help="black-box tasks instead of SYSTEMS: identify them from rollouts, then certify a common "
        "stabilizer robust to the identification error (with its confidence)",
    )
    p.add_argument(
        "--gain",
        metavar="FILE",
        help="candidate common stabilizer K (k x d), checked first",
    )
    p.add_argument(
        "--json",
        metavar="OUT",
        help="write the full result (schema lqr-meta/check v1; with --tasks lqr-meta/robust-check v1) here",
    )
    p.add_argument("--report", metavar="OUT", help="render a report (.html or .md) from the result")
    p.add_argument("--eta", type=nonneg_float, default=1e-5, help="inner step eta (default 1e-5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the searches (default 0)")
    p.add_argument("--quick", action="store_true", help="fewer search starts, no counterexample search")
    p.add_argument(
        "--methods",
        metavar="M[,M...]",
        help="only these stabilizer methods (comma-separated names, see the JSON 'methods')",
    )
    p.add_argument(
        "--search-starts", type=positive_int, default=None, help="local search starts (default 8, quick 2)"
    )
    add_identification_args(p.add_argument_group("identification (with --tasks)"), seed=False)
    p.set_defaults(func=run)


def report_renderer(kind: str, spec: str | None) -> tuple[Path, Any] | None:
    """Validate ``--report`` before any work is done: the suffix (``.html``/``.htm``/``.md``) and
    that ``lqr_meta_analysis.report.render_<kind>`` exists. Returns ``(path, render)`` or None."""
    if spec is None:
        return None
    path = Path(spec)
    if path.suffix.lower() not in (".html", ".htm", ".md"):
        raise UsageError(f"--report {spec!r}: expected a file name ending in .html or .md")
    try:
        from .. import report
    except ModuleNotFoundError as exc:
        if exc.name != "lqr_meta_analysis.report":
            raise
        raise UsageError("--report: reports not available (no lqr_meta_analysis.report module)") from None
    render = getattr(report, f"render_{kind}", None)
    if render is None:
        raise UsageError(f"--report: reports not available (no lqr_meta_analysis.report.render_{kind})")
    return path, render


def emit(data: dict, summary: str, *, json_path: str | None, renderer: Any, systems: Any) -> None:
    """Print the summary, write the JSON (atomically) and render the report, in that order."""
    from .._atomic import write_json

    print(summary)
    if json_path is not None:
        write_json(json_path, data)
        print(f"wrote {json_path}", file=sys.stderr)
    if renderer is not None:
        render_report(renderer, data, systems=systems)


def render_report(renderer: tuple[Path, Any], result: dict, *, systems: Any = None) -> None:
    """Call ``render_<kind>(result, path)`` (with ``systems=`` when the renderer accepts it, so
    figures need not reload the inputs)."""
    import inspect

    path, render = renderer
    try:
        accepts_systems = "systems" in inspect.signature(render).parameters
    except (TypeError, ValueError):
        accepts_systems = False
    if accepts_systems and systems is not None:
        render(result, path, systems=systems)
    else:
        render(result, path)
    print(f"wrote {path}", file=sys.stderr)


def load_inputs(spec: str, gain_file: str | None) -> tuple[Any, dict[str, Any], Any]:
    """Load SYSTEMS and the optional gain; return ``(systems, inputs, K)``."""
    from ..provenance import sha256_file, sha256_systems
    from ._common import load_systems_arg

    systems = load_systems_arg(spec)
    is_file = Path(spec).is_file()
    inputs: dict[str, Any] = {
        "systems": spec,
        "systems_kind": "file" if is_file else "example",
        "sha256": sha256_file(spec) if is_file else sha256_systems(systems),
        "sha256_canonical": sha256_systems(systems),
        "gain_file": gain_file,
    }
    K = None
    if gain_file is not None:
        from ..io import load_gain

        K = load_gain(gain_file, systems.k, systems.d)
        inputs["gain_sha256"] = sha256_file(gain_file)
    return systems, inputs, K




def run_tasks(args: argparse.Namespace) -> int:
    """``check --tasks``: identify, then certify a common stabilizer robust to the error."""
    from ..certify.robust import certify_robust_stabilizer
    from ..io import identification_to_dict
    from ..provenance import collect

    if args.systems is not None:
        raise UsageError("give SYSTEMS or --tasks, not both")
    for opt in ("report", "methods"):
        if getattr(args, opt):
            raise UsageError(f"--{opt} is not available with --tasks")
    _, ident, K = identify_from_args(args, args.gain)
    recs = ident.records
    cert = certify_robust_stabilizer(
        ident.models,
        [r.eps for r in recs],
        [r.confidence for r in recs],
        flagged=[r.diagnostics is not None and r.diagnostics.flagged for r in recs],
        gain=K,
        rng=args.seed,
    )
    data = {
        "format": "lqr-meta/robust-check",
        "version": 1,
        "tasks": args.tasks,
        "identification": {
            **{k: v for k, v in ident.config.items() if k != "gain"},
            "excitation_gain": ident.config["gain"].tolist(),
            "seed": args.seed,
            "confidence": ident.confidence,
            "warnings": list(ident.warnings),
            "systems": [
                {"name": s.label, "A": s.A.tolist(), "B": s.B.tolist(), **identification_to_dict(r)}
                for s, r in zip(ident.models, recs, strict=True)
            ],
        },
        "result": cert.to_dict(),
        "provenance": collect(command=command_of(args)),
    }
    lines = [
        f"{cert.status.upper()} (robust small gain on identified models): "
        "common stabilizer of the true systems",
        cert.message,
        f"identification: {len(recs)} tasks of {args.tasks}, {ident.config['rollouts']} rollouts x "
        f"{ident.config['horizon']} steps each; all bounds hold together with probability >= "
        f"{ident.confidence:g}",
        *identification_table(ident),
    ]
    if cert.given is not None:
        lines.insert(2, f"given gain: {cert.given['status'].upper()}: {cert.given['message']}")
    if cert.K is not None:
        lines.append(f"gain K ({cert.K.shape[0]} x {cert.K.shape[1]}), u = -K x:")
        lines.extend(_matrix(cert.K.tolist()))
        header = ["system", "eps", "rho(Ah-BhK)", "||H||inf", "radius", "margin"]
        rows = [
            [m.system, _g(m.eps), _g(m.rho), _g(m.hinf), _g(m.radius), _g(m.margin)] for m in cert.margins
        ]
        lines.extend(["small-gain test eps_i ||[I; -K](zI - Ah_K)^-1||_inf < 1:", *_table(rows, header)])
    emit(data, "\n".join(lines), json_path=args.json, renderer=None, systems=None)
    return {"certified": EXIT_OK, "refuted": EXIT_REFUTED}.get(cert.status, EXIT_INCONCLUSIVE)


def run(args: argparse.Namespace) -> int:
    from ..certify.check import check_meta_learnability
    from ..provenance import collect

    if args.tasks is not None:
        return run_tasks(args)
    if args.systems is None:
        args.systems = "paper-2x2"
    renderer = report_renderer("check", args.report)
    methods = None
    if args.methods:
        from ..certify.stabilizer import METHODS

        methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
        bad = [m for m in methods if m not in METHODS]
        if not methods or bad:
            raise UsageError(
                f"--methods: unknown method(s) {bad or [args.methods]}; choose from {', '.join(METHODS)}"
            )
    systems, inputs, K = load_inputs(args.systems, args.gain)
    result = check_meta_learnability(
        systems,
        gain=K,
        eta=args.eta,
        rng=args.seed,
        quick=args.quick,
        methods=methods,
        search_starts=args.search_starts,
    )
    inputs.update({"eta": args.eta, "seed": args.seed, "quick": bool(args.quick), "methods": methods})
    data = result.to_dict(inputs=inputs, provenance=collect(command=command_of(args)))
    emit(data, format_summary(data), json_path=args.json, renderer=renderer, systems=systems)
    return result.exit_status


# --------------------------------------------------------------------------------------------
# the readable summary (rendered from the JSON dict so the two never disagree)


def _g(x: Any, spec: str = ".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float) and not math.isfinite(x):
        return "-"
    try:
        return format(x, spec)
    except (TypeError, ValueError):
        return str(x)


def _table(rows: list[list[str]], header: list[str]) -> list[str]:
    widths = [max(len(r[j]) for r in [header, *rows]) for j in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" if j == 0 else f"{{:>{w}}}" for j, w in enumerate(widths))
    return ["  " + fmt.format(*header), *("  " + fmt.format(*r) for r in rows)]


def _matrix(M: list[list[float]]) -> list[str]:
    return ["  [" + "  ".join(f"{x: .6g}" for x in row) + "]" for row in M]


def _range(lo: Any, hi: Any) -> str:
    return "-" if lo is None else f"[{_g(lo)}, {_g(hi)}]"


def _first_line(data: dict[str, Any]) -> str:
    verdict = data["verdict"].upper()
    if data["decided_by"] == "none":
        tried = [m["method"] for m in data.get("methods") or [] if m["status"] != "skipped"]
        return f"{verdict} (no method decided; tried {', '.join(tried) or 'none'}): common stabilizer"
    return f"{verdict} (decided by {data['decided_by']}): common stabilizer (Assumption 1.1)"


def _witness_lines(data: dict[str, Any]) -> list[str]:
    K = data["witness_gain"]
    rho = _g(data["max_spectral_radius"], ".6g")
    lines = [f"witness gain K ({len(K)} x {len(K[0])}), max rho(A_i - B_i K) = {rho}:", *_matrix(K)]
    lines.append(f"certified decay rate gamma = {_g(data.get('decay_rate'), '.6g')}")
    return lines


def _refutation_lines(ref: dict[str, Any]) -> list[str]:
    lines = [f"refutation ({ref.get('method')}): {ref.get('explanation')}"]
    if ref.get("multipliers") is not None and ref.get("rows") is not None:
        pairs = zip(ref["multipliers"], ref["rows"], strict=False)
        terms = ", ".join(f"{y} x [{row}]" for y, row in pairs)
        lines.append(f"  certificate: nonnegative multipliers {terms}")
        if ref.get("G_rows") is not None and ref.get("c") is not None:
            rows = zip(ref["rows"], ref["G_rows"], ref["c"], strict=False)
            shown = "; ".join(
                f"{name.split(':')[0]}: [{', '.join(_g(g) for g in G)}] . vec(K) < {_g(c)}"
                for name, G, c in rows
            )
            lines.append(f"  rows G_j . vec(K) < c_j: {shown}")
            if ref.get("combined_rhs_exact") is not None:
                rhs = ref["combined_rhs_exact"]
                lines.append(f"  sum_j y_j G_j = 0 but sum_j y_j c_j = {rhs} <= 0: no K satisfies all rows")
    return lines


def _system_rows(data: dict[str, Any]) -> list[str]:
    header = ["system", "p", "rho(A)", "stabilizable", "rho(A-BK)", "eig(P)", "J(K)", "J*"]
    rows = [
        [
            str(e["name"]),
            _g(e["weight"], ".3g"),
            _g(e["open_loop_rho"]),
            _g(e["stabilizable"]),
            _g(e["rho_at_witness"]),
            _range(e["lyapunov_eig_min"], e["lyapunov_eig_max"]),
            _g(e["cost_at_witness"], ".6g"),
            _g(e["optimal_cost"], ".6g"),
        ]
        for e in data["systems"]
    ]
    return ["per system:", *_table(rows, header)]


def _lemma_lines(data: dict[str, Any]) -> list[str]:
    header = ["system", "paper r", "small-gain", "real", "directional", "||H||", "bound", "ratio", "holds"]
    rows = []
    for e in data["systems"]:
        l1, l3 = e.get("lemma1") or {}, e.get("lemma3") or {}
        rows.append(
            [str(e["name"])]
            + [_g(l1.get(k)) for k in ("paper_radius", "small_gain_radius", "real_stability_radius")]
            + [_g(l1.get("directional_radius"))]
            + [_g(l3.get(k)) for k in ("exact", "bound", "ratio", "holds")]
        )
    lines = ["Lemma 1 radii and Lemma 3 (||Hessian|| exact vs bound) at the witness:", *_table(rows, header)]
    l4 = data.get("lemma4") or {}
    if l4:
        lines.append(
            f"Lemma 4 (||grad L||_F, eta = {_g(l4.get('eta'))}): exact {_g(l4.get('exact'))}, "
            f"paper bound {_g(l4.get('bound'))} (ratio {_g(l4.get('ratio'))}, holds {_g(l4.get('holds'))}), "
            f"corrected bound {_g(l4.get('corrected_bound'))}"
        )
    sp = data.get("stationary_point")
    if sp:
        lines.append(
            f"Assumption 1.2 (stationary point): {sp.get('status')}, "
            f"||grad L||_F = {_g(sp.get('grad_norm'))} after {sp.get('iterations')} iterations, "
            f"max rho there = {_g(sp.get('max_rho'))}"
        )
    else:
        lines.append(f"Assumption 1.2: {data.get('reasons', {}).get('stationary_point', 'not checked')}")
    return lines


def _tail_lines(data: dict[str, Any]) -> list[str]:
    rec = data["recommended"]
    steps = ", ".join(f"{key} = {_g(rec.get(key))}" for key in ("r", "eta", "alpha"))
    lines = [f"recommended: {steps}"]
    if rec.get("why"):
        lines.append(f"  why: {rec['why']}")
    ran = [m for m in data.get("methods") or [] if m["status"] != "skipped"]
    if ran:
        done = ", ".join(f"{m['method']} {m['status']} ({m['seconds']:.2f} s)" for m in ran)
        lines.append(f"methods run: {done}")
    cs = data.get("counterexample_search")
    if cs is None:
        why = data.get("reasons", {}).get("counterexample_search", "not run")
        lines.append(f"counterexample search: {why}")
    else:
        largest = cs.get("largest") or {}
        ratios = ", ".join(f"{claim} {_g((v or {}).get('ratio'))}" for claim, v in largest.items())
        found = ", ".join(cs.get("violations") or []) or "none"
        lines.append(f"counterexample search ({cs.get('scope', '')}): largest exact/bound {ratios}")
        lines.append(f"  violated claims: {found}")
    return lines


def format_summary(data: dict[str, Any]) -> str:
    """Human-readable summary of a ``lqr-meta/check`` dict; the first line is the verdict and the
    method that decided it."""
    inp = data["inputs"]
    lines = [
        _first_line(data),
        f"systems: {inp['systems']} ({inp['n_systems']} systems, d = {inp['d']}, k = {inp['k']}), "
        f"eta = {_g(inp['eta'])}, sha256 {str(inp['sha256'])[:12]}",
        data["message"],
    ]
    if data.get("candidate_gain") is not None:
        lines.append(f"given gain: {data['candidate_gain']['message']}")
    if data.get("witness_gain") is not None:
        lines.extend(_witness_lines(data))
    if data.get("refutation"):
        lines.extend(_refutation_lines(data["refutation"]))
    lines.extend(_system_rows(data))
    if data.get("witness_gain") is not None:
        lines.extend(_lemma_lines(data))
    lines.extend(_tail_lines(data))
    return "\n".join(lines)
