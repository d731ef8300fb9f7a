"""The content of a report, independent of its format (HTML or Markdown).

A report is a :class:`Document` of :class:`Section` s holding paragraphs, :class:`Table` s and
:class:`Figure` s. The per-kind builders (``_check``, ``_audit``, ``_run``) fill it from the
JSON-like result dict; the templates only lay it out. Every numeric :class:`Cell` keeps the
``path`` of the value it shows in the source dict (e.g. ``"systems.0.rho_at_witness"``), written
into the HTML as ``data-path`` so that anyone (and the tests) can re-check a number against the
JSON.

Text of a block (paragraphs, bullets, notes, figure captions, the headline and summary) is a
small markup: `code` spans and **bold**, written by the builders. Anything a user chose (system
and set names, file names, messages from the result) enters that markup only through
:func:`user`, which fences it with two private-use characters; each renderer escapes the fenced
text for its format (``lqr_meta_analysis._core.escape``) and never reads markup inside it. Table
cells, headers, captions and titles are plain text: :func:`text` drops the fences.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "Bullets",
    "Cell",
    "Code",
    "Document",
    "Figure",
    "Paragraph",
    "Section",
    "Table",
    "lookup",
    "num",
    "plain",
    "split_user",
    "text",
    "user",
]

#: Fences of user text inside block markup (Unicode private-use characters).
USER_OPEN, USER_CLOSE = "\ue000", "\ue001"


def user(value: Any) -> str:
    """``value`` as user text inside block markup (escaped by every renderer, never markup)."""
    return USER_OPEN + plain(value) + USER_CLOSE


def plain(value: Any) -> str:
    """``value`` as a string without user-text fences (for plain-text fields)."""
    return str(value).replace(USER_OPEN, "").replace(USER_CLOSE, "")


def split_user(s: str) -> list[tuple[bool, str]]:
    """``s`` as ``(is_user_text, piece)`` pairs, in order."""
    out: list[tuple[bool, str]] = []
    rest = s
    while USER_OPEN in rest:
        before, _, after = rest.partition(USER_OPEN)
        inside, _, rest = after.partition(USER_CLOSE)
        if before:
            out.append((False, before))
        out.append((True, inside))
    if rest:
        out.append((False, rest))
    return out


@dataclass(frozen=True)
class Cell:
    """One table cell: a number (formatted by the report's one filter) or text.

    ``kind`` is ``"num"`` (formatted with :func:`~._format.fmt_num`), ``"text"`` or ``"code"``.
    ``path`` is where the value lives in the source dict (``None`` for derived or label cells).
    ``derived`` describes how a number was computed from others (e.g. ``"paper / real"``).
    """

    value: Any
    kind: str = "num"
    path: str | None = None
    derived: str | None = None
    emphasis: str | None = None  # "good" / "bad": shown in bold with a word, not colour alone


def num(
    value: Any, path: str | None = None, *, derived: str | None = None, emphasis: str | None = None
) -> Cell:
    return Cell(value, "num", path, derived, emphasis)


def text(value: Any, *, code: bool = False, emphasis: str | None = None) -> Cell:
    return Cell("" if value is None else plain(value), "code" if code else "text", None, None, emphasis)


@dataclass(frozen=True)
class Table:
    """A table with an ``id`` (HTML id ``tab-<id>``), a caption, headers and rows of cells."""

    id: str
    caption: str
    headers: Sequence[str]
    rows: Sequence[Sequence[Cell]]
    note: str | None = None


@dataclass(frozen=True)
class Figure:
    """A PNG figure (``png`` bytes) with an ``id`` (file name / HTML id ``fig-<id>``)."""

    id: str
    title: str
    caption: str
    png: bytes


@dataclass
class Section:
    id: str
    title: str
    blocks: list[Any] = field(default_factory=list)  # Paragraph | Table | Figure | Code | Bullets

    def para(self, s: str) -> Section:
        self.blocks.append(Paragraph(s))
        return self

    def add(self, *blocks: Any) -> Section:
        self.blocks.extend(b for b in blocks if b is not None)
        return self


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Code:
    text: str


@dataclass(frozen=True)
class Bullets:
    items: Sequence[str]


@dataclass
class Document:
    """A whole report. ``headline`` is its first line (the verdict, for a check)."""

    kind: str
    title: str
    headline: str
    status: str  # certified / refuted / inconclusive / audit / run: the banner's class
    summary: str
    sections: list[Section] = field(default_factory=list)

    @property
    def figures(self) -> list[Figure]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, Figure)]

    @property
    def tables(self) -> list[Table]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, Table)]


def lookup(data: Any, path: str) -> Any:
    """The value at a dotted ``path`` (``"systems.0.lemma1.paper_radius"``) of nested dicts/lists."""
    cur = data
    for part in path.split("."):
        if isinstance(cur, Mapping):
            cur = cur[part]
        elif isinstance(cur, Sequence) and not isinstance(cur, str):
            cur = cur[int(part)]
        else:
            raise KeyError(path)
    return cur
