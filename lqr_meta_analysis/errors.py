"""Exceptions raised by :mod:`lqr_meta_analysis`.

Every exception subclasses a built-in (:class:`ValueError`, :class:`OSError` or, for a
user-supplied task that fails, :class:`RuntimeError`), so
callers can catch either the specific class or the built-in. Messages name the
system, the matrix, its shape and what was expected.
"""

from __future__ import annotations

__all__ = [
    "ValidationError",
    "ShapeError",
    "NonFiniteError",
    "SymmetryError",
    "DefinitenessError",
    "NotStabilizingError",
    "NotStabilizableError",
    "FileFormatError",
    "TaskError",
]


class ValidationError(ValueError):
    """Base class for invalid systems, gains and hyperparameters."""


class ShapeError(ValidationError):
    """An array has the wrong number of dimensions or inconsistent shapes."""


class NonFiniteError(ValidationError):
    """An array contains NaN or Inf."""


class SymmetryError(ValidationError):
    """A matrix that must be symmetric is not (relative to its norm)."""


class DefinitenessError(ValidationError):
    """A matrix that must be positive (semi)definite is not."""


class NotStabilizingError(ValueError):
    """A gain ``K`` gives ``rho(A - B K) >= 1`` for some system.

    Attributes
    ----------
    system : str or None
        Name of the system that is destabilized.
    rho : float
        Spectral radius of the closed loop ``A - B K``.
    """

    def __init__(self, message: str, *, system: str | None = None, rho: float = float("nan")):
        super().__init__(message)
        self.system = system
        self.rho = rho


class NotStabilizableError(ValueError):
    """The DARE has no stabilizing solution (``(A, B)`` not stabilizable or
    ``(Q, A)`` not detectable)."""


class FileFormatError(ValueError):
    """A systems or gain file is malformed; the message names the path and field."""


class TaskError(RuntimeError):
    """A user-supplied task (or the entry point that builds the tasks) raised or broke its contract.

    The message names the task and the original exception (chained as ``__cause__``).

    Attributes
    ----------
    task : str or None
        Name of the task.
    """

    def __init__(self, message: str, *, task: str | None = None):
        super().__init__(message)
        self.task = task
