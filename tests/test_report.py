"""Reports (lqr_meta_analysis.report): rendered from real results, checked by parsing the output.

Every report kind (check certified / refuted / inconclusive, audit, training run) is rendered to
HTML and Markdown. The HTML is parsed with :mod:`html.parser`: the verdict must be the first
element, every expected table and figure present, every figure a base64 PNG that decodes, and
every number shown equal to the JSON value at the path it names (``data-path``) at the report's
precision (6 significant digits); key cells are also located by row and column and compared with
the dict directly, so a wrong path would not go unnoticed. The Markdown must carry the same tables
cell for cell and link PNG files that exist.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from _report_fixtures import (
    check_dict,
    column,
    decode_png,
    html_table_texts,
    lookup,
    markdown_tables,
    parse_html,
    png_size,
    same_number,
    two_state_set,
)

from lqr_meta_analysis import examples, optimal_cost
from lqr_meta_analysis.errors import FileFormatError
from lqr_meta_analysis.report import fmt_num, render_audit, render_check, render_run, systems_from_inputs
from lqr_meta_analysis.report._meta_learnability import _interval
from lqr_meta_analysis.report._run import history_rows_shown, load_run

# --------------------------------------------------------------------------------------------
# fixtures: real results


@pytest.fixture(scope="module")
def certified_1d():
    """paper-1x1: five scalar systems, certified (exact intervals drawn)."""
    return check_dict(examples.load("paper-1x1"), spec="paper-1x1")


@pytest.fixture(scope="module")
def certified_2d():
    """(d, k) = (2, 1): certified; the stable sets are a 2-D region."""
    return check_dict(two_state_set(), spec="two-state")


@pytest.fixture(scope="module")
def refuted():
    """The paper's scalar example A1=3, B1=4; A2=1, B2=-1 (Section V): refuted by the slab LP."""
    return check_dict(examples.load("paper-scalar-empty"), spec="paper-scalar-empty")


@pytest.fixture(scope="module")
def inconclusive():
    """Only necessary conditions allowed: neither a certificate nor a refutation is possible."""
    return check_dict(two_state_set(), spec="two-state", methods=("pbh", "necessary_lp"))


