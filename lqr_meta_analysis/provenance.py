"""Provenance records: what produced an output file, with which inputs and software.

Every JSON the toolkit writes (``lqr-meta check``/``audit``, experiments, training runs) carries a
``provenance`` object so that a reader can reproduce it:

* ``package_version``, ``python`` and ``versions`` of numpy, scipy, cvxpy, clarabel, control
  (read from the installed distributions' metadata, so no library is imported to learn its version);
* ``date_utc`` (ISO 8601, seconds, ``Z`` suffix);
* ``command`` (the exact command line, shell-quoted);
* ``git_revision`` (the commit of the checkout the package is imported from, or ``None`` when it
  is not a git checkout or git is unavailable; ``git_dirty`` says whether tracked files differ).

Input hashes: :func:`sha256_file` for a file, :func:`sha256_systems` for an in-memory system set,
hashed through :func:`canonical_systems_json` (documented there) so that the same matrices always
give the same hash, whichever file format they came from.

This module is pure and light: importing it imports only the standard library.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import shlex
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = [
    "LIBRARIES",
    "versions",
    "package_version",
    "git_revision",
    "date_utc",
    "command_line",
    "sha256_file",
    "sha256_bytes",
    "canonical_systems_json",
    "sha256_systems",
    "collect",
]

#: Distributions whose versions every provenance record lists (distribution names on PyPI).
LIBRARIES: tuple[str, ...] = ("numpy", "scipy", "cvxpy", "clarabel", "control")

_PACKAGE_DIST = "lqr-meta-analysis"
_PACKAGE_DIR = Path(__file__).resolve().parent
_CHUNK = 1 << 20


def _dist_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def versions(libraries: Iterable[str] = LIBRARIES) -> dict[str, str | None]:
    """Installed versions of ``libraries`` (``None`` for one that is not installed).

    Read from distribution metadata: nothing is imported, so this is cheap even for cvxpy.
    """
    return {name: _dist_version(name) for name in libraries}


def package_version() -> str | None:
    """Version of ``lqr_meta_analysis`` (installed metadata; ``None`` if not installed)."""
    return _dist_version(_PACKAGE_DIST)


def git_revision(path: str | os.PathLike[str] | None = None, *, timeout: float = 2.0) -> str | None:
    """Commit hash of the git checkout containing ``path`` (default: this package's folder, and
    then only if the package's files are tracked in that checkout).

    Returns ``None`` when ``path`` is not inside a git work tree, git is not installed, or git
    does not answer within ``timeout`` seconds. Never raises.
    """
    if path is None:
        # Only if the package itself is tracked there: a package installed into a virtualenv that
        # happens to live inside some other git checkout must not report that checkout's commit.
        if _git(_PACKAGE_DIR, ["ls-files", "--error-unmatch", "__init__.py"], timeout=timeout) is None:
            return None
        where = _PACKAGE_DIR
    else:
        where = Path(path)
    out = _git(where, ["rev-parse", "HEAD"], timeout=timeout)
    if out is None or len(out) < 7:
        return None
    return out


def git_dirty(path: str | os.PathLike[str] | None = None, *, timeout: float = 2.0) -> bool | None:
    """Whether tracked files of the checkout containing ``path`` differ from ``HEAD``
    (``None`` if unknown). Untracked files are ignored."""
    where = Path(path) if path is not None else _PACKAGE_DIR
    out = _git(where, ["status", "--porcelain", "--untracked-files=no"], timeout=timeout)
    if out is None:
        return None
    return bool(out)


def _git(where: Path, args: Sequence[str], *, timeout: float) -> str | None:
    if not where.is_dir():
        where = where.parent
    try:
        proc = subprocess.run(
            ["git", "-C", str(where), *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
            stdin=subprocess.DEVNULL,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return None
    return proc.stdout.strip()


def date_utc(now: _dt.datetime | None = None) -> str:
    """Current UTC time as ``YYYY-MM-DDTHH:MM:SSZ``."""
    now = now if now is not None else _dt.datetime.now(_dt.UTC)
    return now.astimezone(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def command_line(argv: Sequence[str] | None = None, *, prog: str | None = None) -> str:
    """The command line as one shell-quoted string.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments after the program name; default ``sys.argv[1:]``.
    prog : str, optional
        Program name; default the basename of ``sys.argv[0]`` (e.g. ``lqr-meta``).
    """
    if argv is None:
        argv = sys.argv[1:]
    if prog is None:
        prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python"
    return shlex.join([prog, *[str(a) for a in argv]])


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of the bytes of the file at ``path`` (read in 1 MiB chunks).

    Raises
    ------
    FileNotFoundError, OSError
        If the file cannot be read.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


_MATRICES = ("A", "B", "Q", "R", "Psi", "Sigma0")


def canonical_systems_json(systems: Any) -> str:
    """Canonical JSON text of a system set, the input of :func:`sha256_systems`.

    The object is ``{"format": "lqr-meta/systems-canonical", "version": 1, "name": <set name>,
    "weights": [p_i], "systems": [{"name", "A", "B", "Q", "R", "Psi", "Sigma0"}]}`` with matrices as
    nested lists of floats, keys sorted, separators ``(",", ":")`` and floats in Python's
    shortest round-trip ``repr``: two sets hash equal exactly when their names, weights and
    matrices are equal bit for bit.

    Parameters
    ----------
    systems : SystemSet, LQRSystem or iterable of LQRSystem
        Anything :func:`lqr_meta_analysis.systems.as_system_set` accepts.
    """
    from .systems import as_system_set

    S = as_system_set(systems)
    obj = {
        "format": "lqr-meta/systems-canonical",
        "version": 1,
        "name": S.name,
        "weights": [float(w) for w in S.weights],
        "systems": [
            {"name": s.name, **{m: getattr(s, m).astype(float).tolist() for m in _MATRICES}} for s in S
        ],
    }
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256_systems(systems: Any) -> str:
    """Hex SHA-256 of :func:`canonical_systems_json` of ``systems``."""
    return sha256_bytes(canonical_systems_json(systems).encode("utf-8"))


def collect(
    *,
    command: str | Sequence[str] | None = None,
    inputs: Mapping[str, Any] | None = None,
    git_timeout: float = 2.0,
) -> dict[str, Any]:
    """A provenance record (a JSON-able dict).

    Parameters
    ----------
    command : str or sequence of str, optional
        The command line; a sequence is shell-quoted. Default: :func:`command_line` of ``sys.argv``.
    inputs : mapping, optional
        Extra facts about the inputs (file names, hashes, seeds), copied under ``"inputs"``.
    git_timeout : float, optional
        Seconds to wait for git.

    Returns
    -------
    dict
        ``package_version``, ``versions`` (numpy, scipy, cvxpy, clarabel, control), ``python``,
        ``platform``, ``date_utc``, ``command``, ``git_revision``, ``git_dirty`` and, if given,
        ``inputs``.
    """
    import platform

    if command is None:
        command = command_line()
    elif not isinstance(command, str):
        command = shlex.join([str(c) for c in command])
    record: dict[str, Any] = {
        "package_version": package_version(),
        "versions": versions(),
        "python": platform.python_version(),
        "platform": platform.platform(terse=True),
        "date_utc": date_utc(),
        "command": command,
        "git_revision": git_revision(timeout=git_timeout),
        "git_dirty": git_dirty(timeout=git_timeout),
    }
    if inputs is not None:
        record["inputs"] = dict(inputs)
    return record
