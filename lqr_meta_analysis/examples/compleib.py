"""Real plant families from COMPleib: one plant at several operating points, discretized.

COMPleib (F. Leibfritz, "COMPl_eib: COnstrained Matrix-optimization Problem library -- a
collection of test examples for nonlinear semidefinite programs, control system design and
related problems", Tech. Report, Univ. Trier, 2004) collects continuous-time plants
``dx/dt = A x + B u (+ B1 w)``. Three of its plant groups are the same plant linearized at
different operating points, which makes them "similar systems" in the sense of the paper:

======================  =======  ================================================================
family                  (d, k)   COMPleib models
======================  =======  ================================================================
compleib-wec            (10, 3)  WEC1, WEC2, WEC3: wind energy conversion system at wind speeds
                                 v = 12, 16, 20 m/s (M. Steinbuch, PhD thesis, Delft 1989, A.5)
compleib-ac-transport   (9, 1)   AC7, AC8: Boeing transport aircraft at the flight conditions
                                 VMIN and CRUISE (D. Gangsaas et al., IEEE TAC 31(11), 1986)
compleib-ac-transport3  (9, 1)   AC7, AC8 and the 9-state plant of ROC2 (the same aircraft at
                                 the flight condition VFC/MFC, before COMPleib appends its one
                                 controller state)
======================  =======  ================================================================

The matrices below are COMPleib's ``A`` and ``B`` copied digit for digit from ``COMPleib.m``
version 1.1 (:data:`SOURCE`); ``tests/test_compleib.py`` checks the published structure (which
entries the operating points change) and the zero-order-hold discretization.

**Choices made here** (COMPleib is continuous time and gives no LQR weights):

* Discretization: zero-order hold, ``A_d = e^{A dt}``, ``B_d = int_0^dt e^{A s} ds B``
  (:func:`zoh`). ``dt`` per family (:data:`FAMILIES`) is the largest value of the 1-2-5
  series with ``dt * max_i |lambda(A_i)| <= 1``: the fastest open-loop mode decays by at most
  ``e^{-1}`` per step, so every mode is resolved (WEC: ``max |lambda| = 84.3``, ``dt = 0.01``
  s; aircraft: the 50 rad/s actuator pole of AC8, ``dt = 0.02`` s). The slow modes then sit
  near ``z = 1`` (open-loop ``rho(A_d)`` between 0.9987 and 1.0044).
* Weights ``Q = I``, ``R = I``, ``Psi = I``, ``Sigma0 = I``. For the WEC models COMPleib's own
  default performance output (``C1 = I``, ``D12 = [0; I]``) gives ``C1^T C1 = I`` and
  ``D12^T D12 = I`` plus a cross term ``x^T C1^T D12 u``, which the paper's cost has no place
  for and which is dropped; the aircraft's ``C1, D12`` (a rank-one output for H2/H-infinity
  design) are not used. COMPleib's noise input ``B1`` is rank deficient, so ``Psi = I``.

**License.** No license text accompanies the public copy used here: the header of
``COMPleib.m`` names its author and references but states no terms, and the source repository
has no license file. The data are published benchmark plants; cite Leibfritz (2004) and the
original papers named above when using them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ValidationError
from ..systems import LQRSystem, SystemSet

__all__ = ["SOURCE", "LICENSE", "FAMILIES", "Family", "MODELS", "continuous", "zoh", "family"]

#: Where the data were copied from (a public copy of COMPleib 1.1 on GitHub).
SOURCE = {
    "library": "COMPleib 1.1 (F. Leibfritz), COMPleib.m dated 09.03.2005",
    "repository": "xi1ngang/Hinf-structured-output-Feedback",
    "path": "COMPlib_r1_1/COMPleib.m",
    "commit": "33dce0f47b42db9d8ab90750cb3da0bd8c5da907",
    "blob": "33b89d688da26fa300cafd03621e13c689d684c3",
    "sha256": "ac65f268f36dcffd392a3e81aa690438f90ea29d984af305009c0e3e833f4bc5",
    "url": "https://github.com/xi1ngang/Hinf-structured-output-Feedback/blob/"
    "33dce0f47b42db9d8ab90750cb3da0bd8c5da907/COMPlib_r1_1/COMPleib.m",
}

#: What is known of the terms (see the module docstring).
LICENSE = (
    "COMPleib benchmark data (F. Leibfritz 2004); no license text in the public copy "
    "(COMPleib.m 1.1 header, source repository); cite Leibfritz 2004 and the plants' papers"
)


def _wec(row3: list[float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """COMPleib's WEC block: the operating points differ only in ``A(3, 1:4)`` (MATLAB indices)."""
    A = np.zeros((10, 10))
    A[0, 0] = -5.0e0
    A[1, 2] = 1.0e0
    A[2, 0:4] = row3
    A[2, 6:10] = [1.6968e2, 3.6137e1, 3.6137e1, 1.4483e2]
    A[3, 1:3] = [1.4164e3, 3.1250e0]
    A[3, 6:10] = [-1.6968e2, -3.6137e1, -3.6137e1, -1.4483e2]
    A[4, 3:5] = [9.5493e-2, -1.0e1]
    A[5, 5] = -1.0e1
    A[6, 3] = 7.8416e0
    A[6, 5:10] = [1.1552e-1, -1.2571e3, 1.0151e3, 1.0111e3, 4.9909e2]
    A[7, 3] = 4.6042e0
    A[7, 5:10] = [2.0960e0, -6.9313e2, 5.5933e2, 6.3131e2, 3.0618e2]
    A[8, 3] = 5.7968e0
    A[8, 5:10] = [-1.8671e0, -9.7681e2, 7.8851e2, 7.0825e2, 3.5508e2]
    A[9, 3] = -2.8663e0
    A[9, 5:10] = [-4.7856e-2, 4.1358e2, -3.4335e2, -3.4163e2, -2.1245e2]
    B = np.zeros((10, 3))
    B[0, 0] = 5.0e0
    B[5, 1] = 1.0e1
    B[6:10, 2] = [-3.0565e2, -1.6627e2, -2.3988e2, 9.6020e1]
    return A, B


