"""COMPleib plant families: the copied data's published structure, the zero-order hold, the
bundled sets and a common stabilizer of the two families that ``lqr-meta check`` proves."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from lqr_meta_analysis import examples, spectral_radius
from lqr_meta_analysis.errors import ValidationError
from lqr_meta_analysis.examples import compleib
from lqr_meta_analysis.tasks.adapters import rk4_step

#: ZOH against an independent formula: both are a few matrix products/exponentials of entries
#: up to ~1.5e3 (WEC), so agreement to 1e-12 of the largest entry is rounding, not method.
ZOH_RTOL = 1e-12


def test_models_have_compleib_dimensions():
    for m in ("WEC1", "WEC2", "WEC3"):
        A, B = compleib.continuous(m)
        assert A.shape == (10, 10) and B.shape == (10, 3)
    for m in ("AC7", "AC8", "ROC2"):
        A, B = compleib.continuous(m)
        assert A.shape == (9, 9) and B.shape == (9, 1)


def test_wind_speeds_change_only_the_rotor_row():
    """COMPleib: WEC2 and WEC3 are WEC1 at v = 16, 20 m/s; only A(3, [1 3 4]) changes."""
    A1, B1 = compleib.continuous("WEC1")
    for m in ("WEC2", "WEC3"):
        A, B = compleib.continuous(m)
        np.testing.assert_array_equal(B, B1)
        assert sorted(zip(*np.nonzero(A != A1), strict=True)) == [(2, 0), (2, 2), (2, 3)]
    # the aerodynamic damping grows with the wind speed: A(3, 1) = -5.5, -33.7, -70.9
    assert [compleib.continuous(m)[0][2, 0] for m in ("WEC1", "WEC2", "WEC3")] == [-5.5005, -33.69, -70.878]


def test_aircraft_share_the_airframe_structure():
    """AC7, AC8, ROC2: one aircraft (Gangsaas et al.); the same actuator and gust states (rows
    4-9 have one zero pattern, columns 6 and 9 do not enter the airframe rows 1-3), the pitch
    integrator theta' = q and a unit-gain first-order actuator driven by u."""
    A7, B7 = compleib.continuous("AC7")
    for m in ("AC8", "ROC2"):
        A, B = compleib.continuous(m)
        np.testing.assert_array_equal(A[3:] != 0, A7[3:] != 0)
        np.testing.assert_array_equal(B != 0, B7 != 0)
        assert not A[:3, [5, 8]].any()
    for m in ("AC7", "AC8", "ROC2"):
        A, B = compleib.continuous(m)
        np.testing.assert_array_equal(A[3], np.eye(9)[2])
        assert B[5, 0] == -A[5, 5]  # unit-gain actuator: 30/(s + 30), 50/(s + 50)


@pytest.mark.parametrize(
    ("model", "unstable"),
    [
        ("WEC1", [0.0082]),
        ("AC7", [0.1724 - 0.2364j, 0.1724 + 0.2364j]),
        ("AC8", [0.0122]),
        ("ROC2", [0.2193]),
    ],
)
def test_open_loop_unstable_modes(model, unstable):
    """The unstable poles of the copied data (a wrong digit in a dominant entry moves them)."""
    lam = np.linalg.eigvals(compleib.continuous(model)[0])
    found = np.sort_complex(lam[lam.real > 0])
    np.testing.assert_allclose(found, np.sort_complex(np.array(unstable)), atol=1e-4)


def test_wec2_wec3_are_open_loop_stable():
    for m in ("WEC2", "WEC3"):
        assert np.max(np.linalg.eigvals(compleib.continuous(m)[0]).real) < 0


@pytest.mark.parametrize("model", list(compleib.MODELS))
def test_zoh_matches_closed_form(model):
    """A_d = expm(A dt) and B_d = A^{-1}(A_d - I) B (every A here is invertible; the reference
    B_d loses cond(A) ulps, up to 6.6e6 for WEC1, hence the tolerance scaled by cond(A))."""
    A, B = compleib.continuous(model)
    dt = 0.01
    Ad, Bd = compleib.zoh(A, B, dt)
    Ad_ref = scipy.linalg.expm(A * dt)
    Bd_ref = np.linalg.solve(A, (Ad_ref - np.eye(len(A))) @ B)
    np.testing.assert_allclose(Ad, Ad_ref, rtol=0, atol=ZOH_RTOL * np.abs(Ad_ref).max())
    tol_B = 10 * np.linalg.cond(A) * np.finfo(float).eps * np.abs(Bd_ref).max()
    np.testing.assert_allclose(Bd, Bd_ref, rtol=0, atol=tol_B)


def test_zoh_is_the_flow_with_the_input_held():
    """One ZOH step equals integrating dx/dt = A x + B u with u constant (RK4, 2000 substeps)."""
    A, B = compleib.continuous("AC8")
    dt = compleib.FAMILIES["compleib-ac-transport"].dt
    Ad, Bd = compleib.zoh(A, B, dt)
    rng = np.random.default_rng(0)
    x, u = rng.standard_normal((1, 9)), rng.standard_normal((1, 1))
    y = x.copy()
    for _ in range(2000):
        y = rk4_step(lambda z, v: z @ A.T + v @ B.T, y, u, dt / 2000)
    np.testing.assert_allclose(x @ Ad.T + u @ Bd.T, y, rtol=1e-12, atol=1e-12)


