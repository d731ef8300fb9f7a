"""``moment_sdp`` refutations in the standalone checker: the Positivstellensatz identity checked
in ``vec(K)`` from the data alone, ``check --certificate`` then ``verify`` and the copied script,
a split into two half-spaces, the checker's Schur-Cohn matrices against numpy, and tampering."""

from __future__ import annotations

import json
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from _cert_helpers import verify_tampered

from lqr_meta_analysis.certify import standalone as certcheck
from lqr_meta_analysis.cli import main


def _exact(M) -> certcheck.Matrix:
    return [[Fraction(float(x)) for x in r] for r in np.atleast_2d(M)]


def _value(p: certcheck.Poly, x) -> float:
    return float(sum(float(v) * np.prod([x[i] for i in m]) for m, v in p.items()))


@pytest.mark.parametrize(("d", "k"), [(2, 1), (3, 2), (4, 2)])
def test_checker_schur_cohn_matrix_is_definite_exactly_when_schur(d, k):
    """At random gains, H(K) from the checker's polynomials equals T1 T1' - T2 T2' of np.poly(A - BK)
    and is positive definite iff rho(A - BK) < 1; the minors basis matches its definition."""
    rng = np.random.default_rng(7 * d + k)
    A, B = rng.standard_normal((d, d)), rng.standard_normal((d, k))
    H = certcheck.schur_cohn(_exact(A), _exact(B))
    basis = certcheck.moment_basis(d, k)
    seen = set()
    for scale in (0.2, 0.5, 1.0, 2.0) * 3:
        K = scale * rng.standard_normal((k, d))
        x = K.ravel()
        a = np.poly(A - B @ K)[::-1]  # ascending: a_0 .. a_d
        T1 = np.array([[a[d - (i - j)] if i >= j else 0 for j in range(d)] for i in range(d)])
        T2 = np.array([[a[i - j] if i >= j else 0 for j in range(d)] for i in range(d)])
        Hv = np.array([[_value(H[i][j], x) for j in range(d)] for i in range(d)])
        np.testing.assert_allclose(Hv, T1 @ T1.T - T2 @ T2.T, rtol=1e-9, atol=1e-9)
        stable = max(abs(np.linalg.eigvals(A - B @ K))) < 1
        seen.add(stable)
        assert (np.linalg.eigvalsh(Hv)[0] > 0) == stable
        if k == 2:
            mu = [K[0, i] * K[1, j] - K[0, j] * K[1, i] for i in range(d) for j in range(i + 1, d)]
            np.testing.assert_allclose([_value(b, x) for b in basis], [1, *x, *mu], rtol=1e-12)


@pytest.fixture(scope="module")
def refuted(tmp_path_factory):
    """(3, 2), 4 systems, seed 1 (refuted by moment_sdp): the systems file, certificate and JSON."""
    tmp = tmp_path_factory.mktemp("moment")
    sys_path, cert, out = tmp / "g.json", tmp / "c.json", tmp / "check.json"
    assert main(["generate", "--dim", "3", "--inputs", "2", "--systems", "4", "--spread", "1", "--no-rescale",
                 "--nominal-rho", "1.5", "--seed", "1", "-o", str(sys_path)]) == 0
    assert main(["check", str(sys_path), "--quick", "--certificate", str(cert), "--json", str(out)]) == 1
    return sys_path, json.loads(cert.read_text()), json.loads(out.read_text())