@pytest.fixture(scope="module")
def audit_result(certified_2d):
    from lqr_meta_analysis.certify import audit_policy
    from lqr_meta_analysis.provenance import collect

    S = two_state_set()
    return audit_policy(S, certified_2d["witness_gain"], eta=1e-3).to_document(
        inputs={"systems": "two-state", "n_systems": 3, "d": 2, "k": 1, "gain_file": "K.json"},
        provenance=collect(command="lqr-meta audit two-state --gain K.json --eta 0.001"),
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A real zeroth-order run (paper-1x1, 8 iterations, small D = M) written by `lqr-meta train`."""
    from lqr_meta_analysis.cli import main

    d = tmp_path_factory.mktemp("run")
    cfg = d / "cfg.toml"
    cfg.write_text("num_meta_samples = 20\nnum_inner_samples = 20\nalpha = 0.01\n")
    out = d / "run"
    assert (
        main(
            [
                "train",
                "paper-1x1",
                "--config",
                str(cfg),
                "--out",
                str(out),
                "--iterations",
                "8",
                "--seed",
                "3",
                "--no-progress",
            ]
        )
        == 0
    )
    return out


CHECK_TABLES = {"verdict", "systems", "methods", "optimal", "versions", "inputs"}
CERTIFIED_TABLES = CHECK_TABLES | {
    "witness-gain",
    "method-evidence",
    "verification",
    "lemma1",
    "lemma1-set",
    "lemma3",
    "lemma4",
    "recommended",
    "step-limits",
    "stationary-point",
}
CERTIFIED_FIGURES = {"spectral-radii", "eigenvalues", "stable-sets", "lemma1-radii", "bound-ratios"}


def _render_both(render, result, tmp_path: Path, stem: str, **kw):
    html_path = render(result, tmp_path / f"{stem}.html", **kw)
    md_path = render(result, tmp_path / f"{stem}.md", **kw)
    return html_path.read_text(encoding="utf-8"), md_path.read_text(encoding="utf-8"), md_path


def _check_numbers(doc, data) -> int:
    """Every cell with a data-path shows the value at that path; returns how many were checked."""
    n = 0
    for t in doc.tables.values():
        for row in t["rows"]:
            for c in row:
                path = c["attrs"].get("data-path")
                if path:
                    assert same_number(c["text"], lookup(data, path)), (
                        t["id"],
                        path,
                        c["text"],
                        lookup(data, path),
                    )
                    n += 1
    return n


def _check_figures(doc, expected: set[str]) -> None:
    assert expected <= set(doc.figures), sorted(expected - set(doc.figures))
    for fid, srcs in doc.figures.items():
        assert len(srcs) == 1, fid
        w, h = png_size(decode_png(srcs[0]))
        assert w >= 300 and h >= 100, (fid, w, h)


def _check_self_contained(text: str, doc) -> None:
    assert "script" not in doc.tags and "link" not in doc.tags and "iframe" not in doc.tags
    for url in doc.urls:
        assert url.startswith(("data:image/png;base64,", "#")), url[:60]
    assert "@media print" in text and "@page" in text


def _check_markdown(md: str, md_path: Path, doc, first_line_has: str) -> None:
    assert md.splitlines()[0].startswith(f"**{first_line_has}")
    md_tables = markdown_tables(md)
    html_tables = [html_table_texts(t) for t in doc.tables.values()]
    norm = [[[" ".join(c.split()) for c in row] for row in t] for t in md_tables]
    assert norm == html_tables  # same tables, same order, same cell texts
    links = [line[line.index("](") + 2 : -1] for line in md.splitlines() if line.startswith("![")]
    assert {Path(link).stem for link in links} == set(doc.figures)
    for link in links:
        data = (md_path.parent / link).read_bytes()
        assert png_size(decode_png("data:image/png;base64," + __import__("base64").b64encode(data).decode()))


# --------------------------------------------------------------------------------------------
# the one number format


def test_fmt_num_six_significant_digits_and_missing_values():
    assert fmt_num(0.99995123) == "0.999951"
    assert fmt_num(1.5e-7) == "1.5e-07"
    assert fmt_num(123456789.0) == "1.23457e+08"
    assert fmt_num(-0.0) == "0" and fmt_num(7) == "7" and fmt_num(True) == "yes"
    assert fmt_num(None) == fmt_num(float("nan")) == fmt_num(float("inf")) == "n/a"
    for x in (np.pi, -np.e * 1e-9, 0.3019544420276469):
        assert abs(float(fmt_num(x)) - x) <= 5e-6 * abs(x)


# --------------------------------------------------------------------------------------------
# check reports


def test_check_certified_1d_report(certified_1d, tmp_path):
    r = certified_1d
    assert r["verdict"] == "certified"
    text, md, md_path = _render_both(render_check, r, tmp_path, "cert")
    doc = parse_html(text)
    assert doc.first_body_tag[1].get("id") == "verdict"  # the verdict is the first line
    assert doc.verdict_text.startswith("CERTIFIED") and r["decided_by"] in doc.verdict_text
    assert doc.title.startswith("CERTIFIED")
    assert CERTIFIED_TABLES <= set(doc.tables), sorted(CERTIFIED_TABLES - set(doc.tables))
    _check_figures(doc, CERTIFIED_FIGURES)
    assert _check_numbers(doc, r) > 100
    _check_self_contained(text, doc)
    _check_markdown(md, md_path, doc, "CERTIFIED")
    # key cells by row and column, straight from the dict (a wrong data-path would not pass)
    systems = doc.tables["systems"]
    assert column(systems, "system") == [s["name"] for s in r["systems"]]
    for shown, s in zip(column(systems, "rho(A_i - B_i K)"), r["systems"], strict=True):
        assert same_number(shown, s["rho_at_witness"]) and s["rho_at_witness"] < 1
    for shown, s in zip(column(systems, "J_i(K) / J_i*"), r["systems"], strict=True):
        assert same_number(shown, s["cost_at_witness"] / s["optimal_cost"])
    for shown, s in zip(column(systems, "1 - rho (margin)"), r["systems"], strict=True):
        assert same_number(shown, 1 - s["rho_at_witness"])
    for shown, s in zip(column(systems, "J_i*"), r["systems"], strict=True):
        assert same_number(shown, s["optimal_cost"])
    lemma1 = doc.tables["lemma1"]
    for shown, s in zip(column(lemma1, "paper / real"), r["systems"], strict=True):
        assert same_number(shown, s["lemma1"]["paper_radius"] / s["lemma1"]["real_stability_radius"])
    gain = doc.tables["witness-gain"]
    assert same_number(gain["rows"][0][1]["text"], r["witness_gain"][0][0])
    rec = {row[0]["text"]: row[1]["text"] for row in doc.tables["recommended"]["rows"]}
    assert same_number(rec["ZO smoothing radius r"], r["recommended"]["r"])
    assert same_number(rec["inner step eta"], r["recommended"]["eta"])
    assert same_number(rec["meta step alpha"], r["recommended"]["alpha"])
    assert r["provenance"]["command"] in text and r["inputs"]["sha256"] in text


def test_check_certified_2d_report_draws_the_region(certified_2d, tmp_path):
    text, md, md_path = _render_both(render_check, certified_2d, tmp_path, "cert2", systems=two_state_set())
    doc = parse_html(text)
    assert doc.verdict_text.startswith("CERTIFIED")
    _check_figures(doc, CERTIFIED_FIGURES)
    assert "241 x 241 grid" in text  # the k*d = 2 region, not the interval drawing
    _check_numbers(doc, certified_2d)
    _check_markdown(md, md_path, doc, "CERTIFIED")


def test_check_refuted_report_gives_the_certificate_and_advice(refuted, tmp_path):
    r = refuted
    assert r["verdict"] == "refuted" and r["witness_gain"] is None
    text, md, md_path = _render_both(render_check, r, tmp_path, "ref")
    doc = parse_html(text)
    assert doc.first_body_tag[1].get("id") == "verdict"
    assert doc.verdict_text.startswith("REFUTED") and "slab_lp" in doc.verdict_text
    assert (CHECK_TABLES | {"refutation", "reasons"}) <= set(doc.tables)
    assert "witness-gain" not in doc.tables and "lemma1" not in doc.tables
    _check_figures(doc, {"spectral-radii", "stable-sets"})
    assert "eigenvalues" not in doc.figures  # no witness, nothing to plot
    _check_numbers(doc, r)
    _check_markdown(md, md_path, doc, "REFUTED")
    # the certificate in words and numbers: multipliers 1/4, 1 give 0 < -1/2
    assert "0 &lt; -1/2" in text or "0 < -1/2" in text
    ref = {row[0]["text"]: row[1]["text"] for row in doc.tables["refutation"]["rows"]}
    assert (
        same_number(ref["combined rhs"], r["refutation"]["combined_rhs"])
        and r["refutation"]["combined_rhs"] < 0
    )
    # the exact stable intervals (1/2, 1) and (-2, 0) of the paper's Section V are stated
    assert "S1: (0.5, 1), S2: (-2, 0)" in text and "Intersection: empty" in text
    assert "What this means and what you could do" in text and "Drop or replace" in text


def test_check_inconclusive_report_says_what_was_tried(inconclusive, tmp_path):
    r = inconclusive
    assert r["verdict"] == "inconclusive"
    text, md, md_path = _render_both(render_check, r, tmp_path, "inc", systems=two_state_set())
    doc = parse_html(text)
    assert doc.verdict_text.startswith("INCONCLUSIVE")
    assert CHECK_TABLES <= set(doc.tables)
    assert column(doc.tables["methods"], "method") == [m["method"] for m in r["methods"]]
    assert column(doc.tables["methods"], "status") == [m["status"] for m in r["methods"]]
    _check_figures(doc, {"spectral-radii", "stable-sets"})
    _check_numbers(doc, r)
    _check_markdown(md, md_path, doc, "INCONCLUSIVE")
    assert "--gain FILE" in text  # what the user could change


def test_check_report_shows_counterexample_search(certified_1d, tmp_path):
    """The real counterexample search finds the paper's Lemma 3 constant violated on a scalar system."""
    from lqr_meta_analysis.certify.hessian_bounds import search_counterexamples

    r = dict(certified_1d)
    r["counterexample_search"] = search_counterexamples(
        sizes=((1, 1),), n_random=5, n_local=1, local_iter=20, rng=0
    ).to_dict()
    viol = r["counterexample_search"]["violations"]
    assert viol, "expected the search to find a Lemma 3 counterexample"
    text, md, md_path = _render_both(render_check, r, tmp_path, "cx")
    doc = parse_html(text)
    claims = doc.tables["counterexample-claims"]
    for claim, result in zip(column(claims, "claim"), column(claims, "result"), strict=True):
        assert (result == "VIOLATED") == (claim in viol)
    for shown, claim in zip(column(claims, "largest ratio"), column(claims, "claim"), strict=True):
        assert same_number(shown, r["counterexample_search"]["largest"][claim]["ratio"])
    assert f"counterexample-{viol[0].replace('_', '-')}" in doc.tables
    _check_figures(doc, CERTIFIED_FIGURES | {"counterexample-ratios"})
    _check_numbers(doc, r)
    _check_markdown(md, md_path, doc, "CERTIFIED")


def test_eigenvalue_figure_prefers_the_json_field(certified_2d, tmp_path):
    """With ``closed_loop_eigenvalues`` in the JSON the figure uses them; without, it computes
    them from the systems and the witness (and is omitted when neither is available)."""
    r = json.loads(json.dumps(certified_2d))
    for s in r["systems"]:
        s["closed_loop_eigenvalues"] = [[0.1, 0.2], [0.1, -0.2]]
    assert "from the JSON" in render_check(r, tmp_path / "e.html").read_text()
    for s in r["systems"]:
        del s["closed_loop_eigenvalues"]
    assert (
        "from the systems and the witness"
        in render_check(r, tmp_path / "f.html", systems=two_state_set()).read_text()
    )
    doc = parse_html(render_check(r, tmp_path / "g.html").read_text())  # two-state is no bundled example
    assert "eigenvalues" not in doc.figures and "spectral-radii" in doc.figures


def test_systems_are_reloaded_only_when_the_hash_matches(certified_1d, tmp_path):
    assert systems_from_inputs(certified_1d) is not None
    bad = json.loads(json.dumps(certified_1d))
    bad["inputs"]["sha256_canonical"] = "0" * 64
    assert systems_from_inputs(bad) is None
    doc = parse_html(render_check(bad, tmp_path / "b.html").read_text())
    assert "stable-sets" not in doc.figures  # never drawn for systems other than the numbers'
    doc = parse_html(render_check(bad, tmp_path / "c.html", systems=examples.load("paper-1x1")).read_text())
    assert "stable-sets" in doc.figures


def test_exact_scalar_stable_interval():
    """{K : |a - b K| < 1} = ((a - 1)/b, (a + 1)/b) for b > 0, reversed for b < 0 (paper, Section V)."""
    assert _interval(3.0, 4.0) == (0.5, 1.0)
    assert _interval(1.0, -1.0) == (-2.0, 0.0)
    assert _interval(0.5, 0.0) == (-math.inf, math.inf)
    assert _interval(2.0, 0.0) is None


# --------------------------------------------------------------------------------------------
# audit and run reports


def test_audit_report(audit_result, tmp_path):
    a = audit_result
    text, md, md_path = _render_both(render_audit, a, tmp_path, "audit")
    doc = parse_html(text)
    assert doc.first_body_tag[1].get("id") == "verdict" and doc.verdict_text.startswith("AUDIT")
    assert {"summary", "gain", "audit", "lower-bounds", "versions", "inputs"} <= set(doc.tables)
    _check_figures(doc, {"audit-costs", "audit-rho"})
    assert _check_numbers(doc, a) > 30
    _check_markdown(md, md_path, doc, "AUDIT")
    t = doc.tables["audit"]
    S = two_state_set()
    # independent of the audit code: the DARE optimum of each system
    for shown, s in zip(column(t, "J_i* (DARE)"), S, strict=True):
        assert same_number(shown, float(fmt_num(optimal_cost(s))))
    for shown, e in zip(column(t, "J_i(K) / J_i*"), a["per_system"], strict=True):
        assert same_number(shown, e["J"] / e["J_star"])
    summary = {row[0]["text"]: row[1]["text"] for row in doc.tables["summary"]["rows"]}
    assert same_number(summary["average cost ratio at K"], a["ratio_before"])
    assert same_number(summary["average cost ratio after one step"], a["ratio_after"])


def test_audit_report_of_a_gain_that_does_not_stabilize(tmp_path):
    """K = 3 on paper-1x1 destabilizes some systems: the headline names them, costs are n/a there."""
    from lqr_meta_analysis.certify import audit_policy

    S = examples.load("paper-1x1")
    a = audit_policy(S, [[3.0]], eta=1e-5).to_document(
        inputs={"systems": "paper-1x1", "n_systems": 5}, provenance=None
    )
    failing = [s.label for s in S if abs(s.A[0, 0] - 3.0 * s.B[0, 0]) >= 1]
    assert failing and a["failing_systems"] == failing
    text, md, md_path = _render_both(render_audit, a, tmp_path, "bad")
    doc = parse_html(text)
    assert doc.verdict_text.startswith(f"AUDIT: the gain does NOT stabilize {', '.join(failing)}")
    rho = max(abs(s.A[0, 0] - 3.0 * s.B[0, 0]) for s in S)
    assert same_number(doc.verdict_text.split("max rho = ")[1].rstrip(")"), rho)
    t = doc.tables["audit"]
    for name, shown in zip(column(t, "system"), column(t, "J_i(K)"), strict=True):
        assert (shown == "n/a") == (name in failing)
    _check_numbers(doc, a)
    _check_markdown(md, md_path, doc, "AUDIT")


def test_run_report(run_dir, tmp_path):
    run = load_run(run_dir)
    text, md, md_path = _render_both(render_run, run_dir, tmp_path, "run")
    doc = parse_html(text)
    assert doc.first_body_tag[1].get("id") == "verdict" and doc.verdict_text.startswith("TRAINING RUN (zo)")
    assert {"run-summary", "initial-final", "history", "final-gain", "config", "versions"} <= set(doc.tables)
    _check_figures(doc, {"cost-ratio", "gradients", "stability-margin"})
    assert _check_numbers(doc, run) > 50
    _check_markdown(md, md_path, doc, "TRAINING RUN")
    h = run["history"]
    t = doc.tables["history"]
    idx = history_rows_shown(len(h))
    assert column(t, "n") == [str(h[i]["iteration"]) for i in idx]
    for shown, i in zip(column(t, "cost ratio at K_n"), idx, strict=True):
        assert same_number(shown, h[i]["cost_ratio"])
    for shown, i in zip(column(t, "cosine"), idx, strict=True):
        assert same_number(shown, h[i]["cosine"])
    final = {row[0]["text"]: row[2]["text"] for row in doc.tables["initial-final"]["rows"]}
    assert same_number(final["average cost ratio"], run["summary"]["final"]["cost_ratio"])
    K = doc.tables["final-gain"]
    assert same_number(K["rows"][0][1]["text"], run["final_gain"]["K"][0][0])


def test_run_report_with_audit(run_dir, tmp_path, audit_result):
    """An audit dict given to render_run appears as the audit table of the final gain."""
    text = render_run(run_dir, tmp_path / "ra.html", audit=audit_result).read_text()
    doc = parse_html(text)
    assert "audit" in doc.tables and "audit-costs" in doc.figures
    _check_numbers(doc, {**load_run(run_dir), "audit": audit_result})


def test_history_rows_shown():
    assert history_rows_shown(5) == [0, 1, 2, 3, 4]
    rows = history_rows_shown(1000)
    assert rows[0] == 0 and rows[-1] == 999 and len(rows) == 16


# --------------------------------------------------------------------------------------------
# errors and atomic output


def test_wrong_format_is_rejected_before_writing(refuted, tmp_path):
    out = tmp_path / "r.html"
    out.write_text("old")
    with pytest.raises(FileFormatError, match="expected 'lqr-meta/check'"):
        render_check({**refuted, "format": "lqr-meta/audit"}, out)
    assert out.read_text() == "old"
    with pytest.raises(FileFormatError, match="version 2"):
        render_check({**refuted, "version": 2}, out)
    with pytest.raises(FileFormatError, match="JSON object"):
        render_check([refuted], out)
    with pytest.raises(FileFormatError, match="expected 'lqr-meta/audit'"):
        render_audit(refuted, out)
    assert list(tmp_path.iterdir()) == [out]  # no temporary file left behind


def test_unknown_suffix_is_rejected(refuted, tmp_path):
    with pytest.raises(ValueError, match="unknown suffix '.pdf'"):
        render_check(refuted, tmp_path / "r.pdf")
    with pytest.raises(ValueError, match="'html' or 'md'"):
        render_check(refuted, tmp_path / "r.html", fmt="pdf")
    assert not list(tmp_path.iterdir())


def test_run_dir_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        render_run(tmp_path / "missing", tmp_path / "r.html")
    with pytest.raises(FileNotFoundError, match="history.jsonl"):
        render_run(tmp_path, tmp_path / "r.html")
    (tmp_path / "history.jsonl").write_text('{"iteration": 0}\nnot json\n')
    with pytest.raises(FileFormatError, match="history.jsonl:2"):
        render_run(tmp_path, tmp_path / "r.html")


def test_markdown_assets_dir(refuted, tmp_path):
    md = render_check(refuted, tmp_path / "a" / "r.md", assets_dir=tmp_path / "figs")
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == ["spectral-radii.png", "stable-sets.png"]
    assert "](../figs/stable-sets.png)" in md.read_text()


def test_importing_the_package_does_not_import_matplotlib():
    import subprocess
    import sys

    code = "import sys, lqr_meta_analysis; print('matplotlib' in sys.modules, 'jinja2' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == ["False", "False"]
