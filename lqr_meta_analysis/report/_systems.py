"""The table of a system set that ``lqr-meta show`` prints and a notebook shows.

Per system: its name, the sampling weight ``p_i``, the open-loop spectral radius ``rho(A_i)``,
the optimal cost ``J_i* = Tr(P_i* Psi_i)`` (Prop. 1 of the paper at the DARE solution) and
``||K_i*||_F``; ``None`` for the last two when the system is not stabilizable.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import NotStabilizableError
from ..lqr import optimal_gain, spectral_radius
from ._model import Document, Section, Table, num, text, user

__all__ = ["system_rows", "build_systems_document"]


def system_rows(S: Any) -> list[dict[str, Any]]:
    """One dict per system: ``name, weight, open_loop_rho, stabilizable, optimal_cost, optimal_gain_norm``."""
    rows = []
    for s, w in zip(S, S.weights, strict=True):
        row: dict[str, Any] = {
            "name": s.label,
            "weight": float(w),
            "open_loop_rho": spectral_radius(s, np.zeros((s.k, s.d))),
        }
        try:
            K, P = optimal_gain(s)
            row.update(
                stabilizable=True,
                optimal_cost=float(np.sum(P * s.Psi)),
                optimal_gain_norm=float(np.linalg.norm(K)),
            )
        except NotStabilizableError:
            row.update(stabilizable=False, optimal_cost=None, optimal_gain_norm=None)
        rows.append(row)
    return rows


def build_systems_document(S: Any) -> Document:
    """The :class:`Document` of a system set: one table of :func:`system_rows` (JSON paths
    ``systems.<i>.<key>`` into ``{"systems": system_rows(S)}``)."""
    rows = system_rows(S)
    doc = Document(
        "systems",
        f"System set {S.name or ''}".strip(),
        f"SYSTEM SET {user(S.name) if S.name else '(unnamed)'}: {len(S)} systems, d = {S.d}, k = {S.k}",
        "run",
        "",
    )
    table = Table(
        "systems",
        "Per system: weight, open-loop spectral radius, optimal cost and gain (DARE)",
        ("system", "weight p_i", "rho(A_i)", "J_i*", "||K_i*||_F"),
        [
            (
                text(r["name"]),
                num(r["weight"], f"systems.{i}.weight"),
                num(r["open_loop_rho"], f"systems.{i}.open_loop_rho"),
                num(r["optimal_cost"], f"systems.{i}.optimal_cost"),
                num(r["optimal_gain_norm"], f"systems.{i}.optimal_gain_norm"),
            )
            for i, r in enumerate(rows)
        ],
        note=None
        if all(r["stabilizable"] for r in rows)
        else "n/a: the system is not stabilizable (no DARE solution).",
    )
    doc.sections.append(Section("systems", "Systems").add(table))
    return doc