def test_check_writes_a_moment_certificate_that_verify_and_the_copied_script_accept(refuted, tmp_path):
    sys_path, doc, data = refuted
    assert data["decided_by"] == "moment_sdp" and data["proof"]["verdict"] == "proved"
    assert data["proof"]["reason"].startswith("no K stabilizes all 4 systems: an SOS polynomial")
    assert doc["claim"] == "no_common_stabilizer" and doc["refutation"]["kind"] == "moment"
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    assert main(["verify", str(path), str(sys_path)]) == 0
    script = tmp_path / "certcheck.py"
    script.write_text(Path(certcheck.__file__).read_text())
    run = subprocess.run([sys.executable, "-I", str(script), str(path)], capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.startswith("PROVED: no K stabilizes all 4 systems")


def test_split_refutation_carries_two_complementary_pieces():
    """(3, 2) spread 0.25 set 8 of the phase diagram: refuted only by the split; both pieces check."""
    from test_certify_hard_sets import phase_diagram_set

    from lqr_meta_analysis.certify import certify_common_stabilizer

    S, rng = phase_diagram_set(3, 2, 0.25, 8)
    c = certify_common_stabilizer(S, rng=rng, time_budget=20.0)
    assert c.status == "refuted" and c.method == "moment_sdp" and c.proof.verdict == "proved"
    pieces = c.proof.block["pieces"]
    assert [p["branch"]["side"] for p in pieces] == [1, -1]
    assert "on each side of z_0" in c.proof.reason
    same_side = json.loads(json.dumps(c.proof.block))
    same_side["pieces"][1]["branch"]["side"] = 1
    data = [(_exact(s.A), _exact(s.B)) for s in S]
    with pytest.raises(certcheck.NotProved):  # the second piece's branch rows now have the wrong sign
        certcheck.check_moment(same_side, S.d, S.k, [s.label for s in S], data)
    twice = {"kind": "moment", "pieces": [pieces[0], pieces[0]]}  # two valid pieces, one side
    with pytest.raises(certcheck.NotProved, match="not the two sides of one hyperplane"):
        certcheck.check_moment(twice, S.d, S.k, [s.label for s in S], data)
    one = {"kind": "moment", "pieces": pieces[:1]}
    with pytest.raises(certcheck.NotProved, match="covers only a half-space"):
        certcheck.check_moment(one, S.d, S.k, [s.label for s in S], data)


def _first_multiplier(doc):
    doc["refutation"]["pieces"][0]["rows"][0]["multiplier"] = "-1/3"


def _gram_entry(doc):
    """Still positive definite (a larger diagonal), but the K[0][0]^2 coefficient is off."""
    g = doc["refutation"]["pieces"][0]["gram"]
    g[1][1] = str(Fraction(g[1][1]) + Fraction(1, 7))


def _positive_c(doc):
    doc["refutation"]["pieces"][0]["c"] = "1/1000"


def _indefinite_gram(doc):
    doc["refutation"]["pieces"][0]["gram"][0][0] = "-1"


def _schur_factor(doc):
    doc["refutation"]["pieces"][0]["schur_cohn"][0]["factor"] = "-1"


def _other_data(doc):
    """One entry of A_0 changed and the hash recomputed: a consistent file about other systems."""
    items = doc["systems"]["items"]
    items[0]["A"][0][0] = (float.fromhex(items[0]["A"][0][0]) + 2.0**-20).hex()
    data = [(_exact([[float.fromhex(x) for x in r] for r in it["A"]]),
             _exact([[float.fromhex(x) for x in r] for r in it["B"]])) for it in items]
    doc["systems"]["sha256"] = certcheck.systems_sha256(doc["systems"]["d"], doc["systems"]["k"], data)


def _half_space(doc):
    doc["refutation"]["pieces"][0]["branch"] = {"coordinate": 0, "at": "0", "side": 1}


@pytest.mark.parametrize(("tamper", "expect"), [
    (_first_multiplier, "NOT PROVED: refutation.pieces[0].rows[0]: multiplier -1/3 is negative"),
    (_gram_entry, "NOT PROVED: refutation.pieces[0]: the identity fails (the coefficient of the monomial"),
    (_positive_c, "NOT PROVED: refutation.pieces[0]: c = 1/1000 is not negative"),
    (_indefinite_gram, "NOT PROVED: refutation.pieces[0]: gram is not positive semidefinite"),
    (_schur_factor, "NOT PROVED: refutation.pieces[0].schur_cohn[0]: factor -1 is negative"),
    (_other_data, "NOT PROVED: refutation.pieces[0]: the identity fails"),
    (_half_space, "NOT PROVED: refutation: the single piece covers only a half-space"),
])
def test_tampered_moment_certificates_fail_with_one_line(refuted, tmp_path, capsys, tamper, expect):
    out = verify_tampered(refuted[1], tamper, tmp_path, capsys)
    assert out.startswith(expect), out


def test_one_sided_or_mismatched_pieces_prove_nothing(refuted):
    """A single piece that assumes a half-space, or two pieces on the same side, cover not all K."""
    _, doc, _ = refuted
    ref = doc["refutation"]
    d, k, names, data = certcheck.read_systems(doc)
    piece = json.loads(json.dumps(ref["pieces"][0]))
    piece["branch"] = {"coordinate": 0, "at": "0", "side": 1}
    monkey = {"kind": "moment", "pieces": [piece]}
    with pytest.raises(certcheck.NotProved):
        certcheck.check_moment(monkey, d, k, names, data)
    unknown = json.loads(json.dumps(ref))
    unknown["pieces"][0]["rows"][0]["source"] = ["cubic", 0, 1]
    with pytest.raises(certcheck.Malformed, match="unknown row"):
        certcheck.check_moment(unknown, d, k, names, data)


def test_a_float_side_cannot_smuggle_floating_point_into_the_identity():
    """Review finding: with "side": 1.0 (a JSON float) the branch row was built in floats, and a
    forged split 'refuted' x+ = a x + 3u (a = 2^60 + 256), which K = a/3 stabilizes exactly.
    The side must be the integer 1 or -1; the same certificate with side 1 is rejected exactly."""
    F = Fraction
    a, b = 2.0**60 + 256, 3.0
    A, B = [[F(a)]], [[F(b)]]
    qlo = (F(a) - 1) / 3  # the stabilizers are qlo < K < (a + 1) / 3
    t = qlo - F(1, 10**6)  # just below them; float(t) rounds above them
    plus = {"branch": {"coordinate": 0, "at": str(t), "side": 1.0}, "c": "-64",
            "gram": [["0", "0"], ["0", "0"]], "schur_cohn": [],
            "rows": [{"source": ["branch"], "multiplier": "5/4"},
                     {"source": ["hull", 0, 1], "multiplier": "5/6"}]}
    minus = {"branch": {"coordinate": 0, "at": str(t), "side": -1}, "c": str(t - qlo),
             "gram": [["0", "0"], ["0", "0"]], "schur_cohn": [],
             "rows": [{"source": ["branch"], "multiplier": "1"},
                      {"source": ["hull", 0, 0], "multiplier": "2/3"}]}
    ref = {"kind": "moment", "pieces": [plus, minus]}
    with pytest.raises(certcheck.Malformed, match="side"):
        certcheck.check_moment(ref, 1, 1, ["s0"], [(A, B)])
    plus["branch"]["side"] = 1
    with pytest.raises(certcheck.NotProved, match="identity's constant"):
        certcheck.check_moment(ref, 1, 1, ["s0"], [(A, B)])


def test_a_checker_rejection_is_not_reported_as_proved(refuted, monkeypatch):
    """If the independent checker rejects the package's identity, the verdict is 'numerical'."""
    from lqr_meta_analysis.certify import certify_common_stabilizer
    from lqr_meta_analysis.certify.certificate import prove_verdict
    from lqr_meta_analysis.io import load_systems

    S = load_systems(refuted[0])
    c = certify_common_stabilizer(S, rng=0, prove=False)
    assert c.method == "moment_sdp"

    def reject(*args, **kwargs):
        raise certcheck.NotProved("forced")

    monkeypatch.setattr(certcheck, "check_moment", reject)
    proof = prove_verdict(S, c)
    assert proof.verdict == "numerical" and "independent checker rejects" in proof.reason
