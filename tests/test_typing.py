"""The package type-checks (mypy, configured in pyproject.toml): a regression guard for the
annotations that document the public API (``ArrayLike`` in, ``NDArray[np.float64]`` out).

mypy runs from an empty cache (a fresh temporary folder), so every module is checked. To keep
the suite's wall time down it is started in the background when the test is collected
(``conftest.py``) and runs beside the other tests on a second core; the test waits for it.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 300

_RUN: dict[str, object] = {}


def start_mypy() -> None:
    """Start mypy on the package in the background (once), with a cache in a new temporary folder."""
    if "proc" in _RUN or not _has_mypy():
        return
    cache = tempfile.mkdtemp(prefix="lqr-meta-mypy-")
    _RUN["cache"] = cache
    _RUN["proc"] = subprocess.Popen(
        [sys.executable, "-m", "mypy", "--cache-dir", cache, "lqr_meta_analysis"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def stop_mypy() -> None:
    """Stop a mypy run that is still going (the session ended first) and remove its cache."""
    proc = _RUN.pop("proc", None)
    if isinstance(proc, subprocess.Popen) and proc.poll() is None:
        proc.kill()
        proc.communicate()
    cache = _RUN.pop("cache", None)
    if isinstance(cache, str):
        shutil.rmtree(cache, ignore_errors=True)


def _has_mypy() -> bool:
    import importlib.util

    return importlib.util.find_spec("mypy") is not None


@pytest.mark.slow
def test_mypy_passes_on_the_package() -> None:
    pytest.importorskip("mypy")
    start_mypy()  # no-op when conftest started it at collection
    proc = _RUN["proc"]
    assert isinstance(proc, subprocess.Popen)
    out, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0, out[-3000:] + err[-2000:]
    assert "Success: no issues found" in out
