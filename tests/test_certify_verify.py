"""Tests of the numpy-only re-check (certify/verify.py) and the result helpers (certify/_result.py)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import pytest

from lqr_meta_analysis import LQRSystem, SystemSet
from lqr_meta_analysis.certify import MethodOutcome, to_jsonable, verify_common_stabilizer
from lqr_meta_analysis.certify.verify import decay_rate_of, lyapunov_certificates

#: Residual tolerance for Stein solutions (solver refines to ~1e-13 relative).
RES_TOL = 1e-12


def test_scalar_closed_form():
    """A = 0.5, K = 0: P = 1 / (1 - 0.25) = 4/3, P - A P A = 1, decay rate |A| = 0.5."""
    v = verify_common_stabilizer([LQRSystem([[0.5]], [[1.0]])], [[0.0]])
    row = v.per_system[0]
    assert v.ok and v.reasons == ()
    assert row.P_eig_min == pytest.approx(4 / 3, rel=1e-14)
    assert row.decrease_eig_min == pytest.approx(1.0, rel=1e-13)
    assert row.lyapunov_residual < RES_TOL
    assert row.decay_rate == pytest.approx(0.5, rel=1e-13)


def test_destabilizing_gain_fails_and_names_the_system():
    S = SystemSet([LQRSystem([[0.5]], [[1.0]], name="ok"), LQRSystem([[0.5]], [[-1.0]], name="bad")])
    v = verify_common_stabilizer(S, [[0.8]])  # 0.5 - 0.8 = -0.3 ; 0.5 + 0.8 = 1.3
    assert not v.ok and v.max_rho == pytest.approx(1.3)
    assert any("'bad'" in r and "1.3" in r for r in v.reasons)
    assert v.per_system[0].chol_decrease and not v.per_system[1].chol_decrease


def test_wrong_lyapunov_matrix_fails_although_stable():
    """A = [[0.5, 2], [0, 0.5]] is Schur stable but ||A||_2 > 1, so P = I is no Lyapunov matrix."""
    S = [LQRSystem([[0.5, 2.0], [0.0, 0.5]], np.eye(2))]
    v = verify_common_stabilizer(S, np.zeros((2, 2)), np.eye(2))
    row = v.per_system[0]
    assert row.rho == pytest.approx(0.5) and not v.ok
    assert row.chol_P and not row.chol_decrease
    assert row.decay_rate == pytest.approx(np.linalg.norm(S[0].A, 2))
    assert verify_common_stabilizer(S, np.zeros((2, 2))).ok  # the Stein P works


def test_decay_rate_certificate_is_sharp_per_system():
    """For gamma > rho the scaled Stein P certifies A^T P A <= gamma^2 P; below rho nothing can."""
    A = np.array([[0.5, 2.0], [0.0, 0.5]])
    S = [LQRSystem(A, np.eye(2))]
    K = np.zeros((2, 2))
    P = lyapunov_certificates([A], gamma=0.55)
    assert verify_common_stabilizer(S, K, P, gamma=0.55).ok
    assert decay_rate_of(A, P[0]) <= 0.55 + 1e-12
    assert not verify_common_stabilizer(S, K, P, gamma=0.45).ok  # 0.45 < rho = 0.5
    assert lyapunov_certificates([A], gamma=0.5) is None
    Pg = P[0]
    assert np.allclose(A.T @ Pg @ A, 0.55**2 * (Pg - np.eye(2)), rtol=1e-12, atol=1e-10)


def test_common_P_is_broadcast_and_checked_for_every_system():
    S = SystemSet([LQRSystem([[0.5, 0.0], [0.0, 0.2]], np.eye(2)),
                   LQRSystem([[0.9, 0.0], [0.0, 0.1]], np.eye(2))])
    v = verify_common_stabilizer(S, np.zeros((2, 2)), np.eye(2))
    assert v.ok and [r.decrease_eig_min for r in v.per_system] == pytest.approx([0.75, 0.19])


def test_margin_is_enforced():
    """P - A^T P A = 0.19 I with P = I for A = 0.9 I: fails once margin exceeds 0.19."""
    S = [LQRSystem(0.9 * np.eye(2), np.eye(2))]
    assert verify_common_stabilizer(S, np.zeros((2, 2)), np.eye(2), margin=0.18).ok
    assert not verify_common_stabilizer(S, np.zeros((2, 2)), np.eye(2), margin=0.2).ok


def test_bad_inputs():
    S = SystemSet([LQRSystem([[0.5]], [[1.0]]), LQRSystem([[0.2]], [[1.0]])])
    with pytest.raises(ValueError, match="2 systems"):
        verify_common_stabilizer(S, [[0.0]], [np.eye(1)] * 3)
    with pytest.raises(ValueError, match="margin"):
        verify_common_stabilizer(S, [[0.0]], margin=-1)
    v = verify_common_stabilizer([LQRSystem(np.zeros((2, 2)), np.eye(2))], np.zeros((2, 2)),
                                 np.array([[1.0, 0.5], [0.0, 1.0]]))
    assert not v.ok and "not symmetric" in v.reasons[0]


def test_to_jsonable_and_method_outcome():
    @dataclass
    class D:
        x: float

    obj = {"a": np.array([[1.0, np.nan]]), "b": Fraction(1, 3), "c": D(np.inf), "d": (1 + 2j, np.int64(3))}
    out = to_jsonable(obj)
    assert out == {"a": [[1.0, None]], "b": "1/3", "c": {"x": None}, "d": [[1.0, 2.0], 3]}
    json.dumps(out, allow_nan=False)
    m = MethodOutcome("pbh", "certified", 0.1, "msg", {"w": np.ones(2)})
    assert m.to_dict()["evidence"] == {"w": [1.0, 1.0]}
    with pytest.raises(ValueError, match="status"):
        MethodOutcome("pbh", "maybe", 0.0, "")
    with pytest.raises(TypeError, match="object"):
        to_jsonable(object())


def test_symmetry_of_a_given_P_is_judged_relative_to_its_size():
    """The test scales with ||P||: at ||P|| ~ 1e8 an asymmetry of 1e-4 (relative 1e-12) passes,
    one of 1e-1 (relative 1e-9 > SYMMETRY_RTOL) is reported, naming the system."""
    from lqr_meta_analysis._core.validation import SYMMETRY_RTOL

    S = [LQRSystem(0.5 * np.eye(2), np.eye(2), name="big")]
    P = 1e8 * np.eye(2)
    small = P + np.array([[0.0, 1e-4], [0.0, 0.0]])
    large = P + np.array([[0.0, 1e-1], [0.0, 0.0]])
    assert 1e-4 < SYMMETRY_RTOL * np.linalg.norm(P, 1) < 1e-1
    assert verify_common_stabilizer(S, np.zeros((2, 2)), small).ok
    v = verify_common_stabilizer(S, np.zeros((2, 2)), large)
    assert not v.ok and "'big'" in v.reasons[0] and "not symmetric" in v.reasons[0]
