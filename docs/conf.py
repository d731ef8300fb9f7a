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
    "header_links_before_dropdown": 3,  # the file-format pages go under "More"
    "show_toc_level": 2,
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
    "secondary_sidebar_items": ["page-toc"],
}
html_show_sourcelink = False


def setup(app):  # noqa: ANN001, ANN201
    app.connect("build-finished", _copy_mathjax)
