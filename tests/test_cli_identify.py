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
    assert data["format"] == "lqr-meta/robust-check" and data["version"] == 2
    result = data["result"]
    assert result["confidence"] == pytest.approx(0.9) and result["decided_by"] == "ellipsoid_synthesis"
    assert "consistent with the data at confidence 0.9" in result["covers"]
    K = np.array(result["K"])
    for s in examples.load("paper-1x1"):
        assert abs(s.A[0, 0] - s.B[0, 0] * K[0, 0]) < 1
    lmi = result["methods"]["ellipsoid_synthesis"]
    assert lmi["proof"]["proved"] and all(m["ok"] and m["margin"] > 0 for m in lmi["margins"])
    assert result["methods"]["small_gain"]["status"] == "skipped"
    # the identified ellipsoids are inside the small-gain balls: radius <= eps
    for m, r in zip(result["models"], data["identification"]["systems"], strict=True):
        assert m["ball_radius"] <= r["eps"] * (1 + 1e-9)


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
    assert code in (0, 2) and "given gain (small_gain): REFUTED" in out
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


def test_check_tasks_certificate_verifies_and_tampering_fails(plants, capsys):
    """``check --tasks --certificate`` writes the data certificate; ``verify`` proves it, against
    the identified file too, and rejects a tampered K, multiplier, W or C with one line."""
    import copy

    cert = plants / "cert.json"
    argv = ["check", "--tasks", "cli_plants:tasks", "--samples", "40", "--certificate", str(cert)]
    assert main(argv) == 0
    capsys.readouterr()
    doc = json.loads(cert.read_text())
    assert doc["claim"] == "robust_stabilizer" and doc["robust"]["method"] == "ellipsoid_synthesis"
    assert main(["verify", str(cert)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("PROVED: K stabilizes every [A, B] with") and "5 model sets" in out
    ident = plants / "id.json"  # the same identification (same seed and options) as a systems file
    assert main(["identify", "--tasks", "cli_plants:tasks", "--samples", "40", "-o", str(ident)]) == 0
    capsys.readouterr()
    assert main(["verify", str(cert), str(ident)]) == 0
    capsys.readouterr()

    def tampered(edit) -> str:
        t = copy.deepcopy(doc)
        edit(t)
        path = plants / "t.json"
        path.write_text(json.dumps(t))
        assert main(["verify", str(path)]) == 1
        out = capsys.readouterr().out
        assert out.count("\n") == 1 and out.startswith("NOT PROVED: ")
        return out

    K = float(doc["robust"]["K"][0][0].split("/")[0]) / float(doc["robust"]["K"][0][0].split("/")[1])
    assert "> 0 fails" in tampered(lambda t: t["robust"]["K"].__setitem__(0, [str(4 * K)]))
    assert "> 0 fails" in tampered(lambda t: t["robust"]["mu"].__setitem__(2, "0"))
    bigger = 1e6.hex()
    assert "sha256" in tampered(lambda t: t["models"]["items"][1]["C"].__setitem__(0, [bigger]))
    assert "sha256" in tampered(lambda t: t["models"]["items"][0]["W"][0].__setitem__(0, 1.0.hex()))


def test_identify_says_why_rollouts_look_nonlinear(plants, capsys):
    """Open-loop unstable plants excited at K = 0 grow: the warning says to pass --excite-gain."""
    (plants / "unstable.py").write_text(
        "import lqr_meta_analysis as lm\n"
        "def tasks():\n"
        "    A, B = [[1.3, 0.1], [0.0, 1.2]], [[0.0], [1.0]]\n"
        "    return [lm.LQRSystem(A, B, name=f'U{i}') for i in range(2)]\n"
    )
    try:
        assert main(["identify", "--tasks", "unstable:tasks", "-o", str(plants / "u.json"),
                     "--horizon", "40"]) == 0
    finally:
        sys.modules.pop("unstable", None)
    err = capsys.readouterr().err
    assert err.count("the rollouts grow under K = 0") == 2 and "--excite-gain" in err
