"""How a meta-learnability check runs, as one validated value (:class:`CheckOptions`).

:func:`~lqr_meta_analysis.certify.meta_learnability.check_meta_learnability` takes the systems,
an optional candidate gain, the inner step ``eta`` and a seed, and a :class:`CheckOptions`
saying how hard to try: which stabilizer methods, how many search starts, the iterations of the
Assumption 1.2 descent, whether to run it, the counterexample search and the exact proof.
``CheckOptions()`` is a full check; :meth:`CheckOptions.quick` the preset of ``--quick``
(fewer search starts, fewer stationary-point iterations, no counterexample search). Every field
is validated when the value is built, so a bad option fails before any work is done.

Every budget is work (starts, iterations, precisions, solver calls), so the same input and
options give the same result on any machine, however loaded; a wall-clock cap
(:attr:`CheckOptions.time_limit`, ``--time-limit``) only when the user asks for one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from numbers import Integral, Real
from typing import Any

from ..errors import ValidationError
from .stabilizer import MARGIN_EFFORTS, METHODS

__all__ = ["CheckOptions", "PRESETS", "STATIONARY_ITERATIONS"]

#: Names of the presets a :class:`CheckOptions` is built from (``preset``).
PRESETS = ("default", "quick")
#: Iterations of the Assumption 1.2 descent in a full check (half with ``quick``). Chosen against
#: the 1 s (quick 0.5 s) wall-clock budget it replaces, measured in CPU seconds as on a quiet
#: machine: on the bundled examples and 18 generated sets from (2, 1) to (20, 10) no descent
#: certified then is inconclusive now (one more is certified); where it converges it does so
#: within 25 iterations. paper-20x10 stops by the projection after 20 iterations (13-14 then).
STATIONARY_ITERATIONS = 50


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValidationError(f"{name} must be a number, got {value!r}")
    return float(value)


def _count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValidationError(f"{name} must be an integer, got {value!r}")
    if value < 1:
        raise ValidationError(f"{name} must be >= 1, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class CheckOptions:
    """The options of a meta-learnability check (defaults: a full check).

    Attributes
    ----------
    methods : tuple of str or None
        Restrict :func:`~lqr_meta_analysis.certify.stabilizer.certify_common_stabilizer` to these
        methods (names of :data:`~lqr_meta_analysis.certify.stabilizer.METHODS`, run in that
        order); None (default): the automatic strategy, cheap methods first.
    search_starts : int
        Starts of the local search (default 8; quick 2).
    time_limit : float or None
        A wall-clock cap in seconds (default None: none, only work budgets), applied to each
        stage that can run long: the stabilizer's methods (``certify_common_stabilizer(
        time_budget=...)``: the search uses at most half of what is left, the LMIs are skipped
        once it is used up), its exact proof and the stationary-point descent. A stage it stops
        says so in the result's ``limits``; with it the result can depend on the machine.
    margin : float
        Relative Cholesky margin of the numpy re-checks, in ``[0, 1)`` (default ``1e-9``).
    margin_effort : str
        ``"bounded"`` (default): once a cheap witness such as ``K = 0`` is certified, only a
        bounded BFGS effort goes into lowering its ``max rho``; ``"full"``: the multi-start search.
    stationary : bool
        Run the Assumption 1.2 check (exact meta-gradient descent from the witness).
    stationary_iterations : int
        Iterations of that descent (default :data:`STATIONARY_ITERATIONS`; quick half); when
        used up, or projected not to suffice, its status is inconclusive unless already stationary.
    counterexamples : bool
        Run the short Lemma 3/4 counterexample search (default True; quick False).
    prove : bool
        Prove the verdict in exact rational arithmetic (default True).
    preset : str
        The preset the value was built from, ``"default"`` or ``"quick"``; it only names why a
        skipped counterexample search was skipped (``"skipped (--quick)"``).

    Examples
    --------
    >>> CheckOptions.quick().search_starts, CheckOptions().search_starts
    (2, 8)
    >>> CheckOptions(methods=["pbh", "slab_lp"]).methods
    ('pbh', 'slab_lp')
    """

    methods: tuple[str, ...] | None = None
    search_starts: int = 8
    time_limit: float | None = None
    margin: float = 1e-9
    margin_effort: str = "bounded"
    stationary: bool = True
    stationary_iterations: int = STATIONARY_ITERATIONS
    counterexamples: bool = True
    prove: bool = True
    preset: str = "default"

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # normalize the fields of the frozen value
        if self.methods is not None:
            if isinstance(self.methods, str) or not isinstance(self.methods, Sequence):
                raise ValidationError(
                    f"methods must be a sequence of method names (or None), got {self.methods!r}"
                )
            methods = tuple(self.methods)
            unknown = [m for m in methods if m not in METHODS]
            if unknown:
                raise ValidationError(f"unknown method(s) {unknown}; valid choices are {list(METHODS)}")
            set_(self, "methods", methods)
        for name in ("search_starts", "stationary_iterations"):
            set_(self, name, _count(name, getattr(self, name)))
        if self.time_limit is not None:
            limit = _number("time_limit", self.time_limit)
            if not 0 < limit < math.inf:
                raise ValidationError(
                    f"time_limit must be > 0 seconds and finite (or None), got {self.time_limit!r}"
                )
            set_(self, "time_limit", limit)
        margin = _number("margin", self.margin)
        if not (math.isfinite(margin) and 0 <= margin < 1):
            raise ValidationError(f"margin must be in [0, 1), got {self.margin!r}")
        set_(self, "margin", margin)
        if self.margin_effort not in MARGIN_EFFORTS:
            raise ValidationError(
                f"margin_effort must be one of {list(MARGIN_EFFORTS)}, got {self.margin_effort!r}"
            )
        for name in ("stationary", "counterexamples", "prove"):
            if not isinstance(getattr(self, name), bool):
                raise ValidationError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.preset not in PRESETS:
            raise ValidationError(f"preset must be one of {list(PRESETS)}, got {self.preset!r}")

    @classmethod
    def quick(cls, **changes: Any) -> CheckOptions:
        """The ``--quick`` preset: 2 search starts, half the stationary-point iterations and no
        counterexample search (``changes`` override fields, as in :meth:`replace`)."""
        preset: dict[str, Any] = {"search_starts": 2, "stationary_iterations": STATIONARY_ITERATIONS // 2,
                                  "counterexamples": False, "preset": "quick"}
        return cls(**(preset | changes))

    @classmethod
    def from_keywords(
        cls,
        *,
        quick: bool = False,
        methods: Sequence[str] | None = None,
        search_starts: int | None = None,
        time_limit: float | None = None,
        margin: float = 1e-9,
        stationary: bool = True,
        stationary_iterations: int | None = None,
        counterexamples: bool | None = None,
        prove: bool = True,
        margin_effort: str = "bounded",
    ) -> CheckOptions:
        """The options the keywords of ``check_meta_learnability`` stand for: the preset
        ``quick`` selects, with every keyword that is not None applied to it."""
        base = cls.quick() if quick else cls()
        unset = {"methods": methods, "search_starts": search_starts, "time_limit": time_limit,
                 "stationary_iterations": stationary_iterations, "counterexamples": counterexamples}
        return base.replace(
            margin=margin, stationary=stationary, prove=prove, margin_effort=margin_effort,
            **{k: v for k, v in unset.items() if v is not None},
        )

    def replace(self, **changes: Any) -> CheckOptions:
        """A copy with ``changes`` (validated again)."""
        return replace(self, **changes)
