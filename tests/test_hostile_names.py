"""Names a user gives (systems, sets) are data in every output format, never markup.

Each format is read back the way its reader would: the Markdown report by a CommonMark + GFM
tables parser (markdown-it-py), the HTML report and the notebook fragments by an HTML parser,
the terminal output line by line. A hostile name must come back as its own text (line breaks
read as spaces), no ``<script>`` element may appear, and every table row keeps its columns.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from _report_fixtures import markdown_tables, parse_html

import lqr_meta_analysis as lm
from lqr_meta_analysis._core import escape as _escape
from lqr_meta_analysis.certify import audit_policy, check_meta_learnability
from lqr_meta_analysis.report import render_audit, render_check

LONG = "é中文-" + "L" * 120
HOSTILE = [
    "<script>alert(1)</script>",
    "a|b",
    "`tick` ``two``",
    "line1\nline2",
    "*_[x](y)_* **b** # h",
    "$x$ \\ & &amp; <!-- c -->",
    "1. not a list",
    LONG,
]
SET_NAME = "<b>set|name</b>`x`\n*y*"


def _shown(name: str) -> str:
    """How a name reads in a document: whitespace runs (line breaks) as one space."""
    return " ".join(name.split())


@pytest.fixture(scope="module")
def hostile_set() -> lm.SystemSet:
    systems = [lm.LQRSystem([[0.5 + 0.05 * i]], [[1.0]], name=n) for i, n in enumerate(HOSTILE)]
    return lm.SystemSet(systems, name=SET_NAME)


@pytest.fixture(scope="module")
def check(hostile_set: lm.SystemSet):
    return check_meta_learnability(hostile_set, quick=True, rng=0, methods=("slab_lp",))


@pytest.fixture(scope="module")
def check_json(check) -> dict:
    return check.to_dict(provenance=False)


def _first_column(table: list[list[str]]) -> list[str]:
    return [row[0] for row in table[1:]]


def test_markdown_report(tmp_path: Path, check_json: dict, hostile_set: lm.SystemSet) -> None:
    from markdown_it import MarkdownIt

    out = render_check(check_json, tmp_path / "check.md", systems=hostile_set)
    md = out.read_text(encoding="utf-8")
    rendered = parse_html("<body>" + MarkdownIt("commonmark").enable("table").render(md) + "</body>")
    assert "script" not in rendered.tags and "b" not in rendered.tags
    tables = markdown_tables(md)
    assert all(len(row) == len(t[0]) for t in tables for row in t)  # no '|' split a cell
    per_system = [t for t in tables if t[0][:2] == ["system", "weight p_i"]][0]
    assert _first_column(per_system) == [_shown(n) for n in HOSTILE]
    assert md.splitlines()[0].startswith("**CERTIFIED")


def test_html_report_and_notebook(tmp_path: Path, check, check_json: dict, hostile_set) -> None:
    html = render_check(check_json, tmp_path / "check.html", systems=hostile_set).read_text(encoding="utf-8")
    for text in (html, check._repr_html_(), hostile_set._repr_html_()):
        doc = parse_html(text if text.startswith("<!DOCTYPE") else f"<body>{text}</body>")
        assert "script" not in doc.tags and "b" not in doc.tags
        rows = doc.tables["systems"]["rows"]
        assert [r[0]["text"] for r in rows] == [_shown(n) for n in HOSTILE]
    assert "<title>" in html and "<script>" not in html


def test_audit_reports(tmp_path: Path, hostile_set: lm.SystemSet) -> None:
    from markdown_it import MarkdownIt

    audit = audit_policy(hostile_set, [[0.6]], eta=1e-5, lower_bounds=False)
    data = {"format": "lqr-meta/audit", "version": 1, "inputs": {"systems": SET_NAME}, **audit.to_dict()}
    data["failing_systems"] = list(HOSTILE[:2])
    md = render_audit(data, tmp_path / "a.md").read_text(encoding="utf-8")
    html = render_audit(data, tmp_path / "a.html").read_text(encoding="utf-8")
    assert "<script>" not in html and "<script>" not in audit._repr_html_()
    rendered = parse_html("<body>" + MarkdownIt("commonmark").enable("table").render(md) + "</body>")
    assert "script" not in rendered.tags and "b" not in rendered.tags
    tables = markdown_tables(md)
    assert all(len(row) == len(t[0]) for t in tables for row in t)
    assert _first_column(tables[[t[0][0] for t in tables].index("system")]) == [_shown(n) for n in HOSTILE]


def _cli(*args: str) -> str:
    code = "import sys; from lqr_meta_analysis.cli import main; sys.exit(main())"
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_terminal_tables(tmp_path: Path, hostile_set: lm.SystemSet) -> None:
    path = tmp_path / "hostile.json"
    lm.save_systems(hostile_set, path)
    shown = _cli("show", str(path))
    check = _cli("check", str(path), "--quick", "--methods", "slab_lp")
    for out in (shown, check):
        assert "\x1b" not in out and "line1\\nline2" in out
        assert _escape.terminal_text(LONG, width=_escape.TERMINAL_NAME_WIDTH) in out
        assert LONG not in out
    lines = shown.splitlines()
    assert len(lines) == 2 + len(HOSTILE)  # title, header, one line per system
    widths = {_escape.display_width(line) for line in lines[1:]}
    assert len(widths) == 1, widths  # columns stay aligned, also with wide characters
    assert json.loads(_cli("show", str(path), "--json"))["systems"][3]["name"] == "line1\nline2"


@pytest.mark.parametrize("name", HOSTILE)
def test_escapers_round_trip_through_their_readers(name: str) -> None:
    """Each escaper's output, read by its format's reader, is the name again."""
    import html

    from markdown_it import MarkdownIt

    md = MarkdownIt("commonmark").enable("table")
    assert html.unescape(_escape.html_text(name)) == name
    para = md.render(_escape.markdown_text(name))
    assert html.unescape(para.removeprefix("<p>").removesuffix("</p>\n")) == _shown(name).replace("\n", " ")
    code = md.render(_escape.markdown_code(name))
    inner = code.removeprefix("<p><code>").removesuffix("</code></p>\n")
    assert html.unescape(inner) == name.replace("\n", " ")
    cell = md.render(f"| h |\n| --- |\n| {_escape.markdown_code(name, in_table=True)} |\n")
    assert html.unescape(cell.split("<code>")[1].split("</code>")[0]) == name.replace("\n", " ")
    assert "\n" not in _escape.terminal_text(name)
