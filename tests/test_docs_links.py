"""Every internal link and image of the documentation site resolves, and the site needs no
network: scripts, style sheets and MathJax come from the build.

The site checked is ``$LQR_META_DOCS_HTML`` when set (``.ci/run`` sets it to the full build,
with the tutorials executed; the test fails if the site is missing, and under ``CI`` it fails when
the variable is not set); otherwise the site is built here into a temporary folder in quick mode
(tutorials not executed), which needs the ``docs`` extra (without it the test is skipped, saying so).
"""

from __future__ import annotations

import os
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[1]


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.refs: list[tuple[str, str, str]] = []  # (tag, attribute, value)
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        for key in ("id", "name"):
            if key in a and (key == "id" or tag == "a"):
                self.ids.add(a[key])
        for key in ("href", "src"):
            if key in a:
                self.refs.append((tag, key, a[key]))


def _parse(path: Path) -> _Links:
    p = _Links()
    p.feed(path.read_text(encoding="utf-8"))
    return p


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    given = os.environ.get("LQR_META_DOCS_HTML")
    if given:
        path = Path(given)
        assert (path / "index.html").is_file(), f"LQR_META_DOCS_HTML={given}: no built site there"
        return path
    assert not os.environ.get("CI"), "CI builds the docs first and sets LQR_META_DOCS_HTML (.ci/run)"
    pytest.importorskip("sphinx", reason="the docs extra is not installed (pip install '.[docs]')")
    pytest.importorskip("myst_nb", reason="the docs extra is not installed (pip install '.[docs]')")
    out = tmp_path_factory.mktemp("site") / "html"
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-q", "-b", "html", "-D", "nb_execution_mode=off"]
        + ["-d", str(out.parent / "doctrees"), str(ROOT / "docs"), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


@pytest.mark.slow
def test_every_internal_link_and_image_resolves(site: Path) -> None:
    pages = sorted(p for p in site.rglob("*.html") if "_static" not in p.relative_to(site).parts)
    assert len(pages) > 20  # front page, tutorials, schema, one page per API name
    parsed = {p.resolve(): _parse(p) for p in pages}
    broken, external_assets = [], []
    for page, links in parsed.items():
        for tag, attr, ref in links.refs:
            url = urlsplit(ref)
            if url.scheme in ("http", "https", "mailto") or ref.startswith("//"):
                if tag in ("script", "img") or (tag == "link" and attr == "href"):
                    external_assets.append((page.name, ref))
                continue
            if url.scheme == "data":
                continue
            target = page if not url.path else (page.parent / unquote(url.path)).resolve()
            if target.is_dir():
                target = target / "index.html"
            if not target.is_file():
                broken.append((str(page.relative_to(site.resolve())), ref))
            elif url.fragment and target.suffix == ".html":
                ids = parsed[target].ids if target in parsed else _parse(target).ids
                if unquote(url.fragment) not in ids:
                    broken.append((str(page.relative_to(site.resolve())), ref))
    assert not broken, broken[:20]
    # everything a page loads comes from the site (no CDN); external <a> links are allowed
    assert not [a for a in external_assets if not a[1].startswith("https://github.com")], external_assets[:10]


@pytest.mark.slow
def test_math_is_rendered_by_the_bundled_mathjax(site: Path) -> None:
    page = site / "tutorials" / "paper-slips.html"
    scripts = [ref for tag, _, ref in _parse(page).refs if tag == "script"]
    mathjax = [s for s in scripts if "mathjax" in s.lower()]
    assert mathjax and all("://" not in s for s in mathjax), mathjax
    js = (page.parent / urlsplit(mathjax[0]).path).resolve()
    assert js.is_file() and js.stat().st_size > 500_000  # the combined TeX + CHTML component
    fonts = js.parent / "output" / "chtml" / "fonts" / "woff-v2"
    assert (fonts / "MathJax_Main-Regular.woff").is_file()
    assert r"\(" in page.read_text(encoding="utf-8") or "math notranslate" in page.read_text(encoding="utf-8")


@pytest.mark.slow
def test_api_reference_has_a_page_per_public_function(site: Path) -> None:
    """New public functions appear without editing the docs: the reference is generated."""
    import lqr_meta_analysis as lm
    from lqr_meta_analysis import certify

    generated = site / "api" / "generated"
    for module, names in (("lqr", ["cost", "gradient", "hessian"]), ("maml", ["meta_gradient"])):
        for name in names:
            assert getattr(lm, name).__module__ == f"lqr_meta_analysis.{module}"
            assert (generated / f"lqr_meta_analysis.{module}.{name}.html").is_file(), name
    for name in certify.__all__:
        obj = getattr(certify, name)
        if callable(obj) and getattr(obj, "__module__", "").count("._") == 0:
            assert (generated / f"{obj.__module__}.{name}.html").is_file(), name
