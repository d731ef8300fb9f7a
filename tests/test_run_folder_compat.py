"""Files written by version 0.1 are still read (tests/data/v0_1, see its README), and the one
reader of a run folder (``RunFolder.load``) reports a torn or corrupt history line as documented
in :mod:`lqr_meta_analysis.learning.run_folder`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _report_fixtures import parse_html, same_number

from lqr_meta_analysis import examples
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.errors import FileFormatError
from lqr_meta_analysis.io import load_gain
from lqr_meta_analysis.learning.config import TrainConfig
from lqr_meta_analysis.learning.run_folder import RunFolder
from lqr_meta_analysis.learning.trainer import train
from lqr_meta_analysis.report._run import load_run

DATA = Path(__file__).parent / "data" / "v0_1"
#: The v0.1 runs: 5 iterations on paper-2x2, seed 0 (tests/data/v0_1/README.md).
RUNS = ("zo", "maml")
#: A row cut off mid-write (no final newline).
TORN = '{"iteration": 5, "cost_ratio": 0.3761'


def _rows(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _copy(tmp_path: Path, name: str) -> Path:
    return Path(shutil.copytree(DATA / "runs" / name, tmp_path / name))


def _without_times(doc: Any) -> Any:
    """A JSON document without the entries that differ from run to run (wall times, provenance)."""
    if isinstance(doc, dict):
        return {k: _without_times(v) for k, v in doc.items()
                if not k.endswith("seconds") and k not in ("timings", "provenance")}
    if isinstance(doc, list):
        return [_without_times(x) for x in doc]
    return doc


def _resume(run_dir: Path, iterations: int) -> int:
    return main(["train", "paper-2x2", "--out", str(run_dir), "--resume", "--iterations", str(iterations),
                 "--no-progress"])


# --------------------------------------------------------------------------------------------
# version 0.1 files


@pytest.mark.parametrize("name", RUNS)
def test_the_reader_reads_a_v0_1_run_folder(name: str) -> None:
    d = DATA / "runs" / name
    run = RunFolder.load(d)
    assert run.path == d and run.dropped_line is None
    assert list(run.history or ()) == _rows(d / "history.jsonl")
    assert [r["iteration"] for r in run.history or ()] == [0, 1, 2, 3, 4]
    ck = json.loads((d / "checkpoint.json").read_text())
    assert run.checkpoint is not None and run.checkpoint.iteration == 5 == ck["iteration"]
    assert run.checkpoint.K.tolist() == ck["K"] and run.checkpoint.config == ck["config"]
    assert run.final_gain is not None and np.array_equal(run.final_gain, run.checkpoint.K)
    assert run.summary == json.loads((d / "summary.json").read_text())
    assert run.config == json.loads((d / "config.json").read_text())
    cfg = run.train_config()
    assert cfg == TrainConfig.from_dict(run.config) and cfg.method == name and cfg.iterations == 5
    # the report's dict is the same files
    data = load_run(d)
    assert data["history"] == _rows(d / "history.jsonl") and data["summary"] == run.summary
    assert data["final_gain"] == {"K": ck["K"]} and data["config"] == run.config


@pytest.mark.parametrize("name", RUNS)
def test_lqr_meta_report_renders_a_v0_1_run_folder(tmp_path: Path, name: str, capsys) -> None:
    run_dir = _copy(tmp_path, name)
    audit = name == "maml"  # the audit reloads the systems from the v0.1 provenance (example + hash)
    assert main(["report", str(run_dir), *([] if audit else ["--no-audit"])]) == 0
    doc = parse_html((run_dir / "report.html").read_text())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert doc.verdict_text.startswith(f"TRAINING RUN ({name}): 5 iterations, stopped: max_iterations")
    rows = {row[0]["text"]: row for row in doc.tables["initial-final"]["rows"]}
    for label, key in (("average cost ratio", "cost_ratio"), ("||grad L(K)||_F (exact)", "exact_grad_norm")):
        assert same_number(rows[label][1]["text"], summary["initial"][key])
        assert same_number(rows[label][2]["text"], summary["final"][key])
    history = _rows(run_dir / "history.jsonl")
    shown = [row[0]["text"] for row in doc.tables["history"]["rows"]]
    assert shown == [str(r["iteration"]) for r in history]
    assert ("audit" in doc.tables) == audit


def test_a_v0_1_check_json_is_rendered_and_the_check_writes_the_same_json(tmp_path: Path, capsys) -> None:
    old_path = DATA / "check-paper-2x2.json"
    assert main(["report", str(old_path), "-o", str(tmp_path / "check.html")]) == 0
    assert parse_html((tmp_path / "check.html").read_text()).verdict_text.startswith("CERTIFIED")
    out = tmp_path / "check.json"
    assert main(["check", "paper-2x2", "--json", str(out), "--seed", "0"]) == 0
    # the one intended change: the messages name the checker at its 0.2 path
    moved = old_path.read_text().replace("checker certcheck.py", "checker certify/standalone.py")
    old, new = json.loads(moved), json.loads(out.read_text())
    # additions since 0.2 (issue 19: the start worth taking; issue 20: the work budgets and what
    # stopped each stage), the only keys the new document may have beyond the old one
    assert [key for key in new if key not in ("recommended_start", "limits")] == list(old)
    # and the intended change of issue 19: the recommended steps are descent steps now (the
    # stability limits they were in 0.1 are reported beside them), so `recommended` differs
    for doc in (old, new):
        doc.pop("recommended")
        doc["lemma1"].pop("step_sizes")
    # a stage added since 0.2 (issue 20: the Shor relaxation, k = 1 and d >= 3), skipped here
    assert [m["status"] for m in new["methods"] if m["method"] == "shor_sdp"] == ["skipped"]
    new["methods"] = [m for m in new["methods"] if m["method"] != "shor_sdp"]
    _drop_added(new, old, {"recommended_start", "limits", "time_limit", "stopped_by", "max_iter",
                           "evaluations", "stopped"})
    assert _without_times(new) == _without_times(old)


def _drop_added(new: object, old: object, allowed: set[str]) -> None:
    """Remove from ``new`` (in place, recursively) the keys ``old`` lacks; each must be in ``allowed``."""
    if isinstance(new, dict) and isinstance(old, dict):
        for key in [k for k in new if k not in old]:
            assert key in allowed, f"unexpected new key {key!r}"
            new.pop(key)
        for key in new:
            _drop_added(new[key], old[key], allowed)
    elif isinstance(new, list) and isinstance(old, list) and len(new) == len(old):
        for a, b in zip(new, old, strict=True):
            _drop_added(a, b, allowed)


def test_train_resume_continues_a_v0_1_run_folder(tmp_path: Path, capsys) -> None:
    """The iterations go on from the v0.1 checkpoint (5) to 7, keeping the v0.1 rows, and reach
    the gain of an uninterrupted 7-iteration run bit for bit."""
    run_dir = _copy(tmp_path, "maml")
    old = _rows(run_dir / "history.jsonl")
    assert _resume(run_dir, 7) == 0
    rows = _rows(run_dir / "history.jsonl")
    assert [r["iteration"] for r in rows] == list(range(7)) and rows[:5] == old
    assert json.loads((run_dir / "checkpoint.json").read_text())["iteration"] == 7
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["iterations"] == 7 and summary["method"] == "maml"
    fresh = tmp_path / "fresh"
    args = ["train", "paper-2x2", "--method", "maml", "--iterations", "7", "--seed", "0", "--no-progress"]
    assert main([*args, "--out", str(fresh)]) == 0
    assert load_gain(run_dir / "final_gain.json").tolist() == load_gain(fresh / "final_gain.json").tolist()
    assert _without_times(rows) == _without_times(_rows(fresh / "history.jsonl"))


# --------------------------------------------------------------------------------------------
# torn and corrupt history lines


def test_a_torn_last_history_line_is_an_error_to_read_and_dropped_with_a_warning_to_resume(
    tmp_path: Path, capsys
) -> None:
    run_dir = _copy(tmp_path, "maml")
    hist = run_dir / "history.jsonl"
    old = _rows(hist)
    hist.write_text(hist.read_text() + TORN)
    # reading the folder (report, notebook, RunFolder.load): one FileFormatError naming file and line
    torn = r"history\.jsonl:6: not valid JSON: .*cut off \(no final newline\)"
    with pytest.raises(FileFormatError, match=torn):
        RunFolder.load(run_dir)
    assert main(["report", str(run_dir)]) == 65
    assert "history.jsonl:6: not valid JSON" in capsys.readouterr().err
    # resuming: the torn line can only be a row after the checkpoint (iteration 5), all rows
    # before it are there, so it is dropped with a warning and the history is rewritten
    with pytest.warns(RuntimeWarning, match=r"history\.jsonl:6: dropped the torn last line"):
        assert _resume(run_dir, 6) == 0
    rows = _rows(hist)
    assert [r["iteration"] for r in rows] == list(range(6)) and rows[:5] == old
    assert RunFolder.load(run_dir).dropped_line is None


def test_a_torn_line_that_hides_rows_before_the_checkpoint_stops_the_resume(tmp_path: Path) -> None:
    run_dir = _copy(tmp_path, "maml")
    hist = run_dir / "history.jsonl"
    lines = hist.read_text().splitlines()
    hist.write_text("\n".join(lines[:3]) + "\n" + lines[3][:40])  # row 3 torn, row 4 lost
    assert RunFolder.load(run_dir, torn_tail="drop").dropped_line == 4
    cfg = TrainConfig.from_toml(run_dir / "config.toml").replace(iterations=6)
    with pytest.raises(FileFormatError, match=r"history\.jsonl:4: .*do not hold every iteration before the "):
        train(examples.load("paper-2x2"), cfg, out_dir=run_dir, resume=True, progress=False)


@pytest.mark.parametrize("where", ["middle", "last line, with its newline"])
def test_a_corrupt_history_line_is_an_error_everywhere(tmp_path: Path, capsys, where: str) -> None:
    run_dir = _copy(tmp_path, "maml")
    hist = run_dir / "history.jsonl"
    lines = hist.read_text().splitlines()
    n = 3 if where == "middle" else 5
    lines[n - 1] = lines[n - 1][:40]
    hist.write_text("\n".join(lines) + "\n")
    for torn_tail in ("error", "drop"):
        with pytest.raises(FileFormatError, match=rf"history\.jsonl:{n}: not valid JSON"):
            RunFolder.load(run_dir, torn_tail=torn_tail)
    assert _resume(run_dir, 6) == 65
    assert f"history.jsonl:{n}: not valid JSON" in capsys.readouterr().err
    assert hist.read_text().splitlines() == lines  # nothing rewritten


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("history.jsonl", "[1, 2]\n", r"history\.jsonl:1: expected a JSON object per line, got list"),
        ("history.jsonl", '{"cost_ratio": 1.0}\n', r"history\.jsonl:1: iteration: expected an integer"),
        ("history.jsonl", '{"iteration": NaN}\n', r"history\.jsonl:1: non-finite number NaN"),
        ("checkpoint.json", '{"format": "lqr-meta/gain", "version": 1}', r"not a lqr-meta/checkpoint file"),
        ("checkpoint.json", '{"format": "lqr-meta/checkpoint", "version": 2, "iteration": 5, "K": [[0.0]]}',
         r"version 2 is not supported"),
        ("summary.json", '{"format": "lqr-meta/train-summary"', r"summary\.json: not valid JSON"),
        ("config.json", "[]", r"config\.json: expected a JSON object"),
    ],
)
def test_a_malformed_file_of_the_folder_is_named(tmp_path: Path, name: str, text: str, message: str) -> None:
    run_dir = _copy(tmp_path, "maml")
    (run_dir / name).write_text(text)
    with pytest.raises(FileFormatError, match=message):
        RunFolder.load(run_dir)
