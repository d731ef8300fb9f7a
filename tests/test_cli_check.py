"""Tests of ``lqr-meta check`` and ``lqr-meta audit``: exit codes, JSON, atomic output, provenance.

The JSON is validated with the schema validator of ``test_check.py`` and its numbers are
recomputed here from the input systems with numpy / scipy.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from test_check import validate_check_json

import lqr_meta_analysis
from lqr_meta_analysis import LQRSystem, SystemSet, examples, lqr, provenance
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.io import save_gain, save_systems

RHO_RTOL = 1e-12


def _rho(M):
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def stable_file(tmp_path_factory):
    """An open-loop stable set (K = 0 is a witness) written to a JSON file, and a zero gain file."""
    d = tmp_path_factory.mktemp("stable")
    S = SystemSet([
        LQRSystem([[0.6, 0.2], [0.0, 0.5]], [[1.0], [0.0]], name="a"),
        LQRSystem([[0.3, -0.4], [0.4, 0.3]], [[0.0], [1.0]], name="b"),
    ], name="stable-pair")
    save_systems(S, d / "stable.json")
    save_gain(np.zeros((1, 2)), d / "K0.json")
    save_gain(np.zeros((2, 2)), d / "K_wrong_shape.json")
    return S, d


@pytest.fixture(scope="module")
def certified_json(tmp_path_factory):
    out = tmp_path_factory.mktemp("check") / "paper-2x2.json"
    code = main(["check", "paper-2x2", "--quick", "--json", str(out)])
    return code, json.loads(out.read_text())


# -------------------------------------------------------------------------------------- exit 0


def test_certified_exit_0_and_json_rechecked(certified_json):
    code, d = certified_json
    assert code == 0
    assert validate_check_json(d) == []
    S = examples.load("paper-2x2")
    K = np.array(d["witness_gain"])
    for s, e in zip(S, d["systems"], strict=True):
        assert e["rho_at_witness"] == pytest.approx(_rho(s.A - s.B @ K), rel=RHO_RTOL)
        P = scipy.linalg.solve_discrete_are(s.A, s.B, s.Q, s.R)
        assert e["optimal_cost"] == pytest.approx(np.trace(P @ s.Psi), rel=1e-10)
        assert e["optimal_cost"] == pytest.approx(lqr.optimal_cost(s), rel=1e-14)
    assert d["max_spectral_radius"] == pytest.approx(max(_rho(s.A - s.B @ K) for s in S), rel=RHO_RTOL)


def test_certified_provenance_and_inputs(certified_json):
    _, d = certified_json
    p = d["provenance"]
    assert p["versions"]["numpy"] == np.__version__
    assert p["package_version"] == lqr_meta_analysis.__version__
    assert p["python"] == ".".join(map(str, sys.version_info[:3]))
    assert p["command"].startswith("lqr-meta check paper-2x2 ")
    assert "--quick" in p["command"]
    assert d["inputs"]["systems"] == "paper-2x2"
    assert d["inputs"]["sha256"] == provenance.sha256_systems(examples.load("paper-2x2"))
    assert d["inputs"]["seed"] == 0 and d["inputs"]["gain_file"] is None


def test_summary_first_line_and_numbers(capsys):
    code, out, _ = _run(["check", "paper-2x2", "--quick"], capsys)
    assert code == 0
    first = out.splitlines()[0]
    assert first.startswith("CERTIFIED (decided by zero_gain, witness from search; proved exactly)")
    assert "witness gain K (2 x 2)" in out and "recommended: r = " in out and "J*" in out
    # the J* column shows the optimal costs to 6 significant digits
    for s in examples.load("paper-2x2"):
        assert f"{lqr.optimal_cost(s):.6g}" in out


def test_file_input_hash_and_zero_gain(stable_file, tmp_path, capsys):
    S, d = stable_file
    out = tmp_path / "c.json"
    code, _, _ = _run(["check", str(d / "stable.json"), "--gain", str(d / "K0.json"), "--quick",
                       "--json", str(out)], capsys)
    assert code == 0
    data = json.loads(out.read_text())
    assert validate_check_json(data) == []
    assert data["inputs"]["sha256"] == hashlib.sha256((d / "stable.json").read_bytes()).hexdigest()
    assert data["inputs"]["sha256_canonical"] == provenance.sha256_systems(S)
    assert data["inputs"]["gain_file"] == str(d / "K0.json")
    assert data["candidate_gain"]["stabilizing_all"] is True
    assert data["candidate_gain"]["rho"] == pytest.approx([_rho(s.A) for s in S], rel=RHO_RTOL)


def test_destabilizing_gain_is_not_an_error(tmp_path, capsys):
    save_gain(5.0 * np.eye(2), tmp_path / "Kbad.json")
    out = tmp_path / "c.json"
    code, stdout, _ = _run(["check", "paper-2x2", "--quick", "--gain", str(tmp_path / "Kbad.json"),
                            "--json", str(out)], capsys)
    data = json.loads(out.read_text())
    assert code == 0 and data["verdict"] == "certified"
    assert data["candidate_gain"]["stabilizing_all"] is False
    assert "given gain: the given gain does not stabilize" in stdout


# -------------------------------------------------------------------------------------- exit 1, 2


def test_refuted_exit_1(tmp_path, capsys):
    out = tmp_path / "r.json"
    code, stdout, _ = _run(["check", "paper-scalar-empty", "--json", str(out)], capsys)
    assert code == 1
    assert stdout.splitlines()[0].startswith("REFUTED (decided by slab_lp; proved exactly)")
    data = json.loads(out.read_text())
    assert validate_check_json(data) == []
    assert data["refutation"]["method"] == "slab_lp"


def test_inconclusive_exit_2(tmp_path, capsys):
    """``--methods pbh``: PBH is only a necessary condition, so it cannot decide paper-2x2
    (also the default SYSTEMS)."""
    out = tmp_path / "i.json"
    code, stdout, _ = _run(["check", "--methods", "pbh", "--json", str(out)], capsys)
    assert code == 2
    assert stdout.splitlines()[0].startswith("INCONCLUSIVE (no method decided; tried pbh)")
    data = json.loads(out.read_text())
    assert validate_check_json(data) == []
    assert data["verdict"] == "inconclusive" and data["inputs"]["methods"] == ["pbh"]
    assert data["inputs"]["systems"] == "paper-2x2"


# -------------------------------------------------------------------------------------- 64 / 65 / 66


@pytest.mark.parametrize(
    "argv",
    [
        ["check", "--bogus"],
        ["check", "no-such-example"],
        ["check", "paper-2x2", "--eta", "-1"],
        ["check", "paper-2x2", "--methods", "nope"],
        ["check", "paper-2x2", "--report", "out.txt"],
        ["audit", "paper-2x2"],  # --gain is required
    ],
    ids=["unknown-option", "unknown-example", "negative-eta", "unknown-method", "report-suffix",
         "audit-no-gain"],
)
def test_usage_errors_exit_64(argv, capsys):
    code, _, err = _run(argv, capsys)
    assert code == 64
    assert err.startswith("error: ")


@pytest.mark.parametrize("command", ["check", "audit"])
def test_report_unavailable_exit_64(command, monkeypatch, stable_file, tmp_path, capsys):
    _, d = stable_file
    monkeypatch.setitem(sys.modules, "lqr_meta_analysis.report", None)
    monkeypatch.delattr(lqr_meta_analysis, "report", raising=False)
    out = tmp_path / "r.json"
    argv = [command, str(d / "stable.json"), "--gain", str(d / "K0.json"), "--json", str(out),
            "--report", str(tmp_path / "r.html")]
    code, stdout, err = _run(argv, capsys)
    assert code == 64
    assert "reports not available" in err
    assert stdout == "" and not out.exists()  # refused before any work


def test_report_is_rendered_from_the_json(monkeypatch, tmp_path, capsys):
    import types

    seen = {}
    fake = types.ModuleType("lqr_meta_analysis.report")
    fake.render_check = lambda result, path: seen.update(result=result, path=Path(path))
    monkeypatch.setitem(sys.modules, "lqr_meta_analysis.report", fake)
    monkeypatch.setattr(lqr_meta_analysis, "report", fake, raising=False)
    out = tmp_path / "r.json"
    code, _, _ = _run(["check", "paper-scalar-empty", "--json", str(out), "--report", str(tmp_path / "r.md")],
                      capsys)
    assert code == 1
    assert seen["path"] == tmp_path / "r.md"
    assert seen["result"] == json.loads(out.read_text())


def test_bad_gain_shape_exit_65(stable_file, capsys):
    _, d = stable_file
    code, _, err = _run(["check", str(d / "stable.json"), "--gain", str(d / "K_wrong_shape.json")], capsys)
    assert code == 65
    assert "(2, 2)" in err and "(1, 2)" in err


def test_malformed_systems_file_exit_65(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "lqr-meta/systems", "version": 1, '
                   '"systems": [{"A": [[1, 2], [3]], "B": [[1]]}]}')
    code, _, err = _run(["check", str(bad)], capsys)
    assert code == 65
    assert "bad.json" in err


def test_missing_systems_file_exit_66(tmp_path, capsys):
    code, _, err = _run(["check", str(tmp_path / "missing.json")], capsys)
    assert code == 66
    assert "missing.json" in err


def test_missing_gain_file_exit_66(tmp_path, capsys):
    code, _, err = _run(["check", "paper-2x2", "--gain", str(tmp_path / "K.json")], capsys)
    assert code == 66
    assert "K.json" in err


# -------------------------------------------------------------------------------------- atomic output


def test_interrupted_write_leaves_no_partial_file(monkeypatch, tmp_path, capsys):
    """Ctrl-C while the JSON is being written: exit 130, the old file untouched, no temp file left."""
    import lqr_meta_analysis._core.atomic as atomic

    target = tmp_path / "out.json"
    target.write_text("old content")

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic.os, "replace", interrupted)
    code, _, err = _run(["check", "paper-scalar-empty", "--json", str(target)], capsys)
    assert code == 130
    assert target.read_text() == "old content"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_interrupted_check_writes_nothing(monkeypatch, tmp_path, capsys):
    from lqr_meta_analysis.certify import meta_learnability as check_mod

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(check_mod, "check_meta_learnability", interrupted)
    target = tmp_path / "out.json"
    code, _, _ = _run(["check", "paper-scalar-empty", "--json", str(target)], capsys)
    assert code == 130
    assert list(tmp_path.iterdir()) == []


# -------------------------------------------------------------------------------------- audit


def test_audit_exit_0_json(stable_file, tmp_path, capsys):
    S, d = stable_file
    out = tmp_path / "a.json"
    code, stdout, _ = _run(["audit", str(d / "stable.json"), "--gain", str(d / "K0.json"),
                            "--json", str(out)],
                           capsys)
    assert code == 0
    assert stdout.startswith("AUDIT: the gain stabilizes all 2 systems")
    data = json.loads(out.read_text())
    assert data["format"] == "lqr-meta/audit" and data["version"] == 1
    assert data["provenance"]["command"].startswith("lqr-meta audit ")
    assert data["inputs"]["sha256"] == hashlib.sha256((d / "stable.json").read_bytes()).hexdigest()
    assert data["all_stabilizing"] is True and data["failing_systems"] == []
    for s, row in zip(S, data["per_system"], strict=True):
        P = scipy.linalg.solve_discrete_are(s.A, s.B, s.Q, s.R)
        assert row["J_star"] == pytest.approx(np.trace(P @ s.Psi), rel=1e-10)
        Sigma = scipy.linalg.solve_discrete_lyapunov(s.A, s.Psi)  # K = 0
        assert row["J"] == pytest.approx(np.trace(s.Q @ Sigma), rel=1e-9)
        assert row["J_star_lower_bound"] <= row["J_star"] * (1 + 1e-12)
        assert row["rho"] == pytest.approx(_rho(s.A), rel=RHO_RTOL)
    assert data["max_spectral_radius"] == pytest.approx(max(_rho(s.A) for s in S), rel=RHO_RTOL)
    # the paper's ratio sum p_i (J_i - J_i*) / sum p_i J_i* from the independently checked rows
    J = np.array([r["J"] for r in data["per_system"]])
    Js = np.array([r["J_star"] for r in data["per_system"]])
    assert data["ratio_before"] == pytest.approx(S.weights @ (J - Js) / (S.weights @ Js), rel=1e-12)


def test_audit_adapted_gain_failure_is_not_a_failing_system(stable_file, tmp_path, capsys):
    """K = 0 stabilizes both systems, but eta = 1 makes both adapted gains unstable (rho of
    A - B (K - eta grad J(K)) recomputed here): ``failing_systems`` lists only systems that K
    itself does not stabilize, so it is empty, and the ratio after adaptation is null."""
    S, d = stable_file
    out = tmp_path / "a.json"
    code, _, _ = _run(["audit", str(d / "stable.json"), "--gain", str(d / "K0.json"), "--eta", "1",
                       "--json", str(out)], capsys)
    assert code == 0
    data = json.loads(out.read_text())
    K = np.zeros((1, 2))
    for s, row in zip(S, data["per_system"], strict=True):
        Ka = K - 1.0 * lqr.gradient(s, K)
        assert row["rho_adapted"] == pytest.approx(_rho(s.A - s.B @ Ka), rel=RHO_RTOL)
        assert row["rho_adapted"] > 1
        assert row["status"] == "adapted-not-stabilizing"
    assert data["failing_systems"] == [] and data["all_stabilizing"] is True
    assert data["ratio_before"] is not None and data["ratio_after"] is None


def test_audit_destabilizing_gain_exit_0_reported(tmp_path, capsys):
    save_gain([[5.0, 0.0], [0.0, 5.0]], tmp_path / "Kbad.json")
    out = tmp_path / "a.json"
    code, stdout, _ = _run(["audit", "paper-2x2", "--gain", str(tmp_path / "Kbad.json"),
                            "--json", str(out)], capsys)
    assert code == 0
    data = json.loads(out.read_text())
    S = examples.load("paper-2x2")
    K = 5.0 * np.eye(2)
    failing = [s.label for s in S if _rho(s.A - s.B @ K) >= 1]
    assert failing
    assert data["failing_systems"] == failing and data["all_stabilizing"] is False
    assert "does NOT stabilize" in stdout.splitlines()[0]
    assert data["ratio_before"] is None
    assert data["max_spectral_radius"] == pytest.approx(max(_rho(s.A - s.B @ K) for s in S), rel=RHO_RTOL)
    rho = [_rho(s.A - s.B @ K) for s in S]
    assert [r["rho"] for r in data["per_system"]] == pytest.approx(rho, rel=RHO_RTOL)


# -------------------------------------------------------------------------------------- console script


@pytest.mark.slow
def test_console_script_outside_source_tree(tmp_path):
    """The installed ``lqr-meta`` works from another folder (package data found), and is fast."""
    exe = Path(sys.executable).with_name("lqr-meta")
    if not exe.exists():
        pytest.skip("console script not installed next to the interpreter")
    env = {**os.environ, "PYTHONWARNINGS": "error"}
    t0 = time.perf_counter()
    proc = subprocess.run([str(exe), "check", "paper-2x2", "--json", "out.json"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("CERTIFIED")
    data = json.loads((tmp_path / "out.json").read_text())
    assert validate_check_json(data) == []
    assert data["provenance"]["command"] == "lqr-meta check paper-2x2 --json out.json"
    assert data["counterexample_search"] is not None  # full check, not --quick
    assert wall < 30  # generous: the 3 s target is measured by experiments/bench_cli_check.py


def test_gain_summary_warns_when_eta_exceeds_the_limit_at_the_gain(tmp_path, capsys):
    """paper-1x1 at K0 = 0.5: the certified inner-step limit there (min over systems of the exact
    t* along -grad J_i and of the perturbed-gain bound) is below 1e-5 but above 1e-6, so the
    summary warns for --eta 1e-5 and not for --eta 1e-6; the limit shown is the JSON's."""
    save_gain([[0.5]], tmp_path / "K0.json")
    argv = ["check", "paper-1x1", "--quick", "--gain", str(tmp_path / "K0.json")]
    js = tmp_path / "c.json"
    assert main([*argv, "--json", str(js)]) == 0
    out = capsys.readouterr().out
    eta_max = json.loads(js.read_text())["at_gain"]["lemma1"]["step_sizes"]["eta_max"]
    assert 1e-6 < eta_max < 1e-5
    assert f"WARNING: eta = 1e-05 is not below the certified limit {eta_max:.4g} at the given gain" in out
    assert main([*argv, "--eta", "1e-6"]) == 0
    assert "WARNING" not in capsys.readouterr().out


def test_closed_stdout_still_writes_the_files(tmp_path):
    """``lqr-meta check X --json J | true``: the reader has quit before anything is printed; the JSON and the
    certificate are written anyway and no traceback or error line is printed."""
    import subprocess
    import sys

    out, cert = tmp_path / "c.json", tmp_path / "cert.json"
    cmd = (f"{sys.executable!r} -m lqr_meta_analysis.cli check paper-1x1 --quick --json {str(out)!r} "
           f"--certificate {str(cert)!r} | true")
    proc = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True, timeout=300)
    assert out.is_file() and cert.is_file(), proc.stderr
    assert "Traceback" not in proc.stderr and "error:" not in proc.stderr
    assert proc.returncode in (0, 141)
