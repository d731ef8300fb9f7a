"""Build the document of a ``lqr-meta check`` report from its JSON dict (schema v1)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from . import figures
from ._common import (
    MAX_GAIN_ENTRIES,
    add_gain,
    dict_table,
    is_number,
    kv_table,
    matrix_table,
    provenance_section,
    ratio,
    records_table,
    require_format,
    scalar_items,
)
from ._format import fmt_num, fmt_value
from ._model import Bullets, Cell, Document, Figure, Paragraph, Section, Table, num, text, user

__all__ = ["build_check_document", "stable_set_figure", "closed_loop_eigenvalues"]

VERDICT_WORDS = {"certified": "CERTIFIED", "refuted": "REFUTED", "inconclusive": "INCONCLUSIVE"}

#: Grid points per axis of the 2-D stable-set figure.
GRID = 241


def _headline(r: Mapping[str, Any]) -> str:
    v: Any = r.get("verdict")  # any JSON value (an unknown verdict is reported as such)
    n = (r.get("inputs") or {}).get("n_systems", len(r.get("systems") or []))
    phrase = {
        "certified": f"a common stabilizing gain exists for all {n} systems (Assumption 1 holds)",
        "refuted": f"no single gain stabilizes all {n} systems (Assumption 1 fails)",
        "inconclusive": f"could not decide whether one gain stabilizes all {n} systems",
    }.get(v, f"unknown verdict {v!r}")
    proof = r.get("proof") or {}
    exact = ""
    if proof.get("verdict") == "proved":
        exact = ", proved in exact arithmetic"
    elif proof:
        exact = f" ({proof.get('verdict')}: floating point only, not proved exactly)"
    word = VERDICT_WORDS.get(v, str(v).upper())
    by = user(r.get("decided_by") or "n/a")
    witness = r.get("witness_method")
    also = f" (witness from `{user(witness)}`)" if witness and witness != r.get("decided_by") else ""
    return f"{word}: {phrase}; decided by `{by}`{also}{exact}"


def _proof_rows(r: Mapping[str, Any]) -> list[tuple[str, Any, str | None]]:
    """The exact step of the verdict (nothing to show when it is inconclusive)."""
    proof = r.get("proof")
    if not proof:
        return []
    return [("exact proof", proof.get("verdict"), "proof.verdict"),
            ("exact proof: why", proof.get("reason"), "proof.reason")]


def _names(r: Mapping[str, Any]) -> list[str]:
    return [str(s.get("name", f"S{i}")) for i, s in enumerate(r.get("systems") or [])]


def closed_loop_eigenvalues(r: Mapping[str, Any], systems: Any = None) -> list[list[list[float]]] | None:
    """Per-system closed-loop eigenvalues ``[[re, im], ...]`` at the witness.

    From ``systems[i]["closed_loop_eigenvalues"]`` when the JSON carries them; otherwise computed
    from ``systems`` (a SystemSet) and ``witness_gain``; ``None`` when neither is available.
    """
    entries = r.get("systems") or []
    if entries and all(isinstance(s.get("closed_loop_eigenvalues"), list) for s in entries):
        return [s["closed_loop_eigenvalues"] for s in entries]
    K = r.get("witness_gain")
    if K is None or systems is None:
        return None
    K = np.asarray(K, dtype=np.float64)
    out = []
    for s in systems:
        ev = np.linalg.eigvals(s.A - s.B @ K)
        out.append([[float(z.real), float(z.imag)] for z in ev])
    return out


def _interval(a: float, b: float) -> tuple[float, float] | None:
    """``{K : |a - b K| < 1}`` for scalars (open interval, ``None`` if empty)."""
    if b == 0:
        return (-np.inf, np.inf) if abs(a) < 1 else None
    lo, hi = sorted(((a - 1) / b, (a + 1) / b))
    return (lo, hi)


def stable_set_figure(r: Mapping[str, Any], systems: Any) -> Figure | None:
    """The stable sets ``{K : rho(A_i - B_i K) < 1}`` and their intersection for k*d <= 2."""
    if systems is None:
        return None
    d, k = systems.d, systems.k
    names = list(systems.names)
    K = r.get("witness_gain")
    if d * k == 1:
        ivs = [_interval(float(s.A[0, 0]), float(s.B[0, 0])) for s in systems]
        lo = max((iv[0] for iv in ivs if iv), default=-np.inf)
        hi = min((iv[1] for iv in ivs if iv), default=np.inf)
        inter = (lo, hi) if all(ivs) and lo < hi else None
        png = figures.stable_sets_1d(
            names,
            ivs,
            inter,
            None if K is None else float(K[0][0]),
            title="Stabilizing gains of each system and their intersection",
        )
        desc = ", ".join(
            f"{user(n)}: ({fmt_num(iv[0])}, {fmt_num(iv[1])})" if iv else f"{user(n)}: empty"
            for n, iv in zip(names, ivs, strict=True)
        )
        inter_s = f"({fmt_num(inter[0])}, {fmt_num(inter[1])})" if inter else "empty"
        return Figure(
            "stable-sets",
            "Stable sets (exact, d = k = 1)",
            f"Each system's stabilizing gains form the open interval |a_i - b_i K| < 1: {desc}. "
            f"Intersection: {inter_s}." + ("" if K is None else " The dotted line is the witness."),
            png,
        )
    if d * k != 2:
        return None
    points = [np.asarray(K, dtype=np.float64).ravel()] if K is not None else []
    from ..lqr import optimal_gain

    for s in systems:
        try:
            points.append(optimal_gain(s)[0].ravel())
        except ValueError:
            pass
    P = np.array(points) if points else np.zeros((1, 2))
    lo, hi = P.min(axis=0), P.max(axis=0)
    span = np.maximum(hi - lo, 0.0)
    pad = np.maximum(0.6 * span, 1.0)
    g1 = np.linspace(lo[0] - pad[0], hi[0] + pad[0], GRID)
    g2 = np.linspace(lo[1] - pad[1], hi[1] + pad[1], GRID)
    k1, k2 = np.meshgrid(g1, g2)
    Kgrid = np.stack([k1.ravel(), k2.ravel()], axis=1).reshape(-1, k, d)
    rho = np.stack(
        [
            np.max(np.abs(np.linalg.eigvals(s.A[None] - s.B[None] @ Kgrid)), axis=-1).reshape(k1.shape)
            for s in systems
        ]
    )
    labels = ("K[0, 0]", "K[0, 1]") if k == 1 else ("K[0, 0]", "K[1, 0]")
    png = figures.stable_sets_2d(
        names,
        k1,
        k2,
        rho,
        None if K is None else P[0],
        labels=labels,
        title="Stabilizing gains of each system and their intersection",
    )
    h = max(g1[1] - g1[0], g2[1] - g2[0])
    return Figure(
        "stable-sets",
        f"Stable sets (k*d = 2, {GRID} x {GRID} grid)",
        f"Boundary rho(A_i - B_i K) = 1 of each system (line style per system); shaded: every system "
        f"stable. Computed on a {GRID} x {GRID} grid of exact eigenvalues, spacing {fmt_num(h, 3)}; "
        "the region is exact up to that spacing." + ("" if K is None else " The star is the witness."),
        png,
    )


def _advice(r: Mapping[str, Any]) -> Bullets | None:
    v = r.get("verdict")
    methods = r.get("methods") or []
    tried = (
        ", ".join(f"`{user(m.get('method'))}` ({user(m.get('status'))})" for m in methods)
        or "none recorded"
    )
    if v == "certified":
        rs = r.get("recommended_start")
        if rs and r.get("at_gain"):
            start = ("Your gain stabilizes every system: training can start there, with the step sizes "
                     "recommended at your gain (section 'Your gain'); or from the recommended start "
                     f"{_start_phrase(rs)} (section 'Recommended start').")
        elif rs:
            start = (f"Start training from {_start_phrase(rs)}, with the steps recommended there (section "
                     "'Recommended start'): save `recommended_start.gain` as a gain file and pass it with "
                     "`lqr-meta train SYSTEMS --gain K0.json`. The witness gain stays the certificate of "
                     "Assumption 1.1"
                     + ("." if rs.get("source") == "witness" else
                        f" (it maximizes the stability margin, not the cost: mean J_i/J_i* "
                        f"{fmt_num(rs.get('witness_mean_cost_ratio'))} there)."))
        elif r.get("at_gain"):
            start = ("Your gain stabilizes every system: training can start there, with the step sizes "
                     "recommended at your gain (section 'Your gain'); or from the witness gain.")
        else:  # a check written before recommended_start
            start = ("Start training from the witness gain (it stabilizes every system): save `witness_gain` "
                     "as a gain file and pass it with `lqr-meta train SYSTEMS --gain K0.json`.")
        return Bullets(
            [
                start,
                "Keep the ZO radius r, the inner step eta and the meta step alpha at or below the "
                "values recommended at the gain you start from: they are descent steps (exact MAML "
                "lowers L at every step of a measured path); steps up to the stability limits keep the "
                "gains stabilizing but can raise the cost, and larger ones can leave the common stable set.",
                f"Methods run: {tried}.",
            ]
        )
    if v == "refuted":
        ref = r.get("refutation") or {}
        who = ref.get("systems") or ref.get("conflicting_systems")
        items = [
            f"Methods run: {tried}. The refutation is a certificate (below), not a failed search: "
            "no choice of options will find a common stabilizer for this set.",
            "Drop or replace the conflicting systems"
            + (f" ({', '.join(map(user, who))})" if who else "")
            + " and check again; or split the set into groups that each have a common stabilizer.",
            "Reduce the spread of the systems (e.g. a smaller variance around the nominal A_0, B_0 "
            "in the generator).",
            "Check the sign convention: policies are u = -K x, so a flipped sign of some B_i "
            "changes the stable set.",
        ]
        return Bullets(items)
    if v == "inconclusive":
        return Bullets(
            [
                f"Methods run: {tried}. None produced a certificate either way.",
                "Give a candidate gain with `--gain FILE` (it is then verified directly), or allow "
                "more search "
                "starts / a larger time budget for the local search.",
                "Reduce the number of systems or their spread; rescale states so that the matrices "
                "are well conditioned "
                "(solver inaccuracy shows up as an inconclusive LMI).",
                "If an LMI method reports a solver status such as 'inaccurate', try another conic solver.",
            ]
        )
    return None


#: Rows of the side-by-side table of the user's gain and the witness: (label, JSON path below
#: ``at_gain`` / the top level of the result).
_SIDE_BY_SIDE = (
    ("max_i rho(A_i - B_i K)", "max_rho", "max_spectral_radius"),
    ("smallest paper radius (Lemma 1)", "lemma1.paper_radius", "lemma1.paper_radius"),
    ("smallest small-gain radius", "lemma1.small_gain_radius", "lemma1.small_gain_radius"),
    ("smallest real stability radius", "lemma1.real_stability_radius", "lemma1.real_stability_radius"),
    ("smallest t* along -grad J_i", "lemma1.directional_radius", "lemma1.directional_radius"),
    ("Lemma 4: exact ||grad L||_F", "lemma4.exact", "lemma4.exact"),
    ("Lemma 4: paper bound", "lemma4.bound", "lemma4.bound"),
    ("Lemma 4: exact / bound", "lemma4.ratio", "lemma4.ratio"),
    ("recommended ZO radius r", "recommended.r", "recommended.r"),
    ("recommended inner step eta", "recommended.eta", "recommended.eta"),
    ("recommended meta step alpha", "recommended.alpha", "recommended.alpha"),
)


def _at(d: Any, path: str) -> Any:
    for part in path.split("."):
        d = d.get(part) if isinstance(d, Mapping) else None
    return d


def _at_gain_section(r: Mapping[str, Any]) -> Section | None:
    """The user's ``--gain``, where training starts: Lemmas 1, 3, 4 and the recommended steps
    there, beside the witness values (None when no gain was given)."""
    cand = r.get("candidate_gain")
    if not cand:
        return None
    sec = Section("at-gain", "Your gain (--gain): where training starts")
    at = r.get("at_gain")
    if not at:
        msg = str(cand.get("message", ""))
        sec.para(
            f"{msg[:1].upper() + msg[1:]}. The Lemma 1 radii, the Lemma 3-4 bounds and the recommended "
            "step sizes are certified only at a stabilizing gain, so this report evaluates them at the "
            "witness only."
        )
        return sec
    sec.para(
        f"The given gain stabilizes all systems (max rho = {fmt_num(at.get('max_rho'))}), so training can "
        "start there. Below: the Lemma 1 radii, Lemmas 3 and 4 and the recommended step sizes evaluated "
        "at your gain K_0, next to the same quantities at the witness K."
    )
    K0 = at.get("gain") or []
    if K0 and len(K0) * len(K0[0]) <= MAX_GAIN_ENTRIES:
        sec.add(matrix_table("given-gain", "Your gain K_0", K0, "at_gain.gain"))
    rows = [
        (text(label), num(_at(at, mine), f"at_gain.{mine}"), num(_at(r, theirs), theirs))
        for label, mine, theirs in _SIDE_BY_SIDE
    ]
    sec.add(Table("at-gain-vs-witness", "Your gain K_0 and the witness K, side by side",
                  ("quantity", "at your gain K_0", "at the witness K"), rows))
    rec = at.get("recommended") or {}
    eta_in, eta_max = (r.get("inputs") or {}).get("eta"), _at(at, "lemma1.step_sizes.eta_max")
    if is_number(eta_in) and is_number(eta_max) and not eta_in < eta_max:
        sec.para(
            f"**Warning:** the inner step eta = {fmt_num(eta_in)} of this check is not below the certified "
            f"limit {fmt_num(eta_max)} at your gain; start there with eta <= {fmt_num(rec.get('eta'))}."
        )
    if rec.get("why"):
        sec.para(f"Why these steps at your gain: {rec['why']}")
    cols = [
        ("rho", "rho(A_i - B_i K_0)"),
        ("cost", "J_i(K_0)"),
        ("gradient_norm", "||grad J_i(K_0)||_F"),
        ("lemma1.paper_radius", "paper r"),
        ("lemma1.small_gain_radius", "small-gain"),
        ("lemma1.real_stability_radius", "real radius"),
        ("lemma1.directional_radius", "t* along -grad J_i"),
        ("lemma3.exact", "exact ||Hess J_i||"),
        ("lemma3.bound", "Lemma 3 bound"),
        ("lemma3.ratio", "exact / bound"),
    ]
    entries = at.get("systems") or []
    sec.add(records_table("at-gain-systems", "Per system at your gain K_0", entries, "at_gain.systems", cols))
    notes = sorted({note for e in entries for note in (e.get("lemma1") or {}).get("notes") or []})
    if notes:
        sec.para("Notes: " + "; ".join(notes) + ".")
    return sec


def _witness_section(r: Mapping[str, Any], systems: Any) -> Section:
    sec = Section("witness", "Witness gain and per-system spectral radii")
    K = r.get("witness_gain")
    entries = r.get("systems") or []
    names = _names(r)
    if K is None:
        sec.para(
            "No witness gain: "
            + (
                "the set was refuted, so none can exist."
                if r.get("verdict") == "refuted"
                else "no method found a gain that stabilizes every system."
            )
        )
    else:
        k, d = len(K), len(K[0]) if K else 0
        Kn = float(np.linalg.norm(np.asarray(K, dtype=np.float64)))
        sec.para(
            f"Witness K (shape {k} x {d}, policy u = -K x), ||K||_F = {fmt_num(Kn)}; "
            f"max_i rho(A_i - B_i K) = {fmt_num(r.get('max_spectral_radius'))}."
        )
        if k * d <= MAX_GAIN_ENTRIES:
            sec.add(matrix_table("witness-gain", "Witness gain K", K, "witness_gain"))
        else:
            sec.para(f"K has {k * d} entries; it is in the JSON field `witness_gain`.")
    cols = [("weight", "weight p_i"), ("open_loop_rho", "rho(A_i)"), ("stabilizable", "stabilizable")]
    if K is not None:
        cols += [
            ("rho_at_witness", "rho(A_i - B_i K)"),
            ("lyapunov_eig_min", "lambda_min(P_i)"),
            ("lyapunov_eig_max", "lambda_max(P_i)"),
            ("cost_at_witness", "J_i(K)"),
        ]
    cols.append(("optimal_cost", "J_i*"))
    extra = []
    if K is not None:
        extra = [
            (
                "1 - rho (margin)",
                lambda s, i: num(
                    None if not is_number(s.get("rho_at_witness")) else 1.0 - s["rho_at_witness"],
                    derived="1 - rho_at_witness",
                ),
            ),
            (
                "J_i(K) / J_i*",
                lambda s, i: num(
                    ratio(s.get("cost_at_witness"), s.get("optimal_cost")),
                    derived="cost_at_witness / optimal_cost",
                ),
            ),
        ]
    sec.add(
        records_table(
            "systems",
            "Per-system spectral radii, Lyapunov certificates and costs",
            entries,
            "systems",
            cols,
            extra=extra,
            note="P_i is the Lyapunov matrix proving rho(A_i - B_i K) < 1 "
            "(P_i > 0 and P_i - A_Ki^T P_i A_Ki > 0, re-checked in numpy)."
            if K is not None
            else None,
        )
    )
    sec.add(
        Figure(
            "spectral-radii",
            "Spectral radius per system",
            "Hatched: open loop rho(A_i); solid: closed loop at the witness; dashed: rho = 1. "
            "A system is stabilized where its solid bar is below the line.",
            figures.spectral_radius_bars(
                names,
                [s.get("rho_at_witness") for s in entries] if K is not None else None,
                [s.get("open_loop_rho") for s in entries],
                title="Spectral radii" + (" at the witness" if K is not None else ""),
            ),
        )
    )
    eig = closed_loop_eigenvalues(r, systems)
    if eig is not None and K is not None:
        src = (
            "the JSON"
            if all("closed_loop_eigenvalues" in s for s in entries)
            else "the systems and the witness"
        )
        sec.add(
            Figure(
                "eigenvalues",
                "Closed-loop eigenvalues at the witness",
                f"Eigenvalues of A_i - B_i K (one marker per system; from {src}) and the unit circle.",
                figures.eigenvalue_plot(names, eig, title="Closed-loop eigenvalues"),
            )
        )
    elif K is not None:
        sec.para(
            "Closed-loop eigenvalue plot omitted: the JSON has no `closed_loop_eigenvalues` per system and "
            "the systems were not given to the renderer."
        )
    fig = stable_set_figure(r, systems)
    if fig is not None:
        sec.add(fig)
    return sec


def _optimal_section(r: Mapping[str, Any]) -> Section:
    sec = Section("optimal", "Per-system optimal costs")
    entries = r.get("systems") or []
    sec.para(
        "J_i* and K_i* from the discrete algebraic Riccati equation of each system; "
        "the paper's metric divides by these."
    )
    small = all(isinstance(s.get("optimal_gain"), list) and np.size(s["optimal_gain"]) <= 8 for s in entries)
    rows = []
    for i, s in enumerate(entries):
        row = [text(s.get("name", f"#{i}")), num(s.get("optimal_cost"), f"systems.{i}.optimal_cost")]
        if small:
            row += [
                num(v, f"systems.{i}.optimal_gain.{a}.{b}")
                for a, rr in enumerate(s["optimal_gain"])
                for b, v in enumerate(rr)
            ]
        rows.append(row)
    headers = ["system", "J_i*"]
    if small and entries:
        G = entries[0]["optimal_gain"]
        headers += [f"K*[{a},{b}]" for a in range(len(G)) for b in range(len(G[0]))]
    sec.add(Table("optimal", "Per-system optimal cost and gain", headers, rows))
    return sec


def _farkas_in_words(ref: Mapping[str, Any]) -> str | None:
    """A Farkas/Motzkin certificate (``rows``, ``multipliers``, ``combined_rhs``) in plain words."""
    rows, mult = ref.get("rows"), ref.get("multipliers") or ref.get("multipliers_float")
    rhs = ref.get("combined_rhs_exact", ref.get("combined_rhs"))
    if not (
        isinstance(rows, list)
        and isinstance(mult, list)
        and len(rows) == len(mult)
        and rows
        and rhs is not None
    ):
        return None
    terms = "; ".join(
        f"'{user(r)}' times {user(m) if isinstance(m, str) else fmt_num(m)}"
        for r, m in zip(rows, mult, strict=True)
    )
    rhs_s = user(rhs) if isinstance(rhs, str) else fmt_num(rhs)
    return (
        f"In words: add up the strict inequalities {terms}. The terms in K cancel exactly, so the sum says "
        f"0 < {rhs_s}, which is false. Hence no gain K satisfies all of them at once: the stable "
        f"sets of these "
        "systems do not intersect. Every multiplier is nonnegative and the arithmetic is exact, so "
        "anyone can "
        "re-check this by hand."
    )


def _evidence_section(r: Mapping[str, Any]) -> Section:
    sec = Section("evidence", "Evidence: methods tried and certificates")
    methods = r.get("methods") or []
    if methods:
        rows = [
            (
                text(m.get("method")),
                text(m.get("status"), emphasis="bad" if m.get("status") == "refuted" else None),
                num(m.get("seconds"), f"methods.{i}.seconds"),
                text(m.get("message", "")),
            )
            for i, m in enumerate(methods)
        ]
        sec.add(
            Table(
                "methods", "Methods in the order they ran", ("method", "status", "time (s)", "message"), rows
            )
        )
        ev_rows = []
        for i, m in enumerate(methods):
            for key, v in (m.get("evidence") or {}).items():
                if v is None or isinstance(v, (bool, int, float)):
                    ev_rows.append(
                        (
                            text(m.get("method")),
                            text(key),
                            text("yes" if v else "no")
                            if isinstance(v, bool)
                            else num(v, f"methods.{i}.evidence.{key}"),
                        )
                    )
            for key, v in (m.get("evidence") or {}).items():
                if isinstance(v, list) and v and len(str(v)) <= 600:
                    ev_rows.append((text(m.get("method")), text(key), text(fmt_value(v), code=True)))
        if ev_rows:
            sec.add(
                Table(
                    "method-evidence",
                    "Numbers each method produced (margins, residuals, eigenvalue ranges)",
                    ("method", "quantity", "value"),
                    ev_rows,
                )
            )
    else:
        sec.para("The result records no methods.")
    ver = r.get("verification")
    if ver and ver.get("per_system"):
        sec.para(
            "Independent numpy re-check of the witness ("
            + ("passed" if ver.get("ok") else "**FAILED**")
            + f"; Lyapunov matrices from: {user(ver.get('P_source', 'n/a'))}): eigenvalues of P_i and of "
            f"the decrease "
            "P_i - A_Ki^T P_i A_Ki, and Cholesky factorizations with the stated margin "
            f"{fmt_num(ver.get('margin'))}."
        )
        cols = [
            ("rho", "rho(A_Ki)"),
            ("P_eig_min", "lambda_min(P_i)"),
            ("P_eig_max", "lambda_max(P_i)"),
            ("decrease_eig_min", "lambda_min(P_i - A_Ki^T P_i A_Ki)"),
            ("decay_rate", "contraction gamma_i"),
            ("chol_P", "Cholesky P_i"),
            ("chol_decrease", "Cholesky decrease"),
        ]
        sec.add(
            records_table(
                "verification",
                "Numpy re-check of the Lyapunov certificates",
                ver["per_system"],
                "verification.per_system",
                cols,
            )
        )
    ref = r.get("refutation")
    if ref:
        sec.para(
            f"**Refutation certificate** (`{user(ref.get('method', 'n/a'))}`): "
            f"{user(ref.get('explanation', ''))}"
        )
        words = _farkas_in_words(ref)
        if words:
            sec.para(words)
        t = dict_table(
            "refutation",
            "Numbers of the refutation certificate (re-check them by hand)",
            ref,
            "refutation",
            skip=("method", "explanation"),
        )
        if t is not None:
            sec.add(t)
    sp = r.get("stationary_point")
    if sp:
        sec.para(
            "Assumption 1.2 (a stationary point of the meta-objective inside the common stable set), checked "
            "by exact meta-gradient descent from the witness:"
            + (f" {user(sp['message'])}" if sp.get("message") else "")
        )
        t = dict_table(
            "stationary-point",
            "Stationary point of the exact meta-objective",
            sp,
            "stationary_point",
            skip=("message",),
        )
        if t is not None:
            sec.add(t)
    reasons = r.get("reasons") or {}
    if reasons:
        sec.add(
            Table(
                "reasons",
                "Why some entries are missing",
                ("entry", "reason"),
                [(text(k), text(v)) for k, v in reasons.items()],
            )
        )
    return sec


def _lemma1_section(r: Mapping[str, Any]) -> Section:
    sec = Section("lemma1", "Lemma 1: feasible step sizes (stability radii)")
    entries = r.get("systems") or []
    if not any(s.get("lemma1") for s in entries) and not r.get("lemma1"):
        sec.para("Not computed (needs a stabilizing witness gain).")
        return sec
    sec.para(
        "Radii around the witness K within which K' stays stabilizing: the paper's bound "
        "min(sigma_min(Q) sigma_min(Psi) / (4 J(K) ||B|| (||A - BK|| + 1)), ||K||), the certified small-gain "
        "radius 1/||(zI - A_K)^{-1} B||_inf, the exact real stability radius, and the exact distance along "
        "the gradient-step direction -grad J_i(K) (t* is the largest stable inner step eta; times "
        "||grad J_i||_2 it is a distance). Ratios bound / real radius below 1 measure conservativeness "
        "(0.01: the bound is 100 times too small); above 1 the bound is **violated**."
    )
    keys = ("paper_radius", "small_gain_radius", "real_stability_radius")
    heads = ("paper", "small-gain", "real radius (exact)")
    cols = [(f"lemma1.{k}", h) for k, h in zip(keys, heads, strict=True)]
    cols += [
        ("lemma1.directional_radius", "t* along -grad J_i (exact)"),
        ("lemma1.direction_norm", "||grad J_i||_2"),
    ]

    def _distance(s: Mapping[str, Any]) -> float | None:
        l1 = s.get("lemma1") or {}
        t, n = l1.get("directional_radius"), l1.get("direction_norm")
        return float(t) * float(n) if is_number(t) and is_number(n) else None

    def _r(key: str, given: str):
        def cell(s: Mapping[str, Any], i: int):
            l1 = s.get("lemma1") or {}
            cons = l1.get("conservativeness") or {}
            if given in cons:
                return num(cons[given], f"systems.{i}.lemma1.conservativeness.{given}")
            return num(
                ratio(l1.get(key), l1.get("real_stability_radius")),
                derived=f"lemma1.{key} / lemma1.real_stability_radius",
            )

        return cell

    extra = [
        (
            "directional distance t* ||grad||_2",
            lambda s, i: num(_distance(s), derived="lemma1.directional_radius * lemma1.direction_norm"),
        ),
        ("paper / real", _r("paper_radius", "paper_over_real")),
        ("small-gain / real", _r("small_gain_radius", "small_gain_over_real")),
    ]
    sec.add(
        records_table(
            "lemma1", "Lemma 1 radii at the witness, side by side", entries, "systems", cols, extra=extra
        )
    )
    t = dict_table(
        "lemma1-set",
        "Lemma 1 for the set (smallest radius over the systems, and where)",
        r.get("lemma1"),
        "lemma1",
    )
    if t is not None:
        sec.add(t)
    names = _names(r)
    series = {h: [(s.get("lemma1") or {}).get(k) for s in entries] for k, h in zip(keys, heads, strict=True)}
    series["directional distance"] = [_distance(s) for s in entries]
    sec.add(
        Figure(
            "lemma1-radii",
            "Lemma 1 radii per system",
            "Log scale; each marker/line style is one kind of radius. The exact real radius is the truth the "
            "certified bounds should stay below.",
            figures.radii_plot(names, series, title="Stability radii at K"),
        )
    )
    return sec


def _counterexample_blocks(cs: Mapping[str, Any]) -> list[Any]:
    """Counterexample search: largest ratio per claim, and every violating instance."""
    blocks: list[Any] = []
    largest = cs.get("largest") or {}
    violations = list(cs.get("violations") or [])
    head = [(k, v, f"counterexample_search.{k}") for k, v in scalar_items(cs)]
    if head:
        blocks.append(
            kv_table(
                "counterexample-search",
                "Counterexample search (random systems and gains, then local optimization of the ratio)",
                head,
            )
        )
    if largest:
        rows: list[tuple[Cell, ...]] = []
        for claim, entry in largest.items():
            base = f"counterexample_search.largest.{claim}"
            bad = claim in violations
            rows.append(
                (
                    text(claim),
                    num(entry.get("ratio"), f"{base}.ratio"),
                    num(entry.get("exact"), f"{base}.exact") if "exact" in entry else num(None),
                    num(entry.get("bound"), f"{base}.bound") if "bound" in entry else num(None),
                    text("VIOLATED" if bad else "holds", emphasis="bad" if bad else None),
                )
            )
        blocks.append(
            Table(
                "counterexample-claims",
                "Largest ratio found per claim (a ratio > 1 violates the claim)",
                ("claim", "largest ratio", "exact", "bound", "result"),
                rows,
            )
        )
    for claim in violations:
        entry = largest.get(claim) or {}
        inst = entry.get("instance") or {}
        blocks.append(
            Paragraph(
                f"**Counterexample to `{user(claim)}`**: exact = {fmt_num(entry.get('exact'))} > bound = "
                f"{fmt_num(entry.get('bound'))} (ratio {fmt_num(entry.get('ratio'))}). "
                "The instance below reproduces it."
            )
        )
        rows = [(text(name), text(fmt_value(M), code=True)) for name, M in inst.items()]
        rows += [
            (text(k), num(v, f"counterexample_search.largest.{claim}.{k}"))
            for k, v in scalar_items(entry, skip=("ratio", "exact", "bound"))
        ]
        blocks.append(
            Table(
                f"counterexample-{claim.replace('_', '-')}",
                f"Counterexample instance for {claim}",
                ("quantity", "value"),
                rows,
            )
        )
    if not violations:
        blocks.append(Paragraph("No counterexample found: every claim's largest ratio is at most 1."))
    return blocks


def _lemma34_section(r: Mapping[str, Any]) -> Section:
    sec = Section("lemma34", "Lemmas 3 and 4: Hessian and meta-gradient bounds vs exact values")
    entries = r.get("systems") or []
    l4 = r.get("lemma4")
    cs = r.get("counterexample_search")
    have3 = any(s.get("lemma3") for s in entries)
    if not have3 and not l4:
        sec.para(
            "Not evaluated at a witness: "
            + user((r.get("reasons") or {}).get("lemma4", "no witness gain"))
            + "."
        )
    if have3:
        sec.para(
            "Lemma 3 bounds ||Hess J_i(K)|| by 2 c1 + 4 c2; the exact operator norm is computed from the "
            "Hessian. A ratio exact / bound above 1 is a counterexample to the stated bound; the "
            "corrected bound "
            "is the constant that provably holds (see the docstring of `lemma3_check`)."
        )
        cols = [
            ("lemma3.c1", "c1"),
            ("lemma3.c2", "c2"),
            ("lemma3.c3", "c3"),
            ("lemma3.bound", "paper bound 2c1 + 4c2"),
            ("lemma3.exact", "exact ||Hess J||"),
            ("lemma3.ratio", "exact / paper"),
        ]
        if any("corrected_bound" in (s.get("lemma3") or {}) for s in entries):
            cols += [
                ("lemma3.corrected_bound", "corrected bound"),
                ("lemma3.corrected_ratio", "exact / corrected"),
            ]

        def holds(key: str):
            def cell(s: Mapping[str, Any], i: int):
                v = (s.get("lemma3") or {}).get(key)
                return text(
                    "n/a" if v is None else "yes" if v else "NO", emphasis="bad" if v is False else None
                )

            return cell

        extra = [("paper holds", holds("holds"))]
        if any("corrected_holds" in (s.get("lemma3") or {}) for s in entries):
            extra.append(("corrected holds", holds("corrected_holds")))
        sec.add(
            records_table(
                "lemma3", "Lemma 3 per system at the witness", entries, "systems", cols, extra=extra
            )
        )
    if l4:
        t = dict_table("lemma4", "Lemma 4: bound on ||grad L(K)||_F vs the exact value", l4, "lemma4")
        if t is not None:
            sec.add(t)
    if have3 or l4:
        labels = [*_names(r), *(["set (Lemma 4)"] if l4 else [])]
        series = {
            "paper bound": [(s.get("lemma3") or {}).get("ratio") for s in entries]
            + ([l4.get("ratio")] if l4 else [])
        }
        if any("corrected_ratio" in (s.get("lemma3") or {}) for s in entries) or (
            l4 and "corrected_ratio" in l4
        ):
            series["corrected bound"] = [(s.get("lemma3") or {}).get("corrected_ratio") for s in entries] + (
                [l4.get("corrected_ratio")] if l4 else []
            )
        sec.add(
            Figure(
                "bound-ratios",
                "Exact value / bound at the witness",
                "Log scale; below the dashed line a bound holds. Lemma 3 per system and Lemma 4 for the set, "
                "for the paper's constants and the corrected ones.",
                figures.bound_ratio_plot(labels, series, title="How tight are Lemmas 3 and 4?"),
            )
        )
    if cs:
        sec.add(*_counterexample_blocks(cs))
        largest = cs.get("largest") or {}
        if largest:
            sec.add(
                Figure(
                    "counterexample-ratios",
                    "Largest ratio found by the counterexample search",
                    "Per claim, over random and locally optimized systems and gains; above the dashed line "
                    "the claim is violated (a counterexample).",
                    figures.bound_ratio_plot(
                        list(largest),
                        {"largest ratio": [v.get("ratio") for v in largest.values()]},
                        title="Counterexample search",
                        ylabel="value / bound",
                    ),
                )
            )
    else:
        why = (r.get("reasons") or {}).get("counterexample_search")
        sec.para("Counterexample search: " + (user(why) if why else "not run") + ".")
    return sec


_RULE_TEXT = {
    "descent": "descent step (at most 1.5 / the curvature measured along an exact descent path)",
    "stability": "0.9 x the stability limit (passed the descent test)",
    "none": "none",
}


_SOURCE_WORDS = {
    "witness": "the witness",
    "stationary_point": "the stationary point of L",
    "cost_descent": "the cost-descent gain",
}


def _how_proved(proof: Mapping[str, Any]) -> str:
    if proof.get("verdict") == "proved":
        return "proved in exact arithmetic"
    return f"{user(proof.get('verdict'))}: numpy re-check only, not proved exactly"


def _start_phrase(rs: Mapping[str, Any]) -> str:
    """``K_start (mean J/J* x, proved ...)`` of a ``recommended_start`` entry."""
    src = _SOURCE_WORDS.get(str(rs.get("source")), user(rs.get("source")))
    return (f"K_start, {src} (mean J/J* {fmt_num(rs.get('mean_cost_ratio'))}, "
            f"{_how_proved(rs.get('proof') or {})})")


def _start_section(r: Mapping[str, Any]) -> Section | None:
    """The recommended start of training: the certified common gain with the lowest mean cost ratio,
    its proof, the steps there and the candidates (None for a check without the entry)."""
    rs = r.get("recommended_start")
    if not rs:
        return None
    sec = Section("recommended-start", "Recommended start: the best certified common gain for cost")
    sec.para(
        f"Start training from {_start_phrase(rs)}. The witness maximizes the stability margin; K_start "
        "is the certified common stabilizer with the lowest mean cost ratio sum_i p_i J_i(K) / J_i* among "
        "the witness, the stationary point of L and a descent on that mean from the better of the two, "
        f"with its own certificate. Why: {user(rs.get('why'))}."
    )
    add_gain(sec, rs.get("gain"), "start-gain", "Recommended start K_start", "recommended_start.gain",
             elsewhere="the JSON field `recommended_start.gain`")
    proof = rs.get("proof") or {}
    rows: list[tuple[str, Any, str | None]] = [
        ("mean J_i(K_start) / J_i*", rs.get("mean_cost_ratio"), "recommended_start.mean_cost_ratio"),
        ("mean J_i(K) / J_i* at the witness", rs.get("witness_mean_cost_ratio"),
         "recommended_start.witness_mean_cost_ratio"),
        ("L(K_start)", rs.get("objective"), "recommended_start.objective"),
        ("L at the witness", rs.get("witness_objective"), "recommended_start.witness_objective"),
        ("max_i rho(A_i - B_i K_start)", rs.get("max_rho"), "recommended_start.max_rho"),
        ("certified common contraction gamma", rs.get("decay_rate"), "recommended_start.decay_rate"),
        ("certificate", proof.get("verdict"), "recommended_start.proof.verdict"),
        ("certificate: why", proof.get("reason"), "recommended_start.proof.reason"),
    ]
    sec.add(kv_table("start", "Recommended start and the witness", rows))
    entries = r.get("systems") or []
    ratios = rs.get("cost_ratios") or []
    if len(ratios) == len(entries):
        sec.add(Table(
            "start-systems", "Cost ratio per system at K_start and at the witness",
            ("system", "J_i(K_start) / J_i*", "J_i(K) / J_i* at the witness"),
            [(text(s.get("name", f"S{i}")), num(x, f"recommended_start.cost_ratios.{i}"),
              num(ratio(s.get("cost_at_witness"), s.get("optimal_cost")),
                  derived="cost_at_witness / optimal_cost"))
             for i, (s, x) in enumerate(zip(entries, ratios, strict=True))],
        ))
    steps = rs.get("steps")
    if steps:
        srows: list[tuple[str, Any, str | None]] = [
            ("ZO smoothing radius r", steps.get("r"), "recommended_start.steps.r"),
            ("inner step eta", steps.get("eta"), "recommended_start.steps.eta"),
            ("meta step alpha", steps.get("alpha"), "recommended_start.steps.alpha"),
            ("inner step eta: stability limit (not a recommendation)", steps.get("eta_max"),
             "recommended_start.steps.eta_max"),
            ("meta step alpha: stability limit (not a recommendation)", steps.get("alpha_max"),
             "recommended_start.steps.alpha_max"),
        ]
        for key in ("eta", "alpha"):
            rule = str(steps.get(f"{key}_rule"))
            srows.append((f"{key} from", _RULE_TEXT.get(rule, rule), f"recommended_start.steps.{key}_rule"))
        sec.add(kv_table("start-steps", "Recommended steps at K_start", srows))
        if steps.get("why"):
            sec.para(f"Why these steps at K_start: {user(steps['why'])}")
    else:
        why = (rs.get("reasons") or {}).get("steps", "not computed")
        sec.para(f"No steps at K_start: {user(why)}.")
    base = "recommended_start.candidates"
    sec.add(Table(
        "start-candidates", "The candidates and what became of each",
        ("candidate", "status", "mean J_i/J_i*", "L(K)", "max rho", "why"),
        [(text(_SOURCE_WORDS.get(str(c.get("source")), c.get("source"))), text(c.get("status")),
          num(c.get("mean_cost_ratio"), f"{base}.{j}.mean_cost_ratio"),
          num(c.get("objective"), f"{base}.{j}.objective"), num(c.get("max_rho"), f"{base}.{j}.max_rho"),
          text(c.get("reason")))
         for j, c in enumerate(rs.get("candidates") or [])],
    ))
    work = rs.get("work") or {}
    if work:
        sec.add(dict_table("start-work", "Work done by this stage (bounded by iterations, not seconds)",
                           work, "recommended_start.work"))
    return sec


def _recommended_section(r: Mapping[str, Any]) -> Section:
    sec = Section("recommended", "Recommended step sizes")
    rec = r.get("recommended")
    if not rec:
        sec.para("No recommendation: step sizes are only certified at a stabilizing gain.")
        return sec
    rows: list[tuple[str, Any, str | None]] = [
        ("ZO smoothing radius r", rec.get("r"), "recommended.r"),
        ("inner step eta", rec.get("eta"), "recommended.eta"),
        ("meta step alpha", rec.get("alpha"), "recommended.alpha"),
    ]
    for key, label in (("eta", "inner step"), ("alpha", "meta step")):
        if f"{key}_limit" in rec:  # checks written before the descent rule have no limits here
            rows.append((f"{label} {key}: stability limit (not a recommendation)", rec.get(f"{key}_limit"),
                         f"recommended.{key}_limit"))
            rule = str(rec.get(f"{key}_rule"))
            rows.append((f"{label} {key} from", _RULE_TEXT.get(rule, rule), f"recommended.{key}_rule"))
    sec.add(
        kv_table(
            "recommended",
            "Recommended steps at the witness: descent steps below the stability limits",
            rows,
        )
    )
    if rec.get("why"):
        sec.para(f"Why: {user(rec['why'])}")
    limits = (r.get("lemma1") or {}).get("step_sizes") or {}
    rows = [
        (k, v, f"lemma1.step_sizes.{k}") for k, v in scalar_items(limits, skip=("why", "r", "eta", "alpha"))
    ]
    if rows:
        caption = "The stability limits and the descent test behind the recommendation"
        sec.add(kv_table("step-limits", caption, rows))
    return sec


def build_check_document(result: Mapping[str, Any], *, systems: Any = None) -> Document:
    """The :class:`Document` of a check report; ``systems`` (a SystemSet) enables the stable-set figure."""
    r = require_format(result, "lqr-meta/check")
    inputs = r.get("inputs") or {}
    title = f"Meta-learnability check of {inputs.get('systems', 'a set of systems')}"
    doc = Document("check", title, _headline(r), str(r.get("verdict")), user(r.get("message", "")))
    top = Section("verdict", "Verdict")
    mr = r.get("max_spectral_radius")
    top.add(
        kv_table(
            "verdict",
            "Verdict and set",
            [
                ("verdict", r.get("verdict"), "verdict"),
                ("decided by", r.get("decided_by"), "decided_by"),
                *([("witness from", r.get("witness_method"), "witness_method")]
                  if r.get("witness_method") not in (None, r.get("decided_by")) else []),
                *_proof_rows(r),
                ("systems", inputs.get("systems"), "inputs.systems"),
                ("number of systems", inputs.get("n_systems"), "inputs.n_systems"),
                ("state dimension d", inputs.get("d"), "inputs.d"),
                ("input dimension k", inputs.get("k"), "inputs.k"),
                ("inner step eta", inputs.get("eta"), "inputs.eta"),
                ("max_i rho(A_i - B_i K) at the witness", mr, "max_spectral_radius"),
                ("certified common contraction gamma", r.get("decay_rate"), "decay_rate"),
            ],
        )
    )
    adv = _advice(r)
    if adv is not None:
        top.para(
            "**What this means and what you could do:**"
            if r.get("verdict") != "certified"
            else "**How to use this result:**"
        )
        top.add(adv)
    doc.sections.append(top)
    start = _start_section(r)
    if start is not None:
        doc.sections.append(start)
    at_gain = _at_gain_section(r)
    if at_gain is not None:
        doc.sections.append(at_gain)
    doc.sections.append(_witness_section(r, systems))
    doc.sections.append(_evidence_section(r))
    doc.sections.append(_lemma1_section(r))
    doc.sections.append(_lemma34_section(r))
    doc.sections.append(_recommended_section(r))
    doc.sections.append(_optimal_section(r))
    sha = inputs.get("sha256")
    doc.sections.append(
        provenance_section(
            r.get("provenance"),
            inputs,
            reproduce_hint="Re-run the command above with `--json OUT.json` to get the "
            "machine-readable result this "
            "report was rendered from"
            + (f"; the systems file must have sha256 {user(sha)}." if sha else "."),
        )
    )
    return doc