def _aircraft(
    airframe: list[list[float]], actuator: tuple[float, float], gust: tuple[float, float]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """COMPleib's aircraft block (AC7, AC8, ROC2; MATLAB indices): the operating points differ in
    the airframe rows ``A(1:3, :)``, the actuator ``A(5, 6) = actuator[0]`` and its bandwidth
    ``A(6, 6) = -B(6) = -actuator[1]``, and the gust filter ``A(7:9, 7:9) = -gust[0] I`` with
    ``A(8, 9) = -A(9, 8) = gust[1]``; ``A(4, 3) = 1`` (``theta' = q``) and ``A(5, 5) = -20``."""
    A = np.zeros((9, 9))
    A[0:3] = airframe
    A[3, 2] = 1.0
    A[4, 4:6] = [-20.0, actuator[0]]
    A[5, 5] = -actuator[1]
    A[6, 6] = A[7, 7] = A[8, 8] = -gust[0]
    A[7, 8], A[8, 7] = gust[1], -gust[1]
    B = np.zeros((9, 1))
    B[5, 0] = actuator[1]
    return A, B


# fmt: off
_AC7 = _aircraft(
    [[-0.06254, 0.01888, 0, -0.56141, -0.02751, 0, 0.06254, -0.00123, 0],
     [0.01089, -0.99280, 0.99795, 0.00097, -0.07057, 0, -0.01089, 0.06449, 0],
     [0.07743, 1.67540, -1.31111, -0.00030, -4.25030, 0, -0.07743, -0.10883, 0]],
    actuator=(20.0, 30.0), gust=(0.88206, 0.00882),
)
_AC8 = _aircraft(
    [[-0.01365, 0.17800, 0.00017, -0.56100, -0.03726, 0, 0.01365, -0.01311, 0],
     [-0.01516, -0.75200, 1.00100, 0.00127, -0.06311, 0, 0.01516, 0.05536, 0],
     [0.00107, 0.07896, -0.87250, 0, -3.39900, 0, -0.00107, -0.00581, 0]],
    actuator=(10.72, 50.0), gust=(0.44470, 0.00440),
)
_ROC2 = _aircraft(
    [[-0.00702, 0.06339, 0.00518, -0.55566, -0.06112, 0, 0.00712, -0.00566, 0],
     [-0.01654, -0.38892, 1.00570, 0.00591, -0.04632, 0, 0.01654, 0.04018, 0],
     [0.00061, 0.35210, -0.47381, 0, 1.78620, 0, -0.00061, -0.03638, 0]],
    actuator=(20.0, 30.0), gust=(0.55454, 0.00555),
)
# fmt: on


#: The continuous-time plants ``(A, B)`` by COMPleib name, with the operating point.
MODELS: dict[str, tuple[str, tuple[NDArray[np.float64], NDArray[np.float64]]]] = {
    "WEC1": ("wind speed v = 12 m/s", _wec([-5.5005e0, -1.4791e3, -3.2812e0, -1.7889e-2])),
    "WEC2": ("wind speed v = 16 m/s", _wec([-3.3690e1, -1.4791e3, -3.3531e0, -8.9802e-2])),
    "WEC3": ("wind speed v = 20 m/s", _wec([-7.0878e1, -1.4791e3, -3.4321e0, -1.6877e-1])),
    "AC7": ("flight condition VMIN", _AC7),
    "AC8": ("flight condition CRUISE", _AC8),
    "ROC2": ("flight condition VFC/MFC", _ROC2),
}


@dataclass(frozen=True)
class Family:
    """A bundled COMPleib family: its models, sampling period ``dt`` (s) and a description."""

    name: str
    models: tuple[str, ...]
    dt: float
    description: str


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family(
            "compleib-wec",
            ("WEC1", "WEC2", "WEC3"),
            0.01,
            "COMPleib WEC1-3: wind turbine at v = 12, 16, 20 m/s, ZOH dt = 0.01 s, Q=R=Psi=I",
        ),
        Family(
            "compleib-ac-transport",
            ("AC7", "AC8"),
            0.02,
            "COMPleib AC7, AC8: transport aircraft at VMIN and CRUISE, ZOH dt = 0.02 s, Q=R=Psi=I",
        ),
        Family(
            "compleib-ac-transport3",
            ("AC7", "AC8", "ROC2"),
            0.02,
            "COMPleib AC7, AC8 and ROC2's plant: the aircraft at VMIN, CRUISE, VFC/MFC, ZOH dt = 0.02 s",
        ),
    )
}


