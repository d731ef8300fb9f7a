"""Exact witnesses at the precision limit (issue 20): an exact simplex in rationals decides the
strict LPs when floating point cannot, and an exact rational interior point is proved by the exact
Schur-Cohn test and carried exactly by the certificate.

The thin set (closed form): ``S0 = (A0, b)``, ``S1 = (A1, b)`` in controllable canonical form,
``b = (0, 1)``, ``det(zI - A_i + bK) = z^2 + k2 z + (a_i + k1)`` with ``a_0 = 0``,
``a_1 = -2 + w``. Schur stability is ``|a_i + k1| < 1`` and ``|k2| < 1 + a_i + k1``, so a common
stabilizer needs ``k1`` in ``(1 - w, 1)``: width ``w`` exactly (``2 - w`` is a float for
``w >= 2^-51``). The LP ``max t`` with every Jury slack ``>= t`` has ``t* = w/2`` at the unique point
``K = (1 - w/2, 0)``: ``S0``'s slack ``1 - k1`` and ``S1``'s slacks ``k1 - 1 + w -+ k2`` give
``2t <= w - |k2|``, with equality only there.
"""

from __future__ import annotations

import copy
import json
from fractions import Fraction

import numpy as np
import pytest
from _cert_helpers import rehash

from lqr_meta_analysis import LQRSystem, SystemSet
from lqr_meta_analysis.certify import certify_common_stabilizer, standalone as certcheck
from lqr_meta_analysis.certify._lp import StrictSystem, jury2_system, solve_strict, solve_strict_exact
from lqr_meta_analysis.certify._rational import exact_simplex
from lqr_meta_analysis.certify.certificate import certificate_document
from lqr_meta_analysis.certify.proof import prove_schur_stabilizer
from lqr_meta_analysis.cli import main

W = 2.0**-40
#: The stages that decide the thin sets (the rest would only add search time).
CHEAP = ["pbh", "zero_gain", "slab_lp", "jury_lp", "necessary_lp", "coeff_hull"]


def thin_set(w: float, d: int = 2) -> SystemSet:
    """Two companion-form systems whose common stabilizing set has ``k1`` in ``(1 - w, 1)``."""
    def companion(a0: float) -> list[list[float]]:
        A = np.eye(d, k=1)
        A[-1, 0] = -a0
        return A.tolist()

    b = [[0.0]] * (d - 1) + [[1.0]]
    return SystemSet([LQRSystem(companion(0.0), b, name="S0"), LQRSystem(companion(-2.0 + w), b, name="S1")],
                     name=f"thin-{d}")


def _verdict(doc: dict) -> str:
    try:
        return "proved: " + certcheck.check_certificate(copy.deepcopy(doc))
    except certcheck.NotProved as exc:
        return f"not proved: {exc}"


@pytest.fixture(scope="module")
def thin_cert():
    S = thin_set(W)
    return S, certify_common_stabilizer(S, rng=0, methods=CHEAP)


# ------------------------------------------------------------ the exact LP


def test_float_lp_is_undecided_and_the_exact_one_is_the_closed_form():
    st = jury2_system(thin_set(W))
    assert solve_strict(st).feasible is None  # the precision limit: HiGHS cannot tell
    ex = solve_strict_exact(st)
    assert ex.t == Fraction(W) / 2 and ex.certificate is None
    assert ex.x == (1 - Fraction(W) / 2, Fraction(0))


@pytest.mark.parametrize("w, t", [(0.0, Fraction(0)), (-W, -Fraction(W) / 2)])
def test_exact_lp_refutes_touching_and_disjoint_sets(w, t):
    """``w = 0``: the sets touch at ``k1 = 1`` (t* = 0, nothing strict); ``w < 0``: a gap."""
    st = jury2_system(thin_set(w))
    ex = solve_strict_exact(st)
    assert ex.t == t and ex.x is None and ex.certificate is not None
    y = ex.certificate.multipliers
    assert min(y) >= 0 and max(y) == 1
    for col in range(st.n):
        assert sum(yj * st.G[j][col] for yj, j in zip(y, ex.certificate.row_index, strict=True)) == 0
    assert sum(yj * st.c[j] for yj, j in zip(y, ex.certificate.row_index, strict=True)) <= 0


