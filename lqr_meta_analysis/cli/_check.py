"""``lqr-meta check``: is a set of systems meta-learnable, and with which step sizes?

Exit status: 0 certified, 1 refuted, 2 inconclusive (64/65/66 for usage, data and file errors,
handled by :mod:`lqr_meta_analysis.cli`). A ``--gain`` that does not stabilize every system is
not an error: it is checked first, the result says which systems it fails, and the search for a
common stabilizer goes on without it.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from .._core.escape import terminal_table, terminal_text
from ._common import (
    EXIT_INCONCLUSIVE,
    EXIT_OK,
    EXIT_REFUTED,
    UsageError,
    add_identification_args,
    command_of,
    emit,
    identification_table,
    identify_from_args,
    load_inputs,
    nonneg_float,
    positive_int,
    report_renderer,
)

DESCRIPTION = """Check Assumption 1 of Pan & Zhu for a set of LQR systems (a common stabilizing gain,
certified with Lyapunov matrices re-checked in numpy, or refuted with a certificate), then
evaluate Lemma 1 (safe step sizes), Lemmas 3-4 (Hessian / gradient bounds) and Assumption 1.2
(a stationary point of the meta-objective) at the witness gain."""

EPILOG = """exit status: 0 certified, 1 refuted, 2 inconclusive, 64 bad usage, 65 bad data,
66 missing or unreadable file.  JSON schema: docs/check-schema.md; certificate schema:
docs/certificate-schema.md (re-check with `lqr-meta verify CERT.json SYSTEMS`)"""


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
        help="write the full result (schema lqr-meta/check v1; with --tasks lqr-meta/robust-check v2) here",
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
    p.add_argument(
        "--certificate",
        metavar="CERT.json",
        help="write an exactly checkable certificate of the verdict (lqr-meta/certificate v1; "
        "re-check it with `lqr-meta verify CERT.json`)",
    )
    p.add_argument("--no-proof", action="store_true",
                   help="skip the exact proof of the verdict (floating-point evidence only)")
    p.add_argument(
        "--time-limit",
        type=nonneg_float,
        default=None,
        metavar="SECONDS",
        help="wall-clock cap on each long stage (stabilizer methods, exact proof, stationary point); "
        "default none: budgets are work (starts, iterations), so the result is the same on any "
        "machine. The JSON 'limits' says which stage a limit stopped",
    )
    p.add_argument(
        "--margin-effort",
        choices=("bounded", "full"),
        default="bounded",
        help="once a cheap witness (K = 0, --gain) is certified: 'bounded' (default) spends at most "
        "20 BFGS iterations per witness lowering max rho; 'full' runs the multi-start search",
    )
    add_identification_args(p.add_argument_group("identification (with --tasks)"), seed=False)
    p.set_defaults(func=run)


def run_tasks(args: argparse.Namespace) -> int:
    """``check --tasks``: identify, then certify a common stabilizer of the true systems from the
    data (:func:`~lqr_meta_analysis.certify.from_data.check_stability_from_data`)."""
    from ..certify.from_data import check_stability_from_data
    from ..io import identification_to_dict
    from ..provenance import collect

    if args.systems is not None:
        raise UsageError("give SYSTEMS or --tasks, not both")
    for opt in ("report", "methods", "time_limit"):
        if getattr(args, opt):
            raise UsageError(f"--{opt.replace('_', '-')} is not available with --tasks")
    _, ident, K = identify_from_args(args, args.gain)
    recs = ident.records
    result = check_stability_from_data(ident.models, recs, gain=K, rng=args.seed, prove=not args.no_proof)
    prov = collect(command=command_of(args))
    data = {
        "format": "lqr-meta/robust-check",
        "version": 2,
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
        "result": result.to_dict(),
        "provenance": prov,
    }
    by = f"decided by {result.decided_by}" if result.decided_by else "no method decided"
    lines = [
        f"{result.status.upper()} ({by}): common stabilizer of the true systems",
        result.message,
        f"covers: {result.covers}",
        f"identification: {len(recs)} tasks of {args.tasks}, {ident.config['rollouts']} rollouts x "
        f"{ident.config['horizon']} steps each; all bounds hold together with probability >= "
        f"{ident.confidence:g}",
        *identification_table(ident),
    ]
    if result.given is not None:
        lines.insert(2, f"given gain ({result.given['method']}): {result.given['status'].upper()}: "
                        f"{result.given['message']}")
    if result.K is not None:
        lines.append(f"gain K ({result.K.shape[0]} x {result.K.shape[1]}), u = -K x:")
        lines.extend(_matrix(result.K.tolist()))
    lines.extend(_data_method_lines(result))
    summary = "\n".join(terminal_text(line) for line in lines)
    emit(data, summary, json_path=args.json, renderer=None, systems=None)
    if args.certificate:
        _write_data_certificate(args.certificate, result, prov, args.tasks)
    return {"certified": EXIT_OK, "refuted": EXIT_REFUTED}.get(result.status, EXIT_INCONCLUSIVE)


def _data_method_lines(result: Any) -> list[str]:
    """One line per method of a data check, and the table of the method that decided."""
    from ..certify.ellipsoid import DataCertificate
    from ..certify.robust import RobustCertificate

    lines = ["methods (strongest first):"]
    for name, r in result.methods.items():
        status = r["status"] if isinstance(r, dict) else r.status
        why = r["reason"] if isinstance(r, dict) else f"margin {_g(getattr(r, 'margin', None), '.3g')}"
        lines.append(f"  {name:<20} {status:<12} {why}")
    r = result.methods.get(result.decided_by or "")
    if isinstance(r, DataCertificate):
        lines.append("robust LMI over each task's ellipsoid ([A, B] - Th_i) W_i ([A, B] - Th_i)^T <= C_i:")
        header = ["system", "rho(Ah-BhK)", "LMI margin", "ball radius", "mu"]
        ball = {m.name: m.ball_radius() for m in r.models}
        rows = [[m.system, _g(m.rho_hat), _g(m.margin, ".3g"), _g(ball[m.system], ".3g"), _g(m.mu, ".3g")]
                for m in r.margins]
        lines.extend(terminal_table(header, rows))
    elif isinstance(r, RobustCertificate) or isinstance(result.methods.get("small_gain"), RobustCertificate):
        sg = result.methods["small_gain"]
        header = ["system", "eps", "rho(Ah-BhK)", "||H||inf", "radius", "margin"]
        rows = [[m.system, _g(m.eps), _g(m.rho), _g(m.hinf), _g(m.radius), _g(m.margin)] for m in sg.margins]
        if rows:
            lines.append("small-gain test eps_i ||[I; -K](zI - Ah_K)^-1||_inf < 1:")
            lines.extend(terminal_table(header, rows))
    return lines


def _write_data_certificate(path: str, result: Any, provenance: dict[str, Any], name: str) -> None:
    import sys

    from ..certify.certificate import data_certificate_document, write_certificate

    cert = result.data_certificate
    if cert is None or cert.proof is None or not cert.proof.proved:
        why = (f"the verdict is {result.status}" if result.decided_by is None else
               f"{result.decided_by} has no exactly checkable certificate")
        print(f"note: no certificate written to {path}: {why}", file=sys.stderr)
        return
    write_certificate(path, data_certificate_document(cert, name=name, provenance=provenance))


def check_options(args: argparse.Namespace) -> Any:
    """The :class:`~lqr_meta_analysis.certify.options.CheckOptions` of the command line:
    ``--quick`` selects the preset, ``--methods``, ``--search-starts``, ``--no-proof``,
    ``--margin-effort`` and ``--time-limit`` change it."""
    from ..certify.options import CheckOptions

    methods = None
    if args.methods:
        from ..certify.stabilizer import METHODS

        methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
        bad = [m for m in methods if m not in METHODS]
        if not methods or bad:
            raise UsageError(
                f"--methods: unknown method(s) {bad or [args.methods]}; choose from {', '.join(METHODS)}"
            )
    options = CheckOptions.quick() if args.quick else CheckOptions()
    changes: dict[str, Any] = {
        "methods": methods, "prove": not args.no_proof, "margin_effort": args.margin_effort
    }
    if args.search_starts is not None:
        changes["search_starts"] = args.search_starts
    if args.time_limit is not None:
        if args.time_limit == 0:
            raise UsageError("--time-limit: expected a number of seconds > 0, got 0")
        changes["time_limit"] = args.time_limit
    return options.replace(**changes)


def run(args: argparse.Namespace) -> int:
    from ..certify.meta_learnability import check_meta_learnability
    from ..provenance import collect

    if args.tasks is not None:
        return run_tasks(args)
    if args.systems is None:
        args.systems = "paper-2x2"
    renderer = report_renderer("check", args.report)
    options = check_options(args)
    systems, inputs, K = load_inputs(args.systems, args.gain)
    result = check_meta_learnability(systems, gain=K, eta=args.eta, rng=args.seed, options=options)
    inputs.update({"eta": args.eta, "seed": args.seed, "quick": bool(args.quick), "methods": options.methods,
                   "margin_effort": options.margin_effort, "time_limit": options.time_limit})
    prov = collect(command=command_of(args))
    data = result.to_dict(inputs=inputs, provenance=prov)
    emit(data, format_summary(data), json_path=args.json, renderer=renderer, systems=systems)
    if args.certificate:
        _write_certificate(args.certificate, result, prov)
    return result.exit_status


def _write_certificate(path: str, result: Any, provenance: dict[str, Any]) -> None:
    """Write the certificate of a certified or refuted verdict (a note on stderr otherwise)."""
    import sys

    from ..certify.certificate import certificate_document, write_certificate

    proof = result.proof
    if proof is None or proof.block is None:
        why = "the verdict is inconclusive" if proof is None else proof.reason
        if proof is not None and proof.proved:
            why = (f"the {result.decided_by} refutation is proved in the package but not checkable by the "
                   "standalone checker")
        print(f"note: no certificate written to {path}: {why}", file=sys.stderr)
        return
    write_certificate(path, certificate_document(result.systems, proof, provenance=provenance))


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


def _matrix(M: list[list[float]]) -> list[str]:
    return ["  [" + "  ".join(f"{x: .6g}" for x in row) + "]" for row in M]


def _range(lo: Any, hi: Any) -> str:
    return "-" if lo is None else f"[{_g(lo)}, {_g(hi)}]"


def _first_line(data: dict[str, Any]) -> str:
    verdict = data["verdict"].upper()
    proof = data.get("proof") or {}
    exact = ""
    if proof.get("verdict") == "proved":
        exact = "; proved exactly"
        if "not checkable by the standalone checker" in str(proof.get("reason")):
            exact = "; proved exactly in the package, not checkable by the standalone checker"
    elif proof:
        exact = f"; {proof.get('verdict')} in floating point only, not proved exactly"
    if data["decided_by"] == "none":
        tried = [m["method"] for m in data.get("methods") or [] if m["status"] != "skipped"]
        return f"{verdict} (no method decided; tried {', '.join(tried) or 'none'}): common stabilizer"
    by, witness = data["decided_by"], data.get("witness_method")
    if witness and witness != by:
        by += f", witness from {witness}"
    return f"{verdict} (decided by {by}{exact}): common stabilizer (Assumption 1.1)"


def _witness_lines(data: dict[str, Any]) -> list[str]:
    K = data["witness_gain"]
    rho = _g(data["max_spectral_radius"], ".6g")
    lines = [f"witness gain K ({len(K)} x {len(K[0])}), max rho(A_i - B_i K) = {rho}:", *_matrix(K)]
    lines.append(f"certified decay rate gamma = {_g(data.get('decay_rate'), '.6g')}")
    return lines


def _refutation_lines(ref: dict[str, Any]) -> list[str]:
    lines = [f"refutation ({ref.get('method')}): {ref.get('explanation')}"]
    if ref.get("multipliers") is not None and ref.get("rows") is not None:
        floats = ref.get("multipliers_float") or ref["multipliers"]
        shown = [y if len(str(y)) <= 24 else _g(yf)
                 for y, yf in zip(ref["multipliers"], floats, strict=False)]
        terms = ", ".join(f"{y} x [{row}]" for y, row in zip(shown, ref["rows"], strict=False))
        rounded = shown != ref["multipliers"]
        exact_note = " (long exact values rounded here; exact p/q in the JSON)" if rounded else ""
        lines.append(f"  certificate: nonnegative multipliers {terms}{exact_note}")
        if ref.get("G_rows") is not None and ref.get("c") is not None:
            rows = zip(ref["rows"], ref["G_rows"], ref["c"], strict=False)
            row_text = "; ".join(
                f"{name.split(':')[0]}: [{', '.join(_g(g) for g in G)}] . x < {_g(c)}"
                for name, G, c in rows
            )
            lines.append("  rows G_j . x < c_j (x = vec(K), or its lifted monomials for coeff_hull with "
                         f"k >= 2): {row_text}")
            if ref.get("combined_rhs_exact") is not None:
                rhs = ref["combined_rhs_exact"]
                rhs = rhs if len(rhs) <= 40 else _g(ref.get("combined_rhs"))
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
    return ["per system:", *terminal_table(header, rows)]


def _lemma_table(entries: list[dict[str, Any]]) -> list[str]:
    header = ["system", "paper r", "small-gain", "real", "directional", "||H||", "bound", "ratio", "holds"]
    rows = []
    for e in entries:
        l1, l3 = e.get("lemma1") or {}, e.get("lemma3") or {}
        rows.append(
            [str(e["name"])]
            + [_g(l1.get(k)) for k in ("paper_radius", "small_gain_radius", "real_stability_radius")]
            + [_g(l1.get("directional_radius"))]
            + [_g(l3.get(k)) for k in ("exact", "bound", "ratio", "holds")]
        )
    return terminal_table(header, rows)


def _lemma4_line(l4: dict[str, Any]) -> str:
    return (
        f"Lemma 4 (||grad L||_F, eta = {_g(l4.get('eta'))}): exact {_g(l4.get('exact'))}, "
        f"paper bound {_g(l4.get('bound'))} (ratio {_g(l4.get('ratio'))}, holds {_g(l4.get('holds'))}), "
        f"corrected bound {_g(l4.get('corrected_bound'))}"
    )


def _steps(rec: dict[str, Any]) -> str:
    return ", ".join(f"{key} = {_g(rec.get(key))}" for key in ("r", "eta", "alpha"))


_RULES = {"descent": "descent step", "stability": "0.9 x stability limit, a descent step", "none": "-"}


def _limit_lines(rec: dict[str, Any]) -> list[str]:
    """The stability limits beside the recommended (descent) steps, and which bound gave each."""
    if rec.get("eta_limit") is None and rec.get("alpha_limit") is None:
        return []
    rules = ", ".join(
        f"{key} from: {_RULES.get(str(rec.get(f'{key}_rule')), str(rec.get(f'{key}_rule')))}"
        for key in ("eta", "alpha")
    )
    return [f"  stability limits (not recommendations): eta < {_g(rec.get('eta_limit'))}, "
            f"alpha < {_g(rec.get('alpha_limit'))}; {rules}"]


def _gain_lines(data: dict[str, Any]) -> list[str]:
    """The user's gain, where training starts: Lemmas 1, 3, 4 and the recommended steps there."""
    at = data.get("at_gain")
    if at is None:
        why = (data.get("reasons") or {}).get("at_gain")
        return [f"at the given gain: not evaluated ({why})"]
    lines = [
        "Lemma 1 radii and Lemma 3 at the given gain, where training starts "
        f"(max rho = {_g(at['max_rho'], '.6g')}):",
        *_lemma_table(at["systems"]),
    ]
    if at.get("lemma4"):
        lines.append(_lemma4_line(at["lemma4"]))
    lines.append(f"recommended at the given gain: {_steps(at['recommended'])}")
    lines.extend(_limit_lines(at["recommended"]))
    eta_in = data["inputs"].get("eta")
    eta_max = ((at.get("lemma1") or {}).get("step_sizes") or {}).get("eta_max")
    if eta_in is not None and eta_max is not None and not eta_in < eta_max:
        lines.append(
            f"  WARNING: eta = {_g(eta_in)} is not below the certified limit {_g(eta_max)} at the given gain"
        )
    if at["recommended"].get("why"):
        lines.append(f"  why: {at['recommended']['why']}")
    return lines


