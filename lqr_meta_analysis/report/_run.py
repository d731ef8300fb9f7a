"""Build the document of a training-run report from a run directory (``lqr-meta train --out DIR``).

Reads ``history.jsonl`` (one row per iteration, keys ``learner.HISTORY_FIELDS``: ``iteration``,
``cost_ratio``, ``adapted_cost_ratio``, ``meta_objective``, ``grad_norm``, ``exact_grad_norm``,
``cosine``, ``max_rho``, ``step_size``, ``backtracks``, ``rollouts``, ``diverged``, ``seconds``),
``summary.json`` (``lqr-meta/train-summary``), ``final_gain.json`` (``lqr-meta/gain``) and
``config.json``, all through the one reader of a run folder,
:meth:`lqr_meta_analysis.learning.run_folder.RunFolder.load` (strict: a malformed file or history
line is a :class:`~lqr_meta_analysis.errors.FileFormatError` naming it). Every number in the report
has a ``data-path`` into the dict :func:`run_data` makes of the folder's
:class:`~lqr_meta_analysis.learning.run_folder.RunContents` (:func:`load_run`):
``{"run_dir": ..., "history": [...], "summary": {...}, "final_gain": {"K": ...}, "config": {...}}``
(plus ``"audit"`` when an audit is given). The notebook view of a ``TrainResult`` builds the same
dict from the result (:mod:`._notebook`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..learning.run_folder import RunContents, RunFolder
from . import figures
from ._audit import audit_blocks
from ._common import add_gain, dict_table, is_number, provenance_section
from ._format import fmt_num
from ._model import Document, Figure, Section, Table, num, text, user

__all__ = ["load_run", "run_data", "build_run_document", "history_rows_shown", "MAX_HISTORY_ROWS"]

#: Rows of the history table (first, last, and evenly spaced between).
MAX_HISTORY_ROWS = 16

HISTORY_COLUMNS = (
    ("iteration", "n"),
    ("cost_ratio", "cost ratio at K_n"),
    ("adapted_cost_ratio", "after adaptation"),
    ("meta_objective", "L(K_n)"),
    ("grad_norm", "||estimate||_F"),
    ("exact_grad_norm", "||grad L||_F exact"),
    ("cosine", "cosine"),
    ("max_rho", "max_i rho"),
    ("step_size", "alpha used"),
    ("backtracks", "backtracks"),
    ("rollouts", "rollouts"),
    ("certificate_confidence", "K_n+1 certified at"),
    ("identified_ratio", "J/J* identified (K_n+1)"),
    ("identified_ratio_upper", "its upper bound"),
    ("probe_cost", "probe stage cost"),
    ("seconds", "seconds"),
)


def run_data(run: RunContents) -> dict[str, Any]:
    """The dict a run report is built from (its ``data-path`` values point into it):
    ``run_dir``, ``history``, ``summary``, ``final_gain`` (``{"K": ...}``) and ``config``
    (``config.json``, else the summary's copy)."""
    config = run.config
    if config is None and isinstance(run.summary, Mapping):
        config = run.summary.get("config")
    return {
        "run_dir": "" if run.path is None else str(run.path),
        "history": [dict(row) for row in run.history or ()],
        "summary": run.summary,
        "final_gain": None if run.final_gain is None else {"K": np.asarray(run.final_gain).tolist()},
        "config": config,
    }


def load_run(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a run directory (:meth:`RunFolder.load`) into the dict of :func:`run_data`
    (``history`` required; the other files optional).

    Raises
    ------
    FileNotFoundError
        No ``run_dir`` or no ``history.jsonl`` in it.
    FileFormatError
        A line of ``history.jsonl`` or a file of the run does not parse (the message names it).
    """
    run = RunFolder.load(run_dir)
    if run.history is None:
        raise FileNotFoundError(2, "run directory has no history.jsonl", str(Path(run_dir) / "history.jsonl"))
    return run_data(run)


def history_rows_shown(n: int, limit: int = MAX_HISTORY_ROWS) -> list[int]:
    """Indices of the history rows in the table: all if ``n <= limit``, else first, last and evenly spaced."""
    if n <= limit:
        return list(range(n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, limit)})


def _col(history: list[Mapping[str, Any]], key: str) -> list[Any]:
    return [row.get(key) for row in history]


def _headline(run: Mapping[str, Any]) -> str:
    s = run.get("summary") or {}
    h = run["history"]
    first = (s.get("initial") or {}).get("cost_ratio", h[0].get("cost_ratio") if h else None)
    last = (s.get("final") or {}).get("cost_ratio", h[-1].get("cost_ratio") if h else None)
    method = s.get("method") or (run.get("config") or {}).get("method")
    iters = s.get("iterations", len(h))
    stop = user(s.get("stop_reason", "n/a"))
    head = f"TRAINING RUN{f' ({user(method)})' if method else ''}: {iters} iterations, stopped: {stop}"
    if not _has_exact(run):
        return head + "; model-free tasks (no exact diagnostics)"
    return head + f"; average cost ratio {fmt_num(first)} -> {fmt_num(last)}"


def _has_exact(run: Mapping[str, Any]) -> bool:
    """Whether the run recorded exact diagnostics (absent for model-free tasks)."""
    s = run.get("summary") or {}
    if "exact_diagnostics" in s:
        return bool(s["exact_diagnostics"])
    return any("cost_ratio" in row for row in run["history"])


def build_run_document(run: Mapping[str, Any], *, audit: Mapping[str, Any] | None = None) -> Document:
    """The :class:`Document` of a training-run report (``run`` from :func:`load_run`)."""
    h = list(run["history"])
    s = run.get("summary") or {}
    cfg = run.get("config") or {}
    status = "audit-fail" if s.get("stop_reason") in ("diverged", "no_descent") else "run"
    doc = Document(
        "run",
        f"Training run {Path(str(run.get('run_dir', ''))).name or ''}".strip(),
        _headline(run),
        status,
        user(s.get("message", "")),
    )
    top = Section("summary", "Summary")
    rows = [
        (text(lbl), num(s.get(k), f"summary.{k}") if not isinstance(s.get(k), str) else text(s.get(k)))
        for k, lbl in (
            ("method", "method"),
            ("stop_reason", "stop reason"),
            ("iterations", "iterations"),
            ("seconds", "wall time (s)"),
            ("rollouts", "rollouts"),
            ("n_systems", "systems"),
            ("d", "d"),
            ("k", "k"),
        )
        if k in s
    ]
    if rows:
        top.add(Table("run-summary", "Run", ("quantity", "value"), rows))
    ini, fin = s.get("initial") or {}, s.get("final") or {}
    keys = [
        k
        for k in ("cost_ratio", "adapted_cost_ratio", "meta_objective", "exact_grad_norm", "max_rho")
        if k in ini or k in fin
    ]
    if keys:
        labels = {
            "cost_ratio": "average cost ratio",
            "adapted_cost_ratio": "cost ratio after one adaptation step",
            "meta_objective": "meta-objective L(K)",
            "exact_grad_norm": "||grad L(K)||_F (exact)",
            "max_rho": "max_i rho(A_i - B_i K)",
        }
        top.add(
            Table(
                "initial-final",
                "Initial and final gain (exact)",
                ("quantity", "initial K_0", "final K"),
                [
                    (
                        text(labels[k]),
                        num(ini.get(k), f"summary.initial.{k}"),
                        num(fin.get(k), f"summary.final.{k}"),
                    )
                    for k in keys
                ],
            )
        )
    if not s:
        top.para(
            "The run has no summary.json (written by `lqr-meta train` at the end): it may still be running "
            "or have been interrupted; the history below is what was written so far."
        )
    doc.sections.append(top)

    curves = Section("curves", "Learning curves")
    it = _col(h, "iteration")
    if h and not _has_exact(run):
        curves.para(
            "The tasks have no model (model-free: a simulator, an environment or a step function), so "
            "the exact diagnostics (cost ratio, exact meta-gradient, spectral radius) are not recorded; "
            "only the estimated meta-gradient norm is."
        )
        curves.add(
            Figure(
                "gradients",
                "Meta-gradient estimate",
                "Left: norm of the zeroth-order meta-gradient estimate used at each iteration.",
                figures.gradient_quality(
                    it, {"estimate": _col(h, "grad_norm")}, None, title="Gradient estimate"
                ),
            )
        )
    elif h:
        curves.add(
            Figure(
                "cost-ratio",
                "Average cost ratio along training",
                "The paper's metric sum_i (J_i(K_n) - J_i*) / sum_i J_i* at K_n and after one exact "
                "adaptation step, log scale (exact values, not estimates).",
                figures.learning_curves(
                    it,
                    {
                        "at K_n": _col(h, "cost_ratio"),
                        "after one adaptation step": _col(h, "adapted_cost_ratio"),
                    },
                    title="Average cost ratio",
                ),
            )
        )
        curves.add(
            Figure(
                "gradients",
                "Meta-gradient: estimate vs exact",
                "Left: norm of the direction used (the zeroth-order estimate for zo/zo2) and of the exact "
                "meta-gradient (eq. (refinedgrad)); right: their cosine (1 = same direction).",
                figures.gradient_quality(
                    it,
                    {"estimate": _col(h, "grad_norm"), "exact": _col(h, "exact_grad_norm")},
                    _col(h, "cosine"),
                    title="Gradient quality",
                ),
            )
        )
        curves.add(
            Figure(
                "stability-margin",
                "Stability margin along training",
                "1 - max_i rho(A_i - B_i K_n), log scale; reaching 0 means some system is no longer "
                "stabilized.",
                figures.rho_margin(it, _col(h, "max_rho"), title="Stability margin"),
            )
        )
        bt = sum(int(r.get("backtracks") or 0) for r in h)
        dv = sum(int(r.get("diverged") or 0) for r in h)
        cos = [c for c in _col(h, "cosine") if is_number(c) and math.isfinite(c)]
        curves.para(
            f"Step halvings (backtracks) over the run: {bt}; diverged rollouts inside the estimator: {dv}"
            + (
                f"; median cosine to the exact meta-gradient: {fmt_num(float(np.median(cos)))}."
                if cos
                else "."
            )
        )
    else:
        curves.para("The history is empty.")
    doc.sections.append(curves)

    if any("identified_ratio" in r for r in h):
        curves.add(
            Figure(
                "identified-ratio",
                "Cost ratio on the identified models",
                "Mean over the tasks of J_i(K) / J_i* on the models identified from the run's data (the "
                "data check of each accepted iterate K_n+1), with its lower and upper bounds over the "
                "identification ellipsoids at the check's confidence, log scale; no model is used.",
                figures.learning_curves(
                    [r["iteration"] + 1 for r in h],
                    {
                        "identified models": _col(h, "identified_ratio"),
                        "upper bound": _col(h, "identified_ratio_upper"),
                        "lower bound": _col(h, "identified_ratio_lower"),
                    },
                    title="J/J* from data",
                    ylabel="mean_i J_i(K) / J_i*",
                ),
            )
        )

    hist = Section("history", "History")
    idx = history_rows_shown(len(h))
    cols = [(k, lbl) for k, lbl in HISTORY_COLUMNS if any(k in r for r in h)]
    trows = []
    wall = np.cumsum([float(r.get("seconds") or 0.0) + float(r.get("diagnostic_seconds") or 0.0) for r in h])
    for i in idx:
        row = [num(h[i].get(k), f"history.{i}.{k}") for k, _ in cols]
        row.append(num(float(wall[i]), derived="cumulative sum of seconds + diagnostic_seconds"))
        trows.append(row)
    hist.add(
        Table(
            "history",
            f"Per-iteration record ({len(idx)} of {len(h)} rows: first, last and evenly spaced; "
            "all rows are in history.jsonl)",
            [lbl for _, lbl in cols] + ["wall time (s)"],
            trows,
        )
    )
    doc.sections.append(hist)

    gain = Section("final-gain", "Final gain")
    K = (run.get("final_gain") or {}).get("K")
    if not add_gain(
        gain, K, "final-gain", "Final gain K (final_gain.json)", "final_gain.K", elsewhere="final_gain.json"
    ):
        gain.para("No final_gain.json in the run directory.")
    if audit:
        gain.para("Audit of the final gain (exact, per system; `lqr-meta audit`):")
        gain.add(*audit_blocks(audit, base="audit"))
    else:
        gain.para(
            "No audit of the final gain (run `lqr-meta audit SYSTEMS --gain RUN/final_gain.json --json "
            "RUN/audit.json`, or let `lqr-meta report` compute it)."
        )
    doc.sections.append(gain)

    conf = Section("config", "Configuration")
    t = dict_table("config", "Hyperparameters used (config.json)", cfg, "config")
    conf.add(t) if t is not None else conf.para("No configuration file in the run directory.")
    doc.sections.append(conf)
    prov = s.get("provenance") or None
    doc.sections.append(
        provenance_section(
            prov,
            (prov or {}).get("inputs"),
            base="summary.provenance",
            inputs_base="summary.provenance.inputs",
            reproduce_hint="Re-running this command with the same seed reproduces "
            "the run bit for bit (also when resumed from a checkpoint).",
        )
    )
    return doc
