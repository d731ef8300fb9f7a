"""The CLI skeleton in-process: examples, generate, show, the exit-code contract, atomic output."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from lqr_meta_analysis import examples, optimal_gain
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.generate import similar_systems
from lqr_meta_analysis.io import load_systems


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(err: str) -> None:
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, err


def test_examples_lists_every_example_with_dimensions(capsys):
    code, out, err = run(capsys, "examples")
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert len(lines) == len(examples.names())
    for line, name in zip(lines, examples.names(), strict=True):
        i = examples.info(name)
        assert line.split()[0] == name and f"({i.d}, {i.k})" in line and f"n={i.n}" in line


def test_generate_then_show(capsys, tmp_path):
    path = tmp_path / "g.json"
    code, out, err = run(
        capsys,
        "generate",
        "--dim",
        "3",
        "--inputs",
        "2",
        "--systems",
        "4",
        "--spread",
        "0.1",
        "--seed",
        "7",
        "-o",
        str(path),
    )
    assert code == 0 and err == "" and "wrote" in out
    S = load_systems(path)
    assert (S.d, S.k, len(S), S.name) == (3, 2, 4, "g")
    code, out, err = run(capsys, "show", str(path), "--json")
    assert code == 0
    doc = json.loads(out)
    assert (doc["d"], doc["k"], doc["n_systems"]) == (3, 2, 4)
    for row, s in zip(doc["systems"], S, strict=True):
        K, P = optimal_gain(s)
        assert row["optimal_cost"] == pytest.approx(np.trace(P @ s.Psi), rel=1e-14)
        assert row["optimal_gain_norm"] == pytest.approx(np.linalg.norm(K), rel=1e-14)
        assert row["open_loop_rho"] == pytest.approx(np.max(np.abs(np.linalg.eigvals(s.A))), rel=1e-14)
    # the same seed gives the same file
    run(
        capsys,
        "generate",
        "-d",
        "3",
        "-k",
        "2",
        "-n",
        "4",
        "--spread",
        "0.1",
        "--seed",
        "7",
        "-o",
        str(tmp_path / "h.json"),
    )
    assert (tmp_path / "h.json").read_text().replace('"h"', '"g"') == path.read_text()


def test_generate_unstable_nominal(capsys, tmp_path):
    """--no-rescale --nominal-rho 1.5: the nominal system has rho(A0) = 1.5 exactly and the set
    equals the library call with the same seed."""
    out = tmp_path / "u.json"
    code, _, _ = run(capsys, "generate", "-d", "3", "-k", "2", "-n", "4", "--seed", "7",
                     "--no-rescale", "--nominal-rho", "1.5", "-o", str(out))
    assert code == 0
    S = load_systems(out)
    assert abs(np.max(np.abs(np.linalg.eigvals(S[0].A))) - 1.5) < 1e-12
    ref = similar_systems(3, 2, 4, spread=0.25, rng=7, rho_max=None, nominal_rho=1.5)
    assert all(np.array_equal(a.A, b.A) and np.array_equal(a.B, b.B) for a, b in zip(S, ref, strict=True))


def test_show_example_table(capsys):
    code, out, err = run(capsys, "show", "paper-scalar-empty")
    assert code == 0
    lines = out.splitlines()
    assert lines[0] == "paper-scalar-empty: 2 systems, d = 1, k = 1"
    # S2: a = 1, b = -1, q = r = 1: P* = golden ratio, K* = -P*/(1 + P*) -> |K*| = 0.618034
    assert lines[3].split() == ["S2", "0.5", "1", "1.61803", "0.618034"]


def test_show_not_stabilizable_system(capsys, tmp_path):
    doc = {"format": "lqr-meta/systems", "version": 1, "systems": [{"A": [[2.0]], "B": [[0.0]]}]}
    (tmp_path / "u.json").write_text(json.dumps(doc))
    code, out, err = run(capsys, "show", str(tmp_path / "u.json"))
    assert code == 0 and "not stabilizable" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["generate", "--dim", "2", "--inputs", "1", "-o", "x.json", "--bogus"],
        ["generate", "--dim", "2", "--inputs", "1"],
        ["generate", "--dim", "two", "--inputs", "1", "-o", "x.json"],
        ["generate", "--dim", "2", "--inputs", "1", "--spread", "-1", "-o", "x.json"],
        ["generate", "--dim", "2", "--inputs", "1", "-o", "x.csv"],
        ["generate", "--dim", "2", "--inputs", "1", "--rho-max", "1.5", "-o", "x.json"],
        ["generate", "--dim", "2", "--inputs", "1", "--nominal-rho", "1.5", "-o", "x.json"],
        ["generate", "--dim", "2", "--inputs", "1", "--nominal-rho", "0", "--no-rescale", "-o", "x.json"],
        ["show", "not-an-example"],
        ["nosuchcommand"],
        [],
    ],
)
def test_bad_usage_exits_64(capsys, tmp_path, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *argv)
    assert code == 64
    if argv:
        assert_one_line_error(err)
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize(
    "content",
    [
        "{not json",
        json.dumps(
            {
                "format": "lqr-meta/systems",
                "version": 1,
                "systems": [{"A": [[0.5]], "B": [[1.0]], "Q": [[-1.0]]}],
            }
        ),
    ],
)
def test_bad_data_file_exits_65(capsys, tmp_path, content):
    path = tmp_path / "bad.json"
    path.write_text(content)
    code, out, err = run(capsys, "show", str(path))
    assert code == 65
    assert_one_line_error(err)
    assert str(path) in err


def test_missing_file_exits_66(capsys, tmp_path):
    code, out, err = run(capsys, "show", str(tmp_path / "missing.json"))
    assert code == 66
    assert_one_line_error(err)
    assert "missing.json" in err


@pytest.mark.parametrize(
    ("suffix", "target"),
    [(".json", "lqr_meta_analysis._core.atomic.os.fsync"), (".npz", "lqr_meta_analysis.io.np.savez")],
)
def test_crash_during_write_leaves_no_partial_file(capsys, tmp_path, monkeypatch, suffix, target):
    """A failure in the middle of writing (after the temporary file received data) leaves the
    previous file intact and no temporary file behind; Ctrl-C exits 130."""
    out = tmp_path / f"s{suffix}"
    out.write_bytes(b"previous content")

    def crash(fh, *args, **kwargs):
        os.write(fh if isinstance(fh, int) else fh.fileno(), b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(target, crash)
    code, _, err = run(capsys, "generate", "-d", "2", "-k", "1", "--seed", "1", "-o", str(out))
    assert code == 130 and err == "error: interrupted\n"
    assert out.read_bytes() == b"previous content"
    assert [p.name for p in tmp_path.iterdir()] == [out.name]
