"""Discrete-time LQR systems and sets of them (Section III-A of the paper).

A system is ``x_{t+1} = A x_t + B u_t + w_t`` with ``w_t ~ N(0, Psi)``, ``x_0 ~ N(0, Sigma0)``
and stage cost ``g(x, u) = x^T Q x + u^T R u``; policies are ``u = -K x`` with ``K`` of shape
``(k, d)``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._core.display import NotebookDisplay
from ._core.validation import as_matrix, check_definite, check_symmetric
from .errors import ShapeError, ValidationError

__all__ = ["LQRSystem", "SystemSet"]


def _readonly(M: NDArray[np.float64]) -> NDArray[np.float64]:
    M = M.copy()
    M.setflags(write=False)
    return M


@dataclass(frozen=True, eq=False)
class LQRSystem:
    """One ergodic LQR problem ``(A, B, Q, R, Psi)`` with initial covariance ``Sigma0``.

    Parameters
    ----------
    A : array_like, shape (d, d)
        State matrix.
    B : array_like, shape (d, k)
        Input matrix.
    Q : array_like, shape (d, d), optional
        State cost, symmetric positive semidefinite. Default identity.
    R : array_like, shape (k, k), optional
        Input cost, symmetric positive definite. Default identity.
    Psi : array_like, shape (d, d), optional
        Process-noise covariance, symmetric positive definite. Default identity.
    Sigma0 : array_like, shape (d, d), optional
        Covariance of ``x_0``, symmetric positive definite. Default identity.
    name : str, optional
        Used in every error message about this system.

    Raises
    ------
    ShapeError, NonFiniteError, SymmetryError, DefinitenessError
        (all :class:`ValueError`) naming the system, the matrix, its shape and what was expected.

    Notes
    -----
    The paper's Lemmas 1, 3 and 4 divide by ``sigma_min(Q)``; for a singular ``Q`` the attribute
    :attr:`sigma_min_Q` is 0 and those quantities are reported as undefined (NaN) by the
    certificates, never as a crash or an infinity.

    Examples
    --------
    >>> sys = LQRSystem([[0.9]], [[1.0]])
    >>> sys.d, sys.k, float(sys.Q[0, 0])
    (1, 1, 1.0)
    """

    # The fields hold validated read-only float64 arrays once __post_init__ has run; the
    # constructor takes array_like (None: identity), as declared by the __init__ stub below.
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    Q: NDArray[np.float64] = None  # type: ignore[assignment]  # None -> eye(d) in __post_init__
    R: NDArray[np.float64] = None  # type: ignore[assignment]  # None -> eye(k) in __post_init__
    Psi: NDArray[np.float64] = None  # type: ignore[assignment]  # None -> eye(d) in __post_init__
    Sigma0: NDArray[np.float64] = None  # type: ignore[assignment]  # None -> eye(d) in __post_init__
    name: str | None = None
    sigma_min_Q: float = field(init=False, repr=False)
    sigma_min_R: float = field(init=False, repr=False)
    sigma_min_Psi: float = field(init=False, repr=False)

    if TYPE_CHECKING:
        # For type checkers only (at run time the dataclass generates __init__ with these
        # parameters): the inputs are array_like, not yet the validated arrays of the fields.
        def __init__(
            self,
            A: ArrayLike,
            B: ArrayLike,
            Q: ArrayLike | None = None,
            R: ArrayLike | None = None,
            Psi: ArrayLike | None = None,
            Sigma0: ArrayLike | None = None,
            name: str | None = None,
        ) -> None: ...

    def __post_init__(self) -> None:
        name = self.name
        who = f"system {name!r}" if name is not None else "system"
        A = as_matrix(self.A, "A", system=name)
        d = A.shape[0]
        if A.shape != (d, d):
            raise ShapeError(f"{who}: A must be square (d x d), got shape {A.shape}")
        B = as_matrix(self.B, "B", system=name)
        if B.shape[0] != d:
            raise ShapeError(
                f"{who}: B has {B.shape[0]} rows but A is {A.shape}; expected B of shape ({d}, k)"
            )
        k = B.shape[1]
        if k == 0 or d == 0:
            raise ShapeError(f"{who}: empty dimensions d={d}, k={k}")
        mats = {}
        for label, value, n, strict in (
            ("Q", self.Q, d, False),
            ("R", self.R, k, True),
            ("Psi", self.Psi, d, True),
            ("Sigma0", self.Sigma0, d, True),
        ):
            M = np.eye(n) if value is None else as_matrix(value, label, system=name, shape=(n, n))
            check_symmetric(M, label, system=name)
            M = 0.5 * M + 0.5 * M.T  # not 0.5 * (M + M.T): no overflow near the float max
            lam = check_definite(M, label, system=name, strict=strict)
            mats[label] = (M, max(lam, 0.0))
        set_ = object.__setattr__
        set_(self, "A", _readonly(A))
        set_(self, "B", _readonly(B))
        for label, (M, _) in mats.items():
            set_(self, label, _readonly(M))
        set_(self, "sigma_min_Q", mats["Q"][1])
        set_(self, "sigma_min_R", mats["R"][1])
        set_(self, "sigma_min_Psi", mats["Psi"][1])

    @property
    def d(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def k(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    @property
    def label(self) -> str:
        """The name, or ``"<unnamed>"``."""
        return self.name if self.name is not None else "<unnamed>"

    def closed_loop(self, K: ArrayLike) -> NDArray[np.float64]:
        """``A - B K``."""
        return self.A - self.B @ np.asarray(K, dtype=np.float64)

    def replace(self, **changes: object) -> LQRSystem:
        """A copy with some fields changed (validated again)."""
        fields = {f: getattr(self, f) for f in ("A", "B", "Q", "R", "Psi", "Sigma0", "name")}
        fields.update(changes)
        return LQRSystem(**fields)

    def __repr__(self) -> str:
        return f"LQRSystem(name={self.name!r}, d={self.d}, k={self.k})"


class SystemSet(NotebookDisplay, Sequence[LQRSystem]):
    """An ordered collection of systems sharing ``(d, k)``, with sampling weights ``p``.

    Parameters
    ----------
    systems : iterable of LQRSystem
        At least one system; all of one ``(d, k)``. Unnamed systems are named ``"S{i}"``.
    weights : array_like, optional
        Nonnegative sampling weights (the paper's distribution ``p``), normalized to sum 1.
        Default: equal weights.
    name : str, optional
        Name of the set.

    Examples
    --------
    >>> S = SystemSet([LQRSystem([[0.5]], [[1.0]]), LQRSystem([[0.7]], [[1.0]])])
    >>> len(S), S.d, S.k, [s.name for s in S], S.weights.tolist()
    (2, 1, 1, ['S0', 'S1'], [0.5, 0.5])
    """

    def __init__(
        self,
        systems: Iterable[LQRSystem],
        weights: ArrayLike | None = None,
        *,
        name: str | None = None,
    ) -> None:
        items = list(systems)
        if not items:
            raise ValidationError(f"system set {name!r} is empty; expected at least one system")
        for i, s in enumerate(items):
            if not isinstance(s, LQRSystem):
                raise TypeError(f"system set {name!r}: item {i} is {type(s).__name__}, expected LQRSystem")
            if s.name is None:
                items[i] = s.replace(name=f"S{i}")
        d, k = items[0].d, items[0].k
        for s in items[1:]:
            if (s.d, s.k) != (d, k):
                raise ShapeError(
                    f"system {s.name!r} has (d, k) = ({s.d}, {s.k}) but system {items[0].name!r} "
                    f"has ({d}, {k}); a set needs one common state and input dimension"
                )
        names = cast("list[str]", [s.name for s in items])  # every item is named by now (above)
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValidationError(f"system set {name!r}: duplicate system names {dup}")
        if weights is None:
            w = np.full(len(items), 1.0 / len(items))
        else:
            w = np.array(weights, dtype=np.float64).reshape(-1)
            if w.shape != (len(items),):
                raise ShapeError(
                    f"system set {name!r}: {w.size} weights for {len(items)} systems"
                )
            if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
                raise ValidationError(
                    f"system set {name!r}: weights must be finite, nonnegative and not all zero, "
                    f"got {w.tolist()}"
                )
            w = w / w.sum()
        w.setflags(write=False)
        self._systems: tuple[LQRSystem, ...] = tuple(items)
        self.weights: NDArray[np.float64] = w
        self.name = name

    @property
    def d(self) -> int:
        """Common state dimension."""
        return self._systems[0].d

    @property
    def k(self) -> int:
        """Common input dimension."""
        return self._systems[0].k

    @property
    def names(self) -> list[str]:
        return [s.label for s in self._systems]

    @overload
    def __getitem__(self, i: int) -> LQRSystem: ...
    @overload
    def __getitem__(self, i: slice) -> SystemSet: ...
    def __getitem__(self, i: int | slice | str) -> LQRSystem | SystemSet:  # type: ignore[override]
        if isinstance(i, slice):
            return SystemSet(self._systems[i], self.weights[i], name=self.name)
        if isinstance(i, str):
            for s in self._systems:
                if s.name == i:
                    return s
            raise KeyError(f"system set {self.name!r} has no system named {i!r}")
        return self._systems[i]

    def __len__(self) -> int:
        return len(self._systems)

    def __iter__(self) -> Iterator[LQRSystem]:
        return iter(self._systems)

    def __repr__(self) -> str:
        return f"SystemSet(name={self.name!r}, n={len(self)}, d={self.d}, k={self.k})"


def as_system_set(systems: SystemSet | LQRSystem | Iterable[LQRSystem]) -> SystemSet:
    """Accept a :class:`SystemSet`, one :class:`LQRSystem` or an iterable of them.

    Paper: the set ``S = {(A_i, B_i, Q_i, R_i, Psi_i)}`` of Section III-A.
    """
    if isinstance(systems, SystemSet):
        return systems
    if isinstance(systems, LQRSystem):
        return SystemSet([systems])
    return SystemSet(systems)
