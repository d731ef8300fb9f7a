"""The data check of a given gain over row-wise ellipsoids (certify/from_data.py, certify/ellipsoid.py).

The task is linear (the linearized lagged pendulum LP5-0 with its noise, first row 100x better
measured) so the verdict can be compared with the true system; statistical assertions hold with
the stated failure probability (0.05), the seed is fixed.
"""

from __future__ import annotations

import numpy as np

import lqr_meta_analysis as lm
from lqr_meta_analysis.certify.ellipsoid import identification_model_sets
from lqr_meta_analysis.certify.from_data import check_stability_from_data
from lqr_meta_analysis.examples import lagged_pendulum as lp
from lqr_meta_analysis.sysid.experiment import identify_tasks


def test_a_gain_the_isotropic_set_misses_is_certified_over_the_row_wise_set():
    """From 64 x 200 transitions at ``K0``: the isotropic ellipsoid does not certify ``K0``, the
    row-wise one (uniform ``p``) does, with the record's confidence; the set it decided over
    contains the true ``[A, B]`` (fails with probability <= 0.05) and ``K0`` stabilizes it."""
    from lqr_meta_analysis.certify.ellipsoid import certify_gain_from_data

    s0 = lp.linearized()[0]
    Psi = np.diag(np.square(lp.NOISE_STD))
    s = lm.LQRSystem(s0.A, s0.B, s0.Q, s0.R, Psi, Psi, name="LP")
    ident = identify_tasks([s], rollouts=64, horizon=200, input_noise=0.1, gain=lp.K0, rng=0)
    rec = ident.records[0]
    sets = identification_model_sets(ident.models[0].A, ident.models[0].B, rec, name="LP")
    assert len(sets) == 3 and sets[1].C[0, 0] < 0.05 * sets[1].C[1, 1]
    check = check_stability_from_data(ident.models, ident.records, gain=lp.K0)
    given = check.methods["ellipsoid_given"]
    assert check.status == "certified" and check.decided_by == "ellipsoid_given", check.message
    assert given.proof is not None and given.proof.proved
    np.testing.assert_allclose(check.models[0].C, sets[1].C, rtol=1e-15)
    assert check.confidence == rec.confidence == 0.95 and check.models[0].contains(s.A, s.B)
    assert max(abs(np.linalg.eigvals(s.A - s.B @ lp.K0))) < 1
    assert certify_gain_from_data([sets[0]], lp.K0, prove=False).status == "inconclusive"
