"""Tests of ``lqr-meta train`` (run folder contents, overrides, resume, error exits)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lqr_meta_analysis import examples, maml
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.io import load_gain


def test_train_paper_2x2_writes_the_run_folder_and_lowers_the_ratio(tmp_path: Path) -> None:
    """Paper hyperparameters (defaults), 3 iterations of the model-free ZO method."""
    out = tmp_path / "run"
    assert main(["train", "paper-2x2", "--out", str(out), "--iterations", "3", "--seed", "4"]) == 0
    for name in (
        "config.toml",
        "config.json",
        "history.jsonl",
        "checkpoint.json",
        "final_gain.json",
        "summary.json",
    ):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["format"] == "lqr-meta/train-summary" and summary["iterations"] == 3
    assert summary["final"]["cost_ratio"] < summary["initial"]["cost_ratio"]
    assert summary["config"]["seed"] == 4 and summary["config"]["alpha"] == 1e-3
    assert "train paper-2x2" in summary["provenance"]["command"]
    rows = [json.loads(x) for x in (out / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    K = load_gain(out / "final_gain.json", 2, 2)
    ck = json.loads((out / "checkpoint.json").read_text())
    assert np.array_equal(K, np.array(ck["K"]))
    # the reported ratios are the exact ones at K0 = 0 and at the written final gain
    S = examples.load("paper-2x2")
    assert summary["initial"]["cost_ratio"] == pytest.approx(
        maml.average_cost_ratio(S, np.zeros((2, 2))), rel=1e-12
    )
    assert summary["final"]["cost_ratio"] == pytest.approx(maml.average_cost_ratio(S, K), rel=1e-12)


def test_config_file_and_method_override(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('alpha = 0.05\niterations = 2\nmethod = "zo"\n')
    out = tmp_path / "run"
    assert main(["train", "paper-2x2", "--config", str(cfg), "--out", str(out), "--method", "maml"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "maml" and summary["config"]["alpha"] == 0.05
    assert summary["rollouts"] == 0
    # the override took effect: two exact MAML steps K <- K - a_n grad L(K) from K0 = 0
    # (eta = 1e-5, the default; grad L by maml.meta_gradient), with a_n = alpha / 2^backtracks
    # the recorded step (the trainer halves a step that destabilizes a system)
    S = examples.load("paper-2x2")
    rows = [json.loads(x) for x in (out / "history.jsonl").read_text().splitlines()]
    K = np.zeros((2, 2))
    for row in rows:
        assert row["step_size"] == 0.05 / 2 ** row["backtracks"]
        K = K - row["step_size"] * maml.meta_gradient(S, K, 1e-5)
    assert len(rows) == 2 and all(max(abs(np.linalg.eigvals(s.A - s.B @ K))) < 1 for s in S)
    np.testing.assert_allclose(load_gain(out / "final_gain.json", 2, 2), K, rtol=1e-12, atol=1e-15)


def test_resume_continues_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["train", "paper-2x2", "--out", str(out), "--method", "maml"]
    assert main(args + ["--iterations", "2"]) == 0
    assert main(args + ["--iterations", "4", "--resume"]) == 0
    assert json.loads((out / "summary.json").read_text())["iterations"] == 4
    # 2 + 2 resumed iterations reach the gain of 4 uninterrupted ones, bit for bit
    straight = tmp_path / "straight"
    assert main(["train", "paper-2x2", "--out", str(straight), "--method", "maml", "--iterations", "4"]) == 0
    assert np.array_equal(
        load_gain(out / "final_gain.json", 2, 2), load_gain(straight / "final_gain.json", 2, 2)
    )
    rows = [json.loads(x) for x in (out / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1, 2, 3]


def test_unknown_config_key_exits_65(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("step = 1\n")
    assert main(["train", "paper-2x2", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 65
    assert "unknown keys ['step']" in capsys.readouterr().err


def test_resume_without_checkpoint_exits_66(tmp_path: Path) -> None:
    assert main(["train", "paper-2x2", "--out", str(tmp_path / "none"), "--resume"]) == 66


def test_open_loop_unstable_set_without_gain_exits_65(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from lqr_meta_analysis.io import save_systems
    from lqr_meta_analysis.systems import LQRSystem, SystemSet

    path = tmp_path / "u.json"
    save_systems(SystemSet([LQRSystem([[1.5]], [[1.0]], name="u")]), path)
    assert main(["train", str(path), "--out", str(tmp_path / "o"), "--iterations", "1"]) == 65
    assert "lqr-meta check" in capsys.readouterr().err


def test_train_zo_hf_steps_auto_writes_and_resumes_the_choice(tmp_path: Path) -> None:
    """``--method zo_hf --steps auto`` on paper-1x1, 2 iterations: steps.json holds the zo_hf choice
    (hvp_step r / 4, the horizon, the split), the written config is it applied (variance_step and
    adaptive_samples on), and a resumed run re-applies it."""
    out = tmp_path / "run"
    args = ["train", "paper-1x1", "--out", str(out), "--method", "zo_hf", "--directions", "orthogonal",
            "--common-noise", "1000", "--steps", "auto"]
    assert main(args + ["--iterations", "2"]) == 0
    steps = json.loads((out / "steps.json").read_text())["choice"]
    assert steps["hvp_step"] == pytest.approx(steps["radius"] / 4, rel=1e-15)
    assert steps["horizon"] >= 50 and "hf_sample_sizes" in steps["why"]["num_meta_samples"]
    chosen = {"radius": "radius", "eta": "eta", "descent_alpha": "alpha", "horizon": "horizon",
              "num_meta_samples": "num_meta_samples", "num_inner_samples": "num_inner_samples",
              "hvp_step": "hvp_step"}
    for run in ("first", "resumed"):
        config = json.loads((out / "config.json").read_text())
        assert {f: config[f] for f in chosen.values()} == {f: steps[k] for k, f in chosen.items()}, run
        assert config["variance_step"] and config["adaptive_samples"], run
        if run == "first":
            assert main(args + ["--iterations", "3", "--resume"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 3 and summary["method"] == "zo_hf"
