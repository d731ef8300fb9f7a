"""Sphinx configuration of the lqr_meta_analysis documentation.

Build: ``python3 -m sphinx -W --keep-going -b html docs docs/_build/html`` (README, Development).
The tutorials are MyST notebooks executed during the build (myst-nb); math is rendered by a
MathJax copy served from the build (the ``django-static-mathjax`` package ships MathJax 3), so
the site needs no network when it is read.
"""

from __future__ import annotations

import os
import shutil
import sys
from importlib import resources
from pathlib import Path

import lqr_meta_analysis

HERE = Path(__file__).resolve().parent

# The tutorials call `lqr-meta` in shell cells (`!lqr-meta ...`), as a reader would: the console
# script sits beside the interpreter running the build, which may not be on PATH.
os.environ["PATH"] = os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", "")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ["LQR_META_REPO"] = str(HERE.parent)  # the tutorials run experiments/ scripts

project = "lqr_meta_analysis"
author = "lqr_meta_analysis developers"
copyright = "the lqr_meta_analysis developers (BSD-3-Clause)"
version = release = lqr_meta_analysis.__version__

extensions = [
    "myst_nb",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
exclude_patterns = ["_build", "**.ipynb_checkpoints", "Thumbs.db", ".DS_Store"]
templates_path = ["_templates"]

# --- API reference: one page per public name, generated from the docstrings -----------------
autosummary_generate = True
autosummary_ignore_module_all = True  # a module documents the public names it defines
autodoc_default_options = {"members": False}
autodoc_typehints = "none"  # numpydoc sections carry the types
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()

# The API pages, one per role, in layer order (api/index.rst links them; each page is one
# recursive autosummary of its folder). Private modules (a leading underscore) and the deprecated
# module paths of 0.1 (lqr_meta_analysis/_deprecated.py) are not walked by autosummary.


def _is_public(modname: str) -> bool:
    return not any(part.startswith("_") for part in modname.split(".")[1:])


def _reexports() -> dict[str, dict[str, list[str]]]:
    """Classes and functions in a public module's ``__all__`` that are defined in a private module.

    Autosummary documents the names a module defines (``autosummary_ignore_module_all``); a name
    re-exported from a private module (``certify.MethodOutcome`` from ``certify/_result.py``) would
    have no page. The module template (_templates/autosummary/api-module.rst) lists these too.
    An object re-exported by several modules is listed once, at the first (``to_jsonable`` at
    ``certify``, not also at ``sweep``): two pages of one object break viewcode's back links.
    """
    import importlib
    import inspect
    import pkgutil

    found: dict[str, dict[str, list[str]]] = {}
    seen: set[int] = set()
    pkg = lqr_meta_analysis
    names = [pkg.__name__] + [m.name for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")]
    for modname in filter(_is_public, names):
        module = importlib.import_module(modname)
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name, None)
            home = getattr(obj, "__module__", None) or ""
            if not home.startswith(pkg.__name__) or _is_public(home) or id(obj) in seen:
                continue
            seen.add(id(obj))
            if inspect.isclass(obj):
                kind = "exceptions" if issubclass(obj, BaseException) else "classes"
            elif callable(obj):
                kind = "functions"
            else:
                continue  # constants have no page (the module's docstring names them)
            found.setdefault(modname, {}).setdefault(kind, []).append(name)
    return found


autosummary_context = {"reexports": _reexports()}

#: api/index.rst: the line replaced by the table of the names importable from the top.
FACADE_MARKER = ".. lqr-meta-facade-table"


def _facade_table() -> str:
    """An autosummary table of ``lqr_meta_analysis.__all__``, each name at its defining module."""
    import inspect

    names, modules = [], []
    for name in lqr_meta_analysis.__all__:
        obj = getattr(lqr_meta_analysis, name)
        if inspect.ismodule(obj):
            modules.append(obj.__name__)
        else:
            names.append(f"{obj.__module__}.{name}")
    names.sort(key=lambda t: (t.rsplit(".", 1)[0], t.lower()))  # grouped by defining module
    lines = [".. py:currentmodule:: None", "", ".. autosummary::", "   :nosignatures:", ""]
    lines += [f"   ~{t}" for t in names + sorted(modules)]
    return "\n".join(lines) + "\n"


def _insert_facade_table(app, docname, source) -> None:  # noqa: ANN001 (Sphinx callback)
    if docname == "api/index":
        source[0] = "\n".join(
            _facade_table() if line.startswith(FACADE_MARKER) else line for line in source[0].split("\n")
        )


# --- notebooks -------------------------------------------------------------------------------
nb_execution_mode = "force"  # every build runs every tutorial (quick sizes)
nb_execution_in_temp = True  # files the tutorials write go to a scratch folder
nb_execution_timeout = 300
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3

# --- math: MathJax 3 from the build, no CDN ---------------------------------------------------
MATHJAX_DIR = "mathjax"
mathjax_path = f"{MATHJAX_DIR}/tex-chtml.js"


def _copy_mathjax(app, exception) -> None:  # noqa: ANN001 (Sphinx callback)
    """Copy MathJax's combined TeX/CHTML component and its fonts into ``_static/mathjax``."""
    if exception is not None or app.builder.format != "html":
        return
    src = resources.files("mathjax") / "static" / "mathjax" / "es5"
    dst = Path(app.outdir) / "_static" / MATHJAX_DIR
    (dst / "output" / "chtml").mkdir(parents=True, exist_ok=True)
    with resources.as_file(src) as es5:
        shutil.copy2(es5 / "tex-chtml.js", dst / "tex-chtml.js")
        shutil.copytree(
            es5 / "output" / "chtml" / "fonts", dst / "output" / "chtml" / "fonts", dirs_exist_ok=True
        )


# --- HTML ------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"lqr_meta_analysis {release}"
html_static_path = ["_static"]
html_css_files = ["custom.css"]
html_theme_options = {
    "navigation_with_keys": False,
    "header_links_before_dropdown": 4,  # the changelog and the file-format pages go under "More"
    "show_toc_level": 2,
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
    "secondary_sidebar_items": ["page-toc"],
}
html_show_sourcelink = False


def setup(app):  # noqa: ANN001, ANN201
    app.connect("source-read", _insert_facade_table)
    app.connect("build-finished", _copy_mathjax)