def test_exact_simplex_matches_highs_on_random_strict_systems(monkeypatch):
    """t* agrees with HiGHS, and exactly between the warm start (HiGHS's basis) and the cold
    two-phase simplex (the optimum is unique even when the optimal basis is not)."""
    from lqr_meta_analysis.certify import _lp

    rng = np.random.default_rng(20)
    for _ in range(40):
        n, m = int(rng.integers(1, 4)), int(rng.integers(2, 10))
        G, c = rng.normal(size=(m, n)), rng.normal(size=m)
        st = StrictSystem([[Fraction(float(v)) for v in r] for r in G], [Fraction(float(v)) for v in c],
                          [str(j) for j in range(m)], n)
        ex, fl = solve_strict_exact(st), solve_strict(st)
        with monkeypatch.context() as mp:
            mp.setattr(_lp, "_float_basis", lambda st, keep: None)
            assert solve_strict_exact(st).t == ex.t
        assert fl.t is not None and abs(float(ex.t) - fl.t) < 1e-7
        if ex.t > 0:
            assert ex.x is not None
            assert all(sum(g * x for g, x in zip(row, ex.x, strict=True)) < cj
                       for row, cj in zip(st.G, st.c, strict=True))
        else:
            assert ex.x is None and ex.certificate is not None


def test_exact_simplex_closed_form_and_infeasible():
    # min -y0 - y1 s.t. y0 + 2 y1 + y2 = 4, 3 y0 + y1 + y3 = 6: optimum at y0 = 8/5, y1 = 6/5
    A = [[Fraction(v) for v in r] for r in ([1, 2, 1, 0], [3, 1, 0, 1])]
    cost = [Fraction(-1), Fraction(-1), Fraction(0), Fraction(0)]
    y, basis = exact_simplex(A, [Fraction(4), Fraction(6)], cost)
    assert y[:2] == [Fraction(8, 5), Fraction(6, 5)] and sorted(basis) == [0, 1]
    assert exact_simplex([[Fraction(1), Fraction(1)]], [Fraction(-1)], [Fraction(0), Fraction(0)]) is None


# ------------------------------------------------------------ the exact Schur test


HALF = 1 - Fraction(W) / 2


@pytest.mark.parametrize("K, stable", [((HALF, Fraction(0)), True),
                                        ((Fraction(1), Fraction(0)), False),  # det = 1 for S0
                                        ((HALF, Fraction(W)), False),  # S1: |k2| > 1 + det
                                        ((1 - Fraction(W) / 4, Fraction(W) / 8), True)])
def test_schur_test_is_the_closed_form(K, stable):
    assert prove_schur_stabilizer(thin_set(W), [list(K)]).proved is stable


def test_schur_failure_matches_numpy_roots():
    rng = np.random.default_rng(3)
    for _ in range(40):
        d, k = int(rng.integers(1, 5)), int(rng.integers(1, 3))
        A, B, K = rng.normal(size=(d, d)), rng.normal(size=(d, k)), rng.normal(size=(k, d)) / 2
        rho = float(max(abs(np.linalg.eigvals(A - B @ K))))
        if abs(rho - 1) < 1e-6:
            continue
        q = [[[Fraction(float(v)) for v in r] for r in M] for M in (A, B, K)]
        assert (certcheck.schur_failure(*q) is None) is (rho < 1)


# ------------------------------------------------------------ the stabilizer and its certificate


def test_thin_set_is_certified_by_an_exact_witness_and_proved(thin_cert):
    S, c = thin_cert
    assert (c.status, c.method, c.proved, c.exact_witness) == ("certified", "jury_lp", True, True)
    assert c.K_exact == ((1 - Fraction(W) / 2, Fraction(0)),)
    assert c.P is None and c.decay_rate is None
    # numpy on the float rounding (exact here: 1 - 2^-41 is a float) agrees, within 1e-12 of 1
    assert 1 - 1e-12 < c.max_rho < 1
    assert not c.verification.ok  # the Lyapunov margins cannot see it: that is the point
    assert c.proof.block == {"kind": "schur_cohn", "K": [["2199023255551/2199023255552", "0"]]}
    assert c.to_dict()["K_exact"] == [["2199023255551/2199023255552", "0"]]


