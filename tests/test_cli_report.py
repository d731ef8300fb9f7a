"""``lqr-meta report`` and the ``--report`` options of ``lqr-meta check`` / ``audit`` (end to end)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _report_fixtures import column, decode_png, lookup, markdown_tables, parse_html, png_size, same_number

from lqr_meta_analysis import examples, lqr, optimal_cost
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.io import save_gain


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A real exact-MAML run on paper-1x1 (5 iterations) written by ``lqr-meta train``."""
    d = tmp_path_factory.mktemp("cli-run")
    out = d / "run"
    assert (
        main(
            [
                "train",
                "paper-1x1",
                "--method",
                "maml",
                "--out",
                str(out),
                "--iterations",
                "5",
                "--no-progress",
            ]
        )
        == 0
    )
    return out


def test_report_run_dir_default_output_with_audit(run_dir, capsys):
    assert main(["report", str(run_dir)]) == 0
    out = run_dir / "report.html"
    assert f"wrote {out}" in capsys.readouterr().err
    doc = parse_html(out.read_text())
    assert doc.verdict_text.startswith("TRAINING RUN (maml)")
    # the final gain was audited on the run's systems (reloaded by hash): J_i* is each system's DARE optimum
    t = doc.tables["audit"]
    S = examples.load("paper-1x1")
    assert column(t, "system") == S.names
    for shown, s in zip(column(t, "J_i* (DARE)"), S, strict=True):
        assert same_number(shown, optimal_cost(s))
    K = json.loads((run_dir / "final_gain.json").read_text())["K"]
    assert same_number(doc.tables["final-gain"]["rows"][0][1]["text"], K[0][0])
    for fid in ("cost-ratio", "gradients", "stability-margin", "audit-costs", "audit-rho"):
        assert png_size(decode_png(doc.figures[fid][0]))[0] > 300


def test_report_run_dir_markdown_and_no_audit(run_dir, tmp_path):
    out = tmp_path / "r.md"
    assert main(["report", str(run_dir), "-o", str(out), "--no-audit"]) == 0
    text = out.read_text()
    assert text.startswith("**TRAINING RUN (maml)")
    assert "No audit of the final gain" in text
    assert sorted(p.name for p in (tmp_path / "r_files").iterdir()) == [
        "cost-ratio.png",
        "gradients.png",
        "stability-margin.png",
    ]


def test_report_of_a_check_json(tmp_path):
    js, out = tmp_path / "c.json", tmp_path / "c.html"
    assert main(["check", "paper-scalar-empty", "--quick", "--json", str(js)]) == 1
    assert main(["report", str(js), "-o", str(out)]) == 0
    doc = parse_html(out.read_text())
    data = json.loads(js.read_text())
    assert doc.verdict_text.startswith("REFUTED") and data["decided_by"] in doc.verdict_text
    assert "stable-sets" in doc.figures  # systems reloaded from the bundled example (hash matches)


def test_check_and_audit_report_options(tmp_path):
    """``lqr-meta check --report`` / ``audit --report`` render through this package."""
    out, js = tmp_path / "check.html", tmp_path / "check.json"
    assert main(["check", "paper-1x1", "--quick", "--json", str(js), "--report", str(out)]) == 0
    data = json.loads(js.read_text())
    doc = parse_html(out.read_text())
    assert doc.verdict_text.startswith("CERTIFIED")
    for shown, s in zip(column(doc.tables["systems"], "rho(A_i - B_i K)"), data["systems"], strict=True):
        assert same_number(shown, s["rho_at_witness"])
    save_gain(data["witness_gain"], tmp_path / "K.json")
    aout = tmp_path / "audit.md"
    assert main(["audit", "paper-1x1", "--gain", str(tmp_path / "K.json"), "--report", str(aout)]) == 0
    assert aout.read_text().startswith("**AUDIT: the gain stabilizes all 5 systems")


def test_check_gain_is_reported_beside_the_witness_and_survives_the_json(tmp_path, capsys):
    """``check --gain`` with a stabilizing K0: the summary, the --report HTML and the report
    re-rendered from the JSON by ``lqr-meta report`` all show the values of ``at_gain`` (radii,
    Lemma 4, recommended steps at K0) next to the witness's."""
    S = examples.load("paper-2x2")
    K0 = 0.1 * lqr.optimal_gain(S[0])[0]
    save_gain(K0, tmp_path / "K0.json")
    js, html, md = tmp_path / "c.json", tmp_path / "c.html", tmp_path / "again.md"
    argv = ["check", "paper-2x2", "--quick", "--gain", str(tmp_path / "K0.json"), "--json", str(js)]
    assert main([*argv, "--report", str(html)]) == 0
    out = capsys.readouterr().out
    data = json.loads(js.read_text())
    at = data["at_gain"]
    np.testing.assert_allclose(at["gain"], K0, rtol=1e-15)
    assert f"recommended at the given gain: r = {at['recommended']['r']:.4g}" in out
    assert f"recommended at the witness: r = {data['recommended']['r']:.4g}" in out
    assert main(["report", str(js), "-o", str(md)]) == 0
    md_tables = {t[0][1]: t for t in markdown_tables(md.read_text()) if len(t[0]) > 1}
    for doc_table in (parse_html(html.read_text()).tables["at-gain-vs-witness"], None):
        if doc_table is None:  # the Markdown re-rendered from the JSON
            rows = md_tables["at your gain K_0"][1:]
        else:
            rows = [[c["text"] for c in row] for row in doc_table["rows"]]
        shown = {row[0]: (row[1], row[2]) for row in rows}
        for label, mine, theirs in (
            ("recommended ZO radius r", "recommended.r", "recommended.r"),
            ("recommended inner step eta", "recommended.eta", "recommended.eta"),
            ("smallest small-gain radius", "lemma1.small_gain_radius", "lemma1.small_gain_radius"),
            ("Lemma 4: exact ||grad L||_F", "lemma4.exact", "lemma4.exact"),
        ):
            assert same_number(shown[label][0], lookup(at, mine)), label
            assert same_number(shown[label][1], lookup(data, theirs)), label
            assert shown[label][0] != shown[label][1], label
    per = parse_html(html.read_text()).tables["at-gain-systems"]
    for cell, e in zip(column(per, "small-gain"), at["systems"], strict=True):
        assert same_number(cell, e["lemma1"]["small_gain_radius"])


def test_report_errors(tmp_path, run_dir, capsys):
    assert main(["report", str(tmp_path / "missing")]) == 66
    assert main(["report", str(run_dir), "-o", str(tmp_path / "r.pdf")]) == 64
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 66  # no history.jsonl
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something-else"}')
    assert main(["report", str(bad)]) == 65
    bad.write_text("{not json")
    assert main(["report", str(bad)]) == 65
    err = capsys.readouterr().err
    assert "history.jsonl" in err and "not 'lqr-meta/check'" in err and "not valid JSON" in err