def test_zoh_semigroup():
    """Two steps of dt are one step of 2 dt: (A_d^2, A_d B_d + B_d)."""
    A, B = compleib.continuous("WEC2")
    Ad, Bd = compleib.zoh(A, B, 0.01)
    Ad2, Bd2 = compleib.zoh(A, B, 0.02)
    np.testing.assert_allclose(Ad @ Ad, Ad2, atol=ZOH_RTOL * np.abs(Ad2).max())
    np.testing.assert_allclose(Ad @ Bd + Bd, Bd2, atol=ZOH_RTOL * np.abs(Bd2).max())


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([[0.0, 1.0]], [[1.0]], 0.1), r"zoh: expected A \(n x n\) and B \(n x k\), got A \(1, 2\)"),
        (([[0.0]], [[1.0], [2.0]], 0.1), r"got A \(1, 1\) and B \(2, 1\)"),
        (([[0.0]], [[1.0]], 0.0), "dt must be finite and > 0, got 0.0"),
        (([[0.0]], [[1.0]], float("nan")), "dt must be finite and > 0, got nan"),
    ],
)
def test_zoh_rejects_bad_input(args, match):
    with pytest.raises(ValidationError, match=match):
        compleib.zoh(*args)


def test_unknown_names():
    with pytest.raises(ValidationError, match="unknown COMPleib model 'AC99'; bundled: WEC1"):
        compleib.continuous("AC99")
    with pytest.raises(ValidationError, match="unknown COMPleib family 'x'; bundled: compleib-wec"):
        compleib.family("x")


@pytest.mark.parametrize("name", list(compleib.FAMILIES))
def test_dt_follows_the_stated_rule(name):
    """dt is the largest value of the 1-2-5 series with dt * max_i |lambda(A_i)| <= 1."""
    fam = compleib.FAMILIES[name]
    fastest = max(np.max(np.abs(np.linalg.eigvals(compleib.continuous(m)[0]))) for m in fam.models)
    series = sorted(c * 10.0**e for e in range(-4, 1) for c in (1, 2, 5))
    assert fam.dt == max(v for v in series if v * fastest <= 1 + 1e-12)


@pytest.mark.parametrize("name", list(compleib.FAMILIES))
def test_bundled_set_is_the_discretized_family(name):
    S = examples.load(name)
    fam = compleib.FAMILIES[name]
    assert list(S.names) == list(fam.models)
    for s, m in zip(S, fam.models, strict=True):
        Ad, Bd = compleib.zoh(*compleib.continuous(m), fam.dt)
        np.testing.assert_allclose(s.A, Ad, rtol=0, atol=1e-14 * np.abs(Ad).max())
        np.testing.assert_allclose(s.B, Bd, rtol=0, atol=1e-14 * np.abs(Bd).max())
        for M in (s.Q, s.R, s.Psi, s.Sigma0):
            np.testing.assert_array_equal(M, np.eye(len(M)))


def test_provenance_names_the_commit_and_the_license():
    for name in compleib.FAMILIES:
        i = examples.info(name)
        p = i.provenance
        assert len(p["commit"]) == 40 and int(p["commit"], 16) >= 0
        assert p["commit"] in p["url"] and p["path"] in p["url"] and p["repository"] in p["url"]
        assert p["dt"] == compleib.FAMILIES[name].dt and p["discretization"] == "zero-order hold"
        assert p["commit"][:7] in i.source and i.license == compleib.LICENSE


#: Witness gains of ``lqr-meta check NAME`` (proved exactly there), rounded to 4 digits; the
#: rounding moves max rho by < 4e-4, so these stay common stabilizers with a margin.
WITNESS = {
    "compleib-wec": [
        [1.593, -0.1901, -1.262, -0.9904, 0.06595, -0.4835, -0.7794, -0.8741, -0.201, 0.2212],
        [0.1531, 0.0294, -0.1651, -0.8042, 0.01115, 0.1912, 0.2634, 0.4169, 0.009354, -0.09234],
        [0.03306, 0.005146, 0.02697, 0.02721, 0.04499, -0.005973, -0.07969, 0.03092, 0.1846, -0.1366],
    ],
    "compleib-ac-transport": [[1.282, 0.1596, -0.914, -1.688, 0.2552, 0.2248, 0.0533, 0.01865, 6.81e-05]],
}


@pytest.mark.parametrize(("name", "rho_max"), [("compleib-wec", 0.93), ("compleib-ac-transport", 0.992)])
def test_documented_common_stabilizer(name, rho_max):
    """A common stabilizer of the real plants, re-checked here: rho < 1 and a positive definite
    solution of every closed loop's Lyapunov equation P = I + A_K^T P A_K."""
    S = examples.load(name)
    K = np.array(WITNESS[name])
    assert all(spectral_radius(s, np.zeros_like(K)) > 0.998 for s in S)  # slow open loops near z = 1
    for s in S:
        assert spectral_radius(s, K) < rho_max
        A_K = s.A - s.B @ K
        P = scipy.linalg.solve_discrete_lyapunov(A_K.T, np.eye(S.d))
        np.testing.assert_allclose(P - A_K.T @ P @ A_K, np.eye(S.d), atol=1e-6 * np.abs(P).max())
        assert np.linalg.eigvalsh(P)[0] >= 1.0
