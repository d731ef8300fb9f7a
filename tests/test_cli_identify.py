"""``lqr-meta identify --tasks`` and ``lqr-meta check --tasks``: files, verdicts, error contract."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from lqr_meta_analysis import examples
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.io import load_identified, load_systems, save_gain

PLANTS = '''
import lqr_meta_analysis as lm
from lqr_meta_analysis.tasks.protocol import RolloutCosts
import numpy as np


def tasks():
    return list(lm.examples.load("paper-1x1"))


def empty_pair():
    return list(lm.examples.load("paper-scalar-empty"))


def broken():
    raise RuntimeError("no simulator here")


class CostsOnly:
    name, d, k = "opaque", 1, 1

    def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):
        n = K.shape[0]
        return RolloutCosts(np.zeros(n), np.zeros(n, bool), np.zeros(n), horizon)


def costs_only():
    return [CostsOnly()]


not_tasks = 42
'''


@pytest.fixture
def plants(tmp_path, monkeypatch):
    (tmp_path / "cli_plants.py").write_text(PLANTS)
    monkeypatch.chdir(tmp_path)
    yield tmp_path
    sys.modules.pop("cli_plants", None)


def test_identify_writes_identified_set(plants, capsys):
    out = plants / "id.json"
    code = main(["identify", "--tasks", "cli_plants:tasks", "-o", str(out), "--samples", "50"])
    stdout = capsys.readouterr().out
    assert code == 0 and "probability >= 0.95" in stdout
    S, recs = load_identified(out)
    true = examples.load("paper-1x1")
    assert S.names == true.names and all(r is not None for r in recs)
    for s, t, r in zip(S, true, recs, strict=True):
        assert r.samples == 50 * 20 and r.confidence == pytest.approx(1 - 0.05 / 5)
        assert np.linalg.norm(np.hstack([s.A - t.A, s.B - t.B]), 2) <= r.eps
    assert main(["show", str(out)]) == 0  # every other command reads it


def test_check_tasks_certifies_with_confidence(plants, capsys):
    js = plants / "rc.json"
    code = main(["check", "--tasks", "cli_plants:tasks", "--json", str(js), "--confidence", "0.9"])
    stdout = capsys.readouterr().out
    assert code == 0 and stdout.startswith("CERTIFIED")
    data = json.loads(js.read_text())
    assert data["format"] == "lqr-meta/robust-check" and data["result"]["confidence"] == pytest.approx(0.9)
    K = np.array(data["result"]["K"])
    for s in examples.load("paper-1x1"):
        assert abs(s.A[0, 0] - s.B[0, 0] * K[0, 0]) < 1
    m = data["result"]["margins"][0]
    assert m["margin"] == pytest.approx(1 - m["eps"] * m["hinf"])


def test_check_tasks_refuted_models(plants, capsys):
    code = main(["check", "--tasks", "cli_plants:empty_pair", "--samples", "50", "--horizon", "3"])
    out = capsys.readouterr().out
    assert code == 1 and out.startswith("REFUTED") and "identified models only" in out


@pytest.mark.parametrize(
    ("argv", "code", "message"),
    [
        (["identify", "--tasks", "cli_plants", "-o", "x.json"], 64, "expected MODULE:FUNCTION"),
        (["identify", "--tasks", "nowhere:tasks", "-o", "x.json"], 64, "no module named 'nowhere'"),
        (["identify", "--tasks", "cli_plants:nope", "-o", "x.json"], 64, "no attribute 'nope'"),
        (["identify", "--tasks", "cli_plants:broken", "-o", "x.json"], 69, "broken() raised RuntimeError"),
        (["identify", "--tasks", "cli_plants:not_tasks", "-o", "x.json"], 64, "is not callable"),
        (["identify", "--tasks", "cli_plants:costs_only", "-o", "x.json"], 69, "no rollout_trajectories"),
        (["identify", "--tasks", "cli_plants:tasks", "-o", "x.npz"], 64, "need a .json"),
        (["identify", "--tasks", "cli_plants:tasks", "-o", "x.json", "--input-noise", "0"], 64, "> 0"),
        (["check", "paper-1x1", "--tasks", "cli_plants:tasks"], 64, "not both"),
        (["check", "--tasks", "cli_plants:tasks", "--confidence", "1"], 64, "in (0, 1)"),
    ],
)
def test_errors(plants, capsys, argv, code, message):
    assert main(argv) == code
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (plants / "x.json").exists()


def test_check_tasks_given_gain_verdict(plants, capsys):
    """A destabilizing gain for paper-1x1 is refuted with the confidence of one system's bound."""
    save_gain(np.array([[40.0]]), plants / "K.json")
    argv = ["check", "--tasks", "cli_plants:tasks", "--gain", str(plants / "K.json"), "--samples", "50"]
    code = main([*argv, "--json", str(plants / "rc.json")])
    out = capsys.readouterr().out
    given = json.loads((plants / "rc.json").read_text())["result"]["given"]
    assert code in (0, 2) and "given gain: REFUTED" in out
    assert given["status"] == "refuted" and given["confidence"] == pytest.approx(0.99)
    true = {s.label: s for s in examples.load("paper-1x1")}
    for name in given["refuted_systems"]:
        s = true[name]
        assert abs(s.A[0, 0] - s.B[0, 0] * 40.0) > 1


def test_gain_file_shape_error(plants, capsys):
    save_gain(np.zeros((2, 2)), plants / "K.json")
    assert main(["check", "--tasks", "cli_plants:tasks", "--gain", str(plants / "K.json")]) == 65
    assert "shape (2, 2)" in capsys.readouterr().err


def test_identified_file_is_a_systems_file(plants):
    out = plants / "id.json"
    assert main(["identify", "--tasks", "cli_plants:tasks", "-o", str(out), "--samples", "20"]) == 0
    assert len(load_systems(out)) == 5
