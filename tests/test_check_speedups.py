"""The speed-ups of ``check`` (issue 20) compute the same numbers as the code they replace.

* :func:`~lqr_meta_analysis.certify._radii._vech_restrict` gathers the entries of
  ``D^+ Kr D`` (``D`` the duplication matrix) instead of forming the two dense products: equal
  to the products to the bit, signs of zeros included (the products are built here from an
  explicit ``D``).
* :func:`~lqr_meta_analysis.lqr.evaluate_clearly_stable` takes ``rho`` from the Schur form of the
  Cayley transform instead of an eigenvalue computation: every other field is
  :func:`~lqr_meta_analysis.lqr.evaluate`'s to the bit, ``rho`` agrees to eigenvalue rounding,
  and close to (or beyond) the stability boundary it is :func:`~lqr_meta_analysis.lqr.evaluate`.
"""

from __future__ import annotations

import numpy as np
import pytest

from lqr_meta_analysis import lqr
from lqr_meta_analysis.certify._radii import _vech_restrict
from lqr_meta_analysis.errors import NotStabilizingError
from lqr_meta_analysis.generate import similar_systems
from lqr_meta_analysis.systems import LQRSystem

#: ``rho`` from the Cayley transform's Schur form vs ``max |eigvals|``: both backward stable, for
#: these well-conditioned eigenvalues within a few ulps of each other.
RHO_RTOL = 1e-12


def _duplication(d: int) -> tuple[np.ndarray, np.ndarray]:
    """``D`` (``vec(X) = D vech(X)``, row-major ``vec``, ``vech`` over ``i <= j``) and ``D^+``."""
    idx = [(i, j) for i in range(d) for j in range(i, d)]
    D = np.zeros((d * d, len(idx)))
    for c, (i, j) in enumerate(idx):
        D[i * d + j, c] = D[j * d + i, c] = 1.0
    return D, D.T / D.sum(axis=0)[:, None]


@pytest.mark.parametrize("seed", range(6))
def test_vech_restrict_is_the_duplication_products_to_the_bit(seed):
    rng = np.random.default_rng(seed)
    for _ in range(20):
        a, b = (int(x) for x in rng.integers(1, 8, size=2))
        X, Y = rng.standard_normal((a, b)), rng.standard_normal((a, b))
        X[rng.random((a, b)) < 0.3] = 0.0  # exact zeros, so signed zeros appear in the products
        Y[rng.random((a, b)) < 0.3] = -0.0
        Y *= 10.0 ** rng.integers(-6, 6)
        for Kr in (np.kron(X, Y), np.kron(X, Y) + np.kron(Y, X)):
            _, Dpa = _duplication(a)
            Db, _ = _duplication(b)
            ref = Dpa @ Kr @ Db
            got = _vech_restrict(Kr, a, b)
            np.testing.assert_array_equal(got, ref)
            np.testing.assert_array_equal(np.signbit(got), np.signbit(ref))


def test_evaluate_clearly_stable_is_evaluate_but_for_rho():
    S = similar_systems(6, 3, 4, spread=0.5, rng=3)
    rng = np.random.default_rng(0)
    for s in S:
        K0 = lqr.optimal_gain(s)[0]
        for K in (K0, K0 + 0.05 * rng.standard_normal(K0.shape)):
            ref, got = lqr.evaluate(s, K), lqr.evaluate_clearly_stable(s, K)
            for name in ("K", "A_K", "P", "Sigma", "E", "gradient"):
                np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
            assert got.cost == ref.cost
            assert got.rho == pytest.approx(ref.rho, rel=RHO_RTOL)


def test_schur_rho_of_complex_pairs_and_real_eigenvalues():
    """A block-diagonal ``F`` with a complex pair of modulus 0.9 and real eigenvalues -0.95, 0.3,
    rotated by an orthogonal ``Q``: rho = 0.95 from the Cayley transform's Schur form."""
    c, s_ = 0.9 * np.cos(1.1), 0.9 * np.sin(1.1)
    F = np.zeros((4, 4))
    F[:2, :2] = [[c, -s_], [s_, c]]
    F[2, 2], F[3, 3] = -0.95, 0.3
    Q, _ = np.linalg.qr(np.random.default_rng(1).standard_normal((4, 4)))
    F = Q @ F @ Q.T
    from lqr_meta_analysis._core.linalg import SteinSolver

    assert lqr._schur_rho(SteinSolver(F)) == pytest.approx(0.95, rel=RHO_RTOL)
    F[:, :] = Q @ np.diag([0.9, 0.5, 0.2, 0.1]) @ Q.T  # no complex pair
    assert lqr._schur_rho(SteinSolver(F)) == pytest.approx(0.9, rel=RHO_RTOL)


def test_evaluate_clearly_stable_defers_to_evaluate_near_and_beyond_the_boundary():
    s = LQRSystem([[1.5]], [[1.0]])
    near = [[0.5 + 1e-9]]  # rho = 1 - 1e-9: inside SCHUR_RHO_MARGIN, so evaluate's own rho
    assert lqr.evaluate_clearly_stable(s, near).rho == lqr.evaluate(s, near).rho
    for K in ([[0.5]], [[0.4]], [[2.5]], [[3.0]]):  # rho = 1, 1.1, 1 (eigenvalue -1), 1.5
        with pytest.raises(NotStabilizingError) as ref:
            lqr.evaluate(s, K, what="the trial gain")
        with pytest.raises(NotStabilizingError) as got:
            lqr.evaluate_clearly_stable(s, K, what="the trial gain")
        assert str(got.value) == str(ref.value) and got.value.rho == ref.value.rho
