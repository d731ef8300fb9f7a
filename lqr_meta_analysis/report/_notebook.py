"""Notebook display (``_repr_html_``) of a check result, an audit, a training result and a
system set: the report's headline and main tables (and, for training, the learning curve),
built by the same builders from the same JSON dict as the reports.

======================  =====================================================================
object                  shown
======================  =====================================================================
``CheckResult``         verdict, summary; verdict and per-system tables, then the Lemma 1 and
                        step-size tables (certified) or the evidence (refuted, inconclusive)
``PolicyAudit``         headline; summary and per-system audit tables
``TrainResult``         headline; run summary tables and the learning curve (average cost ratio)
``SystemSet``           the table ``lqr-meta show`` prints
======================  =====================================================================
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .._core import display
from ..certify.audit import PolicyAudit
from ..certify.meta_learnability import CheckResult
from ..learning.trainer import TrainResult
from ..systems import SystemSet
from ._model import Document
from ._render import to_notebook_html

__all__ = ["notebook_html", "document_of"]

#: Sections whose tables a check result shows: with a witness its radii and step sizes,
#: without one the evidence (methods tried, the refutation certificate).
_CHECK_SECTIONS = {
    True: ("verdict", "witness", "lemma1", "recommended"),
    False: ("verdict", "witness", "evidence"),
}


def _check(result: Any) -> tuple[Document, dict[str, Any]]:
    from ._meta_learnability import build_check_document

    doc = build_check_document(result.to_dict(provenance=False), systems=result.systems)
    return doc, {
        "sections": _CHECK_SECTIONS[result.witness_gain is not None],
        "more": "Everything (evidence, Lemmas 3/4, figures): `render_check(result.to_dict(), 'check.html')` "
        "from `lqr_meta_analysis.report`, or `lqr-meta check --report`.",
    }


def _audit(audit: Any) -> tuple[Document, dict[str, Any]]:
    from ._audit import build_audit_document

    return build_audit_document(audit.to_document(provenance=False)), {"sections": ("summary", "per-system")}


def _train(result: Any) -> tuple[Document, dict[str, Any]]:
    """The run report of a :class:`TrainResult` in memory: the same :class:`RunContents` a run
    folder is read into, with the summary entries ``run_summary`` writes from the result."""
    from ..learning.run_folder import RunContents
    from ..learning.trainer import _outcome_summary
    from ._run import build_run_document, run_data

    run = RunContents(
        path=None,
        config=None,
        history=tuple(result.history),
        checkpoint=None,
        final_gain=np.asarray(result.K),
        summary=_outcome_summary(result),
    )
    doc = build_run_document(run_data(run))
    return doc, {"sections": ("summary", "curves"), "figures": ("cost-ratio",)}


def _systems(S: Any) -> tuple[Document, dict[str, Any]]:
    from ._systems import build_systems_document

    return build_systems_document(S), {}


_BUILDERS: dict[type, Callable[[Any], tuple[Document, dict[str, Any]]]] = {
    CheckResult: _check,
    PolicyAudit: _audit,
    TrainResult: _train,
    SystemSet: _systems,
}


def document_of(obj: Any) -> tuple[Document, dict[str, Any]]:
    """The report :class:`Document` of ``obj`` and the options of its notebook view."""
    for cls, build in _BUILDERS.items():
        if isinstance(obj, cls):
            return build(obj)
    raise TypeError(f"no notebook display for {type(obj).__name__}")


def notebook_html(obj: Any) -> str:
    """The HTML a notebook shows for ``obj`` (a fragment with a scoped style)."""
    doc, options = document_of(obj)
    return to_notebook_html(doc, **options)


for _cls in _BUILDERS:  # the renderers of NotebookDisplay._repr_html_ (lqr_meta_analysis._core.display)
    display.notebook_html.register(_cls)(notebook_html)
