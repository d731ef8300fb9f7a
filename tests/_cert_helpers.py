"""Shared by the certificate tests: verify a tampered copy of a certificate through the CLI."""

from __future__ import annotations

import copy
import json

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
