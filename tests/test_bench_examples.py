"""experiments/bench_examples.py: its rows are the check's own values, and its verify step can fail.

Each row is compared with a direct :func:`check_meta_learnability` call on the same example with
the same options and seed (the check is deterministic: work budgets, no wall-clock limit), and
the witness is re-verified here in numpy; a tampered certificate must be rejected by the same
standalone step the script uses.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.append(str(REPO))  # for `experiments` only: the installed lqr_meta_analysis stays first

from experiments import bench_examples as mod  # noqa: E402
from lqr_meta_analysis import examples  # noqa: E402
from lqr_meta_analysis.certify import (  # noqa: E402
    CheckOptions,
    certificate_document,
    check_meta_learnability,
    verify_common_stabilizer,
)


def test_certified_row_agrees_with_a_direct_check(tmp_path):
    """paper-1x1 (quick): verdict, stages, witness, proof and start ratio are check's; numpy and the
    standalone checker accept; the table line shows them."""
    row = mod.check_row("paper-1x1", options="quick", seed=0, folder=tmp_path)
    S = examples.load("paper-1x1")
    ref = check_meta_learnability(S, rng=0, options=CheckOptions.quick())
    assert (row["name"], row["d"], row["k"], row["n_systems"]) == ("paper-1x1", 1, 1, 5)
    assert row["verdict"] == ref.verdict == "certified"
    assert row["decided_by"] == ref.decided_by and row["witness_method"] == ref.witness_method
    np.testing.assert_array_equal(np.array(row["witness_gain"]), ref.witness_gain)
    assert row["max_spectral_radius"] == ref.max_rho
    assert row["proof"]["verdict"] == ref.proof.verdict == "proved"
    assert row["proof_status"] == "proved exactly"
    assert row["recommended_start"]["mean_cost_ratio"] == ref.recommended_start.mean_cost_ratio
    v = verify_common_stabilizer(S, ref.witness_gain)
    assert v.ok and row["verify"]["numpy"] is True and row["verify"]["numpy_max_rho"] == v.max_rho < 1
    sa = row["verify"]["standalone"]
    assert sa["status"] == "proved" and sa["exit_status"] == 0 and sa["line"].startswith("PROVED")
    assert json.loads((tmp_path / "paper-1x1.json").read_text())["claim"] == "common_stabilizer"
    assert row["ratio"] == pytest.approx(row["check_seconds"] / row["cqlf_lmi"]["seconds"])
    assert row["cqlf_lmi"]["status"] == "certified"  # K = 0 and P = I work for five stable scalars
    line = mod.markdown_table([row]).splitlines()[2]
    assert line.startswith("| `paper-1x1` | 1 | 1 | 5 | certified |")
    assert "| proved exactly | numpy ok, standalone proved |" in line
    assert f"| {row['ratio']:.2f} ({row['cpu_ratio']:.2f}) |" in line


def test_refuted_row_and_tampered_certificate(tmp_path):
    """paper-scalar-empty: refuted by the slab LP, no witness to re-check, the Motzkin certificate
    proved by the standalone checker; with one multiplier changed it is rejected, and a row whose
    standalone check disagrees with the check's proof counts as a verify failure."""
    row = mod.check_row("paper-scalar-empty", options="default", seed=0, folder=tmp_path)
    S = examples.load("paper-scalar-empty")
    ref = check_meta_learnability(S, rng=0)
    assert row["verdict"] == ref.verdict == "refuted" and row["exit_status"] == 1
    assert row["decided_by"] == ref.decided_by == "slab_lp"
    assert row["witness_gain"] is None and row["recommended_start"] is None
    assert row["verify"]["numpy"] is None and row["verify"]["standalone"]["status"] == "proved"
    assert row["proof_status"] == "proved exactly"
    doc = certificate_document(S, ref.proof)
    assert doc == json.loads((tmp_path / "paper-scalar-empty.json").read_text())
    doc["refutation"]["rows"][0]["multiplier"] = "1/8"  # 1/4 makes sum_j y_j G_j = 0; 1/8 does not
    bad = mod.standalone_check(doc, tmp_path, "tampered")
    assert bad["status"] == "not proved" and bad["exit_status"] == 1
    assert mod.verified(row) and not mod.verified({**row, "verify": {**row["verify"], "standalone": bad}})
    assert "| refuted | slab_lp | proved exactly | standalone proved | - |" in mod.markdown_table([row])


def test_main_writes_the_figure_json(tmp_path):
    """``main`` on one example writes the lqr-meta/figure JSON with the rows and the table."""
    assert mod.main(["--quick", "--examples", "paper-scalar-empty", "--out", str(tmp_path)]) == 0
    rec = json.loads((tmp_path / "bench_examples.json").read_text())
    assert rec["format"] == "lqr-meta/figure" and rec["figure"] == "bench_examples"
    (row,) = rec["data"]["rows"]
    assert row["name"] == "paper-scalar-empty" and row["verdict"] == "refuted"
    assert rec["data"]["summary"]["verify_failures"] == []
    assert rec["data"]["table"] == mod.markdown_table([row])
    with pytest.raises(ValueError, match="unknown example 'nope'"):
        mod.main(["--quick", "--examples", "nope", "--out", str(tmp_path)])
