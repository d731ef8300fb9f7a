"""Module paths of 0.1 that moved in 0.2.0: they still import, for one release, with a
:class:`DeprecationWarning` that names the new place.

A finder on :data:`sys.meta_path` answers only the names in :data:`MOVED`; the module it makes
forwards every attribute to the new modules (first that has it). This module sits at the top of
the package (it names modules of every layer, by string) and is installed by
``lqr_meta_analysis/__init__.py``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from typing import Any

__all__ = ["MOVED", "install"]

_P = "lqr_meta_analysis"
#: old module -> the modules that now hold its names (searched in order).
MOVED: dict[str, tuple[str, ...]] = {
    f"{_P}.{old}": tuple(f"{_P}.{new}" for new in news)
    for old, news in {
        "identify": ("sysid.least_squares",),
        "estimators": ("learning.estimators", "learning.authors"),
        "learner": (
            "learning.trainer",
            "learning.diagnostics",
            "learning.evaluate",
            "learning.config",
            "learning.run_folder",
        ),
        "config": ("learning.config",),
        "run_folder": ("learning.run_folder",),
        "simulate": ("tasks.simulator", "tasks.protocol"),
        "adapters": ("tasks.adapters",),
        "adapters.gym": ("tasks.adapters.gym",),
        "adapters.step": ("tasks.adapters.step",),
        "adapters.nonlinear": ("tasks.adapters.nonlinear",),
        "adapters.statespace": ("tasks.adapters.statespace",),
        "certcheck": ("certify.standalone",),
        "certify.exact": ("certify.proof",),
        "certify.check": ("certify.meta_learnability",),
    }.items()
}


class _Forward(types.ModuleType):
    """A moved module: attribute access is forwarded to the new modules."""

    __targets__: tuple[types.ModuleType, ...] = ()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        for module in self.__targets__:
            if hasattr(module, name):
                return getattr(module, name)
        raise AttributeError(f"module {self.__name__!r} has no attribute {name!r}")

    def __dir__(self) -> list[str]:
        return sorted({n for m in self.__targets__ for n in dir(m)})


class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self, is_package=fullname.endswith(".adapters"))

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        return _Forward(spec.name)

    def exec_module(self, module: types.ModuleType) -> None:
        news = MOVED[module.__name__]
        warnings.warn(
            f"{module.__name__} moved in 0.2.0 and this path will be removed in 0.3.0; "
            f"import from {' / '.join(news)} (or from lqr_meta_analysis)",
            DeprecationWarning,
            stacklevel=2,
        )
        module.__targets__ = tuple(importlib.import_module(n) for n in news)  # type: ignore[attr-defined]
        module.__all__ = sorted(  # type: ignore[attr-defined]
            {n for m in module.__targets__ for n in _public(m)}  # type: ignore[attr-defined]
        )


def _public(module: types.ModuleType) -> list[str]:
    names = getattr(module, "__all__", None)
    return list(names) if names is not None else [n for n in vars(module) if not n.startswith("_")]


def install() -> None:
    """Put the finder on :data:`sys.meta_path` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
