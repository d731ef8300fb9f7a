"""The step-function families (examples.lagged_pendulum, examples.magnetic_bearing, built on
examples._family): exact Jacobians against finite differences, seeded parameters, the tasks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lqr_meta_analysis.examples import lagged_pendulum as lp, magnetic_bearing as mb
from lqr_meta_analysis.tasks.adapters import StepFunctionTask

#: Central differences of a smooth step with h = 1e-6: truncation ~h^2 |f'''| (magnetic bearing:
#: measured 7e-9 at h = 1e-4 and 7e-11 at 1e-5, the h^2 law of an exact Jacobian) plus rounding
#: ~eps/h ~ 1e-10; 1e-8 leaves a factor 100.
FD_TOL = 1e-8
#: Both families have d = NX = 3 states and k = NU = 1 input.
NX, NU = 3, 1
#: (module, seed of its TRAIN, another seed) for each family.
FAMILIES = [(lp, 5, 7), (mb, 11, 13)]
MODULES = [mod for mod, *_ in FAMILIES]
PARAMS = [(mod, p) for mod in MODULES for p in mod.TRAIN + mod.HELDOUT]


def _short(v) -> str:
    """A test id: a module's last name, anything else as str."""
    return v.__name__.rsplit(".", 1)[-1] if hasattr(v, "__name__") else str(v)


def _jacobian(mod, p, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of the noiseless step of ``mod`` at x = 0, u = 0."""
    cols = []
    for j in range(NX + NU):
        e = np.zeros(NX + NU)
        e[j] = h
        f = mod.step(p, np.stack([e[:NX], -e[:NX]]), np.stack([e[NX:], -e[NX:]]))
        cols.append((f[0] - f[1]) / (2 * h))
    J = np.stack(cols, axis=1)
    return J[:, :NX], J[:, NX:]


@pytest.mark.parametrize(("mod", "p"), PARAMS, ids=[p.name for _, p in PARAMS])
def test_linearization_is_the_jacobian_of_the_step(mod, p):
    S = mod.linearized([p])
    A, B = _jacobian(mod, p)
    np.testing.assert_allclose(S[0].A, A, rtol=0, atol=FD_TOL)
    np.testing.assert_allclose(S[0].B, B, rtol=0, atol=FD_TOL)
    np.testing.assert_array_equal(mod.step(p, np.zeros((1, NX)), np.zeros((1, NU))), np.zeros((1, NX)))


@pytest.mark.parametrize(
    ("mod", "key"), [(mod, key) for mod in MODULES for key in sorted(mod.RANGES)], ids=_short
)
def test_linearization_sees_the_change_of_each_parameter(mod, key):
    """The Jacobian test is not vacuous: each parameter 10 % larger changes the Jacobian."""
    p = mod.TRAIN[0]
    A, B = _jacobian(mod, replace(p, **{key: 1.1 * getattr(p, key)}))
    S = mod.linearized([p])[0]
    assert max(np.max(np.abs(S.A - A)), np.max(np.abs(S.B - B))) > 100 * FD_TOL


@pytest.mark.parametrize(("mod", "seed", "other"), FAMILIES, ids=_short)
def test_family_is_seeded_and_within_its_ranges(mod, seed, other):
    assert mod.family(5, seed=seed) == mod.TRAIN
    assert mod.family(5, seed=other) != mod.TRAIN
    names = [p.name for p in mod.TRAIN + mod.HELDOUT]
    assert len(set(names)) == len(names) == 8
    for p in mod.TRAIN + mod.HELDOUT:
        for key, (lo, hi) in mod.RANGES.items():
            assert lo <= getattr(p, key) <= hi


@pytest.mark.parametrize("mod", MODULES, ids=_short)
def test_tasks_are_step_function_tasks(mod):
    for make, params in ((mod.tasks, mod.TRAIN), (mod.heldout, mod.HELDOUT)):
        T = make()
        assert all(isinstance(t, StepFunctionTask) and (t.d, t.k) == (NX, NU) for t in T)
        assert [t.name for t in T] == [p.name for p in params]
    S = mod.linearized()
    assert (S.d, S.k, len(S)) == (NX, NU, 5) and list(S.names) == [p.name for p in mod.TRAIN]


@pytest.mark.parametrize("mod", MODULES, ids=_short)
def test_same_seed_same_rollouts(mod):
    t = mod.tasks()[1]
    gains = np.broadcast_to(mod.K0, (4, NU, NX))
    a = t.rollout_costs(gains, horizon=30, rng=3).costs
    np.testing.assert_array_equal(a, t.rollout_costs(gains, horizon=30, rng=3).costs)
    assert not np.array_equal(a, t.rollout_costs(gains, horizon=30, rng=4).costs)
