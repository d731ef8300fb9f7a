"""The branch tree of ``moment_sdp`` (issue 20): a (3, 2) set where the relaxation and one split
leave a half feasible, refuted by a tree of depth 2 whose leaves the standalone checker verifies;
the checker's tree rule on tampered certificates; the package's re-check of the tree."""

from __future__ import annotations

import dataclasses
import json
from fractions import Fraction

import numpy as np
import pytest
from test_certify_hard_sets import phase_diagram_set

from lqr_meta_analysis.certify import certify_common_stabilizer, standalone as certcheck
from lqr_meta_analysis.certify._moment import (
    BranchCertificate,
    branch_tree,
    moment_relaxation,
    relaxation_constraints,
    tree_gap,
)
from lqr_meta_analysis.certify._refutation import recheck_refutation
from lqr_meta_analysis.systems import LQRSystem, SystemSet

#: The tree set: the phase diagram's (3, 2) spread 0.25 set 8 (refuted by one split at z_0) pulled
#: toward its mean, A_i -> mean + ALPHA (A_i - mean) (B_i alike). At ALPHA = 0.96 the side z_0 <= s
#: of the split stays feasible (t* = 4.7e-4), and its two halves on z_7 are refuted.
ALPHA = 0.96


@pytest.fixture(scope="module")
def tree():
    S0, _ = phase_diagram_set(3, 2, 0.25, 8)
    Am, Bm = np.mean([s.A for s in S0], axis=0), np.mean([s.B for s in S0], axis=0)
    S = SystemSet([LQRSystem(Am + ALPHA * (s.A - Am), Bm + ALPHA * (s.B - Bm), name=s.name) for s in S0])
    c = certify_common_stabilizer(S, methods=("moment_sdp",))
    data = [([[Fraction(float(x)) for x in r] for r in s.A], [[Fraction(float(x)) for x in r] for r in s.B])
            for s in S]
    return S, c, data


def _check(S, block, data) -> str:
    return certcheck.check_moment(block, S.d, S.k, [s.label for s in S], data)


def test_a_set_that_needs_depth_two_is_refuted_and_verified(tree):
    """The single split leaves z_0 <= s feasible; the tree splits that half again and every leaf is
    refuted in exact arithmetic, accepted by the standalone checker and re-checked from the data."""
    S, c, _ = tree
    assert c.status == "refuted" and c.method == "moment_sdp" and c.proof.verdict == "proved"
    cert = c.refutation.certificate
    assert isinstance(cert, BranchCertificate) and max(len(p.path) for p in cert.pieces) == 2
    assert all(p.exact["ok"] and p.c < 0 for p in cert.pieces)
    assert tree_gap([p.path for p in cert.pieces]) is None
    levels = next(a for a in c.attempts if a.method == "moment_sdp").evidence["levels"]
    assert [lv["status"] for lv in levels if len(lv["path"]) == 1] == ["refuted", "feasible"]  # one split: no
    assert all(lv["t"] > 0 for lv in levels if lv["status"] == "feasible")
    assert c.proof.reason.endswith("on each of the 3 leaves of a tree of half-spaces")
    ok, how = recheck_refutation(S, c.refutation)
    assert ok and "every leaf of the tree (3 pieces" in how
    deep = [p for p in c.proof.block["pieces"] if isinstance(p["branch"], list)]
    assert len(deep) == 2 and any(r["source"] == ["branch", 1] for r in deep[0]["rows"])


def _drop_leaf(block):
    block["pieces"].pop()


def _duplicate_leaf(block):
    block["pieces"][2] = block["pieces"][1]


def _changed_multiplier(block):
    row = block["pieces"][0]["rows"][0]
    row["multiplier"] = str(Fraction(row["multiplier"]) * 2)


def _row_off_the_path(block):
    block["pieces"][0]["rows"].insert(0, {"source": ["branch", 1], "multiplier": "0"})


