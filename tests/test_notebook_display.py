"""Notebook display: results show themselves as HTML built from the report content model.

A real notebook is executed (nbclient + ipykernel): a cell calling ``check_meta_learnability``
displays its result; every number of the HTML output that names a JSON path (``data-path``)
must equal that value of ``result.to_dict()`` printed by the next cell (six significant digits).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from _report_fixtures import lookup, parse_html, same_number

import lqr_meta_analysis as lm
from lqr_meta_analysis.certify import audit_policy, check_meta_learnability
from lqr_meta_analysis.learning.trainer import _outcome_summary, run_summary

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

CELLS = [
    "import json\n"
    "import lqr_meta_analysis as lm\n"
    "from lqr_meta_analysis.certify import check_meta_learnability",
    "result = check_meta_learnability(lm.examples.load('paper-1x1'), quick=True, rng=0)\nresult",
    "print(json.dumps(result.to_dict(provenance=False)))",
    "lm.examples.load('paper-1x1')",
]


def _numbers_agree(html: str, data: dict) -> int:
    doc = parse_html(html)
    checked = 0
    for table in doc.tables.values():
        for row in table["rows"]:
            for cell in row:
                path = cell["attrs"].get("data-path")
                if path:
                    try:
                        value = lookup(data, path)
                    except KeyError:  # an entry the result does not have is shown as n/a
                        value = None
                    assert same_number(cell["text"], value), (path, cell["text"])
                    checked += value is not None
    return checked


@pytest.mark.slow
def test_executed_notebook_shows_check_result_with_the_json_numbers() -> None:
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in CELLS])
    nbclient.NotebookClient(nb, timeout=180, kernel_name="python3").execute()
    out = nb.cells[1].outputs[0]
    assert out["output_type"] == "execute_result"
    html, text = out["data"]["text/html"], out["data"]["text/plain"]
    assert text.startswith("CheckResult(verdict='certified'")
    data = json.loads(nb.cells[2].outputs[0]["text"])
    doc = parse_html(html)
    assert {"verdict", "systems", "lemma1", "recommended"} <= set(doc.tables)
    assert _numbers_agree(html, data) >= 5 * 8  # every per-system column is checked
    assert "CERTIFIED" in html and "script" not in doc.tags
    set_html = nb.cells[3].outputs[0]["data"]["text/html"]
    assert [row[0]["text"] for row in parse_html(set_html).tables["systems"]["rows"]] == [
        f"S{i}" for i in range(5)
    ]


def test_system_set_html_is_the_show_table() -> None:
    """The notebook table of a set has the numbers ``lqr-meta show --json`` prints."""
    S = lm.examples.load("paper-2x2")
    shown = json.loads(
        subprocess.run(
            [sys.executable, "-c", "from lqr_meta_analysis.cli import main; main()"]
            + ["show", "paper-2x2", "--json"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    assert _numbers_agree(S._repr_html_(), shown) == 5 * 4


def test_audit_and_training_results_display() -> None:
    S = lm.examples.load("paper-1x1")
    K = 0.5 * lm.optimal_gain(S[0])[0]
    audit = audit_policy(S, K, eta=1e-5, lower_bounds=False)
    data = audit.to_document(provenance=False)  # the lqr-meta/audit JSON the display is built from
    assert _numbers_agree(audit._repr_html_(), data) >= 5 * 6
    assert repr(audit).startswith("PolicyAudit(n=5, all_stabilizing=True")

    res = lm.train(S, lm.TrainConfig(method="maml", iterations=3, seed=0))
    html = res._repr_html_()
    doc = parse_html(html)
    assert "cost-ratio" in doc.figures and len(doc.figures) == 1  # the learning curve
    first, last = res.history[0]["cost_ratio"], res.final["cost_ratio"]
    assert last < first
    # one summary: the notebook shows the entries run_summary writes to summary.json
    summary = _outcome_summary(res)
    run = run_summary(S, lm.TrainConfig(method="maml", iterations=3, seed=0), res, 0.0)
    assert {k: run[k] for k in summary} == summary
    assert summary["final"]["exact_grad_norm"] == pytest.approx(np.linalg.norm(res.final["meta_gradient"]))
    assert _numbers_agree(html, {"summary": summary}) >= 12  # iterations, rollouts, initial and final
    final = {row[0]["text"]: row[2]["text"] for row in doc.tables["initial-final"]["rows"]}
    assert same_number(final["||grad L(K)||_F (exact)"], summary["final"]["exact_grad_norm"])
    assert "TRAINING RUN" in html and repr(res).startswith("TrainResult(stop_reason='max_iterations'")


def test_check_result_repr_is_short() -> None:
    S = lm.SystemSet([lm.LQRSystem([[0.5]], [[1.0]], name="a")], name="one")
    r = check_meta_learnability(S, quick=True, rng=0, methods=("slab_lp",))
    assert repr(r) == (
        "CheckResult(verdict='certified', decided_by='slab_lp', systems='one' (n=1, d=1, k=1), "
        f"max_rho={float(np.max(np.abs(0.5 - r.witness_gain))):.6g})"
    )