def _lemma_lines(data: dict[str, Any]) -> list[str]:
    lines = [
        "Lemma 1 radii and Lemma 3 (||Hessian|| exact vs bound) at the witness:",
        *_lemma_table(data["systems"]),
    ]
    l4 = data.get("lemma4") or {}
    if l4:
        lines.append(_lemma4_line(l4))
    sp = data.get("stationary_point")
    if sp:
        lines.append(
            f"Assumption 1.2 (stationary point): {sp.get('status')}, "
            f"||grad L||_F = {_g(sp.get('grad_norm'))} after {sp.get('iterations')} iterations "
            f"(stopped by: {sp.get('stopped_by', '-')}), max rho there = {_g(sp.get('max_rho'))}"
        )
    else:
        lines.append(f"Assumption 1.2: {data.get('reasons', {}).get('stationary_point', 'not checked')}")
    return lines


def _tail_lines(data: dict[str, Any]) -> list[str]:
    rec = data["recommended"]
    where = " at the witness" if data.get("at_gain") else ""
    lines = [f"recommended{where}: {_steps(rec)}", *_limit_lines(rec)]
    if rec.get("why"):
        lines.append(f"  why: {rec['why']}")
    rs = data.get("recommended_start")
    if rs:
        lines.append(f"recommended start: {rs['source']} (mean J/J* {_g(rs['mean_cost_ratio'])}, "
                     f"{_g(rs['witness_mean_cost_ratio'])} at the witness; {rs['proof']['verdict']}); "
                     f"steps there: {_steps(rs['steps'] or {})}")
    timed_out = [stage for stage, limit in (data.get("limits") or {}).items() if limit == "time_limit"]
    if timed_out:
        lines.append(f"stopped by --time-limit: {', '.join(timed_out)} (the result can vary by machine)")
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
    if data.get("proof"):
        proof = data["proof"]
        lines.append(f"proof ({proof['verdict']}, {_g(proof.get('seconds'), '.2g')} s): {proof['reason']}")
    if data.get("candidate_gain") is not None:
        lines.append(f"given gain: {data['candidate_gain']['message']}")
        lines.extend(_gain_lines(data))
    if data.get("witness_gain") is not None:
        lines.extend(_witness_lines(data))
    if data.get("refutation"):
        lines.extend(_refutation_lines(data["refutation"]))
    lines.extend(_system_rows(data))
    if data.get("witness_gain") is not None:
        lines.extend(_lemma_lines(data))
    lines.extend(_tail_lines(data))
    return "\n".join(terminal_text(line) for line in lines)
