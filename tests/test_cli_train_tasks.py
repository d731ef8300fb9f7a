"""``lqr-meta train --tasks MODULE:FUNCTION``: user tasks from a Python entry point."""

from __future__ import annotations

import json
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from lqr_meta_analysis.cli import main
from lqr_meta_analysis.learning.diagnostics import EXACT_FIELDS

MODULE = """
import numpy as np
from lqr_meta_analysis import examples
from lqr_meta_analysis.tasks.adapters import StepFunctionTask

def make_tasks():
    return [
        StepFunctionTask(lambda x, u, rng, a=a: a * x + u, d=1, k=1, Psi=np.eye(1), name=f"plant{i}")
        for i, a in enumerate([0.9, 0.85, 0.8])
    ]

def paper():
    return examples.load("paper-1x1")

def boom():
    raise RuntimeError("no simulator licence")

def mixed():
    return make_tasks() + [StepFunctionTask(lambda x, u, rng: x, d=2, k=1, name="big")]

def raising_task():
    return [StepFunctionTask(lambda x, u, rng: 1 / 0, d=1, k=1, name="zero")]

def not_tasks():
    return 42

class Holder:
    make = staticmethod(make_tasks)

NOT_CALLABLE = 3
"""


@pytest.fixture
def mod(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A uniquely named module in the current directory (tmp_path), resolved by --tasks."""
    name = f"usertasks_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text(MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))
    yield name
    sys.modules.pop(name, None)


ARGS = ["--iterations", "3", "--config", "c.toml"]
SMALL = "num_meta_samples = 10\nnum_inner_samples = 10\nprobe_rollouts = 4\nprobe_horizon = 50\n"


def test_train_tasks_writes_the_run_folder_without_exact_fields_and_resumes_bit_for_bit(
    mod: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "c.toml").write_text(SMALL)
    assert main(["train", "--tasks", f"{mod}:make_tasks", "--out", "full", *ARGS]) == 0
    assert "model-free tasks: no exact diagnostics" in capsys.readouterr().out
    rows = [json.loads(x) for x in (tmp_path / "full" / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert all(not set(EXACT_FIELDS) & set(r) for r in rows) and all(r["grad_norm"] > 0 for r in rows)
    summary = json.loads((tmp_path / "full" / "summary.json").read_text())
    assert summary["exact_diagnostics"] is False and summary["initial"] == {} and summary["final"] == {}
    assert summary["tasks"] == ["plant0", "plant1", "plant2"]
    assert summary["provenance"]["inputs"]["tasks"] == f"{mod}:make_tasks"
    # 2 iterations, then resume to 3: the same final gain bit for bit
    assert (
        main(
            [
                "train",
                "--tasks",
                f"{mod}:Holder.make",
                "--out",
                "part",
                "--iterations",
                "2",
                "--config",
                "c.toml",
            ]
        )
        == 0
    )
    assert main(["train", "--tasks", f"{mod}:make_tasks", "--out", "part", "--resume", *ARGS]) == 0
    K = [json.loads((tmp_path / d / "final_gain.json").read_text())["K"] for d in ("full", "part")]
    assert K[0] == K[1] and K[0] != [[0.0]]
    # the run report says what is missing instead of plotting absent diagnostics
    assert main(["report", "full", "-o", "full.md"]) == 0
    md = (tmp_path / "full.md").read_text()
    assert "model-free tasks (no exact diagnostics)" in md and "cost-ratio.png" not in md


def test_an_entry_point_returning_systems_is_the_builtin_run(mod: str, tmp_path: Path) -> None:
    (tmp_path / "c.toml").write_text(SMALL)
    assert main(["train", "--tasks", f"{mod}:paper", "--out", "a", *ARGS]) == 0
    assert main(["train", "paper-1x1", "--out", "b", *ARGS]) == 0
    ha, hb = ((tmp_path / d / "history.jsonl").read_text().splitlines() for d in ("a", "b"))
    strip = [{k: v for k, v in json.loads(x).items() if "seconds" not in k} for x in ha]
    assert strip == [{k: v for k, v in json.loads(x).items() if "seconds" not in k} for x in hb]
    assert "cost_ratio" in strip[0]
    Ka, Kb = (np.array(json.loads((tmp_path / d / "final_gain.json").read_text())["K"]) for d in ("a", "b"))
    assert np.array_equal(Ka, Kb)


@pytest.mark.parametrize(
    ("attr", "code", "message"),
    [
        ("", 64, "expected MODULE:FUNCTION"),
        ("nope", 64, "has no attribute 'nope'"),
        ("NOT_CALLABLE", 64, "'NOT_CALLABLE' is not callable (it is int)"),
        ("boom", 69, "boom() raised RuntimeError: no simulator licence"),
        ("mixed", 65, "task 'big' has (d, k) = (2, 1) but task 'plant0' has (1, 1)"),
        ("not_tasks", 65, "not_tasks() returned int: expected a sequence of tasks"),
        ("raising_task", 69, "task 'zero': rollout_costs raised ZeroDivisionError: division by zero"),
    ],
)
def test_a_bad_entry_point_or_task_is_one_error_line_with_its_exit_code(
    mod: str, attr: str, code: int, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = f"{mod}:{attr}" if attr else mod
    assert main(["train", "--tasks", spec, "--out", "o", "--iterations", "1"]) == code
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and message in err, err


def test_missing_module_and_argument_clashes_are_usage_errors(
    mod: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", "--tasks", "no_such_module_xyz:f", "--out", "o"]) == 64
    assert "no module named 'no_such_module_xyz'" in capsys.readouterr().err
    assert main(["train", "paper-1x1", "--tasks", f"{mod}:make_tasks", "--out", "o"]) == 64
    assert main(["train", "--out", "o"]) == 64
    assert "give either FILE|EXAMPLE or --tasks" in capsys.readouterr().err


def test_exact_methods_on_model_free_tasks_exit_65(mod: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--tasks", f"{mod}:make_tasks", "--out", "o", "--method", "maml"]) == 65
    assert (
        "method 'maml' needs the model of every task, but task 'plant0' has none" in capsys.readouterr().err
    )
