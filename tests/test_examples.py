"""Bundled examples: contents as documented, and regeneration reproduces the committed files."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from lqr_meta_analysis import examples, optimal_gain, spectral_radius
from lqr_meta_analysis.io import systems_from_dict

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "lqr_meta_analysis" / "examples" / "data"


def _make_examples():
    spec = importlib.util.spec_from_file_location("make_examples", ROOT / "experiments" / "make_examples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", examples.names())
def test_example_loads_with_documented_dimensions(name):
    S = examples.load(name)
    info = examples.info(name)
    assert (S.d, S.k, len(S)) == (info.d, info.k, info.n)
    assert S.name == name
    assert examples.describe(name) == info.description


def test_every_data_file_is_listed():
    assert sorted(p.stem for p in DATA.glob("*.json")) == sorted(examples.names())


def test_unknown_example():
    with pytest.raises(ValueError, match="unknown example 'nope'; bundled examples: paper-1x1"):
        examples.load("nope")


def test_paper_scalar_empty_is_as_stated():
    """Section V: A1 = 3, B1 = 4, A2 = 1, B2 = -1; stabilizing intervals (1/2, 1) and (-2, 0)."""
    S = examples.load("paper-scalar-empty")
    assert [(s.A.tolist(), s.B.tolist()) for s in S] == [([[3.0]], [[4.0]]), ([[1.0]], [[-1.0]])]
    for s in S:
        for M in (s.Q, s.R, s.Psi, s.Sigma0):
            assert M.tolist() == [[1.0]]
    s1, s2 = S
    for K, ok1, ok2 in (
        (0.5, False, False),
        (0.51, True, False),
        (0.99, True, False),
        (1.0, False, False),
        (-0.01, False, True),
        (-1.99, False, True),
        (-2.0, False, False),
    ):
        assert (spectral_radius(s1, [[K]]) < 1, spectral_radius(s2, [[K]]) < 1) == (ok1, ok2), K


@pytest.mark.parametrize("name", ["paper-1x1", "paper-2x2", "paper-20x10"])
def test_paper_sets_are_open_loop_stable_and_follow_the_recipe(name):
    S = examples.load(name)
    for s in S:
        assert np.max(np.abs(np.linalg.eigvals(s.A))) <= 0.9 + 1e-12  # rho_max = 0.9
        for M in (s.Q, s.R, s.Psi):
            assert np.linalg.eigvalsh(M)[0] >= 0.1 - 1e-12  # eigenvalue floor 0.1
        np.testing.assert_array_equal(s.Sigma0, np.eye(S.d))


def test_boeing747_as_published():
    s = examples.load("boeing747")[0]
    np.testing.assert_array_equal(
        s.A,
        [
            [0.99, 0.03, -0.02, -0.32],
            [0.01, 0.47, 4.7, 0.0],
            [0.02, -0.06, 0.40, 0.0],
            [0.01, -0.04, 0.72, 0.99],
        ],
    )
    np.testing.assert_array_equal(s.B, [[0.01, 0.99], [-3.44, 1.66], [-0.83, 0.44], [-0.47, 0.25]])
    np.testing.assert_array_equal(s.Psi, 0.05 * np.eye(4))
    np.testing.assert_array_equal(s.Q, np.eye(4))
    np.testing.assert_array_equal(s.R, np.eye(2))
    # lightly damped but stable open loop (two complex pairs of moduli 0.684 and 0.993)
    assert spectral_radius(s, np.zeros((2, 4))) == pytest.approx(0.9926108, abs=1e-7)


def test_boeing747_family_shares_zero_structure_and_has_a_common_stabilizer():
    S = examples.load("boeing747-family")
    base = examples.load("boeing747")[0]
    for s in S:
        np.testing.assert_array_equal(s.A == 0, base.A == 0)
        np.testing.assert_array_equal(s.Psi, base.Psi)
        assert np.max(np.abs(s.A / np.where(base.A == 0, 1, base.A) - (base.A != 0))) < 0.25  # 5 sigma of 5 %
    np.testing.assert_array_equal(S[0].A, base.A)
    K3, _ = optimal_gain(S[3])  # the open-loop unstable variant's optimal gain stabilizes all five
    assert spectral_radius(S[3], np.zeros((2, 4))) > 1
    assert max(spectral_radius(s, K3) for s in S) < 0.95


#: Eigen-clipping (nearest_spd) differs by rounding across LAPACK kernels: OpenBLAS 0.3.31 on a
#: Haswell kernel gives paper-20x10 Psi entries 1.8e-15 (3 ulps of 0.6) from the committed
#: files, written on another machine; 1e-14 of the largest entry is ~20 ulps, far below any
#: change of the generator.
REGEN_ATOL = 1e-14


def test_regeneration_reproduces_committed_files(tmp_path):
    """experiments/make_examples.py rerun into a temporary folder gives the committed files
    (every number to 1e-15 relative, names and structure equal): the examples never drift.
    If this fails after a numpy upgrade, numpy changed its random streams: the committed files
    stay canonical (they are what every result refers to); do not regenerate them silently."""
    assert _make_examples().main(["--out", str(tmp_path)]) == 0
    for name in examples.names():
        new = json.loads((tmp_path / f"{name}.json").read_text())
        old = json.loads((DATA / f"{name}.json").read_text())
        S_new, S_old = systems_from_dict(new), systems_from_dict(old)
        assert S_new.names == S_old.names and S_new.name == S_old.name
        for a, b in zip(S_new, S_old, strict=True):
            for f in ("A", "B", "Q", "R", "Psi", "Sigma0"):
                M = getattr(b, f)
                np.testing.assert_allclose(getattr(a, f), M, rtol=1e-15, atol=REGEN_ATOL * np.abs(M).max())
        np.testing.assert_allclose(S_new.weights, S_old.weights, rtol=1e-15)


def test_every_example_states_its_source_and_license():
    for name in examples.names():
        i = examples.info(name)
        assert i.source and i.license, name
        assert bool(i.provenance) is name.startswith("compleib-"), name  # copied data carry a record


def test_task_families_match_their_tasks():
    from lqr_meta_analysis.examples import lagged_pendulum

    fams = {f.entry: f for f in examples.task_families()}
    assert list(fams) == [
        "lqr_meta_analysis.examples.pendulum:tasks",
        "lqr_meta_analysis.examples.lagged_pendulum:tasks",
        "lqr_meta_analysis.examples.magnetic_bearing:tasks",
    ]
    f = fams["lqr_meta_analysis.examples.lagged_pendulum:tasks"]
    train, held = lagged_pendulum.tasks(), lagged_pendulum.heldout()
    assert (f.d, f.k, f.n, f.n_heldout) == (train[0].d, train[0].k, len(train), len(held))
    assert f.heldout == "lqr_meta_analysis.examples.lagged_pendulum:heldout" and f.requires is None
    g = fams["lqr_meta_analysis.examples.pendulum:tasks"]
    assert (g.d, g.k, g.requires) == (2, 1, "gymnasium")


def test_cli_examples_json_lists_everything(capsys):
    from lqr_meta_analysis.cli import main

    assert main(["examples", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["format"], doc["version"]) == ("lqr-meta/examples", 1)
    assert [e["name"] for e in doc["examples"]] == examples.names()
    for e in doc["examples"]:
        S = examples.load(e["name"])
        assert (e["d"], e["k"], e["n_systems"]) == (S.d, S.k, len(S))
        assert e["license"] == examples.info(e["name"]).license
    wec = next(e for e in doc["examples"] if e["name"] == "compleib-wec")
    assert wec["provenance"]["commit"] == "33dce0f47b42db9d8ab90750cb3da0bd8c5da907"
    assert [f["entry"].split(":")[0] for f in doc["task_families"]] == [
        "lqr_meta_analysis.examples.pendulum",
        "lqr_meta_analysis.examples.lagged_pendulum",
        "lqr_meta_analysis.examples.magnetic_bearing",
    ]


def test_cli_examples_long_and_usage(capsys):
    from lqr_meta_analysis.cli import main

    assert main(["examples", "--long"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert sum(line.strip().startswith("source: ") for line in out) == len(examples.names())
    assert sum(line.strip().startswith("license: ") for line in out) == len(examples.names())
    assert any("lqr_meta_analysis.examples.lagged_pendulum:tasks  (3, 1)  n=5" in line for line in out)
    assert main(["examples", "--json", "--long"]) == 64
    assert "not allowed with argument" in capsys.readouterr().err
