r"""One escaping function per output format, for text a user chose (system and set names,
file names, messages quoting them).

A name such as ``<script>alert(1)</script>``, ``a|b`` or one with a newline is valid data; it
must show as itself in every output and never become markup, break a table or end a line:

- :func:`html_text`: HTML element text and attribute values (``& < > " '``).
- :func:`markdown_text`: Markdown (CommonMark / GFM) inline text, also inside a table cell:
  every character with a Markdown meaning is backslash-escaped, line breaks become spaces.
- :func:`markdown_code`: a whole Markdown code span holding any text (backtick fence longer
  than any backtick run inside, ``|`` escaped in table cells).
- :func:`terminal_text`: a terminal line: control and bidirectional-override characters shown
  as escapes (no line breaks, no ANSI sequences), optionally shortened with an ellipsis.
- :func:`figure_text`: a matplotlib label (``$`` would start mathtext).

Pure functions of a string; no imports beyond the standard library.

Examples
--------
>>> print(markdown_text("a|b *c* <d>"))
a\|b \*c\* \<d\>
>>> print(markdown_code("x`y"), markdown_code("`x"))
``x`y`` `` `x ``
>>> print(terminal_text("two\nlines\x1b[31m"))
two\nlines\x1b[31m
>>> print(terminal_text("a-very-long-name", width=8))
a-very-…
"""

from __future__ import annotations

import html
import re
import unicodedata

__all__ = [
    "html_text",
    "markdown_text",
    "markdown_code",
    "markdown_fence",
    "terminal_text",
    "terminal_table",
    "display_width",
    "figure_text",
    "TERMINAL_NAME_WIDTH",
]

# Characters with a meaning inside CommonMark / GFM inline text or tables, plus "$" (math in
# MyST, Jupyter and many Markdown viewers). CommonMark allows a backslash before any ASCII
# punctuation. A list or heading marker only has a meaning at the start of a line.
_MD_SPECIAL = re.compile(r"([\\`*_{}\[\]()<>#!|~&$])")
_MD_LINE_START = re.compile(r"^(\s*)([-+=]|\d+(?=[.)]))")
_LINE_BREAKS = re.compile(r"[\r\n\u2028\u2029\v\f\x85]+")


def _one_line(s: str) -> str:
    return _LINE_BREAKS.sub(" ", s)


def _without_controls(s: str) -> str:
    """Drop C0/C1 control characters but whitespace (tab, line feed, carriage return)."""
    return "".join(c for c in s if unicodedata.category(c) != "Cc" or c in "\t\n\r")


def html_text(s: object) -> str:
    """``s`` as HTML text or a quoted attribute value (``&``, ``<``, ``>``, ``"``, ``'`` escaped)."""
    return html.escape(_without_controls(str(s)), quote=True)


def markdown_text(s: object) -> str:
    """``s`` as literal Markdown inline text on one line (safe inside a GFM table cell)."""
    t = _MD_SPECIAL.sub(r"\\\1", _without_controls(_one_line(str(s))).replace("\t", " "))
    m = _MD_LINE_START.match(t)
    if m and m.group(2)[0].isdigit():  # "1." or "1)" would start an ordered list
        end = m.end()
        return t[:end] + "\\" + t[end:]
    return _MD_LINE_START.sub(r"\1\\\2", t, count=1)


def markdown_code(s: object, *, in_table: bool = False) -> str:
    """``s`` as one complete Markdown code span (delimiters included), on one line.

    The fence is one backtick longer than the longest run of backticks in ``s``, padded with a
    space where ``s`` starts or ends with a backtick (CommonMark). In a GFM table cell a ``|``
    must be escaped even inside code (``in_table=True``).
    """
    body = _without_controls(_one_line(str(s)))
    if in_table:
        body = body.replace("|", "\\|")
    longest = max((len(m) for m in re.findall(r"`+", body)), default=0)
    fence = "`" * (longest + 1)
    pad = " " if body.startswith("`") or body.endswith("`") else ""
    return f"{fence}{pad}{body}{pad}{fence}"


def markdown_fence(s: object) -> str:
    """A fence (three or more backticks) longer than any backtick run at a line start of ``s``."""
    runs = re.findall(r"^\s*(`{3,})", str(s), flags=re.MULTILINE)
    return "`" * max(3, *(len(r) + 1 for r in runs)) if runs else "```"


def terminal_text(s: object, *, width: int | None = None) -> str:
    """``s`` on one terminal line: control, format and separator characters escaped
    (``\\n``, ``\\x1b``, ``\\u202e``), shortened to ``width`` characters with ``…`` if given.

    Applying it twice gives the same text as once."""
    out = []
    for c in str(s):
        if unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp"):
            r = repr(c)[1:-1]
            out.append(r if r.startswith("\\") else f"\\u{ord(c):04x}")
        else:
            out.append(c)
    t = "".join(out)
    if width is not None and len(t) > width:
        t = t[: max(width - 1, 0)] + "…"
    return t


def display_width(s: str) -> int:
    """Terminal columns of ``s`` (East Asian wide and full-width characters take two)."""
    return sum(2 if unicodedata.east_asian_width(c) in "WF" else 1 for c in s)


def terminal_table(header: list[str], rows: list[list[str]], *, left: int = 1) -> list[str]:
    """Rows of a terminal table, each cell escaped with :func:`terminal_text`; the first ``left``
    columns are left-aligned, the others right-aligned; user text longer than
    :data:`TERMINAL_NAME_WIDTH` in the first column ends with ``…``."""
    cells = [
        [terminal_text(c, width=TERMINAL_NAME_WIDTH if j == 0 else None) for j, c in enumerate(r)]
        for r in [header, *rows]
    ]
    widths = [max(display_width(r[j]) for r in cells) for j in range(len(header))]

    def pad(c: str, w: int, j: int) -> str:
        fill = " " * (w - display_width(c))
        return c + fill if j < left else fill + c

    return [
        "  " + "  ".join(pad(c, w, j) for j, (c, w) in enumerate(zip(r, widths, strict=True))) for r in cells
    ]


#: Longest system name a terminal table shows in full.
TERMINAL_NAME_WIDTH = 40


def figure_text(s: object, *, width: int | None = None) -> str:
    """``s`` as a matplotlib text label: one line, ``$`` escaped (no mathtext), shortened to
    ``width`` characters with ``…`` if given."""
    t = _without_controls(_one_line(str(s)))
    if width is not None and len(t) > width:
        t = t[: max(width - 1, 0)] + "…"
    return t.replace("$", r"\$")
