"""Result values shared by every certificate (results are data, never exceptions).

A :class:`MethodOutcome` records one method tried by a certificate (its verdict, time,
message and JSON-able evidence).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .._core.values import to_jsonable

__all__ = ["MethodOutcome", "STATUSES"]

#: Verdicts a method may return.
STATUSES = ("certified", "refuted", "inconclusive", "skipped")


@dataclass(frozen=True)
class MethodOutcome:
    """One method tried by a certificate.

    Attributes
    ----------
    method : str
        Name of the method (e.g. ``"pbh"``, ``"slab_lp"``, ``"cqlf_lmi"``).
    status : str
        One of ``"certified"``, ``"refuted"``, ``"inconclusive"``, ``"skipped"``.
    seconds : float
        Wall time spent.
    message : str
        One line saying what was found (and for a solver, its status).
    evidence : dict
        JSON-able numbers backing the verdict (gains, multipliers, residuals, ...).
    """

    method: str
    status: str
    seconds: float
    message: str
    evidence: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"method {self.method!r}: status {self.status!r} not in {STATUSES}")

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "status": self.status,
            "seconds": to_jsonable(self.seconds),
            "message": self.message,
            "evidence": to_jsonable(self.evidence),
        }
