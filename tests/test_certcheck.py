"""The independent certificate checker (lqr_meta_analysis/certify/standalone.py): exact primitives against
numpy and closed forms, tampered certificates, and the standalone script in a clean interpreter."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import lqr_meta_analysis as lm
from lqr_meta_analysis import LQRSystem, SystemSet
from lqr_meta_analysis.certify import certify_common_stabilizer, standalone as certcheck
from lqr_meta_analysis.certify.certificate import certificate_document, prove_verdict, systems_block


def _cert(S, **kw):
    c = certify_common_stabilizer(S, rng=0, **kw)
    p = prove_verdict(S, c)
    assert p is not None and p.proved, p
    return certificate_document(S, p)


def _verdict(doc) -> str:
    try:
        certcheck.check_certificate(copy.deepcopy(doc))
    except certcheck.NotProved as exc:
        return f"not proved: {exc}"
    return "proved"


@pytest.fixture(scope="module")
def stab_doc():
    return _cert(lm.examples.load("paper-2x2"))


@pytest.fixture(scope="module")
def slab_doc():
    return _cert(lm.examples.load("paper-scalar-empty"))


# ------------------------------------------------------------ exact primitives


def test_definiteness_matches_eigenvalues_and_detects_singular_psd():
    rng = np.random.default_rng(0)
    for _ in range(40):
        n = int(rng.integers(1, 6))
        X = rng.integers(-3, 4, size=(n, int(rng.integers(1, n + 2))))
        M = X @ X.T - int(rng.integers(0, 3)) * np.eye(n, dtype=int)  # shifted Gram: any signature
        w = np.linalg.eigvalsh(M.astype(float))
        expect = "pd" if w[0] > 1e-9 else ("psd" if w[0] > -1e-9 else "no")
        assert certcheck.definiteness(M.tolist()) == expect, (M, w)
    assert certcheck.definiteness([[0, 0], [0, 1]]) == "psd"
    assert certcheck.definiteness([[0, 1], [1, 0]]) == "no"  # zero diagonal, nonzero off-diagonal


def test_schur_cohn_matches_numpy_roots():
    rng = np.random.default_rng(1)
    for _ in range(60):
        roots = rng.uniform(-1.3, 1.3, size=int(rng.integers(1, 5)))
        p = [Fraction(float(c)).limit_denominator(10**6) for c in np.poly(roots)]
        stable = bool(np.max(np.abs(np.roots([float(c) for c in p]))) < 1)
        assert certcheck.schur_stable(p) == stable
    assert not certcheck.schur_stable([Fraction(1), Fraction(0), Fraction(-1)])  # z^2 - 1: roots on |z| = 1


def test_charpoly_affine_is_det_of_the_closed_loop():
    rng = np.random.default_rng(2)
    for d in (1, 2, 4):
        A, b = rng.standard_normal((d, d)), rng.standard_normal((d, 1))
        p0, P1 = certcheck.charpoly_affine(
            [[Fraction(float(x)) for x in r] for r in A], [Fraction(float(x)) for x in b[:, 0]])
        K = rng.standard_normal((1, d))
        coeffs = [float(p0[j]) + float(np.dot([float(v) for v in P1[j]], K[0])) for j in range(d + 1)]
        np.testing.assert_allclose(coeffs, np.poly(A - b @ K), atol=1e-10)


@pytest.mark.parametrize("family", ["trace", "jury_det", "jury2", "coeff_hull"])
def test_rows_hold_at_every_stabilizing_gain_and_equal_their_quantity(family):
    """Every row is a true necessary condition: at random K with rho(A - bK) < 1 every row holds,
    and the jury rows equal det/trace quantities evaluated in numpy."""
    rng = np.random.default_rng(3)
    d = 2 if family == "jury2" else 3
    A, b = 0.8 * rng.standard_normal((d, d)), rng.standard_normal((d, 1))
    rows = certcheck.rows_of(family, [[Fraction(float(x)) for x in r] for r in A],
                             [[Fraction(float(x))] for x in b[:, 0]])
    I = np.eye(d)
    quantity = {"det<1": lambda M: np.linalg.det(M) - 1, "det>-1": lambda M: -1 - np.linalg.det(M),
                "p(1)>0": lambda M: -np.linalg.det(I - M), "p(-1)>0": lambda M: -np.linalg.det(I + M),
                "tr>-d": lambda M: -d - np.trace(M), "tr<d": lambda M: np.trace(M) - d}
    held = 0
    for _ in range(400):
        K = rng.standard_normal((1, d))
        M = A - b @ K
        vals = {r: float(np.dot([float(v) for v in G], K[0]) - float(c)) for r, (G, c) in rows.items()}
        for r, v in vals.items():
            if r in quantity:
                assert v == pytest.approx(quantity[r](M), abs=1e-9)
        if np.max(np.abs(np.linalg.eigvals(M))) < 1:
            held += 1
            assert all(v < 1e-12 for v in vals.values()), vals
    assert held >= 5


def test_coeff_hull_vertices_are_the_boundary():
    """At the vertex polynomials themselves one barycentric coordinate is 1, the rest 0."""
    d = 3
    for j in range(d + 1):
        poly = np.poly([1.0] * j + [-1.0] * (d - j))  # (z - 1)^j (z + 1)^(d - j)
        A = np.diag(np.ones(d - 1), -1)
        A[0, :] = -poly[1:]  # companion matrix with this characteristic polynomial
        rows = certcheck.rows_of("coeff_hull", [[Fraction(float(x)) for x in r] for r in A],
                                 [[Fraction(0)] for _ in range(d)])
        lam = [rows[f"lambda_{i}"][1] for i in range(d + 1)]
        assert lam == [Fraction(int(i == j)) for i in range(d + 1)]


def test_sha256_is_of_the_canonical_serialization():
    S = SystemSet([LQRSystem([[0.5]], [[1.0]], name="a"), LQRSystem([[0.25]], [[-2.0]], name="b")])
    text = ('{"d":1,"k":1,"systems":[{"A":[["0x1.0000000000000p-1"]],"B":[["0x1.0000000000000p+0"]]},'
            '{"A":[["0x1.0000000000000p-2"]],"B":[["-0x1.0000000000000p+1"]]}]}')
    import hashlib

    assert systems_block(S)["sha256"] == hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------ certificates and tampering


def test_bundled_certificates_prove(stab_doc, slab_doc):
    assert _verdict(stab_doc) == "proved" and _verdict(slab_doc) == "proved"


def test_changed_P_entry_fails(stab_doc):
    doc = copy.deepcopy(stab_doc)
    P = doc["stabilizer"]["P"][1]
    P[0][0] = str(-Fraction(P[0][0]))
    assert _verdict(doc) == "not proved: system 1 ('S1'): P_i > 0 fails"
    doc = copy.deepcopy(stab_doc)
    P = doc["stabilizer"]["P"][2]
    P[0][1] = str(Fraction(P[0][1]) + 1)  # breaks the symmetry
    assert "P_i = P_i^T fails" in _verdict(doc)


def test_K_nudged_across_the_boundary_fails(stab_doc):
    S = lm.examples.load("paper-2x2")
    K = np.array([[float(Fraction(x)) for x in r] for r in stab_doc["stabilizer"]["K"]])
    # move K along the direction that raises rho(A_0 - B_0 K) until it exceeds 1
    rho = lambda K: max(np.max(np.abs(np.linalg.eigvals(s.A - s.B @ K)))  # noqa: E731
                        for s in S)
    D = np.ones_like(K)
    t = 1.0
    while rho(K + t * D) < 1.02:
        t *= 1.5
    doc = copy.deepcopy(stab_doc)
    doc["stabilizer"]["K"] = [[str(Fraction(float(x))) for x in r] for r in K + t * D]
    assert _verdict(doc).startswith("not proved: system")
    # a tiny nudge that keeps rho < gamma is still proved (the certificate has slack), a test
    # that the verdict depends on K and not on a hash of it
    doc["stabilizer"]["K"] = [[str(Fraction(float(x))) for x in r] for r in K + 1e-12]
    assert _verdict(doc) == "proved"


def test_changed_or_dropped_system_fails(stab_doc, slab_doc):
    doc = copy.deepcopy(stab_doc)
    doc["systems"]["items"][3]["A"][0][1] = (0.5).hex()
    assert "do not match their sha256" in _verdict(doc)
    doc = copy.deepcopy(stab_doc)
    del doc["systems"]["items"][4]
    with pytest.raises(certcheck.NotProved, match="sha256"):
        certcheck.check_certificate(doc)
    block = doc["systems"]
    data = [(certcheck.matrix(s["A"], 2, 2, ""), certcheck.matrix(s["B"], 2, 2, "")) for s in block["items"]]
    block["sha256"] = certcheck.systems_sha256(2, 2, data)  # a consistent hash: now P has 5 entries for 4
    with pytest.raises(certcheck.Malformed, match="one matrix per system"):
        certcheck.check_certificate(doc)
    doc = copy.deepcopy(slab_doc)
    doc["systems"]["items"][1]["B"][0][0] = (-0.5).hex()  # S2: |1 + K/2| < 1 meets (1/2, 1)
    doc["systems"]["sha256"] = certcheck.systems_sha256(
        1, 1, [(certcheck.matrix(s["A"], 1, 1, ""), certcheck.matrix(s["B"], 1, 1, ""))
               for s in doc["systems"]["items"]])
    assert _verdict(doc).startswith("not proved: refutation: sum_j y_j G_j != 0")


def test_negated_or_zero_multiplier_fails(slab_doc):
    doc = copy.deepcopy(slab_doc)
    doc["refutation"]["rows"][0]["multiplier"] = "-1/4"
    assert "is negative" in _verdict(doc)
    doc = copy.deepcopy(slab_doc)
    for r in doc["refutation"]["rows"]:
        r["multiplier"] = "0"
    assert "every multiplier is zero" in _verdict(doc)


def test_stored_rows_are_not_trusted(slab_doc):
    """Rows in the file are display only: editing them changes nothing, renaming the row does."""
    doc = copy.deepcopy(slab_doc)
    for r in doc["refutation"]["rows"]:
        r["G"], r["c"] = ["0"], "-1"
    assert _verdict(doc) == "proved"
    doc["refutation"]["rows"][1]["row"] = "a-bK>-1"
    assert _verdict(doc).startswith("not proved")


def test_malformed_files_are_named():
    with pytest.raises(certcheck.Malformed, match="not a lqr-meta/certificate v1"):
        certcheck.check_certificate({"format": "lqr-meta/check"})
    doc = {"format": "lqr-meta/certificate", "version": 1, "claim": "common_stabilizer",
           "systems": {"d": 1, "k": 1, "sha256": "",
                       "items": [{"name": "a", "A": [[0.5]], "B": [["0x1p0"]]}]}}
    with pytest.raises(certcheck.Malformed, match=r"items\[0\].A\[0\]\[0\]: expected an exact number"):
        certcheck.check_certificate(doc)
    with pytest.raises(certcheck.Malformed, match="expected an exact number"):  # OverflowError inside
        certcheck.number("0x1p99999", "c")


def test_hostile_values_are_malformed_or_not_proved_never_a_crash(stab_doc, slab_doc):
    """Fuzzing found a list as a Motzkin row's family (unhashable) and gamma = 1e400 (float
    overflow in the message) raising other exceptions; each node of both documents, replaced by
    each hostile value, must give Malformed or NotProved (or still prove)."""
    import copy

    hostile = [None, True, 1.0, 1e308, "x", "1/0", "0x1p99999", "1e400", [], {}, [[]], 2**70, "nan"]
    for doc in (stab_doc, slab_doc):
        block = "stabilizer" if "stabilizer" in doc else "refutation"
        paths, todo = [], [((), doc[block])]
        while todo:
            p, o = todo.pop()
            paths.append(p)
            items = o.items() if isinstance(o, dict) else enumerate(o[:2]) if isinstance(o, list) else []
            todo += [(p + (key,), v) for key, v in items]
        for p in paths[1:]:
            for v in hostile:
                d = copy.deepcopy(doc)
                o = d[block]
                for key in p[:-1]:
                    o = o[key]
                o[p[-1]] = v
                try:
                    certcheck.check_certificate(d)
                except (certcheck.Malformed, certcheck.NotProved):
                    pass


def test_pure_python_fallback_agrees(stab_doc, monkeypatch):
    monkeypatch.setattr(certcheck, "flint", None)
    assert _verdict(stab_doc) == "proved"
    doc = copy.deepcopy(stab_doc)
    doc["stabilizer"]["gamma"] = "1/4"  # below max rho = 0.2856...
    assert "gamma^2 P_i - A_Ki^T P_i A_Ki >= 0 fails" in _verdict(doc)


# ------------------------------------------------------------ exact equivalence on 2 x 2 cases

small = st.fractions(min_value=-2, max_value=2, max_denominator=8)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(A=st.lists(small, min_size=4, max_size=4), b=st.lists(small, min_size=2, max_size=2),
       K=st.lists(small, min_size=2, max_size=2), p=st.lists(small, min_size=3, max_size=3),
       gamma=st.fractions(min_value=Fraction(1, 8), max_value=2, max_denominator=8))
def test_stabilizer_check_is_exactly_sylvester(A, b, K, p, gamma):
    """d = 2, k = 1: the checker accepts exactly when Sylvester's criterion (computed here
    directly) says P > 0, P - A_K^T P A_K > 0 and gamma^2 P - A_K^T P A_K >= 0."""
    A2 = [A[:2], A[2:]]
    B = [[b[0]], [b[1]]]
    P = [[p[0], p[1]], [p[1], p[2]]]
    AK = [[A2[i][j] - B[i][0] * K[j] for j in range(2)] for i in range(2)]
    T = [[sum(AK[r][i] * P[r][s] * AK[s][j] for r in range(2) for s in range(2)) for j in range(2)]
         for i in range(2)]

    def pd(M):
        return M[0][0] > 0 and M[0][0] * M[1][1] - M[0][1] * M[1][0] > 0

    def psd(M):
        return M[0][0] >= 0 and M[1][1] >= 0 and M[0][0] * M[1][1] - M[0][1] * M[1][0] >= 0

    dec = [[P[i][j] - T[i][j] for j in range(2)] for i in range(2)]
    rate = [[gamma**2 * P[i][j] - T[i][j] for j in range(2)] for i in range(2)]
    expect = pd(P) and pd(dec) and psd(rate)
    got = certcheck.lyapunov_failure(A2, B, [K], P, gamma) is None
    assert got == expect


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(-40, 40), st.integers(-40, 40).filter(bool)), min_size=2, max_size=4))
def test_slab_refutation_is_proved_exactly_when_the_intervals_do_not_meet(ab):
    """d = 1: a refutation is proved iff the open intervals {K : |a_i - b_i K| < 1} (computed
    here with fractions) have an empty intersection; otherwise the verdict is certified."""
    S = SystemSet([LQRSystem([[a / 8]], [[b / 8]]) for a, b in ab])
    lo = max(min((Fraction(a, 8) - 1) / Fraction(b, 8), (Fraction(a, 8) + 1) / Fraction(b, 8)) for a, b in ab)
    hi = min(max((Fraction(a, 8) - 1) / Fraction(b, 8), (Fraction(a, 8) + 1) / Fraction(b, 8)) for a, b in ab)
    c = certify_common_stabilizer(S, rng=0, methods=("slab_lp",))
    p = prove_verdict(S, c)
    if lo >= hi:
        assert c.status == "refuted" and p is not None and p.proved
        assert _verdict(certificate_document(S, p)) == "proved"
    else:
        assert c.status != "refuted"
        if p is not None:
            assert p.claim == "common_stabilizer"


# ------------------------------------------------------------ the standalone script


def test_standalone_script_in_a_clean_interpreter(tmp_path, stab_doc, slab_doc):
    """A copy of certcheck.py in an empty folder, ``python -I`` (no site-packages path of the
    project, no PYTHON* variables): verdicts and exit codes, and no numpy/scipy/cvxpy imported."""
    script = tmp_path / "certcheck.py"
    shutil.copy(Path(certcheck.__file__), script)
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import runpy, sys\n"
        "sys.argv = ['certcheck.py', sys.argv[1]]\n"
        "try:\n    runpy.run_path('certcheck.py', run_name='__main__')\n"
        "except SystemExit as e:\n"
        "    bad = sorted(m for m in ('numpy', 'scipy', 'cvxpy', 'lqr_meta_analysis') if m in sys.modules)\n"
        "    print('IMPORTED', bad)\n    raise\n")
    tampered = copy.deepcopy(stab_doc)
    tampered["stabilizer"]["P"][0][1][1] = "-1"
    files = {"stab.json": (stab_doc, 0, "PROVED: K stabilizes all 5 systems"),
             "slab.json": (slab_doc, 0, "PROVED: no K stabilizes all 2 systems: the 2 strict rows"),
             "bad.json": (tampered, 1, "NOT PROVED: system 0 ('S0')")}
    for name, (doc, code, out) in files.items():
        (tmp_path / name).write_text(json.dumps(doc))
        r = subprocess.run([sys.executable, "-I", str(probe), name], cwd=tmp_path, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == code, r.stderr
        assert r.stdout.startswith(out), r.stdout
        assert "IMPORTED []" in r.stdout
    (tmp_path / "junk.json").write_text("{not json")
    r = subprocess.run([sys.executable, "-I", str(script), "junk.json"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 65 and "malformed certificate" in r.stderr
    r = subprocess.run([sys.executable, "-I", str(script), "missing.json"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 66 and "cannot read" in r.stderr


def test_checker_imports_only_the_standard_library():
    """The trusted base: every import of certcheck.py is a standard-library module (or the
    optional python-flint), and none is relative (no other module of this package)."""
    import ast

    tree = ast.parse(Path(certcheck.__file__).read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "relative import in the checker"
            names.add(str(node.module).split(".")[0])
    assert names - {"flint"} <= set(sys.stdlib_module_names) | {"__future__"}, names
    # a trusted base small enough to audit: six rules (stabilizer, robust stabilizer from data,
    # Motzkin rows, uncontrollable mode, Positivstellensatz identity in the minors of K, Shor
    # identity of the Schur-Cohn conditions) and their exact arithmetic
    assert len(Path(certcheck.__file__).read_text().splitlines()) < 1100
