"""The docstrings are part of the API: their examples run, and every public function of the
numerical modules names the equation, proposition, lemma, algorithm or section of the paper it
implements (or says that it is not in the paper)."""

from __future__ import annotations

import doctest
import importlib
import inspect
import pkgutil
import re

import pytest

import lqr_meta_analysis

#: Modules whose functions implement the paper; the others (io, examples, errors, provenance,
#: sweep, config, report, cli) are file formats and tooling.
PAPER_MODULES = (
    "lqr",
    "maml",
    "learning.estimators",
    "learning.hessian_free",
    "learning.authors",
    "learning.trainer",
    "learning.diagnostics",
    "learning.evaluate",
    "tasks.simulator",
    "generate",
    "systems",
    "certify.audit",
    "certify.meta_learnability",
    "certify.hessian_bounds",
    "certify.lemma1",
    "certify.stabilizer",
    "certify.stationary",
    "certify.verify",
)
CITATION = re.compile(
    r"Prop\.|Proposition|Lemmas? \d|Algorithm|Assumption|eq\. \(|Section [IVX]+|Theorem|Not in the paper"
)


def _modules() -> list:
    names = [lqr_meta_analysis.__name__] + [
        m.name for m in pkgutil.walk_packages(lqr_meta_analysis.__path__, lqr_meta_analysis.__name__ + ".")
    ]
    return [importlib.import_module(n) for n in names]


def test_docstring_examples_pass() -> None:
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    examples = 0
    for mod in _modules():
        for test in finder.find(mod, mod.__name__):
            if test.examples:
                result = runner.run(test, clear_globs=True)
                assert result.failed == 0, f"doctest of {test.name} failed (see the output above)"
                examples += result.attempted
    assert examples >= 30  # the examples exist (a finder that found nothing would pass)


@pytest.mark.parametrize("module", PAPER_MODULES)
def test_every_public_function_cites_the_paper(module: str) -> None:
    mod = importlib.import_module(f"lqr_meta_analysis.{module}")
    missing = [
        name
        for name, obj in vars(mod).items()
        if not name.startswith("_")
        and inspect.isfunction(obj)
        and obj.__module__ == mod.__name__
        and not CITATION.search(inspect.getdoc(obj) or "")
    ]
    assert not missing, f"{module}: no paper reference in the docstrings of {missing}"