def continuous(model: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """COMPleib's continuous-time ``(A, B)`` of ``model`` (copies; names in :data:`MODELS`)."""
    try:
        A, B = MODELS[model][1]
    except KeyError:
        raise ValidationError(f"unknown COMPleib model {model!r}; bundled: {', '.join(MODELS)}") from None
    return A.copy(), B.copy()


def zoh(A: ArrayLike, B: ArrayLike, dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Zero-order-hold discretization of ``dx/dt = A x + B u`` with sampling period ``dt``.

    The input is held constant over each period, so ``x_{t+1} = A_d x_t + B_d u_t`` exactly, with

    .. math:: A_d = e^{A\\,dt}, \\qquad B_d = \\int_0^{dt} e^{A s}\\, ds\\; B,

    both read off one matrix exponential (``scipy.signal.cont2discrete(..., method="zoh")``):
    ``exp([[A, B], [0, 0]] dt) = [[A_d, B_d], [0, I]]``.

    Examples
    --------
    A scalar integrator ``dx/dt = u``: ``A_d = 1``, ``B_d = dt``.

    >>> Ad, Bd = zoh([[0.0]], [[1.0]], 0.5)
    >>> float(Ad[0, 0]), float(Bd[0, 0])
    (1.0, 0.5)
    """
    from scipy.signal import cont2discrete

    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ValidationError(f"zoh: expected A (n x n) and B (n x k), got A {A.shape} and B {B.shape}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValidationError(f"zoh: the sampling period dt must be finite and > 0, got {dt!r}")
    n, k = B.shape
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, k))), float(dt), method="zoh")
    return np.asarray(Ad, dtype=np.float64), np.asarray(Bd, dtype=np.float64)


def family(name: str) -> SystemSet:
    """The bundled family ``name`` (:data:`FAMILIES`), discretized, with ``Q = R = Psi = Sigma0 = I``."""
    try:
        fam = FAMILIES[name]
    except KeyError:
        raise ValidationError(f"unknown COMPleib family {name!r}; bundled: {', '.join(FAMILIES)}") from None
    systems = [LQRSystem(*zoh(*continuous(m), fam.dt), name=m) for m in fam.models]
    return SystemSet(systems, name=name)
