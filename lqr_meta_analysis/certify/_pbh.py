"""Per-system stabilizability by the Popov-Belevitch-Hautus (PBH) test.

``(A, B)`` is stabilizable iff ``rank [A - lambda I, B] = d`` for every eigenvalue ``lambda`` of
``A`` with ``|lambda| >= 1``. If not, a left vector ``w != 0`` with ``w^H A = lambda w^H`` and
``w^H B = 0`` exists; then ``w^H (A - B K) = lambda w^H`` for **every** ``K``, so ``lambda`` is a
closed-loop eigenvalue of every gain and no common stabilizer exists. The certificate is
``(lambda, w)`` with the residuals ``||w^H (A - lambda I)||`` and ``||w^H B||`` (``||w|| = 1``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["PBHMode", "PBHResult", "pbh_test", "PBH_RTOL"]

#: Relative tolerance: a mode is uncontrollable if sigma_min([A - lambda I, B]) <= PBH_RTOL * ||[A, B]||.
PBH_RTOL = 1e-10


@dataclass(frozen=True)
class PBHMode:
    """One eigenvalue ``lambda`` of ``A`` with ``|lambda| >= 1 - rtol`` and
    ``sigma_min([A - lambda I, B])``."""

    eigenvalue: complex
    sigma_min: float

    def to_dict(self) -> dict[str, Any]:
        return {"eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag], "sigma_min": self.sigma_min}


@dataclass(frozen=True)
class PBHResult:
    """PBH test of one system (:func:`pbh_test`).

    Attributes
    ----------
    name : str
    stabilizable : bool
    checked : tuple of PBHMode
        Every eigenvalue tested.
    scale : float
        ``||[A, B]||_2`` (the rank test is relative to it).
    eigenvalue : complex or None
        For a non-stabilizable system: the uncontrollable mode ``lambda`` (``|lambda| >= 1``).
    left_vector : ndarray of complex or None
        ``w^H`` with ``||w|| = 1``, ``w^H A = lambda w^H``, ``w^H B = 0`` (up to the residuals).
    residual_A, residual_B : float or None
        ``||w^H (A - lambda I)||`` and ``||w^H B||``.
    """

    name: str
    stabilizable: bool
    checked: tuple[PBHMode, ...]
    scale: float
    eigenvalue: complex | None = None
    left_vector: NDArray[np.complex128] | None = None
    residual_A: float | None = None
    residual_B: float | None = None

    @property
    def modulus(self) -> float | None:
        """``|lambda|`` of the uncontrollable mode."""
        return None if self.eigenvalue is None else abs(self.eigenvalue)

    def certificate(self) -> dict[str, Any]:
        """The refutation's numbers (``name``, ``stabilizable``, ``scale`` and for a
        non-stabilizable system ``eigenvalue``, ``modulus``, ``left_vector_re``/``_im``,
        ``residual_A``, ``residual_B``)."""
        out: dict[str, Any] = {"name": self.name, "stabilizable": self.stabilizable, "scale": self.scale}
        if self.eigenvalue is not None and self.left_vector is not None:
            out.update(
                eigenvalue=[self.eigenvalue.real, self.eigenvalue.imag],
                modulus=self.modulus,
                left_vector_re=self.left_vector.real.tolist(),
                left_vector_im=self.left_vector.imag.tolist(),
                residual_A=self.residual_A,
                residual_B=self.residual_B,
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        cert = self.certificate()
        return {"name": self.name, "stabilizable": self.stabilizable,
                "checked": [m.to_dict() for m in self.checked], **cert}


def pbh_test(system, *, rtol: float = PBH_RTOL) -> PBHResult:
    """PBH test of one system on its eigenvalues with ``|lambda| >= 1 - rtol``.

    Returns
    -------
    PBHResult
        ``stabilizable``, the modes checked with their ``sigma_min``, and for a non-stabilizable
        system the mode, its left vector ``w`` and the residuals.
    """
    A, B = system.A, system.B
    d = A.shape[0]
    scale = float(np.linalg.norm(np.hstack([A, B]), 2)) or 1.0
    lam_all = np.linalg.eigvals(A)
    checked = []
    worst = None
    for lam in lam_all:
        if abs(lam) < 1.0 - rtol:
            continue
        M = np.hstack([A - lam * np.eye(d), B.astype(complex)])
        U, sv, _ = np.linalg.svd(M)
        smin = float(sv[-1]) if sv.size == d else 0.0
        checked.append(PBHMode(eigenvalue=complex(lam), sigma_min=smin))
        if smin <= rtol * scale and (worst is None or smin < worst[0]):
            worst = (smin, lam, U[:, -1].conj())  # w^H M = sigma_min * v^H, w^H := U[:, -1]^H
    if worst is None:
        return PBHResult(name=system.label, stabilizable=True, checked=tuple(checked), scale=scale)
    _, lam, w_h = worst
    # real eigenvalue: take a real left vector when possible
    if abs(lam.imag) <= rtol * scale:
        lam = complex(lam.real, 0.0)
        ph = w_h[np.argmax(np.abs(w_h))]
        w_h = w_h / (ph / abs(ph))
        if np.max(np.abs(w_h.imag)) <= 1e-12:
            w_h = w_h.real.astype(complex)
    w_h = w_h / np.linalg.norm(w_h)
    return PBHResult(
        name=system.label,
        stabilizable=False,
        checked=tuple(checked),
        scale=scale,
        eigenvalue=complex(lam),
        left_vector=np.asarray(w_h, dtype=np.complex128),
        residual_A=float(np.linalg.norm(w_h @ (A - lam * np.eye(d)))),
        residual_B=float(np.linalg.norm(w_h @ B)),
    )
