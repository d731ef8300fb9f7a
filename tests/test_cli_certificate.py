"""``lqr-meta check --certificate`` then ``lqr-meta verify`` on every bundled example, and
certificates written by the CLI that were tampered with."""

from __future__ import annotations

import json
from fractions import Fraction

import pytest
from _cert_helpers import rehash

from lqr_meta_analysis import examples
from lqr_meta_analysis.cli import main

#: Documented exit status of ``check`` per bundled example (0 certified, 1 refuted).
CHECK_EXIT = {"paper-1x1": 0, "paper-2x2": 0, "paper-scalar-empty": 1, "boeing747": 0, "boeing747-family": 0,
              "paper-20x10": 0, "compleib-wec": 0, "compleib-ac-transport": 0, "compleib-ac-transport3": 1}
SLOW = {"paper-20x10", "compleib-wec"}


def test_every_bundled_example_has_a_documented_check_outcome():
    assert set(CHECK_EXIT) == set(examples.names())


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n
                                  for n in examples.names()])
def test_check_certificate_then_verify(name, tmp_path, capsys):
    cert, out = tmp_path / "c.json", tmp_path / "check.json"
    code = main(["check", name, "--quick", "--certificate", str(cert), "--json", str(out)])
    assert code == CHECK_EXIT[name]
    first = capsys.readouterr().out.splitlines()[0]
    assert "; proved exactly)" in first
    data = json.loads(out.read_text())
    assert data["proof"]["verdict"] == "proved"
    doc = json.loads(cert.read_text())
    assert doc["verdict"] == "proved" and doc["systems"]["n"] == len(examples.load(name))
    assert main(["verify", str(cert), name]) == 0
    assert capsys.readouterr().out.startswith("PROVED: ")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    for name in ("paper-2x2", "paper-scalar-empty"):
        assert main(["check", name, "--quick", "--certificate", str(d / f"{name}.json")]) in (0, 1)
    return d


def _p_entry(doc):
    P = doc["stabilizer"]["P"][2]
    P[1][1] = str(Fraction(P[1][1]) / 1000)


def _k_nudge(doc):
    doc["stabilizer"]["K"] = [[str(Fraction(x) + 3) for x in r] for r in doc["stabilizer"]["K"]]


def _data(doc):
    doc["systems"]["items"][1]["A"][1][0] = (0.75).hex()


def _data_rehashed(doc):
    doc["systems"]["items"][1]["A"][0][0] = (1.5).hex()
    rehash(doc)


def _drop(doc):
    del doc["systems"]["items"][0]
    del doc["stabilizer"]["P"][0]
    rehash(doc)


def _negate(doc):
    r = doc["refutation"]["rows"][1]
    r["multiplier"] = str(-Fraction(r["multiplier"]))


@pytest.mark.parametrize(("name", "tamper", "expect"), [
    ("paper-2x2", _p_entry, "NOT PROVED: system 2 ('S2'): "),
    ("paper-2x2", _k_nudge, "NOT PROVED: system "),
    ("paper-2x2", _data, "NOT PROVED: the systems data do not match their sha256"),
    ("paper-2x2", _data_rehashed, "NOT PROVED: system 1 ('S1'): "),
    ("paper-2x2", _drop, "NOT PROVED for paper-2x2: the certificate has 4 systems, SYSTEMS has 5"),
    ("paper-scalar-empty", _negate, "NOT PROVED: refutation.rows[1]: multiplier -1 of slab row"),
])
def test_tampered_certificates_fail(written, tmp_path, capsys, name, tamper, expect):
    doc = json.loads((written / f"{name}.json").read_text())
    tamper(doc)
    path = tmp_path / "t.json"
    path.write_text(json.dumps(doc))
    assert main(["verify", str(path), name]) == 1
    assert capsys.readouterr().out.startswith(expect)


def test_no_proof_and_inconclusive_write_no_certificate(tmp_path, capsys):
    cert, out = tmp_path / "c.json", tmp_path / "check.json"
    assert main(["check", "paper-2x2", "--quick", "--no-proof", "--json", str(out),
                 "--certificate", str(cert)]) == 0
    io = capsys.readouterr()
    assert "certified in floating point only, not proved exactly" in io.out.splitlines()[0]
    assert "no certificate written" in io.err and not cert.exists()
    proof = json.loads(out.read_text())["proof"]
    assert proof["verdict"] == "certified" and proof["reason"] == "exact step skipped"
    assert main(["check", "paper-2x2", "--quick", "--methods", "pbh", "--certificate", str(cert)]) == 2
    assert "the verdict is inconclusive" in capsys.readouterr().err and not cert.exists()
