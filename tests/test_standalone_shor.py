"""``shor_sdp`` refutations in the standalone checker: the scaled Shor identity checked from the data
alone (fixed factors divided out, the basis applied, every constraint rebuilt), the bundled
``compleib-ac-transport3`` refutation verified, the checker's hull rows and Schur-Cohn matrices
against numpy, and tampered certificates rejected with their reason."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import numpy.polynomial.polynomial as P
import pytest
import scipy.linalg
from _cert_helpers import rehash, verify_tampered

from lqr_meta_analysis import LQRSystem, SystemSet, examples
from lqr_meta_analysis.certify import standalone as certcheck
from lqr_meta_analysis.certify._shor import checker_block, shor_relaxation
from lqr_meta_analysis.certify.certificate import Proof, certificate_document, prove_verdict
from lqr_meta_analysis.certify.stabilizer import Refutation
from lqr_meta_analysis.cli import main


def companion_with_fixed_mode(delta) -> SystemSet:
    """Two 3-state plants: a companion block ``z^2 + a_1 z + a_0`` driven by ``u`` (``(a_0, a_1)`` =
    (0, 0) and ``delta``) fed by a third state with the fixed eigenvalue 1/2 and no input. The closed
    loop's polynomial is ``(z - 1/2)(z^2 + (a_1 + K_1) z + (a_0 + K_0))`` and ``K_2`` does not enter:
    the stabilizing gains are two Jury triangles, disjoint for ``delta = (0, 4.2)`` (``c_1`` must lie
    in (-2, 2) for both, shifted by 4.2) and overlapping for ``(0, 3)``."""
    out = []
    for a0, a1 in ((0.0, 0.0), delta):
        A = np.array([[0.0, 1.0, 0.75], [-a0, -a1, -0.5], [0.0, 0.0, 0.5]])
        out.append(LQRSystem(A, np.array([[0.0], [1.0], [0.0]])))
    return SystemSet(out)


def scalar_pair_3() -> SystemSet:
    """The paper's counterexample (stabilizing K in (1/2, 1) and (-2, 0)) as the first state of
    3-state plants with a fixed stable block: each ``g_i`` has degree 1 (a 1 x 1 Schur-Cohn matrix)."""
    systems = []
    for a, b in ((3.0, 4.0), (1.0, -1.0)):
        A = np.array([[a, 0.5, -0.25], [0.0, 0.5, 0.0], [0.0, 0.0, -0.375]])
        systems.append(LQRSystem(A, np.array([[b], [0.0], [0.0]])))
    return SystemSet(systems)


def _document(S: SystemSet, products: str) -> tuple[dict, object]:
    """The certificate file the writer produces for the Shor refutation of ``S``, and its proof."""
    r = shor_relaxation(S, products=products)
    assert r.status == "refuted" and r.certificate is not None, r.message
    result = SimpleNamespace(status="refuted", refutation=Refutation("shor_sdp", r.certificate.explanation,
                                                                     r.certificate, r.t))
    proof = prove_verdict(S, result)
    return json.loads(json.dumps(certificate_document(S, proof))), proof


@pytest.fixture(scope="module")
def small():
    return _document(companion_with_fixed_mode((0.0, 4.2)), "system")[0]


def _write(doc: dict, path: Path) -> Path:
    path.write_text(json.dumps(doc))
    return path


def test_bundled_transport_aircraft_refutation_is_verified(tmp_path, capsys):
    """The certificate block for ``compleib-ac-transport3`` (three 9-state plants, three
    uncontrollable modes each) in a certificate file: ``verify`` accepts it. (The writer's own path,
    ``check --certificate`` then ``verify``, is in test_cli_certificate.py.)"""
    S = examples.load("compleib-ac-transport3")
    r = shor_relaxation(S, products="all")
    assert r.status == "refuted" and r.certificate is not None, r.message
    block = {"kind": "shor", "method": "shor_sdp", **checker_block(S, r.certificate)}
    proof = Proof("proved", "", "no_common_stabilizer", block, 0.0)
    doc = json.loads(json.dumps(certificate_document(S, proof)))
    ref = doc["refutation"]
    assert ref["kind"] == "shor" and ref["method"] == "shor_sdp"
    assert [len(f) - 1 for f in ref["fixed_factor"]] == [3, 3, 3]
    assert main(["verify", str(_write(doc, tmp_path / "c.json")), "compleib-ac-transport3"]) == 0
    assert capsys.readouterr().out.startswith("PROVED: no K stabilizes all 3 systems")


@pytest.mark.parametrize("make,products", [(lambda: companion_with_fixed_mode((0.0, 4.2)), "system"),
                                           (scalar_pair_3, "all")])
def test_small_refutations_verify_and_the_copied_script_accepts(make, products, tmp_path):
    """A refuted d = 3 set with one fixed mode and an entry of K that does not act (2 x 2 matrices),
    and one whose g_i have degree 1 (the 1 x 1 Schur-Cohn constraint written with ``L = [[1]]``)."""
    doc, proof = _document(make(), products)
    assert proof.verdict == "proved", proof.reason
    assert len(doc["refutation"]["basis"]["active"]) < 3
    script = tmp_path / "certcheck.py"
    script.write_text(Path(certcheck.__file__).read_text())
    run = subprocess.run([sys.executable, "-I", str(script), str(_write(doc, tmp_path / "c.json"))],
                         capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.startswith("PROVED: no K stabilizes all 2 systems"), run


def _scaled(key: str, index: int, factor: Fraction):
    def tamper(doc):
        row = doc["refutation"][key][index]
        name = "multiplier" if key == "rows" else "factor"
        row[name] = str(Fraction(row[name]) * factor)
    return tamper


def _a_entry(system: int, r: int, c: int, value: float, rehashed: bool = True):
    def tamper(doc):
        doc["systems"]["items"][system]["A"][r][c] = value.hex()
        if rehashed:
            rehash(doc)
    return tamper


def _set(path: tuple, value):
    def tamper(doc):
        obj = doc["refutation"]
        for key in path[:-1]:
            obj = obj[key]
        obj[path[-1]] = value
    return tamper


def _other_systems(doc):
    """The same certificate about the overlapping pair (which has a common stabilizer)."""
    doc["systems"]["items"][1]["A"][1][1] = (-3.0).hex()
    rehash(doc)


@pytest.mark.parametrize("tamper,reason", [
    (_scaled("rows", 0, Fraction(3, 2)), "the identity fails|identity's constant"),
    (_scaled("schur_cohn", 1, Fraction(1, 2)), "the identity fails|identity's constant"),
    (_set(("rows", 0, "multiplier"), "-1/1024"), "multiplier -1/1024 is negative"),
    (_a_entry(1, 1, 0, 0.125), "the identity fails|identity's constant"),
    (_a_entry(0, 2, 2, 0.25), "fixed factor does not divide"),
    (_a_entry(1, 1, 0, 0.125, rehashed=False), "do not match their sha256"),
    (_other_systems, "the identity fails|identity's constant"),
    (_set(("fixed_factor", 0), ["1", "-1/4"]), "fixed factor does not divide"),
    (_set(("fixed_factor", 0), ["2", "-1"]), "not monic"),
    (_set(("basis", "sigma", 1), "-1"), "must be positive"),
    (_set(("basis", "active"), [0]), "not the pivot columns"),
    (_set(("basis", "T", 1, 0, 0), "1"), "the identity fails|identity's constant"),
    (_set(("basis", "x0", 0), "1/8"), "the identity fails|identity's constant"),
    (_set(("c",), "1/1024"), "is not negative"),
    (_set(("gram", 0, 0), "0"), "gram is not positive definite"),
])
def test_tampered_certificates_fail_with_their_reason(small, tamper, reason, tmp_path, capsys):
    assert main(["verify", str(_write(small, tmp_path / "c.json"))]) == 0
    capsys.readouterr()
    out = verify_tampered(small, tamper, tmp_path, capsys)
    assert out.startswith("NOT PROVED: ")
    assert re.search(reason, out), out


def test_malformed_shor_blocks_exit_65(small, tmp_path, capsys):
    for tamper in (_set(("basis", "T", 1), [["1"]]), _set(("rows", 0, "source"), ["hull", 0, 9]),
                   _set(("schur_cohn", 0, "L"), [])):
        doc = json.loads(json.dumps(small))
        tamper(doc)
        assert main(["verify", str(_write(doc, tmp_path / "m.json"))]) == 65
        assert "malformed certificate" in capsys.readouterr().err


def test_checker_rows_and_schur_cohn_matrices_match_numpy():
    """The checker's own constraints at random ``u`` (``vec K = x0 + s u`` on the active entries):
    ``sigma^j lambda_j`` equals ``sigma^j 2^-m [w^j] (1 - w)^m g((1 + w)/(1 - w))`` for
    ``g = det(zI - A + BK) / f`` by numpy, and ``H(g_sigma)`` is positive definite exactly when
    ``A - BK`` is Schur (the fixed mode 1/2 being inside the disk), at stabilizing and other gains."""
    rng = np.random.default_rng(3)
    A = np.zeros((4, 4))
    A[:3, :] = np.round(rng.standard_normal((3, 4)) * 8) / 8
    A[3, 3] = 0.5
    B = np.array([[1.0], [0.5], [-0.25], [0.0]])
    exact = [[Fraction(float(x)) for x in r] for r in np.hstack([A, B])]
    Aq, Bq = [r[:4] for r in exact], [r[4:] for r in exact]
    X = scipy.linalg.solve_discrete_are(A, B, np.eye(4), np.eye(1))
    x0 = [Fraction(round(64 * v), 64) for v in np.linalg.solve(1 + B.T @ X @ B, B.T @ X @ A).ravel()]
    x0[3] += 3  # K[0, 3] moves no closed-loop eigenvalue (only the fixed mode's column of A - BK)
    s, sigma = [Fraction(1, 2), Fraction(2), Fraction(1), Fraction(1)], Fraction(4)
    active = [0, 1, 2]
    rows, H = certcheck.shor_loop(Aq, Bq, [Fraction(v) for v in x0], [Fraction(v) for v in s], active,
                                  [Fraction(1), Fraction(-1, 2)], sigma)
    seen = set()
    for scale in (0.05, 0.2, 1.0, 3.0) * 3:
        u = scale * rng.standard_normal(3)
        x = np.array([float(v) for v in x0])
        x[active] += np.array([float(s[v]) for v in active]) * u
        g = np.polydiv(np.poly(A - B @ x[None, :]), np.array([1.0, -0.5]))[0]
        m = len(g) - 1
        cay = sum(c * P.polymul(P.polypow([1, 1], m - r), P.polypow([1, -1], r))
                  for r, c in enumerate(g)) / 2**m

        def ev(p, u=u):
            return sum(float(c) * np.prod([u[a] for a in mono]) for mono, c in p.items())

        np.testing.assert_allclose([ev(r) for r in rows], cay * float(sigma) ** np.arange(m + 1), rtol=1e-9,
                                   atol=1e-12)
        stable = max(abs(np.linalg.eigvals(A - B @ x[None, :]))) < 1
        seen.add(stable)
        assert (np.linalg.eigvalsh(np.array([[ev(h) for h in r] for r in H]))[0] > 0) == stable
    assert seen == {True, False}
