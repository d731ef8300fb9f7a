"""Lay a :class:`~._model.Document` out as self-contained HTML or as Markdown (Jinja2), atomically.

HTML: one file, figures embedded as ``data:image/png;base64`` URIs, CSS inline (with print
rules), no JavaScript, no network. Markdown: the same content; figures written as PNG files in
``<stem>_files/`` beside the report (or ``assets_dir``) and linked relatively.
"""

from __future__ import annotations

import base64
import html
import os
import re
from pathlib import Path
from typing import Any

import jinja2

from .._core.atomic import atomic_open, write_text
from .._core.escape import html_text, markdown_code, markdown_fence, markdown_text
from ._format import fmt_num
from ._model import Bullets, Cell, Code, Document, Figure, Paragraph, Section, Table, plain, split_user

__all__ = ["render_document", "output_format", "to_html", "to_markdown", "to_notebook_html"]

_TEMPLATES = Path(__file__).with_name("templates")


def output_format(path: str | os.PathLike[str], fmt: str | None = None) -> str:
    """``"html"`` or ``"md"`` from ``fmt`` or the suffix of ``path`` (.html/.htm/.md/.markdown)."""
    if fmt is not None:
        fmt = fmt.lower().lstrip(".")
        if fmt in ("html", "md"):
            return fmt
        raise ValueError(f"report format must be 'html' or 'md', got {fmt!r}")
    suffix = Path(path).suffix.lower()
    if suffix in (".html", ".htm"):
        return "html"
    if suffix in (".md", ".markdown"):
        return "md"
    raise ValueError(f"report file {str(path)!r}: unknown suffix {suffix!r}; expected .html or .md")


def _inline_html(s: str) -> str:
    """Block markup as HTML: ``code`` spans and **bold**; user text escaped, never markup."""
    users: list[str] = []
    marked = []
    for is_user, piece in split_user(str(s)):
        if is_user:  # a placeholder the markup rules below cannot touch
            marked.append(f"\ue002{len(users)}\ue003")
            users.append(piece)
        else:
            marked.append(piece)
    out = html.escape("".join(marked), quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    out = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)
    return re.sub("\ue002(\\d+)\ue003", lambda m: html_text(users[int(m.group(1))]), out)


def _inline_md(s: str, *, in_table: bool = False) -> str:
    """Block markup as Markdown: the builders' markup kept, user text escaped.

    User text outside a code span is backslash-escaped; a code span holding user text is
    re-fenced as a whole (:func:`~lqr_meta_analysis._core.escape.markdown_code`).
    """
    out: list[str] = []
    code: list[str] | None = None  # the pieces of an open code span
    for is_user, piece in split_user(str(s)):
        if is_user:
            if code is not None:
                code.append(piece)
            else:
                out.append(markdown_text(piece))
            continue
        for j, part in enumerate(piece.split("`")):
            if j:
                if code is None:
                    code = []
                else:
                    out.append(markdown_code("".join(code), in_table=in_table))
                    code = None
            if part:
                (code if code is not None else out).append(part)
    if code is not None:  # an unclosed backtick: show it literally
        out.append("\\`" + markdown_text("".join(code)))
    return "".join(out)


def _cell_text(c: Cell) -> str:
    return fmt_num(c.value) if c.kind == "num" else str(c.value)


def _block_kind(b: Any) -> str:
    for cls, name in (
        (Table, "table"),
        (Figure, "figure"),
        (Paragraph, "paragraph"),
        (Code, "code"),
        (Bullets, "bullets"),
    ):
        if isinstance(b, cls):
            return name
    raise TypeError(f"unknown report block {type(b).__name__}")


def _environment(autoescape: bool) -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(_TEMPLATES)),
        autoescape=autoescape,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["num"] = fmt_num  # the one number format, used by every template
    env.filters["cell"] = _cell_text
    env.filters["inline"] = lambda s: jinja2.utils.markupsafe.Markup(_inline_html(str(s)))
    env.filters["plain"] = plain
    env.filters["md"] = _inline_md
    env.filters["mdtext"] = lambda s: markdown_text(plain(s))
    env.filters["mdcode"] = lambda s: markdown_code(plain(s), in_table=True)
    env.filters["fence"] = markdown_fence
    env.filters["b64"] = lambda b: base64.b64encode(b).decode("ascii")
    env.globals["kind"] = _block_kind
    return env


def to_html(doc: Document) -> str:
    """The whole report as one HTML string."""
    return _environment(True).get_template("report.html.j2").render(doc=doc, figures=doc.figures)


def to_notebook_html(
    doc: Document,
    *,
    sections: tuple[str, ...] | None = None,
    figures: tuple[str, ...] = (),
    more: str = "",
) -> str:
    """An HTML fragment for a Jupyter output cell: the headline, the summary, the tables of the
    sections whose ids are in ``sections`` (all if ``None``) and the figures whose ids are in
    ``figures``, then the line ``more``.

    Same blocks and filters as :func:`to_html`; the style is scoped to the fragment."""
    def keep(b: object) -> bool:
        return isinstance(b, Table) or (isinstance(b, Figure) and b.id in figures)

    shown = [
        Section(s.id, s.title, [b for b in s.blocks if keep(b)])
        for s in doc.sections
        if sections is None or s.id in sections
    ]
    return _environment(True).get_template("notebook.html.j2").render(doc=doc, sections=shown, more=more)


def to_markdown(doc: Document, assets_rel: str) -> str:
    """The report as Markdown, linking figure ``<id>.png`` under the relative folder ``assets_rel``."""
    return _environment(False).get_template("report.md.j2").render(doc=doc, assets=assets_rel)


def render_document(
    doc: Document,
    path: str | os.PathLike[str],
    *,
    fmt: str | None = None,
    assets_dir: str | os.PathLike[str] | None = None,
) -> Path:
    """Write ``doc`` to ``path`` (HTML or Markdown by suffix); return the path written.

    For Markdown, figures go to ``assets_dir`` (default ``<stem>_files`` beside ``path``), each
    written atomically, then the Markdown itself.
    """
    path = Path(path)
    kind = output_format(path, fmt)
    if kind == "html":
        write_text(path, to_html(doc))
        return path
    assets = Path(assets_dir) if assets_dir is not None else path.with_name(f"{path.stem}_files")
    for fig in doc.figures:
        with atomic_open(assets / f"{fig.id}.png", "wb") as fh:
            fh.write(fig.png)
    try:
        rel = os.path.relpath(assets, path.parent)
    except ValueError:  # different drive (Windows)
        rel = str(assets)
    write_text(path, to_markdown(doc, Path(rel).as_posix()))
    return path
