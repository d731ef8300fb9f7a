"""Plain-value helpers shared by every layer: JSON conversion and a defined quotient.

:func:`to_jsonable` is the one converter from result values (arrays, numpy scalars, dataclasses,
exact rationals, complex numbers) to JSON values; :func:`ratio` is the one quotient of two
reported quantities (NaN where it is undefined).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from fractions import Fraction
from typing import Any

import numpy as np

__all__ = ["fields_jsonable", "ratio", "to_jsonable"]


def to_jsonable(obj: Any) -> Any:
    """Convert ``obj`` into JSON-serializable Python values.

    ndarrays become nested lists, numpy scalars Python scalars, objects with a ``to_dict``
    method their dict, other dataclasses the dict of their fields, tuples and sets lists,
    :class:`~fractions.Fraction` the string ``"p/q"``, complex numbers ``[re, im]``, and
    NaN / +-inf ``None``.

    Raises
    ------
    TypeError
        For any other type.

    Examples
    --------
    >>> to_jsonable({"a": np.array([1.0, np.nan]), "b": (np.float64(2.0), float("inf"))})
    {'a': [1.0, None], 'b': [2.0, None]}
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, (complex, np.complexfloating)):
        return [to_jsonable(obj.real), to_jsonable(obj.imag)]
    if isinstance(obj, Fraction):
        return f"{obj.numerator}/{obj.denominator}"
    if isinstance(obj, np.ndarray):
        return [to_jsonable(x) for x in obj.tolist()] if obj.ndim else to_jsonable(obj.item())
    if hasattr(obj, "to_dict") and not isinstance(obj, type):
        return to_jsonable(obj.to_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return fields_jsonable(obj)
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(x) for x in obj]
    raise TypeError(f"cannot convert {type(obj).__name__} to JSON")


def fields_jsonable(obj: Any) -> dict[str, Any]:
    """Every field of the dataclass instance ``obj`` through :func:`to_jsonable` (the default
    ``to_dict`` of a result dataclass)."""
    return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def ratio(a: float | None, b: float | None) -> float:
    """``a / b`` for finite numbers with ``b != 0``; NaN otherwise (also for ``None``).

    Examples
    --------
    >>> ratio(1.0, 4.0), ratio(1.0, 0.0), ratio(None, 2.0)
    (0.25, nan, nan)
    """
    if a is None or b is None:
        return math.nan
    a, b = float(a), float(b)
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return math.nan
    return a / b
