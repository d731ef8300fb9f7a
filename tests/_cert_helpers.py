"""Shared by the certificate tests: verify a tampered copy of a certificate through the CLI; rehash
the systems of a certificate whose data was changed on purpose."""

from __future__ import annotations

import copy
import json

from lqr_meta_analysis.certify import standalone as certcheck
from lqr_meta_analysis.cli import main


def verify_tampered(doc: dict, tamper, tmp_path, capsys) -> str:
    """``tamper`` a deep copy of ``doc``, run ``lqr-meta verify`` on it, assert exit status 1 and a
    single output line, and return that line."""
    doc = copy.deepcopy(doc)
    tamper(doc)
    path = tmp_path / "t.json"
    path.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["verify", str(path)]) == 1
    out = capsys.readouterr().out
    assert len(out.strip().splitlines()) == 1, out
    return out


def rehash(doc: dict) -> None:
    """Recompute ``doc["systems"]["sha256"]`` from its (changed) systems, so that a tamper test
    reaches the rule under test instead of the hash check."""
    b = doc["systems"]
    d, k = b["d"], b["k"]
    data = [(certcheck.matrix(s["A"], d, d, ""), certcheck.matrix(s["B"], d, k, "")) for s in b["items"]]
    b["sha256"] = certcheck.systems_sha256(d, k, data)
