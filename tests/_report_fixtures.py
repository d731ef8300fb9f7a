"""Shared helpers of tests/test_report.py and tests/test_cli_report.py.

Real inputs, not mock-ups: check results come from the real checker
(:func:`lqr_meta_analysis.certify.check_meta_learnability`, quick mode) on sets whose verdict
is known (the paper's scalar example is refuted by the slab LP; a two-state set has a common
stabilizer; restricting the methods to necessary conditions leaves it inconclusive); the audit from
the real ``lqr-meta audit`` body; runs from the real trainer. The parsers below read the HTML
with :mod:`html.parser` and the Markdown tables line by line, so the tests compare what a reader
sees with the JSON values.
"""

from __future__ import annotations

import base64
import math
from html.parser import HTMLParser
from typing import Any

import numpy as np

from lqr_meta_analysis import LQRSystem, SystemSet
from lqr_meta_analysis.report._format import RELATIVE_PRECISION

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def two_state_set() -> SystemSet:
    """(d, k) = (2, 1): three open-loop unstable systems with a common stabilizer (k*d = 2)."""
    return SystemSet(
        [
            LQRSystem([[1.1, 0.3], [0.0, 0.8]], [[0.0], [1.0]], name="P1"),
            LQRSystem([[0.9, 0.5], [-0.2, 1.05]], [[0.2], [1.0]], name="P2"),
            LQRSystem([[1.0, 0.2], [0.1, 0.7]], [[0.1], [0.8]], name="P3"),
        ],
        name="two-state",
    )


def check_dict(systems: SystemSet, *, spec: str, methods: tuple[str, ...] | None = None) -> dict[str, Any]:
    """A real ``lqr-meta/check`` dict (quick mode, seed 0) with inputs/provenance as the CLI writes them."""
    from lqr_meta_analysis.certify.meta_learnability import check_meta_learnability
    from lqr_meta_analysis.provenance import collect, sha256_systems

    res = check_meta_learnability(systems, quick=True, rng=0, methods=methods)
    cmd = f"lqr-meta check {spec} --quick" + (f" --methods {','.join(methods)}" if methods else "")
    inputs = {
        "systems": spec,
        "systems_kind": "example",
        "sha256": sha256_systems(systems),
        "sha256_canonical": sha256_systems(systems),
        "seed": 0,
        "quick": True,
    }
    return res.to_dict(inputs=inputs, provenance=collect(command=cmd))


class ReportHTML(HTMLParser):
    """Collects the verdict line, every table (cells with attributes), figures and links."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.first_body_tag: tuple[str, dict[str, str]] | None = None
        self.in_body = False
        self.verdict_text = ""
        self.title = ""
        self.tables: dict[str, dict[str, Any]] = {}
        self.table_list: list[dict[str, Any]] = []
        self.figures: dict[str, list[str]] = {}
        self.tags: list[str] = []
        self.urls: list[str] = []
        self._stack: list[str] = []
        self._table: dict[str, Any] | None = None
        self._cell: dict[str, Any] | None = None
        self._figure: str | None = None
        self._in_verdict = False
        self._in_title = False
        self._row: list[dict[str, Any]] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        self.tags.append(tag)
        for key in ("src", "href"):
            if key in a:
                self.urls.append(a[key])
        if tag == "body":
            self.in_body = True
            return
        if self.in_body and self.first_body_tag is None:
            self.first_body_tag = (tag, a)
        if tag == "title":
            self._in_title = True
        if a.get("id") == "verdict":
            self._in_verdict = True
        if tag == "table":
            self._table = {"id": a.get("id", "").removeprefix("tab-"), "headers": [], "rows": []}
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = {"tag": tag, "attrs": a, "text": ""}
        elif tag == "figure":
            self._figure = a.get("id", "").removeprefix("fig-")
            self.figures[self._figure] = []
        elif tag == "img" and self._figure is not None:
            self.figures[self._figure].append(a.get("src", ""))

    def handle_endtag(self, tag: str) -> None:
        if tag == "title":
            self._in_title = False
        if tag == "p":
            self._in_verdict = False
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._cell["text"] = " ".join(self._cell["text"].split())
            self._row.append(self._cell)
            self._cell = None
        elif tag == "tr" and self._row is not None and self._table is not None:
            if all(c["tag"] == "th" for c in self._row):
                self._table["headers"] = [c["text"] for c in self._row]
            else:
                self._table["rows"].append(self._row)
            self._row = None
        elif tag == "table" and self._table is not None:
            self.tables[self._table["id"]] = self._table
            self.table_list.append(self._table)
            self._table = None
        elif tag == "figure":
            self._figure = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell["text"] += data
        if self._in_verdict:
            self.verdict_text += data
        if self._in_title:
            self.title += data


def parse_html(text: str) -> ReportHTML:
    p = ReportHTML()
    p.feed(text)
    p.close()
    return p


def column(table: dict[str, Any], header: str) -> list[str]:
    j = table["headers"].index(header)
    return [row[j]["text"] for row in table["rows"]]


def decode_png(src: str) -> bytes:
    prefix = "data:image/png;base64,"
    assert src.startswith(prefix), src[:40]
    data = base64.b64decode(src[len(prefix) :], validate=True)
    assert data[:8] == PNG_SIGNATURE
    return data


def png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from the IHDR chunk."""
    assert data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def lookup(data: Any, path: str) -> Any:
    cur = data
    for part in path.split("."):
        cur = cur[int(part)] if isinstance(cur, list) else cur[part]
    return cur


def same_number(shown: str, value: Any) -> bool:
    """``shown`` (a cell's text) equals ``value`` at the reports' precision (6 significant digits)."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return shown == "n/a"
    if isinstance(value, bool):
        return shown == ("yes" if value else "no")
    if isinstance(value, int):
        return shown == str(value)
    x = float(shown)
    return math.isclose(x, float(value), rel_tol=RELATIVE_PRECISION * (1 + 1e-9), abs_tol=0.0) or (
        x == value == 0
    )


def markdown_tables(md: str) -> list[list[list[str]]]:
    """Every pipe table of a Markdown text as rows of cell texts (header row first), as a
    CommonMark + GFM-tables parser (markdown-it-py) reads them: escapes resolved, code spans
    and emphasis reduced to their text."""
    from markdown_it import MarkdownIt

    p = parse_html("<body>" + MarkdownIt("commonmark").enable("table").render(md) + "</body>")
    return [html_table_texts(t) for t in p.table_list]


def html_table_texts(t: dict[str, Any]) -> list[list[str]]:
    return [t["headers"], *[[c["text"] for c in row] for row in t["rows"]]]


def finite(x: Any) -> bool:
    return x is not None and isinstance(x, (int, float)) and np.isfinite(x)
