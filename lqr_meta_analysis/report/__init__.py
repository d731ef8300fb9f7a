"""Reports people would rather look at than read: check, audit and training-run reports.

Each report is rendered FROM the JSON dict the toolkit writes (``lqr-meta check --json``,
``lqr-meta audit --json``, a training run's directory), through one Jinja2 template per format
and one number filter (:func:`~lqr_meta_analysis.report._format.fmt_num`, six significant
digits), so the report and the JSON never disagree. HTML is self-contained (figures embedded as
base64 PNG, inline CSS with print rules, no JavaScript, no network); Markdown carries the same
content with the figures written beside it in ``<stem>_files/``. Every file is written atomically.

Importing this subpackage imports matplotlib (Agg canvas, no pyplot) and jinja2; the core
package does not import it.

Examples
--------
>>> from lqr_meta_analysis.report import render_check           # doctest: +SKIP
>>> render_check(json.load(open("check.json")), "check.html")   # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ._format import RELATIVE_PRECISION, SIGNIFICANT_DIGITS, fmt_num
from ._render import output_format, render_document

__all__ = [
    "render_check",
    "render_audit",
    "render_run",
    "systems_from_inputs",
    "fmt_num",
    "SIGNIFICANT_DIGITS",
    "RELATIVE_PRECISION",
]


def systems_from_inputs(result: Mapping[str, Any]) -> Any:
    """Reload the systems a result was computed on, if it can be done *exactly*.

    ``result["inputs"]["systems"]`` is a file or a bundled example name; the set is reloaded and
    accepted only if its canonical hash equals ``inputs["sha256_canonical"]`` (or ``sha256`` for
    an example), so a figure is never drawn for different systems than the numbers. Returns a
    :class:`~lqr_meta_analysis.systems.SystemSet` or ``None``.
    """
    inputs = result.get("inputs") or {}
    spec = inputs.get("systems")
    want = inputs.get("sha256_canonical") or (
        inputs.get("sha256") if inputs.get("systems_kind") == "example" else None
    )
    if not isinstance(spec, str) or not want:
        return None
    try:
        from ..provenance import sha256_systems

        if Path(spec).is_file():
            from ..io import load_systems

            S = load_systems(spec)
        else:
            from .. import examples

            if spec not in examples.names():
                return None
            S = examples.load(spec)
        return S if sha256_systems(S) == want else None
    except (ImportError, OSError, ValueError):
        return None


def render_check(
    result: Mapping[str, Any],
    path: str | os.PathLike[str],
    *,
    assets_dir: str | os.PathLike[str] | None = None,
    systems: Any = None,
    fmt: str | None = None,
) -> Path:
    """Render a ``lqr-meta/check`` (v1) result dict as an HTML or Markdown report.

    Parameters
    ----------
    result : dict
        ``CheckResult.to_dict()`` / the ``lqr-meta check --json`` document.
    path : path
        Output file; ``.html``/``.htm`` or ``.md`` (or give ``fmt``).
    assets_dir : path, optional
        Markdown only: where the figure PNGs go (default ``<stem>_files`` beside ``path``).
    systems : SystemSet, optional
        The systems, for the figures that need ``A_i, B_i`` (stable sets for ``k*d <= 2``; the
        eigenvalue plot when the JSON has no ``closed_loop_eigenvalues``). Default: reloaded
        with :func:`systems_from_inputs` when its hash matches, else those figures are omitted.
    fmt : {"html", "md"}, optional
        Overrides the suffix.

    Returns
    -------
    Path
        The report written.

    Raises
    ------
    FileFormatError
        ``result`` is not a ``lqr-meta/check`` version-1 dict.
    """
    from ._common import require_format
    from ._meta_learnability import build_check_document

    output_format(path, fmt)  # fail on a bad suffix before any work
    require_format(result, "lqr-meta/check")
    if systems is None:
        systems = systems_from_inputs(result)
    return render_document(
        build_check_document(result, systems=systems), path, fmt=fmt, assets_dir=assets_dir
    )


def render_audit(
    result: Mapping[str, Any],
    path: str | os.PathLike[str],
    *,
    assets_dir: str | os.PathLike[str] | None = None,
    fmt: str | None = None,
) -> Path:
    """Render a ``lqr-meta/audit`` (v1) result dict (``lqr-meta audit --json``) as HTML or Markdown."""
    from ._audit import build_audit_document

    output_format(path, fmt)
    return render_document(build_audit_document(result), path, fmt=fmt, assets_dir=assets_dir)


def render_run(
    run_dir: str | os.PathLike[str],
    path: str | os.PathLike[str],
    *,
    assets_dir: str | os.PathLike[str] | None = None,
    audit: Mapping[str, Any] | None = None,
    fmt: str | None = None,
) -> Path:
    """Render a training run directory (history.jsonl, summary.json, final_gain.json, config) as a report.

    Parameters
    ----------
    run_dir : path
        Directory written by ``lqr-meta train`` / :func:`lqr_meta_analysis.learning.trainer.train`.
    path : path
        Output ``.html`` or ``.md``.
    audit : dict, optional
        An audit of the final gain (``lqr-meta/audit`` dict); default: ``run_dir/audit.json`` if it
        exists, else the summary's ``audit`` entry, else no audit table.

    Raises
    ------
    FileNotFoundError
        ``run_dir`` or its ``history.jsonl`` does not exist.
    FileFormatError
        A file of the run cannot be parsed.
    """
    from ._run import build_run_document, load_run

    output_format(path, fmt)
    run = load_run(run_dir)
    if audit is None:
        audit_file = Path(run_dir) / "audit.json"
        if audit_file.is_file():
            audit = json.loads(audit_file.read_text(encoding="utf-8"))
    return render_document(build_run_document(run, audit=audit), path, fmt=fmt, assets_dir=assets_dir)
