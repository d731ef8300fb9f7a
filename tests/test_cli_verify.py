"""``lqr-meta verify``: exit codes and the one-line reasons."""

from __future__ import annotations

import copy
import json

import pytest

import lqr_meta_analysis as lm
from lqr_meta_analysis.certify import certify_common_stabilizer
from lqr_meta_analysis.certify.certificate import certificate_document, prove_verdict
from lqr_meta_analysis.cli import main
from lqr_meta_analysis.io import save_systems


@pytest.fixture(scope="module")
def doc():
    S = lm.examples.load("boeing747-family")
    return certificate_document(S, prove_verdict(S, certify_common_stabilizer(S, rng=0)))


def _write(tmp_path, doc, name="c.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return str(path)


def test_proved_with_and_without_systems(tmp_path, doc, capsys):
    path = _write(tmp_path, doc)
    assert main(["verify", path]) == 0
    assert capsys.readouterr().out.startswith("PROVED: K stabilizes all 5 systems")
    assert main(["verify", path, "boeing747-family"]) == 0
    assert "they are the systems of boeing747-family" in capsys.readouterr().out


def test_systems_mismatch_names_system_and_matrix(tmp_path, doc, capsys):
    S = lm.examples.load("boeing747-family")
    s3 = S[3]
    B = s3.B.copy()
    B[2, 1] *= 1 + 1e-15  # one ulp-scale change in one entry
    changed = lm.SystemSet([s if i != 3 else s3.replace(B=B) for i, s in enumerate(S)], name="x")
    save_systems(changed, tmp_path / "changed.json")
    assert main(["verify", _write(tmp_path, doc), str(tmp_path / "changed.json")]) == 1
    out = capsys.readouterr().out
    assert out.startswith("NOT PROVED for ") and "system 3 ('boeing747-3'" in out and "B[2, 1]" in out
    assert main(["verify", _write(tmp_path, doc), "boeing747"]) == 1
    assert "the certificate has 5 systems, SYSTEMS has 1" in capsys.readouterr().out


def test_not_proved_says_which_inequality_for_which_system(tmp_path, doc, capsys):
    bad = copy.deepcopy(doc)
    bad["stabilizer"]["gamma"] = "1/10"
    assert main(["verify", _write(tmp_path, bad)]) == 1
    out = capsys.readouterr().out.strip()
    assert out == "NOT PROVED: system 0 ('boeing747-0'): gamma^2 P_i - A_Ki^T P_i A_Ki >= 0 fails"


def test_malformed_and_unreadable(tmp_path, doc, capsys):
    (tmp_path / "junk.json").write_text("[1, 2")
    assert main(["verify", str(tmp_path / "junk.json")]) == 65
    assert "malformed certificate: not JSON" in capsys.readouterr().err
    bad = copy.deepcopy(doc)
    del bad["stabilizer"]["K"]
    assert main(["verify", _write(tmp_path, bad)]) == 65
    assert "malformed certificate: stabilizer: missing key 'K'" in capsys.readouterr().err
    bad = copy.deepcopy(doc)
    bad["version"] = 2
    assert main(["verify", _write(tmp_path, bad)]) == 65
    assert main(["verify", str(tmp_path / "missing.json")]) == 66
    assert "cannot read" in capsys.readouterr().err
