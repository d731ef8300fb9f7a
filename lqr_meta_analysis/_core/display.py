"""Jupyter display of the toolkit's results (``_repr_html_``), rendered by whichever layer registers.

The results live in the lower layers (systems, certify, learning); their HTML comes from the
report layer (:mod:`lqr_meta_analysis.report._notebook`), which registers one renderer per
result class into :func:`notebook_html` (a :func:`functools.singledispatch` function) when it
is imported. Nothing here imports the report layer: the package's top-level ``__init__`` adds a
*loader* (:func:`add_loader`) that imports it the first time an object is displayed, so
``import lqr_meta_analysis`` loads neither jinja2 nor matplotlib and the arrows of the imports
point down.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

__all__ = ["NotebookDisplay", "add_loader", "notebook_html"]

_LOADERS: list[Callable[[], object]] = []


@functools.singledispatch
def notebook_html(obj: Any) -> str | None:
    """The HTML a notebook shows for ``obj``; None when no renderer is registered for its class.

    Renderers are added with ``notebook_html.register(cls)``.
    """
    return None


def add_loader(load: Callable[[], object]) -> None:
    """Call ``load()`` (once) before the first lookup that finds no renderer: it imports the
    module that registers the renderers."""
    _LOADERS.append(load)


def _render(obj: Any) -> str | None:
    html = notebook_html(obj)
    while html is None and _LOADERS:
        _LOADERS.pop(0)()
        html = notebook_html(obj)
    return html


class NotebookDisplay:
    """Mixin: ``_repr_html_`` renders ``self`` with the renderer registered for its class."""

    __slots__ = ()

    def _repr_html_(self) -> str | None:
        return _render(self)