def test_certificate_verifies_and_tampering_fails(thin_cert, tmp_path, capsys):
    S, c = thin_cert
    doc = certificate_document(S, c.proof)
    assert _verdict(doc).startswith("proved: K stabilizes all 2 systems")
    path = tmp_path / "thin.json"
    path.write_text(json.dumps(doc))
    assert main(["verify", str(path)]) == 0
    assert "PROVED" in capsys.readouterr().out

    def tampered(f) -> str:
        t = copy.deepcopy(doc)
        f(t)
        return _verdict(t)

    def digit(t):  # ...551/...552 -> ...553/...552: k1 = 1 + 2^-41, outside
        t["stabilizer"]["K"][0][0] = "2199023255553/2199023255552"

    def k2(t):
        t["stabilizer"]["K"][0][1] = "1/1099511627776"  # k2 = 2^-40 > 1 + det(A1 - bK) = 2^-41

    def system(t):  # S1's a_0 = -2 + w/2: its stabilizing set starts at k1 = 1 - w/2, the witness
        t["systems"]["items"][1]["A"][1][0] = (2.0 - W / 2).hex()
        rehash(t)

    assert tampered(digit).startswith("not proved: system 0 ('S0'): every root")
    assert tampered(k2).startswith("not proved: system 1 ('S1'): every root")
    assert tampered(system).startswith("not proved: system 1 ('S1')")
    assert "sha256" in tampered(lambda t: t["systems"]["items"][1]["A"][1].__setitem__(0, (2.0).hex()))
    with pytest.raises(certcheck.Malformed, match="stabilizer.kind"):
        certcheck.check_certificate({**doc, "stabilizer": {**doc["stabilizer"], "kind": "guess"}})


def test_thin_d3_set_is_certified_through_the_k1_hull():
    """d = 3: no exact LP; the float hull LP is undecided, its exact interior point is proved."""
    S = thin_set(W, d=3)
    c = certify_common_stabilizer(S, rng=0, methods=CHEAP)
    assert (c.status, c.method, c.proved) == ("certified", "coeff_hull", True)
    k1 = c.K_exact[0][0]
    assert 1 - Fraction(W) < k1 < 1  # the closed-form necessary condition |a_i + k1| < 1
    assert certcheck.check_certificate(certificate_document(S, c.proof)).startswith("K stabilizes all 2")


def test_exact_refutation_when_the_float_lp_decides_nothing(monkeypatch):
    """The touching set (w = 0) with a float LP that decides nothing: the exact simplex refutes it,
    and the standalone checker proves its multipliers."""
    from lqr_meta_analysis.certify import stabilizer
    from lqr_meta_analysis.certify._lp import LPResult

    monkeypatch.setattr(stabilizer, "solve_strict", lambda st, **kw: LPResult(None, None, None, None, "stub"))
    S = thin_set(0.0)
    c = certify_common_stabilizer(S, rng=0, methods=CHEAP)
    assert (c.status, c.method, c.proved) == ("refuted", "jury_lp", True)
    assert "exact simplex in rationals: t* = 0" in c.message
    assert certcheck.check_certificate(certificate_document(S, c.proof)).startswith("no K stabilizes all 2")


def test_sets_the_float_pipeline_decides_are_unchanged():
    """A wide thin set (w = 2^-20): the float Chebyshev witness passes, no exact witness."""
    c = certify_common_stabilizer(thin_set(2.0**-20), rng=0, methods=CHEAP)
    assert c.status == "certified" and c.K_exact is None and c.P is not None
    assert "exact simplex" not in c.attempts[3].message


def test_cli_check_proves_the_thin_set_and_writes_a_verifiable_certificate(tmp_path, capsys):
    from lqr_meta_analysis.io import save_systems

    path, out, cert = tmp_path / "thin.json", tmp_path / "out.json", tmp_path / "cert.json"
    save_systems(thin_set(W), path)
    code = main(["check", str(path), "--quick", "--methods", ",".join(CHEAP), "--json", str(out),
                 "--certificate", str(cert)])
    data = json.loads(out.read_text())
    assert (code, data["verdict"], data["decided_by"], data["proof"]["verdict"]) == (
        0, "certified", "jury_lp", "proved")
    assert json.loads(cert.read_text())["stabilizer"]["kind"] == "schur_cohn"
    capsys.readouterr()
    assert main(["verify", str(cert), str(path)]) == 0
    assert capsys.readouterr().out.startswith("PROVED")
