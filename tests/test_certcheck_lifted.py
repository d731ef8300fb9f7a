"""The lifted coefficient-hull refutation (k >= 2) in the standalone checker: its polynomials
against two independent computations, ``check --certificate`` then ``verify`` on generated sets,
tampering and the size limit (above it, the package's proof stands without a file)."""

from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest
from _cert_helpers import rehash, verify_tampered

from lqr_meta_analysis.certify import standalone as certcheck
from lqr_meta_analysis.certify._coeff import closed_loop_coefficients
from lqr_meta_analysis.cli import main


def _exact(M) -> certcheck.Matrix:
    return [[Fraction(float(x)) for x in r] for r in np.atleast_2d(M)]


def _value(p: certcheck.Poly, x) -> float:
    return float(sum(float(v) * np.prod([x[i] for i in m]) for m, v in p.items()))


@pytest.mark.parametrize(("d", "k"), [(3, 2), (4, 2), (2, 3), (3, 1)])
def test_checker_polynomials_match_coeff_and_numpy(d, k):
    """``closed_loop_charpoly`` equals _coeff.py's inclusion-exclusion coefficients monomial by
    monomial, and ``np.poly(A - B K)`` at random gains."""
    rng = np.random.default_rng(10 * d + k)
    A, B = rng.standard_normal((d, d)), rng.standard_normal((d, k))
    p = certcheck.closed_loop_charpoly(_exact(A), _exact(B))
    assert p[0] == {(): 1}
    C = closed_loop_coefficients(A, B)
    for j in range(1, d + 1):
        want = {m: v[j - 1] for m, v in C.items() if v[j - 1]}
        assert p[j] == want
        assert all(len(m) <= min(j, k) for m in p[j])
    for _ in range(3):
        K = rng.standard_normal((k, d))
        got = [_value(q, K.ravel()) for q in p]
        np.testing.assert_allclose(got, np.poly(A - B @ K), rtol=1e-9, atol=1e-9)
    lam = certcheck.coeff_hull_polynomials(_exact(A), _exact(B))
    assert sum((lam[f"lambda_{j}"].get((), Fraction(0)) for j in range(d + 1)), Fraction(0)) == 1


@pytest.fixture(scope="module", params=[(3, 4, 3), (4, 5, 1)], ids=["d3k2", "d4k2"])
def lifted(request, tmp_path_factory):
    """A generated (d, 2) set refuted by the lifted coeff_hull LP, its check JSON and certificate."""
    d, n, seed = request.param
    tmp = tmp_path_factory.mktemp(f"lifted{d}")
    sys_path, cert, out = tmp / "g.json", tmp / "c.json", tmp / "check.json"
    assert main(["generate", "--dim", str(d), "--inputs", "2", "--systems", str(n), "--spread", "1",
                 "--no-rescale", "--nominal-rho", "1.5", "--seed", str(seed), "-o", str(sys_path)]) == 0
    assert main(["check", str(sys_path), "--quick", "--certificate", str(cert), "--json", str(out)]) == 1
    return sys_path, json.loads(out.read_text()), json.loads(cert.read_text())


def test_lifted_refutation_is_proved_and_verifies(lifted, tmp_path, capsys):
    sys_path, data, doc = lifted
    assert data["decided_by"] == "coeff_hull" and data["proof"]["verdict"] == "proved"
    assert doc["verdict"] == "proved" and doc["refutation"]["kind"] == "motzkin"
    rows = doc["refutation"]["rows"]
    assert {r["family"] for r in rows} == {"coeff_hull"} and all("f" in r for r in rows)
    assert len(rows) == len(data["refutation"]["multipliers"])
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["verify", str(path), str(sys_path)]) == 0
    assert capsys.readouterr().out.startswith(f"PROVED: no K stabilizes all {doc['systems']['n']} systems")


def _negate(doc):
    r = doc["refutation"]["rows"][1]
    r["multiplier"] = str(-Fraction(r["multiplier"]))


def _change_A(doc):
    i = doc["refutation"]["rows"][0]["system"]
    A = doc["systems"]["items"][i]["A"]
    A[0][1] = (float.fromhex(A[0][1]) + 0.125).hex()
    rehash(doc)


def _drop(doc):
    """Drop the system of the first row, its rows, and renumber the others."""
    i = doc["refutation"]["rows"][0]["system"]
    del doc["systems"]["items"][i]
    doc["systems"]["n"] -= 1
    rehash(doc)
    ref = doc["refutation"]
    ref["rows"] = [{**r, "system": r["system"] - (r["system"] > i)} for r in ref["rows"] if r["system"] != i]


@pytest.mark.parametrize(("tamper", "expect"), [
    (_negate, "NOT PROVED: refutation.rows[1]: multiplier -"),
    (_change_A, "NOT PROVED: refutation: sum_j y_j G_j != 0 (the coefficient of "),
    (_drop, "NOT PROVED: refutation: sum_j y_j G_j != 0 (the coefficient of "),
])
def test_tampered_lifted_certificates_fail(lifted, tmp_path, capsys, tamper, expect):
    assert verify_tampered(lifted[2], tamper, tmp_path, capsys).startswith(expect)


def test_size_limit_says_it_cannot_check(lifted, monkeypatch):
    _, _, doc = lifted
    monkeypatch.setattr(certcheck, "MAX_POLY_WORK", 1000)
    with pytest.raises(certcheck.NotProved, match="too large for this checker"):
        certcheck.check_certificate(doc)


def test_above_the_checker_limit_the_package_proof_stands_without_a_file(lifted, monkeypatch):
    from lqr_meta_analysis.certify import certify_common_stabilizer
    from lqr_meta_analysis.certify.certificate import NOT_CHECKABLE, prove_verdict
    from lqr_meta_analysis.io import load_systems

    sys_path, _, _ = lifted
    S = load_systems(sys_path)
    c = certify_common_stabilizer(S, methods=("coeff_hull",), prove=False)
    assert c.method == "coeff_hull"
    monkeypatch.setattr(certcheck, "MAX_POLY_WORK", 1000)
    proof = prove_verdict(S, c)
    assert proof is not None and proof.verdict == "proved" and proof.block is None
    assert "exceeds its limit 1000" in proof.reason and NOT_CHECKABLE in proof.reason
    assert "Motzkin multipliers re-checked exactly" in proof.reason


def test_standalone_script_checks_a_lifted_certificate_with_the_standard_library(lifted, tmp_path):
    """``python -I`` on a copy of certcheck.py: the polynomial path imports nothing else."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    _, _, doc = lifted
    shutil.copy(Path(certcheck.__file__), tmp_path / "certcheck.py")
    (tmp_path / "c.json").write_text(json.dumps(doc))
    (tmp_path / "probe.py").write_text(
        "import runpy, sys\nsys.argv = ['certcheck.py', 'c.json']\n"
        "try:\n    runpy.run_path('certcheck.py', run_name='__main__')\n"
        "except SystemExit:\n"
        "    bad = ('numpy', 'scipy', 'cvxpy', 'lqr_meta_analysis')\n"
        "    print('IMPORTED', sorted(m for m in bad if m in sys.modules))\n"
        "    raise\n")
    r = subprocess.run([sys.executable, "-I", "probe.py"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("PROVED: no K stabilizes all") and "IMPORTED []" in r.stdout
