"""Build the document of a ``lqr-meta audit`` report from its JSON dict (``lqr-meta/audit`` v1)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from . import figures
from ._common import (
    add_gain,
    dict_table,
    is_number,
    kv_table,
    provenance_section,
    ratio,
    records_table,
    require_format,
)
from ._format import fmt_num
from ._model import Document, Figure, Section, num, user

__all__ = ["build_audit_document", "audit_blocks", "AUDIT_COLUMNS"]

#: Per-system columns shown first (key in the audit dict, header); other scalar keys follow.
AUDIT_COLUMNS = (
    ("weight", "weight p_i"),
    ("status", "status"),
    ("rho", "rho(A_i - B_i K)"),
    ("stability_margin", "1 - rho"),
    ("J_star", "J_i* (DARE)"),
    ("J_star_lower_bound", "certified lower bound on J_i*"),
    ("J", "J_i(K)"),
    ("suboptimality", "J_i(K) - J_i*"),
    ("J_adapted", "J_i(K') after one step"),
    ("rho_adapted", "rho at K'"),
)
_HIDDEN = {"name", "suboptimality_direct"}


def _entries(a: Mapping[str, Any]) -> tuple[list[Mapping[str, Any]], str]:
    for key in ("per_system", "systems"):
        v = a.get(key)
        if isinstance(v, list) and v and isinstance(v[0], Mapping):
            return v, key
    return [], "per_system"


def audit_blocks(a: Mapping[str, Any], base: str = "") -> list[Any]:
    """Tables and figures of an audit dict (``base``: its JSON path prefix, ``""`` at top level).

    Shared by the audit report and the run report (which audits its final gain).
    """
    pre = f"{base}." if base else ""
    entries, key = _entries(a)
    blocks: list[Any] = []
    known = {k for k, _ in AUDIT_COLUMNS}
    cols = [(k, h) for k, h in AUDIT_COLUMNS if any(k in e for e in entries)]
    more = []
    for e in entries:
        for k, v in e.items():
            if (
                k not in known
                and k not in _HIDDEN
                and k not in more
                and (v is None or isinstance(v, (int, float, bool)))
            ):
                more.append(k)
    cols += [(k, k.replace("_", " ")) for k in more]
    extra = [
        ("J_i(K) / J_i*", lambda e, i: num(ratio(e.get("J"), e.get("J_star")), derived="J / J_star")),
        (
            "J_i(K') / J_i*",
            lambda e, i: num(ratio(e.get("J_adapted"), e.get("J_star")), derived="J_adapted / J_star"),
        ),
    ]
    blocks.append(
        records_table(
            "audit",
            "Per-system audit: optimal cost (DARE) with its certified SDP lower bound, "
            "cost at K and after one exact adaptation step K' = K - eta grad J_i(K)",
            entries,
            f"{pre}{key}",
            cols,
            extra=extra,
        )
    )
    lb_rows = [e for e in entries if isinstance(e.get("lower_bound"), Mapping)]
    if lb_rows:
        lcols = [
            (f"lower_bound.{k}", k.replace("_", " "))
            for k in ("value", "source", "solver_status", "sdp_value", "sdp_rounded_value", "shrink")
        ]
        blocks.append(
            records_table(
                "lower-bounds",
                "How each lower bound on J_i* was certified (LQR SDP dual, rounded to be exactly feasible)",
                entries,
                f"{pre}{key}",
                lcols,
            )
        )
    names = [str(e.get("name", f"S{i}")) for i, e in enumerate(entries)]
    if entries:
        before = [ratio(e.get("J"), e.get("J_star")) for e in entries]
        after = [ratio(e.get("J_adapted"), e.get("J_star")) for e in entries]
        blocks.append(
            Figure(
                "audit-costs",
                "Cost relative to the optimum, per system",
                "J_i(K) / J_i* at K (hatched) and after one exact adaptation step (solid); 1 is optimal.",
                figures.cost_ratio_bars(
                    names,
                    before,
                    after if any(v is not None for v in after) else None,
                    title="J_i / J_i* before and after adaptation",
                ),
            )
        )
        rho = [e.get("rho") for e in entries]
        blocks.append(
            Figure(
                "audit-rho",
                "Closed-loop spectral radius per system",
                "rho(A_i - B_i K) at the audited gain; dashed: the stability limit.",
                figures.spectral_radius_bars(names, rho, None, title="Spectral radii at K"),
            )
        )
    return blocks


def _headline(a: Mapping[str, Any]) -> str:
    inputs = a.get("inputs") or {}
    entries = _entries(a)[0]
    n = inputs.get("n_systems", len(entries))
    mr = a.get("max_spectral_radius")
    if not is_number(mr):
        rho: list[Any] = [e.get("rho") for e in entries] or list(a.get("rho") or [])
        rho = [v for v in rho if is_number(v)]
        mr = max(rho) if rho else None
    mr = fmt_num(mr)
    ok = a.get("stabilizing_all", a.get("all_stabilizing"))
    if ok:
        return (
            f"AUDIT: the gain stabilizes all {n} systems (max rho = {mr}); average cost ratio "
            f"{fmt_num(a.get('ratio_before'))} at K, {fmt_num(a.get('ratio_after'))} after one "
            f"adaptation step"
        )
    failing = ", ".join(map(user, a.get("failing_systems") or [])) or "some systems"
    return f"AUDIT: the gain does NOT stabilize {failing} (max rho = {mr})"


def build_audit_document(result: Mapping[str, Any]) -> Document:
    """The :class:`Document` of an audit report."""
    a = require_format(result, "lqr-meta/audit")
    inputs = a.get("inputs") or {}
    ok = a.get("stabilizing_all", a.get("all_stabilizing"))
    doc = Document(
        "audit",
        f"Policy audit on {inputs.get('systems', 'a set of systems')}",
        _headline(a),
        "audit" if ok else "audit-fail",
        user(a.get("message", "")),
    )
    top = Section("summary", "Summary")
    rb, ra = a.get("ratio_before"), a.get("ratio_after")
    top.para(
        "The paper's metric (Section VI) is sum_i (J_i(K) - J_i*) / sum_i J_i* (weighted by p_i); "
        "after adaptation it is evaluated at K'_i = K - eta grad J_i(K) for each system."
    )
    t = kv_table(
        "summary",
        "Audit summary",
        [
            ("systems", inputs.get("systems"), "inputs.systems"),
            ("number of systems", inputs.get("n_systems"), "inputs.n_systems"),
            ("inner step eta", a.get("eta", inputs.get("eta")), "eta" if "eta" in a else "inputs.eta"),
            ("stabilizes every system", ok, None),
            ("average cost ratio at K", rb, "ratio_before"),
            ("average cost ratio after one step", ra, "ratio_after"),
        ],
    )
    top.add(t)
    if is_number(rb) and is_number(ra):
        top.para(
            f"One exact adaptation step changes the average cost ratio by {fmt_num(ra - rb)} "
            f"({'an improvement' if ra < rb else 'no improvement'})."
        )
    doc.sections.append(top)
    gain = Section("gain", "Audited gain")
    add_gain(gain, a.get("K"), "gain", "Gain K (u = -K x)", "K", elsewhere="the JSON field `K`")
    doc.sections.append(gain)
    per = Section("per-system", "Per-system audit")
    per.add(*audit_blocks(a))
    doc.sections.append(per)
    rest = dict_table(
        "other",
        "Other entries of the audit",
        a,
        "",
        skip=(
            "format",
            "version",
            "eta",
            "ratio_before",
            "ratio_after",
            "message",
            "stabilizing_all",
            "all_stabilizing",
            "K",
            "per_system",
            "systems",
            "rho",
            "failing_systems",
        ),
    )
    if rest is not None:
        per.add(rest)
    doc.sections.append(provenance_section(a.get("provenance"), inputs))
    return doc