@pytest.mark.parametrize(("tamper", "error", "match"), [
    (_drop_leaf, certcheck.NotProved, "not the two sides of one hyperplane: at depth 1 no piece is on the "
     "side -1 of z_7"),
    (_duplicate_leaf, certcheck.NotProved, "at depth 2 a piece is repeated"),
    (_changed_multiplier, certcheck.NotProved, r"pieces\[0\]: the identity fails"),
    (_row_off_the_path, certcheck.Malformed, r"pieces\[0\]: branch row of level \[1\] not on the path of 1"),
])
def test_the_checker_rejects_a_tampered_tree(tree, tamper, error, match):
    """The tree rule is checked before the identities (cheap first); each case fails on its own rule."""
    S, c, data = tree
    block = json.loads(json.dumps(c.proof.block))
    tamper(block)
    with pytest.raises(error, match=match):
        _check(S, block, data)


def test_a_one_element_path_list_reads_as_the_single_half_space(tree):
    """The format before the tree wrote a depth-1 leaf's branch as one object; a list of one is the same."""
    S, c, data = tree
    block = json.loads(json.dumps(c.proof.block))
    assert isinstance(block["pieces"][0]["branch"], dict)
    block["pieces"][0]["branch"] = [block["pieces"][0]["branch"]]
    assert _check(S, block, data).endswith("tree of half-spaces")


@pytest.mark.parametrize("gap", [certcheck.tree_gap, tree_gap])
def test_tree_rule_on_hand_built_paths(gap):
    """Both implementations (the checker's and the package's) of the rule on paths alone."""
    a, b = (0, Fraction(1, 2)), (3, Fraction(-2))
    full = [((*a, 1),), ((*a, -1), (*b, 1)), ((*a, -1), (*b, -1))]
    assert gap(full) is None and gap([()]) is None
    assert "no piece is on the side -1 of z_3" in gap(full[:2])
    assert "different hyperplanes" in gap([((*a, 1),), ((3, Fraction(1, 2), -1),)])  # not complementary
    assert "different hyperplanes" in gap([((*a, 1),), ((0, Fraction(1, 3), -1),)])
    assert "repeated or has" in gap([*full, full[0]])
    assert "repeated or has" in gap([(), *full])
    assert "no piece is on the side -1 of z_0" in gap([full[0]])


def test_recheck_refuses_a_tree_with_a_missing_leaf_or_a_lone_half_space(tree):
    S, c, _ = tree
    cert = c.refutation.certificate
    missing = dataclasses.replace(cert, pieces=cert.pieces[:2])
    ok, how = recheck_refutation(S, dataclasses.replace(c.refutation, certificate=missing))
    assert not ok and not missing.ok and "no piece is on the side -1 of z_7" in how
    lone = dataclasses.replace(c.refutation, certificate=cert.pieces[0])
    why = "a single Positivstellensatz identity on a half-space covers not all of z-space"
    assert recheck_refutation(S, lone) == (False, why)


def test_the_work_budget_stops_the_tree_and_refutes_nothing(tree):
    S, _, _ = tree
    root = moment_relaxation(S, products="all")
    assert root.status == "feasible" and root.Y is not None
    out = branch_tree(S, root, max_nodes=1)
    assert out.certificate is None and len(out.nodes) == 1
    assert out.message == "work budget of 1 relaxations used up with 1 leaves refuted and 1 nodes open"
    with pytest.raises(ValueError, match="max_nodes >= 1"):
        branch_tree(S, root, max_nodes=0)


@pytest.mark.parametrize(("path", "match"), [
    (((0, 0.5, 0),), "side"),
    (((19, 0.5, 1),), r"coordinate in 0\.\.8"),
    (((0, 0.5, 1), (-1, 0.0, 1)), "branch 1"),
])
def test_relaxation_constraints_refuses_a_bad_half_space(tree, path, match):
    with pytest.raises(ValueError, match=match):
        relaxation_constraints(tree[0], "system", path)
