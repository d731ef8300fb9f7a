"""Jupyter display of the toolkit's results (``_repr_html_``), rendered by the report layer.

The results live in the lower layers (systems, certify, learner); their HTML comes from the
same content model and templates as the reports (:mod:`lqr_meta_analysis.report._notebook`),
so a notebook shows the numbers the reports and the JSON show. The report layer (jinja2, and
matplotlib for figures) is imported when an object is first displayed, never at
``import lqr_meta_analysis``.
"""

from __future__ import annotations

__all__ = ["NotebookDisplay"]


class NotebookDisplay:
    """Mixin: ``_repr_html_`` renders ``self`` with
    :func:`lqr_meta_analysis.report._notebook.notebook_html`."""

    __slots__ = ()

    def _repr_html_(self) -> str:
        from .report._notebook import notebook_html

        return notebook_html(self)
